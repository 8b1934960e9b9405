"""The HIL bridge's pure link core (attitude_hil.link_clock), no ROS, no threads."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from attitude_hil.link_clock import DeviceClock, LinkWatch, round_trip_ns

MS = 1_000_000


@settings(max_examples=150, deadline=None)
@given(window=st.integers(1, 12),
       frames=st.lists(st.tuples(st.integers(0, 10**6), st.integers(-10**5, 10**5),
                                 st.booleans()), min_size=1, max_size=60))
def test_stamps_are_device_time_plus_the_window_minimum_and_increase(
        window: int, frames: list[tuple[int, int, bool]]) -> None:
    """Against the rule written directly: offset = min over the last `window` samples of
    (rx - time); published stamps = max(time + offset, last published + 1)."""
    clock = DeviceClock(window)
    offsets: list[int] = []
    last = 0
    published: list[int] = []
    t = 0
    for dt, delay, publish in frames:
        t += dt
        rx = t + 5 * MS + delay
        offsets.append(rx - t)
        expect = max(t + min(offsets[-window:]), last + 1)
        got = clock.stamp(t, rx, publish)
        assert got == expect
        assert clock.offset_ns == min(offsets[-window:])
        if publish:
            last = got
            published.append(got)
    assert all(b > a for a, b in itertools.pairwise(published))


def test_offset_window_forgets_an_old_minimum_and_reset() -> None:
    clock = DeviceClock(3)
    assert clock.offset_ns is None
    assert clock.stamp(0, 100) == 100          # offset 100
    assert clock.stamp(10, 150) == 110         # min(100, 140)
    assert clock.stamp(20, 160) == 120
    assert clock.stamp(30, 170) == 170         # 100 left the window: min(140, 140, 140)
    assert clock.stamp(40, 150, publish=False) == 171  # offset 110, 150 <= 170; unpublished
    assert clock.stamp(35, 200) == 171         # 35 + 110 = 145 < last published 170 + 1
    clock.reset()
    assert clock.offset_ns is None and clock.last_stamp_ns == 0 and clock.n == 0
    assert clock.stamp(5, 7) == 7
    with pytest.raises(ValueError, match="window"):
        DeviceClock(0)


def test_stale_link_state_machine() -> None:
    watch = LinkWatch(100 * MS)
    none_waiting = lambda: False  # noqa: E731
    assert watch.check(0, none_waiting) == (True, True)  # never heard from: stale at once
    assert watch.n_outages == 1
    assert watch.check(10 * MS, none_waiting) == (True, False)  # the same episode
    assert watch.check(11 * MS, lambda: True) == (False, False) and watch.stale  # reader late
    assert watch.frame(20 * MS) is True  # resumed
    assert not watch.stale
    assert watch.check(120 * MS, none_waiting) == (False, False)  # exactly the timeout: not
    assert watch.check(121 * MS, lambda: True) == (False, False)  # frames waiting: not
    assert watch.check(121 * MS, none_waiting) == (True, True)
    assert watch.n_outages == 2
    assert watch.frame(130 * MS) is True and watch.frame(131 * MS) is False
    calls = []
    watch.check(140 * MS, lambda: calls.append(1) or False)
    assert calls == []  # the link is asked only when the device looks silent
    watch.reset()
    assert (watch.stale, watch.n_outages, watch.last_rx_ns) == (False, 0, None)
    with pytest.raises(ValueError, match="stale_timeout_ns"):
        LinkWatch(0)


def test_round_trip() -> None:
    assert round_trip_ns(7, 1_000, 200, 5_000) == 3_800
    assert round_trip_ns(0, 1_000, 200, 5_000) is None       # no ack
    assert round_trip_ns(7, 0, 0, 5_000) is None             # no ack time
    assert round_trip_ns(7, 6_000, 0, 5_000) is None         # ack from the future
    assert round_trip_ns(7, 1_000, 5_000, 5_000) is None     # negative: discarded
    assert round_trip_ns(7, 5_000, 0, 5_000) == 0
