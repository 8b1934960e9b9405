"""The launch layer's processes: the node table, their environment, the run folder, the one
place a node process is started (``spawn``), the one liveness check (``Stack.check_alive``)
and what this host is (its addresses, for the remote protocol). No rclpy here.

Every node runs as ``python -m MODULE`` in a session of its own (a Ctrl-C at the terminal
reaches the launcher only, which then stops the nodes in order), with its output in
``logs/<node>.log`` of the run folder, and ends by itself when the launcher dies (SIGTERM
from the kernel, which a node takes as a clean stop).
"""

from __future__ import annotations

import datetime as dt
import fcntl
import os
import signal
import socket
import struct
import subprocess
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import yaml

from attitude_common import interfaces as itf
from attitude_common.checkpoint import checkpoint_path
from attitude_common.cli import node_failure_code
from attitude_common.ports import free_port
from attitude_common.process import stop_process
from launch_scripts.config import Discovery, LaunchError, plant_name

if TYPE_CHECKING:
    from launch_scripts.scenario import Scenario

# -- the node table -------------------------------------------------------------------------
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


# -- the environment ------------------------------------------------------------------------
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


def node_env(d: Discovery) -> dict[str, str]:
    """The environment of a node started on its own (``attitude-stack node``, the
    inspection commands): the child environment under ``d``."""
    env = child_env()
    env.update(d.env())
    if not d.static_peers:
        env.pop("ROS_STATIC_PEERS", None)
    return env


# -- this host --------------------------------------------------------------------------------
def ipv4_addresses() -> list[str]:
    """This host's (this network namespace's) IPv4 addresses, loopback excluded."""
    out = []
    for _index, name in socket.if_nameindex():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                packed = fcntl.ioctl(s.fileno(), 0x8915,  # SIOCGIFADDR
                                     struct.pack("256s", name[:15].encode()))
            except OSError:
                continue
        addr = socket.inet_ntoa(packed[20:24])
        if not addr.startswith("127."):
            out.append(addr)
    return out


def address_towards(peer: str) -> str | None:
    """This host's address on the route to ``peer`` (what the peer must list), or None."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect((peer, 7400))  # UDP connect sends nothing; it only picks the route
            return str(s.getsockname()[0])
    except OSError:
        return None


def host_info() -> dict[str, Any]:
    """This process: host name, IPv4 addresses and pid."""
    return {"host": socket.gethostname(), "addresses": ipv4_addresses(), "pid": os.getpid()}


# -- the run folder ---------------------------------------------------------------------------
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
    plant = sc.params_for("plant")
    bridge.update(time_mode=sc.mode, duration_s=float(sc.duration_s),
                  rate_hz=float(sc.rate_hz), start_mode="signal",
                  clock_period_s=float(plant["clock_period_s"]),
                  lockstep_timeout_s=float(plant["lockstep_timeout_s"]),
                  min_attitude_subscribers=2 if sc.record else 1,
                  latency_log=str((out / "hil_bridge_latency.json").resolve()))


def emulator_args(sc: Scenario, run_dir: Path) -> list[str]:
    """hw_emulator's command-line arguments for this run."""
    b, f = sc.hil["bridge"], sc.hil["emulator"]
    plant = sc.params_for("plant")  # the emulator reads the plant section as plant_node does
    (run_dir / "params" / "hw_emulator_plant.yaml").write_text(
        yaml.safe_dump(dict(plant), sort_keys=False), encoding="utf-8")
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


def _launch_params(sc: Scenario, node: str, out: Path) -> dict[str, Any]:
    """A node's parameter file's values: the scenario's, and those the launcher sets."""
    params = sc.params_for(node)
    if node == "recorder":
        params["output_dir"] = str((out / "bag").resolve())
        params["writers"] = "run"   # the run's own writers only (/stack/run_writers)
        if itf.EVENTS.name not in params["topics"]:   # the launcher's events, with the run
            params["topics"] = [*params["topics"], itf.EVENTS.name]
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
    return params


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
    for node in sc.nodes:
        (out / "params" / f"{node}.yaml").write_text(
            yaml.safe_dump({node: {"ros__parameters": _nest(_launch_params(sc, node, out))}},
                           sort_keys=False), encoding="utf-8")
    return out


def prepare_node_folder(sc: Scenario, node: str, out: Path) -> Path:
    """The local folder of a remote node: config.yaml, params/<node>.yaml, logs/ (the
    launcher's own parameter files; the other nodes' are left out)."""
    write_run_folder(sc, out)
    for path in (out / "params").iterdir():
        if path.name != f"{node}.yaml":
            path.unlink()
    return out


