"""``attitude-log play``: republish a log's messages with their recorded timing.

Like ``ros2 bag play``: the recorded CDR bytes are published as they are (rclpy publishes
``bytes`` raw), each at ``(log_time − first log_time − start_offset) / rate`` after the
start, on a steady clock. A lockstep log's log times are sim time (its header stamps:
``LogSummary.timeline``), so rate 1 is the flight's own speed and ``start_offset`` is in
seconds of flight; a realtime log's are reception times (wall). ``/clock`` is played only
with ``clock=True`` (or when named in ``topics``): the recorded ``/clock`` messages when
the log has them, else a ``Clock`` with each played message's header stamp, so sim-time
nodes follow the recorded sim time.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from attitude_common import interfaces as itf
from attitude_common import msg_types
from attitude_log import columns
from attitude_log.columns import LogError


@dataclass(frozen=True)
class PlayResult:
    """What was played: messages per output topic and the wall duration [s]."""

    counts: dict[str, int]
    wall_s: float
    loops: int
    scheduled_s: float = 0.0      # the log time played, divided by the rate [s of wall time]
    min_lateness_s: float = 0.0   # publish time minus due time, least and most [s]: never
    max_lateness_s: float = 0.0   # negative (nothing goes out early); the most shows the load
    interrupted: bool = False     # stopped by Ctrl-C before the end


def parse_remaps(remaps: Sequence[str]) -> dict[str, str]:
    """{old: new} of ``old:=new`` strings; LogError for a malformed one."""
    out: dict[str, str] = {}
    for r in remaps:
        old, sep, new = r.partition(":=")
        if not sep or not old.startswith("/") or not new.startswith("/"):
            raise LogError(f"bad remap {r!r}: expected /old:=/new")
        out[old] = new
    return out


def message_class(ros_type: str) -> Any:
    """The rclpy message class of "pkg/msg/Type" (``msg_types.message_class``); LogError if
    it is not installed."""
    try:
        return msg_types.message_class(ros_type)
    except msg_types.MessageTypeError:
        raise LogError(f"message type {ros_type} is not installed; cannot publish it") \
            from None


def _qos(topic: str) -> Any:
    from attitude_common.ros_util import qos_profile

    try:
        return qos_profile(itf.topic_by_name(topic))
    except KeyError:
        return qos_profile(itf.TopicSpec(topic, ""))


def plan(log: str | os.PathLike[str] | columns.LogPaths, topics: Sequence[str] | None = None,
         exclude: Sequence[str] = (), clock: bool = False) -> tuple[columns.LogPaths,
                                                                     dict[str, str], bool]:
    """Check the log and the topic selection before anything starts: (paths, {topic: type}
    to play, whether to synthesize /clock from header stamps). LogError naming a problem."""
    summary = columns.log_info(log)
    if summary.cut_off:  # a finalized log with recorded gaps still plays
        raise LogError(f"{summary.paths.where}: {summary.problem}")
    available = {n: t.ros_type for n, t in summary.topics.items()}
    chosen = columns.check_topics(topics, available) if topics else [
        n for n in available if n != itf.CLOCK.name]
    columns.check_topics(exclude, available)
    selected = {n: available[n] for n in chosen if n not in set(exclude)}
    synth = False
    if clock:
        if itf.CLOCK.name in available:
            selected[itf.CLOCK.name] = available[itf.CLOCK.name]
        else:
            synth = True
    if not selected:
        raise LogError("nothing to play: every topic is excluded")
    return summary.paths, selected, synth


def _wait_for_subscribers(pubs: dict[str, Any], names: dict[str, str],
                          timeout_s: float) -> None:
    """Wait up to ``timeout_s`` [s] until every publisher has a subscriber (LogError naming
    the lonely topics), then 0.3 s for the matched endpoints to settle."""
    deadline = time.monotonic() + timeout_s
    while any(p.get_subscription_count() == 0 for p in pubs.values()):
        if time.monotonic() > deadline:
            lonely = [names.get(t, t) for t, p in pubs.items()
                      if p.get_subscription_count() == 0]
            raise LogError(f"no subscriber on {lonely} within {timeout_s:g} s")
        time.sleep(0.05)
    time.sleep(0.3)   # let the matched endpoints settle before the first message


def _advance_clock(clock_pub: Any, stamp_ns: int, last_ns: int | None) -> int | None:
    """Publish /clock at ``stamp_ns`` [ns] if it is after ``last_ns`` (the synthesized clock
    never runs backwards); returns the newest published stamp."""
    if last_ns is not None and stamp_ns <= last_ns:
        return last_ns
    from rosgraph_msgs.msg import Clock

    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(stamp_ns, 1_000_000_000)
    clock_pub.publish(msg)
    return stamp_ns


def _play_pass(paths: Any, topics: list[str], start_ns: int, rate: float,  # noqa: PLR0913  one pass's inputs and the counters it updates
               pubs: dict[str, Any], clock_pub: Any, stamped: set[str], names: dict[str, str],
               counts: dict[str, int], lateness: list[float],
               last_clock: list[int | None]) -> float:
    """One pass over the log from ``start_ns``, each message published at its due wall time
    (``rate`` × log time), /clock advanced from the stamped topics; ``counts``,
    ``lateness`` [min, max] [s] and ``last_clock`` updated. Returns the pass's scheduled
    span [s]."""
    loop_t0 = time.monotonic()
    loop_span = 0.0
    for topic, _type, message in columns.iter_raw(paths, topics, start_ns=start_ns):
        if message.log_time < start_ns:
            continue
        due = loop_t0 + (message.log_time - start_ns) * 1e-9 / rate
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        late = time.monotonic() - due
        lateness[0], lateness[1] = min(lateness[0], late), max(lateness[1], late)
        loop_span = due - loop_t0
        if clock_pub is not None and topic in stamped and len(message.data) >= 12:
            last_clock[0] = _advance_clock(clock_pub, columns.stamp_ns(message.data),
                                           last_clock[0])
        pubs[topic].publish(bytes(message.data))
        out = names.get(topic, topic)
        counts[out] = counts.get(out, 0) + 1
    return loop_span


def play(log: str | os.PathLike[str], *, rate: float = 1.0, clock: bool = False,  # noqa: PLR0913  play's options, keyword-only, as attitude-log play's flags
         topics: Sequence[str] | None = None, exclude: Sequence[str] = (),
         remap: Sequence[str] = (), start_offset_s: float = 0.0, loop: bool = False,
         max_loops: int | None = None, wait_for_subscribers_s: float = 0.0,
         progress: Any = None) -> PlayResult:
    """Play ``log`` (see the module docstring). ``rate``: speed factor (> 0);
    ``start_offset_s``: skip this much of the log's start [s of log time]; ``loop``: start
    again at the end (``max_loops`` bounds it); ``wait_for_subscribers_s``: wait up to this
    long [s] until every played topic has a subscriber. Ctrl-C stops cleanly."""
    if not rate > 0:
        raise LogError(f"rate: must be positive, got {rate}")
    if start_offset_s < 0:
        raise LogError(f"start_offset_s: must be >= 0 s, got {start_offset_s}")
    names = parse_remaps(remap)
    paths, selected, synth = plan(log, topics, exclude, clock)
    classes = {t: message_class(ty) for t, ty in selected.items()}
    summary = columns.log_info(paths, verify_crc=False)
    t_first = summary.start_ns
    start_ns = t_first + int(start_offset_s * 1e9)
    if start_ns > summary.end_ns:
        raise LogError(f"start_offset_s: {start_offset_s:g} s is past the log's end "
                       f"({summary.duration_s:.3f} s)")
    stamped = {t for t in selected if t != itf.CLOCK.name}

    import rclpy
    from rclpy.node import Node

    from attitude_common.ros_util import private_context

    context = private_context(signals=True)  # as before: rclpy's own handlers end a play
    node = Node("attitude_log_play", context=context)
    counts: dict[str, int] = {}
    loops = 0
    scheduled = 0.0
    lateness = [float("inf"), float("-inf")]
    t_wall0 = time.monotonic()
    interrupted = False
    try:
        pubs = {t: node.create_publisher(classes[t], names.get(t, t), _qos(t)) for t in selected}
        clock_pub = None
        if synth:
            from rosgraph_msgs.msg import Clock

            clock_pub = node.create_publisher(Clock, names.get(itf.CLOCK.name, itf.CLOCK.name),
                                              _qos(itf.CLOCK.name))
        if wait_for_subscribers_s > 0:
            _wait_for_subscribers(pubs, names, wait_for_subscribers_s)
        t_wall0 = time.monotonic()
        last_clock: list[int | None] = [None]
        while True:
            loop_span = _play_pass(paths, list(selected), start_ns, rate, pubs, clock_pub,
                                   stamped, names, counts, lateness, last_clock)
            loops += 1
            scheduled += loop_span
            if progress is not None:
                progress(loops, counts)
            if not loop or (max_loops is not None and loops >= max_loops):
                break
        from rclpy.duration import Duration

        for p in pubs.values():   # reliable topics: let the subscribers take everything
            p.wait_for_all_acked(Duration(seconds=5))
    except KeyboardInterrupt:
        interrupted = True
    finally:
        wall = time.monotonic() - t_wall0
        node.destroy_node()
        rclpy.shutdown(context=context)
    late_min, late_max = lateness if counts else (0.0, 0.0)
    return PlayResult(counts, wall, loops, scheduled, late_min, late_max,
                      interrupted=interrupted)
