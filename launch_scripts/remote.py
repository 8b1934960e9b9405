"""Nodes on other hosts: discovery settings, the run's session, and ``attitude-stack node``.

A run with ``--remote controller`` starts every node but the named ones here. The launcher
announces the run on ``/stack/session`` (its id, its state, a digest of each remote node's
resolved parameters), prints the command for the other host, and waits for the remote nodes
on the live graph. ``attitude-stack node controller SCENARIO --run-id ID`` on the other host
checks the scenario with the launcher's own check (``scenario.load``) before any process
starts, waits for that run's announcement, refuses parameters that differ from the run's
(digest), starts the one node with its log in a local folder, reports itself on
``/stack/remote_nodes`` (host, addresses, pid), and stops the node when the run says it
ended, or after a timeout when the run never starts or vanishes.

Discovery follows ROS 2 Jazzy (``ROS_AUTOMATIC_DISCOVERY_RANGE``, ``ROS_STATIC_PEERS``,
``ROS_DOMAIN_ID``), from the command line, the scenario's ``discovery:`` section or the
environment, in that order; the range stays ``LOCALHOST`` unless one of them says otherwise.
What the Fast DDS of the wheels does with them was measured (docs/deployment.md).
"""

from __future__ import annotations

import argparse
import datetime as dt
import fcntl
import hashlib
import ipaddress
import json
import os
import re
import shlex
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from attitude_common import domains
from attitude_common.cli import Exit, add_renamed, conventions, node_failure_code
from attitude_common.process import stop_process
from attitude_common.shutdown import StopEvent, stop_signals
from launch_scripts.scenario import Scenario, ScenarioError, load, resolve_path

#: nodes that may run on another host. The plant's process end is the run's end and the
#: recorder's bag is the run folder's log, so both stay with the launcher.
REMOTE_CAPABLE = ("controller", "reference")
RANGES = domains.RANGES
DOMAIN_MAX = domains.DOMAIN_MAX  # Fast DDS's default port mapping fits domain ids 0..232
SESSION_TOPIC = "/stack/session"          # std_msgs/String, JSON: the launcher's run
REMOTE_NODES_TOPIC = "/stack/remote_nodes"  # std_msgs/String, JSON: remote nodes' reports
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


class RemoteError(RuntimeError):
    """A remote run could not be set up or joined; the message says which node or setting."""


# -- discovery ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Discovery:
    """The ROS 2 discovery settings of a run (ROS 2 Jazzy's variables).

    ``range``: ROS_AUTOMATIC_DISCOVERY_RANGE; ``static_peers``: ROS_STATIC_PEERS (addresses
    or host names); ``domain_id``: ROS_DOMAIN_ID, None while a run has yet to take a free
    one (``RunHooks.lease_domain``). ``source`` says where each came from."""

    range: str = "LOCALHOST"
    static_peers: tuple[str, ...] = ()
    domain_id: int | None = 0
    source: str = "default"

    def env(self) -> dict[str, str]:
        """The environment variables that put a process under these settings."""
        if self.domain_id is None:
            raise RuntimeError("Discovery.env: no domain yet (RunHooks.lease_domain first)")
        out = {"ROS_AUTOMATIC_DISCOVERY_RANGE": self.range, "ROS_DOMAIN_ID": str(self.domain_id)}
        out["ROS_STATIC_PEERS"] = ";".join(self.static_peers)
        return out

    def describe(self) -> str:
        peers = ";".join(self.static_peers) or "(none)"
        hint = ""
        if self.range == "LOCALHOST" and not self.static_peers:
            hint = (" -- LOCALHOST without static peers finds nodes on this machine only; "
                    "use --discovery-range SUBNET or --static-peers HOST")
        return (f"ROS_DOMAIN_ID={self.domain_id}, ROS_AUTOMATIC_DISCOVERY_RANGE={self.range}, "
                f"ROS_STATIC_PEERS={peers} (from {self.source}){hint}")

    def as_dict(self) -> dict[str, Any]:
        return {"range": self.range, "static_peers": list(self.static_peers),
                "domain_id": self.domain_id, "source": self.source}


