"""Nodes on separate hosts (issue 13): network namespaces are the hosts, a veth pair the wire.

The ``hosts`` fixture makes two namespaces with unique names per test run, joined by a veth
pair on a private /24, and removes them in its teardown even when the test fails (a
namespace's processes are killed first, and counted: an orphan fails the test that made
it). Where the machine refuses namespaces the tests skip with that reason, and only there.

The launcher runs in host A with ``--remote controller``; the test reads the command the
launcher prints and runs exactly that in host B (``attitude-stack`` resolved to this venv's
console script, ``--out`` added for the remote log folder).

Costs on the 2-core machine: lockstep across hosts ~20 s (a 2 s run here and one across
the link), realtime link cut ~25 s (a 12 s realtime run), missing remote node ~10 s.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import queue
import re
import shlex
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from stack_util import messages, stamp_s, vec

from attitude_common import interfaces as itf
from attitude_log.columns import recording_gaps
from attitude_log.reader import read_metadata

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.xdist_group("stack")]

_COUNTER = itertools.count()
ATTITUDE_STACK = str(Path(sys.executable).with_name("attitude-stack"))


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


@dataclass
class Host:
    """One network namespace: its name, its end of the veth pair and its address."""

    name: str
    veth: str
    address: str

    def popen(self, cmd: list[str], env: dict[str, str], **kw: Any) -> subprocess.Popen:
        return subprocess.Popen(["ip", "netns", "exec", self.name, *cmd], env=env,
                                cwd=Path(__file__).resolve().parents[2], **kw)

    def pids(self) -> list[int]:
        out = _ip("netns", "pids", self.name, check=False).stdout
        return [int(p) for p in out.split()]

    def link(self, up: bool) -> None:
        _ip("-n", self.name, "link", "set", self.veth, "up" if up else "down")


@pytest.fixture
def hosts() -> Iterator[tuple[Host, Host]]:
    """Two namespaces A and B and a veth pair A <-> B (10.213.<n>.1 and .2)."""
    n = next(_COUNTER)
    tag = f"{os.getpid() % 100000}{n}"
    a = Host(f"ahA{tag}", f"vA{tag}", f"10.213.{n % 250}.1")
    b = Host(f"ahB{tag}", f"vB{tag}", f"10.213.{n % 250}.2")
    made: list[Host] = []
    try:
        for h in (a, b):
            r = _ip("netns", "add", h.name, check=False)
            if r.returncode != 0:
                pytest.skip(f"network namespaces not allowed on this machine: "
                            f"ip netns add: {r.stderr.strip()}")
            made.append(h)
        _ip("link", "add", a.veth, "type", "veth", "peer", "name", b.veth)
        for h in (a, b):
            _ip("link", "set", h.veth, "netns", h.name)
            _ip("-n", h.name, "addr", "add", f"{h.address}/24", "dev", h.veth)
            _ip("-n", h.name, "link", "set", "lo", "up")
            _ip("-n", h.name, "link", "set", h.veth, "up")
        yield a, b
    finally:
        for h in made:
            for pid in h.pids():
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, 9)
            _ip("netns", "del", h.name, check=False)


class Lines:
    """A process's stderr, read by a thread: wait for a line without blocking forever."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self._q: queue.Queue[str | None] = queue.Queue()
        self._t = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._t.start()

    def _read(self, proc: subprocess.Popen) -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            self._q.put(line)
        self._q.put(None)

    def wait_for(self, match: Callable[[str], bool], timeout_s: float) -> str:
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            try:
                line = self._q.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                break
            self.lines.append(line)
            if match(line):
                return line
        raise AssertionError("expected line not seen; stderr so far:\n" + "".join(self.lines))

    def text(self, timeout_s: float = 60.0) -> str:
        self._t.join(timeout=timeout_s)
        while not self._q.empty():
            if (line := self._q.get()) is not None:
                self.lines.append(line)
        return "".join(self.lines)


def start_launcher(host: Host, env: dict[str, str], *args: str) -> tuple[subprocess.Popen, Lines]:
    proc = host.popen([sys.executable, "-m", "launch_scripts.launcher", "run", *args], env,
                      stderr=subprocess.PIPE, text=True)
    return proc, Lines(proc)


