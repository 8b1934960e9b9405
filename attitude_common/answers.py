"""Which torque commands answer a sample this plant published: the intake rule of every
plant-side node (the simulated plant, the HIL bridge), once.

Pure: no rclpy, no clocks. A ``TorqueCommand`` names the sample it answers by its ``seq``
and header stamp. A plant acts on a command only when that pair is one it published itself:
another stack's controller on the same DDS domain, a replayed log or a stray node publishing
``/torque_cmd`` answer samples this plant never sent (other seqs, or the same seqs with
other stamps), and are rejected and counted, never applied.

- **lockstep** (``window = 1``): the only sample that may be answered is the one the plant
  waits on; its first answer is taken, anything else is unmatched. A second answer to a
  sample just answered is a *repeat* (a controller restarted from its checkpoint sends its
  last answer again: docs/supervision.md): ignored and counted apart, never applied.
- **realtime** (``window = N``): the newest N published samples may be answered, each once.
  An answer to one of them that is not the newest is *late* (a real controller that fell
  behind): it is accepted, as before, and counted as late; what is not among them is
  unmatched.

``TorqueIntake`` is the whole intake of one raw command, the same for both plant-side nodes:
the bytes decoded (``attitude_common.cdr``), a non-finite torque or a ``seq`` past the link's
range refused, then this rule; the node only logs and acts.

Two plants with the same samples (two lockstep runs of one scenario, seq and stamps from
0) cannot be told apart by this rule: runs on one host are kept apart by their DDS domain
(``attitude_common.domains``), and this rule guards a run against whatever still reaches
its domain.
"""

from __future__ import annotations

import collections
import enum
import math
import threading
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from typing import Any

from attitude_common import cdr

__all__ = ["AnswerLedger", "Taken", "TorqueIntake", "Verdict"]


class Verdict(enum.Enum):
    """What a received command is to the plant."""

    MATCH = "match"          # answers the newest published sample, first answer: act on it
    LATE = "late"            # answers an older sample still in the window: act, count late
    UNMATCHED = "unmatched"  # answers no sample awaiting an answer: reject, count
    REPEAT = "repeat"        # the same answer to a sample already answered: ignore, count


class AnswerLedger:
    """The samples a plant published that may still be answered, by (seq, stamp [ns]).

    Parameters
    ----------
    window : int
        How many of the newest published samples may be answered [samples], >= 1 (1 in
        lockstep).
    """

    def __init__(self, window: int = 1) -> None:
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise ValueError(f"window: must be an integer >= 1 (got {window!r})")
        self.window = window
        self._open: collections.OrderedDict[tuple[int, int], None] = collections.OrderedDict()
        self._newest: tuple[int, int] | None = None
        # the answered samples still remembered: a second answer to one is a repeat (a
        # restarted controller sends its last answer again), not a foreign command
        self._closed: collections.OrderedDict[tuple[int, int], None] = \
            collections.OrderedDict()
        self.n_match = 0
        self.n_late = 0
        self.n_unmatched = 0
        self.n_repeated = 0

    def reset(self) -> None:
        """Forget every published sample and zero the counters."""
        self._open.clear()
        self._closed.clear()
        self._newest = None
        self.n_match = self.n_late = self.n_unmatched = self.n_repeated = 0

    def checkpoint(self) -> tuple[Any, ...]:
        """The ledger's whole state as plain values (a restarted plant node's)."""
        return (tuple(self._open), tuple(self._closed), self._newest, self.n_match,
                self.n_late, self.n_unmatched, self.n_repeated)

    def restore(self, ckpt: tuple[Any, ...]) -> None:
        """Go on from ``checkpoint``'s tuple."""
        open_, closed, newest, self.n_match, self.n_late, self.n_unmatched, \
            self.n_repeated = ckpt
        self._open = collections.OrderedDict((tuple(k), None) for k in open_)
        self._closed = collections.OrderedDict((tuple(k), None) for k in closed)
        self._newest = None if newest is None else tuple(newest)

    def published(self, seq: int, stamp_ns: int) -> None:
        """Sample ``seq`` stamped ``stamp_ns`` [ns] went out: it may now be answered; the
        oldest one leaves the window."""
        key = (int(seq), int(stamp_ns))
        self._open[key] = None
        self._open.move_to_end(key)
        self._newest = key
        while len(self._open) > self.window:
            self._open.popitem(last=False)

    def unmatched_text(self, seq: int, stamp_ns: int, what: str) -> str:
        """The warning for a command answering no sample (``what``: who rejected it and how,
        e.g. "rejected a torque that answers no sample this plant published")."""
        return (f"{what} (seq {seq}, stamp {stamp_ns * 1e-9:.9f} s): another stack or a "
                f"stray publisher on this domain? {self.n_unmatched} so far")

    def classify(self, seq: int, stamp_ns: int) -> Verdict:
        """The verdict on a command answering ``seq`` stamped ``stamp_ns`` [ns], counted; a
        matched or late sample is closed (its next answer is unmatched).

        Parameters
        ----------
        seq : int
            The command's ``seq``.
        stamp_ns : int
            The command's header stamp [ns].

        Returns
        -------
        Verdict
            MATCH or LATE: act on it; UNMATCHED: reject it; REPEAT: a second answer to one
            of the last ``window + 1`` samples answered, ignored.
        """
        key = (int(seq), int(stamp_ns))
        if key not in self._open:
            if key in self._closed:
                self.n_repeated += 1
                return Verdict.REPEAT
            self.n_unmatched += 1
            return Verdict.UNMATCHED
        del self._open[key]
        self._closed[key] = None
        while len(self._closed) > self.window + 1:
            self._closed.popitem(last=False)
        if key == self._newest:
            self.n_match += 1
            return Verdict.MATCH
        self.n_late += 1
        return Verdict.LATE


