"""attitude-log with real DDS and real processes: play and resim, and the lockstep log's
timeline and chunks.

One lockstep run of the paper scenario (module fixture, launcher process) is the log that
is played into a fresh controller process and re-simulated, checked to be on sim time, and
cut at several byte offsets for a streaming reader. Recovery after a SIGKILL of a
running stack's recorder is tested with the recorder (test_recorder.py).
"""

from __future__ import annotations

import contextlib
import io
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml
from stack_util import run_stack

from attitude_common import interfaces as itf
from attitude_log import cli, columns
from attitude_log.reader import read_bag
from attitude_log.writer import BagWriter

pytestmark = [pytest.mark.ros]

DURATION_S = 6.0


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory: pytest.TempPathFactory,
                 domain_env_factory: Callable[[], dict[str, str]]) -> Path:
    out = tmp_path_factory.mktemp("log") / "run"
    run_stack(domain_env_factory(), out, "paper", "--duration-s", str(DURATION_S), "--no-report")
    return out


class Listener:
    """An rclpy node of the test's own, in its own context, recording raw messages with
    their monotonic receive time [s]; spins in a thread."""

    def __init__(self, topics: dict[str, str], use_sim_time: bool = False) -> None:
        import rclpy
        from rclpy.node import Node
        from rclpy.parameter import Parameter

        from attitude_common.ros_util import qos_profile
        from attitude_log.play import message_class

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.SignalHandlerOptions.NO)
        self.node = Node("log_test_listener", context=self.context,
                         parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)])
        self.got: dict[str, list[tuple[float, bytes]]] = {t: [] for t in topics}
        for topic, ros_type in topics.items():
            try:
                spec = itf.topic_by_name(topic)
            except KeyError:
                spec = itf.TopicSpec(topic, ros_type)
            self.node.create_subscription(
                message_class(ros_type), topic,
                lambda data, t=topic: self.got[t].append((time.monotonic(), data)),
                qos_profile(spec), raw=True)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self.stop:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.stop = True
        self.thread.join(5)
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


def test_resim_of_a_lockstep_log_is_exact(lockstep_run: Path, ros_env: dict[str, str],
                                          capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["resim", str(lockstep_run), "--quiet", "--check"]) == 0
    out = capsys.readouterr().out
    assert "largest difference: torque 0 N m, theta_hat 0 kg m^2 (exact match)" in out, out
    n = round(DURATION_S * 100) + 1
    assert f"{n} samples fed" in out
    resim_bag = lockstep_run / "resim" / "bag"
    recorded = [m.data for m in read_bag(lockstep_run / "bag",
                                             topics=[itf.TORQUE.name])]
    again = [m.data for m in read_bag(resim_bag, topics=[itf.TORQUE.name])]
    assert again[:len(recorded)] == recorded     # byte for byte, sample by sample
    # the re-simulated bag is on the recorded log's timeline: sim time, log time = stamp
    resim_info = columns.log_info(resim_bag)
    assert resim_info.sim_timeline and resim_info.start_ns == 0, resim_info.as_dict()
    assert "of log time (sim time" in subprocess.run(
        [sys.executable, "-m", "attitude_log.cli", "info", str(resim_bag)], capture_output=True,
        text=True, check=True).stdout


def test_resim_with_other_gains_differs_and_reports(lockstep_run: Path, ros_env: dict[str, str],
                                                    tmp_path: Path) -> None:
    import json

    params = tmp_path / "gains.yaml"
    params.write_text(yaml.safe_dump({"k_s": 30.0}))
    out = tmp_path / "resim"
    assert cli.main(["resim", str(lockstep_run), "--params", str(params), "--out",
                          str(out), "--quiet"]) == 0
    comparison = json.loads((out / "comparison.json").read_text())
    assert comparison["params_changed"] and not comparison["exact"]
    assert comparison["max_torque_diff_N_m"] > 1e-3
    for png in ("torque_compare.png", "theta_hat_compare.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    assert yaml.safe_load((out / "params" / "controller.yaml").read_text())[
        "controller"]["ros__parameters"]["k_s"] == 30.0


