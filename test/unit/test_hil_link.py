"""HIL transports on real loopback sockets and a real pty pair; the emulator without ROS."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from attitude_hil import protocol as hp
from attitude_hil.emulator import Emulator, Faults, main
from attitude_hil.link import Link, PtyLink, SerialLink, UdpLink
from sim_plant.node_params import plant_params_of as plant_params_from
from sim_plant.plant import RigidBodyPlant

KEY = os.urandom(32)


def torque_frame(seq: int, answers: int, tau: tuple[float, float, float]) -> bytes:
    return hp.encode(KEY, hp.MsgType.TORQUE, seq, time.monotonic_ns(),
                     hp.pack_torque(hp.Torque(answers, tau)))


def recv_all(link: UdpLink | SerialLink | PtyLink, n: int,
             timeout_s: float = 2.0) -> list[hp.Frame | hp.ProtocolError]:
    out: list[hp.Frame | hp.ProtocolError] = []
    end = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        out += link.recv(0.05)
    return out


def test_udp_pair_on_loopback() -> None:
    a = UdpLink(KEY, ("127.0.0.1", 0), ("127.0.0.1", 1))
    b = UdpLink(KEY, ("127.0.0.1", 0), ("127.0.0.1", a.local_port))
    a.peer = ("127.0.0.1", b.local_port)
    try:
        a.send(torque_frame(1, 0, (1.0, 2.0, 3.0)))
        a.send(b"\xa5\x5a garbage")
        a.send(torque_frame(2, 1, (0.0, 0.0, 0.0))[:-1])
        got = recv_all(b, 3)
        assert isinstance(got[0], hp.Frame) and got[0].seq == 1
        assert [g.kind for g in got[1:] if isinstance(g, hp.ProtocolError)] == ["malformed"] * 2
        assert not b.pending()
    finally:
        a.close()
        b.close()


def test_pty_pair_with_pyserial(tmp_path: Path) -> None:
    dev = PtyLink(KEY, tmp_path / "pty")
    ser = SerialLink(KEY, str(tmp_path / "pty"), baudrate=460800, parity="E", stopbits=2)
    try:
        ser.send(torque_frame(1, 0, (1.0, 2.0, 3.0)))
        ser.send(b"noise")
        ser.send(torque_frame(2, 1, (4.0, 5.0, 6.0)))
        got = [g for g in recv_all(dev, 3) if isinstance(g, hp.Frame)]
        assert [g.seq for g in got] == [1, 2]
        assert hp.unpack_torque(got[1].payload).tau == (4.0, 5.0, 6.0)
        dev.send(torque_frame(3, 2, (0.0, 0.0, 1.0)))
        back = recv_all(ser, 1)
        assert isinstance(back[0], hp.Frame) and back[0].seq == 3
    finally:
        ser.close()
        dev.close()
    assert not (tmp_path / "pty").exists()


def test_faults_statistics() -> None:
    f = Faults(latency_s=0.002, jitter_s=0.005, loss=0.1, duplicate=0.05, seed=1)
    copies = [f.copies(0) for _ in range(20_000)]
    lost = sum(not c for c in copies) / len(copies)
    dup = sum(len(c) == 2 for c in copies) / len(copies)
    delays = np.array([d for c in copies for d in c]) * 1e-9
    assert 0.09 < lost < 0.11 and 0.035 < dup < 0.055
    assert delays.min() >= 0.002 and delays.max() <= 0.007 and 0.0042 < delays.mean() < 0.0048
    g = Faults(corrupt=1.0, seed=2)
    frame = torque_frame(1, 0, (0.0, 0.0, 0.0))
    with pytest.raises(hp.ProtocolError):
        hp.decode(KEY, g.maybe_corrupt(frame))


@pytest.mark.parametrize("argv", [["--loss", "2"], ["--rate-hz", "0"], ["--jitter-ms", "-1"],
                                  ["--transport", "pty"], ["--bind", "nohost"],
                                  ["--sched-priority", "100"], ["--resend-s", "0"]])
def test_emulator_bad_arguments_exit_2(tmp_path: Path, argv: list[str],
                                       capsys: pytest.CaptureFixture[str]) -> None:
    key = tmp_path / "k"
    hp.write_key(key)
    with pytest.raises(SystemExit) as e:
        main(["--key-file", str(key), *argv])
    assert e.value.code == 2
    assert argv[0] in capsys.readouterr().err


def test_emulator_bad_key_or_plant_exit_2(tmp_path: Path) -> None:
    key = tmp_path / "k"
    hp.write_key(key)
    os.chmod(key, 0o644)
    assert main(["--key-file", str(key)]) == 2
    os.chmod(key, 0o600)
    bad = tmp_path / "plant.yaml"
    bad.write_text("J_B: [1, 2, 3]\n")
    assert main(["--key-file", str(key), "--plant-yaml", str(bad)]) == 2
    with pytest.raises(ValueError, match=r"plant\.inertia: unknown parameter"):
        plant_params_from({"inertia": 1})


def test_emulator_closes_the_loop_in_real_time() -> None:
    """The device side alone: a constant torque answered to every sample spins the body."""
    bridge = UdpLink(KEY, ("127.0.0.1", 0), ("127.0.0.1", 1))
    dev = UdpLink(KEY, ("127.0.0.1", 0), ("127.0.0.1", bridge.local_port))
    bridge.peer = ("127.0.0.1", dev.local_port)
    emu = Emulator(dev, KEY, RigidBodyPlant(), rate_hz=100.0, torque_timeout_s=0.1,
                   faults=Faults(), duration_s=1.0, hello_period_s=0.3)
    t = threading.Thread(target=emu.run)
    t.start()
    window = hp.SeqWindow()
    seq, last_q = 0, None
    end = time.monotonic() + 3.0
    hellos = []
    while t.is_alive() and time.monotonic() < end:
        for item in bridge.recv(0.05):
            assert isinstance(item, hp.Frame), item
            window.check(item.seq)
            if item.type == hp.MsgType.HELLO:
                hellos.append((hp.unpack_hello(item.payload), seq))
                continue
            last_q = hp.unpack_attitude(item.payload).q
            seq += 1
            bridge.send(torque_frame(seq, item.seq, (2.0, 0.0, 0.0)))
    t.join()
    bridge.close()
    dev.close()
    s = emu.stats
    assert 80 <= s.frames_out <= 105 and s.answered >= 0.9 * s.frames_out
    assert s.rejected == {} and window.gaps == 0
    # 2 N*m about x on J_xx = 20 kg m^2 for ~1 s: omega ~ 0.1 rad/s, sigma_x ~ 0.1/8 rad
    assert last_q is not None and 0.007 < last_q[0] < 0.02, last_q
    assert s.rtt_ns and all(r > 0 for r in s.rtt_ns)
    # a realtime device announces itself (no STEP) every hello_period_s for the whole
    # session, also after its first torque frames: a bridge that opens late still learns it
    assert all(h == hp.Hello(0, 10_000_000) for h, _ in hellos)
    assert len(hellos) >= 3 and hellos[-1][1] > 0, hellos


class WireLink(Link):
    """A link that keeps what is sent (the tests drive the emulator's methods directly)."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def fileno(self) -> int:
        return -1

    def send(self, data: bytes) -> None:
        self.sent.append(data)

    def recv(self, timeout_s: float) -> list[hp.Frame | hp.ProtocolError]:
        return []

    def close(self) -> None:
        pass


def wire(emu: Emulator) -> list[hp.Frame]:
    """Release everything the emulator queued (no faults: due at once) and decode it."""
    emu._pump(2**62, 0)
    out = [hp.decode(KEY, d) for d in emu.link.sent]
    emu.link.sent.clear()
    return out


def test_realtime_torque_applies_from_its_arrival() -> None:
    """A torque accepted 2 ms into a period acts for the last 8 ms only, never back-dated:
    the same numbers as a plant integrated 2 ms without it and 8 ms with it."""
    emu = Emulator(WireLink(), KEY, RigidBodyPlant(), rate_hz=100.0, torque_timeout_s=0.1,
                   faults=Faults())
    ref = RigidBodyPlant()
    t0 = 1_000_000_000
    emu.sample(t0)
    first = next(f for f in wire(emu) if f.type == hp.MsgType.ATTITUDE)
    tau = (1.5, -0.5, 0.25)
    emu.accept(hp.decode(KEY, torque_frame(1, first.seq, tau)), t0 + 2_000_000)
    emu.sample(t0 + 10_000_000)
    ref.step(np.zeros(3), 0.002)
    ref.step(np.array(tau), 0.008)
    got = hp.unpack_attitude(wire(emu)[-1].payload).q
    assert got == tuple(ref.measurement())
    # the next period: the torque throughout, then zero from torque_timeout_s after arrival
    emu.sample(t0 + 20_000_000)
    ref.step(np.array(tau), 0.010)
    assert hp.unpack_attitude(wire(emu)[-1].payload).q == tuple(ref.measurement())
    emu.sample(t0 + 110_000_000)
    ref.step(np.array(tau), 0.082)
    ref.step(np.zeros(3), 0.008)
    assert hp.unpack_attitude(wire(emu)[-1].payload).q == tuple(ref.measurement())
    assert emu.stats.stale_torque_ticks == 1  # this sample saw the torque expire


def test_lockstep_one_period_per_answer_as_the_lockstep_plant() -> None:
    """--lockstep: sample k at time k*T, the answer integrates exactly one period with that
    torque (plant_node's lockstep step); unanswered samples go again with a new seq."""
    emu = Emulator(WireLink(), KEY, RigidBodyPlant(), rate_hz=100.0, torque_timeout_s=0.1,
                   faults=Faults(), lockstep=True, resend_s=0.05)
    ref = RigidBodyPlant()
    emu.send_hello(0)
    emu.send_attitude(0, 0)
    hello, s0 = wire(emu)
    assert hello.type == hp.MsgType.HELLO
    assert hp.unpack_hello(hello.payload) == hp.Hello(hp.HELLO_STEP, 10_000_000)
    assert (s0.type, s0.time_ns) == (hp.MsgType.ATTITUDE, 0)
    emu.send_attitude(0, 5)  # a resend: same sample, new frame
    copy = wire(emu)[0]
    assert copy.seq == s0.seq + 1 and copy.time_ns == 0 and copy.payload == s0.payload
    tx = 0
    for k, tau in enumerate([(1.0, 0.0, -2.0), (0.5, 0.5, 0.5), (0.0, -3.0, 1.0)]):
        tx += 1
        emu.accept(hp.decode(KEY, torque_frame(tx, copy.seq, tau)), 1_000 * tx)
        ref.step(np.array(tau), 0.01)
        nxt = wire(emu)[0]
        assert nxt.time_ns == (k + 1) * 10_000_000
        assert hp.unpack_attitude(nxt.payload).q == tuple(ref.measurement())
        # a second answer to the sample already stepped is not acted on
        tx += 1
        emu.accept(hp.decode(KEY, torque_frame(tx, copy.seq, (9.0, 9.0, 9.0))), 1_000 * tx)
        assert wire(emu) == [] and emu.k == k + 1
        copy = nxt
    assert emu.stats.stale_answers == 3 and emu.stats.answered == 3


def test_short_mrp_set_option(tmp_path: Path) -> None:
    """--mrp-set short: the reported set never exceeds norm 1 (a spin through 360 deg)."""
    plant = RigidBodyPlant(plant_params_from({"omega0": [2.0, 0.0, 0.0],
                                              "shadow_switch_norm": 1.0}))
    cont = RigidBodyPlant(plant_params_from({"omega0": [2.0, 0.0, 0.0]}))
    norms, cnorms = [], []
    for _ in range(400):
        plant.step(np.zeros(3), 0.01)
        cont.step(np.zeros(3), 0.01)
        norms.append(np.linalg.norm(plant.measurement()))
        cnorms.append(np.linalg.norm(cont.measurement()))
    assert max(norms) <= 1.0 + 1e-12 and max(cnorms) > 1.5
    key = tmp_path / "k"
    hp.write_key(key)
    with pytest.raises(SystemExit) as e:
        main(["--key-file", str(key), "--mrp-set", "long"])
    assert e.value.code == 2


@settings(max_examples=40, deadline=None)
@given(events=st.lists(st.tuples(st.booleans(), st.integers(0, 30_000_000),
                                 st.integers(-3, 3)), min_size=1, max_size=25))
def test_realtime_emulator_integrates_each_torque_from_its_arrival_to_its_timeout(
        events: list[tuple[bool, int, int]]) -> None:
    """Random samples and torque arrivals: after each sample the emulator reports the plant
    integrated piecewise as written here (a torque from its arrival until the next one or
    torque_timeout_s, zero otherwise; pieces split at arrivals and expiries)."""
    timeout_ns = 40_000_000
    emu = Emulator(WireLink(), KEY, RigidBodyPlant(), rate_hz=100.0, torque_timeout_s=0.04,
                   faults=Faults())
    ref = RigidBodyPlant()
    t = t_int = 1_000_000_000
    emu.sample(t)
    wire(emu)
    tau, rx = (0.0, 0.0, 0.0), None
    n_frames = 0

    def integrate_to(t1: int) -> None:
        nonlocal t_int
        if rx is not None and t_int < rx + timeout_ns < t1:
            ref.step(np.array(tau), (rx + timeout_ns - t_int) * 1e-9)
            t_int = rx + timeout_ns
        acts = rx is not None and t_int < rx + timeout_ns
        if t1 > t_int:
            ref.step(np.array(tau) if acts else np.zeros(3), (t1 - t_int) * 1e-9)
            t_int = t1

    for is_sample, dt_ns, x in events:
        t += dt_ns
        if is_sample:
            emu.sample(t)
            integrate_to(t)
            got = hp.unpack_attitude(wire(emu)[-1].payload).q
            np.testing.assert_array_equal(got, ref.measurement())
        else:
            n_frames += 1
            new = (0.5 * x, -0.25 * x, 1.0)
            # answering the newest attitude frame the device sent (its seq: emu.seq - 1)
            emu.accept(hp.decode(KEY, torque_frame(n_frames, emu.seq - 1, new)), t)
            integrate_to(t)
            tau, rx = new, t


def test_realtime_emulator_applies_only_torques_answering_its_recent_samples() -> None:
    """A TORQUE frame that answers no attitude frame this device sent lately (a seq it
    never sent, or one older than the torque timeout covers) is rejected as "unmatched"
    and never applied; one answering a recent sample is."""
    emu = Emulator(WireLink(), KEY, RigidBodyPlant(), rate_hz=100.0, torque_timeout_s=0.04,
                   faults=Faults())
    t = 1_000_000_000
    for _ in range(10):   # attitude frames 0..9; the window holds the newest 5
        emu.sample(t)
        t += 10_000_000
    wire(emu)
    for n, answers in enumerate((999, 2, 9), start=1):
        emu.accept(hp.decode(KEY, torque_frame(n, answers, (1.0, 2.0, 3.0 * n))), t)
    assert emu.stats.rejected == {"unmatched": 2}
    assert emu.loop.tau_cmd_B == (1.0, 2.0, 9.0)   # only the answer to frame 9 acts


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_emulator_cli_stops_cleanly_on_a_signal(tmp_path: Path, sig: int) -> None:
    """The stack's shutdown scheme in the device emulator: a signal mid-run ends the loop at
    its next turn, the stats are written and the exit code is 0 (~1.5 s)."""
    key = tmp_path / "k"
    hp.write_key(key)
    stats = tmp_path / "stats.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "attitude_hil.emulator", "--key-file", str(key),
         "--bind", "127.0.0.1:0", "--peer", "127.0.0.1:9", "--stats-json", str(stats)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    first = proc.stdout.readline()
    assert first.startswith("hw-emulator: udp"), first
    time.sleep(0.3)   # into the loop
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    assert "hw-emulator: stopped" in out and "Traceback" not in out
    assert json.loads(stats.read_text())["frames_out"] > 0
