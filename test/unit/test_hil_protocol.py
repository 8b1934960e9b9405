"""HIL link protocol: layout, CRC vector, tags, replay window, stream framing, key files, fuzz."""

from __future__ import annotations

import os
import random
import struct
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from attitude_hil import protocol as hp

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def attitude_frame(seq: int, key: bytes = KEY, q: tuple[float, float, float] = (0.1, -0.2, 0.3),
                   time_ns: int = 1_000_000) -> bytes:
    return hp.encode(key, hp.MsgType.ATTITUDE, seq, time_ns,
                     hp.pack_attitude(hp.Attitude(q, 7, 123, 45)))


def test_crc32_check_value() -> None:
    # the catalogue check value of CRC-32/ISO-HDLC, quoted in docs/hil_protocol.md
    assert hp.crc32(b"123456789") == 0xCBF43926


def test_layout_and_round_trip() -> None:
    f = attitude_frame(5)
    assert len(f) == 18 + 40 + 16 + 4 == hp.MAX_FRAME_LEN
    assert f[:2] == b"\xa5\x5a" and f[2] == 1 and f[3] == 1
    assert struct.unpack_from("<HIQ", f, 4) == (40, 5, 1_000_000)
    assert struct.unpack_from("<I", f, len(f) - 4)[0] == hp.crc32(f[:-4])
    assert f[-20:-4] == hp.tag(KEY, f[:-20])
    frame = hp.decode(KEY, f)
    assert (frame.type, frame.seq, frame.time_ns) == (hp.MsgType.ATTITUDE, 5, 1_000_000)
    assert hp.unpack_attitude(frame.payload) == hp.Attitude((0.1, -0.2, 0.3), 7, 123, 45)
    t = hp.encode(KEY, hp.MsgType.TORQUE, 9, 2, hp.pack_torque(hp.Torque(5, (1.0, -2.0, 3.5), 3)))
    assert len(t) == 18 + 29 + 20
    assert hp.unpack_torque(hp.decode(KEY, t).payload) == hp.Torque(5, (1.0, -2.0, 3.5), 3)


def test_doc_example_frame() -> None:
    """The hex dump in docs/hil_protocol.md is this frame (key 00 01 .. 1f)."""
    f = hp.encode(KEY, hp.MsgType.ATTITUDE, 1, 10_000_000,
                  hp.pack_attitude(hp.Attitude((0.1, 0.2, 0.3), 0, 0, 0)))
    doc = (Path(__file__).parents[2] / "docs" / "hil_protocol.md").read_text()
    assert "\n".join(hp.iter_frames_hex(f)) in doc


def test_doc_torque_and_hello_examples() -> None:
    """The TORQUE and HELLO hex dumps in docs/hil_protocol.md are these frames."""
    doc = (Path(__file__).parents[2] / "docs" / "hil_protocol.md").read_text()
    t = hp.encode(KEY, hp.MsgType.TORQUE, 1, 12_500_000,
                  hp.pack_torque(hp.Torque(1, (-1.5, 0.25, 2.0), 0)))
    assert "\n".join(hp.iter_frames_hex(t)) in doc
    h = hp.encode(KEY, hp.MsgType.HELLO, 0, 0,
                  hp.pack_hello(hp.Hello(hp.HELLO_STEP, 10_000_000)))
    assert "\n".join(hp.iter_frames_hex(h)) in doc
    assert f"CRC 0x{hp.crc32(h[:-4]):08X}" in doc and f"CRC 0x{hp.crc32(t[:-4]):08X}" in doc
    # the lengths the document states
    assert (len(t), len(h), hp.MIN_FRAME_LEN, hp.MAX_FRAME_LEN) == (67, 54, 54, 78)
    assert "ATTITUDE 78 bytes, TORQUE 67 bytes, HELLO 54 bytes" in doc


def test_hello_round_trip_and_bad_fields() -> None:
    h = hp.Hello(hp.HELLO_STEP, 20_000_000)
    f = hp.decode(KEY, hp.encode(KEY, hp.MsgType.HELLO, 0, 5, hp.pack_hello(h)))
    assert f.type == hp.MsgType.HELLO and hp.unpack_hello(f.payload) == h and h.step
    assert not hp.Hello(0, 1).step
    for payload in (struct.pack("<IIQ", 2, 0, 10), struct.pack("<IIQ", 1, 1, 10),
                    struct.pack("<IIQ", 1, 0, 0)):
        with pytest.raises(hp.ProtocolError) as e:
            hp.unpack_hello(payload)
        assert e.value.kind == "malformed"


def test_short_datagrams_are_malformed_before_anything_else() -> None:
    """A datagram shorter than the 18-byte header is malformed whatever it holds."""
    for n in range(hp.HEADER.size):
        with pytest.raises(hp.ProtocolError) as e:
            hp.decode(KEY, bytes(n))
        assert e.value.kind == "malformed"


