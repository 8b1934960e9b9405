"""attitude_common.cdr against rclpy's own (de)serialization, for every field and for
frame_id/string lengths that exercise every alignment: an encoding has rclpy's length and
deserializes with rclpy to the same message; a decoding of rclpy's bytes gives every value.
(Bytes are not compared whole: rclpy leaves alignment padding uninitialized, ours is 0.)

The codecs are generated from the message definitions (``attitude_common.msg_types``): every
stack type round-trips through its generic codec, and a codec built from an edited
definition text follows the edit."""

from __future__ import annotations

import inspect
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock

from attitude_common import cdr, msg_types
from attitude_common import interfaces as itf
from attitude_log.schema import message_definition_text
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


@given(stamp, text, u64, st.tuples(vec, vec, vec, vec), u64, u64)
def test_truth(stamp_ns: int, frame: str, seq: int, vs, n_rej: int, n_unm: int) -> None:
    msg = _stamped(PlantTruth(seq=seq, n_rejected_torque=n_rej, n_rejected_unmatched=n_unm),
                   stamp_ns, frame)
    for field, v in zip((msg.q, msg.omega, msg.torque_applied, msg.torque_disturbance), vs,
                        strict=True):
        _v(field, v)
    data = serialize_message(msg)
    _same(cdr.encode_truth(stamp_ns, frame.encode(), seq, *vs, n_rej, n_unm), data, msg)
    assert cdr.decode_truth(data) == (stamp_ns, frame, seq, *vs, n_rej, n_unm)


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
    assert cdr.decode_state(data) == (stamp_ns, frame, seq, *vs, tuple(theta), counters,
                                      status, status_text)


@given(stamp)
def test_clock(stamp_ns: int) -> None:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(stamp_ns, 10**9)
    _same(cdr.encode_clock(stamp_ns), serialize_message(msg), msg)
    assert cdr.decode_clock(serialize_message(msg)) == (stamp_ns,)


# ----------------------------------------------------------------------------- generated
STACK_TYPES = sorted({s.type for s in (*itf.RECORDED_TOPICS, itf.RECORDER_STATUS, itf.START)})
_LEAF = {"bool": st.booleans(), "uint8": st.integers(0, 255),
         "int32": st.integers(-2**31, 2**31 - 1), "uint32": st.integers(0, 2**32 - 1),
         "uint64": u64, "float64": f64}


def _leaf_values(layout: tuple[msg_types.Field, ...]) -> st.SearchStrategy[list]:
    """Values for every leaf of ``layout``: strings as text, fixed arrays as lists."""
    parts = []
    for f in layout:
        one = text if f.kind == "string" else _LEAF[f.kind]
        parts.append(st.lists(one, min_size=f.count, max_size=f.count) if f.count > 1 else one)
    return st.tuples(*parts).map(list)


def _set(msg, path: str, value) -> None:
    *outer, name = path.split(".")
    for part in outer:
        msg = getattr(msg, part)
    setattr(msg, name, value)


def _get(msg, path: str):
    for part in path.split("."):
        msg = getattr(msg, part)
    return msg


def test_both_layouts_agree_for_every_stack_type() -> None:
    """The hot path's layout (rosidl introspection) is the one the logs' schema text gives."""
    for ros_type in STACK_TYPES:
        assert msg_types.layout_of_type(ros_type) == msg_types.layout_from_definition(
            ros_type, message_definition_text(ros_type)), ros_type


@pytest.mark.parametrize("ros_type", STACK_TYPES)
@settings(max_examples=60)
@given(data=st.data())
def test_every_stack_type_round_trips_with_rclpy(ros_type: str, data: st.DataObject) -> None:
    codec = cdr.codec_of(ros_type)
    cls = msg_types.message_class(ros_type)
    values = data.draw(_leaf_values(codec.fields))
    msg = cls()
    for f, v in zip(codec.fields, values, strict=True):
        _set(msg, f.path, v)
    theirs = serialize_message(msg)
    wire = [v.encode() if f.kind == "string" else v
            for f, v in zip(codec.fields, values, strict=True)]
    ours = codec.encode(wire)
    _same(ours, theirs, msg)
    back = deserialize_message(ours, cls)
    decoded = codec.decode(theirs)
    for f, v, d in zip(codec.fields, values, decoded, strict=True):
        got = _get(back, f.path)
        assert (list(got), list(d)) == (v, v) if f.count > 1 else (got, d) == (v, v), f.path


