"""``attitude-log info``: what a log holds (``log_info``: topics, counts, time spans,
timeline, complete or cut off, what the recorder counted as missing or foreign) from the MCAP
summary and the chunks at each end of a channel."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from attitude_log.log_check import _cut_off, _cut_off_problem, check_log, open_reader
from attitude_log.log_columns import decode_columns
from attitude_log.log_paths import LogError, LogPaths, resolve_log
from attitude_log.log_raw import has_leading_stamp, stamp_ns
from attitude_log.reader import read_metadata
from attitude_log.salvage import scan_mcap
from attitude_log.schema import (
    METADATA_FILE,
    TIMELINE_KEY,
    TIMELINE_RECEPTION,
    TIMELINE_SIM,
    TIMELINES,
    BagError,
)


@dataclass
class TopicInfo:
    """One topic of a log: type, count, first/last log time [ns since epoch]."""

    name: str
    ros_type: str
    count: int
    first_log_ns: int | None = None
    last_log_ns: int | None = None


@dataclass
class LogSummary:
    """What ``info`` reports, from the MCAP summary of a finished log."""

    paths: LogPaths
    complete: bool
    topics: dict[str, TopicInfo]
    message_count: int
    start_ns: int                   # first log time [ns on the log's timeline]
    end_ns: int                     # last log time [ns on the log's timeline]
    sim_start_ns: int | None = None  # sim/ROS time span from /clock or header stamps [ns]
    sim_end_ns: int | None = None
    sim_source: str = ""            # the topic the sim-time span comes from
    files: list[str] = field(default_factory=list)
    problem: str = ""               # why a cut-off log is not complete
    # what the recorder counted as never recorded, per topic (metadata.yaml custom_data):
    # {"sequence_gaps": {topic: n}, "missed_at_start": {topic: n}, "messages_lost": {topic: n}};
    # empty when nothing is
    missing: dict[str, dict[str, int]] = field(default_factory=dict)
    # what log times are (schema.TIMELINES): sim_time (lockstep: the header stamps) or
    # reception (wall clock); a log that does not say is from before the record: reception
    timeline: str = TIMELINE_RECEPTION
    # messages of writers outside the run, counted and not recorded (the recorder's writer
    # check: another stack or a stray node on the domain), per topic; and who sent them
    foreign: dict[str, int] = field(default_factory=dict)
    foreign_writers: dict[str, list[str]] = field(default_factory=dict)
    # torque commands the plant (or HIL bridge) rejected because they answered no sample it
    # published: the last /plant/truth n_rejected_unmatched (or /hil/link_health
    # torque_unmatched); None when the log has neither, or predates the field
    torque_unmatched: int | None = None

    @property
    def sim_timeline(self) -> bool:
        """True when log times are sim time (a lockstep log since the timeline record)."""
        return self.timeline == TIMELINE_SIM

    @property
    def cut_off(self) -> bool:
        """True for a recording that was not finalized (its recorder died): tools that need
        the MCAP summary refuse it. A finalized log with ``missing`` messages is usable."""
        return not self.complete and not self.missing

    @property
    def duration_s(self) -> float:
        return max(0, self.end_ns - self.start_ns) * 1e-9

    def rate_hz(self, topic: str) -> float:
        """Mean rate of ``topic`` over its own first-to-last span [Hz] (0 below 2 messages)."""
        t = self.topics[topic]
        if t.count < 2 or t.first_log_ns is None or t.last_log_ns is None \
                or t.last_log_ns <= t.first_log_ns:
            return 0.0
        return (t.count - 1) / ((t.last_log_ns - t.first_log_ns) * 1e-9)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (times in s, rates in Hz)."""
        return {
            "log": str(self.paths.where), "bag": str(self.paths.bag_dir),
            "single_file": self.paths.file is not None, "complete": self.complete,
            "problem": self.problem, "missing": self.missing,
            "foreign_messages": self.foreign, "foreign_writers": self.foreign_writers,
            "torque_unmatched": self.torque_unmatched,
            "files": self.files, "message_count": self.message_count,
            "duration_s": self.duration_s, "start_ns": self.start_ns, "end_ns": self.end_ns,
            "log_time": self.timeline,
            "sim_time_s": None if self.sim_start_ns is None else
            [self.sim_start_ns * 1e-9, (self.sim_end_ns or 0) * 1e-9],
            "sim_time_source": self.sim_source,
            "topics": {n: {"type": t.ros_type, "count": t.count, "rate_hz": self.rate_hz(n)}
                       for n, t in self.topics.items()},
        }