def printed_command(lines: Lines, node: str) -> list[str]:
    """The command the launcher printed for the other host."""
    line = lines.wait_for(lambda s: s.startswith(f"  attitude-stack node {node} "), 60.0)
    cmd = shlex.split(line.strip())
    assert cmd[:3] == ["attitude-stack", "node", node]
    return [ATTITUDE_STACK, *cmd[1:]]


def finish(proc: subprocess.Popen, lines: Lines, timeout_s: float = 120.0) -> tuple[int, str]:
    rc = proc.wait(timeout=timeout_s)
    return rc, lines.text()


def per_seq(bag: Path) -> dict[str, np.ndarray]:
    """attitude q, torque, e and theta_hat by sample seq (rclpy-deserialized)."""
    out = {}
    for topic, get in ((itf.ATTITUDE.name, lambda m: vec(m.q)),
                       (itf.TORQUE.name, lambda m: vec(m.torque)),
                       (itf.CONTROLLER_STATE.name, lambda m: np.r_[vec(m.e), m.theta_hat])):
        by = {m.seq: get(m) for m in messages(bag, topic)}
        assert sorted(by) == list(range(len(by))), f"{topic}: seqs not contiguous from 0"
        out[topic] = np.array([by[k] for k in sorted(by)])
    return out


def test_lockstep_across_hosts_records_the_single_host_numbers(
        hosts: tuple[Host, Host], ros_env: dict[str, str],
        domain_env_factory: Callable[[], dict[str, str]], tmp_path: Path) -> None:
    """The controller in B, found through ROS_STATIC_PEERS with discovery on LOCALHOST (the
    default range, from the test's environment): same attitudes, torques, e and theta_hat
    as the single-host run of the same scenario, to 1e-12 (bit-equal is expected). The
    single-host run goes on beside it, on a domain of its own (it mostly waits)."""
    a, b = hosts
    single = tmp_path / "single"
    single_run = subprocess.Popen(
        [sys.executable, "-m", "launch_scripts.launcher", "run", "paper", "--duration-s", "2",
         "--out", str(single), "--quiet", "--no-report"], env=domain_env_factory(),
        stderr=subprocess.PIPE, text=True)
    out = tmp_path / "across"
    proc, lines = start_launcher(a, ros_env, "paper", "--duration-s", "2", "--out", str(out),
                                 "--no-report", "--quiet", "--static-peers", b.address,
                                 "--remote", "controller", "--remote-timeout-s", "60")
    cmd = printed_command(lines, "controller")
    assert cmd[cmd.index("--static-peers") + 1] == a.address  # A's address on the link
    assert cmd[cmd.index("--discovery-range") + 1] == "LOCALHOST"
    node = b.popen([*cmd, "--out", str(tmp_path / "remote")], ros_env,
                   stderr=subprocess.PIPE, text=True)
    node_lines = Lines(node)
    rc, text = finish(proc, lines)
    assert rc == 0, text + "\nthe node's stderr:\n" + node_lines.text(timeout_s=1.0)
    assert node.wait(timeout=30) == 0, node_lines.text()
    _, single_err = single_run.communicate(timeout=120)
    assert single_run.returncode == 0, single_err

    want, got = per_seq(single / "bag"), per_seq(out / "bag")
    for topic in want:
        assert len(got[topic]) == len(want[topic]) == 201, topic
        np.testing.assert_allclose(got[topic], want[topic], rtol=0, atol=1e-12, err_msg=topic)

    where = yaml.safe_load((out / "hosts.yaml").read_text())
    assert where["nodes"]["controller"]["where"] == "remote"
    assert where["nodes"]["controller"]["addresses"] == [b.address]
    assert where["nodes"]["controller"]["exit_code"] == 0
    for local in ("plant", "reference", "recorder"):
        assert where["nodes"][local] == {"where": "local", "host": where["launcher"]["host"],
                                         "addresses": [a.address]}
    assert where["discovery"]["static_peers"] == [b.address]
    log = (tmp_path / "remote" / "logs" / "controller.log").read_text()
    assert "outputs matched: /torque_cmd 2" in log, log
    assert not a.pids() and not b.pids()