def _check_peer(peer: str, key: str) -> str:
    peer = peer.strip()
    try:
        ipaddress.ip_address(peer)
        return peer
    except ValueError:
        pass
    if not re.fullmatch(r"[A-Za-z0-9]([A-Za-z0-9.-]{0,252})", peer):
        raise ScenarioError(f"{key}: {peer!r} is not an IP address or host name")
    return peer


def discovery_section(raw: Any, key: str = "discovery") -> dict[str, Any]:
    """Check a scenario's ``discovery:`` mapping (range, static_peers, domain_id); the
    checked values, ScenarioError naming the key otherwise."""
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ScenarioError(f"{key}: expected a mapping (range, static_peers, domain_id)")
    out: dict[str, Any] = {}
    for k, v in raw.items():
        if k == "range":
            if not isinstance(v, str) or v.upper() not in RANGES:
                raise ScenarioError(f"{key}.range: {v!r} is not one of {', '.join(RANGES)}")
            out["range"] = v.upper()
        elif k == "static_peers":
            peers = [p for p in v.split(";") if p.strip()] if isinstance(v, str) else v
            if not isinstance(peers, list) or not all(isinstance(p, str) for p in peers):
                raise ScenarioError(f"{key}.static_peers: expected a list of addresses, "
                                    f"got {v!r}")
            out["static_peers"] = tuple(_check_peer(p, f"{key}.static_peers") for p in peers)
        elif k == "domain_id":
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= DOMAIN_MAX:
                raise ScenarioError(f"{key}.domain_id: expected an integer in [0, "
                                    f"{DOMAIN_MAX}], got {v!r}")
            out["domain_id"] = v
        else:
            raise ScenarioError(f"{key}.{k}: unknown setting (known: range, static_peers, "
                                f"domain_id)")
    if out.get("range") == "OFF" and out.get("static_peers"):
        raise ScenarioError(f"{key}.static_peers: ignored with range OFF (Fast DDS then "
                            f"discovers nothing, measured); use LOCALHOST or SUBNET")
    return out


def resolve_discovery(cli: Mapping[str, Any] | None = None,
                      scenario: Mapping[str, Any] | None = None,
                      environ: Mapping[str, str] | None = None,
                      auto_domain: bool = False) -> Discovery:
    """Command line over scenario over environment; range LOCALHOST and domain 0 if none
    (None with ``auto_domain``: a run then takes a free domain of its own).

    ``cli`` and ``scenario`` hold checked values (``discovery_section``); the environment's
    are checked here, naming the variable."""
    environ = os.environ if environ is None else environ
    env_vals: dict[str, Any] = {}
    if environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE"):
        env_vals["range"] = environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    if environ.get("ROS_STATIC_PEERS"):
        env_vals["static_peers"] = environ["ROS_STATIC_PEERS"]
    if environ.get("ROS_DOMAIN_ID"):
        try:
            env_vals["domain_id"] = int(environ["ROS_DOMAIN_ID"])
        except ValueError:
            raise ScenarioError(f"ROS_DOMAIN_ID: {environ['ROS_DOMAIN_ID']!r} is not an "
                                f"integer") from None
    env_vals = discovery_section(env_vals, "environment ROS_*") if env_vals else {}
    layers = (("command line", dict(cli or {})), ("scenario", dict(scenario or {})),
              ("environment", env_vals))
    values: dict[str, Any] = {}
    sources: list[str] = []
    for key in ("range", "static_peers", "domain_id"):
        for name, layer in layers:
            if layer.get(key) is not None:
                values[key] = layer[key]
                sources.append(f"{key}: {name}")
                break
    d = Discovery(range=values.get("range", "LOCALHOST"),
                  static_peers=tuple(values.get("static_peers", ())),
                  domain_id=(int(values["domain_id"]) if "domain_id" in values
                             else None if auto_domain else 0),
                  source=", ".join(sources) or "default")
    if d.range == "OFF" and d.static_peers:
        raise ScenarioError("ROS_STATIC_PEERS: ignored with ROS_AUTOMATIC_DISCOVERY_RANGE=OFF "
                            "(Fast DDS then discovers nothing, measured)")
    return d


