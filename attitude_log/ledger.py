"""What a recording holds and what it missed: the recorder's bookkeeping, pure (no rclpy).

Two questions the recorder must answer while it runs, and the bag must answer afterwards:

- *What is safe on disk?* ``DurableWatermark``: per topic the newest header stamp taken, and
  at each flush the stamp up to which every per-sample topic is in complete chunks. The
  recorder publishes it on ``/recorder/status``; a lockstep plant holds the loop while it
  falls too far behind (flow control), which is what makes "a message published more than
  1 s before a SIGKILL of the recorder is in the recovered bag" hold under load.
- *What never arrived?* ``SequenceGaps``: missing publication sequence numbers per topic. A
  reliable KEEP_LAST reader whose history overflows drops the oldest samples silently (no
  message-lost event from Fast DDS: measured), so the only trace is a jump in the
  publisher's sequence numbers. A stream whose first number is above 1 also missed its
  start: a recorder that matched a writer late (seen under load, when the controller
  answered before the recorder's reader was matched) or was started against a running
  stack. That is counted apart (``missed_start``) and also makes a recording incomplete.
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

MAX_STREAMS = 8   # publishers told apart per topic (see SequenceGaps)


def _one() -> int:
    return 1


@dataclass
class SequenceGaps:
    """Counts publication sequence numbers that never arrived on one topic.

    rclpy's message info carries the writer's sequence number (1, 2, ... per DDS writer) but
    not the writer's GID, so publishers are told apart by continuity: a number continues the
    stream that ended just before it. Any other number is either a gap or the first of
    another publisher; ``publishers`` (the topic's publisher count on the graph, asked only
    then) decides: while there are fewer streams than publishers it opens a new stream,
    otherwise it continues the stream with the largest last number below it and the
    difference is counted. Exact for one publisher per topic (the stack's case), and for
    several once each has been seen (a gap in one publisher before another's first message
    is taken for that publisher's start); the split between interleaved publishers whose
    numbers are close can be off. A stream that opens at number ``k > 1`` adds ``k - 1`` to
    ``missed_start``: writers number from 1, so those messages were published before this
    reader matched.
    """

    gaps: int = 0                 # sequence numbers missing so far, between received ones
    first: int | None = None      # the first sequence number seen (1 = from the start)
    missed_start: int = 0         # numbers before the first of each stream (late match)
    _last: list[int] = field(default_factory=list)

    def see(self, seq: int, publishers: Callable[[], int] = _one) -> int:
        """Account for one message with publication sequence number ``seq``; return how
        many numbers it shows missing (0 for an unknown number, ``seq`` <= 0)."""
        if seq <= 0:
            return 0
        if self.first is None:
            self.first = seq
        best = -1
        for i, last in enumerate(self._last):
            if last == seq - 1:
                self._last[i] = seq
                return 0
            if last < seq and (best < 0 or last > self._last[best]):
                best = i
        if seq in self._last:  # a repeat (transient-local history) is no news
            return 0
        n_publishers = min(max(publishers(), 1), MAX_STREAMS)
        if best < 0 or len(self._last) < n_publishers:
            # another publisher, or one that restarted below every stream
            self.missed_start += seq - 1
            self._last.append(seq)
            del self._last[:-n_publishers]
            return 0
        missing = seq - self._last[best] - 1
        self._last[best] = seq
        self.gaps += missing
        return missing


class DurableWatermark:
    """The stamp [ns] up to which every message of the watched topics is on disk.

    ``taken()`` is called for each message written, ``flushed()`` after each flush. A topic
    that has carried no message yet does not hold the mark back (a run without
    ``/plant/truth`` must not stall) unless it is ``expect``-ed: a topic a writer of the run
    publishes holds the mark at 0 until its first message is written. Without that, a
    recorder whose reader matched the controller's writer late (under load: the controller
    counts the recorder as matched from its own side, the recorder's side can follow seconds
    later) let the mark run on over attitude and reference alone, the plant never held, and
    every torque of those seconds was missing from the log. The mark never decreases.
    """

    def __init__(self, topics: Iterable[str]) -> None:
        self._newest: dict[str, int] = dict.fromkeys(topics, -1)
        self._expected: set[str] = set()
        self.durable_ns = 0

    def expect(self, topics: Iterable[str]) -> None:
        """The watched ``topics`` that a writer of the run publishes (``/stack/run_writers``):
        each holds the mark back from now on until its first message was written."""
        self._expected |= {t for t in topics if t in self._newest}

    def watches(self, topic: str) -> bool:
        return topic in self._newest

    def taken(self, topic: str, stamp_ns: int) -> None:
        """A message of ``topic`` stamped ``stamp_ns`` [ns] was written (not yet flushed)."""
        if stamp_ns > self._newest.get(topic, stamp_ns):
            self._newest[topic] = stamp_ns

    def flushed(self) -> int:
        """Everything written so far is on disk; returns the new mark [ns]."""
        if any(self._newest[t] < 0 for t in self._expected):
            return self.durable_ns   # a run writer's topic with nothing written yet
        seen = [s for s in self._newest.values() if s >= 0]
        if seen:
            self.durable_ns = max(self.durable_ns, min(seen))
        return self.durable_ns


#: messages a recorder holds while it waits for the run's writer list; past that it records
#: every writer (and says so in the log's health: ``writers_checked`` false)
HOLD_LIMIT = 100_000


@dataclass
class WriterFilter:
    """Which writers' messages are the run's own, by writer GID (16 bytes).

    A recorder started by the launcher learns the run's writers from ``/stack/run_writers``
    (``set_own``); until then it holds what arrives (``admit`` returns None) and sorts the
    held messages once the list comes, in their order of arrival. Messages of any other
    writer (another stack on the domain, a stray node) are counted per topic and per writer
    (``foreign``, ``foreign_writers``) and never written. ``check = False`` (a recorder
    started by hand) writes every writer's messages, as a plain recorder does.

    Parameters
    ----------
    check : bool
        Whether to tell the run's writers from others.
    hold_limit : int
        Messages held at most while the list has not come [messages]; past that the filter
        stops checking (``checked`` False) and releases what it held, so nothing is lost.
    unknown_hold_s : float
        Once the list is known: how long a message of an unlisted writer is held in case a
        later list names it [s] (``expire`` then counts it as foreign). A restarted node's
        first message can reach the recorder before the launcher's list that names it does:
        the two go to different readers, in no order. 0: foreign at once.
    """

    check: bool = True
    hold_limit: int = HOLD_LIMIT
    own: frozenset[bytes] | None = None
    foreign: dict[str, int] = field(default_factory=dict)
    foreign_writers: dict[str, set[bytes]] = field(default_factory=dict)
    held: list[tuple[str, bytes, tuple[Any, ...]]] = field(default_factory=list)
    checked: bool = True
    unknown_hold_s: float = 0.0
    #: messages of unlisted writers, held (arrival [s], topic, gid, item), oldest first
    unknown: collections.deque[tuple[float, str, bytes, tuple[Any, ...]]] = field(
        default_factory=collections.deque)

    def __post_init__(self) -> None:
        self.checked = self.check

    def admit(self, topic: str, gid: bytes, item: tuple[Any, ...], now_s: float = 0.0
              ) -> bool | None:
        """Whether the message ``item`` from writer ``gid`` on ``topic`` is to be written:
        True (the run's, or not checking), False (foreign: counted), None (held until the
        writer list comes, or, an unlisted writer, until a later list names it or
        ``unknown_hold_s`` after ``now_s`` [s]; ``set_own``, ``release`` or ``expire``
        gives it back)."""
        if not self.checked:
            return True
        if self.own is None:
            self.held.append((topic, gid, item))
            if len(self.held) > self.hold_limit:
                self.checked = False
            return None
        if gid in self.own:
            return True
        if self.unknown_hold_s > 0:
            self.unknown.append((now_s, topic, gid, item))
            return None
        self._count_foreign(topic, gid)
        return False

    def _count_foreign(self, topic: str, gid: bytes) -> None:
        self.foreign[topic] = self.foreign.get(topic, 0) + 1
        self.foreign_writers.setdefault(topic, set()).add(gid)

    def expire(self, now_s: float) -> list[tuple[str, bytes]]:
        """The held messages of unlisted writers older than ``unknown_hold_s`` at
        ``now_s`` [s] are foreign: counted and dropped; (topic, gid) of each."""
        out = []
        while self.unknown and now_s - self.unknown[0][0] >= self.unknown_hold_s:
            _t, topic, gid, _item = self.unknown.popleft()
            self._count_foreign(topic, gid)
            out.append((topic, gid))
        return out

    #: the writer of the first list (the run's launcher); only its later lists count
    sender: bytes | None = None

    def set_own(self, gids: Iterable[bytes], sender: bytes | None = None
                ) -> list[tuple[Any, ...]]:
        """The run's writers are known: the held messages that are theirs, in order of
        arrival (the others are counted as foreign). The first list sets them; a later one
        from the same ``sender`` (the launcher's writer GID: a restarted node's new
        writers, docs/supervision.md) adds its writers, one from anyone else (or with no
        sender) is ignored."""
        if self.own is None:
            self.own = frozenset(bytes(g) for g in gids)
            self.sender = sender
        elif sender is not None and sender == self.sender:
            self.own |= frozenset(bytes(g) for g in gids)
        named = [u for u in self.unknown if u[2] in self.own]   # now listed: in order
        if named:
            self.unknown = collections.deque(u for u in self.unknown if u[2] not in self.own)
        return self.release() + [item for _t, _topic, _gid, item in named]

    def release(self) -> list[tuple[Any, ...]]:
        """The held messages that are to be written now (all of them once the filter
        stopped checking), counting the foreign ones; nothing stays held."""
        held, self.held = self.held, []
        if not self.checked:
            return [item for _t, _g, item in held]
        if self.own is None:
            self.held = held
            return []
        return [item for topic, gid, item in held if self.admit(topic, gid, item)]

    @property
    def n_foreign(self) -> int:
        """Messages of writers outside the run, not written."""
        return sum(self.foreign.values())


REPEAT_MEMORY = 64   # stamps remembered per topic for telling a repeat (see RepeatFilter)


@dataclass
class RepeatFilter:
    """Tells a repeated message on a per-sample topic: the same bytes under a stamp already
    written. A controller restarted from its checkpoint sends its last answer again (the
    plant may not have had it) and, in lockstep, answers again a sample that its dead
    instance answered after the checkpoint; a restarted plant sends its pending sample
    again, and the controller answers it again. The copies are the same bytes, and the log
    keeps one. The recorder drops repeats only in the seconds after a restart (``drop``):
    otherwise a message is a message, whatever its bytes. A message with other bytes under
    a known stamp is new and written. The newest ``REPEAT_MEMORY`` stamps of each topic are
    remembered."""

    seen: dict[str, dict[int, bytes]] = field(default_factory=dict)
    repeated: dict[str, int] = field(default_factory=dict)

    def repeat(self, topic: str, stamp_ns: int, data: bytes, drop: bool = True) -> bool:
        """True (counted) when ``drop`` and ``data`` stamped ``stamp_ns`` was written on
        ``topic`` already; otherwise remember it and return False (``drop`` False: a
        message is only remembered, so that a repeat right after a restart is told even
        when its first copy came before)."""
        known = self.seen.setdefault(topic, {})
        if drop and known.get(stamp_ns) == data:
            self.repeated[topic] = self.repeated.get(topic, 0) + 1
            return True
        known[stamp_ns] = data
        if len(known) > REPEAT_MEMORY:
            del known[next(iter(known))]
        return False
