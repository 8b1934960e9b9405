"""The lockstep rules shared by the plant node and the HIL bridge (attitude_common.lockstep).

Pure, no ROS: tick schedule against a direct count, the answer match, the first-tick retry
and the timeout on injected steady-clock readings. ~10 ms.
"""

from __future__ import annotations

from typing import NamedTuple

from attitude_common.lockstep import RETRY_CLOCK_NS, AnswerWait, ClockTicks


class Answer(NamedTuple):
    stamp_ns: int


def test_ticks_every_period_of_sim_time_and_at_the_last_sample() -> None:
    period_ns, clock_ns = 10_000_000, 50_000_000  # 100 Hz samples, a tick every 50 ms
    ticks = ClockTicks(clock_ns)
    n = 23
    got = [k for k in range(n) if ticks.due(k * period_ns, last=k == n - 1)]
    assert got == [0, 5, 10, 15, 20, 22]


def test_clock_period_below_the_sample_period_ticks_every_sample() -> None:
    ticks = ClockTicks(1)
    assert all(ticks.due(k * 10_000_000) for k in range(10))


def test_the_answer_is_the_one_with_the_sample_stamp() -> None:
    wait = AnswerWait(seq=3, stamp_ns=30, now_ns=0, timeout_ns=100)
    answers: dict[int, Answer] = {}
    assert wait.take(answers) is None
    answers[3] = Answer(29)          # an answer to an older sample under the same seq
    answers[4] = Answer(40)
    assert wait.take(answers) is None
    assert wait.mismatched == 1 and 3 not in answers and 4 in answers
    answers[3] = Answer(30)
    assert wait.take(answers) == Answer(30)
    assert answers == {4: Answer(40)}


def test_only_the_first_tick_is_announced_again_every_retry_period() -> None:
    first = AnswerWait(seq=0, stamp_ns=0, now_ns=1_000, timeout_ns=10 * RETRY_CLOCK_NS)
    t0 = 1_000
    assert not first.retry_clock(t0 + RETRY_CLOCK_NS)          # not yet: strictly after
    assert first.retry_clock(t0 + RETRY_CLOCK_NS + 1)
    assert not first.retry_clock(t0 + RETRY_CLOCK_NS + 2)      # once per period
    assert first.retry_clock(t0 + 2 * RETRY_CLOCK_NS + 1)
    later = AnswerWait(seq=1, stamp_ns=10, now_ns=t0, timeout_ns=10 * RETRY_CLOCK_NS)
    assert not later.retry_clock(t0 + 5 * RETRY_CLOCK_NS)


def test_timeout_strictly_after_the_deadline() -> None:
    wait = AnswerWait(seq=5, stamp_ns=50, now_ns=100, timeout_ns=1_000)
    assert not wait.timed_out(1_100)
    assert wait.timed_out(1_101)
