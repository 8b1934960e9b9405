"""Runs that never mix (#21): two stacks on one host, a stray publisher, a stray status.

End to end, real processes and real DDS: the launcher as a user starts it (the default
environment: no ROS_DOMAIN_ID), a rogue rclpy node on a run's domain, the recorded bag.
"""

from __future__ import annotations

import os
import random
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from stack_util import messages, run_stack, vec
from std_msgs.msg import Header
from test_lockstep_pin import PIN_DIR, recorded_numbers

from attitude_common import domains
from attitude_common import interfaces as itf
from attitude_common.ros_util import qos_profile
from msg_defs.msg import ControllerState, TorqueCommand

pytestmark = [pytest.mark.ros]

ROGUE_TAU_N_M = 7.77     # what the rogue commands on every axis [N m]
ROGUE_RATE_HZ = 200.0    # how often [Hz]
FAKE_REJECTED = 12345    # the stray status's counter (a run's own controller rejects none)


def user_env() -> dict[str, str]:
    """The environment of a user who set no ROS variables (two terminals alike)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS"):
        env.pop(key, None)
    return env


def assert_pinned(bag: Path, scenario: str = "paper") -> None:
    got = recorded_numbers(bag)
    pins = np.load(PIN_DIR / f"lockstep_pin_{scenario}.npz")
    for key, value in got.items():
        assert value.shape == pins[key].shape, (key, value.shape, pins[key].shape)
        np.testing.assert_allclose(value, pins[key], rtol=0, atol=1e-12, err_msg=key)


@pytest.mark.slow
def test_two_runs_started_together_record_exactly_their_own(tmp_path: Path) -> None:
    """Two `attitude-stack run paper` from the same (default) environment at once: each on
    a domain of its own, each records the single-run numbers and its own samples only."""
    cmd = [sys.executable, "-m", "launch_scripts.launcher", "run", "paper", "--duration-s",
           "20", "--no-report"]
    procs = [subprocess.Popen([*cmd, "--out", str(tmp_path / name)], env=user_env(),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for name in ("a", "b")]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (_out, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
    runs = [domains.read_run_discovery(tmp_path / name) for name in ("a", "b")]
    assert runs[0].domain_id != runs[1].domain_id
    for (_out, err), run in zip(outs, runs, strict=True):
        assert f"ROS_DOMAIN_ID={run.domain_id} (a free domain this run took" in err
    from attitude_log.columns import log_info

    for name in ("a", "b"):
        bag = tmp_path / name / "bag"
        assert_pinned(bag)
        info = log_info(bag)
        assert info.complete and not info.foreign, (info.problem, info.foreign)
        n = 2001  # 20 s at 100 Hz, t = 0 included: one attitude, one answer per sample
        for topic in (itf.ATTITUDE.name, itf.TORQUE.name, itf.CONTROLLER_STATE.name,
                      itf.PLANT_TRUTH.name):
            assert info.topics[topic].count == n, (name, topic, info.topics[topic].count)
        assert info.torque_unmatched == 0


class Rogue:
    """A node on a run's domain that publishes ROGUE_TAU_N_M on every axis of /torque_cmd
    at ROGUE_RATE_HZ (random seq, fresh stamps) and a stray /controller/status claiming
    FAKE_REJECTED rejected samples, from its own thread; it can also pull the run's
    --start-trigger once its torques are matched by ``n_torque_readers`` readers."""

    def __init__(self, env: dict[str, str]) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.node = Node("rogue", context=self.context)
        self.torque_pub = self.node.create_publisher(TorqueCommand, itf.TORQUE.name,
                                                     qos_profile(itf.TORQUE))
        self.status_pub = self.node.create_publisher(ControllerState,
                                                     itf.CONTROLLER_STATUS.name, 10)
        self.trigger = self.node.create_publisher(Header, itf.TRIGGER.name,
                                                  qos_profile(itf.TRIGGER))
        self.sent = 0
        self.running = True
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        rng = random.Random(7)
        period = 1.0 / ROGUE_RATE_HZ
        nxt = time.monotonic()
        while self.running:
            msg = TorqueCommand(seq=rng.randrange(0, 100_000))
            msg.header.stamp = self.node.get_clock().now().to_msg()
            msg.torque.x = msg.torque.y = msg.torque.z = ROGUE_TAU_N_M
            self.torque_pub.publish(msg)
            self.sent += 1
            if self.sent % 4 == 0:
                st = ControllerState(seq=self.sent, n_rejected_attitude=FAKE_REJECTED,
                                     n_steps=10**9)
                st.header.stamp = msg.header.stamp
                self.status_pub.publish(st)
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))

    def start_when_matched(self, n_torque_readers: int, timeout_s: float = 60.0) -> None:
        """Pull the run's trigger once ``n_torque_readers`` readers matched the rogue's
        torques and acknowledged some of them (reliable QoS): the plant side then holds
        rogue torques before the run starts, whatever the load and however short the run,
        so that every test below has its premise (the rogue reached the run) by design."""
        deadline = time.monotonic() + timeout_s
        while self.torque_pub.get_subscription_count() < n_torque_readers:
            assert time.monotonic() < deadline, "the run's torque readers never matched"
            time.sleep(0.05)
        sent = self.sent
        while self.sent < sent + 20:
            assert time.monotonic() < deadline, "the rogue's thread publishes nothing"
            time.sleep(0.01)
        assert self.torque_pub.wait_for_all_acked(Duration(seconds=max(
            1.0, deadline - time.monotonic()))), "the run's readers never took the rogue's torques"
        self.trigger.publish(Header(frame_id="rogue test"))

    def close(self) -> None:
        self.running = False
        self.thread.join(timeout=5)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def rogue(ros_env: dict[str, str]) -> Iterator[Rogue]:
    r = Rogue(ros_env)
    try:
        yield r
    finally:
        r.close()


def _run_with_trigger(env: dict[str, str], out: Path, rogue: Rogue, n_readers: int,
                      *args: str) -> subprocess.CompletedProcess[str]:
    result: dict[str, subprocess.CompletedProcess[str]] = {}
    runner = threading.Thread(target=lambda: result.setdefault("proc", run_stack(
        env, out, *args, "--no-report", "--start-trigger", check=False)))
    runner.start()
    try:
        rogue.start_when_matched(n_readers)
    finally:
        runner.join(timeout=400)
    return result["proc"]


@pytest.mark.slow
def test_a_rogue_torque_publisher_never_acts_on_a_realtime_run(
        ros_env: dict[str, str], rogue: Rogue, tmp_path: Path) -> None:
    """Realtime, the rogue on the run's domain: the plant never applies its torque (every
    torque it applied is one the run's own controller commanded, or zero: exact, whatever
    the load), counts it, the log holds none of it; the launcher's summary shows its own
    controller's counts, not the stray status's.

    Not asserted: that the run tracks as a clean run does. That compared the RMS of |e| with
    a clean run started beside it (within 20 %), and failed in 1 of 3 fresh-clone CI runs
    next to a realtime soak: in realtime the tracking depends on how many periods the host
    let each run miss, which is the host's load, not the rogue's doing (the rogue's torques
    never reach the plant: the exact check below). How realtime tracking holds up under load
    is a benchmark's question (bench.stack_bench, beside a stall probe), not a test's."""
    out = tmp_path / "rogue"
    proc = _run_with_trigger(ros_env, out, rogue, 2, "paper", "--mode", "realtime",
                             "--duration-s", "20")
    assert proc.returncode == 0, proc.stderr
    assert rogue.sent > 100
    truth = messages(out / "bag", itf.PLANT_TRUTH.name)
    applied = np.array([vec(t.torque_applied) for t in truth])
    assert not np.any(np.isclose(applied, ROGUE_TAU_N_M, rtol=0, atol=1e-9).all(axis=1))
    assert truth[-1].n_rejected_unmatched > 100, truth[-1].n_rejected_unmatched
    assert truth[-1].n_rejected_torque == 0
    # the rogue's messages are not the run's: counted as foreign, never written
    from attitude_log.columns import log_info

    info = log_info(out / "bag")
    assert info.foreign.get(itf.TORQUE.name, 0) > 100, info.foreign
    assert info.foreign_writers[itf.TORQUE.name] == ["/rogue"]
    assert info.torque_unmatched == truth[-1].n_rejected_unmatched
    torques = np.array([vec(t.torque) for t in messages(out / "bag", itf.TORQUE.name)])
    assert not np.any(np.isclose(torques, ROGUE_TAU_N_M, rtol=0, atol=1e-9).all(axis=1))
    # every torque the plant applied is one the run's own controller commanded, or zero (no
    # torque yet, or timed out): the rogue's never entered the loop (exact, whatever the load)
    commanded = {tuple(t) for t in torques} | {(0.0, 0.0, 0.0)}
    strays = [tuple(a) for a in applied if tuple(a) not in commanded]
    assert not strays, strays[:5]
    assert len(applied) > 100 and np.any(np.abs(applied) > 0)  # the loop did fly
    # the summary is the run's own controller's, not the stray status's
    assert "rejected: controller 0 attitude samples" in proc.stderr, proc.stderr
    assert str(FAKE_REJECTED) not in proc.stderr


@pytest.mark.slow
def test_a_rogue_torque_publisher_leaves_a_hil_lockstep_run_pinned(
        ros_env: dict[str, str], rogue: Rogue, tmp_path: Path) -> None:
    """HIL lockstep over UDP with the rogue on the run's domain: the bridge sends none of
    its torques to the device, counts them, and the run records the pinned numbers."""
    out = tmp_path / "hil"
    proc = _run_with_trigger(ros_env, out, rogue, 2, "hil_lockstep", "--duration-s", "20")
    assert proc.returncode == 0, proc.stderr
    assert_pinned(out / "bag")
    health = messages(out / "bag", itf.LINK_HEALTH.name)
    assert health[-1].torque_unmatched > 0, health[-1]
    from attitude_log.columns import log_info

    assert log_info(out / "bag").torque_unmatched == health[-1].torque_unmatched
    assert "rejected: controller 0 attitude samples" in proc.stderr, proc.stderr


def test_a_second_stack_on_the_domain_is_refused_naming_it(
        ros_env: dict[str, str], tmp_path: Path) -> None:
    """A controller node of another stack already on the run's domain (given with
    ROS_DOMAIN_ID, as on a shared network): the launcher refuses to start, naming the
    domain, instead of flying a run that would take its answers."""
    other = subprocess.Popen([sys.executable, "-m", "attitude_ctrl.controller_node"],
                             env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True)
    try:
        assert other.stdout is not None
        for line in other.stdout:
            if "controller ready" in line:
                break
        # long enough that the launcher's discovery of the node that was there first is
        # certain to land before the run ends (it is checked until the start and every
        # turn of the run)
        proc = run_stack(ros_env, tmp_path / "run", "paper", "--duration-s", "120",
                         "--no-report", check=False)
    finally:
        other.terminate()
        other.wait(timeout=20)
    assert proc.returncode == 12  # DOMAIN_IN_USE (docs/cli.md)
    assert f"another stack is on ROS_DOMAIN_ID {ros_env['ROS_DOMAIN_ID']}: " in proc.stderr
    assert "the graph shows 'controller' more than once" in proc.stderr, proc.stderr


def test_tools_join_a_running_stack_by_its_run_folder(tmp_path: Path) -> None:
    """A user's run (default environment: a domain of its own) and a second terminal:
    `attitude-stack echo --run RUN` reads the run's status from the domain its
    discovery.yaml names; the same command without --run (domain 0) finds nothing."""
    out = tmp_path / "run"
    run = subprocess.Popen(
        [sys.executable, "-m", "launch_scripts.launcher", "run", "paper", "--mode", "realtime",
         "--duration-s", "15", "--no-report", "--quiet", "--out", str(out)], env=user_env(),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (out / domains.RUN_DISCOVERY_FILE).is_file():
            assert time.monotonic() < deadline and run.poll() is None, run.stderr
            time.sleep(0.1)
        echo = [sys.executable, "-m", "launch_scripts.launcher", "echo",
                itf.CONTROLLER_STATUS.name, "--count", "1", "--timeout-s", "30"]
        joined = subprocess.run([*echo, "--run", str(out)], env=user_env(),
                                capture_output=True, text=True, timeout=90, check=False)
        assert joined.returncode == 0, joined.stderr
        assert "n_steps" in joined.stdout
        alone = subprocess.run([*echo[:-1], "3"], env=user_env(), capture_output=True,
                               text=True, timeout=60, check=False)
        assert alone.returncode != 0 and "n_steps" not in alone.stdout
    finally:
        run.communicate(timeout=120)
    assert run.returncode == 0
