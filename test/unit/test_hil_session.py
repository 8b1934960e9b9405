"""The HIL bridge's link session without ROS (``attitude_hil.session.DeviceSession``): the
frame checks and their counters, the HELLO against the bridge's mode and period, and the
lockstep bookkeeping of the waited sample, its copies and the answer sent again. <1 s."""

from __future__ import annotations

from attitude_hil.protocol import (
    HELLO_STEP,
    Attitude,
    Frame,
    Hello,
    MsgType,
    ProtocolError,
    pack_attitude,
    pack_hello,
)
from attitude_hil.session import DeviceSession, Received, Resend

PERIOD = 10_000_000


def _session(lockstep: bool = True) -> DeviceSession:
    return DeviceSession(lockstep, PERIOD, 500_000_000, "lockstep" if lockstep else "realtime",
                         100.0)


def _att(seq: int, k: int, q: tuple[float, float, float] = (0.1, 0.2, 0.3)) -> Frame:
    return Frame(MsgType.ATTITUDE, seq, k * PERIOD, pack_attitude(Attitude(q)))


def test_every_check_is_counted_and_a_good_frame_passes() -> None:
    s = _session()
    assert isinstance(s.receive(ProtocolError("crc", "bad crc"), 0), ProtocolError)
    off_grid = Frame(MsgType.ATTITUDE, 1, PERIOD + 1, pack_attitude(Attitude((0.0,) * 3)))
    assert isinstance(s.receive(off_grid, 0), ProtocolError)
    assert isinstance(s.receive(Frame(MsgType.TORQUE, 2, 0, b""), 0), ProtocolError)
    got = s.receive(_att(3, 0), 5)
    assert isinstance(got, Received) and got.q == (0.1, 0.2, 0.3) and got.hello is None
    replay = s.receive(_att(3, 0), 6)  # the same seq again: the window refuses it
    assert isinstance(replay, ProtocolError) and replay.kind == "replay"
    assert s.counts == {"frames_in": 1, "frames_out": 0, "crc": 1, "auth": 0, "replay": 1,
                        "malformed": 2}


def test_a_hello_of_the_other_mode_or_period_is_a_mode_error() -> None:
    s = _session(lockstep=True)
    got = s.receive(Frame(MsgType.HELLO, 1, 0, pack_hello(Hello(HELLO_STEP, PERIOD))), 0)
    assert isinstance(got, Received) and got.first and s.mode_error is None
    again = s.receive(Frame(MsgType.HELLO, 2, 0, pack_hello(Hello(HELLO_STEP, PERIOD))), 0)
    assert isinstance(again, Received) and not again.first
    s.receive(Frame(MsgType.HELLO, 3, 0, pack_hello(Hello(HELLO_STEP, 2 * PERIOD))), 0)
    assert s.mode_error is not None and "rate_hz" in s.mode_error
    rt = _session(lockstep=False)
    rt.receive(Frame(MsgType.HELLO, 1, 0, pack_hello(Hello(HELLO_STEP, PERIOD))), 0)
    assert rt.mode_error is not None and rt.mode_error.startswith("time_mode: realtime")


def test_lockstep_waits_for_its_sample_keeps_the_newest_copy_and_resends_a_lost_answer(
        ) -> None:
    s = _session()
    s.receive(Frame(MsgType.HELLO, 1, 0, pack_hello(Hello(HELLO_STEP, PERIOD))), 0)
    assert not s.ready()
    assert s.lockstep_sample(_att(2, 0), (0.1, 0.0, 0.0)) == 0 and s.ready()
    assert s.lockstep_sample(_att(3, 0), (0.2, 0.0, 0.0)) == 0  # a copy: the newest kept
    assert s.k_copy_seq == 3 and s.pending_q == (0.2, 0.0, 0.0) and s.n_resent_in == 1
    s.answered(b"\x03\x00\x00\x00payload")
    assert s.k_next == 1 and not s.ready()
    resend = s.lockstep_sample(_att(4, 0), (0.2, 0.0, 0.0))  # sample 0 again: answer lost
    assert isinstance(resend, Resend) and resend.seq == 4
    assert resend.payload[:4] == (4).to_bytes(4, "little") and resend.payload[4:] == b"payload"
    assert s.lockstep_sample(_att(5, 7), (0.0, 0.0, 0.0)) is None and s.n_unexpected == 1
    assert (s.n_resent_in, s.n_resent_out) == (2, 1)
