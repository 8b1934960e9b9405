"""The recorder's bookkeeping (attitude_log.ledger) and the writer's flush rule, with
no ROS: what is counted as missing, what is claimed durable, and when data reaches the disk."""

from __future__ import annotations

import json
from pathlib import Path

import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from attitude_log.ledger import DurableWatermark, SequenceGaps
from attitude_log.writer import BagWriter


@settings(max_examples=200, deadline=None)
@given(n=st.integers(3, 400), data=st.data())
def test_gaps_of_one_publisher_are_exactly_the_dropped_numbers(n: int, data: st.DataObject) -> None:
    dropped = data.draw(st.sets(st.integers(2, n - 1), max_size=n - 2))
    tracker = SequenceGaps()
    reported = sum(tracker.see(s) for s in range(1, n + 1) if s not in dropped)
    assert tracker.gaps == reported == len(dropped)
    assert tracker.first == 1


@settings(max_examples=100, deadline=None)
@given(n=st.integers(10, 200), offset=st.integers(1000, 10**6), data=st.data())
def test_two_interleaved_publishers_far_apart_are_told_apart(
        n: int, offset: int, data: st.DataObject) -> None:
    """A second publisher (e.g. an injector starting at 1 beside the plant, which the
    recorder joined at ``offset``): once both were seen, no false gap from the
    interleaving and every real one counted (the documented contract)."""
    drop_a = data.draw(st.sets(st.integers(offset + 1, offset + n - 2), max_size=5))
    drop_b = data.draw(st.sets(st.integers(2, n - 1), max_size=5))
    first = data.draw(st.sampled_from(["a", "b"]))
    rest = data.draw(st.permutations(["a"] * (n - 1) + ["b"] * (n - 1)))
    # each publisher's own order is kept (DDS delivers one writer in order)
    a = iter(s for s in range(offset, offset + n) if s not in drop_a)
    b = iter(s for s in range(1, n + 1) if s not in drop_b)
    tracker = SequenceGaps()
    for who in [first, "b" if first == "a" else "a", *rest]:
        seq = next(a if who == "a" else b, None)
        if seq is not None:
            tracker.see(seq, lambda: 2)
    assert tracker.gaps == len(drop_a) + len(drop_b)
    assert tracker.missed_start == offset - 1   # a's numbers before the recorder joined


def test_unknown_and_repeated_numbers_are_no_gap() -> None:
    tracker = SequenceGaps()
    assert [tracker.see(s) for s in (0, 1, 2, 2, 5, 0, 6)] == [0, 0, 0, 0, 2, 0, 0]
    assert tracker.gaps == 2


def test_a_restarted_publisher_is_no_gap_and_a_late_join_starts_anywhere() -> None:
    tracker = SequenceGaps()
    assert [tracker.see(s) for s in (500, 501, 1, 2, 4)] == [0, 0, 0, 0, 1]
    assert tracker.first == 500 and tracker.gaps == 1
    assert tracker.missed_start == 499   # 1..499 went out before this reader matched


def test_a_stream_that_starts_late_counts_what_it_missed_before() -> None:
    tracker = SequenceGaps()
    assert [tracker.see(s) for s in (615, 616, 618)] == [0, 0, 1]
    assert (tracker.first, tracker.gaps, tracker.missed_start) == (615, 1, 614)
    from_start = SequenceGaps()
    for s in (1, 2, 3):
        from_start.see(s)
    assert from_start.missed_start == 0


def test_watermark_is_the_slowest_seen_topic_and_never_decreases() -> None:
    mark = DurableWatermark(["/attitude", "/torque_cmd", "/plant/truth"])
    assert mark.flushed() == 0                   # nothing written: nothing claimed
    mark.taken("/attitude", 30)
    mark.taken("/torque_cmd", 20)
    mark.taken("/clock", 5)                      # not watched: ignored
    assert not mark.watches("/clock")
    assert mark.flushed() == 20                  # /plant/truth never seen: does not hold it
    mark.taken("/torque_cmd", 10)                # an older stamp (second publisher)
    assert mark.flushed() == 20
    mark.taken("/plant/truth", 15)               # a late topic may not pull it back
    assert mark.flushed() == 20
    mark.taken("/torque_cmd", 40)
    mark.taken("/plant/truth", 35)
    assert mark.flushed() == 30


