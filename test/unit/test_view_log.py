"""``attitude-log view``'s library side: a real MCAP log (written with the project's BagWriter)
played into the live view's scene, read back from the RRD it produced. Cost: ~2 s."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from rrd_util import rrd_rows

from attitude_common import cdr
from attitude_common import interfaces as itf
from attitude_log.columns import LogError
from attitude_log.writer import BagWriter
from attitude_view.log_view import view_log

N = 100            # samples at 100 Hz: 1 s of stamp time
T0_NS = 0          # lockstep stamps start at 0


def write_run(run: Path, saturated_from: int = 60) -> Path:
    """A run folder: config.yaml with the plant's J_B, and bag/ with 1 s of lockstep
    samples, log times compressed 10x as a lockstep recorder sees them."""
    run.mkdir()
    J = [20.0, 1.2, 0.9, 1.2, 17.0, 1.4, 0.9, 1.4, 15.0]
    (run / "config.yaml").write_text(yaml.safe_dump({"plant_kind": "sim", "plant": {"J_B": J}}))
    with BagWriter(run / "bag") as w:
        for i in range(N):
            t = T0_NS + i * 10_000_000
            log_t = 1_700_000_000_000_000_000 + i * 1_000_000
            for spec, data in (
                    (itf.ATTITUDE, cdr.encode_attitude(t, b"body", (0.1, 0.0, 0.0), i)),
                    (itf.TORQUE, cdr.encode_torque(t, b"body", i, (1.0, 2.0, 3.0),
                                                   i >= saturated_from, False)),
                    (itf.CONTROLLER_STATE, cdr.encode_state(
                        t, b"", i, (0.1,) * 3, (0.0,) * 3, (0.0,) * 3, (1.0, 2.0, 3.0),
                        (1.0,) * 6, (0, 0, 0, 0, i), 0, b""))):
                w.write(spec.name, spec.type, data, log_t, log_t, i)
    return run


def test_a_log_plays_into_the_scene_paced_by_its_stamps(tmp_path: Path) -> None:
    import rerun as rr

    run = write_run(tmp_path / "run")
    rec = rr.RecordingStream("attitude_view_test")
    rrd = tmp_path / "view.rrd"
    rec.save(rrd)
    rate = 4.0
    result = view_log(run, rate=rate, rec=rec, display_rate_hz=20.0)
    rec.disconnect()
    # paced by stamp time (0.99 s / 4), not by the 0.1 s of log time
    assert result.wall_s >= 0.99 / rate
    assert result.offered == {itf.ATTITUDE.name: N, itf.TORQUE.name: N,
                              itf.CONTROLLER_STATE.name: N}
    rows = rrd_rows(rrd)
    # 0.25 s of paced time at 20 Hz: slots at 0, 0.05, ... 0.2475 -> 5 per topic
    for entity in ("/world/body", "/tau/cmd", "/e", "/theta/hat", "/theta/true"):
        assert rows[entity] == result.shown[itf.CONTROLLER_STATE.name] == 5, rows
    assert rows["/tau/saturated"] == 2      # the shown samples from 0.6 s of stamp time on


def test_as_fast_as_possible_decimates_in_stamp_time(tmp_path: Path) -> None:
    import rerun as rr

    run = write_run(tmp_path / "run")
    rec = rr.RecordingStream("attitude_view_test")
    rec.memory_recording()
    result = view_log(run / "bag", rate=0.0, rec=rec, display_rate_hz=10.0,
                      topics=[itf.ATTITUDE.name])
    assert result.offered == {itf.ATTITUDE.name: N}
    assert result.shown == {itf.ATTITUDE.name: 10}    # 1 s of stamps at 10 Hz


def test_bad_input_names_it(tmp_path: Path) -> None:
    run = write_run(tmp_path / "run")
    with pytest.raises(LogError, match=r"^rate: must be >= 0"):
        view_log(run, rate=-1.0, mode="none")
    with pytest.raises(LogError, match=r"^topics: unknown topic '/nope'"):
        view_log(run, topics=["/nope"], mode="none")
    with pytest.raises(LogError, match="/reference"):   # the view knows it; the log has not
        view_log(run, topics=[itf.REFERENCE.name], mode="none")
    with pytest.raises(LogError, match=r"^display_rate_hz: 100 Hz"):
        view_log(run, display_rate_hz=100.0, mode="none")


def test_attitude_log_view_runs_it_and_names_bad_input(tmp_path: Path) -> None:
    import subprocess
    import sys

    run = write_run(tmp_path / "run")
    proc = subprocess.run([sys.executable, "-m", "attitude_log.cli", "view", str(run),
                           "--topics", "/nope"], capture_output=True, text=True, timeout=60,
                          check=False)
    assert proc.returncode == 1
    assert "attitude-log view: --topics: unknown topic '/nope'" in proc.stderr