def add_run_folder_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """``--run DIR``: a running stack's run folder on this host (``discovery_from_run``)."""
    parser.add_argument("--run", type=Path, metavar="DIR",
                        help=f"{what} of this run folder on this host: its "
                             f"{domains.RUN_DISCOVERY_FILE} gives the domain and discovery "
                             f"settings the flags do not (default: none)")


def discovery_from_run(args: argparse.Namespace) -> domains.RunDiscovery | None:
    """Fill ``args``' discovery flags that were not given from ``--run DIR``'s
    discovery.yaml; the run's settings (None without --run); ScenarioError naming --run
    for a folder without a readable one."""
    if getattr(args, "run", None) is None:
        return None
    try:
        joined = domains.read_run_discovery(args.run)
    except domains.RunDiscoveryError as exc:
        raise ScenarioError(f"--run: {exc}") from None
    env = joined.env
    for flag, value in (("domain_id", int(env["ROS_DOMAIN_ID"])),
                        ("discovery_range", env.get("ROS_AUTOMATIC_DISCOVERY_RANGE") or None),
                        ("static_peers", env.get("ROS_STATIC_PEERS") or None)):
        if getattr(args, flag) is None:
            setattr(args, flag, value)
    return joined


def add_discovery_arguments(parser: argparse.ArgumentParser) -> None:
    """--discovery-range, --static-peers, --domain-id (shared by ``run`` and ``node``)."""
    parser.add_argument("--discovery-range", type=str.upper, choices=RANGES,
                        help="ROS_AUTOMATIC_DISCOVERY_RANGE (default: scenario, environment, "
                             "else LOCALHOST)")
    parser.add_argument("--static-peers", metavar="HOST[,HOST...]",
                        type=lambda s: s.replace(",", ";"),
                        help="ROS_STATIC_PEERS: hosts to discover unicast (other subnets, no "
                             "multicast); comma-separated (';' as in the variable also works; "
                             "default: scenario, environment, else none)")
    parser.add_argument("--domain-id", type=int, help=f"ROS_DOMAIN_ID (0-{DOMAIN_MAX}; default: "
                        "scenario, environment; else, for a run, a free domain it takes for "
                        "itself, for a node 0)")


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """``attitude-stack run``'s --remote, --remote-timeout and discovery options."""
    parser.add_argument("--remote", type=lambda s: [n for n in s.split(",") if n], default=[],
                        metavar="NODE[,NODE...]",
                        help="nodes started on another host with attitude-stack node (the "
                             f"command is printed): {', '.join(REMOTE_CAPABLE)}")
    add_renamed(parser, "--remote-timeout-s", "--remote-timeout", type=float, default=120.0,
                metavar="S", help="wait this long for the remote nodes on the graph [s]")
    add_discovery_arguments(parser)


def cli_discovery(args: argparse.Namespace) -> dict[str, Any]:
    """The checked discovery values given on the command line (ScenarioError if bad)."""
    given = {"range": args.discovery_range, "static_peers": args.static_peers,
             "domain_id": args.domain_id}
    return discovery_section({k: v for k, v in given.items() if v is not None},
                             "command line discovery")


# -- hosts ----------------------------------------------------------------------------------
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
    return {"host": socket.gethostname(), "addresses": ipv4_addresses(), "pid": os.getpid()}


