"""The recorder and its bag library: real processes, real DDS, real files, independent readers.

The bag is read back with readers that share no code with ours: rosbags (rosbag2 reader with
its own .msg parser and RIHS01 hasher), mcap-ros2-support, and for the SIGKILL case the plain
``mcap`` stream reader, which sees only what is complete on disk.
"""

from __future__ import annotations

import itertools
import os
import re
import signal
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from msg_samples import diff, fill, to_plain
from stack_util import node_topics

from attitude_common.interfaces import ATTITUDE, CLOCK, RECORDED_TOPICS, TopicSpec
from attitude_common.msg_types import message_class
from attitude_log.columns import log_info, stamp_ns
from attitude_log.reader import decode, read_bag, read_bag_decoded, read_metadata
from attitude_log.schema import (
    TIMELINE_KEY,
    TIMELINE_RECEPTION,
    TIMELINE_SIM,
    BagError,
    interface_file,
    message_definition_text,
    type_description_hash,
)
from attitude_log.writer import BagWriter, flush_to_os

ROS_TYPES = [s.type for s in RECORDED_TOPICS]
REPO = Path(__file__).resolve().parents[2]


# --------------------------------------------------------------------------- helpers


def extract(obj: Any, template: Any) -> Any:
    """``obj`` (a message of any reader's kind) as plain data shaped like ``template``."""
    if isinstance(template, dict):
        return {k: extract(getattr(obj, k), v) for k, v in template.items()}
    if isinstance(template, list):
        items = list(obj)
        if len(items) != len(template):
            return items
        return [extract(x, t) for x, t in zip(items, template, strict=True)]
    return obj.item() if hasattr(obj, "item") else obj


def salvage(mcap_path: Path) -> list[tuple[str, bytes, int]]:
    """(topic, data, log_time) of every message in complete, CRC-valid chunks, read with the
    plain mcap stream reader; stops quietly at a truncated or damaged end."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    topics: dict[int, str] = {}
    out: list[tuple[str, bytes, int]] = []
    with open(mcap_path, "rb") as stream:
        try:
            for record in StreamReader(stream, validate_crcs=True).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    out.append((topics[record.channel_id], bytes(record.data), record.log_time))
        except (McapError, struct.error, EOFError, ValueError):
            pass
    return out


def mcap_ros2_messages(mcap_path: Path) -> Iterator[tuple[str, Any, Any]]:
    """(topic, mcap Message record, decoded message) read by mcap-ros2-support's decoder
    (its recommended API; ``mcap_ros2.reader`` is deprecated)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            yield channel.topic, message, decoded


def serialize(msg: Any) -> bytes:
    from rclpy.serialization import serialize_message

    return serialize_message(msg)


def start_recorder(out: Path, env: dict[str, str], *params: str) -> subprocess.Popen[str]:
    args = [sys.executable, "-m", "attitude_log.recorder_node", "--ros-args",
            "-p", f"output_dir:={out}"]
    for p in params:
        args += ["-p", p]
    return subprocess.Popen(args, env=env, cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


class Recorder:
    """A recorder process whose output is collected as it comes."""

    def __init__(self, out: Path, env: dict[str, str], *params: str) -> None:
        self.proc = start_recorder(out, env, *params)
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)

    @property
    def output(self) -> str:
        return "".join(self.lines)

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        """Until the recorder says all its subscriptions exist (a /clock subscription of
        use_sim_time alone would match a publisher earlier)."""
        deadline = time.monotonic() + timeout_s
        while "recorder ready" not in self.output:
            assert self.proc.poll() is None, f"recorder died: {self.output}"
            assert time.monotonic() < deadline, f"recorder not ready: {self.output}"
            time.sleep(0.05)

    def stop(self, sig: int = signal.SIGINT) -> str:
        """Send ``sig``, wait for the exit; the whole output."""
        self.proc.send_signal(sig)
        try:
            self.proc.wait(timeout=20)
        finally:
            self.kill()
        return self.output

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._thread.join(timeout=5)


