"""A node's checkpoint: its state after the last sample it answered, in a memory-mapped file
of the run folder (``RUN/state/<node>.ckpt``), written as the node runs.

Why a file and not a topic: a file survives the process (a SIGKILL leaves every store the
process made in the page cache, and the launcher, a test or an operator can read it with no
ROS at all), it costs one memory copy a sample (no DDS publish, no serialization of a
message), and it is the run's own: nothing on the domain can write it.

The file has two slots, written alternately, so that the last complete one is always there
while the other is being written. A slot is a seqlock, without a checksum:

    generation (u64) | length (u32) | payload (length bytes) | generation again (u64)

A write first marks its slot invalid (generation 0, with the new length), then stores the
payload and the trailing generation, and the leading generation last, as one aligned 8-byte
store. A write cut short by a kill leaves the slot marked invalid and it is skipped; the
reader takes the complete slot with the highest generation. (A checksum would cost more
than the copy itself: zlib.crc32 of the controller's ~600 bytes takes 0.22 µs, the copy
0.08 µs.)

The payload is the ``pickle`` of the node's state (the host's tuples, a plain law's own
objects). ``marshal`` costs as much (0.88 against 0.96 µs for the controller's state) and
silently turns a numpy scalar or array into bytes, so it is not used.

Pure: no rclpy. ``CheckpointWriter`` is the node's end, ``read_checkpoint`` everyone's.
"""

from __future__ import annotations

import mmap
import os
import pickle
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

R = TypeVar("R")

__all__ = ["Checkpoint", "CheckpointError", "CheckpointWriter", "checkpoint_path",
           "read_checkpoint", "read_record"]

MAGIC = b"ATCKPT01"
_HEAD = struct.Struct("<QIB")    # generation, payload length, kind (1: pickle)
_TAIL = struct.Struct("<Q")      # generation again
KIND_PICKLE = 1
DEFAULT_SLOT_BYTES = 64 * 1024   # room for one payload [bytes]; grown when one is larger


class CheckpointError(RuntimeError):
    """A checkpoint file cannot be written or read; the message names the file and why."""


def checkpoint_path(run_dir: str | os.PathLike[str], node: str) -> Path:
    """Where ``node``'s checkpoint lives in a run folder: ``RUN/state/<node>.ckpt``."""
    return Path(run_dir) / "state" / f"{node}.ckpt"


@dataclass(frozen=True)
class Checkpoint:
    """One complete slot: its generation (writes since the file was made, from 1) and the
    state written there."""

    generation: int
    state: Any


def _encode(state: Any) -> tuple[int, bytes]:
    return KIND_PICKLE, pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)


