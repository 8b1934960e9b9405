"""rosbag2-layout bags: one MCAP file (``ros2`` profile) plus ``metadata.yaml``, written and read.

Library only (no rclpy): the recorder node writes through ``BagWriter``; the log tools (info,
report, play, resim, recover) and the tests read through ``read_bag``. The on-disk format is
what rosbag2 (Jazzy) writes with its MCAP storage plugin, so ``ros2 bag``, rosbags,
mcap-ros2-support and Foxglove read our logs; ``docs/logs.md`` describes it.

Crash safety: ``BagWriter`` closes the open chunk and hands everything to the OS once the oldest
message not yet on disk was received ``flush_period_s`` ago, so a writer killed with SIGKILL
leaves every message received longer ago than that, and already written, in complete,
CRC-checked chunks (what was still queued before the writer is the recorder's business: see
``attitude_log.recorder_node``). ``metadata.yaml`` is written only by a clean ``close()``
(after the MCAP summary and footer), so its absence marks a recording that was cut off.
"""

from __future__ import annotations

import json
import os
import re
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache, lru_cache
from pathlib import Path
from typing import IO, Any, NamedTuple

import yaml

# rosbag2 in Jazzy (0.26) writes and reads metadata version 9: offered_qos_profiles as a YAML
# list with policy names, type_description_hash (v7+), ros_distro (v8+).
ROSBAG2_METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
STORAGE_ID = "mcap"
MCAP_PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
METADATA_FILE = "metadata.yaml"
DEFINITION_SEPARATOR = "=" * 80
COMPRESSIONS = ("zstd", "lz4", "none")
INFINITE_DURATION_NS = 2**63 - 1   # RMW_DURATION_INFINITE [ns]

# Field types of .msg files that are not messages (rosbag2's list, plus wstring).
_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring"})
_TYPE_NAME = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/(?:(msg|srv|action)/)?([A-Za-z][A-Za-z0-9_]*)$")
_QOS_CHOICES = {
    "history": ("system_default", "keep_last", "keep_all", "unknown"),
    "reliability": ("system_default", "reliable", "best_effort", "unknown", "best_available"),
    "durability": ("system_default", "transient_local", "volatile", "unknown", "best_available"),
    "liveliness": ("system_default", "automatic", "manual_by_topic", "unknown",
                   "best_available"),
}


class BagError(ValueError):
    """A bag cannot be written or read as asked; the message says which path and why."""


# --------------------------------------------------------------------------- schemas


def ament_prefixes() -> list[Path]:
    """Install prefixes to search for interface files: ``$AMENT_PREFIX_PATH``, then this
    interpreter's prefix (the venv, where the ROS wheels install ``share/``)."""
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if Path(sys.prefix) not in prefixes:
        prefixes.append(Path(sys.prefix))
    return prefixes


def _split_type(ros_type: str) -> tuple[str, str, str]:
    """("pkg", "msg", "Type") of "pkg/msg/Type" or "pkg/Type"; BagError otherwise."""
    match = _TYPE_NAME.match(ros_type)
    if match is None:
        raise BagError(f"not a ROS type name: {ros_type!r} (expected pkg/msg/Type)")
    return match[1], match[2] or "msg", match[3]


def interface_file(ros_type: str, suffix: str = ".msg") -> Path:
    """The installed ``share/<pkg>/<msg>/<Type><suffix>`` of ``ros_type``, found like
    ament_index does (first prefix that has the package wins)."""
    pkg, kind, name = _split_type(ros_type)
    searched = []
    for prefix in ament_prefixes():
        marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / pkg
        share = prefix / "share" / pkg
        if marker.exists() or share.is_dir():
            path = share / kind / f"{name}{suffix}"
            if path.is_file():
                return path
            searched.append(str(path))
    raise BagError(f"no {suffix} file for {ros_type!r} (looked in "
                   f"{searched or [str(p / 'share' / pkg) for p in ament_prefixes()]}); "
                   "is its interface package installed?")


def _dependencies(text: str, package: str) -> list[str]:
    """Message types the fields of a .msg text refer to, sorted as rosbag2 does (std::set)."""
    deps = set()
    for line in text.splitlines():
        tokens = line.split()
        if len(tokens) < 2 or tokens[0].startswith("#"):
            continue
        base = tokens[0].split("[", 1)[0].split("<=", 1)[0]
        if base in _PRIMITIVES:
            continue
        deps.add(base if "/" in base else f"{package}/{base}")
    return sorted(deps)


