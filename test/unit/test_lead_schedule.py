"""LeadSchedule: which reference stamps the lockstep reference node publishes at a tick."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from attitude_ctrl.reference import LeadSchedule, OffGridTickError

P = 10_000_000  # 100 Hz [ns]


def test_first_tick_publishes_the_lead_window() -> None:
    s = LeadSchedule(P, 100_000_000)
    assert s.due(0) == [k * P for k in range(11)]


def test_later_ticks_publish_only_new_stamps() -> None:
    s = LeadSchedule(P, 100_000_000)
    s.due(0)
    assert s.due(5 * P) == [k * P for k in range(11, 16)]
    assert s.due(10 * P) == [k * P for k in range(16, 21)]


def test_a_repeated_tick_gets_its_whole_window_again() -> None:
    s = LeadSchedule(P, 3 * P)
    assert s.due(0) == [0, P, 2 * P, 3 * P]
    assert s.due(0) == [0, P, 2 * P, 3 * P]
    assert s.due(2 * P) == [4 * P, 5 * P]


def test_off_grid_tick_is_rejected_and_leaves_the_state() -> None:
    s = LeadSchedule(P, 2 * P)
    s.due(0)
    before = (s.next_k, s.last_tick_ns)
    with pytest.raises(OffGridTickError, match="rate_hz must equal the plant's"):
        s.due(P + 1)
    with pytest.raises(OffGridTickError):
        s.due(-P)
    assert (s.next_k, s.last_tick_ns) == before
    assert s.due(P) == [3 * P]


def test_reset_starts_over() -> None:
    s = LeadSchedule(P, P)
    s.due(0)
    s.due(P)
    s.reset()
    assert s.due(0) == [0, P]


def test_bad_construction() -> None:
    with pytest.raises(ValueError, match="period_ns"):
        LeadSchedule(0, 0)
    with pytest.raises(ValueError, match="lead_ns"):
        LeadSchedule(P, -1)


@given(clock_every=st.integers(1, 50), lead_samples=st.integers(0, 80),
       n_samples=st.integers(1, 400))
def test_every_sample_is_covered_once_before_the_plant_needs_it(
        clock_every: int, lead_samples: int, n_samples: int) -> None:
    """The plant's pattern (a tick every clock_every samples and at the last): with a lead
    of at least one clock period every sample's reference is out by the tick that precedes
    it, and no stamp is published twice."""
    lead_samples = max(lead_samples, clock_every - 1)
    s = LeadSchedule(P, lead_samples * P)
    out: list[int] = []
    for k in range(n_samples):
        if k % clock_every == 0 or k == n_samples - 1:
            out += s.due(k * P)
        assert k * P in out, (k, out[-3:])
    assert len(out) == len(set(out))
    assert out == sorted(out)
