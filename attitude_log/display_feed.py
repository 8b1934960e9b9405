"""The display feed's pure core: the newest message of each topic, handed out at most
``rate_hz`` times a second (no rclpy).

The recorder takes every message of the stack; a live view needs about 30 a second per topic.
Rather than the view subscribing to the per-sample topics (one more DDS delivery per message
for every publisher of the loop), the recorder keeps the newest raw message of each display
topic and republishes it on the feed (``attitude_common.interfaces.display_topic``) on a
fixed wall-clock schedule. Holding a reference to the bytes is all a message costs here.
"""

from __future__ import annotations

from collections.abc import Iterable

MAX_RATE_HZ = 30.0   # a display needs no more [Hz]
#: what a live view shows by default [Hz] (the viewer's and the launcher's --view-rate): its
#: CPU competes with a lockstep run on a small host (docs/live_view.md, "Cost")
DEFAULT_VIEW_RATE_HZ = 10.0


class DisplayFeedError(ValueError):
    """A feed configuration that cannot work (rate out of range)."""


class DisplayFeed:
    """Newest message per topic, released on a fixed schedule of ``1 / rate_hz`` seconds of
    the caller's clock [s]; a topic with nothing new since its last release is skipped."""

    def __init__(self, topics: Iterable[str], rate_hz: float) -> None:
        rate = float(rate_hz)
        if not 0.0 < rate <= MAX_RATE_HZ:
            raise DisplayFeedError(f"display_rate_hz: {rate:g} Hz is not in "
                                   f"(0, {MAX_RATE_HZ:g}] Hz")
        self.period_s = 1.0 / rate
        self.topics = tuple(topics)
        self._newest: dict[str, bytes] = {}
        self._due_s: float | None = None
        self.offered = 0    # messages seen [-]
        self.released = 0   # messages handed out [-]

    def reset(self) -> None:
        """Forget the held messages and the schedule."""
        self._newest.clear()
        self._due_s = None

    def offer(self, topic: str, data: bytes) -> None:
        """Keep ``data`` as ``topic``'s newest message (a topic not in the feed is ignored)."""
        if topic in self.topics:
            self._newest[topic] = data
            self.offered += 1

    def due(self, now_s: float) -> list[tuple[str, bytes]]:
        """What to send at ``now_s`` [s]: each topic's newest message not yet sent, once the
        schedule's next slot has come (the first call opens the schedule); [] otherwise.
        A late call does not push the next slot back, but after a pause of more than a
        period the schedule restarts from now."""
        if self._due_s is not None and now_s < self._due_s:
            return []
        due = self._due_s
        start = now_s if due is None or now_s - due >= self.period_s else due
        self._due_s = start + self.period_s
        out = [(t, self._newest[t]) for t in self.topics if t in self._newest]
        self._newest.clear()
        self.released += len(out)
        return out
