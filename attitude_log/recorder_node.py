"""recorder_node: records the stack's topics from raw subscriptions into a rosbag2-layout bag.

Thin node over ``attitude_log.writer.BagWriter``: one raw (CDR bytes) subscription per topic of
``attitude_common.interfaces`` (all of ``RECORDED_TOPICS`` by default, ``/clock`` included), each
message written with the publisher's source timestamp as publish time and, as log time, its
place on the run's timeline: under ``use_sim_time`` (lockstep) sim time, the message's own
header stamp (``/clock``'s clock), as ``ros2 bag record --use-sim-time`` puts messages on
sim time but exact rather than at the recorder's last /clock tick; otherwise the
middleware's reception time (system clock). Log times never decrease per topic. Chunks span
at most ``chunk_span_s`` of log time, so a cut-off file loses at most that to any reader.

One loop, no timers: every ``poll_period_s`` it takes everything queued, then flushes once the
oldest message not yet on disk was received ``flush_period_s`` ago, and after each flush
publishes ``/recorder/status`` (``msg_defs/RecorderStatus``: the durable watermark, gaps,
losses). The promise: **a message published more than 1 s before a SIGKILL of the recorder
is in the recovered bag.** The flush rule keeps it for what the recorder has taken; what is
still queued in DDS is kept in bounds in realtime by the recorder keeping up (100 Hz is
little work) and in lockstep by flow control: the plant (``record_flow_control``) holds the
next sample while a sample it published more than ``recorder_hold_s`` ago is not yet under
the watermark. What never arrived is counted, per topic: gaps in the publishers' sequence
numbers and the middleware's message-lost events; both go into ``metadata.yaml``
(``custom_data``), and ``attitude-log info`` reports a bag with any as incomplete.

The display feed (``attitude_log.display_feed``): the newest message of each recorded display
topic goes out again on ``/display/<topic>`` (best effort, keep-last 1) at most
``display_rate_hz`` times a second of wall time, while a live view subscribes. The view reads
that instead of the per-sample topics, so watching a run adds no reader to the loop.

SIGINT and SIGTERM stop it cleanly: queued messages are drained (until the topics were quiet
for ``DRAIN_IDLE_S``, at most ``DRAIN_TIMEOUT_S``), the MCAP is finalized, metadata.yaml
written, exit 0.

Run: ``python -m attitude_log.recorder_node --ros-args -p output_dir:=runs/x/bag``.
"""

from __future__ import annotations

import functools
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from attitude_common.interfaces import (
    CLOCK,
    DISPLAY_TOPICS,
    RECORDER_STATUS,
    RUN_WRITERS,
    WATERMARK_TOPICS,
    TopicSpec,
    display_topic,
)
from attitude_common.msg_types import message_class
from attitude_common.shutdown import StopEvent, install_stop_handlers
from attitude_log.columns import stamp_ns
from attitude_log.display_feed import DisplayFeed
from attitude_log.ledger import DurableWatermark, RepeatFilter, SequenceGaps, WriterFilter
from attitude_log.recorder_params import (
    RecorderConfig,
    config_from_values,
    param_specs,
)
from attitude_log.schema import (
    TIMELINE_RECEPTION,
    TIMELINE_SIM,
    BagError,
    message_definition_text,
    qos_dict,
)
from attitude_log.writer import BagWriter

if TYPE_CHECKING:
    from rclpy.node import Node
    from rclpy.qos import QoSProfile

NODE_NAME = "recorder"
EXIT_OK = 0
EXIT_FAILED = 1
DRAIN_TIMEOUT_S = 10.0   # longest time [s] spent taking queued messages after a stop signal
DRAIN_IDLE_S = 0.5       # the drain ends once no message arrived for this long [s]
SPIN_TIMEOUT_S = 0.1     # wait per executor turn [s]; bounds the reaction time to a signal
STATUS_HEARTBEAT_S = 1.0  # /recorder/status also goes out this often with nothing to flush [s]
HEALTH_KEY = "attitude_stack.recording"  # metadata.yaml custom_data key (JSON text)
def timeline_of(config: RecorderConfig, use_sim_time: bool) -> str:
    """The log's timeline (``schema.TIMELINES``): sim time when ``log_time`` is auto and the
    node runs on /clock (lockstep), the reception time otherwise."""
    return TIMELINE_SIM if config.log_time == "auto" and use_sim_time else TIMELINE_RECEPTION


