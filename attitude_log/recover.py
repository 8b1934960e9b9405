"""``attitude-log recover``: salvage a log whose recorder died into a complete, indexed log.

Reads the MCAP files of a cut-off bag folder front to back with the tolerant scanner
(``scan_mcap``: every complete chunk whose CRC holds; a truncated or damaged end is
skipped) and writes what it found through ``BagWriter`` into a new folder, with the
recorded schema texts, QoS and type hashes, the original log/publish times and sequence
numbers: a finished MCAP (summary, indexes, footer) plus a rebuilt metadata.yaml. The input
is never written to.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import yaml

from attitude_log.columns import LogError, resolve_log
from attitude_log.salvage import scan_mcap
from attitude_log.schema import (
    MCAP_PROFILE,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    TIMELINE_KEY,
    TIMELINES,
    BagError,
)
from attitude_log.writer import BagWriter, check_output_dir


@dataclass(frozen=True)
class RecoverResult:
    """What ``recover`` saved."""

    out_dir: Path
    messages: int
    topics: dict[str, int]
    chunks_ok: int
    chunks_damaged: int
    bytes_dropped: int      # bytes at the end of the input that could not be read


def default_out(bag_dir: Path) -> Path:
    """``<bag>_recovered`` next to the input."""
    return bag_dir.with_name(bag_dir.name + "_recovered")


def recover(log: str | os.PathLike[str], out_dir: str | os.PathLike[str] | None = None,
            compression: str = "zstd") -> RecoverResult:
    """Salvage ``log`` into ``out_dir``, which must not exist or be empty. A bag folder or
    run folder: the files metadata.yaml lists, else every .mcap of the bag folder (default
    out ``<bag>_recovered``); an .mcap file: that file alone (default ``<stem>_recovered``,
    ``LogPaths.default_output``). LogError when nothing ROS 2 can be salvaged or the output
    would overwrite something."""
    paths = resolve_log(log)
    files = paths.mcap_files
    if not files:
        raise LogError(f"no .mcap file in {paths.bag_dir} to recover")
    out = Path(out_dir).absolute() if out_dir is not None else paths.default_output(
        "recovered")
    if paths.inside_input(out):
        raise LogError(f"refusing to write the recovered log into the input {paths.where}")
    try:
        check_output_dir(out)
    except BagError as exc:
        raise LogError(str(exc)) from None
    scans = []
    for file in files:
        try:
            scans.append(scan_mcap(file))
        except BagError as exc:
            raise LogError(str(exc)) from None
    for scan in scans:
        if scan.profile != MCAP_PROFILE or any(
                s.encoding != SCHEMA_ENCODING for s in scan.schemas.values()):
            raise LogError(f"{scan.path} is not a ROS 2 MCAP (profile {scan.profile!r}, "
                           f"schema encodings "
                           f"{sorted({s.encoding for s in scan.schemas.values()})})")
    if not any(scan.messages for scan in scans):
        raise LogError(f"nothing to recover in {paths.where}: no intact message found")
    counts: dict[str, int] = {}
    # the recorder's timeline record (written before the first chunk) carries over
    timelines = {s.metadata.get(TIMELINE_KEY, {}).get("log_time") for s in scans} - {None}
    timeline = timelines.pop() if len(timelines) == 1 else None
    try:
        with BagWriter(out, compression=compression, chunk_span_s=0.25,
                       timeline=timeline if timeline in TIMELINES else None) as writer:
            for scan in scans:
                for m in scan.messages:
                    ch = scan.channels.get(m.channel_id)
                    schema = scan.schemas.get(ch.schema_id) if ch else None
                    if ch is None or schema is None or ch.message_encoding != MESSAGE_ENCODING:
                        continue
                    if not writer.has_topic(ch.topic):
                        qos = yaml.safe_load(ch.metadata.get("offered_qos_profiles") or "[]")
                        writer.add_topic(ch.topic, schema.name,
                                         offered_qos_profiles=qos or [],
                                         type_hash=ch.metadata.get("topic_type_hash", ""),
                                         definition=schema.data.decode("utf-8"))
                    writer.write(ch.topic, schema.name, m.data, m.log_time_ns,
                                 m.publish_time_ns, m.sequence)
                    counts[ch.topic] = counts.get(ch.topic, 0) + 1
    except (BagError, yaml.YAMLError, UnicodeDecodeError) as exc:
        raise LogError(f"cannot write the recovered log to {out}: {exc}") from None
    dropped = sum(s.size - s.stopped_at for s in scans if s.stopped_at is not None)
    return RecoverResult(out, sum(counts.values()), counts,
                         sum(s.chunks_ok for s in scans), sum(s.chunks_damaged for s in scans),
                         dropped)