# -- processes --------------------------------------------------------------------------------
def _die_with_the_launcher(parent: int) -> Callable[[], None]:
    """The child's first act (``preexec_fn``): ask the kernel for SIGTERM when the launcher
    dies (``PR_SET_PDEATHSIG``; a node takes SIGTERM as a clean stop, so a recorder closes
    its bag), and end at once if it already has (between the fork and this)."""
    def arm() -> None:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)   # PR_SET_PDEATHSIG = 1
        if os.getppid() != parent:
            os._exit(1)
    return arm


def spawn(module: str, args: Sequence[str], log_path: Path,
          env: Mapping[str, str], append: bool = False,
          held_fds: Sequence[int] = ()) -> tuple[subprocess.Popen, TextIO]:
    """Start ``python -m module *args`` with stdout and stderr into ``log_path`` (after what
    it holds with ``append``: a restart), in a session of its own (a Ctrl-C at the terminal
    reaches the launcher only, which then stops the nodes in order); the process and its
    open log. ``held_fds``: descriptors the node inherits (the run's domain locks: it then
    holds the domain while it runs, ``DomainLease.fds``)."""
    log = open(log_path, "a" if append else "w", encoding="utf-8")  # noqa: SIM115 (closed by the caller)
    # (Popen runs from the launcher's main thread, which lives as long as the launcher:
    # PDEATHSIG follows the thread that forked)
    proc = subprocess.Popen([sys.executable, "-m", module, *args], stdout=log,
                            stderr=subprocess.STDOUT, env=dict(env), start_new_session=True,
                            pass_fds=tuple(held_fds),
                            preexec_fn=_die_with_the_launcher(os.getpid()))  # noqa: PLW1509  it only calls prctl and getppid
    return proc, log


def params_file_args(path: Path) -> list[str]:
    """A ROS node's arguments to read its parameter file."""
    return ["--ros-args", "--params-file", str(path)]


def log_tail(path: Path, log: TextIO | None = None, lines: int = 20) -> str:
    """The last ``lines`` of a node's log, indented (``log``: its open file, flushed first)."""
    if log is not None and not log.closed:
        log.flush()
    text = path.read_text(encoding="utf-8", errors="replace")
    return "\n".join("    " + ln for ln in text.splitlines()[-lines:])


def exit_error(node: str, code: int | None, phase: str, tail: str) -> LaunchError:
    """The LaunchError of a node that exited with ``code`` ``phase`` ("while running"; ""
    for none): the tail of its log, and its own exit code where the exit-code table names
    its cause (``cli.node_failure_code``)."""
    when = f" {phase}" if phase else ""
    return LaunchError(f"{node} exited with code {code}{when}; last lines of its log:\n{tail}",
                       node_failure_code(code))