@cache
def message_definition_text(ros_type: str) -> str:
    """Full ``ros2msg`` schema text of ``ros_type``, byte for byte as rosbag2's MCAP plugin
    writes it: the type's .msg text as installed (comments kept), then for every dependency,
    depth first, each once: a newline, 80 '=', ``MSG: pkg/Type`` and that type's .msg text."""
    seen: set[str] = set()

    def expand(name: str, depth: int) -> str:
        if depth > 50:
            raise BagError(f"message definition of {ros_type!r} nests deeper than 50 levels")
        text = interface_file(name).read_text(encoding="utf-8")
        out = text
        for dep in _dependencies(text, _split_type(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out += f"\n{DEFINITION_SEPARATOR}\nMSG: {dep}\n" + expand(dep, depth + 1)
        return out

    return expand(ros_type, 0)


@cache
def type_description_hash(ros_type: str) -> str:
    """RIHS01 hash of ``ros_type`` from its installed type description (``<Type>.json``,
    generated by rosidl since Iron); "" when the package installs none."""
    try:
        path = interface_file(ros_type, ".json")
    except BagError:
        return ""
    pkg, kind, name = _split_type(ros_type)
    full = f"{pkg}/{kind}/{name}"
    for entry in json.loads(path.read_text(encoding="utf-8")).get("type_hashes", []):
        if entry.get("type_name") == full:
            return str(entry.get("hash_string", ""))
    return ""


# --------------------------------------------------------------------------- QoS


def _duration(ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def qos_dict(*, depth: int = 0, history: str = "keep_last", reliability: str = "reliable",
             durability: str = "volatile", liveliness: str = "automatic",
             deadline_ns: int = INFINITE_DURATION_NS, lifespan_ns: int = INFINITE_DURATION_NS,
             liveliness_lease_duration_ns: int = INFINITE_DURATION_NS,
             avoid_ros_namespace_conventions: bool = False) -> dict[str, Any]:
    """One offered QoS profile as metadata version 9 stores it (policy names, durations as
    sec/nsec; depth [messages], durations [ns]). Unknown policy names raise BagError."""
    policies = {"history": history, "reliability": reliability, "durability": durability,
                "liveliness": liveliness}
    for key, value in policies.items():
        if value not in _QOS_CHOICES[key]:
            raise BagError(f"QoS {key} {value!r} is not one of {_QOS_CHOICES[key]}")
    return {
        "history": history, "depth": int(depth), "reliability": reliability,
        "durability": durability, "deadline": _duration(deadline_ns),
        "lifespan": _duration(lifespan_ns), "liveliness": liveliness,
        "liveliness_lease_duration": _duration(liveliness_lease_duration_ns),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }


# --------------------------------------------------------------------------- writing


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
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        """``chunk_size_bytes``: uncompressed size [bytes] at which a chunk is closed early;
        ``flush_period_s``: longest time [s] a written message stays in memory only;
        ``monotonic``: the clock [s] for that period (injectable for tests)."""
        from mcap.writer import CompressionType, Writer

        if compression not in COMPRESSIONS:
            raise BagError(f"compression {compression!r} is not one of {COMPRESSIONS}")
        if not 0 < flush_period_s <= 1.0:
            raise BagError(f"flush_period_s must be in (0, 1] s, got {flush_period_s}")
        if chunk_size_bytes < 1:
            raise BagError(f"chunk_size_bytes must be positive, got {chunk_size_bytes}")
        self.path = Path(path).absolute()
        check_output_dir(self.path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.mcap_path = self.path / f"{self.path.name}_0.mcap"
        self._stream: IO[bytes] = open(self.mcap_path, "xb")  # noqa: SIM115 (closed in close())
        self._writer = Writer(self._stream, chunk_size=chunk_size_bytes,
                              compression={"zstd": CompressionType.ZSTD,
                                           "lz4": CompressionType.LZ4,
                                           "none": CompressionType.NONE}[compression])
        self._writer.start(profile=MCAP_PROFILE, library="attitude_stack attitude_log.bag")
        self._schemas: dict[str, int] = {}
        self._stats = _Stats()
        self._flush_period_s = flush_period_s
        self._monotonic = monotonic
        self._oldest_pending_s = 0.0   # reception time [s, monotonic] of the oldest unflushed
        self._pending = 0
        self._flushes = 0
        self._closed = False
        self.custom_data: dict[str, str] = {}  # metadata.yaml custom_data (rosbag2 v9)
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
        """Append one CDR message; ``log_time_ns``: receive time [ns since the Unix epoch],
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

    @property
    def flush_count(self) -> int:
        """Times data was handed to the OS (``flush()`` calls with something pending)."""
        return self._flushes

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


# --------------------------------------------------------------------------- reading


class BagMessage(NamedTuple):
    """One recorded message: topic, type, CDR bytes and the two MCAP times [ns since epoch]."""

    topic: str
    ros_type: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int


def read_metadata(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` of the bag folder ``path``, checked to be a
    finished rosbag2 MCAP bag; BagError naming the problem otherwise."""
    folder = Path(path)
    if not folder.exists():
        raise BagError(f"no bag at {folder}: the folder does not exist")
    if not folder.is_dir():
        raise BagError(f"{folder} is not a bag folder (a rosbag2 bag is a folder)")
    meta_path = folder / METADATA_FILE
    if not meta_path.is_file():
        raise BagError(f"{folder} has no {METADATA_FILE}: not a finished bag (a recorder that "
                       "died leaves none; `attitude-log recover` rebuilds it)")
    try:
        doc = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
        info = doc["rosbag2_bagfile_information"]
        version = int(info["version"])
        files = [str(f) for f in info["relative_file_paths"]]
    except (yaml.YAMLError, KeyError, TypeError, ValueError, UnicodeDecodeError) as exc:
        raise BagError(f"{meta_path} is not rosbag2 metadata: {exc!r}") from None
    if version > ROSBAG2_METADATA_VERSION:
        raise BagError(f"{meta_path}: metadata version {version} is newer than "
                       f"{ROSBAG2_METADATA_VERSION}, which this tool reads")
    if info.get("storage_identifier") != STORAGE_ID:
        raise BagError(f"{meta_path}: storage {info.get('storage_identifier')!r} is not "
                       f"{STORAGE_ID!r}")
    missing = [f for f in files if not (folder / Path(f).name).is_file()]
    if missing:
        raise BagError(f"{meta_path} lists files that are missing: {missing}")
    return info


def bag_files(path: str | os.PathLike[str]) -> list[Path]:
    """The MCAP files of the bag folder ``path``, in recording order."""
    folder = Path(path)
    return [folder / Path(f).name for f in read_metadata(folder)["relative_file_paths"]]


def _open_ros2_mcap(path: Path, stream: IO[bytes], decoder_factories: Sequence[Any] = ()) -> Any:
    """An mcap reader of a finalized ros2-profile file; BagError when it is not one."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        reader = make_reader(stream, decoder_factories=list(decoder_factories))
        header = reader.get_header()
        summary = reader.get_summary()
    except (McapError, OSError, ValueError, EOFError) as exc:
        raise BagError(f"{path} is not a readable MCAP file: {exc}") from None
    if summary is None:
        raise BagError(f"{path} has no MCAP summary (the recording was cut off; "
                       "`attitude-log recover` salvages it)")
    schemas = list(summary.schemas.values())
    if header.profile != MCAP_PROFILE or not schemas or any(
            s.encoding != SCHEMA_ENCODING for s in schemas):
        raise BagError(f"{path} is not a ROS 2 MCAP (profile {header.profile!r}, schema "
                       f"encodings {sorted({s.encoding for s in schemas})}; expected profile "
                       f"{MCAP_PROFILE!r} with {SCHEMA_ENCODING!r} schemas)")
    bad = sorted({c.message_encoding for c in summary.channels.values()} - {MESSAGE_ENCODING})
    if bad:
        raise BagError(f"{path} has channels encoded as {bad}, not {MESSAGE_ENCODING!r}")
    return reader


def read_bag(path: str | os.PathLike[str],
             topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Every message of the bag folder ``path`` (optionally only ``topics``), in log-time
    order within each file; BagError for a missing folder or metadata.yaml, or an MCAP that
    is not a finished ROS 2 one."""
    wanted = None if topics is None else list(topics)
    for file in bag_files(path):
        with open(file, "rb") as stream:
            reader = _open_ros2_mcap(file, stream)
            for schema, channel, message in reader.iter_messages(topics=wanted,
                                                                 log_time_order=True):
                yield BagMessage(channel.topic, schema.name if schema else "",
                                 bytes(message.data), message.log_time, message.publish_time)


def read_bag_decoded(path: str | os.PathLike[str],
                     topics: Iterable[str] | None = None) -> Iterator[tuple[BagMessage, Any]]:
    """Like ``read_bag``, with each message also decoded (mcap-ros2-support objects whose
    attributes are the message's fields) from the schema stored in the file: for any type,
    installed or not (see ``decode``)."""
    from mcap_ros2.decoder import DecoderFactory

    wanted = None if topics is None else list(topics)
    for file in bag_files(path):
        with open(file, "rb") as stream:
            reader = _open_ros2_mcap(file, stream, [DecoderFactory()])
            for schema, channel, message, decoded in reader.iter_decoded_messages(
                    topics=wanted, log_time_order=True):
                yield (BagMessage(channel.topic, schema.name if schema else "",
                                  bytes(message.data), message.log_time, message.publish_time),
                       decoded)


@lru_cache(maxsize=64)
def _decoder(ros_type: str, definition: str) -> Callable[[bytes], Any]:
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    schema = Schema(id=1, name=ros_type, encoding=SCHEMA_ENCODING, data=definition.encode())
    decoder = DecoderFactory().decoder_for(MESSAGE_ENCODING, schema)
    if decoder is None:  # pragma: no cover - only for a non-ros2msg schema
        raise BagError(f"cannot decode {ros_type}")
    return decoder


def decode(ros_type: str, data: bytes, definition: str | None = None) -> Any:
    """Decode CDR ``data`` of ``ros_type`` with mcap-ros2-support, from ``definition`` (the
    schema text stored in a bag) or, by default, the installed .msg files.

    What only this decoder does: any type from its text alone (also one not installed
    here, or with variable arrays and arrays of messages), to an object with the fields as
    attributes, for inspection, salvage and as a reader independent of ours in tests. The
    stack itself decodes with the codecs generated from the same definitions:
    ``attitude_common.cdr`` (per message, hot path) and ``log_io.decode_columns`` (columns,
    reports)."""
    return _decoder(ros_type, message_definition_text(ros_type) if definition is None
                    else definition)(data)


# --------------------------------------------------------------------------- salvage

MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_OP_FOOTER, _OP_METADATA, _OP_DATA_END = 0x02, 0x0C, 0x0F


@dataclass
class SalvagedSchema:
    """A schema record found by ``scan_mcap``."""

    id: int
    name: str
    encoding: str
    data: bytes


@dataclass
class SalvagedChannel:
    """A channel record found by ``scan_mcap``."""

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


class SalvagedMessage(NamedTuple):
    """A message record found by ``scan_mcap`` (times in ns since the Unix epoch)."""

    channel_id: int
    sequence: int
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass
class McapScan:
    """What a tolerant, front-to-back scan of an MCAP file found."""

    path: Path
    profile: str | None = None
    schemas: dict[int, SalvagedSchema] = field(default_factory=dict)
    channels: dict[int, SalvagedChannel] = field(default_factory=dict)
    messages: list[SalvagedMessage] = field(default_factory=list)
    chunks_ok: int = 0
    chunks_damaged: int = 0     # complete on disk but failing their CRC or decompression
    has_data_end: bool = False
    has_footer: bool = False
    stopped_at: int | None = None   # byte offset where the scan gave up (truncation/garbage)
    size: int = 0

    @property
    def complete(self) -> bool:
        """True for a finished file: footer present, nothing damaged or cut off."""
        return self.has_footer and self.stopped_at is None and self.chunks_damaged == 0


class _Cursor:
    """Little-endian MCAP primitive reader over a bytes-like; IndexError past its end."""

    def __init__(self, data: bytes | memoryview, pos: int = 0, end: int | None = None) -> None:
        self.data = data
        self.pos = pos
        self.end = len(data) if end is None else end

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > self.end:
            raise IndexError("record runs past its end")
        out = bytes(self.data[self.pos:self.pos + n])
        self.pos += n
        return out

    def u16(self) -> int:
        return int.from_bytes(self.take(2), "little")

    def u32(self) -> int:
        return int.from_bytes(self.take(4), "little")

    def u64(self) -> int:
        return int.from_bytes(self.take(8), "little")

    def string(self) -> str:
        return self.take(self.u32()).decode("utf-8")

    def string_map(self) -> dict[str, str]:
        size = self.u32()
        inner = _Cursor(self.data, self.pos, self.pos + size)
        self.take(size)
        out: dict[str, str] = {}
        while inner.pos < inner.end:
            key = inner.string()
            out[key] = inner.string()
        return out


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f"unknown chunk compression {compression!r}")


def _scan_records(scan: McapScan, data: bytes | memoryview, start: int, end: int,
                  top_level: bool) -> int | None:
    """Parse records in ``data[start:end]`` into ``scan``; the offset where parsing had to
    stop (a record cut off or unparsable), or None when every record was read."""
    import zlib

    pos = start
    while pos < end:
        if end - pos < 9:
            return pos
        opcode = data[pos]
        length = int.from_bytes(data[pos + 1:pos + 9], "little")
        body = pos + 9
        if length > end - body:
            return pos
        cur = _Cursor(data, body, body + length)
        try:
            if opcode == _OP_SCHEMA:
                sid = cur.u16()
                name, enc = cur.string(), cur.string()
                scan.schemas[sid] = SalvagedSchema(sid, name, enc, cur.take(cur.u32()))
            elif opcode == _OP_CHANNEL:
                cid, sid = cur.u16(), cur.u16()
                topic, enc = cur.string(), cur.string()
                scan.channels[cid] = SalvagedChannel(cid, sid, topic, enc, cur.string_map())
            elif opcode == _OP_MESSAGE:
                cid, seq, log_t, pub_t = cur.u16(), cur.u32(), cur.u64(), cur.u64()
                scan.messages.append(SalvagedMessage(cid, seq, log_t, pub_t,
                                                     cur.take(cur.end - cur.pos)))
            elif opcode == _OP_CHUNK and top_level:
                cur.u64(), cur.u64()            # message start / end time
                size, crc = cur.u64(), cur.u32()
                compression = cur.string()
                records = cur.take(cur.u64())
                try:
                    raw = _decompress(compression, records, size)
                    if len(raw) != size or (crc and zlib.crc32(raw) != crc):
                        raise ValueError("CRC or size mismatch")
                except Exception:  # any decoder failure means a damaged chunk
                    scan.chunks_damaged += 1
                else:
                    n_before = len(scan.messages)
                    if _scan_records(scan, raw, 0, len(raw), top_level=False) is not None:
                        del scan.messages[n_before:]   # CRC-valid but unparsable: drop it
                        scan.chunks_damaged += 1
                    else:
                        scan.chunks_ok += 1
            elif opcode == _OP_DATA_END and top_level:
                scan.has_data_end = True
            elif opcode == _OP_FOOTER and top_level:
                scan.has_footer = True
                return None
        except (IndexError, UnicodeDecodeError):
            return pos
        pos = body + length
    return None


def scan_mcap(path: str | os.PathLike[str]) -> McapScan:
    """Read every schema, channel and message that is intact in an MCAP file, front to back,
    without its summary: complete chunks whose CRC holds, stopping quietly at a truncated or
    garbled end. What ``attitude-log recover`` and ``info`` of a cut-off log rely on.
    BagError when the file cannot be read or does not start with the MCAP magic."""
    file = Path(path)
    try:
        data = file.read_bytes()
    except OSError as exc:
        raise BagError(f"cannot read {file}: {exc.strerror or exc}") from None
    if not data.startswith(MCAP_MAGIC):
        raise BagError(f"{file} is not an MCAP file (it does not start with the MCAP magic)")
    scan = McapScan(file, size=len(data))
    view = memoryview(data)
    # the header record comes first: opcode 0x01, then profile and library strings
    if len(data) >= 17 and data[8] == 0x01:
        try:
            scan.profile = _Cursor(view, 17).string()
        except (IndexError, UnicodeDecodeError):
            scan.profile = None
    scan.stopped_at = _scan_records(scan, view, len(MCAP_MAGIC), len(data), top_level=True)
    return scan


__all__ = [
    "ROSBAG2_METADATA_VERSION",
    "BagError",
    "BagMessage",
    "BagWriter",
    "McapScan",
    "ament_prefixes",
    "bag_files",
    "check_output_dir",
    "decode",
    "flush_to_os",
    "interface_file",
    "message_definition_text",
    "qos_dict",
    "read_bag",
    "read_bag_decoded",
    "read_metadata",
    "scan_mcap",
    "type_description_hash",
]
