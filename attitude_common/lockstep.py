"""The lockstep rules of whatever owns the loop's /clock (the plant node, the HIL bridge).

Pure: no rclpy, no clocks of its own. The node passes in sample stamps [ns of sim time] and
steady-clock readings [ns]; these objects say when a /clock tick is due, which received
torque answers the sample waited on, when to announce the first tick again and when to give
up. The node keeps the transport: publishing, spinning, logging, exiting.
"""

from __future__ import annotations

from typing import Any

from attitude_common.cli import Exit

EXIT_LOCKSTEP_TIMEOUT = Exit.LOCKSTEP_TIMEOUT  # lockstep: a sample was not answered in time
RETRY_CLOCK_NS = 2_000_000_000  # re-announce the first tick while seq 0 is unanswered [ns]


class ClockTicks:
    """When a /clock message goes out: at the first sample, then once ``period_ns`` [ns] of
    sim time has passed since the last one, and at the last sample."""

    def __init__(self, period_ns: int) -> None:
        self.period_ns = period_ns
        self.next_tick_ns = 0

    def due(self, stamp_ns: int, last: bool = False) -> bool:
        """Whether the sample at ``stamp_ns`` carries a tick (and if so, count it).

        Parameters
        ----------
        stamp_ns : int
            Sample stamp [ns of sim time], non-decreasing over calls.
        last : bool
            The run's last sample (always ticks).

        Returns
        -------
        bool
            True when a /clock message goes out with this sample.
        """
        tick = stamp_ns >= self.next_tick_ns or last
        if tick:
            self.next_tick_ns = stamp_ns + self.period_ns
        return tick


class AnswerWait:
    """Waiting for the torque that answers sample ``seq`` stamped ``stamp_ns`` [ns].

    ``now_ns`` [ns, steady clock] starts the wait; it times out ``timeout_ns`` later. The
    first tick can be lost while endpoints are still matching, so for seq 0 only the tick is
    announced again every ``retry_ns``; once a sample was answered every endpoint is matched
    and reliable delivery holds, so later ticks are never repeated (runs stay deterministic).
    """

    def __init__(self, seq: int, stamp_ns: int, now_ns: int, timeout_ns: int,
                 retry_ns: int = RETRY_CLOCK_NS) -> None:
        self.seq, self.stamp_ns = seq, stamp_ns
        self.deadline_ns = now_ns + timeout_ns
        self.retry_ns = retry_ns
        self.retry_at_ns = now_ns + retry_ns
        self.mismatched = 0  # answers under this seq with another stamp, dropped

    def take(self, answers: dict[int, Any]) -> Any | None:
        """Pop ``answers[seq]``: the answer when its stamp is the sample's.

        Parameters
        ----------
        answers : dict of int to object
            Received answers by seq; each has ``stamp_ns`` [ns].

        Returns
        -------
        object or None
            The matching answer, or None (none yet, or one under this seq with another
            stamp, which is dropped and counted in ``mismatched``).
        """
        cand = answers.pop(self.seq, None)
        if cand is None:
            return None
        if cand.stamp_ns == self.stamp_ns:
            return cand
        self.mismatched += 1
        return None

    def retry_clock(self, now_ns: int) -> bool:
        """Whether to publish the first tick again (seq 0 only).

        Parameters
        ----------
        now_ns : int
            Steady-clock reading [ns].

        Returns
        -------
        bool
            True once per ``retry_ns`` [ns] while seq 0 waits.
        """
        if self.seq != 0 or now_ns <= self.retry_at_ns:
            return False
        self.retry_at_ns += self.retry_ns
        return True

    def timed_out(self, now_ns: int) -> bool:
        """True when the steady clock ``now_ns`` [ns] is past the deadline (``timeout_ns``
        [ns] after the wait began) without an answer; same clock as ``retry_clock``."""
        return now_ns > self.deadline_ns
