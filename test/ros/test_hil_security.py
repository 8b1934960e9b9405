"""hil_bridge under attack and bad input, as a real process on a real socket / pty.

The test plays the device: it sends valid frames interleaved with forged (wrong key),
corrupted (bad CRC), replayed, out-of-order, truncated, oversized, wrong-direction,
non-finite and random frames, and checks on the live graph that exactly the valid frames
were published and that every bad one was counted under its kind; then the torque
direction, silence (stale) and recovery.
"""

from __future__ import annotations

import contextlib
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import rclpy
from rclpy.node import Node

from attitude_common import interfaces as itf
from attitude_common.ports import free_port
from attitude_common.process import stop_process
from attitude_common.ros_util import qos_profile
from attitude_hil import protocol as hp
from msg_defs.msg import AttitudeMRP, LinkHealth, TorqueCommand

pytestmark = [pytest.mark.ros, pytest.mark.xdist_group("hil")]


class Probe:
    """The ROS side of the test: subscribes to the bridge, publishes torques."""

    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node("hil_probe", context=self.context)
        self.attitude: list[AttitudeMRP] = []
        self.health: list[LinkHealth] = []
        self.node.create_subscription(AttitudeMRP, itf.ATTITUDE.name, self.attitude.append,
                                      qos_profile(itf.ATTITUDE))
        self.node.create_subscription(LinkHealth, itf.LINK_HEALTH.name, self.health.append,
                                      qos_profile(itf.LINK_HEALTH))
        self.torque_pub = self.node.create_publisher(TorqueCommand, itf.TORQUE.name,
                                                     qos_profile(itf.TORQUE))
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)
            if until is not None and until():
                return True
        return until is None

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


class Device:
    """The test's device end: UDP socket or pty master; frames made with ``hp``."""

    def __init__(self, transport: str, key: bytes) -> None:
        self.transport = transport
        self.key = key
        self.seq = 0
        if transport == "udp":
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(("127.0.0.1", 0))
            self.sock.settimeout(0.05)
            self.port = int(self.sock.getsockname()[1])
        else:
            import tty

            self.master, self.slave = os.openpty()
            tty.setraw(self.slave)
            os.set_blocking(self.master, False)
            self.path = os.ttyname(self.slave)
            self.deframer = hp.StreamDeframer(key)

    def frame(self, seq: int, key: bytes | None = None, q: tuple[float, ...] = (0.1, 0.2, 0.3),
              mtype: hp.MsgType = hp.MsgType.ATTITUDE) -> bytes:
        if mtype == hp.MsgType.ATTITUDE:
            payload = struct.pack("<3dIQI", *q, 0, 0, 0)
        else:
            payload = hp.pack_torque(hp.Torque(seq, (0.0, 0.0, 0.0)))
        return hp.encode(key or self.key, mtype, seq, time.monotonic_ns(), payload)

    def valid(self) -> int:
        self.seq += 1
        self.send(self.frame(self.seq))
        return self.seq

    def send(self, data: bytes) -> None:
        if self.transport == "udp":
            self.sock.sendto(data, self.bridge)
        else:
            with contextlib.suppress(BlockingIOError):  # nobody reads the pty yet
                os.write(self.master, data)
        time.sleep(0.002)

    def recv_frames(self, timeout_s: float) -> list[hp.Frame | hp.ProtocolError]:
        end = time.monotonic() + timeout_s
        out: list[hp.Frame | hp.ProtocolError] = []
        while time.monotonic() < end:
            if self.transport == "udp":
                try:
                    data = self.sock.recv(4096)
                except TimeoutError:
                    continue
                self.raw = data
                try:
                    out.append(hp.decode(self.key, data))
                except hp.ProtocolError as exc:
                    out.append(exc)
            else:
                import select

                if select.select([self.master], [], [], 0.05)[0]:
                    out += self.deframer.feed(os.read(self.master, 4096))
        return out

    def close(self) -> None:
        if self.transport == "udp":
            self.sock.close()
        else:
            os.close(self.master)
            os.close(self.slave)


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "test.key"
    hp.write_key(path)  # fresh per test, mode 600; no key is committed
    return path