def stamped_topics(topics: Sequence[TopicSpec]) -> frozenset[str]:
    """The topics whose type starts with a ``builtin_interfaces/Time`` (a Header, or
    /clock's Clock): their log time on the sim timeline is that stamp."""
    from attitude_log.columns import has_leading_stamp

    return frozenset(s.name for s in topics
                     if has_leading_stamp(message_definition_text(s.type)))


def offered_qos(profile: QoSProfile) -> dict[str, Any]:
    """A publisher's rclpy QoS as metadata version 9 stores it."""
    return qos_dict(
        depth=profile.depth, history=profile.history.name.lower(),
        reliability=profile.reliability.name.lower(),
        durability=profile.durability.name.lower(),
        liveliness=profile.liveliness.name.lower(),
        deadline_ns=profile.deadline.nanoseconds, lifespan_ns=profile.lifespan.nanoseconds,
        liveliness_lease_duration_ns=profile.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


#: how long a message of a writer the run's list does not name is held, in case a later
#: list names it (a restarted node's first answer can come before that list) [s]
UNKNOWN_HOLD_S = 2.0

#: after a restarted node's writers are named, repeats are dropped for this long [s]: its
#: resent answer or sample, and the answer to that, come within a few samples of it
REPEAT_WINDOW_S = 10.0


class Recorder:
    """Subscriptions of one node feeding one BagWriter, with the bookkeeping of what is on disk
    and what never arrived (single-threaded: callbacks, flushes and status run in the
    spinning thread)."""

    def __init__(self, node: Node, config: RecorderConfig, writer: BagWriter) -> None:
        from rclpy.clock import Clock, ClockType
        from rclpy.event_handler import SubscriptionEventCallbacks

        from attitude_common.ros_util import qos_profile
        from msg_defs.msg import RecorderStatus

        self.node = node
        self.config = config
        self.writer = writer
        self._system_clock = Clock(clock_type=ClockType.SYSTEM_TIME)
        # sim timeline: the stamp of every stamped topic, the newest sim time seen for any
        # other (0, the sim epoch, before the first), never below the topic's previous one
        self.sim_time = writer.timeline == TIMELINE_SIM
        self._stamped = stamped_topics(config.topics) if self.sim_time else frozenset()
        self._last_log_ns: dict[str, int] = dict.fromkeys((s.name for s in config.topics), 0)
        self._sim_now_ns = 0
        self._mono_minus_wall_s = 0.0   # refreshed every turn by sync_clocks()
        self.gaps: dict[str, SequenceGaps] = {s.name: SequenceGaps() for s in config.topics}
        self.lost: dict[str, int] = dict.fromkeys((s.name for s in config.topics), 0)
        # graph queries, asked only for a number that continues no stream (rare)
        self._publishers = {s.name: functools.partial(node.count_publishers, s.name)
                            for s in config.topics}
        self.watermark = DurableWatermark(
            s.name for s in config.topics if s in WATERMARK_TOPICS)
        # the per-sample topics and /clock (a restarted plant sends its pending sample and
        # its tick again: the same bytes, written once)
        self._repeatable = frozenset(s.name for s in config.topics
                                     if s in WATERMARK_TOPICS or s.name == CLOCK.name)
        self.subscriptions = []
        for spec in config.topics:
            qos = qos_profile(spec)
            if config.queue_depth:
                qos.depth = config.queue_depth
            msg_type = message_class(spec.type)  # raw subscriptions need its type support
            self.subscriptions.append(node.create_subscription(
                msg_type, spec.name, functools.partial(self._on_message, spec), qos, raw=True,
                event_callbacks=SubscriptionEventCallbacks(
                    message_lost=functools.partial(self._on_lost, spec.name))))
        # whose messages are the run's: by writer GID, once the launcher named the writers
        self.filter = WriterFilter(check=config.writers == "run",
                                   unknown_hold_s=UNKNOWN_HOLD_S)
        self._foreign_names: dict[bytes, str] = {}
        self._writer_names: dict[bytes, str] = {}   # unlisted writers' node names, at arrival
        self.data_subscriptions = list(self.subscriptions)
        self.gid_subscriptions = list(self.subscriptions)   # taken with their writer's GID
        if self.filter.check:
            from msg_defs.msg import RunWriters

            self._RunWriters = RunWriters
            # raw, with its writer's GID: only the first list's sender may add to it
            writers_sub = node.create_subscription(
                RunWriters, RUN_WRITERS.name, self._on_run_writers,  # type: ignore[arg-type]  # raw, with message info: (bytes, info), as rclpy calls it
                qos_profile(RUN_WRITERS), raw=True)
            self.subscriptions.append(writers_sub)
            self.gid_subscriptions.append(writers_sub)
        # a restarted node's second copy of a message, written once: in the REPEAT_WINDOW_S
        # after the launcher named a restarted node's writers (monotonic [s])
        self.repeats = RepeatFilter()
        self._repeats_until_s = 0.0
        # the display feed: what a live view reads instead of the per-sample topics
        # (created before the status publisher: discovery announces a participant's writers
        # in order, so a graph that shows /recorder/status shows the feed's too)
        shown = [s for s in config.topics if s in DISPLAY_TOPICS]
        self.feed = DisplayFeed((s.name for s in shown), config.display_rate_hz) \
            if config.display_rate_hz > 0 and shown else None
        copies = {} if self.feed is None else {s.name: display_topic(s) for s in shown}
        self.display_pubs = {name: node.create_publisher(message_class(c.type), c.name,
                                                         qos_profile(c))
                             for name, c in copies.items()}
        self._status_msg = RecorderStatus()
        self.status_pub = node.create_publisher(RecorderStatus, RECORDER_STATUS.name,
                                                qos_profile(RECORDER_STATUS))
        self._last_status_s = -STATUS_HEARTBEAT_S
        self._status_flushes = 0   # the writer's flush_count at the last status
        self._marked_flushes = 0   # ... and when the watermark last moved

    def sync_clocks(self) -> None:
        """Refresh the offset between the monotonic clock and the system clock, with which
        reception times (system clock) are put on the writer's monotonic clock."""
        self._mono_minus_wall_s = time.monotonic() - time.time()

    def _on_message(self, spec: TopicSpec, data: bytes, info: Mapping[str, Any]) -> None:
        """A raw message with its info (``publisher_gid`` included: see ``run``): written
        when its writer is the run's, held while the run's writers are not yet known."""
        gid = info.get("publisher_gid", b"")   # bytes already (GidTaker)
        verdict = self.filter.admit(spec.name, gid, (spec, data, info), time.monotonic())
        if verdict:
            self._write(spec, data, info)
        elif verdict is False:
            self._warn_foreign(spec.name, gid)
        elif self.filter.own is not None and gid not in self._writer_names:
            # held, from a writer the list does not name (yet): its node's name now, while
            # the graph still shows it (it may be gone when its hold is up)
            self._writer_names[gid] = self._writer_name(spec.name, gid)
        elif not self.filter.checked:
            self.node.get_logger().warning(
                f"no run writer list on {RUN_WRITERS.name} within {self.filter.hold_limit} "
                f"messages: recording every writer (the log's health says writers_checked "
                f"false)")
            for item in self.filter.release():
                self._write(*item)

    def _on_run_writers(self, data: bytes, info: Mapping[str, Any]) -> None:
        from rclpy.serialization import deserialize_message

        msg = deserialize_message(data, self._RunWriters)
        gids = [bytes(msg.gids[16 * i:16 * (i + 1)]) for i in range(len(msg.gids) // 16)]
        first = self.filter.own is None
        if first:   # the run's writers' topics hold the durable mark until they carry data
            self.watermark.expect(msg.topics)
        before = self.filter.own or frozenset()
        for item in self.filter.set_own(gids, info.get("publisher_gid", b"")):
            self._write(*item)
        if first:
            self.node.get_logger().info(
                f"run {msg.run_id}: {len(gids)} writers of the run's nodes "
                f"({', '.join(sorted(set(msg.nodes)))}); other writers are not recorded "
                f"({self.filter.n_foreign} messages so far)")
        elif added := (self.filter.own or frozenset()) - before:
            self._repeats_until_s = time.monotonic() + REPEAT_WINDOW_S
            self.node.get_logger().info(f"run {msg.run_id}: {len(added)} more writers of the "
                                        f"run's nodes (a restarted node)")

    def expire_unknown(self, now_s: float) -> None:
        """Messages of unlisted writers held longer than UNKNOWN_HOLD_S: foreign."""
        for topic, gid in self.filter.expire(now_s):
            self._warn_foreign(topic, gid)

    def _writer_name(self, topic: str, gid: bytes) -> str:
        """The node name of writer ``gid`` on ``topic`` as the graph shows it."""
        return next((f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                     for i in self.node.get_publishers_info_by_topic(topic)
                     if bytes(i.endpoint_gid) == gid), "unknown node")

    def _warn_foreign(self, topic: str, gid: bytes) -> None:
        """Log each foreign writer once, with its node name when the graph knows it."""
        if gid in self._foreign_names:
            return
        name = self._writer_names.get(gid) or self._writer_name(topic, gid)
        self._foreign_names[gid] = name
        self.node.get_logger().warning(
            f"{topic}: messages from {name} (writer {gid.hex()}), which is not one of the "
            f"run's writers: counted as foreign, not recorded")

    def _write(self, spec: TopicSpec, data: bytes, info: Mapping[str, Any]) -> None:
        if spec.name in self._repeatable and len(data) >= 12 and self.repeats.repeat(
                spec.name, stamp_ns(data), data, time.monotonic() < self._repeats_until_s):
            # the same message again (a restarted node's): written once, but its writer's
            # sequence number arrived
            self.gaps[spec.name].see(int(info.get("publication_sequence_number") or 0),
                                     self._publishers[spec.name])
            return
        # the middleware's reception time (system clock), not the time of the take: the
        # recorder drains its queues every poll_period_s; flushes count from it
        received = int(info.get("received_timestamp") or 0) or self._system_clock.now().nanoseconds
        publish_time = int(info.get("source_timestamp") or 0) or received
        seq = int(info.get("publication_sequence_number") or 0)
        if not self.sim_time:
            log_time = received
        else:
            if spec.name in self._stamped and len(data) >= 12:
                log_time = stamp_ns(data)
                self._sim_now_ns = max(self._sim_now_ns, log_time)
            else:
                log_time = self._sim_now_ns
            log_time = max(log_time, self._last_log_ns[spec.name])  # never backwards per topic
            self._last_log_ns[spec.name] = log_time
        if not self.writer.has_topic(spec.name):
            self._add_topic(spec)
        self.gaps[spec.name].see(seq, self._publishers[spec.name])
        if self.watermark.watches(spec.name) and len(data) >= 12:
            self.watermark.taken(spec.name, stamp_ns(data))
        self.writer.write(spec.name, spec.type, data, log_time, publish_time, seq,
                          received_s=received * 1e-9 + self._mono_minus_wall_s)
        if self.feed is not None:
            self.feed.offer(spec.name, data)
        if self.writer.flush_count != self._marked_flushes:  # that write flushed
            self._mark_durable()

    def _mark_durable(self) -> None:
        """Move the watermark right after a flush, while everything written is on disk: a
        mark taken later (at the status) would also cover messages written since."""
        self._marked_flushes = self.writer.flush_count
        self.watermark.flushed()

    def _on_lost(self, topic: str, info: Any) -> None:
        change = int(info.total_count_change)
        self.lost[topic] += change
        self.node.get_logger().warning(f"{topic}: the middleware lost {change} messages "
                                       f"({self.lost[topic]} so far)")

    @property
    def total_gaps(self) -> int:
        """Sequence numbers never recorded: between received ones, and before the first."""
        return sum(g.gaps + g.missed_start for g in self.gaps.values())

    def flush_if_due(self) -> None:
        """Flush when the writer says so; publish the status after any flush (the writer
        also flushes by itself inside ``write``), and at least every
        ``STATUS_HEARTBEAT_S``."""
        if self.writer.flush_if_due():
            self._mark_durable()
        if self.filter.unknown:
            self.expire_unknown(time.monotonic())
        now = time.monotonic()
        if self.writer.flush_count != self._status_flushes or \
                now - self._last_status_s >= STATUS_HEARTBEAT_S:
            self.publish_status(now)

    def send_display(self, now_s: float) -> None:
        """Send the display feed's due messages [``now_s``: monotonic s], each only to a
        feed topic that has a subscriber (a stack nobody watches pays one check)."""
        if self.feed is None:
            return
        for topic, data in self.feed.due(now_s):
            pub = self.display_pubs[topic]
            if pub.get_subscription_count():
                pub.publish(data)

    def publish_status(self, now_s: float) -> None:
        from attitude_common.ros_util import ns_to_stamp

        msg = self._status_msg
        msg.header.stamp = self._system_clock.now().to_msg()
        msg.durable_stamp = ns_to_stamp(self.watermark.durable_ns)
        msg.messages_durable = self.writer.message_count if self.writer.flush_count else 0
        msg.sequence_gaps = self.total_gaps
        msg.messages_lost = sum(self.lost.values())
        self.status_pub.publish(msg)
        self._last_status_s = now_s
        self._status_flushes = self.writer.flush_count

    def health(self) -> dict[str, Any]:
        """What the recording missed, per topic (goes into metadata.yaml's custom_data)."""
        return {
            "complete": self.total_gaps == 0 and not any(self.lost.values()),
            "sequence_gaps": {t: g.gaps for t, g in self.gaps.items() if g.first is not None},
            "missed_at_start": {t: g.missed_start for t, g in self.gaps.items()
                                if g.missed_start},
            "messages_lost": {t: n for t, n in self.lost.items() if n},
            "first_sequence": {t: g.first for t, g in self.gaps.items() if g.first is not None},
            # writers outside the run (another stack, a stray node): counted, never written
            "writers_checked": self.filter.checked and self.filter.own is not None,
            "foreign_messages": dict(self.filter.foreign),
            # the same message twice (a restarted node's repeated answer): written once
            "repeated_messages": dict(self.repeats.repeated),
            "foreign_writers": {t: sorted(self._foreign_names.get(g, g.hex()) for g in gs)
                                for t, gs in self.filter.foreign_writers.items()},
        }

    def _add_topic(self, spec: TopicSpec) -> None:
        """Register the topic at its first message, with what its publishers offer (as
        rosbag2 does); the stack's own spec stands in when discovery has no publisher yet."""
        from attitude_common.ros_util import qos_profile

        infos = self.node.get_publishers_info_by_topic(spec.name)
        profiles: list[dict[str, Any]] = []
        for info in infos:
            profile = offered_qos(info.qos_profile)
            if profile not in profiles:
                profiles.append(profile)
        if not profiles:
            profiles.append(offered_qos(qos_profile(spec)))
        hashes = {str(i.topic_type_hash) for i in infos if str(i.topic_type_hash)}
        self.writer.add_topic(spec.name, spec.type, offered_qos_profiles=profiles,
                              type_hash=hashes.pop() if len(hashes) == 1 else None)


def _unknown_overrides(node: Node) -> list[str]:
    """Parameter overrides given to this node that it does not declare (typos, or parameters
    meant for other nodes in a shared params file)."""
    from attitude_common.rclpy_internals import parameter_overrides

    return sorted(name for name in parameter_overrides(node) if not node.has_parameter(name))


def run(node: Node, config: RecorderConfig, stop: StopEvent) -> int:
    """Record until ``stop`` is set, then drain, close the bag and log the summary line."""
    from attitude_common.ros_util import LeanSpinner

    logger = node.get_logger()
    use_sim_time = bool(node.get_parameter("use_sim_time").value)
    with BagWriter(config.output_dir, chunk_size_bytes=config.chunk_size_bytes,
                   compression=config.compression, flush_period_s=config.flush_period_s,
                   chunk_span_s=config.chunk_span_s,
                   timeline=timeline_of(config, use_sim_time)) as writer:
        recorder = Recorder(node, config, writer)
        # One wait set over the raw subscriptions (and their message-lost events), every
        # ready queue drained per turn: the recorder takes every message of the stack, so
        # executor overhead per message counts.
        spinner = LeanSpinner(node, recorder.subscriptions, events=True,
                              gids=recorder.gid_subscriptions)
        logger.info(f"recorder ready: {len(recorder.subscriptions)} topics "
                    f"({', '.join(s.name for s in config.topics)}) -> {config.output_dir}; "
                    f"log time: {writer.timeline}")
        while not stop.is_set():
            recorder.sync_clocks()
            spinner.spin_once(SPIN_TIMEOUT_S)
            recorder.flush_if_due()  # wall-clock rule: runs while sim time stands still
            recorder.send_display(time.monotonic())   # a display's rate is wall time too
            if config.poll_period_s:
                stop.wait(config.poll_period_s)  # let messages gather: one wake-up for many
        # Take what is already queued, so that a recorder stopped last misses nothing.
        # A recorder that fell behind under load still has a backlog in its DDS
        # queues: drain until the topics have been quiet for DRAIN_IDLE_S.
        now = time.monotonic()
        deadline = now + DRAIN_TIMEOUT_S
        quiet_since, before = now, writer.message_count
        while now < deadline and now - quiet_since < DRAIN_IDLE_S:
            recorder.sync_clocks()
            spinner.spin_once(0.05)
            now = time.monotonic()
            if writer.message_count != before:
                quiet_since, before = now, writer.message_count
        recorder.expire_unknown(math.inf)   # what no list named by now is foreign
        health = recorder.health()
        writer.custom_data[HEALTH_KEY] = json.dumps(health, sort_keys=True)
    counts = writer.topic_counts
    missed = "" if health["complete"] else (
        f"; INCOMPLETE: {recorder.total_gaps} sequence numbers missing "
        f"{ {t: n for t, n in health['sequence_gaps'].items() if n} }"
        + (f", before the first received (matched late) {health['missed_at_start']}"
           if health["missed_at_start"] else "")
        + f", {sum(recorder.lost.values())} lost")
    foreign = (f"; {recorder.filter.n_foreign} messages of writers outside the run not "
               f"recorded {health['foreign_messages']}" if recorder.filter.n_foreign else "")
    logger.info(f"recorder: {writer.message_count} messages on {len(counts)} topics "
                f"-> {config.output_dir}{missed}{foreign}")
    return EXIT_OK


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point: validate the parameters, record until SIGINT/SIGTERM; exit 0 on
    a clean stop, 2 for a bad parameter (one line on stderr naming it), 1 on a failure."""
    # the stack's shutdown scheme, installed first: a signal only sets the event, never
    # interrupts a write (rclpy's own handler stays off: SignalHandlerOptions.NO below)
    stop = install_stop_handlers()

    from attitude_common.ros_util import run_configured_node

    def warn_unknown(node: Any) -> None:
        unknown = _unknown_overrides(node)
        if unknown:
            node.get_logger().warning(f"ignoring parameters this node does not have: {unknown}")

    return run_configured_node(NODE_NAME, param_specs(), config_from_values, run, stop, args,
                               failures=(BagError, OSError), failure_code=EXIT_FAILED,
                               on_node=warn_unknown, summary=__doc__ or "",
                               prog="recorder_node")


if __name__ == "__main__":
    sys.exit(main())
