"""attitude-stack: run the whole stack, every node in its own OS process.

``run(scenario)`` makes a run folder (resolved ``config.yaml``, per-node parameter files and
logs, ``bag/``, ``report/``), starts the recorder, the reference, the controller and the
plant as separate processes, waits on the live ROS graph until every publisher and
subscriber of the stack is matched, gives the start signal, shows progress, and when the
plant finishes stops the others in order (recorder last, so the log is complete). Any node
that fails makes the run stop the others and fail, naming that node with the tail of its
log. Ctrl-C stops cleanly too.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import yaml

from attitude_common import interfaces as itf
from attitude_common.cli import Exit, add_renamed, conventions, node_failure_code, optional_values
from attitude_common.domains import DomainBusyError
from attitude_common.ports import free_port
from attitude_common.process import stop_process
from attitude_common.shutdown import stop_signals
from attitude_log.display_feed import DEFAULT_VIEW_RATE_HZ, MAX_RATE_HZ
from launch_scripts import remote as rmt
from launch_scripts.scenario import Scenario, ScenarioError, load

# node name -> module run with `python -m`
NODE_MODULES = {
    "recorder": "attitude_log.recorder_node",
    "reference": "attitude_ctrl.reference_node",
    "controller": "attitude_ctrl.controller_node",
    "plant": "sim_plant.plant_node",
    "hil_bridge": "attitude_hil.bridge",
    "hw_emulator": "attitude_hil.emulator",  # not a ROS node: plain argparse CLI
}
START_ORDER = ("recorder", "reference", "controller", "plant")
STOP_ORDER = ("plant", "controller", "reference", "recorder")
# plant_kind hil: the emulator (if asked) and the bridge take the plant's place
HIL_START_ORDER = ("recorder", "reference", "controller", "hw_emulator", "hil_bridge")
HIL_STOP_ORDER = ("hil_bridge", "hw_emulator", "controller", "reference", "recorder")


# The live view (--view, --foxglove): processes beside the stack, on no critical path. Started
# by module name: attitude_view is a layer above the launcher, never imported here.
VIEW_MODULES = {"viewer": "attitude_view.viewer_node", "foxglove": "attitude_view.foxglove_server"}
VIEW_STOP_TIMEOUT_S = 5.0   # a viewer that has not stopped by then is killed [s]


@dataclass(frozen=True)
class ViewOptions:
    """The live view of a run: ``view`` web | native | None, ``foxglove_port`` or None; both
    servers bind ``host`` (127.0.0.1: this machine only)."""

    view: str | None = None
    host: str = "127.0.0.1"
    grpc_port: int = 9876      # Rerun gRPC server [-]
    web_port: int = 9090       # Rerun web viewer page [-]
    foxglove_port: int | None = None
    memory_limit_mb: int = 256  # gRPC history kept for late viewers [MB]
    #: where the viewer reads: recorder (its display feed) | stack (the topics); None: the
    #: feed when the scenario records, else the topics
    source: str | None = None
    rate_hz: float = DEFAULT_VIEW_RATE_HZ   # most view updates per topic per wall second [Hz]

    def check_ports(self) -> None:
        """LaunchError naming the flag of a port that cannot be bound, before anything
        starts (the servers themselves only log such an error)."""
        import socket

        if self.view is not None and not 0.0 < self.rate_hz <= MAX_RATE_HZ:
            raise LaunchError(f"--view-rate-hz: {self.rate_hz:g} Hz is not in "
                              f"(0, {MAX_RATE_HZ:g}] Hz", code=Exit.USAGE)
        if self.view is not None and self.memory_limit_mb < 1:
            raise LaunchError(f"--view-memory-mb: {self.memory_limit_mb} MB is below 1 MB",
                              code=Exit.USAGE)
        ports = []
        if self.view is not None:
            ports.append(("--view-grpc-port", self.grpc_port))
        if self.view == "web":
            ports.append(("--view-web-port", self.web_port))
        if self.foxglove_port is not None:
            ports.append(("--foxglove", self.foxglove_port))
        for flag, port in ports:
            if not 1 <= port <= 65535:
                raise LaunchError(f"{flag}: port {port} is not in 1..65535", code=Exit.USAGE)
            host = "127.0.0.1" if flag == "--view-grpc-port" and self.view == "native" \
                else self.host
            with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                try:
                    s.bind((host, port))
                except OSError as exc:
                    raise LaunchError(f"{flag}: port {port} on {host} is in use or cannot "
                                      f"be bound ({exc.strerror}); pick another port",
                                      code=Exit.PORT_IN_USE) from None

    def params(self, sc: Scenario) -> dict[str, dict[str, Any]]:
        """node -> parameters of the live view's processes."""
        out: dict[str, dict[str, Any]] = {}
        if self.view is not None:
            p: dict[str, Any] = {"mode": self.view, "host": self.host,
                                 "grpc_port": self.grpc_port, "web_port": self.web_port,
                                 "memory_limit_mb": self.memory_limit_mb,
                                 "display_rate_hz": float(self.rate_hz)}
            # the recorder's display feed when it runs: no extra reader on the loop's topics
            if self.source == "recorder" and not sc.record:
                raise LaunchError("--view-source recorder: this scenario does not record "
                                  "(record: false), so no recorder offers the display feed",
                                  code=Exit.USAGE)
            p["source"] = self.source or ("recorder" if sc.record else "stack")
            if sc.plant_kind != "hil":   # a simulated plant: theta_hat's true values
                p["J_B"] = [float(x) for x in sc.nodes["plant"]["J_B"]]
            out["viewer"] = p
        if self.foxglove_port is not None:
            out["foxglove"] = {"host": self.host, "port": self.foxglove_port}
        return out

    def urls(self) -> list[str]:
        """Where to look, one line each."""
        from urllib.parse import quote

        shown = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        out = []
        if self.view == "web":
            grpc = quote(f"rerun+http://{shown}:{self.grpc_port}/proxy", safe="")
            out.append(f"live view: http://{shown}:{self.web_port}/?url={grpc}")
        elif self.view == "native":
            out.append("live view: the native Rerun viewer (see logs/viewer.log)")
        if self.foxglove_port is not None:
            out.append(f"foxglove: ws://{shown}:{self.foxglove_port} (Foxglove: Open "
                       "connection, Foxglove WebSocket)")
        return out


