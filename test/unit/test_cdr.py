"""attitude_ctrl.cdr against rclpy's own (de)serialization, for every field and for
frame_id/string lengths that exercise every alignment: an encoding has rclpy's length and
deserializes with rclpy to the same message; a decoding of rclpy's bytes gives every value.
(Bytes are not compared whole: rclpy leaves alignment padding uninitialized, ours is 0.)"""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock

from attitude_ctrl import cdr
from msg_defs.msg import AttitudeMRP, AttitudeReference, ControllerState, PlantTruth, TorqueCommand

f64 = st.floats(allow_nan=False, width=64)
vec = st.tuples(f64, f64, f64)
u64 = st.integers(0, 2**64 - 1)
text = st.text(st.characters(codec="utf-8", exclude_characters="\0"), max_size=13)
stamp = st.integers(0, 2**31 * 10**9 - 1)


def _stamped(msg, stamp_ns: int, frame_id: str):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    msg.header.frame_id = frame_id
    return msg


def _v(msg_vec, v) -> None:
    msg_vec.x, msg_vec.y, msg_vec.z = v


def _same(ours: bytes, theirs: bytes, msg) -> None:
    assert len(ours) == len(theirs)
    assert ours[:4] == theirs[:4] == cdr.ENCAPSULATION
    assert deserialize_message(ours, type(msg)) == msg


@given(stamp, text, vec, u64, st.booleans())
def test_attitude(stamp_ns: int, frame: str, q, seq: int, stale: bool) -> None:
    msg = _stamped(AttitudeMRP(seq=seq, stale=stale), stamp_ns, frame)
    _v(msg.q, q)
    data = serialize_message(msg)
    _same(cdr.encode_attitude(stamp_ns, frame.encode(), q, seq, stale), data, msg)
    assert cdr.decode_attitude(data) == (stamp_ns, frame, q, seq, stale)


@given(stamp, text, u64, vec, st.booleans(), st.booleans())
def test_torque(stamp_ns: int, frame: str, seq: int, tau, sat: bool, held: bool) -> None:
    msg = _stamped(TorqueCommand(seq=seq, saturated=sat, held=held), stamp_ns, frame)
    _v(msg.torque, tau)
    data = serialize_message(msg)
    _same(cdr.encode_torque(stamp_ns, frame.encode(), seq, tau, sat, held), data, msg)
    assert cdr.decode_torque(data) == (stamp_ns, frame, seq, tau, sat, held)


@given(stamp, text, st.tuples(vec, vec, vec, vec), text)
def test_reference(stamp_ns: int, frame: str, vs, trajectory: str) -> None:
    msg = _stamped(AttitudeReference(trajectory=trajectory), stamp_ns, frame)
    for field, v in zip((msg.q_d, msg.q_d_dot, msg.q_d_ddot, msg.q_d_dddot), vs, strict=True):
        _v(field, v)
    data = serialize_message(msg)
    _same(cdr.encode_reference(stamp_ns, frame.encode(), *vs, trajectory.encode()), data, msg)
    assert cdr.decode_reference(data) == (stamp_ns, frame, *vs, trajectory)


@given(stamp, text, u64, st.tuples(vec, vec, vec, vec), u64)
def test_truth(stamp_ns: int, frame: str, seq: int, vs, n_rej: int) -> None:
    msg = _stamped(PlantTruth(seq=seq, n_rejected_torque=n_rej), stamp_ns, frame)
    for field, v in zip((msg.q, msg.omega, msg.torque_applied, msg.torque_disturbance), vs,
                        strict=True):
        _v(field, v)
    data = serialize_message(msg)
    _same(cdr.encode_truth(stamp_ns, frame.encode(), seq, *vs, n_rej), data, msg)


@settings(max_examples=200)
@given(stamp, text, u64, st.tuples(vec, vec, vec, vec), st.lists(f64, min_size=6, max_size=6),
       st.tuples(u64, u64, u64, u64, u64), st.integers(0, 255), text)
def test_state(stamp_ns: int, frame: str, seq: int, vs, theta, counters, status: int,
               status_text: str) -> None:
    msg = _stamped(ControllerState(
        seq=seq, theta_hat=theta, n_rejected_attitude=counters[0],
        n_rejected_reference=counters[1], n_rejected_stamp=counters[2], n_stale=counters[3],
        n_steps=counters[4], status=status, status_text=status_text), stamp_ns, frame)
    for field, v in zip((msg.e, msg.e_f, msg.p, msg.torque), vs, strict=True):
        _v(field, v)
    data = serialize_message(msg)
    _same(cdr.encode_state(stamp_ns, frame.encode(), seq, *vs, theta, counters, status,
                           status_text.encode()), data, msg)


@given(stamp)
def test_clock(stamp_ns: int) -> None:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(stamp_ns, 10**9)
    _same(cdr.encode_clock(stamp_ns), serialize_message(msg), msg)


def test_field_lists_match_the_message_definitions() -> None:
    """The struct layouts above mirror these field lists; a new or reordered field in a
    .msg file must be mirrored in attitude_ctrl.cdr."""
    assert list(AttitudeMRP.get_fields_and_field_types()) == ["header", "q", "seq", "stale"]
    assert list(TorqueCommand.get_fields_and_field_types()) == [
        "header", "seq", "torque", "saturated", "held"]
    assert list(AttitudeReference.get_fields_and_field_types()) == [
        "header", "q_d", "q_d_dot", "q_d_ddot", "q_d_dddot", "trajectory"]
    assert list(PlantTruth.get_fields_and_field_types()) == [
        "header", "seq", "q", "omega", "torque_applied", "torque_disturbance",
        "n_rejected_torque"]
    assert list(ControllerState.get_fields_and_field_types()) == [
        "header", "seq", "e", "e_f", "p", "torque", "theta_hat", "n_rejected_attitude",
        "n_rejected_reference", "n_rejected_stamp", "n_stale", "n_steps", "status",
        "status_text"]


@pytest.mark.parametrize("data", [
    b"", b"\x00\x01\x00\x00", b"\x00\x00\x00\x00" + bytes(40),          # too short, big endian
    b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 200) + b"x",        # frame_id overruns
    b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 0) + bytes(40),     # length 0
    b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 2) + b"xy" + bytes(40),  # no NUL
    b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 2 * 10**9, 1) + bytes(44),  # nanosec
    b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 3) + b"\xff\xfe\0" + bytes(40),  # UTF-8
])
def test_malformed_bytes_raise_cdr_error(data: bytes) -> None:
    for decode in (cdr.decode_attitude, cdr.decode_torque, cdr.decode_reference):
        with pytest.raises(cdr.CdrError):
            decode(data)


def test_truncated_messages_raise() -> None:
    good = cdr.encode_reference(5, b"inertial", (1, 2, 3), (0, 0, 0), (0, 0, 0), (0, 0, 0),
                                b"paper")
    for n in range(len(good)):
        with pytest.raises(cdr.CdrError):
            cdr.decode_reference(good[:n])
    att = cdr.encode_attitude(5, b"body", (1.0, 2.0, 3.0), 7)
    for n in range(len(att) - 1):  # the last byte may be trailing padding
        with pytest.raises(cdr.CdrError):
            cdr.decode_attitude(att[:n])
