"""A cheap gate for warnings on a node's input paths (pure: no rclpy).

rclpy's ``logger.warning(..., throttle_duration_sec=1.0)`` costs about 0.35 ms per call here
even when it suppresses the message (it inspects the caller's frame on every call:
measured, 352 µs a call). On a path that a flood of bad or foreign messages reaches, such as
a plant rejecting 200 stray torque commands a second, that is 7 % of a core taken from the
node's own loop, and a realtime plant under load then missed torques (42 stale-torque
periods in 20 s where a clean run beside it had 1). ``LogGate`` decides with one monotonic
clock read (this is log rate limiting, never control timing) and the node calls its logger,
and builds the message, only when one is due.
"""

from __future__ import annotations

import time
from collections.abc import Callable

__all__ = ["LogGate"]


class LogGate:
    """At most one message per ``key`` every ``period_s`` [s] of monotonic time.

    ``gate(key)`` is True when a message for ``key`` may go out now (and starts the next
    period); ``suppressed(key)`` says how many calls were held back since the last one that
    went out, for the message to mention. ``clock_ns`` is the clock [ns] (a test passes its
    own).
    """

    def __init__(self, period_s: float = 1.0,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        if not period_s >= 0.0:
            raise ValueError(f"period_s: must be >= 0 [s] (got {period_s!r})")
        self.period_ns = round(period_s * 1e9)
        self._clock = clock_ns
        self._next: dict[str, int] = {}
        self._held: dict[str, int] = {}

    def __call__(self, key: str) -> bool:
        now = self._clock()
        if now < self._next.get(key, now):
            self._held[key] = self._held.get(key, 0) + 1
            return False
        self._next[key] = now + self.period_ns
        return True

    def suppressed(self, key: str) -> int:
        """Calls held back for ``key`` since its last message went out (then reset)."""
        return self._held.pop(key, 0)