class LaunchError(RuntimeError):
    """A node failed or the stack could not be brought up; the message names the node.
    ``code``: the launcher's exit code (docs/cli.md; a failed node's own code when the table
    names its cause, ``cli.node_failure_code``)."""

    def __init__(self, message: str, code: int = Exit.FAILED) -> None:
        super().__init__(message)
        self.code = int(code)


@dataclass
class RunResult:
    run_dir: Path
    exit_codes: dict[str, int]
    wall_s: float
    samples: int
    n_rejected: int = 0  #: the controller's rejected attitude samples (last status)
    #: the HIL link's counters (last /hil/link_health report, ``link_counts``); None: sim
    link: dict[str, int] | None = None
    #: exit codes of the live view's processes (never the run's outcome)
    view_codes: dict[str, int] = field(default_factory=dict)
    interrupted: bool = False   #: stopped by a signal (Ctrl-C) before the run was done
    #: the live view, still serving after the run (``run(hold_view=True)``); None: stopped
    held_view: Stack | None = None


def plant_name(sc: Scenario) -> str:
    """The node (and process) in the plant's place: ``plant`` or ``hil_bridge``."""
    return "hil_bridge" if sc.plant_kind == "hil" else "plant"


def expected_graph(sc: Scenario) -> dict[str, tuple[set[str], set[str]]]:
    """topic -> (publisher node names, subscriber node names) once the stack is up."""
    rec = {"recorder"} if sc.record else set()
    plant = plant_name(sc)
    g = {
        itf.ATTITUDE.name: ({plant}, {"controller"} | rec),
        itf.REFERENCE.name: ({"reference"}, {"controller"} | rec),
        itf.TORQUE.name: ({"controller"}, {plant} | rec),
        itf.CONTROLLER_STATE.name: ({"controller"}, rec),
        itf.CONTROLLER_STATUS.name: ({"controller"}, rec),
    }
    if sc.plant_kind == "hil":
        g[itf.LINK_HEALTH.name] = ({"hil_bridge"}, rec)
    elif sc.nodes["plant"]["publish_truth"]:
        g[itf.PLANT_TRUTH.name] = ({"plant"}, rec)
    if sc.mode == "lockstep":
        g[itf.CLOCK.name] = ({plant}, {"reference"} | rec)
        if sc.record and sc.plant_kind != "hil":  # the plant's flow control
            g[itf.RECORDER_STATUS.name] = ({"recorder"}, {"plant"})
    return g


#: the launcher's own node: a second one on the domain is another run's
LAUNCHER_NODE = "launcher"


def run_nodes(sc: Scenario) -> frozenset[str]:
    """The ROS node names of one run: its stack's nodes and the launcher."""
    names = {LAUNCHER_NODE}
    for pubs, subs in expected_graph(sc).values():
        names |= pubs | subs
    return frozenset(names)


def other_stack(node_names: list[str], mine: frozenset[str]) -> list[str]:
    """The run's node names that the graph shows more than once: another stack (or a
    stray copy of one of its nodes) on the same domain. Sorted; empty when none."""
    return sorted(n for n in mine if node_names.count(n) > 1)


def own_writers(publishers: dict[str, list[tuple[str, bytes]]], mine: frozenset[str]
                ) -> list[tuple[str, str, bytes]]:
    """The run's writers, (topic, node, GID), from ``publishers`` (topic -> (node name,
    writer GID) of each publisher the graph shows): those of the run's nodes."""
    return [(topic, node, gid) for topic, pubs in publishers.items()
            for node, gid in pubs if node in mine]


def _nest(flat: dict[str, Any]) -> dict[str, Any]:
    """{"slew.axis": v} -> {"slew": {"axis": v}}, as ROS parameter files nest names."""
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def prepare_hil(sc: Scenario, out: Path) -> None:
    """Resolve run-time HIL settings: free ports, a per-run key, the emulator's pty path."""
    hil = sc.hil
    bridge = hil["bridge"]
    if hil["start_emulator"]:
        for key in ("udp_bind_port", "device_port"):
            if bridge[key] == 0:
                bridge[key] = free_port(kind="udp")
        if not bridge["key_file"]:
            from attitude_hil.protocol import write_key

            write_key(out / "hil.key")  # fresh per run, mode 600; never reused
            bridge["key_file"] = str((out / "hil.key").resolve())
        if bridge["transport"] == "serial":
            bridge["serial_device"] = str((out / "hil_pty").resolve())
    plant = sc.nodes["plant"]
    bridge.update(time_mode=sc.mode, duration_s=float(sc.duration_s),
                  rate_hz=float(sc.rate_hz), start_mode="signal",
                  clock_period_s=float(plant["clock_period_s"]),
                  lockstep_timeout_s=float(plant["lockstep_timeout_s"]),
                  min_attitude_subscribers=2 if sc.record else 1,
                  latency_log=str((out / "hil_bridge_latency.json").resolve()))