def _summary_of(paths: LogPaths) -> LogSummary:
    topics: dict[str, TopicInfo] = {}
    files = []
    start, end = None, None
    sim: list[tuple[int, int, str]] = []
    timelines: set[str] = set()
    for file in paths.files():
        files.append(file.name)
        with open(file, "rb") as stream:
            reader = open_reader(file, stream)
            summary = reader.get_summary()
            stats = summary.statistics
            for cid, n in stats.channel_message_counts.items():
                ch = summary.channels[cid]
                t = topics.setdefault(ch.topic, TopicInfo(ch.topic,
                                                          summary.schemas[ch.schema_id].name, 0))
                t.count += int(n)
            if stats.message_count:
                start = stats.message_start_time if start is None else min(
                    start, stats.message_start_time)
                end = stats.message_end_time if end is None else max(end,
                                                                      stats.message_end_time)
            try:
                _topic_spans(reader, summary, topics, sim)
                timelines.update(_timeline_records(reader, summary))
            except Exception as exc:  # mcap raises several types for a damaged chunk
                raise LogError(f"{file} is damaged: {exc}") from None
    summ = LogSummary(paths, True, topics, sum(t.count for t in topics.values()),
                      start or 0, end or 0, files=files)
    if paths.has_metadata:
        meta = read_metadata(paths.bag_dir)
        said = (meta.get("custom_data") or {}).get(TIMELINE_KEY)
        if said is not None:
            timelines = {str(said)}
        summ.missing = recording_gaps(meta)
        summ.foreign, summ.foreign_writers = recording_foreign(meta)
        if summ.missing:
            summ.complete = False
            summ.problem = "messages never recorded: " + "; ".join(
                f"{kind.replace('_', ' ')} " + ", ".join(f"{t} {n}" for t, n in per.items())
                for kind, per in summ.missing.items())
    if sim:
        clock = [s for s in sim if s[2] == "/clock"]
        lo, hi, src = (clock or sim)[0]
        summ.sim_start_ns, summ.sim_end_ns, summ.sim_source = lo, hi, src
    summ.timeline = _one_timeline(timelines, paths)
    return summ


def _timeline_records(reader: Any, summary: Any) -> set[str]:
    """The timeline(s) the file's ``TIMELINE_KEY`` metadata records name (via the summary's
    metadata index: no scan)."""
    if not any(ix.name == TIMELINE_KEY for ix in summary.metadata_indexes):
        return set()
    return {str(m.metadata.get("log_time")) for m in reader.iter_metadata()
            if m.name == TIMELINE_KEY}


def _one_timeline(said: set[str], paths: LogPaths) -> str:
    """The log's timeline from what its files and metadata.yaml say (nothing: reception,
    the only timeline before the record); LogError for an unknown or mixed one."""
    if not said:
        return TIMELINE_RECEPTION
    if len(said) > 1 or not said <= set(TIMELINES):
        raise LogError(f"{paths.where}: {TIMELINE_KEY} says {sorted(said)}; expected one of "
                       f"{list(TIMELINES)}")
    return said.pop()


def _recording_health(metadata: dict[str, Any]) -> dict[str, Any]:
    """The recorder's ``custom_data`` record (``attitude_stack.recording``), {} if none."""
    import json

    text = (metadata.get("custom_data") or {}).get("attitude_stack.recording")
    if not text:
        return {}
    try:
        health = json.loads(text)
    except ValueError:
        raise LogError("metadata.yaml: custom_data attitude_stack.recording is not JSON") \
            from None
    return health if isinstance(health, dict) else {}