def test_a_codec_follows_an_edited_definition() -> None:
    """A codec is a function of the definition text: geometry_msgs/Vector3Stamped edited
    into AttitudeMRP's fields (vector renamed q, seq and stale added) is AttitudeMRP on the
    wire, and a field added in the middle of AttitudeMRP moves every field after it."""
    text = message_definition_text("geometry_msgs/msg/Vector3Stamped").replace(
        "Vector3 vector\n", "Vector3 q\nuint64 seq\nbool stale\n", 1)
    edited = cdr.codec_from_definition("geometry_msgs/msg/Edited", text)
    assert edited.fields == cdr.codec_of(itf.ATTITUDE.type).fields
    msg = _stamped(AttitudeMRP(seq=2**63 + 5, stale=True), 1_700_000_000_123_456_789, "imu")
    _v(msg.q, (0.1, -0.2, 0.3))
    data = serialize_message(msg)
    assert edited.decode(data) == (1_700_000_000, 123_456_789, "imu", 0.1, -0.2, 0.3,
                                   2**63 + 5, True)
    encode, decode = edited.bind(cdr.AttitudeSample, "attitude")
    _same(encode(1_700_000_000_123_456_789, b"imu", (0.1, -0.2, 0.3), 2**63 + 5, True),
          data, msg)
    assert decode(data) == cdr.decode_attitude(data)

    real = message_definition_text(itf.ATTITUDE.type)
    added = cdr.codec_from_definition(
        itf.ATTITUDE.type, real.replace("\nuint64 seq", "\nfloat32 gain\nuint64 seq", 1))
    assert [f.path for f in added.fields][5:7] == ["q.z", "gain"]
    encode, decode = added.bind(cdr.AttitudeSample, "attitude")
    wire = encode(5, b"body", (1.0, 2.0, 3.0), 7, True)
    assert decode(wire) == (5, "body", (1.0, 2.0, 3.0), 7, True)
    assert added.decode(wire)[6] == 0.0      # the new field: its default
    assert len(wire) == len(cdr.encode_attitude(5, b"body", (1.0, 2.0, 3.0), 7, True)) + 8
    with pytest.raises(cdr.CdrError, match="no field 'stale'"):
        cdr.codec_from_definition(itf.ATTITUDE.type, real.replace("bool stale", "bool fresh")
                                  ).bind(cdr.AttitudeSample, "attitude")


def test_layouts_the_codec_cannot_handle_are_refused() -> None:
    with pytest.raises(cdr.CdrError, match="seq:float64"):
        cdr.codec_from_definition("x_msgs/msg/V", "float64[] values\n")
    with pytest.raises(msg_types.MessageTypeError, match="not installed"):
        msg_types.message_class("no_such_pkg/msg/Nothing")
    assert msg_types.message_class("geometry_msgs/Vector3") is msg_types.message_class(
        "geometry_msgs/msg/Vector3")


@pytest.mark.parametrize("data", [
    b"", b"\x00\x01\x00\x00", b"\x00\x00\x00\x00" + bytes(40),          # too short, big endian
    b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 200) + b"x",        # frame_id overruns
    b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 0) + bytes(40),     # length 0
    b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 2) + b"xy" + bytes(40),  # no NUL
    b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 2 * 10**9, 1) + bytes(44),  # nanosec
    b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 3) + b"\xff\xfe\0" + bytes(40),  # UTF-8
])
def test_malformed_bytes_raise_cdr_error(data: bytes) -> None:
    for decode in (cdr.decode_attitude, cdr.decode_torque, cdr.decode_reference,
                   cdr.decode_truth, cdr.decode_state):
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


def test_public_signatures_are_those_the_callers_use() -> None:
    """The generated functions keep the hand-written API (names, order, defaults)."""
    def params(fn) -> list[str]:
        return list(inspect.signature(fn).parameters)

    assert params(cdr.encode_attitude) == ["stamp_ns", "frame_id", "q", "seq", "stale"]
    assert inspect.signature(cdr.encode_attitude).parameters["stale"].default is False
    assert params(cdr.encode_torque) == ["stamp_ns", "frame_id", "seq", "torque", "saturated",
                                         "held"]
    assert params(cdr.encode_reference) == ["stamp_ns", "frame_id", "q_d", "q_d_dot",
                                            "q_d_ddot", "q_d_dddot", "trajectory"]
    assert params(cdr.encode_truth) == ["stamp_ns", "frame_id", "seq", "q", "omega",
                                        "torque_applied", "torque_disturbance",
                                        "n_rejected_torque", "n_rejected_unmatched"]
    assert params(cdr.encode_state) == ["stamp_ns", "frame_id", "seq", "e", "e_f", "p",
                                        "torque", "theta_hat", "counters", "status",
                                        "status_text"]
    assert params(cdr.encode_clock) == ["stamp_ns"]
    assert inspect.signature(cdr.encode_attitude).parameters["frame_id"].annotation == "bytes"
    for decode in (cdr.decode_attitude, cdr.decode_torque, cdr.decode_reference,
                   cdr.decode_truth, cdr.decode_state, cdr.decode_clock):
        assert params(decode) == ["data"]
    assert cdr.decode_torque(cdr.encode_torque(1, b"b", 2, (1.0, 2.0, 3.0), True, False)
                             ) == cdr.TorqueSample(1, "b", 2, (1.0, 2.0, 3.0), True, False)
    assert type(cdr.decode_torque(cdr.encode_torque(1, b"", 2, (0, 0, 0), 0, 0))) is \
        cdr.TorqueSample