def emulator_args(sc: Scenario, run_dir: Path) -> list[str]:
    """hw_emulator's command-line arguments for this run."""
    b, f = sc.hil["bridge"], sc.hil["emulator"]
    plant = sc.nodes["plant"]
    from attitude_hil.emulator import PLANT_KEYS

    (run_dir / "params" / "hw_emulator_plant.yaml").write_text(
        yaml.safe_dump({k: plant[k] for k in PLANT_KEYS}, sort_keys=False), encoding="utf-8")
    args = ["--key-file", b["key_file"], "--rate-hz", str(sc.rate_hz),
            "--plant-yaml", str(run_dir / "params" / "hw_emulator_plant.yaml"),
            "--torque-timeout-s", str(plant["torque_timeout_s"]),
            "--stats-json", str(run_dir / "hw_emulator_stats.json")]
    if sc.mode == "lockstep":
        args.append("--lockstep")
    if b["transport"] == "udp":
        args += ["--transport", "udp", "--bind", f"{b['device_host']}:{b['device_port']}",
                 "--peer", f"{b['udp_bind_host']}:{b['udp_bind_port']}"]
    else:
        args += ["--transport", "pty", "--pty-link", b["serial_device"]]
    for key, value in f.items():
        if key == "rtt_log":
            if value == "on":
                args += ["--rtt-log", str(run_dir / "hw_emulator_rtt.json")]
            continue
        args += ["--" + key.replace("_", "-"), str(value)]
    return args


def output_folder(out: Path | None, parent: str, name: str, error: type[Exception],
                  hint: str = "") -> Path:
    """Where a run (or campaign) writes: ``out``, by default ``<parent>/<UTC time>-<name>``;
    not created here.

    Parameters
    ----------
    out : Path or None
        The folder asked for (``--out``); it must be new or empty.
    parent, name : str
        The default's parent folder and the run's name.
    error : type of Exception
        Raised, naming ``--out`` (and ``hint``), when ``out`` exists and is not empty.

    Returns
    -------
    Path
        The folder.
    """
    if out is None:
        stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
        out = Path(parent) / f"{stamp}-{name}"
    if out.exists() and any(out.iterdir()):
        raise error(f"--out: {out} exists and is not empty{hint}")
    return out


def write_run_folder(sc: Scenario, out: Path | None) -> Path:
    """Create the run folder with config.yaml and one ROS parameter file per node."""
    out = output_folder(out, "runs", sc.name, LaunchError)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    (out / "params").mkdir(exist_ok=True)
    if sc.plant_kind == "hil":
        prepare_hil(sc, out)
        (out / "params" / "hil_bridge.yaml").write_text(
            yaml.safe_dump({"hil_bridge": {"ros__parameters": dict(sc.hil["bridge"])}},
                           sort_keys=False), encoding="utf-8")
    (out / "config.yaml").write_text(yaml.safe_dump(sc.as_dict(), sort_keys=False),
                                     encoding="utf-8")
    for node, node_params in sc.nodes.items():
        params = dict(node_params)
        if node == "recorder":
            params["output_dir"] = str((out / "bag").resolve())
            params["writers"] = "run"   # the run's own writers only (/stack/run_writers)
        if node == "plant":
            params["start_mode"] = "signal"
            params["min_attitude_subscribers"] = 2 if sc.record else 1
            params["record_flow_control"] = sc.record and sc.mode == "lockstep"
        if node == "controller":
            # answer nothing before the plant (and the recorder) matched the torque publisher:
            # a recorder that matched late missed the first 614 torques once, under load
            params["min_torque_subscribers"] = 2 if sc.record else 1
        if node == "reference" and sc.mode == "realtime":
            params["wait_for_start"] = True
        params["use_sim_time"] = sc.mode == "lockstep" and node != "plant"
        (out / "params" / f"{node}.yaml").write_text(
            yaml.safe_dump({node: {"ros__parameters": _nest(params)}}, sort_keys=False),
            encoding="utf-8")
    return out