RT_SCENARIO = """\
name: cut
mode: realtime
duration_s: 12.0
rate_hz: 100.0
record: true
report: false
reference:
  trajectory: slew
  params: {axis: [0.0, 0.6, 0.8], angle_rad: 1.0, start_s: 0.5, duration_s: 6.0}
controller:
  max_sample_age_s: 0.3
  k_s: 199.0
  theta_hat0: [20.0, 17.0, 15.0, 1.2, 0.9, 1.4]
  gamma: [100.0, 100.0, 100.0, 100.0, 100.0, 100.0]
"""
CUT_AT_S = 3.5    # into the run: mid-slew, the body turning
CUT_S = 2.0
MAX_AGE_S = 0.3
TORQUE_TIMEOUT_S = 0.1  # the plant's default
PERIOD_S = 0.01
PLANT_DONE = re.compile(r"realtime run complete: (\d+) samples, (\d+) stale-torque periods "
                        r"\((\d+) before the first torque\)")


def test_realtime_link_cut(hosts: tuple[Host, Host], ros_env: dict[str, str],
                           tmp_path: Path) -> None:
    """The controller's link down for 2 s mid-slew in a realtime run (SUBNET discovery).

    Every bound is in the run's own time: the cut's instants as the test saw them on the
    machine's clock (the stamps' clock), the plant's actual ticks, the rules' parameters."""
    a, b = hosts
    scenario = tmp_path / "cut.yaml"
    scenario.write_text(RT_SCENARIO)
    out = tmp_path / "run"
    proc, lines = start_launcher(a, ros_env, str(scenario), "--out", str(out),
                                 "--discovery-range", "SUBNET", "--remote", "controller",
                                 "--remote-timeout-s", "60")
    cmd = printed_command(lines, "controller")
    node = b.popen([*cmd, "--out", str(tmp_path / "remote")], ros_env,
                   stderr=subprocess.PIPE, text=True)
    node_lines = Lines(node)
    lines.wait_for(lambda s: "(realtime, 100 Hz, 12 s)" in s, 90.0)
    time.sleep(CUT_AT_S)
    b.link(up=False)
    t_down = time.time_ns()
    time.sleep(CUT_S)
    t_up_before = time.time_ns()
    b.link(up=True)
    rc, text = finish(proc, lines)
    assert rc == 0, text + "\nthe node's stderr:\n" + node_lines.text(timeout_s=1.0)
    assert node.wait(timeout=30) == 0, node_lines.text()
    bag = out / "bag"

    # nothing the recorder's host received is lost: A's own topics complete and in order,
    # and no publication sequence gap or middleware-reported loss on any topic
    truth = messages(bag, itf.PLANT_TRUTH.name)
    att = messages(bag, itf.ATTITUDE.name)
    assert [m.seq for m in att] == list(range(len(att))) == [m.seq for m in truth]
    info = read_metadata(bag)
    assert "attitude_stack.recording" in (info.get("custom_data") or {})
    assert recording_gaps(info) == {}, recording_gaps(info)

    # the log shows the outage: no sample published after the link went down and older
    # than max_sample_age_s when it came back was answered
    states = messages(bag, itf.CONTROLLER_STATE.name)
    answered = {m.seq for m in states}
    stamps = {m.seq: m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in att}
    unanswerable = [s for s, st in stamps.items()
                    if t_down <= st <= t_up_before - round(MAX_AGE_S * 1e9)]
    assert len(unanswerable) >= (CUT_S - MAX_AGE_S) / PERIOD_S * 0.5, unanswerable[:3]
    assert not answered & set(unanswerable)

    # the plant applied zero torque once torque_timeout_s had passed with nothing arriving,
    # and counted it; the allowance is the plant's own longest tick interval in the outage
    tt = np.array([stamp_s(m.header) for m in truth]) * 1e9
    in_cut = (tt >= t_down - 1e9) & (tt <= t_up_before)
    allowance = float(np.max(np.diff(tt[in_cut]))) if in_cut.sum() > 1 else 0.0
    zero_from = t_down + (TORQUE_TIMEOUT_S + 2 * PERIOD_S) * 1e9 + allowance
    must_be_zero = [m for m, t in zip(truth, tt, strict=True) if zero_from <= t <= t_up_before]
    assert len(must_be_zero) >= 50, (len(must_be_zero), allowance)
    assert all(np.all(vec(m.torque_applied) == 0.0) for m in must_be_zero)
    # ... and the body coasted torque-free meanwhile: its inertial angular momentum stayed
    # what it was (conservation; 1e-15 relative seen, RK4 of torque-free motion)
    from sim_plant.dynamics import RigidBodyParams, angular_momentum_N

    J_B = np.array(yaml.safe_load((out / "config.yaml").read_text())["plant"]["J_B"],
                   dtype=float).reshape(3, 3)
    H_N = np.array([angular_momentum_N(vec(m.q), vec(m.omega), RigidBodyParams(J_B=J_B))
                    for m in must_be_zero])
    assert np.abs(H_N - H_N[0]).max() <= 1e-9 * np.linalg.norm(H_N[0]), H_N[[0, -1]]
    plant_log = (out / "logs" / "plant.log").read_text()
    done = PLANT_DONE.search(plant_log)
    assert done is not None, plant_log
    expired = int(done.group(2)) - int(done.group(3))
    n_zero = sum(bool(np.all(vec(m.torque_applied) == 0.0)) for m in truth)
    assert len(must_be_zero) <= expired <= n_zero

    # the controller dropped the backlog as stale and restarted its filter after the gap,
    # on the wire
    restarts = [m for m in states if m.status == m.STATUS_RESTARTED]
    assert restarts, "no STATUS_RESTARTED on /controller/state"
    first_restart = stamp_s(restarts[0].header) * 1e9
    assert first_restart > t_down
    assert states[-1].n_stale >= len(unanswerable)
    ctrl_log = (tmp_path / "remote" / "logs" / "controller.log").read_text()
    assert "old on arrival (max_sample_age_s)" in ctrl_log

    # the loop converges again: after the gap's peak, |e| falls below a fifth of it
    te = np.array([stamp_s(m.header) for m in states]) * 1e9
    e = np.array([np.linalg.norm(vec(m.e)) for m in states])
    after = te >= first_restart
    peak = float(e[after].max())
    # (whether coasting grew |e| past its value at the cut depends on where in the slew the
    # cut fell: a body turning toward the reference can coast closer; seen 0.0684 vs 0.0747)
    assert e[after][-1] < 0.2 * peak, (peak, e[after][-1])
    where = yaml.safe_load((out / "hosts.yaml").read_text())
    assert where["nodes"]["controller"]["addresses"] == [b.address]
    assert not a.pids() and not b.pids()