# -- the parameters a remote node must share with the run -------------------------------------
def params_digest(sc: Scenario, node: str) -> str:
    """sha256 of a node's resolved parameters (what its parameter file holds)."""
    text = yaml.safe_dump(sc.nodes[node], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def check_remote_nodes(sc: Scenario, remote: Sequence[str]) -> list[str]:
    """The ``--remote`` list, checked (ScenarioError naming the node)."""
    out = []
    for node in remote:
        if node not in REMOTE_CAPABLE:
            raise ScenarioError(f"--remote: {node!r} cannot run on another host (possible: "
                                f"{', '.join(REMOTE_CAPABLE)}; the plant and the recorder "
                                f"stay with the launcher)")
        if node not in out:
            out.append(node)
    return out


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

    Uses the launcher's own rclpy node (``watch.node``; spun by the launcher)."""

    def __init__(self, node: Any, sc: Scenario, run_id: str, remote: Sequence[str],
                 d: Discovery, command: Mapping[str, str]) -> None:
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String

        self.String = String
        self.sc, self.run_id, self.remote, self.discovery = sc, run_id, list(remote), d
        self.command = dict(command)
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pub = node.create_publisher(String, SESSION_TOPIC, qos)
        self.reports: dict[str, dict[str, Any]] = {}
        node.create_subscription(String, REMOTE_NODES_TOPIC, self._on_report,
                                 QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.node = node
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

    def _on_report(self, msg: Any) -> None:
        try:
            rep = json.loads(msg.data)
        except ValueError:
            return
        if not isinstance(rep, dict) or rep.get("run_id") != self.run_id or \
                rep.get("node") not in self.remote:
            return
        self.reports.setdefault(rep["node"], {}).update(rep)

    def announce(self, state: str, **extra: Any) -> None:
        """Publish the run's state: waiting, running, ended."""
        self.state = state
        body = {"run_id": self.run_id, "state": state, "params_sha256": self.digests,
                **host_info(), **extra}
        self.pub.publish(self.String(data=json.dumps(body)))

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
            have = {i.node_name for i in self.node.get_publishers_info_by_topic(topic)}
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


class RunHooks:
    """What ``launcher.run`` does for discovery and remote nodes, in one place.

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
        self._saved: dict[str, str | None] = {}

    def lease_domain(self) -> int:
        """Hold the run's DDS domain on this host (``attitude_common.domains``): the one
        given, or a free one when none was; the domain. DomainBusyError (naming the domain
        and the run that holds it) when another run here flies on the one given."""
        import dataclasses

        if self.lease is None:
            self.lease = domains.lease_run_domain(self.discovery.domain_id)
            if self.lease.auto:
                self.discovery = dataclasses.replace(
                    self.discovery, domain_id=self.lease.domain_id,
                    source=", ".join(p for p in (self.discovery.source, AUTO_DOMAIN_SOURCE)
                                     if p != "default"))
        return self.lease.domain_id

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

    def env(self, base: dict[str, str]) -> dict[str, str]:
        """The node processes' environment under the run's discovery settings; the
        launcher's own process (its graph watch) is put under them too."""
        env = dict(base)
        env.update(self.discovery.env())
        for key, value in self.discovery.env().items():
            self._saved.setdefault(key, os.environ.get(key))
            os.environ[key] = value
        if not self.discovery.static_peers:
            env.pop("ROS_STATIC_PEERS", None)
            os.environ.pop("ROS_STATIC_PEERS", None)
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

    def timeout_message(self, node: Any, timeout_s: float, missing: Sequence[str]) -> str | None:
        """The launcher's error when the graph is not complete in time; None: no remote."""
        if self.session is None:
            return None
        return self.session.missing_message(set(node.get_node_names()), timeout_s, missing)

    def observe(self, node: Any) -> None:
        """Note which remote nodes the graph shows (``node``: the launcher's rclpy node)."""
        if self.session is not None:
            self.session.observe(set(node.get_node_names()))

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
        for key, value in self._saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def run_hooks(sc: Scenario, args: argparse.Namespace, overrides: Mapping[str, Any]) -> RunHooks:
    """RunHooks from ``attitude-stack run``'s arguments (ScenarioError naming a bad one)."""
    d = resolve_discovery(cli_discovery(args), getattr(sc, "discovery", None),
                          auto_domain=True)
    return RunHooks(sc, d, args.remote, args.scenario, overrides, args.remote_timeout_s)


# -- the other host's side: attitude-stack node -------------------------------------------------
class Supervisor:
    """``attitude-stack node``: one node of a run on this host, from join to the run's end."""

    def __init__(self, node: str, sc: Scenario, run_id: str | None, out: Path,
                 env: dict[str, str], timeout_s: float, vanish_s: float) -> None:
        import rclpy
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String

        self.rclpy, self.String = rclpy, String
        self.node_name, self.sc, self.run_id, self.out = node, sc, run_id, out
        self.env, self.timeout_s, self.vanish_s = env, timeout_s, vanish_s
        self.digest = params_digest(sc, node)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.SignalHandlerOptions.NO)
        self.ros = Node(f"remote_supervisor_{node}", context=self.context)
        tl = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.session: dict[str, Any] | None = None
        self.session_sub = self.ros.create_subscription(String, SESSION_TOPIC,
                                                        self._on_session, tl)
        self.report_pub = self.ros.create_publisher(
            String, REMOTE_NODES_TOPIC,
            QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.ros)
        self.proc: subprocess.Popen | None = None
        self.events: list[dict[str, Any]] = []

    def _on_session(self, msg: Any) -> None:
        try:
            body = json.loads(msg.data)
        except ValueError:
            return
        if not isinstance(body, dict) or "run_id" not in body:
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
        self.report_pub.publish(self.String(data=json.dumps(body)))

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def state(self) -> str | None:
        return None if self.session is None else self.session.get("state")

    def run(self, stop: StopEvent) -> int:
        """Wait for the run, start the node, follow the run; the exit code."""
        what = f"run {self.run_id}" if self.run_id else "a run"
        self.log(f"waiting up to {self.timeout_s:g} s for {what} on {SESSION_TOPIC} "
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
        from launch_scripts.launcher import NODE_MODULES

        log = open(self.out / "logs" / f"{self.node_name}.log", "w", encoding="utf-8")  # noqa: SIM115
        self.log_file = log
        cmd = [sys.executable, "-m", NODE_MODULES[self.node_name], "--ros-args",
               "--params-file", str(self.out / "params" / f"{self.node_name}.yaml")]
        self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                     start_new_session=True)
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
            if self.session_sub.get_publisher_count() == 0:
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
        self.log_file.close()
        return int(rc or 0)

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.stop_node()
        (self.out / "node.json").write_text(json.dumps(
            {"node": self.node_name, "run_id": self.run_id, **host_info(),
             "params_sha256": self.digest, "events": self.events}, indent=1),
            encoding="utf-8")
        self.ros.destroy_node()
        self.rclpy.shutdown(context=self.context)


def discovery_from_env(env: Mapping[str, str]) -> Discovery:
    return resolve_discovery(environ=env)


def node_env(d: Discovery) -> dict[str, str]:
    """The environment of a remote node: the launcher's child environment under ``d``."""
    from launch_scripts.launcher import child_env

    env = child_env()
    env.update(d.env())
    if not d.static_peers:
        env.pop("ROS_STATIC_PEERS", None)
    return env


def prepare_node_folder(sc: Scenario, node: str, out: Path) -> Path:
    """The local folder of a remote node: config.yaml, params/<node>.yaml, logs/ (the
    launcher's own parameter files; the other nodes' are left out)."""
    from launch_scripts.launcher import write_run_folder

    write_run_folder(sc, out)
    for path in (out / "params").iterdir():
        if path.name != f"{node}.yaml":
            path.unlink()
    return out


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
        prepare_node_folder(sc, args.node, out)
    except (ScenarioError, RuntimeError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    env = node_env(d)
    os.environ.update(env)  # the supervisor's own participant, under the same settings
    if not d.static_peers:
        os.environ.pop("ROS_STATIC_PEERS", None)
    with stop_signals() as stop:
        sup = Supervisor(args.node, sc, args.run_id, out, env, args.timeout_s,
                         args.vanish_timeout_s)
        try:
            code = sup.run(stop)
        finally:
            sup.close()
    print(f"{prog}: exit {code}; log {out}", file=sys.stderr)
    return code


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