class Stack:
    """The node processes of one run."""

    def __init__(self, sc: Scenario, run_dir: Path, env: dict[str, str]):
        self.sc = sc
        self.run_dir = run_dir
        self.env = env
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, TextIO] = {}
        self.view_procs: dict[str, subprocess.Popen] = {}   # not in procs: never fail the run

    def nodes(self) -> list[str]:
        if self.sc.plant_kind == "hil":
            return [n for n in HIL_START_ORDER
                    if (n != "recorder" or self.sc.record)
                    and (n != "hw_emulator" or self.sc.hil["start_emulator"])]
        return [n for n in START_ORDER if n != "recorder" or self.sc.record]

    def start(self, node: str) -> None:
        log = open(self.run_dir / "logs" / f"{node}.log", "w", encoding="utf-8")  # noqa: SIM115
        self.logs[node] = log
        if node == "hw_emulator":
            cmd = [sys.executable, "-m", NODE_MODULES[node],
                   *emulator_args(self.sc, self.run_dir)]
        else:
            cmd = [sys.executable, "-m", NODE_MODULES[node], "--ros-args",
                   "--params-file", str(self.run_dir / "params" / f"{node}.yaml")]
        # own session: a Ctrl-C at the terminal reaches the launcher only, which then stops
        # the nodes in order
        self.procs[node] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                            env=self.env, start_new_session=True)

    def start_view(self, node: str, params: dict[str, Any]) -> None:
        """One process of the live view, with its own params file and log."""
        path = self.run_dir / "params" / f"{node}.yaml"
        path.write_text(yaml.safe_dump({node: {"ros__parameters": params}}, sort_keys=False),
                        encoding="utf-8")
        log = open(self.run_dir / "logs" / f"{node}.log", "w", encoding="utf-8")  # noqa: SIM115
        self.logs[node] = log
        self.view_procs[node] = subprocess.Popen(
            [sys.executable, "-m", VIEW_MODULES[node], "--ros-args", "--params-file", str(path)],
            stdout=log, stderr=subprocess.STDOUT, env=self.env, start_new_session=True)

    def stop_view(self) -> dict[str, int]:
        """Stop the live view's processes (SIGINT; SIGKILL after VIEW_STOP_TIMEOUT_S)."""
        for p in self.view_procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in self.view_procs.values():
            try:
                p.wait(timeout=VIEW_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        return {n: p.returncode for n, p in self.view_procs.items()}

    def view_running(self) -> bool:
        """Whether any process of the live view still runs."""
        return any(p.poll() is None for p in self.view_procs.values())

    def failed(self) -> str | None:
        """The first node that exited non-zero, or a non-plant node that exited at all."""
        for node, p in self.procs.items():
            rc = p.poll()
            if rc is not None and (rc != 0 or node != plant_name(self.sc)):
                return node
        return None

    def check_alive(self, phase: str) -> None:
        """LaunchError naming the first node that failed (``failed``) ``phase`` ("while
        running"), with the tail of its log and its own exit code where the exit-code table
        names its cause (``cli.node_failure_code``)."""
        if (bad := self.failed()) is not None:
            code = self.procs[bad].returncode
            raise LaunchError(f"{bad} exited with code {code} {phase}; last lines of its "
                              f"log:\n{self.tail(bad)}", node_failure_code(code))

    def tail(self, node: str, lines: int = 20) -> str:
        log = self.logs[node]
        if not log.closed:
            log.flush()
        text = (self.run_dir / "logs" / f"{node}.log").read_text(encoding="utf-8", errors="replace")
        return "\n".join("    " + ln for ln in text.splitlines()[-lines:])

    def stop(self, timeout_s: float = 15.0) -> dict[str, int]:
        """SIGINT each running node in STOP_ORDER, waiting for each; SIGKILL if stuck
        (the live view's processes are stopped before, by ``stop_view``)."""
        for node in HIL_STOP_ORDER if self.sc.plant_kind == "hil" else STOP_ORDER:
            p = self.procs.get(node)
            if p is not None:
                stop_process(p, timeout_s)
        for log in self.logs.values():
            log.close()
        return {n: p.returncode for n, p in self.procs.items()}


class GraphWatch:
    """A small rclpy node of the launcher's own: graph checks, start signal, progress.

    ``link_health``: also keep the last /hil/link_health report (HIL runs: the link's own
    rejections, for the progress line and the final summary)."""

    def __init__(self, link_health: bool = False, recorder: bool = False,
                 trigger: bool = False) -> None:
        import rclpy
        from rclpy.node import Node
        from std_msgs.msg import Header

        from attitude_common.ros_util import qos_profile
        from msg_defs.msg import ControllerState

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.SignalHandlerOptions.NO)
        self.node = Node("launcher", context=self.context)
        self.start_pub = self.node.create_publisher(Header, itf.START.name, qos_profile(itf.START))
        # Progress only needs a recent state: the low-rate /controller/status copy (a
        # subscriber of the full-rate state took 10-20 % of a core at 1400 samples/s),
        # best effort, depth 1. It and the link's health are taken with their writer's GID
        # (rclpy_internals.GidTaker, on a node the executor does not spin) and read only
        # from the run's own controller and bridge (``adopt``): another stack or a stray
        # node on the domain never shows in the progress line or the summary.
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self._own_node = Node("launcher_own", context=self.context)
        self.status = OwnTopic(self._own_node, ControllerState, itf.CONTROLLER_STATUS.name,
                               "controller",
                               QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.link: OwnTopic | None = None
        if link_health:  # a few reports per second: reliable, so the last one arrives
            from msg_defs.msg import LinkHealth

            self.link = OwnTopic(self._own_node, LinkHealth, itf.LINK_HEALTH.name,
                                 "hil_bridge", QoSProfile(depth=10))
        self.run_writers_pub: Any = None
        if recorder:
            from msg_defs.msg import RunWriters

            self.run_writers_pub = self.node.create_publisher(
                RunWriters, itf.RUN_WRITERS.name, qos_profile(itf.RUN_WRITERS))
        self.triggered = False   # a /stack/trigger came (``trigger``; --start-trigger)
        if trigger:
            self.node.create_subscription(Header, itf.TRIGGER.name, self._on_trigger,
                                          qos_profile(itf.TRIGGER))
        self.recorder_status: list[Any] = []   # /recorder/status messages, in order
        if recorder:
            from msg_defs.msg import RecorderStatus

            self.node.create_subscription(RecorderStatus, itf.RECORDER_STATUS.name,
                                          self.recorder_status.append,
                                          qos_profile(itf.RECORDER_STATUS))
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.Header = Header

    @property
    def last_state(self) -> Any:
        """The run's controller's newest /controller/status (None before the first)."""
        return self.status.last

    @property
    def last_link(self) -> Any:
        """The run's bridge's newest /hil/link_health (None: none yet, or not HIL)."""
        return None if self.link is None else self.link.last

    def _on_trigger(self, _msg: Any) -> None:
        self.triggered = True

    def node_names(self) -> list[str]:
        """Every node name on the graph, once per node (the same name twice: two nodes)."""
        return [name for name, _ns in self.node.get_node_names_and_namespaces()]

    def publishers(self, topics: list[str]) -> dict[str, list[tuple[str, bytes]]]:
        """topic -> (node name, writer GID) of each of its publishers on the graph."""
        return {t: [(i.node_name, bytes(i.endpoint_gid))
                    for i in self.node.get_publishers_info_by_topic(t)] for t in topics}

    def adopt(self, run_id: str, writers: list[tuple[str, str, bytes]]) -> None:
        """The run's own writers are known (``own_writers``): read the status and the link
        only from them, and tell the recorder (``/stack/run_writers``)."""
        for own in (self.status, self.link):
            if own is not None:
                own.adopt(writers)
        if self.run_writers_pub is not None:
            from msg_defs.msg import RunWriters

            msg = RunWriters(run_id=run_id, topics=[w[0] for w in writers],
                             nodes=[w[1] for w in writers],
                             gids=[b for w in writers for b in w[2]])
            msg.header.stamp = self.node.get_clock().now().to_msg()
            self.run_writers_pub.publish(msg)

    def missing(self, graph: dict[str, tuple[set[str], set[str]]]) -> list[str]:
        out = []
        for topic, (pubs, subs) in graph.items():
            have_p = {i.node_name for i in self.node.get_publishers_info_by_topic(topic)}
            have_s = {i.node_name for i in self.node.get_subscriptions_info_by_topic(topic)}
            out += [f"{topic}: publisher {n}" for n in sorted(pubs - have_p)]
            out += [f"{topic}: subscriber {n}" for n in sorted(subs - have_s)]
        return out

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            self.executor.spin_once(timeout_sec=0.0)
            for own in (self.status, self.link):
                if own is not None:
                    own.take()
            time.sleep(min(left, 0.05))

    def wait_recorder_caught_up(self, stamp_ns: int | None, timeout_s: float = 15.0) -> bool:
        """After the plant ended, before the other nodes are stopped (a node that exits takes
        its unacknowledged messages with it): wait until the recorder's durable watermark
        reaches ``stamp_ns`` [ns] or, with None (the last stamp is not known: realtime, an
        interrupted run), until it stood still over two /recorder/status reports in a row
        (it reports after each flush and at least every second; the plant's outputs have
        stopped, so the watermark stops at the last sample once that is on disk, whatever
        the reference node still publishes). False after ``timeout_s`` [s]."""
        from attitude_common.ros_util import stamp_to_ns

        seen = len(self.recorder_status)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            st = self.recorder_status
            if stamp_ns is not None and st and stamp_to_ns(st[-1].durable_stamp) >= stamp_ns:
                return True
            if stamp_ns is None and len(st) >= seen + 2 and \
                    st[-1].durable_stamp == st[-2].durable_stamp:
                return True
            self.spin(0.02)
        return False

    def send_start(self, epoch_ns: int) -> None:
        msg = self.Header(frame_id="start")
        msg.stamp.sec, msg.stamp.nanosec = divmod(epoch_ns, 1_000_000_000)
        self.start_pub.publish(msg)

    def close(self) -> None:
        for own in (self.status, self.link):
            if own is not None:
                own.close()
        self._own_node.destroy_node()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


class OwnTopic:
    """One topic the launcher reads from the run's own writer alone (by writer GID).

    ``node_name``: the run's node that publishes it; until ``adopt`` names its writer,
    nothing is taken as the run's. ``last``: the newest message of that writer;
    ``n_foreign``: messages of other writers seen since then, ignored."""

    def __init__(self, node: Any, msg_type: Any, topic: str, node_name: str, qos: Any) -> None:
        from attitude_common.rclpy_internals import GidTaker

        self.msg_type, self.topic, self.node_name = msg_type, topic, node_name
        self.sub = node.create_subscription(msg_type, topic, lambda _m: None, qos, raw=True)
        self.taker = GidTaker(self.sub)
        self.gids: frozenset[bytes] = frozenset()
        self.last: Any = None
        self.n_foreign = 0

    def adopt(self, writers: list[tuple[str, str, bytes]]) -> None:
        self.gids = frozenset(g for topic, node, g in writers
                              if topic == self.topic and node == self.node_name)

    def take(self) -> None:
        from rclpy.serialization import deserialize_message

        while (taken := self.taker.take()) is not None:
            if taken[1]["publisher_gid"] in self.gids:
                self.last = deserialize_message(taken[0], self.msg_type)
            elif self.gids:
                self.n_foreign += 1

    def close(self) -> None:
        self.taker.close()


class Progress:
    """Sim time, wall time and |e| on one refreshed line (TTY) or a line every 10 s."""

    def __init__(self, sc: Scenario, stream: TextIO = sys.stderr):
        self.sc = sc
        self.stream = stream
        self.tty = stream.isatty()
        self.t0 = time.monotonic()
        self.next_line = 0.0

    def show(self, state: Any, final: bool = False, link: Any = None) -> None:
        """One progress line from the last ControllerState ``state`` (and, HIL, the last
        LinkHealth ``link``: its rejected frames are shown beside the controller's)."""
        now = time.monotonic() - self.t0
        if not final and not self.tty and now < self.next_line:
            return
        self.next_line = now + 10.0
        if state is None:
            text = f"wall {now:6.1f} s  waiting for the first sample"
        else:
            t = state.header.stamp.sec + state.header.stamp.nanosec * 1e-9
            e = (state.e.x ** 2 + state.e.y ** 2 + state.e.z ** 2) ** 0.5
            shown_t = t if self.sc.mode == "lockstep" else now
            text = (f"sim {shown_t:7.2f} / {self.sc.duration_s:g} s  wall {now:6.1f} s  "
                    f"|e| {e:9.3e}  rejected {state.n_rejected_attitude}")
            if link is not None:
                text += f" + link {link_counts(link)['rejected']}"
        if self.tty:
            self.stream.write("\r" + text + ("\n" if final else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


def link_counts(msg: Any) -> dict[str, int]:
    """The counters of one LinkHealth report and ``rejected``, the frames the bridge dropped
    (bad tag, replayed sequence number, bad CRC, malformed; ``report.LINK_REJECTIONS``)."""
    from attitude_log.report import LINK_COUNTERS, LINK_REJECTIONS

    out = {name: int(getattr(msg, name)) for name in LINK_COUNTERS}
    out["rejected"] = sum(out[name] for name in LINK_REJECTIONS)
    return out


def rejection_summary(n_rejected: int, link: dict[str, int] | None, hil: bool = False) -> str:
    """The final summary's line of rejected inputs: the controller's attitude samples and,
    for a HIL run (``link`` from ``link_counts``), the link's dropped frames by cause."""
    text = f"rejected: controller {n_rejected} attitude samples"
    if link is None and hil:
        text += "; link: no /hil/link_health report received"
    elif link is not None:
        text += (f"; link {link['rejected']} frames (auth {link['auth_failures']}, replay "
                 f"{link['replays']}, crc {link['crc_failures']}, malformed "
                 f"{link['malformed']}; {link['gaps']} sequence gaps)")
    return text


FASTDDS_PROFILES = Path(__file__).resolve().with_name("fastdds_profiles.xml")


def child_env() -> dict[str, str]:
    """The environment of the node processes: discovery on this host unless set, and the
    stack's Fast DDS profile (a 0.1 s heartbeat; see fastdds_profiles.xml) unless the
    environment names a profiles file of its own."""
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILES))
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


def run(sc: Scenario, out: Path | None = None, match_timeout_s: float = 60.0,
        quiet: bool = False, view: ViewOptions | None = None,
        hosts: rmt.RunHooks | None = None, start_trigger: bool = False,
        hold_view: bool = False) -> RunResult:
    """Run one scenario end to end; raise LaunchError naming a node that failed.

    ``view``: the live view's processes, started first and stopped first; their ports are
    checked before anything starts, and how they end never changes the run's outcome.
    ``hosts``: discovery settings and nodes on other hosts (launch_scripts.remote); None:
    every node here, discovery from the scenario or the environment.
    ``start_trigger``: once the stack is up, hold the start until a message on
    ``/stack/trigger`` (``TRIGGER``; one sent before counts too); the plant's
    ``start_timeout_s`` (60 s by default) bounds the wait.
    ``hold_view``: a run that ended well leaves the live view's processes serving (they
    hold the whole run's history); ``RunResult.held_view.stop_view()`` stops them."""
    view = view or ViewOptions()
    view.check_ports()
    hosts = hosts or rmt.RunHooks(sc)
    try:  # the run's DDS domain first: a run that cannot have it leaves no folder behind
        domain = hosts.lease_domain()
    except DomainBusyError as exc:
        raise LaunchError(str(exc), Exit.DOMAIN_IN_USE) from None
    try:
        run_dir = write_run_folder(sc, out)
    except BaseException:
        hosts.release_domain()
        raise
    hosts.bind(run_dir)
    if not quiet:
        print(f"attitude-stack: {hosts.domain_line()}", file=sys.stderr, flush=True)
    stack = Stack(sc, run_dir, hosts.env(child_env()))
    watch = GraphWatch(link_health=sc.plant_kind == "hil", recorder=sc.record,
                       trigger=start_trigger)
    progress = Progress(sc)
    t0 = time.monotonic()
    error: str | None = None
    error_code = int(Exit.FAILED)
    held = False
    codes: dict[str, int] = {}
    view_codes: dict[str, int] = {}
    with stop_signals() as stop:
        try:
            for node, params in view.params(sc).items():
                stack.start_view(node, params)
            for line in view.urls():   # results: on stdout (docs/cli.md)
                print(line, flush=True)
            hosts.attach(watch.node)
            for node in stack.nodes():
                if not hosts.is_remote(node):
                    stack.start(node)
            graph = expected_graph(sc)
            mine = run_nodes(sc)
            match_timeout_s = hosts.match_timeout(match_timeout_s)
            deadline = time.monotonic() + match_timeout_s
            while (missing := watch.missing(graph)) and not stop.is_set():
                _refuse_other_stack(watch, mine, domain)
                hosts.observe(watch.node)
                stack.check_alive("during start-up")
                if time.monotonic() > deadline:
                    raise LaunchError(hosts.timeout_message(watch.node, match_timeout_s, missing)
                                      or f"the stack did not come up within "
                                      f"{match_timeout_s:g} s; still missing: "
                                      f"{', '.join(missing)}")
                watch.spin(0.1)
            watch.spin(0.5)  # discovery seen in the graph; let endpoint matching settle
            _refuse_other_stack(watch, mine, domain)
            # the run's own writers, as the graph shows them now that every node is matched
            topics = sorted({t.name for t in itf.RECORDED_TOPICS} | set(graph))
            watch.adopt(run_dir.name, own_writers(watch.publishers(topics), mine))
            if start_trigger and not watch.triggered:
                print(f"attitude-stack: the stack is up; waiting for {itf.TRIGGER.name} "
                      "(--start-trigger)", file=sys.stderr, flush=True)
            while start_trigger and not watch.triggered and not stop.is_set():
                stack.check_alive(f"while waiting for {itf.TRIGGER.name}")
                watch.spin(0.05)
            hosts.observe(watch.node)
            epoch_ns = 0 if sc.mode == "lockstep" else watch.node.get_clock().now().nanoseconds
            watch.send_start(epoch_ns)
            hosts.started()
            progress.t0 = time.monotonic()
            if not quiet:
                print(f"attitude-stack: {sc.name} ({sc.mode}, {sc.rate_hz:g} Hz, "
                      f"{sc.duration_s:g} s) -> {run_dir}", file=sys.stderr)
            plant = stack.procs[plant_name(sc)]
            while plant.poll() is None and not stop.is_set():
                stack.check_alive("while running")
                watch.spin(0.1)
                hosts.observe(watch.node)
                # a copy of one of the run's nodes can answer its samples as well: stop
                _refuse_other_stack(watch, mine, domain, "appeared during the run: ")
                if not quiet:
                    progress.show(watch.last_state, link=watch.last_link)
            if sc.record:  # the last answers reach the recorder's disk
                final = (round(sc.duration_s * 1e9) - round(1e9 / sc.rate_hz)
                         if sc.mode == "lockstep" and plant.returncode == 0 else None)
                if not watch.wait_recorder_caught_up(final) and not quiet:
                    print("attitude-stack: the recorder did not catch up within 15 s; "
                          "stopping anyway (see its log)", file=sys.stderr)
            if not quiet:
                progress.show(watch.last_state, final=True, link=watch.last_link)
            if plant.returncode not in (None, 0):
                raise LaunchError(f"{plant_name(sc)} exited with code {plant.returncode}; last "
                                  f"lines of its log:\n{stack.tail(plant_name(sc))}",
                                  node_failure_code(plant.returncode))
        except LaunchError as exc:
            error, error_code = str(exc), exc.code
        finally:
            hosts.ended(error)
            # the live view outlives the nodes only to be held (hold_view), never on a
            # failure or a stop
            held = hold_view and error is None and not stop.is_set() and stack.view_running()
            if not held:
                view_codes = stack.stop_view()
            codes = stack.stop()
            hosts.finish(watch.spin, list(stack.procs))
            watch.close()
    bad_codes = {n: c for n, c in codes.items() if c not in (0, None)}
    if error is None and bad_codes:
        node = next(iter(bad_codes))
        error = (f"{node} exited with code {bad_codes[node]} at shutdown; last lines of its "
                 f"log:\n{stack.tail(node)}")
        error_code = node_failure_code(bad_codes[node])
    if error is not None:
        if held:
            stack.stop_view()
        raise LaunchError(error, error_code)
    if stop.is_set():
        print(f"attitude-stack: interrupted; stopped cleanly, log in {run_dir}", file=sys.stderr)
    # as of the last status (status_period_s of stamp time apart)
    samples = int(watch.last_state.n_steps) if watch.last_state is not None else 0
    n_rejected = int(watch.last_state.n_rejected_attitude) if watch.last_state is not None \
        else 0
    link = link_counts(watch.last_link) if watch.last_link is not None else None
    return RunResult(run_dir, codes, time.monotonic() - t0, samples, n_rejected, link,
                     view_codes, interrupted=stop.is_set(), held_view=stack if held else None)


def _refuse_other_stack(watch: GraphWatch, mine: frozenset[str], domain: int,
                        when: str = "") -> None:
    """LaunchError when the graph shows one of the run's node names twice: another stack
    (or a copy of one of its nodes) on this domain, from another host or started by hand.
    Checked until the start and every turn of the run (discovery of a node that was there
    before can take longer than a short run's start-up); ``when`` prefixes the reason."""
    if dups := other_stack(watch.node_names(), mine):
        raise LaunchError(
            f"another stack is on ROS_DOMAIN_ID {domain}: {when}the graph shows "
            f"{', '.join(repr(n) for n in dups)} more than once, so the two runs would take "
            f"each other's messages. Stop the other one, or give this run another "
            f"--domain-id (or none: a run then takes a free domain of its own)",
            Exit.DOMAIN_IN_USE)


def _is_port(word: str) -> bool:
    return word.isdigit()


#: optional-value flags: they take the next word only when it is one of their values
OPTIONAL_VALUES = {"--view": (lambda w: w in ("web", "native"), "web"),
                   "--foxglove": (_is_port, "8765")}


def add_run_parser(sub: Any) -> argparse.ArgumentParser:
    """The ``run`` sub-command of attitude-stack."""
    r = sub.add_parser("run", help="run a scenario with every node in its own process",
                       description="Run a scenario with every node in its own process. "
                       "Results (the live view's address, the run folder as the last "
                       "line) go to stdout, progress and diagnostics to stderr.")
    from launch_scripts.scenario import SCENARIO_DIR

    shipped = ", ".join(sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml")))
    r.add_argument("scenario", nargs="?", default="paper",
                   help=f"scenario file or shipped scenario name: {shipped} (attitude-stack "
                   "scenarios describes them)")
    rmt.add_override_arguments(r)
    r.add_argument("--out", type=Path, help="run folder (default runs/<UTC time>-<scenario>)")
    r.add_argument("--no-report", action="store_true", help="skip the report")
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.add_argument("--view", nargs="?", const="web", choices=("web", "native"),
                   help="also run the live Rerun view: web (the value when none is given; "
                   "prints the URL) or native (needs a display); default: no view; see "
                   "docs/live_view.md")
    r.add_argument("--no-hold", action="store_true",
                   help="with --view or --foxglove: exit when the run ends instead of "
                   "serving the view until Ctrl-C")
    r.add_argument("--view-host", default="127.0.0.1",
                   help="address the live view's servers bind")
    r.add_argument("--view-grpc-port", type=int, default=9876, metavar="PORT",
                   help="Rerun gRPC port of --view")
    r.add_argument("--view-web-port", type=int, default=9090, metavar="PORT",
                   help="web viewer port of --view web")
    r.add_argument("--view-memory-mb", type=int, default=256, metavar="MB",
                   help="history the --view gRPC server keeps for late viewers [MB]")
    r.add_argument("--start-trigger", action="store_true",
                   help=f"bring the stack up, then start only once a message comes on "
                   f"{itf.TRIGGER.name} (std_msgs/Header, e.g. from a test harness or a "
                   "rig's arm switch); within the plant's start_timeout_s (60 s)")
    r.add_argument("--view-source", choices=("recorder", "stack"),
                   help="where --view reads: the recorder's display feed (default when the "
                   "run records: no extra reader on the loop's topics) or the stack's topics")
    add_renamed(r, "--view-rate-hz", "--view-rate", type=float, default=DEFAULT_VIEW_RATE_HZ,
                metavar="HZ", help=f"most --view updates per topic per second [Hz], in (0, "
                f"{MAX_RATE_HZ:g}]; the cost of the view on a lockstep run: "
                "docs/live_view.md")
    r.add_argument("--foxglove", nargs="?", const=8765, type=int, metavar="PORT",
                   help="also serve the topics over the Foxglove WebSocket protocol on PORT "
                   "(8765 when none is given; default: no Foxglove server)")
    rmt.add_run_arguments(r)
    return r


def build_parser() -> argparse.ArgumentParser:
    """attitude-stack's command line (every sub-command)."""
    from launch_scripts import inspect_stack

    parser = argparse.ArgumentParser(
        prog="attitude-stack", description="attitude-stack: run a scenario with every node in "
        "its own OS process, run one node of it on another host, list the shipped scenarios, "
        "and look at a running stack (topics, messages, parameters) without ros2cli.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_run_parser(sub)
    rmt.add_node_parser(sub)
    inspect_stack.add_parsers(sub)
    return conventions(parser)


def hold(result: RunResult) -> None:
    """Serve the held live view until Ctrl-C (SIGINT) or SIGTERM, then stop it."""
    stack = result.held_view
    if stack is None:
        return
    print("attitude-stack: the run is over; the live view keeps serving it until Ctrl-C "
          "(--no-hold: exit at once)", file=sys.stderr, flush=True)
    try:
        with stop_signals() as stop:
            while not stop.wait(0.5) and stack.view_running():
                pass
    finally:
        result.view_codes = stack.stop_view()


def main(argv: list[str] | None = None) -> int:
    argv = optional_values(sys.argv[1:] if argv is None else argv, OPTIONAL_VALUES)
    args = build_parser().parse_args(argv)
    if args.command == "node":
        return rmt.node_main(args)
    if args.command != "run":
        return int(args.func(args))
    try:
        overrides = {"mode": args.mode, "duration_s": args.duration_s,
                     "rate_hz": args.rate_hz}
        sc = load(args.scenario, overrides)
        if args.no_report:
            sc.report = False
        view = ViewOptions(args.view, args.view_host, args.view_grpc_port,
                           args.view_web_port, args.foxglove, args.view_memory_mb,
                           args.view_source, args.view_rate_hz)
        result = run(sc, args.out, quiet=args.quiet, view=view,
                     hosts=rmt.run_hooks(sc, args, overrides),
                     start_trigger=args.start_trigger, hold_view=not args.no_hold)
    except ScenarioError as exc:
        print(f"attitude-stack: {exc}", file=sys.stderr)
        return Exit.USAGE
    except LaunchError as exc:
        print(f"attitude-stack: {exc}", file=sys.stderr)
        return exc.code
    if result.interrupted:
        print(result.run_dir, flush=True)
        return Exit.INTERRUPTED
    print(f"attitude-stack: run complete in {result.wall_s:.1f} s wall; "
          f"log {result.run_dir / 'bag'}", file=sys.stderr)
    hil = sc.plant_kind == "hil"
    print(f"attitude-stack: {rejection_summary(result.n_rejected, result.link, hil)} (as of "
          f"the last status{' and link report' if hil else ''})", file=sys.stderr)
    try:
        if sc.report and sc.record:
            from attitude_log.report import write_report

            report_dir = write_report(result.run_dir / "bag", result.run_dir / "report")
            print(f"attitude-stack: report {report_dir}", file=sys.stderr)
        print(result.run_dir, flush=True)    # the result: the run folder, stdout's last line
        hold(result)
    except KeyboardInterrupt:   # between run()'s and hold()'s signal handling
        if result.held_view is not None:
            result.held_view.stop_view()
        return Exit.INTERRUPTED
    for node, code in result.view_codes.items():
        if code not in (0, None):
            print(f"attitude-stack: the live view's {node} ended with code {code} (see "
                  f"{result.run_dir / 'logs' / (node + '.log')}); the run is unaffected",
                  file=sys.stderr)
    return Exit.OK


if __name__ == "__main__":
    raise SystemExit(main())
