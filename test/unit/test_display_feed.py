"""The display feed's pure core (attitude_log.display_feed): newest message per topic, on a
fixed schedule, never more often than the rate allows. No ROS."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from attitude_log.display_feed import DisplayFeed, DisplayFeedError

TOPICS = ("/attitude", "/torque_cmd")


def test_the_first_call_releases_the_newest_of_each_topic() -> None:
    feed = DisplayFeed(TOPICS, 30.0)
    feed.offer("/attitude", b"a1")
    feed.offer("/attitude", b"a2")
    feed.offer("/torque_cmd", b"t1")
    feed.offer("/clock", b"c1")   # not in the feed: ignored
    assert feed.due(10.0) == [("/attitude", b"a2"), ("/torque_cmd", b"t1")]
    assert (feed.offered, feed.released) == (3, 2)


def test_nothing_before_the_next_slot_and_nothing_twice() -> None:
    feed = DisplayFeed(TOPICS, 8.0)   # period 0.125 s (times exact in binary)
    feed.offer("/attitude", b"a1")
    assert feed.due(1.0) == [("/attitude", b"a1")]
    feed.offer("/attitude", b"a2")
    assert feed.due(1.0625) == []                      # slot at 1.125 not yet come
    assert feed.due(1.125) == [("/attitude", b"a2")]
    assert feed.due(1.25) == []                        # nothing new: nothing sent
    feed.offer("/torque_cmd", b"t1")
    assert feed.due(1.3125) == []                      # next slot 1.375 (fixed schedule)
    assert feed.due(1.375) == [("/torque_cmd", b"t1")]


def test_a_late_call_keeps_the_schedule_a_pause_restarts_it() -> None:
    feed = DisplayFeed(TOPICS, 8.0)   # period 0.125 s
    feed.offer("/attitude", b"a")
    feed.due(0.0)
    feed.offer("/attitude", b"b")
    assert feed.due(0.1875)                  # late by 0.0625 s: next slot stays at 0.25
    feed.offer("/attitude", b"c")
    assert feed.due(0.25) == [("/attitude", b"c")]
    feed.offer("/attitude", b"d")
    assert feed.due(0.5)                     # a pause of a period or more: restart
    feed.offer("/attitude", b"e")
    assert feed.due(0.5625) == []            # next slot 0.625, not 0.375
    assert feed.due(0.625) == [("/attitude", b"e")]


def test_reset_forgets_held_messages_and_the_schedule() -> None:
    feed = DisplayFeed(TOPICS, 8.0)
    feed.offer("/attitude", b"a")
    feed.due(0.0)
    feed.offer("/attitude", b"b")
    feed.reset()
    assert feed.due(0.0625) == []            # held message gone; the call opens a schedule
    feed.offer("/attitude", b"c")
    assert feed.due(0.125) == []             # its next slot is 0.1875
    assert feed.due(0.1875) == [("/attitude", b"c")]


@pytest.mark.parametrize("rate", [0.0, -1.0, 30.5, math.inf, math.nan])
def test_a_rate_out_of_range_is_refused_naming_the_parameter(rate: float) -> None:
    with pytest.raises(DisplayFeedError, match="display_rate_hz"):
        DisplayFeed(TOPICS, rate)


@settings(max_examples=300, deadline=None)
@given(rate=st.floats(0.5, 30.0),
       events=st.lists(st.tuples(st.floats(0.0, 0.2), st.sampled_from((*TOPICS, "call"))),
                       max_size=200))
def test_never_faster_than_the_rate_and_always_the_newest(
        rate: float, events: list[tuple[float, str]]) -> None:
    """Any interleaving of offers and calls with non-decreasing time: per topic, n releases
    span at least (n - 2) periods (at most T * rate + 2 in a span T: the schedule is fixed,
    so a late slot may be followed closely by an on-time one, never by a burst), each is
    the newest offered before the call, and none repeats without a new offer."""
    feed = DisplayFeed(TOPICS, rate)
    now, serial = 0.0, 0
    newest: dict[str, bytes] = {}
    sent_at: dict[str, list[float]] = {t: [] for t in TOPICS}
    pending: set[str] = set()
    for dt, what in events:
        now += dt
        if what == "call":
            for topic, data in feed.due(now):
                assert data == newest[topic]
                assert topic in pending
                pending.discard(topic)
                sent_at[topic].append(now)
        else:
            serial += 1
            newest[what] = b"%d" % serial
            pending.add(what)
            feed.offer(what, newest[what])
    for times in sent_at.values():
        for i in range(len(times)):
            for j in range(i + 2, len(times)):
                assert times[j] - times[i] >= (j - i - 1) * feed.period_s - 1e-9, times
