"""Pairing attitude samples with the reference at their stamp (pure, no rclpy).

Two policies, one per time mode:

- ``exact`` (lockstep): a sample is stepped only with the reference stamped exactly at the
  sample's stamp. Which reference pairs with which sample is then fixed by the stamps alone,
  never by arrival order, so lockstep runs are deterministic.
- ``extrapolate`` (realtime): the newest reference is brought to the sample's stamp with its
  own derivatives, a third-order Taylor step (q_d, q̇_d, q̈_d, q⃛_d are all carried), refused
  when it is older or newer than ``max_age_s``.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import numpy as np

from attitude_ctrl.reference import ReferenceSample

POLICIES = ("exact", "extrapolate")


class ReferenceBufferError(ValueError):
    """A reference buffer was configured with a bad value."""


def taylor_step(q_d: Any, q_d_dot: Any, q_d_ddot: Any, q_d_dddot: Any, h: Any
                ) -> tuple[Any, Any, Any, Any]:
    """q_d and its three derivatives brought forward by ``h`` [s] (negative: backward):
    the third-order Taylor step of ``extrapolate``, q⃛_d held. Elementwise, so it also
    takes columns: (n, 3) arrays with ``h`` of shape (n, 1) (the report brings every
    reference of a log to its truth stamps with it).

    Returns
    -------
    tuple of 4 arrays
        q_d [-], q̇_d [1/s], q̈_d [1/s²], q⃛_d [1/s³] at the new time.
    """
    q3 = q_d_dddot
    q2 = q_d_ddot + q3 * h
    q1 = q_d_dot + q_d_ddot * h + q3 * (0.5 * h * h)
    q0 = q_d + q_d_dot * h + q_d_ddot * (0.5 * h * h) + q3 * (h * h * h / 6.0)
    return q0, q1, q2, q3


def extrapolate(ref: ReferenceSample, dt_s: float) -> ReferenceSample:
    """Bring ``ref`` forward by ``dt_s`` [s] (negative: backward) with its derivatives.

    Third-order Taylor expansion (``taylor_step``); q⃛_d is held. Exact for trajectories
    whose q⃛_d is constant over the step, error O(dt⁴) in q_d otherwise.
    """
    if dt_s == 0.0:
        return ref
    return ReferenceSample(*taylor_step(ref.q_d, ref.q_d_dot, ref.q_d_ddot, ref.q_d_dddot,
                                        dt_s))


class ReferenceBuffer:
    """Holds recent references and answers "the reference at stamp t" per policy.

    ``capacity`` bounds memory: the oldest reference is dropped past it [references].
    ``max_age_s`` bounds extrapolation in the ``extrapolate`` policy [s].
    """

    def __init__(self, policy: str = "exact", capacity: int = 1000, max_age_s: float = 0.5):
        if policy not in POLICIES:
            raise ReferenceBufferError(f"policy: {policy!r} is not one of {POLICIES}")
        if capacity < 1:
            raise ReferenceBufferError(f"capacity: must be >= 1, got {capacity}")
        if not (np.isfinite(max_age_s) and max_age_s > 0.0):
            raise ReferenceBufferError(f"max_age_s: must be finite and > 0, got {max_age_s}")
        self.policy = policy
        self.capacity = capacity
        self.max_age_ns = int(max_age_s * 1e9)
        self._refs: OrderedDict[int, ReferenceSample] = OrderedDict()
        self._newest_ns: int | None = None

    def __len__(self) -> int:
        return len(self._refs)

    def clear(self) -> None:
        self._refs.clear()
        self._newest_ns = None

    def add(self, stamp_ns: int, ref: ReferenceSample) -> bool:
        """Store a reference; False (and nothing stored) if it is not finite."""
        if not ref.is_finite():
            return False
        self._refs[stamp_ns] = ref
        self._refs.move_to_end(stamp_ns)
        if self._newest_ns is None or stamp_ns > self._newest_ns:
            self._newest_ns = stamp_ns
        while len(self._refs) > self.capacity:
            self._refs.popitem(last=False)
        return True

    def lookup(self, stamp_ns: int) -> ReferenceSample | None:
        """The reference for a sample at ``stamp_ns``, or None when there is none (yet)."""
        if self.policy == "exact":
            return self._refs.get(stamp_ns)
        if self._newest_ns is None:
            return None
        dt_ns = stamp_ns - self._newest_ns
        if abs(dt_ns) > self.max_age_ns:
            return None
        return extrapolate(self._refs[self._newest_ns], dt_ns * 1e-9)

    def discard_before(self, stamp_ns: int) -> None:
        """Forget references older than ``stamp_ns`` (already consumed); the newest stays."""
        for t in [t for t in self._refs if t < stamp_ns and t != self._newest_ns]:
            del self._refs[t]