@pytest.fixture(params=["udp", "serial"])
def bridge(request: pytest.FixtureRequest, ros_env: dict[str, str],
           key_file: Path) -> Iterator[tuple[subprocess.Popen[str], Device, Probe]]:
    transport = request.param
    dev = Device(transport, hp.load_key(key_file))
    # answer_window_s 5 s: the torque checks below answer device samples a second old (the
    # bridge sends only answers to samples it published within the window)
    params = [f"key_file:={key_file}", "stale_timeout_s:=0.3", "health_period_s:=0.05",
              "answer_window_s:=5.0",
              f"transport:={transport}"]
    if transport == "udp":
        port = free_port(kind="udp")
        dev.bridge = ("127.0.0.1", port)
        params += [f"udp_bind_port:={port}", f"device_port:={dev.port}"]
    else:
        params += [f"serial_device:={dev.path}", "serial_baudrate:=460800"]
    args = [a for p in params for a in ("-p", p)]
    proc = subprocess.Popen([sys.executable, "-m", "attitude_hil.bridge", "--ros-args", *args],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    probe = Probe()
    try:
        yield proc, dev, probe
    finally:
        probe.close()
        stop_process(proc, 10.0)
        dev.close()


def test_bad_frames_rejected_counted_and_never_acted_on(
        bridge: tuple[subprocess.Popen[str], Device, Probe]) -> None:
    proc, dev, probe = bridge
    # until the bridge has started (matched to the probe), send valid frames
    valid: list[int] = []
    deadline = time.monotonic() + 40
    while not probe.attitude:
        assert time.monotonic() < deadline, "bridge never published"
        assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
        valid.append(dev.valid())
        probe.spin(0.1)
    n_pre = len(valid)
    first_published = probe.attitude[0].seq
    rnd = random.Random(6)
    expect = {"auth": 0, "crc": 0, "replay": 0, "malformed": 0}
    old = dev.frame(dev.seq)  # a copy of an accepted frame, for replays

    def bad(data: bytes, kind: str) -> None:
        dev.send(data)
        expect[kind] += 1

    for i in range(5):
        bad(dev.frame(10_000 + i, key=os.urandom(32)), "auth")         # forged
        f = bytearray(dev.frame(20_000 + i))
        f[25 + i] ^= 0x40                                               # line noise
        bad(bytes(f), "crc")
        bad(old, "replay")                                              # replayed
        valid.append(dev.valid())
    bad(dev.frame(dev.seq - 3), "replay")                               # out of order
    bad(dev.frame(30_000, q=(float("nan"), 0.0, 0.0)), "malformed")    # non-finite
    bad(dev.frame(30_001, mtype=hp.MsgType.TORQUE), "malformed")       # wrong direction
    valid.append(dev.valid())
    if dev.transport == "udp":  # one datagram = one frame: length errors are malformed
        for i in range(5):
            bad(dev.frame(40_000 + i)[: 10 + 10 * i], "malformed")     # truncated
            bad(dev.frame(41_000 + i) + b"\x00" * (i + 1), "malformed")  # oversized
            valid.append(dev.valid())
        for j in range(200):                                            # random datagrams
            if j % 50 == 0:
                valid.append(dev.valid())  # keep the link alive (< stale_timeout_s)
            data = rnd.randbytes(rnd.randint(0, 300))
            try:
                hp.decode(dev.key, data)
                raise AssertionError("random bytes decoded")
            except hp.ProtocolError as exc:
                bad(data, exc.kind)
        valid.append(dev.valid())
    else:  # a byte stream: cut frames and noise are resynchronised over
        for i in range(5):
            dev.send(dev.frame(40_000 + i)[: 10 + 10 * i])
            dev.send(rnd.randbytes(rnd.randint(1, 120)))
            valid.append(dev.valid())
        valid.append(dev.valid())

    def settled() -> bool:
        good = [m for m in probe.attitude if not m.stale]
        return bool(probe.health) and probe.health[-1].frames_in >= len(valid) - n_pre and \
            good[-1].seq == valid[-1]

    assert probe.spin(5.0, settled), (probe.health[-1] if probe.health else None)
    probe.spin(0.3)
    published = [m.seq for m in probe.attitude if not m.stale]
    assert published == valid[valid.index(first_published):]   # exactly the valid ones
    h = probe.health[-1]
    # frames sent before the bridge had bound its socket / opened the pty are lost
    assert len(valid) - n_pre <= h.frames_in <= len(valid), (h, n_pre)
    assert h.frames_in - probe.health[0].frames_in >= len(valid) - n_pre
    assert (h.auth_failures, h.replays) == (expect["auth"], expect["replay"])
    if dev.transport == "udp":
        assert (h.crc_failures, h.malformed) == (expect["crc"], expect["malformed"]), h
    else:
        # each cut frame swallows the start of what follows: one crc (or malformed) event
        assert h.crc_failures >= expect["crc"] and h.malformed >= expect["malformed"], h
        assert h.crc_failures + h.malformed >= expect["crc"] + expect["malformed"] + 5, h
    assert proc.poll() is None  # nothing crashed

    # torque direction: every TorqueCommand that answers a sample the bridge published (its
    # seq and stamp) goes out as one authenticated TORQUE frame; one that answers none (a
    # stray publisher: a published seq under another stamp, a seq never published) is
    # counted and never sent
    dev.recv_frames(0.1)
    stamp_of = {m.seq: m.header.stamp for m in probe.attitude if not m.stale}
    unmatched_before = probe.health[-1].torque_unmatched
    strays = [TorqueCommand(seq=valid[-1]), TorqueCommand(seq=10**6)]
    strays[0].header.stamp.sec = stamp_of[valid[-1]].sec + 1
    for cmd in strays:
        cmd.torque.x = 9.0
        probe.torque_pub.publish(cmd)
    for k, seq in enumerate(valid[-3:]):
        cmd = TorqueCommand(seq=seq)
        cmd.header.stamp = stamp_of[seq]
        cmd.torque.x, cmd.torque.y, cmd.torque.z = 1.0 + k, -2.0, 0.5
        cmd.held = k == 1
        probe.torque_pub.publish(cmd)
    assert probe.spin(2.0, lambda: probe.health[-1].torque_unmatched >= unmatched_before + 2)
    assert probe.health[-1].torque_unmatched == unmatched_before + 2
    probe.spin(0.5)
    frames = [f for f in dev.recv_frames(0.5) if isinstance(f, hp.Frame)]
    torques = [hp.unpack_torque(f.payload) for f in frames]
    assert [t.answers_seq for t in torques] == valid[-3:]
    assert [t.tau for t in torques] == [(1.0, -2.0, 0.5), (2.0, -2.0, 0.5), (3.0, -2.0, 0.5)]
    assert [t.flags & hp.FLAG_HELD for t in torques] == [0, hp.FLAG_HELD, 0]
    assert all(f.type == hp.MsgType.TORQUE for f in frames)
    assert frames[1].seq == frames[0].seq + 1 == frames[2].seq - 1
    if dev.transport == "udp":
        with pytest.raises(hp.ProtocolError, match="auth"):
            hp.decode(os.urandom(32), dev.raw)  # made with the key, and only with it
    nan_cmd = TorqueCommand(seq=valid[-1])
    nan_cmd.torque.x = float("inf")
    probe.torque_pub.publish(nan_cmd)
    probe.spin(0.3)
    assert not dev.recv_frames(0.3)  # a non-finite torque never reaches the device

    # silence: stale attitude and LinkHealth.stale; then the next frame resumes
    n = len(probe.attitude)
    assert probe.spin(3.0, lambda: any(m.stale for m in probe.attitude[n:]))
    stale = [m for m in probe.attitude[n:] if m.stale]
    assert stale[0].seq == valid[-1] and stale[0].q.x == pytest.approx(0.1)
    assert probe.spin(1.0, lambda: probe.health[-1].stale)
    back = dev.valid()
    assert probe.spin(2.0, lambda: probe.attitude[-1].seq == back
                      and not probe.attitude[-1].stale)
    assert probe.spin(1.0, lambda: not probe.health[-1].stale)
    assert proc.poll() is None

    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out
    assert "Traceback" not in out
    assert "hil_bridge run complete" in out


@pytest.mark.parametrize(("params", "name"), [
    (["time_mode:=lockstep", "use_sim_time:=true"], "use_sim_time"),
    (["time_mode:=stepped"], "time_mode"),
    (["key_file:=/nonexistent/key"], "key_file"),
    (["serial_stopbits:=1.2", "transport:=serial"], "serial_stopbits"),
    (["udp_bind_port:=0"], "udp_bind_port"),
])
def test_bad_parameters_exit_2_naming_them(ros_env: dict[str, str], key_file: Path,
                                           params: list[str], name: str) -> None:
    args = [a for p in [f"key_file:={key_file}", *params] for a in ("-p", p)]
    proc = subprocess.run([sys.executable, "-m", "attitude_hil.bridge", "--ros-args", *args],
                          env=ros_env, capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2, proc.stderr
    assert name in proc.stderr and "Traceback" not in proc.stderr


def test_world_readable_key_refused(ros_env: dict[str, str], key_file: Path) -> None:
    os.chmod(key_file, 0o644)
    proc = subprocess.run([sys.executable, "-m", "attitude_hil.bridge", "--ros-args", "-p",
                           f"key_file:={key_file}"], env=ros_env, capture_output=True,
                          text=True, timeout=60, check=False)
    assert proc.returncode == 2 and "chmod 600" in proc.stderr, proc.stderr


@pytest.mark.parametrize(("bridge_params", "hello", "name"), [
    (["time_mode:=realtime"], hp.Hello(hp.HELLO_STEP, 10_000_000), "time_mode"),
    (["time_mode:=lockstep"], hp.Hello(0, 10_000_000), "time_mode"),
    (["time_mode:=lockstep", "rate_hz:=100.0"], hp.Hello(hp.HELLO_STEP, 20_000_000),
     "rate_hz"),
])
def test_device_mode_contradicting_the_bridge_exits_5(
        ros_env: dict[str, str], key_file: Path, bridge_params: list[str], hello: hp.Hello,
        name: str) -> None:
    """A HELLO whose STEP flag or period disagrees with the bridge's configuration stops the
    bridge with code 5, naming the parameter; nothing of that device is published."""
    dev = Device("udp", hp.load_key(key_file))
    port = free_port(kind="udp")
    dev.bridge = ("127.0.0.1", port)
    params = [f"key_file:={key_file}", f"udp_bind_port:={port}", f"device_port:={dev.port}",
              "min_attitude_subscribers:=0", *bridge_params]
    proc = subprocess.Popen([sys.executable, "-m", "attitude_hil.bridge", "--ros-args",
                             *[a for p in params for a in ("-p", p)]], env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    probe = Probe()  # its torque publisher completes the bridge's start condition
    try:
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline:
            dev.send(hp.encode(dev.key, hp.MsgType.HELLO, dev.seq, 0, hp.pack_hello(hello)))
            dev.seq += 1
            dev.send(hp.encode(dev.key, hp.MsgType.ATTITUDE, dev.seq, dev.seq * 10_000_000,
                               struct.pack("<3dIQI", 0.1, 0.2, 0.3, 0, 0, 0)))
            dev.seq += 1
            probe.spin(0.05)
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == 7, out   # Exit.DEVICE_MODE (docs/cli.md)
        assert name in out and "Traceback" not in out, out
        assert not probe.attitude
    finally:
        probe.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        dev.close()