def recording_foreign(metadata: dict[str, Any]) -> tuple[dict[str, int], dict[str, list[str]]]:
    """Messages of writers outside the run that the recorder counted and did not write:
    ({topic: n}, {topic: [writer, ...]}) with non-zero topics only."""
    health = _recording_health(metadata)
    counts = {t: int(n) for t, n in (health.get("foreign_messages") or {}).items() if int(n)}
    writers = {t: [str(w) for w in ws] for t, ws in (health.get("foreign_writers") or {}).items()
               if t in counts}
    return counts, writers


def recording_gaps(metadata: dict[str, Any]) -> dict[str, dict[str, int]]:
    """What the recorder wrote into ``custom_data`` as never recorded (topics with a
    non-zero count only): {"sequence_gaps": {topic: n}, "missed_at_start": {topic: n},
    "messages_lost": {topic: n}}; ``missed_at_start`` counts what was published before the
    recorder matched the writer."""
    health = _recording_health(metadata)
    out = {}
    for kind in ("sequence_gaps", "missed_at_start", "messages_lost"):
        per = {t: int(n) for t, n in (health.get(kind) or {}).items() if int(n)}
        if per:
            out[kind] = per
    return out


def _topic_spans(reader: Any, summary: Any, topics: dict[str, TopicInfo],
                 sim: list[tuple[int, int, str]]) -> None:
    """First/last log times per topic and the stamp span of /clock (else of the first
    stamped topic), from the few chunks at each end of each channel (``extreme``)."""
    from mcap.reader import breakup_chunk

    by_channel: dict[int, list[Any]] = {}
    for ci in summary.chunk_indexes:
        for cid in ci.message_index_offsets:
            by_channel.setdefault(cid, []).append(ci)
    stamped = [cid for cid, ch in summary.channels.items()
               if has_leading_stamp(summary.schemas[ch.schema_id].data.decode())]
    stamped.sort(key=lambda c: (summary.channels[c].topic != "/clock", c))
    chunk_cache: dict[int, list[Any]] = {}

    def messages_of(ci: Any, cid: int) -> list[Any]:
        if ci.chunk_start_offset not in chunk_cache:
            reader._stream.seek(ci.chunk_start_offset + 1 + 8)
            from mcap.data_stream import ReadDataStream
            from mcap.records import Chunk

            chunk = Chunk.read(ReadDataStream(reader._stream))
            chunk_cache[ci.chunk_start_offset] = breakup_chunk(chunk, validate_crc=True)
        return [r for r in chunk_cache[ci.chunk_start_offset]
                if getattr(r, "channel_id", None) == cid and hasattr(r, "log_time")]

    def extreme(chunks: list[Any], cid: int, last: bool) -> Any:
        """The channel's first (or last) message by log time. A chunk's time range covers
        every channel in it (references run 0.1 s ahead of /clock in a lockstep log), so
        the chunk with the latest end need not hold the channel's latest message: read the
        chunks from the latest end down, and stop at one that ends before the best found
        (from the earliest start up, for the first)."""
        order = sorted(chunks, key=(lambda c: -c.message_end_time) if last
                       else (lambda c: c.message_start_time))
        best = None
        for ci in order:
            if best is not None and (ci.message_end_time < best.log_time if last
                                     else ci.message_start_time > best.log_time):
                break
            for m in messages_of(ci, cid):
                if best is None or (m.log_time > best.log_time if last
                                    else m.log_time < best.log_time):
                    best = m
        return best

    for cid, chunks in by_channel.items():
        topic = topics[summary.channels[cid].topic]
        first_msg, last_msg = extreme(chunks, cid, last=False), extreme(chunks, cid, last=True)
        if first_msg is None or last_msg is None:
            continue
        lo, hi = first_msg.log_time, last_msg.log_time
        topic.first_log_ns = lo if topic.first_log_ns is None else min(topic.first_log_ns, lo)
        topic.last_log_ns = hi if topic.last_log_ns is None else max(topic.last_log_ns, hi)
        if stamped and cid == stamped[0]:
            sim.append((stamp_ns(first_msg.data), stamp_ns(last_msg.data),
                        summary.channels[cid].topic))