class Publisher:
    """An in-process node (own rclpy Context) publishing on stack topics."""

    def __init__(self, specs: tuple[TopicSpec, ...]) -> None:
        import rclpy
        from rclpy.node import Node

        from attitude_common.ros_util import qos_profile

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node("recorder_test_publisher", context=self.context)
        self.pubs = {s.name: self.node.create_publisher(message_class(s.type), s.name,
                                                        qos_profile(s)) for s in specs}

    def wait_matched(self, recorder: Recorder, timeout_s: float = 30.0) -> None:
        recorder.wait_ready(timeout_s)
        deadline = time.monotonic() + timeout_s
        while any(p.get_subscription_count() < 1 for p in self.pubs.values()):
            assert recorder.proc.poll() is None, f"recorder died: {recorder.output}"
            assert time.monotonic() < deadline, "recorder never subscribed to " + str(
                [t for t, p in self.pubs.items() if p.get_subscription_count() < 1])
            time.sleep(0.05)

    def close(self) -> None:
        import rclpy

        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def wait_on_disk(mcap_path: Path, count: int, timeout_s: float) -> int:
    """Wait until ``count`` messages are in complete chunks on disk; return how many are."""
    deadline = time.monotonic() + timeout_s
    n = 0
    while time.monotonic() < deadline:
        n = len(salvage(mcap_path)) if mcap_path.exists() else 0
        if n >= count:
            break
        time.sleep(0.1)
    return n


@pytest.fixture
def kill_at_end() -> Iterator[list[Recorder]]:
    recorders: list[Recorder] = []
    yield recorders
    for r in recorders:
        r.kill()


# --------------------------------------------------------------------------- library


def test_definition_text_is_rosbag2_layout() -> None:
    text = message_definition_text("msg_defs/msg/AttitudeMRP")
    sections = text.split("\n" + "=" * 80 + "\n")
    msg = interface_file
    assert sections[0] == msg("msg_defs/msg/AttitudeMRP").read_text()
    # dependencies sorted per message, depth first, each once (rosbag2's order)
    names = [s.split("\n", 1)[0] for s in sections[1:]]
    assert names == ["MSG: geometry_msgs/Vector3", "MSG: std_msgs/Header",
                     "MSG: builtin_interfaces/Time"]
    for section in sections[1:]:
        header, body = section.split("\n", 1)
        assert body == msg(header.removeprefix("MSG: ")).read_text()
    with pytest.raises(BagError, match="no_such_pkg"):
        message_definition_text("no_such_pkg/msg/Nothing")
    with pytest.raises(BagError, match="not a ROS type name"):
        message_definition_text("AttitudeMRP")


