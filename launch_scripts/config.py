"""The launch layer's configuration, pure: what a run is set to before anything starts.

No rclpy, no process and no file of the run here (``processes`` starts the nodes and
writes the run folder, ``graph`` talks to the ROS graph). What lives here:

* the errors of the layer: ``ScenarioError`` (a scenario or a flag has a bad value; the
  scenario schema, ``scenario.py``, raises it too) and ``LaunchError`` (a node failed or
  the stack did not come up; it carries the launcher's exit code);
* the discovery settings of a run (``Discovery``): the ``discovery:`` section of a
  scenario (``discovery_section``), the precedence command line over scenario over
  environment (``resolve_discovery``) and the discovery flags shared by ``run``, ``node``
  and the inspection commands;
* which nodes may run on another host (``REMOTE_CAPABLE``) and the digest of a node's
  resolved parameters that a remote node must match (``params_digest``);
* the graph a run expects once it is up (``expected_graph``, ``run_nodes``) and the pure
  checks on what the graph shows (``other_stack``, ``own_writers``);
* the live view's options (``ViewOptions``; ``check_ports`` probes the ports with a
  socket bind, nothing else here touches the host).

Discovery follows ROS 2 Jazzy (``ROS_AUTOMATIC_DISCOVERY_RANGE``, ``ROS_STATIC_PEERS``,
``ROS_DOMAIN_ID``); the range stays ``LOCALHOST`` unless one of them says otherwise. What the
Fast DDS of the wheels does with them was measured (docs/deployment.md).
"""

from __future__ import annotations

import argparse
import hashlib
import ipaddress
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from attitude_common import domains
from attitude_common import interfaces as itf
from attitude_common.cli import Exit
from attitude_log.display_feed import DEFAULT_VIEW_RATE_HZ, MAX_RATE_HZ

if TYPE_CHECKING:
    from launch_scripts.scenario import Scenario


class ScenarioError(ValueError):
    """A scenario file has an unknown key or a bad value; the message names the key."""


class LaunchError(RuntimeError):
    """A node failed or the stack could not be brought up; the message names the node.
    ``code``: the launcher's exit code (docs/cli.md; a failed node's own code when the table
    names its cause, ``cli.node_failure_code``)."""

    def __init__(self, message: str, code: int = Exit.FAILED) -> None:
        super().__init__(message)
        self.code = int(code)


# -- discovery ----------------------------------------------------------------------------
RANGES = domains.RANGES
DOMAIN_MAX = domains.DOMAIN_MAX  # Fast DDS's default port mapping fits domain ids 0..232


@dataclass(frozen=True)
class Discovery:
    """The ROS 2 discovery settings of a run (ROS 2 Jazzy's variables).

    ``range``: ROS_AUTOMATIC_DISCOVERY_RANGE; ``static_peers``: ROS_STATIC_PEERS (addresses
    or host names); ``domain_id``: ROS_DOMAIN_ID, None while a run has yet to take a free
    one (``RunNetwork.lease_domain``). ``source`` says where each came from."""

    range: str = "LOCALHOST"
    static_peers: tuple[str, ...] = ()
    domain_id: int | None = 0
    source: str = "default"

    def env(self) -> dict[str, str]:
        """The environment variables that put a process under these settings."""
        if self.domain_id is None:
            raise RuntimeError("Discovery.env: no domain yet (RunNetwork.lease_domain first)")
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


def discovery_from_env(env: Mapping[str, str]) -> Discovery:
    """The discovery settings an environment puts a process under."""
    return resolve_discovery(environ=env)


def add_discovery_arguments(parser: argparse.ArgumentParser) -> None:
    """--discovery-range, --static-peers, --domain-id (shared by ``run``, ``node`` and the
    inspection commands)."""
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


def cli_discovery(args: argparse.Namespace) -> dict[str, Any]:
    """The checked discovery values given on the command line (ScenarioError if bad)."""
    given = {"range": args.discovery_range, "static_peers": args.static_peers,
             "domain_id": args.domain_id}
    return discovery_section({k: v for k, v in given.items() if v is not None},
                             "command line discovery")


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


# -- nodes on other hosts -----------------------------------------------------------------
#: nodes that may run on another host. The plant's process end is the run's end and the
#: recorder's bag is the run folder's log, so both stay with the launcher.
REMOTE_CAPABLE = ("controller", "reference")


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


def params_digest(sc: Scenario, node: str) -> str:
    """sha256 of a node's resolved parameters (what its parameter file holds)."""
    text = yaml.safe_dump(sc.params_for(node), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


# -- the graph a run expects --------------------------------------------------------------
#: the launcher's own node: a second one on the domain is another run's
LAUNCHER_NODE = "launcher"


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
    elif sc.params_for("plant")["publish_truth"]:
        g[itf.PLANT_TRUTH.name] = ({"plant"}, rec)
    if sc.mode == "lockstep":
        g[itf.CLOCK.name] = ({plant}, {"reference"} | rec)
        if sc.record and sc.plant_kind != "hil":  # the plant's flow control
            g[itf.RECORDER_STATUS.name] = ({"recorder"}, {"plant"})
    return g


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


# -- the live view ------------------------------------------------------------------------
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
                p["J_B"] = [float(x) for x in sc.params_for("plant")["J_B"]]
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
