"""Numeric fields of whole topics, decoded column-wise with numpy straight from the CDR
bytes and the schema text stored in the log (``decode_columns``): no message objects, so a
one-hour 100 Hz log reports in seconds."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from attitude_common import msg_types
from attitude_log.log_paths import LogError
from attitude_log.log_raw import _CDR_LE, CDR_HEADER_BYTES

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
