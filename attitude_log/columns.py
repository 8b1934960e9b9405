"""Opening logs for ``attitude-log``: path resolution, checks, the summary, fast column decoding.

A *log* is a rosbag2-layout bag folder (``metadata.yaml`` + MCAP, see ``docs/logs.md``); the
tools also accept the run folder around it (``runs/<name>/`` with ``bag/``) and a single
``.mcap`` file, which means exactly that file (``resolve_log``). Everything here
turns a bad input into a ``LogError`` with one clear sentence, never writes, and reads only
what it needs: ``info`` reads the MCAP summary and two chunks; the report decodes numeric
fields of whole topics with numpy straight from the CDR bytes (``decode_columns``).
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import yaml

from attitude_common import msg_types
from attitude_log.reader import bag_files, open_ros2_mcap, read_metadata
from attitude_log.salvage import MCAP_MAGIC, decompress, scan_mcap
from attitude_log.schema import (
    METADATA_FILE,
    TIMELINE_KEY,
    TIMELINE_RECEPTION,
    TIMELINE_SIM,
    TIMELINES,
    BagError,
)

CDR_HEADER_BYTES = 4     # encapsulation header before the CDR payload
_CDR_LE = 0x01           # encapsulation id low byte: CDR little endian


class LogError(ValueError):
    """A log cannot be used as asked; the message names the path and the reason."""


@dataclass(frozen=True)
class LogPaths:
    """Where a log lives and which MCAP files it is.

    ``file`` is None for a bag: a bag folder (metadata.yaml + MCAP, or a cut-off one with
    MCAP only), also when it was named by its one MCAP file. ``file`` is set when one MCAP
    file was named that is not a whole bag described by metadata.yaml (a file on its own, or
    one of several): then that file, and only it, is the log, read from its own MCAP
    summary. ``bag_dir`` is the folder holding the log; ``run_dir`` the run folder around
    it, when the log is that run's recording."""

    bag_dir: Path
    run_dir: Path | None
    file: Path | None = None

    @property
    def where(self) -> Path:
        """The path that names this log in messages: the file, else the bag folder."""
        return self.file if self.file is not None else self.bag_dir

    @property
    def has_metadata(self) -> bool:
        """True when metadata.yaml describes this log (a bag folder that has one)."""
        return self.file is None and (self.bag_dir / METADATA_FILE).is_file()

    def files(self) -> list[Path]:
        """The MCAP files of a finished log, in recording order: the named file, or those
        metadata.yaml lists. LogError when a bag's metadata.yaml cannot be used."""
        if self.file is not None:
            return [self.file]
        try:
            return bag_files(self.bag_dir)
        except BagError as exc:
            raise LogError(str(exc)) from None

    @property
    def mcap_files(self) -> list[Path]:
        """The MCAP files to scan or salvage: the named file; for a bag folder, those its
        metadata.yaml lists when it can be read, else every ``*.mcap`` in the folder (a
        recording cut off before writing metadata.yaml)."""
        if self.file is not None:
            return [self.file]
        try:
            return bag_files(self.bag_dir)
        except BagError:
            return sorted(self.bag_dir.glob("*.mcap"))

    @property
    def in_bag_folder(self) -> bool:
        """True when the folder holding the log is a bag folder (the log's own, one with a
        metadata.yaml, or a run's): outputs never go into it."""
        return self.file is None or (self.bag_dir / METADATA_FILE).is_file() \
            or self.run_dir is not None or _run_of(self.bag_dir) is not None

    def inside_input(self, out: str | os.PathLike[str]) -> bool:
        """True when writing to ``out`` would write into the input: the named file, or into
        a bag folder holding the log."""
        out = Path(out).absolute()
        if self.file is not None and out == self.file:
            return True
        return self.in_bag_folder and (out == self.bag_dir or self.bag_dir in out.parents)

    def default_output(self, kind: str) -> Path:
        """Where an output ``kind`` ("report", "resim", "recovered") goes by default. A bag:
        ``<run>/<kind>`` (or ``<kind>`` beside the bag folder), ``<bag>_recovered``. A single
        file: ``<run>/<kind>`` when it is part of a run's bag, else ``<stem>_<kind>`` beside
        the file, or beside its folder when that is a bag folder; ``<stem>_recovered``."""
        if self.file is None:
            if kind == "recovered":
                return self.bag_dir.with_name(f"{self.bag_dir.name}_recovered")
            return (self.run_dir or self.bag_dir.parent) / kind
        if self.run_dir is not None and kind != "recovered":
            return self.run_dir / kind
        home = self.bag_dir.parent if self.in_bag_folder else self.bag_dir
        return home / f"{self.file.stem}_{kind}"


