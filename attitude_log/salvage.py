"""Salvage scanner: what is intact in an MCAP file that was cut off (no summary, no footer).

Library only (no rclpy, no mcap reader): ``scan_mcap`` walks the records front to back and keeps
every schema, channel and message of the complete chunks whose CRC holds, stopping quietly at a
truncated or garbled end. ``attitude-log recover`` rebuilds a bag from it; ``info`` and the
column loader (``attitude_log.columns``) read cut-off logs through it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from attitude_log.schema import BagError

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
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)  # metadata records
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


def decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f"unknown chunk compression {compression!r}")


def _scan_records(scan: McapScan, data: bytes | memoryview, start: int, end: int,  # noqa: PLR0912  one branch per MCAP record kind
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
                    raw = decompress(compression, records, size)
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
            elif opcode == _OP_METADATA and top_level:
                name = cur.string()
                scan.metadata[name] = cur.string_map()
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