class Stack:
    """The node processes of one run."""

    def __init__(self, sc: Scenario, run_dir: Path, env: dict[str, str]):
        self.sc = sc
        self.run_dir = run_dir
        self.env = env
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, TextIO] = {}
        #: the run's domain locks, inherited by every node (``spawn``'s ``held_fds``)
        self.held_fds: tuple[int, ...] = ()
        #: the controller's warm standbys (docs/supervision.md), by ROS node name; not in
        #: ``procs``: a standby is no node of the run until it takes over (``promote``)
        self.standbys: dict[str, subprocess.Popen] = {}
        self.log_stems: dict[str, str] = {}   # node -> its log file's stem (a promoted one)
        self.view_procs: dict[str, subprocess.Popen] = {}   # not in procs: never fail the run

    def nodes(self) -> list[str]:
        if self.sc.plant_kind == "hil":
            return [n for n in HIL_START_ORDER
                    if (n != "recorder" or self.sc.record)
                    and (n != "hw_emulator" or self.sc.hil["start_emulator"])]
        return [n for n in START_ORDER if n != "recorder" or self.sc.record]

    def supervision_args(self, node: str) -> list[str]:
        """The node's checkpoint wiring, on its command line (``-p``), not in its params
        file: params/<node>.yaml stays the node's parameters as the scenario resolved them,
        which a user (or ``attitude-log resim``) starts another node with, never going on
        from this run's checkpoint."""
        policy = self.sc.supervision.get(node)
        if node not in ("plant", "controller", "reference") or policy is None or \
                not policy.restart or (node == "reference" and self.sc.mode != "lockstep"):
            return []
        path = checkpoint_path(self.run_dir.resolve(), node)
        return ["-p", f"checkpoint_path:={path}",
                "-p", f"await_run_writers:={'true' if self.sc.record else 'false'}"]

    def start(self, node: str) -> None:
        args = (emulator_args(self.sc, self.run_dir) if node == "hw_emulator" else
                [*params_file_args(self.run_dir / "params" / f"{node}.yaml"),
                 *self.supervision_args(node)])
        self.procs[node], self.logs[node] = spawn(
            NODE_MODULES[node], args, self.run_dir / "logs" / f"{node}.log", self.env,
            held_fds=self.held_fds)

    def start_standby(self, name: str, primary_pid: int) -> None:
        """A warm standby of the controller process ``primary_pid``, ROS node ``name``: the
        controller's parameters and ``standby_for_pid``, in params/<name>.yaml."""
        params = yaml.safe_load((self.run_dir / "params" / "controller.yaml").read_text(
            encoding="utf-8"))["controller"]["ros__parameters"]
        path = self.run_dir / "params" / f"{name}.yaml"   # keyed by its own node name
        path.write_text(yaml.safe_dump({name: {"ros__parameters": params}}, sort_keys=False),
                        encoding="utf-8")
        self.standbys[name], self.logs[name] = spawn(
            NODE_MODULES["controller"],
            [*params_file_args(path), "-r", f"__node:={name}",
             *self.supervision_args("controller"), "-p", f"standby_for_pid:={primary_pid}"],
            self.run_dir / "logs" / f"{name}.log", self.env, held_fds=self.held_fds)

    def promote(self, name: str) -> None:
        """The standby ``name`` took over: it is the run's controller from now on (its log
        stays logs/<name>.log)."""
        old = self.logs.pop("controller", None)
        if old is not None and not old.closed:
            old.close()
        self.procs["controller"] = self.standbys.pop(name)
        self.logs["controller"] = self.logs.pop(name)
        self.log_stems["controller"] = name

    def restart(self, node: str, line: str) -> None:
        """Start ``node`` again after it ended; its log goes on in the same file, after a
        line saying why (``line``)."""
        old = self.logs.pop(node, None)
        if old is not None and not old.closed:
            old.close()
        self.log_stems.pop(node, None)
        log_path = self.run_dir / "logs" / f"{node}.log"
        with open(log_path, "a", encoding="utf-8") as log:
            log.write(f"\n==== attitude-stack: {line} ====\n\n")
        args = [*params_file_args(self.run_dir / "params" / f"{node}.yaml"),
                *self.supervision_args(node)]
        self.procs[node], self.logs[node] = spawn(NODE_MODULES[node], args, log_path,
                                                  self.env, append=True,
                                                  held_fds=self.held_fds)

    def start_view(self, node: str, params: dict[str, Any]) -> None:
        """One process of the live view, with its own params file and log."""
        path = self.run_dir / "params" / f"{node}.yaml"
        path.write_text(yaml.safe_dump({node: {"ros__parameters": params}}, sort_keys=False),
                        encoding="utf-8")
        self.view_procs[node], self.logs[node] = spawn(
            VIEW_MODULES[node], params_file_args(path), self.run_dir / "logs" / f"{node}.log",
            self.env)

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
        """The liveness check: LaunchError (``exit_error``) naming the first node that
        failed (``failed``) ``phase`` ("while running")."""
        if (bad := self.failed()) is not None:
            raise self.exit_error(bad, phase)

    def exit_error(self, node: str, phase: str = "") -> LaunchError:
        """The LaunchError of ``node``, which exited ``phase`` (``processes.exit_error``)."""
        return exit_error(node, self.procs[node].returncode, phase, self.tail(node))

    def tail(self, node: str, lines: int = 20) -> str:
        stem = self.log_stems.get(node, node)
        return log_tail(self.run_dir / "logs" / f"{stem}.log", self.logs.get(node), lines)

    def stop(self, timeout_s: float = 15.0) -> dict[str, int]:
        """SIGINT each running node in STOP_ORDER, waiting for each; SIGKILL if stuck
        (the live view's processes are stopped before, by ``stop_view``)."""
        for node in HIL_STOP_ORDER if self.sc.plant_kind == "hil" else STOP_ORDER:
            if node == "controller":   # its standbys first: none takes over at the end
                for standby in self.standbys.values():
                    stop_process(standby, timeout_s)
            p = self.procs.get(node)
            if p is not None:
                stop_process(p, timeout_s)
        for log in self.logs.values():
            log.close()
        return {n: p.returncode for n, p in self.procs.items()}