def _listed_files(folder: Path) -> list[str] | None:
    """The file names metadata.yaml of ``folder`` lists, or None when it has none or it
    cannot be read (then it describes nothing)."""
    try:
        info = read_metadata(folder)
    except BagError:
        return None
    return [Path(str(f)).name for f in info.get("relative_file_paths") or []]


def _run_of(bag_dir: Path) -> Path | None:
    return bag_dir.parent.absolute() if (bag_dir.parent / "config.yaml").is_file() else None


def resolve_log(path: str | os.PathLike[str] | LogPaths) -> LogPaths:
    """What ``path`` names (a ``LogPaths`` is returned as it is):

    - a bag folder, or a run folder with ``bag/``: that bag (the files its metadata.yaml
      lists; without metadata.yaml, a cut-off recording: every ``*.mcap`` in it);
    - an ``.mcap`` file: exactly that file. When it is the one file the folder's
      metadata.yaml lists, it is that bag (same as naming the folder); otherwise (no
      metadata.yaml, an unreadable one, or one listing other or more files) the file alone,
      from its own summary. It belongs to the run around the folder only when it is part of
      that run's bag (listed in metadata.yaml, or the only MCAP of a folder without one).

    LogError naming the path when there is no log there."""
    if isinstance(path, LogPaths):
        return path
    p = Path(path).expanduser()
    if not p.exists():
        raise LogError(f"no log at {p}: it does not exist")
    if p.is_file():
        if p.suffix != ".mcap":
            raise LogError(f"{p} is not a log (expected a bag folder, a run folder or an "
                           ".mcap file)")
        folder = p.parent.absolute()
        listed = _listed_files(folder)
        if listed == [p.name]:
            return LogPaths(folder, _run_of(folder))
        if listed is not None:
            in_bag = p.name in listed
        else:
            in_bag = not (folder / METADATA_FILE).exists() and [
                f.name for f in folder.glob("*.mcap")] == [p.name]
        return LogPaths(folder, _run_of(folder) if in_bag else None, p.absolute())
    if not (p / METADATA_FILE).is_file() and not any(p.glob("*.mcap")) \
            and (p / "bag").is_dir():
        p = p / "bag"
    if not (p / METADATA_FILE).is_file() and not any(p.glob("*.mcap")):
        raise LogError(f"no log in {p}: no {METADATA_FILE}, no .mcap file and no bag/ "
                       "folder")
    return LogPaths(p.absolute(), _run_of(p))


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


# --------------------------------------------------------------------------- checks


def _open_reader(file: Path, stream: IO[bytes]) -> Any:
    try:
        return open_ros2_mcap(file, stream)
    except BagError as exc:
        raise LogError(str(exc)) from None


def _chunks_intact(file: Path, summary: Any) -> bool:
    """Check every chunk's CRC (uncompressed data) via the summary's chunk index: catches
    bytes damaged inside chunks (the files carry no data-section CRC). About 0.5 s per
    300 MB of messages."""
    with open(file, "rb") as f:
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset)
            rec = f.read(ci.chunk_length)
            if len(rec) != ci.chunk_length or rec[0] != 0x06:
                return False
            size = int.from_bytes(rec[25:33], "little")
            crc = int.from_bytes(rec[33:37], "little")
            clen = int.from_bytes(rec[37:41], "little")
            comp = rec[41:41 + clen].decode("utf-8", "replace")
            rlen = int.from_bytes(rec[41 + clen:49 + clen], "little")
            body = rec[49 + clen:49 + clen + rlen]
            try:
                raw = decompress(comp, body, size)
            except Exception:  # any decoder failure means a damaged chunk
                return False
            if len(raw) != size or (crc and zlib.crc32(raw) != crc):
                return False
    return True