def test_play_into_a_fresh_controller_reproduces_its_torques(
        lockstep_run: Path, ros_env: dict[str, str], tmp_path: Path) -> None:
    listener = Listener({itf.TORQUE.name: itf.TORQUE.type})
    ctrl = subprocess.Popen(
        [sys.executable, "-m", "attitude_ctrl.controller_node", "--ros-args", "--params-file",
         str(lockstep_run / "params" / "controller.yaml"), "-p", "use_sim_time:=false",
         # the run waited for the plant and the recorder; here only the listener subscribes
         "-p", "min_torque_subscribers:=1"],
        env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while listener.node.count_publishers(itf.TORQUE.name) == 0:
            assert time.monotonic() < deadline, "controller did not come up"
            time.sleep(0.1)
        time.sleep(0.5)
        # play finds the domain from a run folder's discovery.yaml (--run), as a user points
        # it at a running stack; its own environment names no domain
        from attitude_common import domains

        target = tmp_path / "target_run"
        target.mkdir()
        domains.write_run_discovery(target, {"ROS_DOMAIN_ID": ros_env["ROS_DOMAIN_ID"],
                                             "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"},
                                    "test", "target_run")
        proc = subprocess.run(
            [sys.executable, "-m", "attitude_log.cli", "play", str(lockstep_run),
             "--topics", f"{itf.REFERENCE.name},{itf.ATTITUDE.name}", "--speed", "4",
             "--wait-for-subscribers-s", "30", "--run", str(target)],
            env={k: v for k, v in ros_env.items() if k != "ROS_DOMAIN_ID"},
            capture_output=True, text=True, timeout=120, check=False)
        assert proc.returncode == 0, proc.stderr
        recorded = [m.data for m in read_bag(lockstep_run / "bag",
                                                 topics=[itf.TORQUE.name])]
        deadline = time.monotonic() + 10
        while len(listener.got[itf.TORQUE.name]) < len(recorded) and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        ctrl.send_signal(signal.SIGINT)
        ctrl.wait(10)
        listener.close()
    got = [d for _t, d in listener.got[itf.TORQUE.name]]
    assert got[:len(recorded)] == recorded


def test_play_clock_drives_a_sim_time_node_and_rate_paces_it(
        lockstep_run: Path, ros_env: dict[str, str]) -> None:
    """--clock drives a sim-time node to the recorded end; --rate R schedules each message at
    its log time / R. Judged without wall-clock thresholds: no message goes out before its
    time (a logical property of the pacing loop), so a pass takes at least the scheduled
    span; how late messages go out depends on the host, so it is reported, not asserted."""
    from attitude_log.play import play

    recorded = [m.log_time_ns for m in read_bag(lockstep_run / "bag")]
    span = (max(recorded) - min(recorded)) * 1e-9   # play starts at the log's first message
    listener = Listener({"/played_attitude": itf.ATTITUDE.type}, use_sim_time=True)
    try:
        for rate in (4.0, 8.0):   # log time is sim time: 6.1 s of it; kept short
            listener.got["/played_attitude"].clear()
            result = play(lockstep_run, topics=[itf.ATTITUDE.name], clock=True, rate=rate,
                          remap=["/attitude:=/played_attitude"], wait_for_subscribers_s=30)
            n = round(DURATION_S * 100) + 1
            deadline = time.monotonic() + 30
            while len(listener.got["/played_attitude"]) < n and time.monotonic() < deadline:
                time.sleep(0.05)
            assert len(listener.got["/played_attitude"]) == n
            assert result.min_lateness_s >= 0.0, result   # nothing went out early
            played_span = (max(m.log_time_ns for m in read_bag(  # with the recorded /clock
                lockstep_run / "bag", topics=[itf.ATTITUDE.name, itf.CLOCK.name]))
                - min(recorded)) * 1e-9
            assert result.scheduled_s == pytest.approx(played_span / rate, rel=1e-9, abs=1e-6)
            assert result.wall_s >= result.scheduled_s
        sim_now = listener.node.get_clock().now().nanoseconds * 1e-9
    finally:
        listener.close()
    assert sim_now == pytest.approx(DURATION_S, abs=1e-6)   # follows the recorded /clock
    assert span > 0


def test_play_start_offset_and_loop(lockstep_run: Path, ros_env: dict[str, str]) -> None:
    """--start-offset skips the log's first seconds; --loop plays it again from there."""
    from attitude_log.play import play

    recorded = list(read_bag(lockstep_run / "bag", topics=[itf.ATTITUDE.name]))
    t0 = min(m.log_time_ns for m in read_bag(lockstep_run / "bag"))  # the log's start
    offset_s = 0.4 * (max(m.log_time_ns for m in recorded) - t0) * 1e-9  # 2.4 s of sim time
    after = [m.data for m in recorded if m.log_time_ns >= t0 + int(offset_s * 1e9)]
    assert 0 < len(after) < len(recorded)
    listener = Listener({"/looped_attitude": itf.ATTITUDE.type})
    try:
        result = play(lockstep_run, topics=[itf.ATTITUDE.name], rate=4.0,
                      remap=["/attitude:=/looped_attitude"], start_offset_s=offset_s,
                      loop=True, max_loops=2, wait_for_subscribers_s=30)
        time.sleep(0.5)
        got = [d for _, d in listener.got["/looped_attitude"]]
    finally:
        listener.close()
    assert result.loops == 2
    assert result.counts == {"/looped_attitude": 2 * len(after)}
    assert got == after + after  # the same messages, in order, twice


@pytest.fixture
def loose_mcap(lockstep_run: Path, tmp_path: Path) -> Path:
    """The run's MCAP file copied into a folder of its own, beside an unrelated MCAP (other
    /attitude messages, written by BagWriter) and a garbage file named x.mcap; no
    metadata.yaml, no run folder around it."""
    from rclpy.serialization import serialize_message

    from msg_defs.msg import AttitudeMRP

    folder = tmp_path / "loose"
    folder.mkdir()
    one = folder / "one.mcap"
    one.write_bytes((lockstep_run / "bag" / "bag_0.mcap").read_bytes())
    with BagWriter(tmp_path / "other") as writer:
        for k in range(25):
            msg = AttitudeMRP(seq=10_000 + k)
            msg.header.stamp.sec = 1000 + k
            writer.write(itf.ATTITUDE.name, itf.ATTITUDE.type, serialize_message(msg),
                         k * 1_000_000, k * 1_000_000, k)
    (tmp_path / "other" / "other_0.mcap").rename(folder / "two.mcap")
    (folder / "x.mcap").write_bytes(b"not an MCAP file\n" * 50)
    return one


def test_play_of_one_mcap_file_plays_that_file_only(
        lockstep_run: Path, loose_mcap: Path, ros_env: dict[str, str]) -> None:
    recorded = [m.data for m in read_bag(lockstep_run / "bag", topics=[itf.ATTITUDE.name])]
    listener = Listener({"/single_attitude": itf.ATTITUDE.type})
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "attitude_log.cli", "play", str(loose_mcap),
             "--topics", itf.ATTITUDE.name, "--remap", "/attitude:=/single_attitude",
             "--speed", "4", "--wait-for-subscribers-s", "30"],
            env=ros_env, capture_output=True, text=True, timeout=120, check=False)
        assert proc.returncode == 0, proc.stderr
        assert f"{len(recorded)} messages on 1 topics" in proc.stderr, proc.stderr
        got = listener.got["/single_attitude"]
        deadline = time.monotonic() + 10   # acknowledged by DDS; the callbacks may lag
        while len(got) < len(recorded) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        listener.close()
    assert [d for _t, d in got] == recorded      # none of two.mcap's, in recorded order