@dataclass(frozen=True)
class Taken:
    """What ``TorqueIntake.take`` made of one raw command.

    ``cmd`` is set when it decoded; ``verdict`` is MATCH or LATE for a command to act on;
    otherwise ``refused`` names why (``malformed_torque``, ``non_finite_torque``,
    ``unmatched_torque``, ``repeated_torque``: also the nodes' log-gate keys) and ``why``
    says it in words (the node puts its own verb in front: "rejected", "not sent")."""

    cmd: cdr.TorqueSample | None
    verdict: Verdict | None
    refused: str | None = None
    why: str = ""


class TorqueIntake:
    """The intake of raw ``TorqueCommand`` bytes on the plant side (module docstring).

    Parameters
    ----------
    ledger : AnswerLedger
        The samples this plant published that may be answered.
    seq_max : int
        The largest ``seq`` the plant can answer with (the HIL link's 32 bits).
    lock : threading.Lock, optional
        Taken around the ledger (the HIL bridge's reader thread publishes samples).
    """

    def __init__(self, ledger: AnswerLedger, seq_max: int = 2**63 - 1,
                 lock: threading.Lock | None = None) -> None:
        self.ledger = ledger
        self.seq_max = seq_max
        self._lock: AbstractContextManager[object] = lock if lock is not None else nullcontext()
        self.n_refused = 0  #: malformed, non-finite or out-of-range commands

    def take(self, data: bytes) -> Taken:
        """Decode ``data``, check it and classify it by the answer rule (counted)."""
        try:
            cmd = cdr.decode_torque(data)
        except cdr.CdrError as exc:
            self.n_refused += 1
            return Taken(None, None, "malformed_torque", f"malformed torque ({exc}); "
                                                         f"{self.n_refused} refused so far")
        t = cmd.torque
        if not (math.isfinite(t[0]) and math.isfinite(t[1]) and math.isfinite(t[2])
                and 0 <= cmd.seq <= self.seq_max):
            self.n_refused += 1
            return Taken(cmd, None, "non_finite_torque",
                         f"non-finite torque or seq out of range (seq {cmd.seq}); "
                         f"{self.n_refused} refused so far")
        with self._lock:
            verdict = self.ledger.classify(cmd.seq, cmd.stamp_ns)
            if verdict is Verdict.REPEAT:
                return Taken(cmd, None, "repeated_torque",
                             f"a repeated answer to seq {cmd.seq}, already taken (a "
                             f"restarted controller sends its last answer again); "
                             f"{self.ledger.n_repeated} so far")
            if verdict is not Verdict.UNMATCHED:
                return Taken(cmd, verdict)
            why = self.ledger.unmatched_text(cmd.seq, cmd.stamp_ns,
                                             "a torque that answers no sample of this plant")
        return Taken(cmd, None, "unmatched_torque", why)
