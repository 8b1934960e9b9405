"""Nodes on other hosts: the run's session, ``--remote`` and ``attitude-stack node``.

A run with ``--remote controller`` starts every node but the named ones here. The launcher
announces the run on ``/stack/session`` (its id, its state, a digest of each remote node's
resolved parameters), prints the command for the other host, and waits for the remote nodes
on the live graph. ``attitude-stack node controller SCENARIO --run-id ID`` on the other host
checks the scenario with the launcher's own check (``scenario.load``) before any process
starts, waits for that run's announcement, refuses parameters that differ from the run's
(digest), starts the one node with its log in a local folder, reports itself on
``/stack/remote_nodes`` (host, addresses, pid), and stops the node when the run says it
ended, or after a timeout when the run never starts or vanishes.

Here: what the protocol's messages say and what each side does with them (``Session`` on
the launcher's side, ``Supervisor`` on the other host's), the run's ``RunNetwork`` (the
domain, discovery and remote nodes of ``launcher.run``), ``hosts.yaml`` and the ``node``
sub-command. Elsewhere: the discovery settings and the remote-node checks
(``launch_scripts.config``), the ROS endpoints and why the messages are JSON
(``launch_scripts.graph``), the node processes and the run folder
(``launch_scripts.processes``).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import re
import shlex
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

import yaml

from attitude_common import domains
from attitude_common import interfaces as itf
from attitude_common.cli import Exit, add_renamed, conventions, node_failure_code
from attitude_common.process import stop_process
from attitude_common.shutdown import StopEvent, stop_signals
from launch_scripts import processes
from launch_scripts.config import (
    REMOTE_CAPABLE,
    Discovery,
    ScenarioError,
    add_discovery_arguments,
    add_run_folder_argument,
    check_remote_nodes,
    cli_discovery,
    discovery_from_env,
    discovery_from_run,
    params_digest,
    resolve_discovery,
)
from launch_scripts.graph import RemoteNodeEndpoint, SessionEndpoint
from launch_scripts.processes import address_towards, host_info
from launch_scripts.scenario import Scenario, load, resolve_path

EXIT_NO_RUN = Exit.START_TIMEOUT       # the run was not seen, or never started, within the timeout
EXIT_REFUSED = Exit.USAGE      # the scenario here differs from the run's, or a bad argument
EXIT_VANISHED = Exit.LAUNCHER_GONE     # the run's launcher left the graph while running
HOSTS_FILE = "hosts.yaml"
AUTO_DOMAIN_SOURCE = "domain_id: a free domain this run took (no other run here flies on it)"


class _NoAliases(yaml.SafeDumper):
    def ignore_aliases(self, data: Any) -> bool:
        return True


def _dump(doc: Any) -> str:
    return yaml.dump(doc, Dumper=_NoAliases, sort_keys=False)


def node_command(node: str, sc: Scenario, scenario_arg: str, overrides: Mapping[str, Any],
                 run_id: str, d: Discovery) -> str:
    """The exact ``attitude-stack node`` command for the other host."""
    try:
        path = resolve_path(scenario_arg)
        shown = scenario_arg if path.parent == resolve_path("paper").parent and \
            not Path(scenario_arg).is_file() else str(path.resolve())
    except ScenarioError:
        shown = scenario_arg
    cmd = ["attitude-stack", "node", node, shown, "--run-id", run_id]
    for flag, key in (("--mode", "mode"), ("--duration-s", "duration_s"),
                      ("--rate-hz", "rate_hz")):
        if overrides.get(key) is not None:
            cmd += [flag, f"{overrides[key]:g}" if isinstance(overrides[key], float)
                    else str(overrides[key])]
    cmd += ["--domain-id", str(d.domain_id), "--discovery-range", d.range]
    if d.static_peers:
        mine = [a for p in d.static_peers if (a := address_towards(p)) is not None]
        peers = ";".join(dict.fromkeys(mine)) or "THIS_HOST_ADDRESS"
        cmd += ["--static-peers", peers]
    return shlex.join(cmd)


# -- the launcher's side ------------------------------------------------------------------------
class Session:
    """The launcher's announcement of a run with remote nodes, and what they reported.

    Uses the launcher's own rclpy node (``watch.node``; spun by the launcher), through
    ``graph.SessionEndpoint``."""

    def __init__(self, node: Any, sc: Scenario, run_id: str, remote: Sequence[str],
                 d: Discovery, command: Mapping[str, str]) -> None:
        self.sc, self.run_id, self.remote, self.discovery = sc, run_id, list(remote), d
        self.command = dict(command)
        self.reports: dict[str, dict[str, Any]] = {}
        self.link = SessionEndpoint(node, self._on_report)
        self.digests = {n: params_digest(sc, n) for n in self.remote}
        #: when each remote node was first and last seen on the graph (UTC, ISO 8601)
        self.seen: dict[str, dict[str, str]] = {}
        self.announce("waiting")

    def observe(self, node_names: set[str]) -> None:
        """Note which remote nodes the graph shows now."""
        now = dt.datetime.now(dt.UTC).isoformat(timespec="milliseconds")
        for n in self.remote:
            if n in node_names:
                self.seen.setdefault(n, {"first_seen": now})["last_seen"] = now

    def external(self, node: str) -> bool:
        """A remote node that flew without ``attitude-stack node``: on the graph, never
        reported on /stack/remote_nodes (a node of the user's own, any language)."""
        return node in self.seen and node not in self.reports

    def _on_report(self, rep: dict[str, Any]) -> None:
        if rep.get("run_id") != self.run_id or rep.get("node") not in self.remote:
            return
        self.reports.setdefault(rep["node"], {}).update(rep)

    def announce(self, state: str, **extra: Any) -> None:
        """Publish the run's state: waiting, running, ended."""
        self.state = state
        body = {"run_id": self.run_id, "state": state, "params_sha256": self.digests,
                **host_info(), **extra}
        self.link.announce(body)

    def missing_message(self, seen_nodes: set[str], timeout_s: float,
                        graph_missing: Sequence[str]) -> str:
        """The launcher's timeout error: the remote nodes not on the graph, their commands
        and the discovery settings in force."""
        absent = [n for n in self.remote if n not in seen_nodes]
        refused = [f"{n} ({self.reports[n].get('error')})" for n in self.remote
                   if self.reports.get(n, {}).get("state") == "refused"]
        text = (f"remote node(s) not on the graph within {timeout_s:g} s: "
                f"{', '.join(absent) or 'none absent, but not all matched'}")
        if refused:
            text += f"; refused on their host: {', '.join(refused)}"
        for n in absent:  # a node with n's endpoints under another name: say that first
            if others := self.namesakes(n, graph_missing):
                text += (f"; the graph has {', '.join(repr(o) for o in others)} with the "
                         f"endpoints of '{n}' but another name: the stack waits for a node "
                         f"named '{n}' (rclpy Node('{n}'), or --ros-args -r __node:={n}; "
                         f"docs/controllers.md)")
        text += f". Discovery in force: {self.discovery.describe()}."
        for n in absent:
            text += f"\n  on the other host: {self.command[n]}"
        if graph_missing:
            text += f"\n  still unmatched: {', '.join(graph_missing)}"
        return text

    def namesakes(self, node: str, graph_missing: Sequence[str]) -> list[str]:
        """Nodes on the graph, by name, that publish every topic ``node`` should publish
        (from the launcher's ``graph_missing`` lines: "TOPIC: publisher NODE")."""
        topics = [line.split(":")[0] for line in graph_missing
                  if line.endswith(f": publisher {node}")]
        if not topics:
            return []
        names: set[str] | None = None
        for topic in topics:
            have = self.link.publisher_names(topic)
            names = have if names is None else names & have
        return sorted((names or set()) - {node})

    def wait_exited(self, spin: Any, timeout_s: float = 5.0) -> None:
        """After ``ended``: give the remote nodes a moment to report their exit."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and any(
                self.reports.get(n, {}).get("state") != "exited" for n in self.remote):
            spin(0.05)

    def hosts_record(self, local_nodes: Sequence[str]) -> dict[str, Any]:
        """Which node ran where: the run folder's hosts.yaml."""
        me = host_info()
        nodes: dict[str, Any] = {n: {"where": "local", "host": me["host"],
                                     "addresses": me["addresses"]} for n in local_nodes}
        for n in self.remote:
            rep = self.reports.get(n, {})
            if self.external(n):
                nodes[n] = {"where": "external", "state": "seen on the graph; not started by "
                            "attitude-stack node (the user's own node)", **self.seen[n]}
                continue
            nodes[n] = {"where": "remote", "host": rep.get("host"),
                        "addresses": rep.get("addresses"), "pid": rep.get("node_pid"),
                        "supervisor_pid": rep.get("pid"),
                        "log_dir": rep.get("out"), "state": rep.get("state", "never seen"),
                        "exit_code": rep.get("exit_code"), "command": self.command[n]}
        return {"run_id": self.run_id, "launcher": me, "discovery": self.discovery.as_dict(),
                "nodes": nodes}

    def write_hosts(self, run_dir: Path, local_nodes: Sequence[str]) -> Path:
        path = run_dir / HOSTS_FILE
        path.write_text(_dump(self.hosts_record(local_nodes)), encoding="utf-8")
        return path


def describe_external(run_dir: Path, nodes: Sequence[str]) -> None:
    """A run whose ``nodes`` flew as the user's own nodes: config.yaml loses their sections
    (the stack's parameters for them never applied) and says so under ``external_nodes``;
    their parameter files go."""
    path = run_dir / "config.yaml"
    config = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    for n in nodes:
        config.pop(n, None)
        (run_dir / "params" / f"{n}.yaml").unlink(missing_ok=True)
    config["external_nodes"] = sorted(set(config.get("external_nodes", [])) | set(nodes))
    path.write_text(_dump(config), encoding="utf-8")


def write_local_hosts(run_dir: Path, local_nodes: Sequence[str], d: Discovery) -> Path:
    """hosts.yaml of a run with every node on this host."""
    me = host_info()
    rec = {"run_id": run_dir.name, "launcher": me, "discovery": d.as_dict(),
           "nodes": {n: {"where": "local", "host": me["host"], "addresses": me["addresses"]}
                     for n in local_nodes}}
    path = run_dir / HOSTS_FILE
    path.write_text(_dump(rec), encoding="utf-8")
    return path


class RunNetwork:
    """A run's place on the network, in one place: its DDS domain (held on this host while
    the run lasts), its discovery settings (the environment its processes join with) and
    its nodes on other hosts (announced, waited for, told the run's end).

    ``remote``: nodes started on another host (``--remote``); ``scenario_arg`` and
    ``overrides``: how the scenario was named and changed here, for the printed command."""

    def __init__(self, sc: Scenario, discovery: Discovery | None = None,
                 remote: Sequence[str] = (), scenario_arg: str | None = None,
                 overrides: Mapping[str, Any] | None = None,
                 remote_timeout_s: float = 120.0) -> None:
        self.sc = sc
        self.discovery = discovery or resolve_discovery(
            scenario=getattr(sc, "discovery", None), auto_domain=True)
        self.lease: domains.DomainLease | None = None
        self.remote = check_remote_nodes(sc, remote)
        if not remote_timeout_s > 0:
            raise ScenarioError(f"--remote-timeout: must be > 0 [s], got {remote_timeout_s}")
        self.remote_timeout_s = remote_timeout_s
        self.scenario_arg, self.overrides = scenario_arg or sc.name, dict(overrides or {})
        self.session: Session | None = None

    def lease_domain(self) -> int:
        """Hold the run's DDS domain on this host (``attitude_common.domains``): the one
        given, or a free one when none was; the domain. DomainBusyError (naming the domain
        and the run that holds it) when another run here flies on the one given."""
        if self.lease is None:
            self.lease = domains.lease_run_domain(self.discovery.domain_id)
            if self.lease.auto:
                self.discovery = dataclasses.replace(
                    self.discovery, domain_id=self.lease.domain_id,
                    source=", ".join(p for p in (self.discovery.source, AUTO_DOMAIN_SOURCE)
                                     if p != "default"))
        return self.lease.domain_id

    def held_fds(self) -> tuple[int, ...]:
        """The domain lease's descriptors, for the run's nodes to inherit (empty: none)."""
        return self.lease.fds if self.lease is not None else ()

    def release_domain(self) -> None:
        if self.lease is not None:
            self.lease.release()

    def domain_line(self) -> str:
        """What the launcher prints about the run's domain."""
        how = ("a free domain this run took for itself" if self.lease is not None
               and self.lease.auto else "as given")
        return (f"ROS_DOMAIN_ID={self.discovery.domain_id} ({how}; the run's other tools "
                f"find it in {self.run_dir / domains.RUN_DISCOVERY_FILE}: attitude-view "
                f"--run, attitude-log play --run, attitude-stack node --run)")

    def bind(self, run_dir: Path) -> None:
        """The run folder is known: the run id (its name), the other host's commands, and
        ``discovery.yaml`` (what a process needs to join the run's graph)."""
        self.lease_domain()
        self.run_dir, self.run_id = run_dir, run_dir.name
        if self.lease is not None:
            self.lease.describe(run_dir.resolve())
        domains.write_run_discovery(run_dir, self.discovery.env(), self.discovery.source,
                                    run_dir.name)
        self.commands = {n: node_command(n, self.sc, self.scenario_arg, self.overrides,
                                         self.run_id, self.discovery) for n in self.remote}

    def discovery_env(self) -> dict[str, str]:
        """The run's discovery variables (ROS_DOMAIN_ID, the discovery range, the static
        peers; "" for a variable that must be unset), for the launcher's own rclpy context
        (``GraphWatch(env=...)``); the process's environment is left as it is."""
        env = dict(self.discovery.env())
        if not self.discovery.static_peers:
            env["ROS_STATIC_PEERS"] = ""
        return env

    def env(self, base: dict[str, str]) -> dict[str, str]:
        """The node processes' environment: ``base`` under the run's discovery settings (a
        new mapping; ``base`` and ``os.environ`` are not changed)."""
        env = dict(base)
        for key, value in self.discovery_env().items():
            if value:
                env[key] = value
            else:
                env.pop(key, None)
        return env

    def is_remote(self, node: str) -> bool:
        return node in self.remote

    def match_timeout(self, local_timeout_s: float) -> float:
        """How long the launcher waits for the graph [s]: the remote timeout with remote
        nodes (someone starts them by hand), the launcher's own otherwise."""
        return self.remote_timeout_s if self.remote else local_timeout_s

    def attach(self, node: Any) -> None:
        """Announce the run (remote nodes only) and print the other host's commands."""
        if not self.remote:
            return
        self.session = Session(node, self.sc, self.run_id, self.remote, self.discovery,
                               self.commands)
        lines = [f"attitude-stack: run {self.run_id} waits up to {self.remote_timeout_s:g} s "
                 f"for {', '.join(self.remote)} on another host; there, run:"]
        lines += [f"  {c}" for c in self.commands.values()]
        print("\n".join(lines), file=sys.stderr, flush=True)

    def timeout_message(self, node_names: Sequence[str], timeout_s: float,
                        missing: Sequence[str]) -> str | None:
        """The launcher's error when the graph is not complete in time (``node_names``: the
        nodes the graph shows); None: no remote."""
        if self.session is None:
            return None
        return self.session.missing_message(set(node_names), timeout_s, missing)

    def observe(self, node_names: Sequence[str]) -> None:
        """Note which remote nodes the graph shows (``node_names``, once per launcher turn)."""
        if self.session is not None:
            self.session.observe(set(node_names))

    def started(self) -> None:
        if self.session is not None:
            self.session.announce("running")

    def ended(self, error: str | None) -> None:
        """Tell the remote nodes the run is over (before the local nodes stop)."""
        if self.session is not None:
            self.session.announce("ended", error=error)

    def finish(self, spin: Any, local_nodes: Sequence[str]) -> None:
        """After the local nodes stopped: wait briefly for the remote nodes' exit reports,
        write hosts.yaml and restore the environment."""
        if self.session is not None:
            joined = [n for n in self.remote if n in self.session.reports]
            if joined:
                self.session.wait_exited(spin)
            self.session.write_hosts(self.run_dir, local_nodes)
            external = [n for n in self.remote if self.session.external(n)]
            if external:
                describe_external(self.run_dir, external)
        else:
            write_local_hosts(self.run_dir, local_nodes, self.discovery)
        self.release_domain()


def run_network(sc: Scenario, args: argparse.Namespace, overrides: Mapping[str, Any]
                ) -> RunNetwork:
    """RunNetwork from ``attitude-stack run``'s arguments (ScenarioError naming a bad one)."""
    d = resolve_discovery(cli_discovery(args), getattr(sc, "discovery", None),
                          auto_domain=True)
    return RunNetwork(sc, d, args.remote, args.scenario, overrides, args.remote_timeout_s)


# -- the other host's side: attitude-stack node -------------------------------------------------
class Supervisor:
    """``attitude-stack node``: one node of a run on this host, from join to the run's end."""

    def __init__(self, node: str, sc: Scenario, run_id: str | None, out: Path,
                 env: dict[str, str], timeout_s: float, vanish_s: float) -> None:
        self.node_name, self.sc, self.run_id, self.out = node, sc, run_id, out
        self.env, self.timeout_s, self.vanish_s = env, timeout_s, vanish_s
        self.digest = params_digest(sc, node)
        self.session: dict[str, Any] | None = None
        # the supervisor's own participant joins under the node's environment (set for its
        # context's start only; "" unsets the static peers the node does not have)
        self.link = RemoteNodeEndpoint(node, self._on_session,
                                       {"ROS_STATIC_PEERS": "", **env})
        self.proc: subprocess.Popen | None = None
        self.log_file: TextIO | None = None
        self.events: list[dict[str, Any]] = []

    def _on_session(self, body: dict[str, Any]) -> None:
        if "run_id" not in body:
            return
        if self.run_id is None and body.get("state") == "waiting":
            self.run_id = str(body["run_id"])  # no --run-id: the first run announced
        if body["run_id"] == self.run_id:
            if self.session is None or body.get("state") != self.session.get("state"):
                self.log(f"run {self.run_id}: {body.get('state')}")
            self.session = body

    def log(self, text: str) -> None:
        stamp = dt.datetime.now(dt.UTC).isoformat(timespec="milliseconds")
        self.events.append({"utc": stamp, "event": text})
        print(f"attitude-stack node {self.node_name}: {text}", file=sys.stderr, flush=True)

    def report(self, state: str, **extra: Any) -> None:
        body = {"run_id": self.run_id, "node": self.node_name, "state": state,
                "params_sha256": self.digest, "out": str(self.out.resolve()), **host_info(),
                **extra}
        self.link.report(body)

    def spin(self, seconds: float) -> None:
        self.link.spin(seconds)

    def state(self) -> str | None:
        return None if self.session is None else self.session.get("state")

    def run(self, stop: StopEvent) -> int:
        """Wait for the run, start the node, follow the run; the exit code."""
        what = f"run {self.run_id}" if self.run_id else "a run"
        self.log(f"waiting up to {self.timeout_s:g} s for {what} on {itf.SESSION.name} "
                 f"(discovery {discovery_from_env(self.env).describe()})")
        deadline = time.monotonic() + self.timeout_s
        while self.session is None and not stop.is_set():
            if time.monotonic() > deadline:
                self.log(f"no announcement of {what} within {self.timeout_s:g} s; is the "
                         f"launcher running, with the same discovery settings?")
                return EXIT_NO_RUN
            self.spin(0.1)
        if stop.is_set():
            return Exit.INTERRUPTED
        assert self.session is not None
        want = (self.session.get("params_sha256") or {}).get(self.node_name)
        if want != self.digest:
            why = ("the run does not expect this node on another host" if want is None else
                   "this host's scenario resolves to other parameters than the run's; use the "
                   "same scenario file and the same --mode/--duration/--rate")
            self.log(f"refused: {why}")
            self.report("refused", error=why)
            self.spin(0.5)  # let the report reach the launcher
            return EXIT_REFUSED
        self.start_node()
        assert self.proc is not None
        self.report("joined", node_pid=self.proc.pid)
        code = self.follow(stop)
        self.report("exited", exit_code=code, node_pid=self.proc.pid)
        self.spin(0.5)
        return code

    def start_node(self) -> None:
        self.proc, self.log_file = processes.spawn(
            processes.NODE_MODULES[self.node_name],
            processes.params_file_args(self.out / "params" / f"{self.node_name}.yaml"),
            self.out / "logs" / f"{self.node_name}.log", self.env)
        self.log(f"started {self.node_name} (pid {self.proc.pid}), log "
                 f"{self.out / 'logs' / (self.node_name + '.log')}")

    def follow(self, stop: StopEvent) -> int:
        """Until the run ends (stop the node), the node exits, the run never starts, or the
        launcher vanishes from the graph; the exit code."""
        assert self.proc is not None
        start_deadline = time.monotonic() + self.timeout_s
        gone_since: float | None = None
        code: int | None = None
        while code is None:
            if stop.is_set():
                self.log("interrupted")
                code = Exit.INTERRUPTED
                break
            if (rc := self.proc.poll()) is not None:
                self.log(f"{self.node_name} exited with code {rc} before the run ended")
                code = node_failure_code(rc)
                break
            state = self.state()
            if state == "ended":
                self.log("the run ended")
                code = 0
                break
            if state == "waiting" and time.monotonic() > start_deadline:
                self.log(f"the run did not start within {self.timeout_s:g} s")
                code = EXIT_NO_RUN
                break
            if not self.link.launcher_on_graph():
                gone_since = gone_since or time.monotonic()
                if time.monotonic() - gone_since > self.vanish_s:
                    self.log(f"the run's launcher left the graph {self.vanish_s:g} s ago")
                    code = EXIT_VANISHED
                    break
            else:
                gone_since = None
            self.spin(0.1)
        rc = self.stop_node()
        return code if code is not None else rc

    def stop_node(self, timeout_s: float = 10.0) -> int:
        if self.proc is None:
            return 0
        rc = stop_process(self.proc, timeout_s)
        if self.log_file is not None:
            self.log_file.close()
        return int(rc or 0)

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.stop_node()
        (self.out / "node.json").write_text(json.dumps(
            {"node": self.node_name, "run_id": self.run_id, **host_info(),
             "params_sha256": self.digest, "events": self.events}, indent=1),
            encoding="utf-8")
        self.link.close()


def node_main(args: argparse.Namespace) -> int:
    """``attitude-stack node NODE SCENARIO``: exit code (0: the run ended normally)."""
    prog = f"attitude-stack node {args.node}"
    try:
        if args.node not in REMOTE_CAPABLE:
            raise ScenarioError(f"NODE: {args.node!r} cannot run on another host (possible: "
                                f"{', '.join(REMOTE_CAPABLE)})")
        for key in ("timeout_s", "vanish_timeout_s"):
            v = getattr(args, key)
            if not (v > 0 and v < 1e6):
                raise ScenarioError(f"--{key.replace('_', '-')}: must be > 0 [s], got {v}")
        sc = load(args.scenario, {"mode": args.mode, "duration_s": args.duration_s,
                                  "rate_hz": args.rate_hz})
        if (joined := discovery_from_run(args)) is not None:
            args.run_id = args.run_id or joined.run_id
        d = resolve_discovery(cli_discovery(args), getattr(sc, "discovery", None))
        if args.run_id is not None and not re.fullmatch(r"[A-Za-z0-9._:-]{1,200}", args.run_id):
            raise ScenarioError(f"--run-id: {args.run_id!r} has characters other than "
                                f"letters, digits and . _ : -")
        out = args.out
        if out is None:
            stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
            out = Path("runs") / f"{args.run_id or stamp + '-' + sc.name}-{args.node}"
        processes.prepare_node_folder(sc, args.node, out)
    except (ScenarioError, RuntimeError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    env = processes.node_env(d)
    with stop_signals() as stop:
        sup = Supervisor(args.node, sc, args.run_id, out, env, args.timeout_s,
                         args.vanish_timeout_s)
        try:
            code = sup.run(stop)
        finally:
            sup.close()
    print(f"{prog}: exit {code}; log {out}", file=sys.stderr)
    return code


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """``attitude-stack run``'s --remote, --remote-timeout and discovery options."""
    parser.add_argument("--remote", type=lambda s: [n for n in s.split(",") if n], default=[],
                        metavar="NODE[,NODE...]",
                        help="nodes started on another host with attitude-stack node (the "
                             f"command is printed): {', '.join(REMOTE_CAPABLE)}")
    add_renamed(parser, "--remote-timeout-s", "--remote-timeout", type=float, default=120.0,
                metavar="S", help="wait this long for the remote nodes on the graph [s]")
    add_discovery_arguments(parser)


def add_override_arguments(parser: argparse.ArgumentParser) -> None:
    """--mode, --duration-s, --rate-hz: the scenario's run-level keys overridden (``run`` and
    ``node``; the old --duration and --rate still work for one release)."""
    parser.add_argument("--mode", choices=("lockstep", "realtime"),
                        help="time mode (default: the scenario's, lockstep in the shipped "
                        "ones)")
    add_renamed(parser, "--duration-s", "--duration", type=float, metavar="S",
                help="run length [s] (default: the scenario's duration_s)")
    add_renamed(parser, "--rate-hz", "--rate", type=float, metavar="HZ",
                help="sample and control rate [Hz] (default: the scenario's rate_hz)")


def add_node_parser(sub: Any) -> None:
    """The ``node`` sub-command of attitude-stack."""
    n = sub.add_parser("node", help="run one node of a run on this host (the launcher runs "
                                    "with --remote NODE on another)")
    n.add_argument("node", help=f"node to run here: {', '.join(REMOTE_CAPABLE)}")
    n.add_argument("scenario", help="the run's scenario file or shipped scenario name (the "
                   "launcher prints the whole command)")
    n.add_argument("--run-id", help="the run to join (the launcher prints it); default: the "
                                    "first run announced on this domain")
    n.add_argument("--out", type=Path, help="local folder for the node's log and parameters "
                                            "(default runs/<run id>-<node>)")
    add_run_folder_argument(n, "join the run (its id unless --run-id says)")
    add_override_arguments(n)
    add_renamed(n, "--timeout-s", "--timeout", type=float, default=120.0, metavar="S",
                help="wait this long for the run to be announced and to start [s]")
    add_renamed(n, "--vanish-timeout-s", "--vanish-timeout", type=float, default=10.0,
                metavar="S", help="stop after the run's launcher left the graph this long [s]")
    add_discovery_arguments(n)


def main(argv: list[str] | None = None) -> int:
    """``python -m launch_scripts.remote node ...`` (the same as attitude-stack node)."""
    parser = argparse.ArgumentParser(prog="attitude-stack")
    sub = parser.add_subparsers(dest="command", required=True)
    add_node_parser(sub)
    return node_main(conventions(parser).parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