def _cut_off(file: Path) -> bool:
    """True for an MCAP file whose writer never finished it: it starts with the MCAP magic
    but does not end with it (no footer, so no summary: a recorder that died)."""
    magic = MCAP_MAGIC
    try:
        with open(file, "rb") as f:
            head = f.read(len(magic))
            size = f.seek(0, os.SEEK_END)
            if size < 2 * len(magic):
                return head == magic
            f.seek(size - len(magic))
            return head == magic and f.read(len(magic)) != magic
    except OSError as exc:
        raise LogError(f"cannot read {file}: {exc.strerror or exc}") from None


def _cut_off_problem(file: Path) -> str:
    return (f"{file} has no MCAP summary: the recording was cut off "
            "(`attitude-log recover` salvages it)")


def _check_files(files: Sequence[Path], verify_crc: bool) -> tuple[dict[str, int],
                                                                  dict[str, str]]:
    """({topic: messages}, {topic: type}) of finished MCAP files, from their summaries, with
    every chunk's CRC checked when ``verify_crc``; LogError naming the first bad file."""
    file_counts: dict[str, int] = {}
    file_types: dict[str, str] = {}
    for file in files:
        with open(file, "rb") as stream:
            summary = _open_reader(file, stream).get_summary()
        if verify_crc and not _chunks_intact(file, summary):
            raise LogError(f"{file} is corrupted: a chunk fails its CRC "
                           "(`attitude-log recover` saves the intact chunks)")
        if summary.statistics is None:
            raise LogError(f"{file} has no statistics in its summary; cannot check it")
        for cid, n in summary.statistics.channel_message_counts.items():
            channel = summary.channels[cid]
            file_counts[channel.topic] = file_counts.get(channel.topic, 0) + int(n)
            file_types[channel.topic] = summary.schemas[channel.schema_id].name
    return file_counts, file_types


def check_log(paths: LogPaths, *, verify_crc: bool = True) -> dict[str, Any]:
    """The metadata of a finished bag, checked against its MCAP files (topics, counts) and,
    with ``verify_crc``, every chunk's CRC; LogError naming the first problem. A single
    file (``paths.file``) is checked on its own (a finished ROS 2 MCAP with statistics,
    intact chunks) and gives ``{}``: no metadata.yaml describes it."""
    if paths.file is not None:
        if _cut_off(paths.file):
            raise LogError(_cut_off_problem(paths.file))
        _check_files([paths.file], verify_crc)
        return {}
    try:
        info = read_metadata(paths.bag_dir)
    except BagError as exc:
        raise LogError(str(exc)) from None
    meta_counts = {t["topic_metadata"]["name"]: int(t["message_count"])
                   for t in info.get("topics_with_message_count") or []}
    meta_types = {t["topic_metadata"]["name"]: t["topic_metadata"]["type"]
                  for t in info.get("topics_with_message_count") or []}
    file_counts, file_types = _check_files(paths.files(), verify_crc)
    nonzero_meta = {k: v for k, v in meta_counts.items() if v}
    if nonzero_meta != file_counts or int(info.get("message_count", -1)) != sum(
            file_counts.values()):
        diff = sorted(set(nonzero_meta) ^ set(file_counts)) or [
            t for t in file_counts if nonzero_meta.get(t) != file_counts[t]]
        topic = diff[0] if diff else "(total)"
        raise LogError(
            f"{paths.bag_dir / METADATA_FILE} disagrees with the MCAP files: {topic} has "
            f"{file_counts.get(topic, sum(file_counts.values()))} messages in the files, "
            f"{nonzero_meta.get(topic, info.get('message_count'))} in metadata.yaml")
    wrong = [t for t in file_types if meta_types.get(t) != file_types[t]]
    if wrong:
        raise LogError(f"{paths.bag_dir / METADATA_FILE} disagrees with the MCAP files: "
                       f"{wrong[0]} is {file_types[wrong[0]]} in the file, "
                       f"{meta_types.get(wrong[0])} in metadata.yaml")
    return info