def test_missing_remote_node_times_out_naming_it(hosts: tuple[Host, Host],
                                                  ros_env: dict[str, str],
                                                  tmp_path: Path) -> None:
    """The node started in B under the default LOCALHOST range cannot be found from A
    (SUBNET): the launcher times out naming the node, the discovery settings and the command;
    the node gives up too; neither leaves a process behind."""
    a, b = hosts
    out = tmp_path / "run"
    proc, lines = start_launcher(a, ros_env, "paper", "--duration-s", "2", "--out", str(out),
                                 "--quiet", "--no-report", "--discovery-range", "SUBNET",
                                 "--remote", "controller", "--remote-timeout-s", "4")
    cmd = printed_command(lines, "controller")
    local_only = [*cmd[:cmd.index("--discovery-range")], "--timeout-s", "6"]
    node = b.popen([*local_only, "--out", str(tmp_path / "remote")],
                   dict(ros_env, ROS_AUTOMATIC_DISCOVERY_RANGE=""), stderr=subprocess.PIPE,
                   text=True)
    node_lines = Lines(node)
    rc, text = finish(proc, lines)
    assert rc == 1, text
    domain = ros_env["ROS_DOMAIN_ID"]
    assert "remote node(s) not on the graph within 4 s: controller" in text, text
    assert (f"Discovery in force: ROS_DOMAIN_ID={domain}, ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET"
            in text), text
    assert f"on the other host: attitude-stack node controller paper --run-id {out.name}" \
        in text, text
    assert node.wait(timeout=30) == 4, node_lines.text()
    node_text = node_lines.text()
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST" in node_text, node_text
    assert f"no announcement of run {out.name}" in node_text, node_text
    where = yaml.safe_load((out / "hosts.yaml").read_text())
    assert where["nodes"]["controller"]["state"] == "never seen"
    assert not a.pids(), a.pids()
    assert not b.pids(), b.pids()