def test_resim_of_one_mcap_file_is_exact_with_the_runs_params(
        lockstep_run: Path, loose_mcap: Path, ros_env: dict[str, str],
        capsys: pytest.CaptureFixture[str]) -> None:
    import json

    params = lockstep_run / "params" / "controller.yaml"
    assert cli.main(["resim", str(loose_mcap), "--params", str(params), "--quiet",
                          "--check"]) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert "(exact match)" in out, out
    result = loose_mcap.with_name("one_resim")      # the default: beside the file
    comparison = json.loads((result / "comparison.json").read_text())
    n_attitude = sum(1 for _ in read_bag(lockstep_run / "bag", topics=[itf.ATTITUDE.name]))
    assert comparison["exact"] and comparison["samples_fed"] == n_attitude   # one.mcap's only
    assert sorted(p.name for p in loose_mcap.parent.glob("*.mcap")) == [
        "one.mcap", "two.mcap", "x.mcap"]


def test_a_lockstep_log_is_on_sim_time(lockstep_run: Path) -> None:
    """Log time = header stamp (sim time) for every message, non-decreasing per topic;
    metadata.yaml, info and the MCAP's own record say so and span the flight."""
    from mcap.reader import make_reader

    from attitude_log.columns import log_info, stamp_ns
    from attitude_log.schema import TIMELINE_KEY, TIMELINE_SIM

    bag = lockstep_run / "bag"
    last: dict[str, int] = {}
    for m in read_bag(bag):
        assert m.log_time_ns == stamp_ns(m.data), m.topic   # every stack topic is stamped
        assert m.log_time_ns >= last.get(m.topic, 0), m.topic
        last[m.topic] = m.log_time_ns
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"][TIMELINE_KEY] == TIMELINE_SIM
    summary = log_info(lockstep_run)
    assert summary.timeline == TIMELINE_SIM
    assert meta["starting_time"]["nanoseconds_since_epoch"] == summary.start_ns == 0
    assert meta["duration"]["nanoseconds"] == summary.end_ns - summary.start_ns
    # the flight's own span: /clock to DURATION_S, references up to the 0.1 s lead beyond
    assert summary.sim_end_ns == round(DURATION_S * 1e9)
    assert DURATION_S <= summary.duration_s <= DURATION_S + 0.1 + 1e-9
    with open(bag / "bag_0.mcap", "rb") as f:
        records = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert records[TIMELINE_KEY] == {"log_time": TIMELINE_SIM}


