"""Reads finished rosbag2-layout bags (``metadata.yaml`` plus MCAP files, ``ros2`` profile).

Library only (no rclpy): the log tools (info, report, play, resim), the benchmarks and the
tests read through ``read_bag``; ``decode`` is the independent mcap-ros2-support decoder.
A bag that was cut off (no ``metadata.yaml``, no MCAP summary) is refused here with a
``BagError`` that says so; ``attitude_log.salvage`` reads what is intact in one.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from functools import lru_cache
from pathlib import Path
from typing import IO, Any, NamedTuple

import yaml

from attitude_log.schema import (
    MCAP_PROFILE,
    MESSAGE_ENCODING,
    METADATA_FILE,
    ROSBAG2_METADATA_VERSION,
    SCHEMA_ENCODING,
    STORAGE_ID,
    BagError,
    message_definition_text,
)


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


def open_ros2_mcap(path: Path, stream: IO[bytes], decoder_factories: Sequence[Any] = ()) -> Any:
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
            reader = open_ros2_mcap(file, stream)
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
            reader = open_ros2_mcap(file, stream, [DecoderFactory()])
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
    ``attitude_common.cdr`` (per message, hot path) and
    ``attitude_log.columns.decode_columns`` (columns, reports)."""
    return _decoder(ros_type, message_definition_text(ros_type) if definition is None
                    else definition)(data)
