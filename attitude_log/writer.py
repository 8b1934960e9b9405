"""Writes rosbag2-layout bags: one MCAP file (``ros2`` profile) plus ``metadata.yaml``.

Library only (no rclpy): the recorder node writes through ``BagWriter``; so do ``attitude-log
recover`` and ``resim``. The format is ``attitude_log.schema``'s; ``ros2 bag``, rosbags,
mcap-ros2-support and Foxglove read the result.

Crash safety: ``BagWriter`` closes the open chunk and hands everything to the OS once the oldest
message not yet on disk was received ``flush_period_s`` ago, so a writer killed with SIGKILL
leaves every message received longer ago than that, and already written, in complete,
CRC-checked chunks (what was still queued before the writer is the recorder's business: see
``attitude_log.recorder_node``). Cut-off files: a chunk also closes before its messages' log
times would span more than ``chunk_span_s`` (default: ``flush_period_s``), so a file cut at
any byte loses, to any reader, only the chunk the cut splits: at most that much log time.
A lockstep log's log times are sim time, and one wall flush period holds seconds of it.
``metadata.yaml`` is written only by a clean ``close()``
(after the MCAP summary and footer), so its absence marks a recording that was cut off.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml

from attitude_log.schema import (
    COMPRESSIONS,
    MCAP_PROFILE,
    MESSAGE_ENCODING,
    METADATA_FILE,
    ROS_DISTRO,
    ROSBAG2_METADATA_VERSION,
    SCHEMA_ENCODING,
    STORAGE_ID,
    TIMELINE_KEY,
    TIMELINES,
    BagError,
    message_definition_text,
    type_description_hash,
)


def _yaml(data: Any) -> str:
    return yaml.safe_dump(data, default_flow_style=False, sort_keys=False, allow_unicode=True)


def flush_to_os(writer: Any, stream: IO[bytes]) -> None:
    """Close the MCAP writer's open chunk (with its message indexes) and hand every byte to the
    OS, so the data survives a SIGKILL of this process (not a power cut: no fsync).

    ``mcap.writer.Writer.flush()`` (mcap >= 1.2) does exactly this; the stream flush is repeated
    to not depend on it flushing a stream we opened.
    """
    writer.flush()
    stream.flush()


class SpilledChunkIndex:
    """The MCAP writer's list of chunk indexes, kept on disk instead of in memory.

    ``mcap.writer.Writer`` keeps one ChunkIndex object per chunk until ``finish`` writes
    them into the summary: ~470 bytes of Python objects a chunk, measured with tracemalloc,
    and a recorder that flushes four times a second closes 14,400 chunks an hour (the
    recorder's RSS grew 17-20 MB/h in 40-minute soaks, issue #31). Here each index is
    serialized as its MCAP record into a spill file beside the log as the chunk closes, and
    read back one at a time at ``finish``: the memory stays flat however long the run. The
    spill file goes at close; a recorder killed leaves it (``attitude-log recover`` builds
    the indexes from the chunks, never from it).

    It stands in for the writer's private list (``_Writer__chunk_indices``: ``append`` and
    iteration are all the writer does with it); ``test_record_ledger`` checks that the
    installed mcap still has that attribute and writes the same summary through it.
    """

    def __init__(self, path: Path) -> None:
        from mcap.data_stream import RecordBuilder

        self.path = path
        self._file: IO[bytes] = open(path, "w+b")  # noqa: SIM115 (closed in close())
        self._builder = RecordBuilder()
        self.count = 0

    def append(self, index: Any) -> None:
        builder = self._builder
        index.write(builder)
        self._file.write(builder.end())
        self.count += 1

    def __len__(self) -> int:
        return self.count

    def __iter__(self) -> Any:
        from mcap.data_stream import ReadDataStream
        from mcap.records import ChunkIndex

        self._file.flush()
        self._file.seek(0)
        stream = ReadDataStream(self._file)
        for _ in range(self.count):
            stream.read1()        # opcode
            stream.read8()        # record length
            yield ChunkIndex.read(stream)
        self._file.seek(0, os.SEEK_END)

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()
        self.path.unlink(missing_ok=True)


def spill_chunk_indexes(writer: Any, path: Path) -> SpilledChunkIndex:
    """Put a ``SpilledChunkIndex`` at ``path`` in place of ``writer``'s chunk-index list
    (before its first chunk). BagError when the installed mcap has no such list."""
    attr = "_Writer__chunk_indices"
    if not isinstance(getattr(writer, attr, None), list) or getattr(writer, attr):
        raise BagError(f"mcap.writer.Writer has no empty {attr} list (mcap upgraded?): the "
                       f"chunk indexes cannot be kept on disk")
    spilled = SpilledChunkIndex(path)
    setattr(writer, attr, spilled)
    return spilled


@dataclass
class _Topic:
    name: str
    ros_type: str
    channel_id: int
    offered_qos_profiles: list[dict[str, Any]]
    type_description_hash: str
    message_count: int = 0


@dataclass
class _Stats:
    message_count: int = 0
    first_log_time_ns: int | None = None
    last_log_time_ns: int | None = None
    topics: dict[str, _Topic] = field(default_factory=dict)


class BagWriter:
    """Writes one rosbag2-layout bag folder: ``<dir>/<dir name>_0.mcap`` and, at ``close()``,
    ``<dir>/metadata.yaml``.

    Use as a context manager (the bag is closed, summary and metadata written, when the block
    ends, also on an exception); it is never closed by garbage collection. The folder must
    not exist or be empty. Not thread-safe: call it from one thread.
    """

    def __init__(self, path: str | os.PathLike[str], *, chunk_size_bytes: int = 1024 * 1024,
                 compression: str = "zstd", flush_period_s: float = 0.5,
                 chunk_span_s: float | None = None, timeline: str | None = None,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        """``chunk_size_bytes``: uncompressed size [bytes] at which a chunk is closed early;
        ``flush_period_s``: longest time [s] a written message stays in memory only;
        ``chunk_span_s``: most log time [s] one chunk's messages span (None: the flush
        period; 0: no bound, chunks close only by size and flushes);
        ``timeline``: which clock the log times are on (``schema.TIMELINES``), stored in an
        MCAP metadata record at the start and in metadata.yaml's custom_data; None: unsaid;
        ``monotonic``: the clock [s] for the flush period (injectable for tests)."""
        from mcap.writer import CompressionType, Writer

        if compression not in COMPRESSIONS:
            raise BagError(f"compression {compression!r} is not one of {COMPRESSIONS}")
        if not 0 < flush_period_s <= 1.0:
            raise BagError(f"flush_period_s must be in (0, 1] s, got {flush_period_s}")
        if chunk_size_bytes < 1:
            raise BagError(f"chunk_size_bytes must be positive, got {chunk_size_bytes}")
        span_s = flush_period_s if chunk_span_s is None else float(chunk_span_s)
        if not 0 <= span_s <= 60.0:
            raise BagError(f"chunk_span_s must be in [0, 60] s, got {chunk_span_s}")
        if timeline is not None and timeline not in TIMELINES:
            raise BagError(f"timeline {timeline!r} is not one of {TIMELINES}")
        self.path = Path(path).absolute()
        check_output_dir(self.path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.mcap_path = self.path / f"{self.path.name}_0.mcap"
        self._stream: IO[bytes] = open(self.mcap_path, "xb")  # noqa: SIM115 (closed in close())
        self._writer = Writer(self._stream, chunk_size=chunk_size_bytes,
                              compression={"zstd": CompressionType.ZSTD,
                                           "lz4": CompressionType.LZ4,
                                           "none": CompressionType.NONE}[compression])
        # the chunk indexes on disk until the summary (SpilledChunkIndex: flat memory)
        self._chunk_index = spill_chunk_indexes(self._writer,
                                                self.path / f".{self.mcap_path.name}.index")
        self._writer.start(profile=MCAP_PROFILE, library="attitude_stack attitude_log.writer")
        self.custom_data: dict[str, str] = {}  # metadata.yaml custom_data (rosbag2 v9)
        self.timeline = timeline
        if timeline is not None:   # before any chunk: a cut-off file still says it
            self._writer.add_metadata(TIMELINE_KEY, {"log_time": timeline})
            self.custom_data[TIMELINE_KEY] = timeline
        self._chunk_span_ns = round(span_s * 1e9)
        self._chunk_lo_ns = self._chunk_hi_ns = 0   # log-time range of the open chunk [ns]
        self._chunk_open = False
        self._span_closes = 0
        self._schemas: dict[str, int] = {}
        self._stats = _Stats()
        self._flush_period_s = flush_period_s
        self._monotonic = monotonic
        self._oldest_pending_s = 0.0   # reception time [s, monotonic] of the oldest unflushed
        self._pending = 0
        self._flushes = 0
        self._closed = False
        flush_to_os(self._writer, self._stream)

    # -- context manager
    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- properties
    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._stats.message_count

    @property
    def topic_counts(self) -> dict[str, int]:
        """Messages written so far, per topic that has a channel."""
        return {name: t.message_count for name, t in self._stats.topics.items()}

    @property
    def closed(self) -> bool:
        return self._closed

    def has_topic(self, topic: str) -> bool:
        return topic in self._stats.topics

    # -- writing
    def add_topic(self, topic: str, ros_type: str, *,
                  offered_qos_profiles: Sequence[Mapping[str, Any]] = (),
                  type_hash: str | None = None, definition: str | None = None) -> None:
        """Register ``topic`` (schema once per type, one channel per topic) before its first
        message. ``offered_qos_profiles``: ``qos_dict()`` values of the publishers;
        ``type_hash``: RIHS01 string (default: from the installed type description);
        ``definition``: schema text (default: built from the installed .msg files; a log
        rewritten by ``attitude-log recover`` keeps the text it was recorded with)."""
        self._check_open()
        if topic in self._stats.topics:
            known = self._stats.topics[topic].ros_type
            if known != ros_type:
                raise BagError(f"topic {topic} already has type {known}, not {ros_type}")
            return
        schema_id = self._schemas.get(ros_type)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                name=ros_type, encoding=SCHEMA_ENCODING,
                data=(message_definition_text(ros_type) if definition is None
                      else definition).encode("utf-8"))
            self._schemas[ros_type] = schema_id
        qos = [dict(q) for q in offered_qos_profiles]
        digest = type_description_hash(ros_type) if type_hash is None else type_hash
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=schema_id,
            metadata={"offered_qos_profiles": _yaml(qos).strip() if qos else "",
                      "topic_type_hash": digest})
        self._stats.topics[topic] = _Topic(topic, ros_type, channel_id, qos, digest)

    def write(self, topic: str, ros_type: str, data: bytes, log_time_ns: int,
              publish_time_ns: int, sequence: int = 0, received_s: float | None = None) -> None:
        """Append one CDR message; ``log_time_ns``: its time on the log's timeline [ns]
        (reception time since the Unix epoch, or sim time: ``timeline``),
        ``publish_time_ns``: the publisher's send time [ns]; ``sequence``: publisher's counter
        (kept modulo 2**32); ``received_s``: when the message reached this process, on the
        writer's monotonic clock [s] (default: now). Registers the topic with defaults on its
        first message. Flushes to the OS once the oldest unflushed message was received
        ``flush_period_s`` ago, so a message that waited in a queue is not kept in memory
        for a whole period more."""
        self._check_open()
        entry = self._stats.topics.get(topic)
        if entry is None:
            self.add_topic(topic, ros_type)
            entry = self._stats.topics[topic]
        elif entry.ros_type != ros_type:
            raise BagError(f"topic {topic} has type {entry.ros_type}, not {ros_type}")
        t_ns = int(log_time_ns)
        if not self._chunk_open:
            self._chunk_lo_ns = self._chunk_hi_ns = t_ns
            self._chunk_open = True
        else:
            lo, hi = min(self._chunk_lo_ns, t_ns), max(self._chunk_hi_ns, t_ns)
            if self._chunk_span_ns and hi - lo > self._chunk_span_ns:
                # close the chunk before this message would stretch it past the bound (an
                # OS write, not a flush: the flush rule and its count stay on wall time)
                flush_to_os(self._writer, self._stream)
                self._span_closes += 1
                lo = hi = t_ns
            self._chunk_lo_ns, self._chunk_hi_ns = lo, hi
        self._writer.add_message(channel_id=entry.channel_id, log_time=int(log_time_ns),
                                 data=bytes(data), publish_time=int(publish_time_ns),
                                 sequence=int(sequence) & 0xFFFFFFFF)
        entry.message_count += 1
        stats = self._stats
        stats.message_count += 1
        if stats.first_log_time_ns is None or log_time_ns < stats.first_log_time_ns:
            stats.first_log_time_ns = int(log_time_ns)
        if stats.last_log_time_ns is None or log_time_ns > stats.last_log_time_ns:
            stats.last_log_time_ns = int(log_time_ns)
        now = self._monotonic()
        if not self._pending:
            self._oldest_pending_s = now if received_s is None else min(received_s, now)
        self._pending += 1
        if now - self._oldest_pending_s >= self._flush_period_s:
            self.flush()

    @property
    def flush_due(self) -> bool:
        """True when the oldest unflushed message was received ``flush_period_s`` ago."""
        return bool(self._pending) and \
            self._monotonic() - self._oldest_pending_s >= self._flush_period_s

    def flush_if_due(self) -> bool:
        """``flush()`` when ``flush_due`` (call it from idle loops); True if it flushed."""
        if self.flush_due:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Put every message written so far into complete chunks on disk (OS level); cheap
        when nothing is pending."""
        self._check_open()
        if self._pending:
            flush_to_os(self._writer, self._stream)
            self._pending = 0
            self._flushes += 1
            self._chunk_open = False

    @property
    def flush_count(self) -> int:
        """Times data was handed to the OS (``flush()`` calls with something pending)."""
        return self._flushes

    @property
    def span_closes(self) -> int:
        """Chunks closed because their log-time span reached ``chunk_span_s``."""
        return self._span_closes

    def close(self) -> None:
        """Finish the MCAP (chunk, rosbag2 metadata record, summary, footer), then write
        metadata.yaml atomically. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            info = self.metadata()
            self._writer.add_metadata("rosbag2", {"serialized_metadata": _yaml(info)})
            self._writer.finish()
        finally:
            self._stream.close()
            self._chunk_index.close()
        tmp = self.path / (METADATA_FILE + ".tmp")
        tmp.write_text(_yaml({"rosbag2_bagfile_information": info}), encoding="utf-8")
        tmp.replace(self.path / METADATA_FILE)

    def metadata(self) -> dict[str, Any]:
        """The ``rosbag2_bagfile_information`` mapping for what was written so far."""
        stats = self._stats
        start = stats.first_log_time_ns or 0
        duration = (stats.last_log_time_ns - start) if stats.last_log_time_ns else 0
        name = self.mcap_path.name
        return {
            "version": ROSBAG2_METADATA_VERSION,
            "storage_identifier": STORAGE_ID,
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": stats.message_count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.ros_type,
                                    "serialization_format": MESSAGE_ENCODING,
                                    "offered_qos_profiles": t.offered_qos_profiles,
                                    "type_description_hash": t.type_description_hash},
                 "message_count": t.message_count}
                for t in stats.topics.values()],
            "compression_format": "",   # rosbag2 file/message compression: none (MCAP
            "compression_mode": "",     # compresses inside its chunks)
            "relative_file_paths": [name],
            "files": [{"path": name, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration},
                       "message_count": stats.message_count}],
            "custom_data": dict(self.custom_data) or None,
            "ros_distro": ROS_DISTRO,
        }

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"bag {self.path} is closed")


def check_output_dir(path: Path) -> None:
    """BagError unless ``path`` is absent or an empty folder (a bag never overwrites a log)."""
    if path.exists():
        if not path.is_dir():
            raise BagError(f"{path} exists and is not a folder")
        if any(path.iterdir()):
            raise BagError(f"{path} exists and is not empty; refusing to write a bag over it")
