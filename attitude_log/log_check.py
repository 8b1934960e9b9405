"""Whether a log can be read: its files, chunk CRCs, a cut-off recording (``check_log``,
``open_log``), and the topics asked of it (``check_topics``)."""

from __future__ import annotations

import os
import zlib
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import IO, Any

from attitude_log.log_paths import LogError, LogPaths, resolve_log
from attitude_log.reader import open_ros2_mcap, read_metadata
from attitude_log.salvage import MCAP_MAGIC, decompress
from attitude_log.schema import (
    METADATA_FILE,
    BagError,
)


def open_reader(file: Path, stream: IO[bytes]) -> Any:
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
            summary = open_reader(file, stream).get_summary()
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