def test_watermark_waits_for_every_topic_a_run_writer_publishes() -> None:
    """A topic of the run's writers (``/stack/run_writers``) that carried nothing yet holds
    the mark at 0: a recorder whose reader matched the controller late must not report
    attitude and reference durable while every torque so far is missing."""
    mark = DurableWatermark(["/attitude", "/torque_cmd", "/plant/truth"])
    mark.expect(["/attitude", "/torque_cmd", "/clock", "/recorder/status"])  # no truth
    mark.taken("/attitude", 30)
    assert mark.flushed() == 0                   # /torque_cmd expected, nothing written yet
    mark.taken("/torque_cmd", 0)
    assert mark.flushed() == 0
    mark.taken("/torque_cmd", 20)
    assert mark.flushed() == 20                  # /plant/truth has no run writer: no hold
    mark.taken("/attitude", 40)
    mark.taken("/torque_cmd", 40)
    assert mark.flushed() == 40


def _data() -> bytes:
    return b"\x00\x01\x00\x00" + bytes(8)  # a rosgraph_msgs/Clock at t = 0, CDR LE


def test_flush_counts_from_reception_not_from_the_last_flush(tmp_path: Path) -> None:
    """A message that waited in a queue is flushed as soon as it is written once its
    reception is flush_period_s old; a fresh one waits for its own period."""
    now = [100.0]
    writer = BagWriter(tmp_path / "bag", flush_period_s=0.25, monotonic=lambda: now[0])
    try:
        writer.write("/clock", "rosgraph_msgs/msg/Clock", _data(), 1, 1, 1, received_s=99.9)
        assert writer.flush_count == 0 and writer.flush_due is False
        now[0] = 100.2
        writer.write("/clock", "rosgraph_msgs/msg/Clock", _data(), 2, 2, 2, received_s=100.2)
        assert writer.flush_count == 1            # the first was received 0.3 s ago
        writer.write("/clock", "rosgraph_msgs/msg/Clock", _data(), 3, 3, 3, received_s=100.2)
        now[0] = 100.4
        assert not writer.flush_if_due()          # 0.2 s since its reception
        now[0] = 100.46
        assert writer.flush_if_due() and writer.flush_count == 2
        assert not writer.flush_if_due()          # nothing pending
        writer.custom_data["attitude_stack.recording"] = json.dumps({"complete": True})
    finally:
        writer.close()
    meta = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())
    custom = meta["rosbag2_bagfile_information"]["custom_data"]
    assert json.loads(custom["attitude_stack.recording"]) == {"complete": True}


# -- WriterFilter: the run's writers, by GID --------------------------------------------------
def test_writer_filter_holds_until_the_run_writers_come_then_sorts_in_order() -> None:
    from attitude_log.ledger import WriterFilter

    own, stray = b"o" * 16, b"s" * 16
    f = WriterFilter()
    assert f.admit("/attitude", own, 1) is None
    assert f.admit("/attitude", stray, 2) is None
    assert f.admit("/torque_cmd", own, 3) is None
    assert f.set_own([own]) == [1, 3]           # held, the run's, in order of arrival
    assert f.foreign == {"/attitude": 1} and f.foreign_writers == {"/attitude": {stray}}
    assert f.admit("/attitude", own, 4) is True
    assert f.admit("/torque_cmd", stray, 5) is False
    assert f.n_foreign == 2 and not f.held
    assert f.set_own([stray]) == []              # only the first list counts
    assert f.admit("/torque_cmd", stray, 6) is False


def test_a_later_writer_list_adds_writers_only_from_the_first_lists_sender() -> None:
    """A restarted node's new writers come in a later list of the launcher's (same sender
    GID); a list from any other writer changes nothing."""
    from attitude_log.ledger import WriterFilter

    launcher, rogue = b"L" * 16, b"R" * 16
    own, new, stray = b"o" * 16, b"n" * 16, b"s" * 16
    f = WriterFilter()
    f.set_own([own], launcher)
    assert f.admit("/torque_cmd", new, 1) is False      # not yet named: foreign
    f.set_own([stray], rogue)
    f.set_own([stray], None)
    assert f.admit("/torque_cmd", stray, 2) is False
    f.set_own([own, new], launcher)
    assert f.admit("/torque_cmd", new, 3) is True and f.admit("/attitude", own, 4) is True