@pytest.mark.parametrize("ros_type", ROS_TYPES)
def test_definition_text_gives_the_installed_type_hash(ros_type: str) -> None:
    """rosbags parses our text and hashes it to the RIHS01 rosidl installed: same type."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(message_definition_text(ros_type), ros_type))
    digest = type_description_hash(ros_type)
    assert digest.startswith("RIHS01_")
    assert store.hash_rihs01(ros_type) == digest


def write_sample_bag(path: Path, n: int = 3) -> dict[str, list[Any]]:
    """Every recorded type, ``n`` distinct messages each; returns the plain messages."""
    expected: dict[str, list[Any]] = {}
    with BagWriter(path, compression="lz4") as writer:
        t = 1_700_000_000_000_000_000
        for i in range(n):
            for spec in RECORDED_TOPICS:
                msg = fill(message_class(spec.type), salt=i + 1)
                t += 1_000_000
                writer.write(spec.name, spec.type, serialize(msg), t, t - 500, i)
                expected.setdefault(spec.name, []).append(to_plain(msg))
    return expected


def test_bag_round_trip_through_independent_readers(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    out = tmp_path / "bag"
    expected = write_sample_bag(out)
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["ros_distro"] == "jazzy"
    assert meta["message_count"] == 3 * len(RECORDED_TOPICS)
    assert meta["relative_file_paths"] == ["bag_0.mcap"]
    assert meta["duration"]["nanoseconds"] == (3 * len(RECORDED_TOPICS) - 1) * 1_000_000

    seen: dict[str, list[Any]] = {}
    with AnyReader([out]) as reader:   # checks each type_description_hash against the text
        assert reader.message_count == meta["message_count"]
        for conn, _t, raw in reader.messages():
            seen.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    assert set(seen) == set(expected)
    for topic, msgs in expected.items():
        assert [diff(e, extract(m, e)) for e, m in zip(msgs, seen[topic], strict=True)] == \
            [[]] * len(msgs), topic

    seen2: dict[str, list[Any]] = {}
    for topic, record, decoded in mcap_ros2_messages(out / "bag_0.mcap"):
        seen2.setdefault(topic, []).append(decoded)
        assert record.publish_time == record.log_time - 500
    for topic, msgs in expected.items():
        assert [diff(e, extract(m, e)) for e, m in zip(msgs, seen2[topic], strict=True)] == \
            [[]] * len(msgs), topic

    ours = list(read_bag_decoded(out))
    assert [m.topic for m, _ in ours] == [s.name for _ in range(3) for s in RECORDED_TOPICS]
    first, obj = ours[0]
    assert diff(expected[first.topic][0], extract(obj, expected[first.topic][0])) == []
    assert diff(expected[first.topic][0],
                extract(decode(first.ros_type, first.data), expected[first.topic][0])) == []


def test_flush_puts_messages_in_complete_chunks(tmp_path: Path) -> None:
    """The crash-safety mechanism: nothing reaches the disk before the flush period ends,
    everything written is in complete chunks right after, without close()."""
    now = [0.0]
    out = tmp_path / "bag"
    writer = BagWriter(out, flush_period_s=0.5, monotonic=lambda: now[0])
    try:
        data = serialize(fill(message_class(CLOCK.type)))
        for i in range(3):
            writer.write(CLOCK.name, CLOCK.type, data, 10 + i, 10 + i)
        assert salvage(writer.mcap_path) == []        # still in the open chunk, in memory
        now[0] = 0.6
        writer.write(CLOCK.name, CLOCK.type, data, 13, 13)  # due: this write flushes
        assert [t for _, _, t in salvage(writer.mcap_path)] == [10, 11, 12, 13]
        writer.write(CLOCK.name, CLOCK.type, data, 14, 14)
        flush_to_os(writer._writer, writer._stream)  # the one function flush() relies on
        assert len(salvage(writer.mcap_path)) == 5
        assert not (out / "metadata.yaml").exists()
        with pytest.raises(BagError, match=r"no metadata\.yaml"):
            list(read_bag(out))
    finally:
        writer.close()
    assert [m.log_time_ns for m in read_bag(out)] == [10, 11, 12, 13, 14]
    with pytest.raises(BagError, match="closed"):
        writer.write(CLOCK.name, CLOCK.type, data, 15, 15)


def test_writer_refuses_to_write_over_a_log(tmp_path: Path) -> None:
    (tmp_path / "old.mcap").write_bytes(b"keep")
    with pytest.raises(BagError, match="not empty"):
        BagWriter(tmp_path)
    assert [p.name for p in tmp_path.iterdir()] == ["old.mcap"]
    with pytest.raises(BagError, match="compression"):
        BagWriter(tmp_path / "new", compression="bz2")
    with pytest.raises(BagError, match="flush_period_s"):
        BagWriter(tmp_path / "new", flush_period_s=1.5)


def test_read_bag_rejects_what_is_not_a_finished_ros2_bag(tmp_path: Path) -> None:
    from mcap.writer import Writer

    with pytest.raises(BagError, match="does not exist"):
        list(read_bag(tmp_path / "missing"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match=r"no metadata\.yaml"):
        list(read_bag(tmp_path / "empty"))
    # a valid metadata.yaml over an MCAP that holds JSON, not ROS 2, messages
    write_sample_bag(tmp_path / "json", n=1)
    mcap_path = tmp_path / "json" / "json_0.mcap"
    with open(mcap_path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        schema = w.register_schema("Thing", "jsonschema", b"{}")
        channel = w.register_channel("/thing", "json", schema)
        w.add_message(channel, 1, b"{}", 1)
        w.finish()
    with pytest.raises(BagError, match="not a ROS 2 MCAP"):
        list(read_bag(tmp_path / "json"))
    (tmp_path / "json" / "metadata.yaml").write_text("not: [rosbag2")
    with pytest.raises(BagError, match="not rosbag2 metadata"):
        list(read_bag(tmp_path / "json"))


def test_config_validation_names_the_parameter(tmp_path: Path) -> None:
    from attitude_common.params import NodeConfigError
    from attitude_log.recorder_params import config_from_values

    good = {"output_dir": str(tmp_path / "b"), "topics": ["/clock", "/attitude", "/clock"],
            "flush_period_s": 0.5, "chunk_size_bytes": 4096, "compression": "none",
            "queue_depth": 0, "poll_period_s": 0.01}
    config = config_from_values(good)
    assert config.poll_period_s == 0.01
    assert [s.name for s in config.topics] == ["/clock", "/attitude"]
    assert config.output_dir.is_absolute()
    (tmp_path / "empty").mkdir()
    assert config_from_values({**good, "output_dir": str(tmp_path / "empty")}).output_dir == \
        tmp_path / "empty"
    (tmp_path / "empty" / "x").write_text("")
    with pytest.raises(NodeConfigError, match=r"^output_dir: .*not empty"):
        config_from_values({**good, "output_dir": str(tmp_path / "empty")})
    for key, value, words in [("topics", ["/nope"], "'/nope'"), ("output_dir", "", "required"),
                              ("flush_period_s", 0.0, "(0, 1]"), ("topics", [], "empty"),
                              ("poll_period_s", 0.6, "[0, 0.5]")]:
        with pytest.raises(NodeConfigError, match=rf"^{key}: .*{re.escape(words)}"):
            config_from_values({**good, key: value})


# --------------------------------------------------------------------------- processes


@pytest.mark.ros
def test_records_every_topic_and_closes_on_sigint(
        ros_env: dict[str, str], tmp_path: Path,
        kill_at_end: list[Recorder]) -> None:
    from rosbags.highlevel import AnyReader

    out = tmp_path / "bag"
    rec = Recorder(out, ros_env, "flush_period_s:=0.2")
    kill_at_end.append(rec)
    publisher = Publisher(RECORDED_TOPICS)
    n = 10
    expected: dict[str, list[Any]] = {s.name: [] for s in RECORDED_TOPICS}
    try:
        publisher.wait_matched(rec)
        t0 = time.time_ns()
        for i in range(n):
            for spec in RECORDED_TOPICS:
                msg = fill(message_class(spec.type), salt=i + 1)
                publisher.pubs[spec.name].publish(msg)
                expected[spec.name].append(to_plain(msg))
            time.sleep(0.002)
        total = n * len(RECORDED_TOPICS)
        # the live recorder flushes by itself: all of it is on disk before any shutdown
        on_disk = wait_on_disk(out / "bag_0.mcap", total, timeout_s=10.0)
        t1 = time.time_ns()
        assert on_disk == total, Counter(t for t, _, _ in salvage(out / "bag_0.mcap"))
    finally:
        publisher.close()
    log = rec.stop(signal.SIGINT)
    assert rec.proc.returncode == 0, log
    assert "recorder ready" in log
    assert f"recorder: {total} messages on {len(RECORDED_TOPICS)} topics -> {out}" in log

    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == total
    assert meta["custom_data"][TIMELINE_KEY] == TIMELINE_RECEPTION
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in meta["topics_with_message_count"]}
    assert counts == {s.name: n for s in RECORDED_TOPICS}
    for t in meta["topics_with_message_count"]:
        md = t["topic_metadata"]
        assert md["type_description_hash"] == type_description_hash(md["type"])
        assert md["offered_qos_profiles"][0]["reliability"] == "reliable"

    with AnyReader([out]) as reader:
        seen: dict[str, list[Any]] = {}
        for conn, _t, raw in reader.messages():
            seen.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
        assert reader.message_count == total
        assert {c.topic: c.msgcount for c in reader.connections} == counts
    for topic, msgs in expected.items():
        assert [diff(e, extract(m, e)) for e, m in zip(msgs, seen[topic], strict=True)] == \
            [[]] * n, topic

    seen2: dict[str, list[Any]] = {}
    for topic, record, decoded in mcap_ros2_messages(out / "bag_0.mcap"):
        seen2.setdefault(topic, []).append(decoded)
        # log time: the recorder's wall-clock receive time (no use_sim_time); publish
        # time: the sender's
        assert t0 <= record.publish_time <= record.log_time <= t1
    for topic, msgs in expected.items():
        assert [diff(e, extract(m, e)) for e, m in zip(msgs, seen2[topic], strict=True)] == \
            [[]] * n, topic


@pytest.mark.ros
def test_sigkill_loses_at_most_the_last_second(
        ros_env: dict[str, str], tmp_path: Path,
        kill_at_end: list[Recorder]) -> None:
    from rclpy.serialization import deserialize_message

    attitude_cls = message_class(ATTITUDE.type)
    out = tmp_path / "bag"
    rec = Recorder(out, ros_env, f"topics:=[{ATTITUDE.name}]")
    kill_at_end.append(rec)
    publisher = Publisher((ATTITUDE,))
    sent: list[tuple[int, float]] = []    # (seq, monotonic send time [s])
    try:
        publisher.wait_matched(rec)
        period = 0.01
        start = time.monotonic()
        for seq in range(300):              # 100 Hz for 3 s
            time.sleep(max(0.0, start + seq * period - time.monotonic()))
            msg = attitude_cls()
            msg.seq = seq
            msg.q.x = seq * 0.5
            publisher.pubs[ATTITUDE.name].publish(msg)
            sent.append((seq, time.monotonic()))
        rec.proc.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        rec.proc.wait(timeout=10)
    finally:
        publisher.close()
    assert rec.proc.returncode == -signal.SIGKILL, rec.output
    assert not (out / "metadata.yaml").exists()     # the mark of a cut-off recording

    saved = salvage(out / "bag_0.mcap")
    seqs = [deserialize_message(data, attitude_cls).seq for topic, data, _ in saved
            if topic == ATTITUDE.name]
    assert len(seqs) == len(set(seqs)) == len(saved)
    old = [s for s, t in sent if t < t_kill - 1.0]
    assert len(old) >= 150
    lost = sorted(set(old) - set(seqs))
    assert not lost, f"{len(lost)} messages older than 1 s lost, first {lost[:5]}"
    assert all(deserialize_message(d, attitude_cls).q.x == s * 0.5 for (_, d, _), s
               in zip(saved, seqs, strict=True))
    with pytest.raises(BagError, match="recover"):
        list(read_bag(out))


@pytest.mark.ros
def test_sigterm_closes_the_bag(ros_env: dict[str, str], tmp_path: Path,
                                kill_at_end: list[Recorder]) -> None:
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    out = tmp_path / "run" / "bag"      # parents are created
    rec = Recorder(out, ros_env, f"topics:=[{CLOCK.name}]", "compression:=none",
                          "use_sim_time:=true")
    kill_at_end.append(rec)
    publisher = Publisher((CLOCK,))
    try:
        publisher.wait_matched(rec)
        for i in range(3):
            publisher.pubs[CLOCK.name].publish(fill(message_class(CLOCK.type), salt=i))
        assert wait_on_disk(out / "bag_0.mcap", 3, timeout_s=10.0) == 3
    finally:
        publisher.close()
    log = rec.stop(signal.SIGTERM)
    assert rec.proc.returncode == 0, log
    assert f"recorder: 3 messages on 1 topics -> {out}" in log
    with open(out / "bag_0.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 3
        assert reader.get_header().profile == "ros2"
        # use_sim_time: the log is on sim time, and says so before its first chunk
        records = [(m.name, m.metadata) for m in reader.iter_metadata()]
        assert records[0] == (TIMELINE_KEY, {"log_time": TIMELINE_SIM})
        assert [name for name, _ in records[1:]] == ["rosbag2"]
        got = [(m.log_time, stamp_ns(m.data)) for _s, _c, m in reader.iter_messages(
            log_time_order=False)]
    # log time: /clock's clock, never backwards (the filled stamps are not ordered)
    assert [t for t, _ in got] == list(itertools.accumulate((s for _, s in got), max))
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"][TIMELINE_KEY] == TIMELINE_SIM
    assert meta["starting_time"]["nanoseconds_since_epoch"] == min(t for t, _ in got)
    with Reader(out) as reader:
        assert reader.message_count == 3
        assert [c.topic for c in reader.connections] == [CLOCK.name]


BAD_PARAMS: list[tuple[str, list[str], list[str]]] = [
    ("non-empty output_dir", [], ["output_dir", "not empty"]),
    ("unknown topic", ["topics:=[/attitude,/no_such_topic]"], ["topics", "/no_such_topic"]),
    ("flush period out of range", ["flush_period_s:=1.5"], ["flush_period_s"]),
    ("unknown compression", ["compression:=bz2"], ["compression", "bz2"]),
]


@pytest.mark.ros
@pytest.mark.parametrize(("case", "params", "words"), BAD_PARAMS, ids=[c[0] for c in BAD_PARAMS])
def test_bad_parameters_exit_2_naming_them(
        ros_env: dict[str, str], tmp_path: Path, case: str, params: list[str],
        words: list[str]) -> None:
    out = tmp_path / "bag"
    out.mkdir()
    keep = out / "keep.txt"
    if case == "non-empty output_dir":
        keep.write_text("an older log")
    proc = start_recorder(out, ros_env, *params)
    text = proc.communicate(timeout=30)[0]
    assert proc.returncode == 2, text
    assert "Traceback" not in text
    lines = [ln for ln in text.splitlines() if ln.startswith("recorder: invalid parameter")]
    assert len(lines) == 1, text
    for word in words:
        assert word in lines[0]
    names = sorted(p.name for p in out.iterdir())
    assert names == (["keep.txt"] if keep.exists() else []), names
    if keep.exists():
        assert keep.read_text() == "an older log"



# --------------------------------------------------------------------------- the promise


class Witness:
    """The test's own raw subscriptions (own rclpy Context, a thread): every message with its
    publisher's source timestamp [ns, system clock], an independent record of what was
    published."""

    def __init__(self, specs: tuple[TopicSpec, ...]) -> None:
        import rclpy
        from rclpy.node import Node

        from attitude_common.ros_util import LeanSpinner, qos_profile

        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.SignalHandlerOptions.NO)
        self.node = Node("recorder_test_witness", context=self.context)
        self.got: dict[str, list[tuple[int, bytes]]] = {s.name: [] for s in specs}
        subs = [self.node.create_subscription(
            message_class(s.type), s.name,
            lambda data, info, t=s.name: self.got[t].append(
                (int(info["source_timestamp"]), data)), qos_profile(s), raw=True)
            for s in specs]
        self.subs = subs
        self._spinner = LeanSpinner(self.node, subs)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self._spinner.spin_once(0.05)

    def close(self) -> None:
        import rclpy

        self._stop.set()
        self._thread.join(5)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def _recorder_pid(run_dir: Path) -> int:
    marker = str(run_dir / "params" / "recorder.yaml")
    return next(int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit()
                and (p / "cmdline").exists()
                and marker in (p / "cmdline").read_bytes().decode(errors="replace"))


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_sigkill_of_a_running_stacks_recorder_under_load_loses_nothing_older_than_1_s(
        ros_env: dict[str, str], tmp_path: Path, mode: str) -> None:
    """The promise, with a CPU-bound process beside the stack the whole time: every message
    published (source timestamp) more than 1 s before the SIGKILL is in the recovered bag.
    In lockstep the loop runs as fast as the CPUs allow, so it holds only through the
    plant's flow control on /recorder/status."""
    from attitude_common import interfaces as itf
    from attitude_log import cli

    specs = (itf.ATTITUDE, itf.REFERENCE, itf.TORQUE, itf.CONTROLLER_STATE, itf.PLANT_TRUTH)
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    out = tmp_path / "run"
    launcher = subprocess.Popen(
        [sys.executable, "-m", "launch_scripts.launcher", "run", "paper", "--mode", mode,
         "--duration-s", "120", "--out", str(out), "--no-report", "--quiet"], env=ros_env,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    witness = None
    try:
        # The witness joins once the plant runs: an observer matched before the start would
        # count as one of the plant's min_attitude_subscribers (README, "Observers").
        deadline = time.monotonic() + 90
        plant_log = out / "logs" / "plant.log"
        while not (plant_log.exists() and "plant started" in plant_log.read_text()):
            assert launcher.poll() is None, launcher.communicate()[1]
            assert time.monotonic() < deadline, "the plant never started"
            time.sleep(0.05)
        witness = Witness(specs)
        # a few seconds into the run: messages older than 1 s at the kill on every topic
        def old_enough() -> int:  # per topic, messages published over 1.5 s ago
            cut = time.time_ns() - 1_500_000_000
            return min(sum(1 for t, _ in v if t < cut) for v in witness.got.values())

        while old_enough() < 150:
            assert launcher.poll() is None, launcher.communicate()[1]
            assert time.monotonic() < deadline, (
                f"run too slow: {[(k, len(v)) for k, v in witness.got.items()]}, matched "
                f"publishers {[s.get_publisher_count() for s in witness.subs]}")
            time.sleep(0.05)
        os.kill(_recorder_pid(out), signal.SIGKILL)
        t_kill_ns = time.time_ns()
        _, err = launcher.communicate(timeout=60)
        time.sleep(1.0)  # the witness takes what was published before the stop
    finally:
        hog.kill()
        hog.wait()
        if launcher.poll() is None:
            launcher.send_signal(signal.SIGINT)
            launcher.wait(30)
        if witness is not None:
            witness.close()
    assert launcher.returncode != 0, err     # the launcher notices the recorder died
    assert not (out / "bag" / "metadata.yaml").exists()
    assert cli.main(["recover", str(out)]) == 0
    recovered = out / "bag_recovered"
    # the timeline record came before the first chunk: the recovered log keeps it
    assert log_info(recovered).timeline == (TIMELINE_SIM if mode == "lockstep"
                                            else TIMELINE_RECEPTION)
    for spec in specs:
        saved = {m.data for m in read_bag(recovered, topics=[spec.name])}
        old = [d for t, d in witness.got[spec.name] if t < t_kill_ns - 1_000_000_000]
        assert len(old) > 100, (spec.name, len(old), {k: len(v) for k, v in witness.got.items()})
        lost = [(t, d) for t, d in witness.got[spec.name]
                if t < t_kill_ns - 1_000_000_000 and d not in saved]
        assert not lost, (f"{mode} {spec.name}: {len(lost)} of {len(old)} older messages lost, "
                          f"stamps {[stamp_ns(d) for _, d in lost[:5]]} published "
                          f"{[(t_kill_ns - t) * 1e-9 for t, _ in lost[:5]]} s before the kill")


def test_a_recorder_that_cannot_keep_up_counts_what_it_missed(
        ros_env: dict[str, str], tmp_path: Path, kill_at_end: list[Recorder]) -> None:
    """SIGSTOP the recorder (shallow queue) while a publisher goes on: the missing sequence
    numbers are counted exactly, written into metadata.yaml and reported by
    ``attitude-log info``, and the bag is not called complete."""
    import json

    from attitude_log import columns

    out = tmp_path / "bag"
    rec = Recorder(out, ros_env, f"topics:=[{ATTITUDE.name}]", "queue_depth:=5")
    kill_at_end.append(rec)
    publisher = Publisher((ATTITUDE,))
    cls = message_class(ATTITUDE.type)
    n = 0

    def publish(count: int) -> None:
        nonlocal n
        for _ in range(count):
            msg = cls()
            msg.seq = n
            publisher.pubs[ATTITUDE.name].publish(msg)
            n += 1

    def last_on_disk() -> int:
        from rclpy.serialization import deserialize_message

        saved = salvage(out / "bag_0.mcap")
        return deserialize_message(saved[-1][1], cls).seq if saved else -1

    try:
        publisher.wait_matched(rec)
        publish(5)        # within the reader's history: all of it on disk
        assert wait_on_disk(out / "bag_0.mcap", 5, timeout_s=10.0) == 5
        rec.proc.send_signal(signal.SIGSTOP)
        publish(3000)     # more than the writer's history (2000) and the reader's (5)
        rec.proc.send_signal(signal.SIGCONT)
        publish(20)
        deadline = time.monotonic() + 30
        while last_on_disk() != n - 1:  # the newest is never dropped (KEEP_LAST)
            assert time.monotonic() < deadline, f"last on disk {last_on_disk()}, sent {n}"
            time.sleep(0.1)
    finally:
        publisher.close()
    log = rec.stop(signal.SIGINT)
    assert rec.proc.returncode == 0, log
    saved = [m for m in read_bag(out)]
    meta = read_metadata(out)
    health = json.loads(meta["custom_data"]["attitude_stack.recording"])
    assert health["complete"] is False
    assert health["first_sequence"] == {ATTITUDE.name: 1}
    gaps = health["sequence_gaps"][ATTITUDE.name]
    assert gaps > 0 and len(saved) + gaps == n, (len(saved), gaps, n)
    assert "INCOMPLETE" in log and f"{gaps} sequence numbers missing" in log
    summary = columns.log_info(out)
    assert summary.complete is False
    assert str(gaps) in log_tool_info(out)


def test_a_recorder_that_matched_late_reports_the_missed_start(
        ros_env: dict[str, str], tmp_path: Path, kill_at_end: list[Recorder]) -> None:
    """A writer that published 50 messages before the recorder matched it: the recorder
    never saw numbers 1..50, so the bag is not complete and says how many it missed at the
    start (once, under load, the first 614 torques of a lockstep run were missing and
    ``info`` called the log complete)."""
    import json

    from attitude_log import columns

    out = tmp_path / "bag"
    publisher = Publisher((ATTITUDE,))
    cls = message_class(ATTITUDE.type)
    try:
        for i in range(50):   # nobody listens yet: a volatile writer keeps none for later
            msg = cls()
            msg.seq = i
            publisher.pubs[ATTITUDE.name].publish(msg)
        rec = Recorder(out, ros_env, f"topics:=[{ATTITUDE.name}]")
        kill_at_end.append(rec)
        publisher.wait_matched(rec)
        for i in range(50, 70):
            msg = cls()
            msg.seq = i
            publisher.pubs[ATTITUDE.name].publish(msg)
        assert wait_on_disk(out / "bag_0.mcap", 20, timeout_s=10.0) == 20
    finally:
        publisher.close()
    log = rec.stop(signal.SIGINT)
    assert rec.proc.returncode == 0, log
    assert len(list(read_bag(out))) == 20
    health = json.loads(read_metadata(out)["custom_data"]["attitude_stack.recording"])
    assert health["first_sequence"] == {ATTITUDE.name: 51}
    assert health["missed_at_start"] == {ATTITUDE.name: 50}
    assert health["sequence_gaps"] == {ATTITUDE.name: 0}
    assert health["complete"] is False
    assert "INCOMPLETE: 50 sequence numbers missing" in log and "matched late" in log, log
    summary = columns.log_info(out)
    assert summary.complete is False
    assert summary.missing == {"missed_at_start": {ATTITUDE.name: 50}}
    assert "missed at start /attitude 50" in log_tool_info(out)


def log_tool_info(path: Path) -> str:
    """What ``attitude-log info`` prints for ``path``."""
    proc = subprocess.run([sys.executable, "-m", "attitude_log.cli", "info", str(path)],
                          capture_output=True, text=True, cwd=REPO, check=False)
    return proc.stdout + proc.stderr


@pytest.mark.ros
def test_the_display_feed_relays_the_newest_message_at_most_30_times_a_second(
        ros_env: dict[str, str], tmp_path: Path, kill_at_end: list[Recorder]) -> None:
    """What ``--view`` reads instead of the loop's topics: on /display/attitude, a message
    the recorder took, newer than the one before (sequence increasing), at most 30 a second
    (the fixed schedule: n sends take at least (n - 1) / 30 s, and they all fall between
    the first publish and the last reception), the last one published included; the bag
    keeps every message. With display_rate_hz:=0 the recorder offers no feed."""
    from rclpy.executors import SingleThreadedExecutor

    from attitude_common.cdr import decode_attitude
    from attitude_common.interfaces import display_topic
    from attitude_view.viewer_node import display_qos

    feed_topic = display_topic(ATTITUDE).name
    out = tmp_path / "bag"
    rec = Recorder(out, ros_env, f"topics:=[{ATTITUDE.name}]")
    kill_at_end.append(rec)
    publisher = Publisher((ATTITUDE,))
    cls = message_class(ATTITUDE.type)
    sent: dict[int, Any] = {}
    got: list[tuple[float, bytes]] = []
    publisher.node.create_subscription(cls, feed_topic,
                                       lambda data: got.append((time.monotonic(), data)),
                                       display_qos(1), raw=True)
    executor = SingleThreadedExecutor(context=publisher.context)
    executor.add_node(publisher.node)

    def publish(i: int) -> None:
        msg = cls()
        msg.seq = i
        msg.header.frame_id = "body"
        sent[i] = msg
        publisher.pubs[ATTITUDE.name].publish(msg)
        executor.spin_once(timeout_sec=0.002)

    try:
        publisher.wait_matched(rec)
        t_start = time.monotonic()
        i = 0
        deadline = t_start + 30.0
        while not got:                      # until the feed has matched this reader
            assert time.monotonic() < deadline, rec.output
            publish(i)
            i += 1
        for _ in range(500):                # then ~1-2 s of a fast stream
            publish(i)
            i += 1
        last = i - 1
        while decode_attitude(got[-1][1]).seq != last:   # the newest comes at the next slot
            assert time.monotonic() < deadline, (len(got), decode_attitude(got[-1][1]).seq,
                                                 last, rec.output)
            executor.spin_once(timeout_sec=0.01)
        t_end = time.monotonic()
        assert wait_on_disk(out / "bag_0.mcap", len(sent), timeout_s=10.0) == len(sent)
    finally:
        executor.shutdown()
        publisher.close()
    log = rec.stop(signal.SIGINT)
    assert rec.proc.returncode == 0, log
    seqs = [decode_attitude(data).seq for _, data in got]
    recorded = {decode_attitude(m.data).seq: m.data for m in read_bag(out)}
    assert sorted(recorded) == sorted(sent)                     # the bag keeps every one
    assert [data for _, data in got] == [recorded[k] for k in seqs]   # the bytes it took
    assert seqs == sorted(set(seqs)), seqs           # each newer than the one before
    assert len(got) <= (t_end - t_start) * 30.0 + 1, (len(got), t_end - t_start)
    assert len(got) < len(sent) / 4, (len(got), len(sent))   # decimated, not forwarded

    # display_rate_hz:=0: no feed publisher (the feed's are created before the status
    # publisher, and the graph shows a node's writers in the order they were announced)
    quiet = Recorder(tmp_path / "bag_off", ros_env, f"topics:=[{ATTITUDE.name}]",
                     "display_rate_hz:=0.0")
    kill_at_end.append(quiet)
    probe = Publisher(())
    try:
        quiet.wait_ready()
        deadline = time.monotonic() + 30.0
        while "/recorder/status" not in node_topics(probe.node, "recorder", publishers=True):
            assert time.monotonic() < deadline, quiet.output
            time.sleep(0.05)
        assert feed_topic not in node_topics(probe.node, "recorder", publishers=True)
    finally:
        probe.close()
    assert quiet.stop(signal.SIGINT) and quiet.proc.returncode == 0