def _scan_summary(paths: LogPaths, problem: str) -> LogSummary:
    """Info of a cut-off log: a full tolerant scan of its MCAP files (what recover saves)."""
    topics: dict[str, TopicInfo] = {}
    sim: dict[str, list[int]] = {}
    timelines: set[str] = set()
    files = []
    for file in paths.mcap_files:
        files.append(file.name)
        try:
            scan = scan_mcap(file)
        except BagError as exc:
            raise LogError(str(exc)) from None
        if TIMELINE_KEY in scan.metadata:
            timelines.add(str(scan.metadata[TIMELINE_KEY].get("log_time")))
        for m in scan.messages:
            ch = scan.channels.get(m.channel_id)
            if ch is None:
                continue
            schema = scan.schemas.get(ch.schema_id)
            t = topics.setdefault(ch.topic, TopicInfo(ch.topic, schema.name if schema else "", 0))
            t.count += 1
            t.first_log_ns = m.log_time_ns if t.first_log_ns is None else min(t.first_log_ns,
                                                                            m.log_time_ns)
            t.last_log_ns = m.log_time_ns if t.last_log_ns is None else max(t.last_log_ns,
                                                                          m.log_time_ns)
            if schema is not None and len(m.data) >= 12 and (
                    ch.topic == "/clock" or has_leading_stamp(schema.data.decode())):
                s = stamp_ns(m.data)
                span = sim.setdefault(ch.topic, [s, s])
                span[0], span[1] = min(span[0], s), max(span[1], s)
    firsts = [t.first_log_ns for t in topics.values() if t.first_log_ns is not None]
    lasts = [t.last_log_ns for t in topics.values() if t.last_log_ns is not None]
    out = LogSummary(paths, False, topics, sum(t.count for t in topics.values()),
                     min(firsts, default=0), max(lasts, default=0), files=files,
                     problem=problem)
    if sim:
        src = "/clock" if "/clock" in sim else sorted(sim)[0]
        out.sim_start_ns, out.sim_end_ns, out.sim_source = sim[src][0], sim[src][1], src
    out.timeline = _one_timeline(timelines, paths)
    return out


def log_info(path: str | os.PathLike[str] | LogPaths, *,
             verify_crc: bool = True) -> LogSummary:
    """``attitude-log info``: a finished log from its MCAP summary (a bag's checked against
    its metadata.yaml); a log whose recorder was cut off (a bag folder without
    metadata.yaml, or a file without a summary) from a tolerant scan, marked incomplete.
    LogError for anything else."""
    paths = resolve_log(path)
    if paths.file is not None and _cut_off(paths.file):
        return _scan_summary(paths, _cut_off_problem(paths.file))
    if paths.file is None and not paths.has_metadata:
        return _scan_summary(paths, f"no {METADATA_FILE}: the recording was cut off "
                                    "(`attitude-log recover` salvages it)")
    try:
        check_log(paths, verify_crc=verify_crc)
    except LogError as exc:
        if "no MCAP summary" in str(exc):
            return _scan_summary(paths, str(exc))
        raise
    summ = _summary_of(paths)
    summ.torque_unmatched = _last_count(paths, summ, UNMATCHED_COUNTERS)
    return summ


UNMATCHED_COUNTERS = (("/plant/truth", "n_rejected_unmatched"),
                      ("/hil/link_health", "torque_unmatched"))


def _last_count(paths: LogPaths, summ: LogSummary,
                counters: Sequence[tuple[str, str]]) -> int | None:
    """The value of the first of ``counters`` (topic, field) whose topic the log has, in
    that topic's last message (a cumulative count); None when none has one."""
    for topic, name in counters:
        info = summ.topics.get(topic)
        if info is None or info.last_log_ns is None:
            continue
        last: tuple[str, str, bytes] | None = None
        for file in paths.files():
            with open(file, "rb") as stream:
                reader = open_reader(file, stream)
                for schema, _ch, message in reader.iter_messages(
                        topics=[topic], starting_at=info.last_log_ns):
                    if schema is not None:
                        last = (schema.name, schema.data.decode("utf-8"), message.data)
        if last is None or name not in last[1]:
            continue
        return int(decode_columns(last[0], last[1], [last[2]], [name])[name][-1])
    return None