def test_wrong_direction_is_checked_after_crc_and_tag() -> None:
    """decode accepts either direction's type; the receiver's direction check comes after
    the CRC and the tag (document, check 4): a corrupted reflected frame counts as crc."""
    t = hp.encode(KEY, hp.MsgType.TORQUE, 1, 0, hp.pack_torque(hp.Torque(1, (0.0, 0.0, 0.0))))
    assert hp.decode(KEY, t).type == hp.MsgType.TORQUE
    bad = bytearray(t)
    bad[30] ^= 1
    with pytest.raises(hp.ProtocolError) as e:
        hp.decode(KEY, bytes(bad))
    assert e.value.kind == "crc"


def test_wrong_key_is_an_auth_failure() -> None:
    with pytest.raises(hp.ProtocolError) as e:
        hp.decode(KEY, attitude_frame(1, key=OTHER_KEY))
    assert e.value.kind == "auth"


def test_every_single_bit_flip_is_rejected() -> None:
    f = attitude_frame(3)
    kinds = set()
    for i in range(len(f) * 8):
        b = bytearray(f)
        b[i // 8] ^= 1 << (i % 8)
        with pytest.raises(hp.ProtocolError) as e:
            hp.decode(KEY, bytes(b))
        kinds.add(e.value.kind)
    assert kinds == {"malformed", "crc"}


def test_forged_tag_with_valid_crc_is_an_auth_failure() -> None:
    f = bytearray(attitude_frame(3))
    f[20] ^= 0xFF  # change q, then fix the CRC as an attacker can
    body = bytes(f[:-4])
    forged = body + struct.pack("<I", hp.crc32(body))
    with pytest.raises(hp.ProtocolError) as e:
        hp.decode(KEY, forged)
    assert e.value.kind == "auth"


def test_truncated_and_oversized_are_malformed() -> None:
    f = attitude_frame(3)
    for n in range(len(f)):
        with pytest.raises(hp.ProtocolError) as e:
            hp.decode(KEY, f[:n])
        assert e.value.kind == "malformed"
    for extra in (b"\x00", f):
        with pytest.raises(hp.ProtocolError) as e:
            hp.decode(KEY, f + extra)
        assert e.value.kind == "malformed"
    # a header claiming a longer payload (with a valid CRC and tag over it) is malformed too
    body = hp.HEADER.pack(hp.SYNC, 1, 1, 41, 1, 0) + bytes(41)
    body += hp.tag(KEY, body)
    with pytest.raises(hp.ProtocolError) as e:
        hp.decode(KEY, body + struct.pack("<I", hp.crc32(body)))
    assert e.value.kind == "malformed"


def test_nonfinite_payload_is_malformed_even_when_authentic() -> None:
    payload = struct.pack("<3dIQI", float("nan"), 0.0, 0.0, 0, 0, 0)
    frame = hp.decode(KEY, hp.encode(KEY, hp.MsgType.ATTITUDE, 1, 0, payload))
    with pytest.raises(hp.ProtocolError) as e:
        hp.unpack_attitude(frame.payload)
    assert e.value.kind == "malformed"
    with pytest.raises(ValueError, match="finite"):
        hp.pack_torque(hp.Torque(1, (float("inf"), 0.0, 0.0)))


def test_seq_window_rejects_replay_and_out_of_order_and_counts_gaps() -> None:
    w = hp.SeqWindow()
    w.check(10)
    w.check(11)
    for bad in (11, 10, 0):
        with pytest.raises(hp.ProtocolError) as e:
            w.check(bad)
        assert e.value.kind == "replay"
    w.check(15)
    assert w.gaps == 3 and w.last == 15
    with pytest.raises(hp.ProtocolError):
        w.check(14)  # late (out of order) frame: never acted on


def test_stream_deframer_split_anywhere_and_garbage_between() -> None:
    frames = [attitude_frame(s) for s in range(1, 6)]
    stream = b"\x00\xa5" + frames[0] + b"garbage\xa5\x5a\x01" + b"".join(frames[1:])
    for cut in range(1, len(stream)):
        d = hp.StreamDeframer(KEY)
        out = d.feed(stream[:cut]) + d.feed(stream[cut:])
        got = [x.seq for x in out if isinstance(x, hp.Frame)]
        assert got == [1, 2, 3, 4, 5], cut
        assert all(x.kind == "malformed" for x in out if isinstance(x, hp.ProtocolError))
    d = hp.StreamDeframer(KEY)
    one_by_one = [x for b in stream for x in d.feed(bytes([b]))]
    assert [x.seq for x in one_by_one if isinstance(x, hp.Frame)] == [1, 2, 3, 4, 5]


def test_stream_deframer_recovers_after_corrupted_frame() -> None:
    bad = bytearray(attitude_frame(1))
    bad[30] ^= 0x10
    bad2 = bytearray(attitude_frame(2))
    bad2[4] = 0xFF  # corrupted length: must not swallow the good frame that follows
    d = hp.StreamDeframer(KEY)
    out = d.feed(bytes(bad) + bytes(bad2) + attitude_frame(3) + attitude_frame(4, OTHER_KEY))
    assert [x.seq for x in out if isinstance(x, hp.Frame)] == [3]
    kinds = [x.kind for x in out if isinstance(x, hp.ProtocolError)]
    assert kinds.count("crc") == 1 and kinds.count("auth") == 1


def test_key_file_rules(tmp_path: Path) -> None:
    p = tmp_path / "k"
    key = hp.write_key(p)
    assert len(key) == 32 and hp.load_key(p) == key
    assert (p.stat().st_mode & 0o777) == 0o600
    os.chmod(p, 0o644)
    with pytest.raises(hp.KeyFileError, match="chmod 600"):
        hp.load_key(p)
    for text, why in (("abcd\n", "at least"), ("zz" * 20, "hexadecimal")):
        q = tmp_path / f"k{len(text)}"
        q.write_text(text)
        os.chmod(q, 0o600)
        with pytest.raises(hp.KeyFileError, match=why):
            hp.load_key(q)
    with pytest.raises(hp.KeyFileError, match="cannot read"):
        hp.load_key(tmp_path / "missing")


def test_key_file_syntax_as_documented(tmp_path: Path) -> None:
    """Whitespace anywhere is ignored, '#' lines are comments, either case; an odd digit
    count, a trailing comment or other characters are refused; openssl's output works."""
    key = bytes(range(32))
    good = {
        "openssl": key.hex() + "\n",
        "spaced": "# comment\n  " + " ".join(f"{b:02X}" for b in key[:16]) + "\n\t"
                  + key[16:].hex() + "  \n# end\n",
        "split-pair": key.hex()[:5] + " " + key.hex()[5:],
    }
    bad = {"odd": key.hex() + "0", "trailing-comment": key.hex() + " # key",
           "other": key.hex()[:-2] + "0x"}
    for name, text in {**good, **bad}.items():
        p = tmp_path / name
        p.write_text(text)
        os.chmod(p, 0o600)
        if name in good:
            assert hp.load_key(p) == key, name
        else:
            with pytest.raises(hp.KeyFileError, match="hexadecimal"):
                hp.load_key(p)
    import shutil
    import subprocess

    if shutil.which("openssl"):  # the document's recipe, verbatim
        subprocess.run("umask 077; openssl rand -hex 32 > hil.key", shell=True, check=True,
                       cwd=tmp_path)
        assert len(hp.load_key(tmp_path / "hil.key")) == 32


@settings(max_examples=4000, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=200))
def test_fuzz_random_bytes_never_accepted(data: bytes) -> None:
    with pytest.raises(hp.ProtocolError):
        hp.decode(KEY, data)
    for item in hp.StreamDeframer(KEY).feed(data):
        assert isinstance(item, hp.ProtocolError)


