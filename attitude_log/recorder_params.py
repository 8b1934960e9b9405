"""The recorder node's parameters and configuration, importable without rclpy.

The recorder node (``attitude_log.recorder_node``) declares these specs; the scenario schema
(``launch_scripts.scenario``) and the reference docs check a scenario's ``recorder:``
section against the same specs without importing the node (which needs rclpy).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from attitude_common.interfaces import RECORDED_TOPICS, TopicSpec, topic_by_name
from attitude_log.display_feed import MAX_RATE_HZ
from attitude_log.schema import COMPRESSIONS, BagError
from attitude_log.writer import check_output_dir

__all__ = ["LOG_TIME_CHOICES", "WRITERS_CHOICES", "RecorderConfig", "config_from_values",
           "param_specs"]

LOG_TIME_CHOICES = ("auto", "reception")  # auto: sim time under use_sim_time, else reception
WRITERS_CHOICES = ("any", "run")  # whose messages are recorded (see the ``writers`` parameter)


@dataclass(frozen=True)
class RecorderConfig:
    """The recorder's validated parameters."""

    output_dir: Path                 # bag folder (absolute)
    topics: tuple[TopicSpec, ...]    # what to record, in the given order
    flush_period_s: float            # longest time a message stays in memory only [s]
    chunk_size_bytes: int            # uncompressed size that closes a chunk early [bytes]
    compression: str                 # MCAP chunk compression: zstd | lz4 | none
    queue_depth: int                 # subscription history depth [messages]; 0 = topic's own
    poll_period_s: float = 0.0       # least time between two drains of the queues [s]
    chunk_span_s: float = 0.25       # most log time one chunk spans [s]; 0 = no bound
    log_time: str = "auto"           # LOG_TIME_CHOICES
    display_rate_hz: float = 30.0    # display feed rate [Hz of wall time]; 0 = no feed
    writers: str = "any"             # WRITERS_CHOICES


def param_specs() -> tuple[Any, ...]:
    """The declared parameters (``ParamSpec``), built lazily so importing this module does
    not import rclpy."""
    from attitude_common.params import ParamSpec

    return (
        ParamSpec("output_dir", "", "bag folder to create (rosbag2 layout: metadata.yaml + "
                  "MCAP); required; must not exist or be empty", "path"),
        ParamSpec("topics", [s.name for s in RECORDED_TOPICS],
                  "topics to record (names from attitude_common.interfaces); default: every "
                  "topic of the stack and /clock"),
        ParamSpec("flush_period_s", 0.25, "longest time a received message stays in memory "
                  "before it is in a complete chunk on disk (counted from its reception, so "
                  "a message that waited in a queue is flushed at once); in (0, 1]", "s",
                  low=0.0, high=1.0),
        ParamSpec("chunk_size_bytes", 1024 * 1024, "uncompressed MCAP chunk size that closes "
                  "a chunk before the flush period ends", "bytes", low=1024, high=2**30),
        ParamSpec("chunk_span_s", 0.25, "most log time one MCAP chunk spans [s of log time: "
                  "sim time in a lockstep log]: a file cut at any byte loses at most one "
                  "chunk to a streaming reader; 0: no bound (chunks close only by size and "
                  "flushes); in [0, 60]", "s", low=0.0, high=60.0),
        ParamSpec("log_time", "auto", "what a message's MCAP log time is: auto = under "
                  "use_sim_time its header stamp (sim time [ns], /clock's own clock), else "
                  "the middleware's reception time [ns since the Unix epoch]; reception = "
                  "always the reception time", choices=LOG_TIME_CHOICES),
        ParamSpec("compression", "zstd", "MCAP chunk compression", choices=COMPRESSIONS),
        ParamSpec("queue_depth", 0, "history depth of each subscription; 0 uses the topic's "
                  "own depth from attitude_common.interfaces", "messages", low=0, high=1_000_000),
        ParamSpec("poll_period_s", 0.01, "least time between two drains of the subscription "
                  "queues; 0 wakes at every message. The recorder is on no critical path, "
                  "and waking per message costs the loop CPU (docs/logs.md, Recorder "
                  "parameters); the queues must hold poll_period_s of traffic", "s",
                  low=0.0, high=0.5),
        ParamSpec("display_rate_hz", 30.0, "rate of the display feed: the newest message of "
                  "each recorded display topic republished on /display/<topic> (best "
                  "effort, keep-last 1) at most this often per second of wall time, sent "
                  "only while a live view subscribes; 0: no feed", "Hz",
                  low=0.0, high=MAX_RATE_HZ),
        ParamSpec("writers", "any", "whose messages are recorded: any = every writer on the "
                  "topics (a recorder started by hand); run = only the run's own writers, "
                  "which the launcher sends on /stack/run_writers before the start (until "
                  "then messages are held); every other writer's messages are counted as "
                  "foreign in metadata.yaml and never written", choices=WRITERS_CHOICES),
    )


def config_from_values(values: Mapping[str, Any]) -> RecorderConfig:
    """Check the declared parameters' values and build the config; NodeConfigError naming
    the parameter for a bad one. Pure (no rclpy node needed)."""
    from attitude_common.params import NodeConfigError

    raw_dir = str(values["output_dir"]).strip()
    if not raw_dir:
        raise NodeConfigError("output_dir: required: the bag folder to create "
                              "(-p output_dir:=PATH)")
    output_dir = Path(raw_dir).expanduser().absolute()
    try:
        check_output_dir(output_dir)
    except BagError as exc:
        raise NodeConfigError(f"output_dir: {exc}") from None

    raw_topics = values["topics"]
    names = [raw_topics] if isinstance(raw_topics, str) else [str(n) for n in raw_topics or ()]
    if not names:
        raise NodeConfigError("topics: empty; name at least one topic to record")
    topics: list[TopicSpec] = []
    for name in names:
        try:
            spec = topic_by_name(name)
        except KeyError as exc:
            raise NodeConfigError(f"topics: {exc.args[0]}") from None
        if spec not in topics:
            topics.append(spec)

    flush = float(values["flush_period_s"])
    if not 0.0 < flush <= 1.0:
        raise NodeConfigError(f"flush_period_s: {flush} s is not in (0, 1] s")
    poll = float(values["poll_period_s"])
    if not 0.0 <= poll <= 0.5:
        raise NodeConfigError(f"poll_period_s: {poll} s is not in [0, 0.5] s")
    compression = str(values["compression"])
    if compression not in COMPRESSIONS:
        raise NodeConfigError(f"compression: {compression!r} is not one of {COMPRESSIONS}")
    span = float(values.get("chunk_span_s", 0.25))
    if not 0.0 <= span <= 60.0:
        raise NodeConfigError(f"chunk_span_s: {span} s is not in [0, 60] s")
    log_time = str(values.get("log_time", "auto"))
    if log_time not in LOG_TIME_CHOICES:
        raise NodeConfigError(f"log_time: {log_time!r} is not one of {LOG_TIME_CHOICES}")
    writers = str(values.get("writers", "any"))
    if writers not in WRITERS_CHOICES:
        raise NodeConfigError(f"writers: {writers!r} is not one of {WRITERS_CHOICES}")
    return RecorderConfig(output_dir=output_dir, topics=tuple(topics), flush_period_s=flush,
                          chunk_size_bytes=int(values["chunk_size_bytes"]),
                          compression=compression, queue_depth=int(values["queue_depth"]),
                          poll_period_s=poll, chunk_span_s=span, log_time=log_time,
                          display_rate_hz=float(values.get("display_rate_hz", 30.0)),
                          writers=writers)
