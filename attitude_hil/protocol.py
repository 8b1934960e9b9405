"""HIL link protocol: framing, CRC-32, HMAC-SHA256 tag, sequence/replay window, key files.

Pure Python (no rclpy, no I/O besides reading a key file), shared by the bridge and the
device emulator so both ends speak exactly what ``docs/hil_protocol.md`` specifies.

Frame (all integers little-endian)::

    off len field
    0   2   sync        0xA5 0x5A
    2   1   version     1
    3   1   type        1 = ATTITUDE, 3 = HELLO (device -> bridge); 2 = TORQUE (bridge -> device)
    4   2   payload_len exact length for the type (40, 16 or 29)
    6   4   seq         sender's frame counter, +1 per frame sent
    10  8   time_ns     sender's monotonic clock at send/sample time [ns]
    18  n   payload
    18+n 16 tag         HMAC-SHA256(key, bytes[0 : 18+n]) truncated to 16 bytes
    34+n 4  crc         CRC-32/ISO-HDLC of bytes[0 : 34+n]

A receiver checks, in order: length, sync, version, type, payload_len (malformed), CRC (crc
failure), tag (auth failure, constant-time compare), then (the caller) direction and finite
payload (malformed) and the sequence window (replay). Only a frame that passed all of them
is acted on.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import os
import stat
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

SYNC = b"\xa5\x5a"
VERSION = 1
HEADER = struct.Struct("<2sBBHIQ")  # sync, version, type, payload_len, seq, time_ns
TAG_LEN = 16  # bytes of the HMAC-SHA256 kept
CRC_LEN = 4
MIN_KEY_LEN = 16  # [bytes]
SEQ_MAX = 2**32 - 1


class MsgType(IntEnum):
    """Frame types; the direction is fixed by the type."""

    ATTITUDE = 1  # device -> bridge
    TORQUE = 2    # bridge -> device
    HELLO = 3     # device -> bridge: what the device does in this session (capabilities)


# ATTITUDE payload: q[3] f64 (MRP sigma_BN, -), ack_seq u32 (seq of the last TORQUE frame
# the device accepted, 0 if none), ack_time_ns u64 (that frame's time_ns, echoed),
# ack_delay_ns u32 (device time from receiving that TORQUE frame to sending this frame).
ATTITUDE_PAYLOAD = struct.Struct("<3dIQI")
# TORQUE payload: answers_seq u32 (seq of the ATTITUDE frame answered), tau[3] f64 (N*m,
# body frame), flags u8 (bit 0 saturated, bit 1 held).
TORQUE_PAYLOAD = struct.Struct("<I3dB")
# HELLO payload: flags u32 (bit 0 STEP: the device runs in lockstep this session), reserved
# u32 (0), period_ns u64 (the device's sample period [ns]).
HELLO_PAYLOAD = struct.Struct("<IIQ")
PAYLOAD_LEN = {MsgType.ATTITUDE: ATTITUDE_PAYLOAD.size, MsgType.TORQUE: TORQUE_PAYLOAD.size,
               MsgType.HELLO: HELLO_PAYLOAD.size}
MAX_FRAME_LEN = HEADER.size + max(PAYLOAD_LEN.values()) + TAG_LEN + CRC_LEN
MIN_FRAME_LEN = HEADER.size + min(PAYLOAD_LEN.values()) + TAG_LEN + CRC_LEN
FLAG_SATURATED = 0x01
FLAG_HELD = 0x02
HELLO_STEP = 0x01  # HELLO flags bit 0: the device advances one period per answered sample


class ProtocolError(ValueError):
    """A frame was rejected; ``kind`` says which counter it belongs to."""

    def __init__(self, kind: str, why: str) -> None:
        super().__init__(f"{kind}: {why}")
        self.kind = kind  # "malformed" | "crc" | "auth" | "replay"


class KeyFileError(ValueError):
    """The key file is missing, unreadable, too permissive or does not hold a valid key."""


@dataclass(frozen=True)
class Frame:
    """One decoded, authenticated frame."""

    type: MsgType
    seq: int
    time_ns: int
    payload: bytes


@dataclass(frozen=True)
class Attitude:
    """ATTITUDE payload: the measurement and the echo used for the round-trip time."""

    q: tuple[float, float, float]
    ack_seq: int = 0
    ack_time_ns: int = 0
    ack_delay_ns: int = 0


@dataclass(frozen=True)
class Hello:
    """HELLO payload: the session's mode and the device's sample period [ns]."""

    flags: int
    period_ns: int

    @property
    def step(self) -> bool:
        """True for a device that advances exactly one period per answered sample."""
        return bool(self.flags & HELLO_STEP)


@dataclass(frozen=True)
class Torque:
    """TORQUE payload: the command answering one ATTITUDE frame [N*m]."""

    answers_seq: int
    tau: tuple[float, float, float]
    flags: int = 0


def crc32(data: bytes) -> int:
    """CRC-32/ISO-HDLC (zlib): poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF."""
    return zlib.crc32(data) & 0xFFFFFFFF


def tag(key: bytes, data: bytes) -> bytes:
    """HMAC-SHA256 of ``data`` truncated to TAG_LEN bytes."""
    return hmac.new(key, data, hashlib.sha256).digest()[:TAG_LEN]


def encode(key: bytes, mtype: MsgType, seq: int, time_ns: int, payload: bytes) -> bytes:
    """A complete frame (header, payload, tag, CRC)."""
    if len(payload) != PAYLOAD_LEN[mtype]:
        raise ValueError(f"payload of {mtype.name} must be {PAYLOAD_LEN[mtype]} bytes")
    if not 0 <= seq <= SEQ_MAX:
        raise ValueError(f"seq {seq} out of range 0..{SEQ_MAX}")
    body = HEADER.pack(SYNC, VERSION, int(mtype), len(payload), seq,
                       time_ns & 0xFFFFFFFFFFFFFFFF) + payload
    body += tag(key, body)
    return body + struct.pack("<I", crc32(body))


def decode(key: bytes, data: bytes) -> Frame:
    """Check one whole frame (a datagram); raise ProtocolError saying why it is rejected.

    Does not apply the sequence window (see ``SeqWindow``): that is per link.
    """
    if len(data) < HEADER.size:
        raise ProtocolError("malformed", f"{len(data)} bytes is shorter than a header")
    sync, version, mtype, plen, seq, time_ns = HEADER.unpack_from(data)
    if sync != SYNC:
        raise ProtocolError("malformed", "bad sync bytes")
    if version != VERSION:
        raise ProtocolError("malformed", f"unsupported version {version}")
    if mtype not in PAYLOAD_LEN:
        raise ProtocolError("malformed", f"unknown type {mtype}")
    if plen != PAYLOAD_LEN[MsgType(mtype)]:
        raise ProtocolError("malformed", f"payload_len {plen} wrong for type {mtype}")
    n = HEADER.size + plen + TAG_LEN + CRC_LEN
    if len(data) != n:
        raise ProtocolError("malformed", f"frame is {len(data)} bytes, expected {n}")
    (crc,) = struct.unpack_from("<I", data, n - CRC_LEN)
    if crc32(data[:n - CRC_LEN]) != crc:
        raise ProtocolError("crc", "CRC mismatch")
    body_end = HEADER.size + plen
    if not hmac.compare_digest(tag(key, data[:body_end]), data[body_end:body_end + TAG_LEN]):
        raise ProtocolError("auth", "authentication tag mismatch")
    return Frame(MsgType(mtype), seq, time_ns, bytes(data[HEADER.size:body_end]))


def frame_len_at(buf: bytes | bytearray, i: int) -> int | None:
    """Length of the frame whose header starts at ``buf[i]``; None if the header is bad.

    Only the fixed fields are checked here (sync, version, type, length).
    """
    if buf[i:i + 2] != SYNC or len(buf) - i < 6:
        return None
    version, mtype = buf[i + 2], buf[i + 3]
    plen = buf[i + 4] | buf[i + 5] << 8
    if version != VERSION or mtype not in PAYLOAD_LEN or plen != PAYLOAD_LEN[MsgType(mtype)]:
        return None
    return HEADER.size + plen + TAG_LEN + CRC_LEN


class StreamDeframer:
    """Split a byte stream (serial line) into frames; resynchronise after bad bytes.

    ``feed`` returns, in order, each decoded Frame or ProtocolError. Bytes before a sync
    pattern are skipped and counted in ``skipped_bytes``; a run of skipped bytes counts as
    one ``malformed`` error. After a CRC/auth failure the scan restarts one byte after the
    bad frame's sync, so a corrupted length can never swallow a good frame that follows.
    """

    def __init__(self, key: bytes, max_buffer: int = 4096) -> None:
        self.key = key
        self.buf = bytearray()
        self.max_buffer = max_buffer
        self.skipped_bytes = 0
        self._resync = False

    def feed(self, data: bytes) -> list[Frame | ProtocolError]:
        self.buf += data
        out: list[Frame | ProtocolError] = []
        skipping = False
        resync = self._resync  # skipping the rest of a frame already counted as bad
        while True:
            j = self.buf.find(SYNC)
            if j < 0:
                keep = 1 if self.buf[-1:] == SYNC[:1] else 0
                dropped = len(self.buf) - keep
                if dropped:
                    self.skipped_bytes += dropped
                    skipping = not resync
                del self.buf[:dropped]
                break
            if j:
                self.skipped_bytes += j
                skipping = skipping or not resync
                del self.buf[:j]
            if len(self.buf) < 6:
                break
            n = frame_len_at(self.buf, 0)
            if n is None:  # a sync pattern inside garbage: skip it
                self.skipped_bytes += 1
                skipping = skipping or not resync
                del self.buf[:1]
                continue
            if len(self.buf) < n:
                break
            if skipping:
                out.append(ProtocolError("malformed", "bytes outside a frame"))
                skipping = False
            try:
                out.append(decode(self.key, bytes(self.buf[:n])))
                del self.buf[:n]
                resync = False
            except ProtocolError as exc:
                out.append(exc)
                resync = True
                del self.buf[:1]  # resync from the next byte
        if skipping:
            out.append(ProtocolError("malformed", "bytes outside a frame"))
        self._resync = resync
        if len(self.buf) > self.max_buffer:  # cannot happen with bounded frames; belt & braces
            self.skipped_bytes += len(self.buf)
            self.buf.clear()
        return out


class SeqWindow:
    """Accept only strictly increasing sequence numbers; count gaps.

    The first authenticated frame of a link sets the start. A frame whose seq is not above
    the highest accepted one is a replay (or out of order, which a control loop must not act
    on either) and is rejected.
    """

    def __init__(self) -> None:
        self.last: int | None = None
        self.gaps = 0

    def check(self, seq: int) -> None:
        """Accept ``seq`` (and advance) or raise ProtocolError("replay")."""
        if self.last is not None and seq <= self.last:
            raise ProtocolError("replay", f"seq {seq} is not above {self.last}")
        if self.last is not None:
            self.gaps += seq - self.last - 1
        self.last = seq


def pack_attitude(a: Attitude) -> bytes:
    """ATTITUDE payload bytes; q must be finite."""
    if not all(math.isfinite(x) for x in a.q):
        raise ValueError("attitude q must be finite")
    return ATTITUDE_PAYLOAD.pack(*a.q, a.ack_seq, a.ack_time_ns, min(a.ack_delay_ns, SEQ_MAX))


def unpack_attitude(payload: bytes) -> Attitude:
    """Parse an ATTITUDE payload; a non-finite q is malformed."""
    *q, ack_seq, ack_time_ns, ack_delay_ns = ATTITUDE_PAYLOAD.unpack(payload)
    if not all(math.isfinite(x) for x in q):
        raise ProtocolError("malformed", "non-finite attitude")
    return Attitude((q[0], q[1], q[2]), ack_seq, ack_time_ns, ack_delay_ns)


def pack_torque(t: Torque) -> bytes:
    """TORQUE payload bytes; tau must be finite."""
    if not all(math.isfinite(x) for x in t.tau):
        raise ValueError("torque must be finite")
    return TORQUE_PAYLOAD.pack(t.answers_seq, *t.tau, t.flags)


def unpack_torque(payload: bytes) -> Torque:
    """Parse a TORQUE payload; a non-finite torque is malformed."""
    answers, *tau, flags = TORQUE_PAYLOAD.unpack(payload)
    if not all(math.isfinite(x) for x in tau):
        raise ProtocolError("malformed", "non-finite torque")
    return Torque(answers, (tau[0], tau[1], tau[2]), flags)


def pack_hello(h: Hello) -> bytes:
    """HELLO payload bytes."""
    return HELLO_PAYLOAD.pack(h.flags, 0, h.period_ns)


def unpack_hello(payload: bytes) -> Hello:
    """Parse a HELLO payload; unknown flag bits, a non-zero reserved field or a zero period
    are malformed."""
    flags, reserved, period_ns = HELLO_PAYLOAD.unpack(payload)
    if flags & ~HELLO_STEP or reserved:
        raise ProtocolError("malformed", f"HELLO flags 0x{flags:x} / reserved {reserved} "
                                         "not defined in version 1")
    if period_ns == 0:
        raise ProtocolError("malformed", "HELLO period_ns is 0")
    return Hello(flags, period_ns)


def load_key(path: str | Path) -> bytes:
    """Read a pre-shared key: hex digits (>= 32 = 16 bytes, either case); whitespace
    anywhere and lines whose first non-blank character is '#' are ignored.

    The file must not be readable or writable by group or others (like an ssh key).
    """
    p = Path(path)
    try:
        mode = p.stat().st_mode
        text = p.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(f"key_file {str(p)!r}: cannot read ({exc})") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(f"key_file {str(p)!r}: permissions {stat.filemode(mode)} let "
                           f"group/others access it; chmod 600 it")
    # whitespace anywhere is ignored (``openssl rand -hex 32 > k``, or "00 01 02 ..." dumps)
    digits = "".join("".join(ln.split()) for ln in text.splitlines()
                     if not ln.lstrip().startswith("#"))
    if any(c not in "0123456789abcdefABCDEF" for c in digits) or len(digits) % 2:
        raise KeyFileError(f"key_file {str(p)!r}: not hexadecimal (an even number of hex "
                           f"digits, whitespace and whole '#' comment lines only)")
    key = bytes.fromhex(digits)
    if len(key) < MIN_KEY_LEN:
        raise KeyFileError(f"key_file {str(p)!r}: key of {len(key)} bytes, need at least "
                           f"{MIN_KEY_LEN}")
    return key


def write_key(path: str | Path, key: bytes | None = None) -> bytes:
    """Create a key file (mode 600) with ``key`` or 32 fresh random bytes; return the key."""
    key = os.urandom(32) if key is None else key
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write("# attitude_stack HIL pre-shared key (HMAC-SHA256), hex\n" + key.hex() + "\n")
    os.chmod(path, 0o600)
    return key


def iter_frames_hex(frame: bytes, width: int = 16) -> Iterator[str]:
    """Hex dump lines of a frame (docs and logs)."""
    for i in range(0, len(frame), width):
        yield f"{i:04x}  " + " ".join(f"{b:02x}" for b in frame[i:i + width])
