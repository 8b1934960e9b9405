"""attitude_common.log_gate: at most one message per key and period, counted."""

from __future__ import annotations

import pytest

from attitude_common.log_gate import LogGate


def test_one_message_per_key_and_period_with_the_held_count() -> None:
    now = [0]
    gate = LogGate(1.0, clock_ns=lambda: now[0])
    assert gate("a") and gate("b")          # keys are independent
    assert not gate("a") and not gate("a")
    assert gate.suppressed("a") == 2 and gate.suppressed("a") == 0
    now[0] = 999_999_999
    assert not gate("a")
    now[0] = 1_000_000_000
    assert gate("a") and not gate("a")
    assert gate("b")


def test_period_zero_lets_everything_through_and_bad_periods_are_refused() -> None:
    gate = LogGate(0.0, clock_ns=lambda: 5)
    assert all(gate("k") for _ in range(5))
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match=r"^period_s"):
            LogGate(bad)