def _chunks(mcap: Path) -> list[tuple[int, int, list[tuple[int, int, bytes]]]]:
    """(start offset, end offset, [(channel, log time, data)]) of every chunk, in file
    order, from the finished file's chunk indexes."""
    from mcap.exceptions import EndOfFile
    from mcap.reader import make_reader
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    data = mcap.read_bytes()
    with open(mcap, "rb") as f:
        indexes = sorted(make_reader(f).get_summary().chunk_indexes,
                         key=lambda c: c.chunk_start_offset)
    out = []
    for ix in indexes:
        start, end = ix.chunk_start_offset, ix.chunk_start_offset + ix.chunk_length
        msgs = []
        with contextlib.suppress(EndOfFile):   # the slice is one chunk, no footer
            for r in StreamReader(io.BytesIO(data[start:end]), skip_magic=True).records:
                if isinstance(r, Message):
                    msgs.append((r.channel_id, r.log_time, bytes(r.data)))
        out.append((start, end, msgs))
    return out


@pytest.mark.parametrize("fraction", [0.3, 0.6, 0.9])
def test_a_cut_off_lockstep_log_loses_at_most_one_chunk_span_to_a_streaming_reader(
        lockstep_run: Path, fraction: float) -> None:
    """A plain streaming reader (mcap's NonSeekingReader, no salvage) of the file cut at any
    byte gets every message of every chunk before the cut, and chunks span at most
    chunk_span_s (0.25 s) of log time: what the cut loses, of what was written before it,
    is at most that much flight (today's chunking lost 38 of 5,237 at 60 %)."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    mcap = lockstep_run / "bag" / "bag_0.mcap"
    chunks = _chunks(mcap)
    assert len(chunks) > 10
    for _s, _e, msgs in chunks:
        times = [t for _c, t, _d in msgs]
        assert max(times) - min(times) <= 250_000_000
    data = mcap.read_bytes()
    cut = int(len(data) * fraction)
    got: list[tuple[int, int, bytes]] = []
    with pytest.raises((McapError, EOFError, ValueError, struct.error)):  # the cut end
        for _schema, channel, message in NonSeekingReader(
                io.BytesIO(data[:cut])).iter_messages(log_time_order=False):  # as it comes
            got.append((channel.id, message.log_time, bytes(message.data)))
    before = [m for s, e, msgs in chunks if e <= cut for m in msgs]
    split = [m for s, e, msgs in chunks if s < cut < e for m in msgs]
    assert got == before                        # every message of the complete chunks
    written = len(before) + len(split)          # what the recorder had written at the cut
    assert len(got) >= written - max(len(m) for _s, _e, m in chunks)
