"""The HIL bridge's link rules as a pure core: device clock -> ROS stamps, and link silence.

No rclpy, no threads, no clocks: the bridge (``attitude_hil.bridge``) passes in the times it
read and holds its lock around the calls (its reader thread and main thread share them).
The rules are those of ``docs/hil_protocol.md`` ("Timing (realtime)"):

* ``DeviceClock``: a device sample taken at device time ``time_ns`` and received at ROS
  time ``rx_ns`` is stamped ``time_ns + offset``, offset = the minimum of ``rx_ns - time_ns``
  over the last ``window`` samples (the device clock aligned to ROS time plus the smallest
  one-way delay seen); published stamps are kept strictly increasing.
* ``LinkWatch``: the link is *stale* once no good device sample came for longer than
  ``stale_timeout_ns`` and none is waiting to be read; the next good sample ends it. Each
  stale episode is one outage.
* ``round_trip_ns``: the bridge -> device -> bridge wire time from an ATTITUDE frame's ack
  fields.
"""

from __future__ import annotations

import collections
from collections.abc import Callable

__all__ = ["OFFSET_WINDOW", "DeviceClock", "LinkWatch", "round_trip_ns"]

OFFSET_WINDOW = 256  # samples over which the clock offset's minimum is taken


class DeviceClock:
    """Device sample times -> ROS stamps (sliding-window minimum offset, increasing stamps).

    Parameters
    ----------
    window : int
        Number of most recent samples whose offsets the minimum is taken over [-], >= 1.
    """

    def __init__(self, window: int = OFFSET_WINDOW) -> None:
        if window < 1:
            raise ValueError(f"window: must be >= 1 (got {window})")
        self.window = window
        self.reset()

    def reset(self) -> None:
        """Forget every offset and the last stamp."""
        self.n = 0  # samples seen
        # (sample index, offset [ns]) with increasing offsets: the window's minimum first
        self._mins: collections.deque[tuple[int, int]] = collections.deque()
        self.last_stamp_ns = 0

    @property
    def offset_ns(self) -> int | None:
        """The current offset [ns] (ROS time - device time); None before any sample."""
        return self._mins[0][1] if self._mins else None

    def stamp(self, time_ns: int, rx_ns: int, publish: bool = True) -> int:
        """Take one device sample and return its ROS stamp.

        Parameters
        ----------
        time_ns : int
            The sample's device time [ns] (monotonic device clock, any epoch).
        rx_ns : int
            ROS time at its reception [ns].
        publish : bool
            True if the stamp is published (the next stamp must exceed it); False for a
            sample that only feeds the offset (before the start).

        Returns
        -------
        int
            ``max(time_ns + offset, last published stamp + 1)`` [ns].
        """
        off = rx_ns - time_ns
        mins = self._mins
        while mins and mins[-1][1] >= off:
            mins.pop()
        mins.append((self.n, off))
        if mins[0][0] <= self.n - self.window:
            mins.popleft()
        self.n += 1
        stamp_ns = max(time_ns + mins[0][1], self.last_stamp_ns + 1)
        if publish:
            self.last_stamp_ns = stamp_ns
        return stamp_ns


class LinkWatch:
    """The stale-link state machine.

    Parameters
    ----------
    stale_timeout_ns : int
        Silence after which the link is stale [ns], > 0.
    """

    def __init__(self, stale_timeout_ns: int) -> None:
        if stale_timeout_ns <= 0:
            raise ValueError(f"stale_timeout_ns: must be > 0 (got {stale_timeout_ns})")
        self.stale_timeout_ns = stale_timeout_ns
        self.reset()

    def reset(self) -> None:
        """No sample seen, not stale, no outages."""
        self.last_rx_ns: int | None = None
        self.stale = False
        self.n_outages = 0

    def frame(self, rx_ns: int) -> bool:
        """A good device sample arrived: the link is live again.

        Parameters
        ----------
        rx_ns : int
            Its reception time [ns] (the monotonic clock ``check`` is given).

        Returns
        -------
        bool
            True if it ended a stale episode (the loop resumes).
        """
        self.last_rx_ns = rx_ns
        was_stale, self.stale = self.stale, False
        return was_stale

    def check(self, now_ns: int, frames_waiting: Callable[[], bool]) -> tuple[bool, bool]:
        """The periodic silence check.

        Parameters
        ----------
        now_ns : int
            Now [ns] (the clock of ``frame``'s ``rx_ns``).
        frames_waiting : callable
            ``() -> bool``: frames are waiting to be read (then the reader is late, the
            device not silent). Called only when the device looks silent.

        Returns
        -------
        (silent, newly) : (bool, bool)
            Whether this check found the device silent (no sample for longer than the
            timeout and none waiting: the link is stale, the bridge publishes the last
            sample marked stale), and whether it began the episode (one outage counted).
            (False, False) leaves ``stale`` as it was: only a sample ends an episode.
        """
        last = self.last_rx_ns
        if (last is not None and now_ns - last <= self.stale_timeout_ns) or frames_waiting():
            return False, False
        newly = not self.stale
        self.stale = True
        self.n_outages += newly
        return True, newly


def round_trip_ns(ack_seq: int, ack_time_ns: int, ack_delay_ns: int, rx_ns: int) -> int | None:
    """Wire round trip bridge -> device -> bridge from an ATTITUDE frame's ack fields.

    Parameters
    ----------
    ack_seq : int
        Seq of the TORQUE frame the device acknowledges; 0: none.
    ack_time_ns : int
        That frame's bridge send time [ns] (bridge monotonic clock).
    ack_delay_ns : int
        How long the device held it before this frame [ns].
    rx_ns : int
        Bridge monotonic time at this frame's reception [ns].

    Returns
    -------
    int or None
        ``rx_ns - ack_time_ns - ack_delay_ns`` [ns]; None if there is no ack, the ack time
        is not in (0, rx_ns], or the result is negative.
    """
    if not ack_seq or not 0 < ack_time_ns <= rx_ns:
        return None
    rtt = rx_ns - ack_time_ns - ack_delay_ns
    return rtt if rtt >= 0 else None