class CheckpointWriter:
    """Writes ``state`` to the file at ``path`` on every ``write``, alternating slots.

    The file is created (with its folder) or taken over as it is: a writer that finds a
    valid checkpoint goes on from its generation, so a restarted node that restored from it
    never writes a generation that was already there. ``close`` unmaps and closes it.
    """

    def __init__(self, path: str | os.PathLike[str],
                 slot_bytes: int = DEFAULT_SLOT_BYTES) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            last = read_checkpoint(self.path) if self.path.exists() else None
        except CheckpointError:
            last = None   # an unreadable old file is replaced
        self.generation = last.generation if last is not None else 0
        self._fd = -1
        self._map: mmap.mmap | None = None
        self._open(max(int(slot_bytes), 256), fresh=last is None)

    @staticmethod
    def _aligned(slot_bytes: int) -> int:
        return -(-slot_bytes // 8) * 8   # slots start 8-aligned: the generation's store

    def _open(self, slot_bytes: int, fresh: bool) -> None:
        slot_bytes = self._aligned(slot_bytes)
        size = len(MAGIC) + _TAIL.size + 2 * slot_bytes
        try:
            if fresh:   # the header and both slots invalid, put in place whole: a reader
                # never finds the file without its header
                tmp = self.path.with_name(self.path.name + ".new")
                tmp.write_bytes(MAGIC + _TAIL.pack(slot_bytes) + bytes(2 * slot_bytes))
                os.chmod(tmp, 0o600)
                os.replace(tmp, self.path)
            fd = os.open(self.path, os.O_RDWR)
            if not fresh:   # a file taken over: its own slot size
                slot_bytes = _TAIL.unpack(os.pread(fd, _TAIL.size, len(MAGIC)))[0]
                size = len(MAGIC) + _TAIL.size + 2 * slot_bytes
            self._map = mmap.mmap(fd, size)
        except OSError as exc:
            raise CheckpointError(f"{self.path}: cannot open the checkpoint file "
                                  f"({exc.strerror})") from None
        self._fd = fd
        self.slot_bytes = slot_bytes
        self._base = len(MAGIC) + _TAIL.size
        self._room = slot_bytes - _HEAD.size - _TAIL.size

    def write(self, state: Any) -> int:
        """Store ``state`` in the slot not holding the last complete one; its generation.

        The slot is marked invalid first and its leading generation stored last: a kill at
        any point leaves this slot invalid or complete, and the other one complete (module
        docstring)."""
        kind, payload = _encode(state)
        n = len(payload)
        if n > self._room:   # grow: a fresh, larger file (this state is its first; a kill
            # between the two loses the checkpoint: the node then starts afresh)
            self.close()
            self._open(2 * (n + _HEAD.size + _TAIL.size), fresh=True)
        gen = self.generation + 1
        m = self._map
        assert m is not None
        off = self._base + (gen & 1) * self.slot_bytes
        end = off + _HEAD.size + n
        _HEAD.pack_into(m, off, 0, n, kind)      # invalid while it is written
        m[off + _HEAD.size:end] = payload
        _TAIL.pack_into(m, end, gen)
        _TAIL.pack_into(m, off, gen)             # valid: one aligned 8-byte store, last
        self.generation = gen
        return gen

    def close(self) -> None:
        if self._map is not None:
            self._map.close()
            self._map = None
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> CheckpointWriter:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def read_checkpoint(path: str | os.PathLike[str]) -> Checkpoint | None:
    """The newest complete slot of the file at ``path``, or None when it holds none (never
    written, or its only write cut short). CheckpointError when the file is missing or is
    not a checkpoint file."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"{p}: cannot read the checkpoint ({exc.strerror})") from None
    if not data.startswith(MAGIC) or len(data) < len(MAGIC) + _TAIL.size:
        raise CheckpointError(f"{p}: not a checkpoint file (no {MAGIC!r} header)")
    slot_bytes = _TAIL.unpack_from(data, len(MAGIC))[0]
    base = len(MAGIC) + _TAIL.size
    best: tuple[int, int, bytes] | None = None
    for i in (0, 1):
        off = base + i * slot_bytes
        if off + _HEAD.size > len(data):
            continue
        gen, length, kind = _HEAD.unpack_from(data, off)
        end = off + _HEAD.size + length
        if gen == 0 or length > slot_bytes - _HEAD.size - _TAIL.size or end + _TAIL.size > \
                len(data) or _TAIL.unpack_from(data, end)[0] != gen or (gen & 1) != i:
            continue   # never written, or cut short
        if best is None or gen > best[0]:
            best = (gen, kind, data[off + _HEAD.size:end])
    if best is None:
        return None
    gen, kind, payload = best
    try:
        if kind != KIND_PICKLE:
            raise ValueError(f"unknown payload kind {kind}")
        state = pickle.loads(payload)   # the run's own file, written by its own node
    except Exception as exc:
        raise CheckpointError(f"{p}: generation {gen} cannot be decoded ({exc})") from None
    return Checkpoint(gen, state)


def read_record(path: str | os.PathLike[str], record: Callable[..., R]) -> R | None:
    """The newest complete state at ``path`` as ``record(*state)`` (a node's NamedTuple:
    the state is stored as a plain tuple in its field order); None when there is no file
    or no complete slot yet (a first start). CheckpointError when the file is not a
    checkpoint or its state is not such a record."""
    if not Path(path).exists():
        return None
    got = read_checkpoint(path)
    if got is None:
        return None
    try:
        return record(*got.state)
    except TypeError as exc:
        raise CheckpointError(f"{path}: generation {got.generation} is not a "
                              f"{getattr(record, '__name__', 'record')} ({exc})") from None