def open_log(path: str | os.PathLike[str] | LogPaths, *,
             verify_crc: bool = True) -> LogPaths:
    """Resolve and check a finished log (``resolve_log``, ``check_log``); LogError
    otherwise."""
    paths = resolve_log(path)
    check_log(paths, verify_crc=verify_crc)
    return paths


def check_topics(wanted: Iterable[str], available: Iterable[str]) -> list[str]:
    """``wanted`` unchanged if every name is in ``available``; LogError naming the first that
    is not."""
    have = set(available)
    out = list(wanted)
    for name in out:
        if name not in have:
            raise LogError(f"unknown topic {name!r}: the log has {sorted(have)}")
    return out


# --------------------------------------------------------------------------- reading


def stamp_ns(data: bytes | memoryview) -> int:
    """Header stamp [ns] of a CDR message whose first field is a ``builtin_interfaces/Time``
    (``std_msgs/Header`` first, or ``rosgraph_msgs/Clock``)."""
    order = "little" if data[1] == _CDR_LE else "big"
    sec = int.from_bytes(data[4:8], order, signed=True)
    nsec = int.from_bytes(data[8:12], order)
    return sec * 1_000_000_000 + nsec


def has_leading_stamp(schema_text: str) -> bool:
    """True when the type's first field is a Header or a Time (so ``stamp_ns`` applies)."""
    for line in schema_text.splitlines():
        tokens = line.split("#", 1)[0].split()
        if len(tokens) >= 2 and "=" not in line.split("#", 1)[0]:
            return tokens[0] in ("std_msgs/Header", "Header", "builtin_interfaces/Time")
    return False


def iter_raw(paths: LogPaths, topics: Sequence[str] | None = None, *,
             start_ns: int | None = None,
             log_time_order: bool = True) -> Iterator[tuple[str, str, Any]]:
    """(topic, ros type, mcap Message record) of a checked log; damage found on the way
    (a chunk failing its CRC) raises LogError instead of an mcap exception."""
    from mcap.exceptions import McapError

    for file in paths.files():
        with open(file, "rb") as stream:
            reader = _open_reader(file, stream)
            reader._validate_crcs = True  # SeekingReader checks chunk CRCs when set
            try:
                for schema, channel, message in reader.iter_messages(
                        topics=None if topics is None else list(topics), starting_at=start_ns,
                        log_time_order=log_time_order):
                    yield channel.topic, schema.name if schema else "", message
            except (McapError, ValueError, OSError, EOFError, KeyError) as exc:
                raise LogError(f"{file} is damaged: {exc}") from None


def collect_topics(paths: LogPaths, topics: Sequence[str]) -> dict[str, list[bytes]]:
    """The CDR bytes of every message of ``topics``, in file order, per topic."""
    out: dict[str, list[bytes]] = {t: [] for t in topics}
    for topic, _type, message in iter_raw(paths, topics, log_time_order=False):
        out[topic].append(message.data)
    return out


# --------------------------------------------------------------------------- info


def _summary_of(paths: LogPaths) -> LogSummary:
    topics: dict[str, TopicInfo] = {}
    files = []
    start, end = None, None
    sim: list[tuple[int, int, str]] = []
    timelines: set[str] = set()
    for file in paths.files():
        files.append(file.name)
        with open(file, "rb") as stream:
            reader = _open_reader(file, stream)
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


#: (topic, field) of the plant-side count of torques answering no sample it published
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
                reader = _open_reader(file, stream)
                for schema, _ch, message in reader.iter_messages(
                        topics=[topic], starting_at=info.last_log_ns):
                    if schema is not None:
                        last = (schema.name, schema.data.decode("utf-8"), message.data)
        if last is None or name not in last[1]:
            continue
        return int(decode_columns(last[0], last[1], [last[2]], [name])[name][-1])
    return None


# --------------------------------------------------------------------------- columns

_PRIM = msg_types.PRIMITIVES


