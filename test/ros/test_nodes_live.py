"""Nodes as real processes on a live graph: the controller's interface, parameter
validation at start, and bad input injected into a running stack."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.node import Node
from stack_util import messages, vec
from std_msgs.msg import Header

from attitude_common import interfaces as itf
from attitude_common.ros_util import qos_profile
from msg_defs.msg import AttitudeMRP, ControllerState, TorqueCommand

pytestmark = pytest.mark.ros

DURATION_S = 30.0  # sim time of the bad-input run [s]; long enough to inject mid-run

NODES = {
    "controller": "attitude_ctrl.controller_node",
    "reference": "attitude_ctrl.reference_node",
    "plant": "sim_plant.plant_node",
    "recorder": "attitude_log.recorder_node",
}


def start_node(module: str, env: dict[str, str], *params: str) -> subprocess.Popen[str]:
    args = [a for p in params for a in ("-p", p)]
    return subprocess.Popen([sys.executable, "-m", module, "--ros-args", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


class Running:
    """A node process whose stdout and stderr are collected as they come (reader threads),
    so a test can wait for what the node says instead of sleeping."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self._threads = [threading.Thread(target=self._read, args=(f,), daemon=True)
                         for f in (proc.stdout, proc.stderr)]
        for t in self._threads:
            t.start()

    def _read(self, stream: object) -> None:
        for line in stream:  # type: ignore[attr-defined]
            self.lines.append(line)

    @property
    def output(self) -> str:
        return "".join(self.lines)

    def wait_for(self, text: str, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while text not in self.output:
            assert self.proc.poll() is None, f"exited {self.proc.returncode}: {self.output}"
            assert time.monotonic() < deadline, f"no {text!r} within {timeout_s} s: {self.output}"
            time.sleep(0.02)

    def stop(self, sig: int) -> str:
        self.proc.send_signal(sig)
        try:
            self.proc.wait(timeout=30)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
        for t in self._threads:
            t.join(5)
        return self.output


def interrupt(proc: subprocess.Popen[str]) -> str:
    """SIGINT a node started by ``start_node``; its stderr once it has exited."""
    proc.send_signal(signal.SIGINT)
    return proc.communicate(timeout=20)[1]


def graph_subscriptions(node_name: str, timeout_s: float = 30.0,
                        until: Callable[[set[str]], bool] = bool) -> set[str]:
    """The topics ``node_name`` subscribes to, seen from a probe node of the test's own,
    once ``until`` holds for them (or the timeout passed)."""
    context = rclpy.Context()
    rclpy.init(context=context)
    topics: set[str] = set()
    try:
        probe = Node("graph_probe", context=context)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                topics = {n for n, _ in probe.get_subscriber_names_and_types_by_node(
                    node_name, "/")}
            except Exception:  # node not discovered yet
                topics = set()
            if until(topics):
                break
            time.sleep(0.1)
        probe.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    return topics


def test_controller_subscribes_to_attitude_and_reference_only(ros_env: dict[str, str]) -> None:
    proc = start_node(NODES["controller"], ros_env)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = Node("graph_probe", context=context)
        deadline = time.monotonic() + 30
        subs = pubs = []
        while time.monotonic() < deadline:
            try:
                subs = node.get_subscriber_names_and_types_by_node("controller", "/")
                pubs = node.get_publisher_names_and_types_by_node("controller", "/")
            except Exception:  # node not discovered yet
                subs = []
            if subs and pubs:
                break
            time.sleep(0.2)
        sub_topics = {name for name, _ in subs}
        pub_topics = {name for name, _ in pubs}
        # /parameter_events is rclpy's own (every node publishes it; none subscribes by default)
        assert sub_topics == {itf.ATTITUDE.name, itf.REFERENCE.name}, sub_topics
        assert {itf.TORQUE.name, itf.CONTROLLER_STATE.name} <= pub_topics
        assert itf.PLANT_TRUTH.name not in sub_topics
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        err = interrupt(proc)
    assert proc.returncode == 0, err


@pytest.mark.parametrize(("node", "param", "named"), [
    ("controller", "k_s:=-2.0", "k_s"),
    ("controller", "gamma:=[1.0,1.0,1.0,1.0,1.0,-1.0]", "gamma"),
    ("controller", "discretization:=euler", "discretization"),
    ("controller", "theta_hat0:=[1.0,2.0]", "theta_hat0"),
    ("plant", "J_B:=[1.0,2.0,0.0,0.0,1.0,0.0,0.0,0.0,1.0]", "J_B"),
    ("plant", "rate_hz:=0.0", "rate_hz"),
    ("plant", "noise_std:=-1.0", "noise_std"),
    ("reference", "trajectory:=loop", "trajectory"),
    ("reference", "max_mrp_norm:=0.5", "max_mrp_norm"),
    ("controller", "sched_priority:=120", "sched_priority"),
])
def test_bad_parameter_exits_nonzero_naming_it(ros_env: dict[str, str], node: str, param: str,
                                               named: str) -> None:
    proc = start_node(NODES[node], ros_env, param)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, (proc.returncode, out, err)
    assert named in err and "Traceback" not in err, err


def test_unknown_trajectory_parameter_is_named(ros_env: dict[str, str]) -> None:
    proc = start_node(NODES["reference"], ros_env, "trajectory:=slew", "slew.axes:=[1.0,0.0,0.0]")
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "slew.axes" in err, err


def test_use_sim_time_still_accepted(ros_env: dict[str, str]) -> None:
    """use_sim_time:=true passes the parameter checks and takes effect: the running node
    subscribes to /clock (rclpy does so only for a node on sim time), then stops cleanly."""
    node = Running(start_node(NODES["controller"], ros_env, "use_sim_time:=true"))
    node.wait_for("controller ready")
    topics = graph_subscriptions("controller", until=lambda t: itf.CLOCK.name in t)
    assert itf.CLOCK.name in topics, topics
    out = node.stop(signal.SIGINT)
    assert node.proc.returncode == 0, out


@pytest.mark.slow
def test_bad_input_into_running_stack_is_rejected_and_counted(
        ros_env: dict[str, str], tmp_path: Path) -> None:
    """NaN, inf, huge and backwards-stamped attitudes and a NaN torque, injected while a
    lockstep run goes on: counted, no non-finite torque, the loop unchanged by them.

    The run waits for this test (``--start-trigger``): its publishers are matched to the
    controller, the plant and the recorder before the loop starts. (Started at once, a
    30 s run took 1.6 s of wall time on a fast hour of this host, over before the injector
    had matched them: a fresh-clone pass failed so.)"""
    from stack_util import run_stack

    out = tmp_path / "run"
    result: dict[str, object] = {}
    runner = threading.Thread(target=lambda: result.setdefault(
        "proc", run_stack(ros_env, out, "paper", "--duration-s", str(DURATION_S), "--no-report",
                          "--start-trigger", check=False)))
    runner.start()
    context = rclpy.Context()
    rclpy.init(context=context)
    bad_q = [(float("nan"), 0.0, 0.0), (0.0, float("inf"), 0.0), (0.0, 0.0, -float("inf")),
             (1e6, 0.0, 0.0), (0.1, 0.1, 0.1)]  # the last is finite but stamped backwards
    try:
        node = Node("injector", context=context)
        pub = node.create_publisher(AttitudeMRP, itf.ATTITUDE.name, qos_profile(itf.ATTITUDE))
        tpub = node.create_publisher(TorqueCommand, itf.TORQUE.name, qos_profile(itf.TORQUE))
        trigger = node.create_publisher(Header, itf.TRIGGER.name, qos_profile(itf.TRIGGER))
        # Progress from the low-rate /controller/status: an executor taking the per-sample
        # /controller/state one message per turn fell seconds behind a run going at 1,400
        # samples/s, and injected after the plant had finished (seen under load)
        seen: list[float] = []
        status = node.create_subscription(ControllerState, itf.CONTROLLER_STATUS.name,
                                          lambda m: seen.append(m.header.stamp.sec),
                                          qos_profile(itf.CONTROLLER_STATUS))
        deadline = time.monotonic() + 60   # the plant's start_timeout_s
        while (pub.get_subscription_count() < 2 or tpub.get_subscription_count() < 2
               or status.get_publisher_count() < 1) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert pub.get_subscription_count() >= 2, "controller and recorder never matched"
        assert tpub.get_subscription_count() >= 2, "plant and recorder never matched"
        assert status.get_publisher_count() >= 1, "the controller's status never matched"
        time.sleep(3.0)   # a stack not held by the trigger would start meanwhile (~1 s)
        triggered_ns = time.time_ns()   # the system clock: DDS source timestamps' clock
        trigger.publish(Header(frame_id="bad input test"))   # the run may start now
        # inject while the run is under way: once the controller reports sim time >= 2 s
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        while (not seen or seen[-1] < 2) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert seen and seen[-1] >= 2, "the run never got going"
        at_injection = seen[-1]
        for i, q in enumerate(bad_q):
            msg = AttitudeMRP(seq=10**9 + i)
            msg.q.x, msg.q.y, msg.q.z = q
            msg.header.stamp.sec = 0  # backwards for every sample after the first
            msg.header.stamp.nanosec = 1
            pub.publish(msg)
        tau = TorqueCommand(seq=10**9)
        tau.torque.x = float("nan")
        tpub.publish(tau)
        end = time.monotonic() + 1.0  # reliable delivery completes before the node goes away
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        assert at_injection < DURATION_S - 1, "injected too late: the run had ended"
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        runner.join(timeout=300)
    proc = result["proc"]
    assert proc.returncode == 0, proc.stderr
    bag = out / "bag"
    from attitude_log.reader import read_bag

    first = next(iter(read_bag(bag, topics=[itf.ATTITUDE.name])))
    assert first.publish_time_ns >= triggered_ns, "the run started before its trigger"
    states = messages(bag, itf.CONTROLLER_STATE.name)
    torques = messages(bag, itf.TORQUE.name)
    # the injector is no writer of the run: the recorder counted its 5 attitudes and its
    # torque as foreign and wrote none of them (the bag has no non-finite torque at all)
    assert not any(not np.all(np.isfinite(vec(t.torque))) for t in torques)
    assert all(np.all(np.isfinite(vec(s.torque))) for s in states)
    from attitude_log.columns import log_info

    summary = log_info(bag)
    assert summary.foreign == {itf.ATTITUDE.name: 5, itf.TORQUE.name: 1}, summary.foreign
    assert summary.foreign_writers[itf.ATTITUDE.name] == ["/injector"]
    assert summary.complete, summary.problem  # foreign messages are not missing ones
    last = states[-1]
    assert last.n_rejected_attitude == 4  # NaN, +inf, -inf, huge
    assert last.n_rejected_stamp == 1     # the finite one stamped in the past
    held = [s for s in states if s.seq >= 10**9]
    assert len(held) == 5 and all(s.status == s.STATUS_HELD for s in held)
    truth = messages(bag, itf.PLANT_TRUTH.name)
    assert truth[-1].n_rejected_torque == 1
    # the controller answered the 5 injected samples (held): answers to no sample the plant
    # published, rejected by the plant and counted (attitude_common.answers)
    assert truth[-1].n_rejected_unmatched == 5
    # the accepted samples are exactly those of an undisturbed loop
    from attitude_ctrl.controller import ControllerParams
    from attitude_ctrl.reference import PaperTrajectory
    from sim_plant.closed_loop import run_sampled

    good = [s for s in states if s.seq < 10**9]
    ref = run_sampled(PaperTrajectory(), 100.0, DURATION_S, ControllerParams())
    e = np.array([vec(s.e) for s in good])
    bad_rows = [(s.seq, s.status, s.status_text) for s in good if not np.all(np.isfinite(vec(s.e)))]
    assert not bad_rows, bad_rows[:5]
    np.testing.assert_allclose(e, ref.e[:len(e)], rtol=0, atol=1e-12)
    assert "Traceback" not in (out / "logs" / "controller.log").read_text()


def test_malformed_bytes_are_rejected_and_counted(ros_env: dict[str, str]) -> None:
    """Truncated and garbage CDR on /attitude and /reference (a raw publisher can send any
    bytes under a topic's type): the controller rejects and counts them, stays up, and
    answers the next good sample from an untouched state; a sample after a gap longer than
    max_step_s goes out as STATUS_RESTARTED."""
    from attitude_common import cdr

    proc = start_node(NODES["controller"], ros_env)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = Node("malformed_injector", context=context)
        apub = node.create_publisher(AttitudeMRP, itf.ATTITUDE.name, qos_profile(itf.ATTITUDE))
        from msg_defs.msg import AttitudeReference
        rpub = node.create_publisher(AttitudeReference, itf.REFERENCE.name,
                                     qos_profile(itf.REFERENCE))
        states: list[ControllerState] = []
        node.create_subscription(ControllerState, itf.CONTROLLER_STATE.name, states.append,
                                 qos_profile(itf.CONTROLLER_STATE))
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 30
        while (apub.get_subscription_count() < 1 or rpub.get_subscription_count() < 1
               or node.count_publishers(itf.CONTROLLER_STATE.name) < 1) and \
                time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        settle = time.monotonic() + 1.0  # discovery seen; let endpoint matching complete
        while time.monotonic() < settle:
            executor.spin_once(timeout_sec=0.05)
        good_att = cdr.encode_attitude(0, b"body", (0.1, 0.0, 0.0), 0)
        good_ref = cdr.encode_reference(0, b"inertial", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                        (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), b"hold")
        # (not b"": after an empty payload this Fast DDS writer delivered nothing more)
        for bad in (good_att[:20], b"\x00\x01\x00\x00garbage", bytes(8)):
            apub.publish(bad)
        rpub.publish(good_ref[:30])
        rpub.publish(good_ref)
        apub.publish(good_att)
        while not states and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert states, "no answer to the good sample"
        s = states[-1]
        assert s.seq == 0 and s.status == ControllerState.STATUS_INITIALIZED
        assert s.n_rejected_attitude == 3 and s.n_rejected_reference == 1
        assert s.n_steps == 1
        assert np.allclose(vec(s.e), (-0.1, 0.0, 0.0))
        # a sample 1 s later (> max_step_s): the filter restarts, and the wire says so
        rpub.publish(cdr.encode_reference(1_000_000_000, b"inertial", (0.0, 0.0, 0.0),
                                          (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                          b"hold"))
        apub.publish(cdr.encode_attitude(1_000_000_000, b"body", (0.1, 0.0, 0.0), 1))
        deadline = time.monotonic() + 30
        while states[-1].seq != 1 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert states[-1].seq == 1 and states[-1].status == ControllerState.STATUS_RESTARTED
        assert proc.poll() is None, "the controller died"
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        err = interrupt(proc)
    assert proc.returncode == 0, err
    assert "Traceback" not in err


@pytest.mark.parametrize(("node", "params"), [
    ("controller", ()),
    ("reference", ("time_mode:=realtime",)),
    ("plant", ("time_mode:=realtime", "min_attitude_subscribers:=0")),
])
def test_signal_at_any_moment_stops_cleanly(ros_env: dict[str, str], node: str,
                                            params: tuple[str, ...]) -> None:
    """SIGINT or SIGTERM at varied moments of a running node: exit 0 and a log with no
    traceback (rclpy's handler stops the spin; no KeyboardInterrupt lands in the cleanup,
    no executor is left to a garbage collector after shutdown)."""
    for i, sig in enumerate((signal.SIGINT, signal.SIGTERM, signal.SIGINT, signal.SIGINT)):
        running = Running(start_node(NODES[node], ros_env, *params))
        running.wait_for(f"{node} ready")   # a running node: rclpy's handlers are in place
        time.sleep(0.37 * i)                # then at varied moments of its spin
        out = running.stop(sig)
        assert running.proc.returncode == 0, (sig, out)
        for text in ("Traceback", "Exception ignored"):
            assert text not in out, (sig, out)


@pytest.mark.parametrize(("node", "params"), [
    ("controller", ()),
    ("reference", ("time_mode:=realtime",)),
    ("plant", ("time_mode:=realtime", "min_attitude_subscribers:=0")),
])
def test_a_stop_the_moment_a_node_is_ready_leaves_no_traceback(
        ros_env: dict[str, str], node: str, params: tuple[str, ...]) -> None:
    """SIGINT as soon as the node's "ready" line is read (one merged stream, read line by
    line: no polling delay): exit 0 and no traceback. Before rclpy.spin's executor was made
    ahead of the node, the reference node built it after the signal had shut the context
    down, and its half-built guard conditions printed tracebacks in 17 of 30 such stops."""
    args = [a for p in params for a in ("-p", p)]
    for _ in range(6):
        proc = subprocess.Popen([sys.executable, "-m", NODES[node], "--ros-args", *args],
                                env=ros_env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        out = ""
        try:
            assert proc.stdout is not None
            while f"{node} ready" not in out:
                line = proc.stdout.readline()
                assert line, f"exited {proc.wait()} before ready: {out}"
                out += line
            proc.send_signal(signal.SIGINT)
            out += proc.communicate(timeout=30)[0]
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 0, out
        for text in ("Traceback", "Exception ignored"):
            assert text not in out, out


@pytest.mark.parametrize(("node", "params", "name", "want"), [
    ("controller", ("k_s:=31.5",), "k_s", 31.5),                              # lockstep
    ("controller", ("time_mode:=realtime", "k_s:=32.5"), "k_s", 32.5),
    ("plant", ("rate_hz:=125.0", "start_timeout_s:=600.0"), "rate_hz", 125.0),  # lockstep gate
    ("plant", ("time_mode:=realtime", "min_attitude_subscribers:=0", "rate_hz:=150.0"),
     "rate_hz", 150.0),
])
def test_parameter_services_answer_in_both_modes(ros_env: dict[str, str], node: str,
                                                 params: tuple[str, ...], name: str,
                                                 want: float) -> None:
    """``ros2 param`` works: rclpy's parameter client lists and gets a parameter of a running
    node, whose lean spin loop (or lockstep start gate) answers the services (~5 s each)."""
    from rclpy.parameter_client import AsyncParameterClient

    running = Running(start_node(NODES[node], ros_env, *params))
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        running.wait_for(f"{node} ready")   # constructed: the services exist, the spin runs
        probe = Node("param_probe", context=context)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(probe)
        client = AsyncParameterClient(probe, f"/{node}")
        assert client.wait_for_services(timeout_sec=60.0), running.output

        def result(future: object) -> object:
            executor.spin_until_future_complete(future, timeout_sec=60.0)
            assert future.done(), f"no answer from /{node}: {running.output}"  # type: ignore[attr-defined]
            return future.result()  # type: ignore[attr-defined]

        listed = result(client.list_parameters())
        assert name in listed.result.names  # type: ignore[attr-defined]
        got = result(client.get_parameters([name]))
        assert got.values[0].double_value == want  # type: ignore[attr-defined]
        assert running.proc.poll() is None
        probe.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        out = running.stop(signal.SIGINT)
    assert running.proc.returncode == 0, out
