"""The HIL link's rejections in the run summary (summary.json, the launcher's last lines).

Pure tier: the summary functions on parsed values, and both report loaders (rclpy objects,
``report.load_run``; numpy columns, ``report.load_series``) on a log written by the real
``BagWriter`` from rclpy-serialized ``LinkHealth`` reports. The same numbers from a log
recorded by a running HIL stack: ``test/ros/test_link_summary.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from attitude_common import interfaces as itf
from attitude_log import report
from attitude_log.report import summary_dict, write_log_report
from attitude_log.writer import BagWriter
from launch_scripts import launcher
from msg_defs.msg import ControllerState, LinkHealth

N = 50  # samples at 100 Hz


def _stamp(msg: object, ns: int) -> None:
    header = msg.header  # type: ignore[attr-defined]
    header.stamp.sec, header.stamp.nanosec = divmod(ns, 1_000_000_000)


def _health(k: int) -> LinkHealth:
    """Report k: counters that grow with k (cumulative, as the bridge's)."""
    return LinkHealth(frames_in=10 * k, frames_out=max(0, 10 * k - 1), crc_failures=k // 2,
                      auth_failures=k // 3, replays=k // 4, malformed=k // 5, gaps=k // 6,
                      rtt_ms=float("nan") if k == 0 else 0.5, stale=k in (3, 4))


def write_log(folder: Path, with_link: bool) -> list[LinkHealth]:
    folder.mkdir(parents=True)
    writer = BagWriter(folder / "bag", chunk_size_bytes=4096)
    sent = []
    for k in range(N):
        t = k * 10_000_000
        state = ControllerState(seq=k, theta_hat=[0.1 * k] * 6, n_rejected_attitude=k // 10)
        state.e.x = 1.0 / (1 + k)
        _stamp(state, t)
        writer.write(itf.CONTROLLER_STATE.name, itf.CONTROLLER_STATE.type,
                     serialize_message(state), t, t, k)
        if with_link and k % 5 == 0:  # a report every 5 samples
            h = _health(k)
            _stamp(h, t)
            writer.write(itf.LINK_HEALTH.name, itf.LINK_HEALTH.type, serialize_message(h),
                         t, t, k)
            sent.append(h)
    writer.close()
    return sent


def test_link_summary_of_parsed_values() -> None:
    counters = {name: [0, 3, 7] for name in report.LINK_COUNTERS}
    counters["auth_failures"] = [0, 2, 5]
    counters["replays"] = [1, 1, 1]
    s = report.link_summary(counters, [False, True, False])
    assert s is not None
    assert s["auth_failures"] == 5 and s["replays"] == 1 and s["crc_failures"] == 7
    assert s["rejected"] == 5 + 1 + 7 + 7  # auth + replays + crc + malformed
    assert s["reports"] == 3 and s["stale_reports"] == 1
    # cumulative counters: the largest is the total whatever the order of the reports
    rev = {k: v[::-1] for k, v in counters.items()}
    assert report.link_summary(rev, [False, True, False]) == s
    assert report.link_summary({name: [] for name in report.LINK_COUNTERS}) is None


def test_summary_json_carries_the_link_only_with_a_link() -> None:
    d = report.RunData(np.arange(3.0), np.zeros((3, 3)), np.zeros((3, 6)), np.zeros((3, 3)),
                       np.zeros(0), np.zeros((0, 3)), None, 4)
    plain = report.summary(d)
    assert plain["n_rejected_attitude"] == 4
    assert "link" not in plain and "n_rejected_link" not in plain
    counters = {name: [2] for name in report.LINK_COUNTERS}
    d.link = report.link_summary(counters, [False])
    s = report.summary(d)
    assert s["n_rejected_attitude"] == 4 and s["n_rejected_link"] == 8
    assert s["link"]["auth_failures"] == 2 and s["link"]["gaps"] == 2
    json.dumps(s)  # plain ints: serializable


def test_both_loaders_report_the_recorded_link_counters(tmp_path: Path) -> None:
    sent = write_log(tmp_path / "hil", with_link=True)
    last = sent[-1]
    want = {name: getattr(last, name) for name in report.LINK_COUNTERS}
    want.update(rejected=last.auth_failures + last.replays + last.crc_failures
                + last.malformed, reports=len(sent))
    want["stale_reports"] = sum(h.stale for h in sent)
    rclpy_based = report.summary(report.load_run(tmp_path / "hil" / "bag"))
    columns = summary_dict(tmp_path / "hil" / "bag")
    for s in (rclpy_based, columns):
        assert s["link"] == want
        assert s["n_rejected_link"] == want["rejected"] > 0
        assert s["n_rejected_attitude"] == (N - 1) // 10
    out = write_log_report(tmp_path / "hil" / "bag", tmp_path / "rep")
    assert json.loads((out / "summary.json").read_text())["link"] == want
    # a log without LinkHealth (simulated plant) has no link entry
    write_log(tmp_path / "sim", with_link=False)
    for s in (report.summary(report.load_run(tmp_path / "sim" / "bag")),
              summary_dict(tmp_path / "sim" / "bag")):
        assert "link" not in s and "n_rejected_link" not in s


@pytest.mark.parametrize("with_link", [False, True])
def test_launcher_summary_line(with_link: bool) -> None:
    health = _health(12)
    counts = launcher.link_counts(health) if with_link else None
    line = launcher.rejection_summary(7, counts, hil=with_link)
    assert line.startswith("rejected: controller 7 attitude samples")
    if with_link:
        total = health.auth_failures + health.replays + health.crc_failures + health.malformed
        assert counts is not None and counts["rejected"] == total
        assert f"link {total} frames" in line
        assert (f"auth {health.auth_failures}, replay {health.replays}, crc "
                f"{health.crc_failures}, malformed {health.malformed}") in line
    else:
        assert "link" not in line
    assert "no /hil/link_health report" in launcher.rejection_summary(0, None, hil=True)
