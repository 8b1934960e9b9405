"""The live view's pure core: decimation, frames, and what a Scene logs (read back from the
recording it wrote, with Rerun's own RRD reader). Cost: ~2 s (rerun import included)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rrd_util import rrd_rows

from attitude_common import cdr
from attitude_common.mrp import mrp_to_dcm, mrp_to_quat
from attitude_view import scene as sc
from attitude_view.foxglove_server import quat_BR


def rotation_of(q: np.ndarray) -> np.ndarray:
    """The rotation matrix of a scalar-last Hamilton quaternion, written out here (the
    convention of ROS, Foxglove and Rerun transforms: child coordinates -> parent)."""
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_decimator_keeps_the_rate_and_the_first_sample() -> None:
    d = sc.Decimator(1.0 / 30.0)
    kept = [i for i in range(1000) if d.take("a", i * 0.01)]   # 10 s of a 100 Hz stream
    assert kept[0] == 0
    assert 299 <= len(kept) <= 301          # 30 Hz, not the 25 Hz of a sliding rule
    assert max(np.diff(kept)) <= 4           # never more than one period + one sample late
    assert d.take("b", 0.005)               # keys are independent
    d2 = sc.Decimator(0.1)
    assert d2.take("a", 0.0) and not d2.take("a", 0.05) and d2.take("a", 5.0)
    assert not d2.take("a", 5.05)           # after a pause, one period from the late one


@pytest.mark.parametrize("seed", range(5))
def test_rerun_quaternion_and_frame_transform_match_the_dcms(seed: int) -> None:
    rng = np.random.default_rng(seed)
    s_bn, s_rn = rng.uniform(-1.5, 1.5, 3), rng.uniform(-1.5, 1.5, 3)
    BN, RN = mrp_to_dcm(s_bn), mrp_to_dcm(s_rn)
    # Rerun: the body's transform maps B coordinates to N coordinates: [NB] = [BN]^T
    np.testing.assert_allclose(rotation_of(mrp_to_quat(s_bn)), BN.T, atol=1e-12)
    # Foxglove: parent reference, child body: B coordinates -> R coordinates, [RB]
    q = quat_BR(s_bn, s_rn)
    assert q[3] >= 0
    np.testing.assert_allclose(rotation_of(q), RN @ BN.T, atol=1e-12)


def test_check_topics_names_the_unknown_one() -> None:
    with pytest.raises(sc.SceneError, match=r"topics: unknown topic '/nope'"):
        sc.check_topics(["/attitude", "/nope"])
    with pytest.raises(sc.SceneError, match="display_rate_hz: 60 Hz"):
        sc.check_rate(60.0)
    assert sc.check_topics(["/attitude", "/attitude"]) == ("/attitude",)


def _feed(scene: sc.Scene, n: int, saturate_from: int) -> None:
    for i in range(n):
        t = i * 10_000_000
        now = i * 0.01
        scene.update("/attitude", cdr.decode_attitude(cdr.encode_attitude(
            t, b"body", (0.1, 0.2, -0.1), i)), now)
        scene.update("/reference", cdr.decode_reference(cdr.encode_reference(
            t, b"", (0.0, 0.3, 0.0), (0,) * 3, (0,) * 3, (0,) * 3, b"paper")), now)
        scene.update("/torque_cmd", cdr.decode_torque(cdr.encode_torque(
            t, b"body", i, (1.0, -2.0, 0.5), i >= saturate_from, False)), now)
        scene.update("/controller/state", cdr.decode_state(cdr.encode_state(
            t, b"", i, (0.1 / (i + 1),) * 3, (0.0,) * 3, (0.0,) * 3, (1.0, -2.0, 0.5),
            (float(i),) * 6, (0, 0, 0, 0, i), 1 if i == 0 else 0, b"")), now)
        scene.update("/hil/link_health", sc.decode_link(sc.encode_link(
            t, b"", i, i, 0, 0, 0, 0, 0, 1.5, False)), now)


def test_scene_logs_each_entity_at_the_display_rate(tmp_path: Path) -> None:
    import rerun as rr

    rec = rr.RecordingStream("attitude_view_test")
    path = tmp_path / "scene.rrd"
    rec.save(path)
    scene = sc.Scene(rec, display_rate_hz=10.0, theta_true=[20, 17, 15, 1.2, 0.9, 1.4])
    _feed(scene, 200, saturate_from=150)   # 2 s at 100 Hz: 20 samples per topic shown
    scene.flush()
    rec.flush()
    rec.disconnect()
    rows = rrd_rows(path)
    for entity in ("/world/body", "/world/reference", "/tau/cmd", "/e", "/e_norm", "/e_f",
                   "/theta/hat", "/theta/true", "/counters/controller", "/counters/status",
                   "/hil/rejected", "/hil/rtt_ms", "/hil/stale"):
        assert rows.get(entity) == 20, (entity, rows)
    assert rows["/tau/saturated"] == 5      # the shown samples from 1.5 s on
    assert rows["/log"] == 2                # INITIALIZED, then OK
    assert scene.offered["/attitude"] == 200 and scene.shown["/attitude"] == 20
    assert scene.link_seen


def test_scene_without_truth_logs_no_true_theta(tmp_path: Path) -> None:
    import rerun as rr

    rec = rr.RecordingStream("attitude_view_test")
    path = tmp_path / "scene.rrd"
    rec.save(path)
    scene = sc.Scene(rec, display_rate_hz=30.0)
    _feed(scene, 10, saturate_from=10)
    scene.flush()
    rec.flush()
    rec.disconnect()
    rows = rrd_rows(path)
    assert "/theta/true" not in rows and "/tau/saturated" not in rows
    assert rows["/theta/hat"] == 3          # at 0, 0.04 and 0.07 s: slots every 1/30 s
    with pytest.raises(sc.SceneError, match="theta_true"):
        scene.set_theta_true([1.0, 2.0])


class CallCounter:
    """A real RecordingStream, with its send_columns calls counted per entity."""

    def __init__(self, rec: object) -> None:
        self._rec = rec
        self.sends: dict[str, int] = {}

    def send_columns(self, path: str, **kw: object) -> None:
        self.sends[path] = self.sends.get(path, 0) + 1
        self._rec.send_columns(path, **kw)

    def __getattr__(self, name: str) -> object:
        return getattr(self._rec, name)


@pytest.mark.parametrize("batch_s", [0.0, 0.5])
def test_shown_rows_go_out_in_batches_and_flush_sends_the_rest(
        tmp_path: Path, batch_s: float) -> None:
    """One send per entity per batch period of the caller's clock (each row at once with
    0), nothing held after ``flush``, and every shown row in the recording."""
    import rerun as rr

    rec = rr.RecordingStream("attitude_view_test")
    path = tmp_path / "scene.rrd"
    rec.save(path)
    counted = CallCounter(rec)
    scene = sc.Scene(counted, display_rate_hz=30.0, batch_period_s=batch_s)
    _feed(scene, 200, saturate_from=200)    # 2 s of the caller's clock at 100 Hz
    shown = scene.shown["/controller/state"]
    assert 59 <= shown <= 61
    sent_before_flush = counted.sends.get("/e", 0)
    scene.flush()
    rec.flush()
    rec.disconnect()
    assert "/world/body" not in counted.sends   # poses: logged at once, never held
    if batch_s == 0.0:
        assert sent_before_flush == shown    # one send per shown row
    else:
        assert 3 <= sent_before_flush <= 4   # one per 0.5 s of the 2 s fed
    rows = rrd_rows(path)
    for entity in ("/world/body", "/e", "/theta/hat", "/hil/stale"):
        assert rows[entity] == shown, (entity, rows)
    scene.flush()                            # nothing held: sends nothing more
    assert counted.sends["/e"] == sent_before_flush + (batch_s > 0)


def test_a_bad_batch_period_is_refused_naming_it() -> None:
    import rerun as rr

    with pytest.raises(sc.SceneError, match="batch_period_s"):
        sc.Scene(rr.RecordingStream("attitude_view_test"), batch_period_s=-1.0)
