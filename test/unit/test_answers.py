"""attitude_common.answers: a torque acts only when it answers a sample the plant published."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from attitude_common import cdr
from attitude_common.answers import AnswerLedger, TorqueIntake, Verdict

PERIOD_NS = 10_000_000


def test_lockstep_takes_the_first_answer_of_the_waited_sample_only() -> None:
    ledger = AnswerLedger(1)
    assert ledger.classify(0, 0) is Verdict.UNMATCHED  # nothing published yet
    ledger.published(0, 0)
    assert ledger.classify(0, 1) is Verdict.UNMATCHED          # right seq, other stamp
    assert ledger.classify(1, PERIOD_NS) is Verdict.UNMATCHED  # a sample not yet sent
    assert ledger.classify(0, 0) is Verdict.MATCH
    assert ledger.classify(0, 0) is Verdict.REPEAT             # answered already: ignored
    ledger.published(1, PERIOD_NS)
    assert ledger.classify(0, 0) is Verdict.REPEAT             # still remembered as answered
    assert ledger.classify(1, PERIOD_NS) is Verdict.MATCH
    ledger.published(2, 2 * PERIOD_NS)
    ledger.classify(2, 2 * PERIOD_NS)
    assert ledger.classify(0, 0) is Verdict.UNMATCHED          # forgotten: window + 1 kept
    assert (ledger.n_match, ledger.n_late, ledger.n_unmatched, ledger.n_repeated) == \
        (3, 0, 4, 2)


def test_two_identical_plants_cannot_be_told_apart_only_the_first_answer_counts() -> None:
    """The limit the module states: another stack's answer to the same seq and stamp
    matches; that is why runs get domains of their own."""
    ledger = AnswerLedger(1)
    ledger.published(5, 5 * PERIOD_NS)
    assert ledger.classify(5, 5 * PERIOD_NS) is Verdict.MATCH
    assert ledger.classify(5, 5 * PERIOD_NS) is Verdict.REPEAT   # never acted on twice


def test_realtime_window_late_and_expired_answers() -> None:
    ledger = AnswerLedger(3)
    stamps = [1_000 + 7 * k for k in range(5)]
    for k, stamp in enumerate(stamps):
        ledger.published(k, stamp)
    assert ledger.classify(4, stamps[4]) is Verdict.MATCH
    assert ledger.classify(3, stamps[3]) is Verdict.LATE
    assert ledger.classify(1, stamps[1]) is Verdict.UNMATCHED  # out of the window
    assert ledger.classify(2, stamps[3]) is Verdict.UNMATCHED  # seq of one, stamp of another
    ledger.reset()
    assert ledger.classify(4, stamps[4]) is Verdict.UNMATCHED
    assert (ledger.n_match, ledger.n_late, ledger.n_unmatched) == (0, 0, 1)


def test_a_stale_copy_is_answerable_under_its_own_stamp() -> None:
    """The HIL bridge republishes the last device sample (same seq) with a new stamp while
    the device is silent: each (seq, stamp) is a sample of its own."""
    ledger = AnswerLedger(4)
    ledger.published(9, 100)
    ledger.published(9, 200)
    assert ledger.classify(9, 200) is Verdict.MATCH
    assert ledger.classify(9, 100) is Verdict.LATE


@given(st.integers(1, 8), st.lists(st.tuples(st.integers(0, 30), st.integers(0, 30)),
                                   max_size=60))
def test_any_answer_acts_at_most_once_and_only_for_a_published_sample(
        window: int, answers: list[tuple[int, int]]) -> None:
    ledger = AnswerLedger(window)
    published: list[tuple[int, int]] = []
    acted: list[tuple[int, int]] = []
    for i, (seq, stamp) in enumerate(answers):
        if i % 2 == 0:
            published.append((i, 10 * i))
            ledger.published(i, 10 * i)
        verdict = ledger.classify(seq, stamp)
        if verdict is Verdict.REPEAT:
            assert (seq, stamp) in acted
        elif verdict is not Verdict.UNMATCHED:
            assert (seq, stamp) in published[-window:]
            acted.append((seq, stamp))
    assert len(acted) == len(set(acted))
    assert ledger.n_match + ledger.n_late == len(acted)
    assert ledger.n_match + ledger.n_late + ledger.n_unmatched + ledger.n_repeated == \
        len(answers)


def test_window_must_be_a_positive_integer() -> None:
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match=r"^window"):
            AnswerLedger(bad)  # type: ignore[arg-type]


def test_the_intake_refuses_what_no_plant_acts_on_and_takes_the_answer() -> None:
    """The one intake of both plant-side nodes (the sim plant, the HIL bridge): malformed
    bytes, a non-finite torque and a seq past the link's range are refused and counted; an
    answer to the waited sample is taken once; a second one is a repeat, never acted on."""
    ledger = AnswerLedger(1)
    intake = TorqueIntake(ledger, seq_max=2**32 - 1)
    ledger.published(7, 70_000_000)
    good = cdr.encode_torque(70_000_000, b"body", 7, (0.1, -0.2, 0.3), False, False)
    assert intake.take(b"\x00\x01\x00").refused == "malformed_torque"
    nan = cdr.encode_torque(70_000_000, b"body", 7, (float("nan"), 0.0, 0.0), False, False)
    big = cdr.encode_torque(70_000_000, b"body", 2**32, (0.0, 0.0, 0.0), False, False)
    assert intake.take(nan).refused == "non_finite_torque"
    assert intake.take(big).refused == "non_finite_torque"
    assert intake.n_refused == 3 and ledger.n_unmatched == 0
    taken = intake.take(good)
    assert taken.verdict is Verdict.MATCH and taken.cmd is not None
    assert taken.cmd.torque == (0.1, -0.2, 0.3) and taken.refused is None
    again = intake.take(good)
    assert again.refused == "repeated_torque" and "seq 7" in again.why
    assert again.verdict is None
    assert ledger.n_repeated == 1 and ledger.n_unmatched == 0 and intake.n_refused == 3
    other = cdr.encode_torque(80_000_000, b"body", 8, (0.0, 0.0, 0.0), False, False)
    assert intake.take(other).refused == "unmatched_torque" and ledger.n_unmatched == 1