def column_layout(ros_type: str, schema_text: str) -> tuple[msg_types.Field, ...]:
    """The flat field list of ``ros_type`` in CDR order, from its schema text
    (``msg_types.layout_from_definition``, the layout the hot-path codecs share)."""
    try:
        return msg_types.layout_from_definition(ros_type, schema_text)
    except msg_types.MessageTypeError as exc:
        raise LogError(str(exc)) from None


def _gather(buf: np.ndarray, pos: np.ndarray, width: int, count: int, dtype: str,
            ends: np.ndarray) -> np.ndarray:
    if np.any(pos + width * count > ends):
        raise LogError("a message is shorter than its type: the log is damaged")
    out = np.empty((len(pos), count), dtype=dtype)
    offsets = np.arange(width)
    for i in range(count):   # one element at a time keeps the index array small
        out[:, i] = buf[pos[:, None] + (i * width + offsets)].view(dtype)[:, 0]
    return out


def decode_columns(ros_type: str, schema_text: str, datas: Sequence[bytes],
                   wanted: Iterable[str]) -> dict[str, np.ndarray]:
    """Numeric fields ``wanted`` (dotted paths; a fixed array by its own name) of every
    message in ``datas``, vectorized over the messages: shape (n,) or (n, k). Strings and
    variable arrays are stepped over per message (their lengths differ), so the result is
    exactly what a CDR deserializer gives. Little-endian CDR only (what DDS sends here)."""
    want = set(wanted)
    n = len(datas)
    layout = column_layout(ros_type, schema_text)
    missing = want - {f.path for f in layout}
    if missing:
        raise LogError(f"{ros_type} has no field {sorted(missing)[0]!r}")
    out: dict[str, np.ndarray] = {}
    if n == 0:
        for f in layout:
            if f.path in want:
                out[f.path] = np.zeros((0,) if f.count == 1 else (0, f.count),
                                       dtype=_PRIM[f.kind])
        return out
    lengths = np.fromiter((len(d) for d in datas), dtype=np.int64, count=n)
    buf = np.frombuffer(b"".join(datas), dtype=np.uint8)
    starts = np.concatenate(([0], np.cumsum(lengths)[:-1]))
    ends = starts + lengths
    if np.any(lengths < CDR_HEADER_BYTES) or np.any(buf[starts + 1] != _CDR_LE):
        raise LogError(f"{ros_type}: not little-endian CDR (or a message is empty)")
    origin = starts + CDR_HEADER_BYTES
    rel = np.zeros(n, dtype=np.int64)   # position relative to the CDR origin

    def align(size: int) -> None:
        nonlocal rel
        rel = (rel + size - 1) // size * size

    for f in layout:
        if f.kind == "string":
            align(4)
            length = _gather(buf, origin + rel, 4, 1, "<u4", ends)[:, 0].astype(np.int64)
            rel = rel + 4 + length
        elif f.kind.startswith("seq:"):
            align(4)
            count = _gather(buf, origin + rel, 4, 1, "<u4", ends)[:, 0].astype(np.int64)
            rel = rel + 4
            width = np.dtype(_PRIM[f.kind[4:]]).itemsize
            if np.any(count):
                align(width)
            rel = rel + count * width
        else:
            dtype = "<" + _PRIM[f.kind]
            width = np.dtype(dtype).itemsize
            align(width)
            if f.path in want:
                col = _gather(buf, origin + rel, width, f.count, dtype, ends)
                out[f.path] = col[:, 0].copy() if f.count == 1 else col.copy()
            rel = rel + width * f.count
    if np.any(origin + rel > ends):
        raise LogError(f"{ros_type}: a message is shorter than its type: the log is damaged")
    return out


def stamps_of(cols: dict[str, np.ndarray], prefix: str = "header.stamp") -> np.ndarray:
    """int64 ns stamps from decoded ``<prefix>.sec`` / ``.nanosec`` columns."""
    return cols[f"{prefix}.sec"].astype(np.int64) * 1_000_000_000 + cols[
        f"{prefix}.nanosec"].astype(np.int64)


def read_yaml(path: Path) -> Any:
    """A YAML file's content; LogError naming it when it cannot be read."""
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError, UnicodeDecodeError) as exc:
        raise LogError(f"cannot read {path}: {exc}") from None