@settings(max_examples=3000, deadline=None, database=None)
@given(st.integers(0, hp.MAX_FRAME_LEN - 1), st.integers(1, 255), st.binary(max_size=8))
def test_fuzz_mutated_valid_frame_never_accepted(pos: int, xor: int, tail: bytes) -> None:
    f = bytearray(attitude_frame(42))
    f[pos] ^= xor
    with pytest.raises(hp.ProtocolError):
        hp.decode(KEY, bytes(f) + tail)
    if tail:
        with pytest.raises(hp.ProtocolError):
            hp.decode(KEY, attitude_frame(42) + tail)


@settings(max_examples=1500, deadline=None, database=None)
@given(st.lists(st.binary(max_size=90), max_size=6), st.randoms(use_true_random=False))
def test_fuzz_stream_finds_exactly_the_valid_frames(noise: list[bytes],
                                                    rnd: random.Random) -> None:
    good = [attitude_frame(s) for s in range(1, len(noise) + 2)]
    stream = b"".join(g + n for g, n in zip(good, [*noise, b""], strict=True))
    d = hp.StreamDeframer(KEY)
    out: list[hp.Frame | hp.ProtocolError] = []
    i = 0
    while i < len(stream):
        j = i + rnd.randint(1, 40)
        out += d.feed(stream[i:j])
        i = j
    got = [x for x in out if isinstance(x, hp.Frame)]
    # noise may cut into the next frame's sync only if it ends in a partial frame; the
    # frames themselves are intact, so every one is found, in order, and nothing else
    assert [g.seq for g in got] == list(range(1, len(good) + 1))
