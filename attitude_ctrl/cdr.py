"""Hand-written CDR for the lockstep hot path: the stack's messages as bytes, without rosidl
Python objects.

Why: in a lockstep sample every message is built, converted and serialized, or taken and
converted back, by rosidl's generated Python classes, which cost 5-30 us per message on
this machine (a ``ControllerState`` 15 us to build plus 17 us to serialize) against 1-3 us
for ``struct``. rclpy publishes ``bytes`` as a serialized message and takes raw
subscriptions as ``bytes``, so the nodes use these functions on the topics of every sample.

The layout is plain little-endian CDR (XCDR1, encapsulation ``00 01 00 00``): primitives
aligned to their size relative to the byte after the 4-byte encapsulation header, strings
as a uint32 length that counts the terminating NUL, then the bytes and the NUL. Every
encoder is checked against ``rclpy.serialization.serialize_message`` and every decoder
against ``deserialize_message`` in ``test/unit/test_cdr.py``, field layout included, so an
edited ``.msg`` file that is not mirrored here fails a test.

Decoders raise ``CdrError`` (a ``ValueError``) for bytes that are not such a message; the
nodes count those as rejected input. Stamps are integers [ns]; no rclpy import.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR, little endian, no options
_NS = 1_000_000_000
_HEAD = struct.Struct("<iII")          # stamp.sec, stamp.nanosec, len(frame_id) + 1
_CLOCK = struct.Struct("<4siI")
_ATT = struct.Struct("<3dQ?")
_TORQUE_BODY = struct.Struct("<Q3d??")
_REF_BODY = struct.Struct("<12d")
_TRUTH_BODY = struct.Struct("<Q12dQ")
_STATE_BODY = struct.Struct("<Q12d6d5QB")
_U32 = struct.Struct("<I")
_PAD = (b"", b"\0", b"\0\0", b"\0\0\0", b"\0\0\0\0", b"\0" * 5, b"\0" * 6, b"\0" * 7)

Vec3 = tuple[float, float, float]


class CdrError(ValueError):
    """Bytes that do not hold the expected message (too short, bad string, bad header)."""


class AttitudeSample(NamedTuple):
    """A decoded ``AttitudeMRP``."""

    stamp_ns: int
    frame_id: str
    q: Vec3
    seq: int
    stale: bool


class TorqueSample(NamedTuple):
    """A decoded ``TorqueCommand``."""

    stamp_ns: int
    frame_id: str
    seq: int
    torque: Vec3
    saturated: bool
    held: bool


class ReferenceSampleCdr(NamedTuple):
    """A decoded ``AttitudeReference`` (q_d and its first three derivatives)."""

    stamp_ns: int
    frame_id: str
    q_d: Vec3
    q_d_dot: Vec3
    q_d_ddot: Vec3
    q_d_dddot: Vec3
    trajectory: str


# ----------------------------------------------------------------------------- encoding
def _header(stamp_ns: int, frame_id: bytes) -> bytes:
    sec, nanosec = divmod(stamp_ns, _NS)
    return _HEAD.pack(sec, nanosec, len(frame_id) + 1) + frame_id + b"\0"


def _string(text: bytes, offset: int) -> bytes:
    """A CDR string placed at ``offset`` (relative to the payload start), padding first."""
    return _PAD[-offset % 4] + _U32.pack(len(text) + 1) + text + b"\0"


def encode_clock(stamp_ns: int) -> bytes:
    """``rosgraph_msgs/Clock``."""
    sec, nanosec = divmod(stamp_ns, _NS)
    return _CLOCK.pack(ENCAPSULATION, sec, nanosec)


def encode_attitude(stamp_ns: int, frame_id: bytes, q: Vec3, seq: int,
                    stale: bool = False) -> bytes:
    """``msg_defs/AttitudeMRP``; ``frame_id`` as UTF-8 bytes."""
    h = _header(stamp_ns, frame_id)
    return b"".join((ENCAPSULATION, h, _PAD[-len(h) % 8],
                     _ATT.pack(q[0], q[1], q[2], seq, stale)))


def encode_torque(stamp_ns: int, frame_id: bytes, seq: int, torque: Vec3,
                  saturated: bool, held: bool) -> bytes:
    """``msg_defs/TorqueCommand``."""
    h = _header(stamp_ns, frame_id)
    return b"".join((ENCAPSULATION, h, _PAD[-len(h) % 8],
                     _TORQUE_BODY.pack(seq, torque[0], torque[1], torque[2], saturated, held)))


def encode_reference(stamp_ns: int, frame_id: bytes, q_d: Vec3, q_d_dot: Vec3,
                     q_d_ddot: Vec3, q_d_dddot: Vec3, trajectory: bytes) -> bytes:
    """``msg_defs/AttitudeReference``."""
    h = _header(stamp_ns, frame_id)
    pad = _PAD[-len(h) % 8]
    body = _REF_BODY.pack(*q_d, *q_d_dot, *q_d_ddot, *q_d_dddot)
    return b"".join((ENCAPSULATION, h, pad, body,
                     _string(trajectory, len(h) + len(pad) + len(body))))


def encode_truth(stamp_ns: int, frame_id: bytes, seq: int, q: Vec3, omega: Vec3,
                 torque_applied: Vec3, torque_disturbance: Vec3,
                 n_rejected_torque: int) -> bytes:
    """``msg_defs/PlantTruth``."""
    h = _header(stamp_ns, frame_id)
    return b"".join((ENCAPSULATION, h, _PAD[-len(h) % 8],
                     _TRUTH_BODY.pack(seq, *q, *omega, *torque_applied, *torque_disturbance,
                                      n_rejected_torque)))


def encode_state(stamp_ns: int, frame_id: bytes, seq: int, e: Vec3, e_f: Vec3, p: Vec3,
                 torque: Vec3, theta_hat: tuple[float, ...] | list[float],
                 counters: tuple[int, int, int, int, int], status: int,
                 status_text: bytes) -> bytes:
    """``msg_defs/ControllerState``; ``counters`` = (n_rejected_attitude,
    n_rejected_reference, n_rejected_stamp, n_stale, n_steps)."""
    h = _header(stamp_ns, frame_id)
    pad = _PAD[-len(h) % 8]
    body = _STATE_BODY.pack(seq, *e, *e_f, *p, *torque, *theta_hat, *counters, status)
    return b"".join((ENCAPSULATION, h, pad, body,
                     _string(status_text, len(h) + len(pad) + len(body))))


# ----------------------------------------------------------------------------- decoding
def _read_header(data: bytes) -> tuple[int, str, int]:
    """(stamp_ns, frame_id, offset of the next field relative to the payload start)."""
    if len(data) < 16 or data[:2] != ENCAPSULATION[:2]:
        raise CdrError("not a little-endian CDR message")
    sec, nanosec, n = _HEAD.unpack_from(data, 4)
    end = 16 + n
    if n < 1 or end > len(data) or data[end - 1] != 0:
        raise CdrError("bad frame_id string")
    if nanosec >= _NS:
        raise CdrError(f"stamp nanosec {nanosec} out of range")
    try:
        frame_id = data[16:end - 1].decode()
    except UnicodeDecodeError:
        raise CdrError("frame_id is not UTF-8") from None
    return sec * _NS + nanosec, frame_id, end - 4


def _body(data: bytes, offset: int, layout: struct.Struct) -> tuple:
    start = 4 + offset + (-offset % 8)
    if start + layout.size > len(data):
        raise CdrError(f"message too short: {len(data)} bytes")
    return layout.unpack_from(data, start)


def decode_attitude(data: bytes) -> AttitudeSample:
    stamp_ns, frame_id, off = _read_header(data)
    x, y, z, seq, stale = _body(data, off, _ATT)
    return AttitudeSample(stamp_ns, frame_id, (x, y, z), seq, stale)


def decode_torque(data: bytes) -> TorqueSample:
    stamp_ns, frame_id, off = _read_header(data)
    seq, x, y, z, saturated, held = _body(data, off, _TORQUE_BODY)
    return TorqueSample(stamp_ns, frame_id, seq, (x, y, z), saturated, held)


def decode_reference(data: bytes) -> ReferenceSampleCdr:
    stamp_ns, frame_id, off = _read_header(data)
    v = _body(data, off, _REF_BODY)
    at = off + (-off % 8) + _REF_BODY.size
    at += -at % 4
    if 4 + at + 4 > len(data):
        raise CdrError("message too short for the trajectory string")
    (n,) = _U32.unpack_from(data, 4 + at)
    end = 4 + at + 4 + n
    if n < 1 or end > len(data) or data[end - 1] != 0:
        raise CdrError("bad trajectory string")
    try:
        trajectory = data[4 + at + 4:end - 1].decode()
    except UnicodeDecodeError:
        raise CdrError("trajectory is not UTF-8") from None
    return ReferenceSampleCdr(stamp_ns, frame_id, v[0:3], v[3:6], v[6:9], v[9:12], trajectory)