def test_an_unlisted_writer_is_held_until_a_later_list_names_it_or_its_time_is_up() -> None:
    """A restarted node's first message can reach the recorder before the launcher's list
    that names it: held, then written in order once named; a writer no list names within
    unknown_hold_s is foreign."""
    from attitude_log.ledger import WriterFilter

    launcher, own, new, stray = b"L" * 16, b"o" * 16, b"n" * 16, b"s" * 16
    f = WriterFilter(unknown_hold_s=2.0)
    f.set_own([own], launcher)
    assert f.admit("/torque_cmd", new, 1, now_s=10.0) is None       # held
    assert f.admit("/torque_cmd", stray, 2, now_s=10.5) is None     # held
    assert f.admit("/torque_cmd", new, 3, now_s=11.0) is None
    assert f.expire(11.9) == [] and f.n_foreign == 0
    assert f.set_own([own, new], launcher) == [1, 3]                 # named: in order
    assert f.expire(12.4) == []                                      # stray: 1.9 s held
    assert f.expire(12.5) == [("/torque_cmd", stray)] and f.n_foreign == 1
    assert f.admit("/torque_cmd", new, 4, now_s=13.0) is True


def test_a_repeat_is_the_same_bytes_under_a_written_stamp() -> None:
    from attitude_log.ledger import REPEAT_MEMORY, RepeatFilter

    r = RepeatFilter()
    assert not r.repeat("/torque_cmd", 10, b"a")
    assert r.repeat("/torque_cmd", 10, b"a")            # the same answer again
    assert not r.repeat("/torque_cmd", 10, b"b")        # other bytes: new, written
    assert not r.repeat("/controller/state", 10, b"a")  # another topic
    for stamp in range(11, 11 + REPEAT_MEMORY):
        r.repeat("/torque_cmd", stamp, b"x")
    assert not r.repeat("/torque_cmd", 10, b"b")        # forgotten past the memory
    assert r.repeated == {"/torque_cmd": 1}
    assert not r.repeat("/clock", 5, b"t", drop=False)     # remembered, not dropped
    assert not r.repeat("/clock", 5, b"t", drop=False)     # outside a restart's window
    assert r.repeat("/clock", 5, b"t")                     # inside it: the first copy counts


def test_writer_filter_off_writes_everything_and_overflow_releases_all() -> None:
    from attitude_log.ledger import WriterFilter

    assert WriterFilter(check=False).admit("/attitude", b"x" * 16, 1) is True
    f = WriterFilter(hold_limit=2)
    assert f.admit("/a", b"1" * 16, "a") is None
    assert f.admit("/a", b"2" * 16, "b") is None
    assert f.admit("/a", b"3" * 16, "c") is None and not f.checked  # past the limit
    assert f.release() == ["a", "b", "c"]                           # nothing lost
    assert f.admit("/a", b"4" * 16, "d") is True and f.n_foreign == 0


# -- the chunk indexes on disk: a long recording's memory stays flat ---------------------
def _flush_chunks(writer: BagWriter, first: int, n: int) -> None:
    for i in range(first, first + n):
        writer.write("/clock", "rosgraph_msgs/msg/Clock", _data(), i * 10_000_000, i, i)
        writer.flush()                     # one chunk per message: the worst case


def test_chunk_indexes_go_to_disk_and_the_summary_still_has_every_one(tmp_path: Path) -> None:
    """The MCAP summary written through SpilledChunkIndex lists every chunk, a reader
    finds every message through it, and the spill file is gone at close."""
    from mcap.reader import make_reader

    from attitude_log.writer import SpilledChunkIndex

    with BagWriter(tmp_path / "bag", flush_period_s=0.25) as writer:
        writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        assert isinstance(writer._writer._Writer__chunk_indices, SpilledChunkIndex)  # type: ignore[attr-defined]
        _flush_chunks(writer, 1, 300)
        spill = writer._chunk_index.path
        assert spill.exists() and spill.stat().st_size > 0
    assert not spill.exists()
    with open(writer.mcap_path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and len(summary.chunk_indexes) >= 300
        times = [m.log_time for _s, _c, m in reader.iter_messages()]
    assert times == [i * 10_000_000 for i in range(1, 301)]


def test_a_long_recordings_python_memory_does_not_grow_with_its_chunks(
        tmp_path: Path) -> None:
    """tracemalloc over 3,000 more chunks after 500: what the writer keeps grows by less
    than 20 bytes a chunk (the mcap writer's own list kept ~470 bytes a chunk, measured: a
    recorder flushing 4 times a second grew 17-20 MB/h)."""
    import gc
    import tracemalloc

    with BagWriter(tmp_path / "bag", flush_period_s=0.25) as writer:
        writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        _flush_chunks(writer, 1, 500)
        gc.collect()
        tracemalloc.start()
        try:
            before = tracemalloc.take_snapshot()
            _flush_chunks(writer, 501, 3000)
            gc.collect()
            after = tracemalloc.take_snapshot()
        finally:
            tracemalloc.stop()
        grown = sum(s.size_diff for s in after.compare_to(before, "filename"))
    assert grown < 20 * 3000, f"{grown} bytes for 3000 chunks"
