"""viewer: a live Rerun view of a running stack (``attitude-view``, or ``attitude-stack run
--view``).

Thin node over ``attitude_view.scene.Scene``. It reads raw CDR decoded with the project's
generated codecs (``attitude_common.cdr``), never where it could hold the loop back:

- ``source`` = recorder: the recorder's display feed (``/display/<topic>``: the newest
  message of each topic, 30 times a second), so the loop's publishers have no extra reader;
- ``source`` = stack: the stack's topics themselves (a stack that does not record): one
  more delivery per sample for their publishers (-8.5 % lockstep throughput measured);
- ``source`` = auto (the default of ``attitude-view``): the feed once a recorder offers it;
  the stack's topics if ``AUTO_GRACE_S`` after the first of them is seen no feed is.

Every subscription is best effort, volatile, keep-last ``queue_depth`` (1 by default), so a
publisher never waits for it or resends to it and a slow viewer only ever sees the newest
sample; it drains its queues every 1/``display_rate_hz`` (one wait set, no executor), and the
scene logs at most ``display_rate_hz`` samples per topic per second. Only ``/stack/start``
(one transient-local message: the run's epoch) is reliable.

The data go to a Rerun gRPC server on ``host`` (127.0.0.1 unless opened) that keeps
``memory_limit_mb`` of history for late viewers, and the web viewer is served on the same
host (``attitude_view.servers``); the URL is printed on stdout. ``mode:=native`` spawns
the native viewer instead (needs a display).

Where the plant is simulated, theta_hat is drawn with the true values from ``J_B`` (the
launcher passes the scenario's; ``attitude-view --run DIR`` reads a run folder's
``config.yaml``, so the viewer needs no service call to the plant).

Run: ``attitude-view`` (flags below) or ``python -m attitude_view.viewer_node --ros-args
-p web_port:=9090``. Exit 0 on SIGINT/SIGTERM, 2 for a bad parameter, 11 for a port in use
(one line on stderr naming it), 1 on another failure (docs/cli.md).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from attitude_common import interfaces as itf
from attitude_common.cli import add_renamed, comma_list, conventions
from attitude_common.mrp import theta_from_inertia
from attitude_common.params import EXIT_BAD_PARAMETER, NodeConfigError, ParamSpec
from attitude_common.shutdown import StopEvent, install_stop_handlers
from attitude_view import scene as sc
from attitude_view.servers import (
    DEFAULT_GRPC_PORT,
    DEFAULT_HOST,
    DEFAULT_MEMORY_LIMIT_MB,
    DEFAULT_WEB_PORT,
    MODES,
    ViewError,
    add_server_arguments,
    start_rerun,
)

if TYPE_CHECKING:
    from rclpy.node import Node

NODE_NAME = "viewer"
APP_ID = "attitude_stack"
EXIT_OK = 0
EXIT_FAILED = 1
SPIN_TIMEOUT_S = 0.1     # longest wait per turn [s]; bounds the reaction to a signal
SOURCES = ("auto", "recorder", "stack")
AUTO_GRACE_S = 3.0       # auto: how long the stack's topics may be seen without a feed [s]
GRAPH_CHECK_S = 0.5      # auto: how often the graph is asked for the feed [s]
NO_J = [0.0] * 9         # J_B default: not given
VIEW_NICE = 10           # nice increment of the viewer process (the loop's nodes: 0)


@dataclass(frozen=True)
class ViewerConfig:
    """The viewer's validated parameters."""

    topics: tuple[str, ...]
    display_rate_hz: float       # most updates per topic per second [Hz]
    mode: str                    # web | native | none
    host: str                    # bind address of both servers
    grpc_port: int               # Rerun gRPC server port [-]
    web_port: int                # web viewer port [-]
    memory_limit_mb: int         # gRPC history kept for late viewers [MB]
    queue_depth: int             # subscription history [messages]
    theta_true: tuple[float, ...] | None   # from J_B [kg m^2], None: not known
    source: str = "auto"         # SOURCES: the recorder's display feed, the stack's topics


def param_specs() -> tuple[ParamSpec, ...]:
    """The declared parameters."""
    return (
        ParamSpec("topics", list(sc.VIEW_TOPICS), "topics to show (from "
                  "attitude_common.interfaces); a topic no node publishes is simply empty"),
        ParamSpec("display_rate_hz", sc.DEFAULT_DISPLAY_RATE_HZ, "most updates of the view "
                  f"per topic per second of wall time; in (0, {sc.MAX_DISPLAY_RATE_HZ:g}]", "Hz",
                  low=0.0, high=sc.MAX_DISPLAY_RATE_HZ),
        ParamSpec("mode", "web", "web: gRPC server + web viewer page; native: spawn the "
                  "native viewer (needs a display); none: keep the data in memory",
                  choices=MODES),
        ParamSpec("host", DEFAULT_HOST, "address both servers bind; 127.0.0.1 serves this "
                  "machine only, 0.0.0.0 every interface"),
        ParamSpec("grpc_port", DEFAULT_GRPC_PORT, "TCP port of the Rerun gRPC server "
                  "(0: any free port)", "-", low=0, high=65535),
        ParamSpec("web_port", DEFAULT_WEB_PORT, "TCP port of the web viewer page", "-",
                  low=1, high=65535),
        ParamSpec("memory_limit_mb", DEFAULT_MEMORY_LIMIT_MB, "history the gRPC server keeps "
                  "for viewers that connect late; the oldest data is dropped beyond it", "MB",
                  low=1, high=1 << 20),
        ParamSpec("memory_limit_MB", 0, "deprecated spelling of memory_limit_mb, read for "
                  "one more release (a warning says so); 0: not given", "MB", low=0,
                  high=1 << 20),
        ParamSpec("queue_depth", 1, "history of each best-effort subscription; 1 keeps only "
                  "the newest sample (what a display needs)", "messages", low=1, high=10000),
        ParamSpec("source", "auto", "where the samples come from: recorder = the recorder's "
                  "display feed /display/<topic> (no extra reader on the loop's topics); "
                  "stack = the topics themselves (a stack that does not record; one more "
                  "delivery per sample for the loop); auto = the feed once offered, the "
                  f"topics if none is seen {AUTO_GRACE_S:g} s after them", choices=SOURCES),
        ParamSpec("J_B", list(NO_J), "true inertia of a simulated plant, row major, drawn "
                  "beside theta_hat; all zero: not known (attitude-stack passes the "
                  "scenario's; attitude-view --run DIR reads DIR/config.yaml)", "kg*m^2"),
    )


def memory_limit_mb(values: Mapping[str, Any]) -> int:
    """``memory_limit_mb``, or the deprecated ``memory_limit_MB`` when that was given (with a
    warning on stderr, as the renamed flags of docs/cli.md)."""
    old = int(values.get("memory_limit_MB", 0))
    if old:
        print("viewer: parameter memory_limit_MB is deprecated and goes in the next release; "
              "use memory_limit_mb", file=sys.stderr, flush=True)
        return old
    return int(values["memory_limit_mb"])


def config_from_values(values: Mapping[str, Any]) -> ViewerConfig:
    """Check the declared parameters' values; NodeConfigError naming the parameter."""
    raw = values["topics"]
    names = [raw] if isinstance(raw, str) else [str(n) for n in raw or ()]
    try:
        topics = sc.check_topics(names, "topics")
        rate = sc.check_rate(values["display_rate_hz"], "display_rate_hz")
    except sc.SceneError as exc:
        raise NodeConfigError(str(exc)) from None
    mode = str(values["mode"])
    if mode not in MODES:
        raise NodeConfigError(f"mode: {mode!r} is not one of {', '.join(MODES)}")
    source = str(values.get("source", "auto"))
    if source not in SOURCES:
        raise NodeConfigError(f"source: {source!r} is not one of {', '.join(SOURCES)}")
    host = str(values["host"]).strip()
    if not host:
        raise NodeConfigError("host: empty; 127.0.0.1 serves this machine only")
    J = [float(x) for x in values["J_B"]]
    theta: tuple[float, ...] | None = None
    if any(J):
        if len(J) != 9:
            raise NodeConfigError(f"J_B: expected 9 values (row major 3x3) [kg*m^2], "
                                  f"got {len(J)}")
        import numpy as np

        theta = tuple(float(x) for x in theta_from_inertia(np.array(J).reshape(3, 3)))
    return ViewerConfig(topics=topics, display_rate_hz=rate, mode=mode, host=host,
                        grpc_port=int(values["grpc_port"]), web_port=int(values["web_port"]),
                        memory_limit_mb=memory_limit_mb(values),
                        queue_depth=int(values["queue_depth"]), theta_true=theta,
                        source=source)


def display_qos(depth: int) -> Any:
    """Best effort, volatile, keep last ``depth``: matches the stack's reliable publishers
    (and the transient-local ones) without ever holding or slowing them."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


class Viewer:
    """The subscriptions feeding one Scene (single-threaded: callbacks run in ``run``)."""

    def __init__(self, node: Node, config: ViewerConfig, scene: sc.Scene) -> None:
        from rclpy.qos import DurabilityPolicy, QoSProfile

        from attitude_common.msg_types import message_class

        self.node = node
        self.config = config
        self.scene = scene
        self.rejected: dict[str, int] = {}
        self.specs = [itf.topic_by_name(name) for name in config.topics]
        self.start_sub = node.create_subscription(
            message_class(itf.START.type), itf.START.name,
            functools.partial(self._on_message, itf.START.name),
            QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL), raw=True)
        self.data_subs: list[Any] = []
        self.source = ""   # what is read: "recorder" (the feed) or "stack" (_subscribe)
        self.settled = config.source != "auto"
        self._stack_seen_s: float | None = None
        self._next_check_s = 0.0
        self._subscribe("stack" if config.source == "stack" else "recorder")   # auto: feed

    @property
    def subscriptions(self) -> list[Any]:
        """Every subscription to wait on (they change once, when auto settles)."""
        return [*self.data_subs, self.start_sub]

    def _subscribe(self, source: str) -> None:
        from attitude_common.msg_types import message_class

        for sub in self.data_subs:
            self.node.destroy_subscription(sub)
        qos = display_qos(self.config.queue_depth)
        self.data_subs = [self.node.create_subscription(
            message_class(spec.type),
            itf.display_topic(spec).name if source == "recorder" else spec.name,
            functools.partial(self._on_message, spec.name), qos, raw=True)
            for spec in self.specs]
        self.source = source

    def settle(self, now_s: float) -> bool:
        """Auto: decide the source from the graph [``now_s``: monotonic s]; True when the
        subscriptions changed (the caller rebuilds its wait set)."""
        if self.settled or now_s < self._next_check_s:
            return False
        self._next_check_s = now_s + GRAPH_CHECK_S
        count = self.node.count_publishers
        if any(count(itf.display_topic(s).name) for s in self.specs):
            self.settled = True
            self.node.get_logger().info("viewer: reading the recorder's display feed")
            return False
        if self._stack_seen_s is None:
            if any(count(s.name) for s in self.specs):
                self._stack_seen_s = now_s
            return False
        if now_s - self._stack_seen_s < AUTO_GRACE_S:
            return False
        self.settled = True
        self._subscribe("stack")
        self.node.get_logger().warning(
            f"viewer: no recorder's display feed ({itf.DISPLAY_PREFIX}/...) {AUTO_GRACE_S:g} "
            "s after the stack's topics: reading them directly (one more delivery per "
            "sample for the loop; -p source:=stack says so from the start)")
        return True

    def _on_message(self, topic: str, data: bytes) -> None:
        try:
            sample = sc.DECODERS[topic](data)
        except ValueError as exc:   # CdrError: count it, never crash on a bad message
            n = self.rejected[topic] = self.rejected.get(topic, 0) + 1
            if n == 1 or n % 1000 == 0:
                self.node.get_logger().warning(f"{topic}: rejected {n} undecodable "
                                               f"messages ({exc})")
            return
        self.scene.update(topic, sample, time.monotonic())


def run(node: Node, config: ViewerConfig, stop: StopEvent) -> int:
    """Serve the view until ``stop`` is set."""
    import rerun as rr

    from attitude_common.ros_util import LeanSpinner

    rec = rr.RecordingStream(APP_ID)
    view = start_rerun(rec, mode=config.mode, host=config.host, grpc_port=config.grpc_port,
                       web_port=config.web_port, memory_limit_mb=config.memory_limit_mb,
                       blueprint=sc.blueprint(), flags=("grpc_port", "web_port"))
    try:
        scene = sc.Scene(rec, display_rate_hz=config.display_rate_hz,
                         theta_true=config.theta_true)
        viewer = Viewer(node, config, scene)
        spinner = LeanSpinner(node, viewer.subscriptions)
        print(f"viewer: open {view.url}" if view.url else "viewer: in memory", flush=True)
        node.get_logger().info(f"viewer ready: {', '.join(config.topics)} at most "
                               f"{config.display_rate_hz:g} Hz from {config.source} -> "
                               f"{view.url or 'memory'}")
        period = 1.0 / config.display_rate_hz
        while not stop.is_set():
            spinner.spin_once(SPIN_TIMEOUT_S)
            now = time.monotonic()
            scene.flush_if_due(now)   # held rows go out even when no sample comes
            if viewer.settle(now):
                spinner = LeanSpinner(node, viewer.subscriptions)
            stop.wait(period)   # one wake-up per display period: the queues keep the newest
        scene.flush()
        node.get_logger().info(f"viewer: shown {scene.shown} of {scene.offered}; "
                               f"rejected {viewer.rejected}")
    finally:
        view.close()
        rec.flush(timeout_sec=2.0)
    return EXIT_OK


def _overrides(args: argparse.Namespace) -> list[str]:
    """The flags as ``-p name:=value`` ROS overrides."""
    out: list[str] = []
    pairs = {"mode": args.view, "source": args.view_source, "host": args.view_host,
             "grpc_port": args.view_grpc_port,
             "web_port": args.view_web_port, "display_rate_hz": args.view_rate_hz,
             "memory_limit_mb": args.view_memory_mb}
    for name, value in pairs.items():
        if value is not None:
            out += ["-p", f"{name}:={value}"]
    if args.topics:
        out += ["-p", f"topics:=[{','.join(args.topics)}]"]
    if args.run is not None:
        J = inertia_of_run(args.run)
        if J:
            out += ["-p", f"J_B:=[{','.join(repr(float(x)) for x in J)}]"]
    return out


def inertia_of_run(run_dir: Path) -> list[float] | None:
    """J_B [kg m^2] of a run folder's simulated plant (``config.yaml``); None for a HIL
    run; NodeConfigError naming ``--run`` when the folder has no readable config."""
    import yaml

    path = Path(run_dir) / "config.yaml"
    try:
        config = yaml.safe_load(path.read_text(encoding="utf-8"))
        if config.get("plant_kind", "sim") != "sim":
            return None
        return [float(x) for x in config["plant"]["J_B"]]
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError, ValueError) as exc:
        raise NodeConfigError(f"--run: {path}: no simulated plant's J_B ({exc})") from None


def build_parser() -> argparse.ArgumentParser:
    """``attitude-view``'s flags (each becomes a ``-p name:=value`` override)."""
    p = argparse.ArgumentParser(
        prog="attitude-view", description="Live Rerun view of a running attitude stack "
        "(see docs/live_view.md). Any --ros-args -p name:=value override also works.")
    add_server_arguments(p, MODES, defaults=False, old_rate="--rate",
                         rate=sc.DEFAULT_DISPLAY_RATE_HZ)
    add_renamed(p, "--view-source", "--source", choices=SOURCES,
                help="recorder: the recorder's display feed; stack: the topics themselves; "
                "auto (default): the feed when offered")
    comma_list(p, "--topics", metavar="TOPIC",
               help="topics to show, comma-separated (default: all of the view)")
    p.add_argument("--run", type=Path, metavar="DIR", help="the run folder of the running "
                   "stack: the view joins its domain (discovery.yaml) and its config.yaml gives "
                   "the simulated plant's true inertia (default: the environment's domain; "
                   "theta_hat is drawn without true values)")
    from attitude_common.domains import add_join_arguments

    add_join_arguments(p, "the running stack", run=False)
    return conventions(p)


def parse_cli(argv: Sequence[str]) -> list[str]:
    """``attitude-view`` flags -> rclpy arguments (flags before ``--ros-args``)."""
    argv = list(argv)
    cut = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    args = build_parser().parse_args(argv[1:cut])
    from attitude_common.domains import JoinArgumentError, join_from_args

    try:  # the run's domain (its discovery.yaml) and the flags over it, before rclpy starts
        join_from_args(args)
    except JoinArgumentError as exc:
        raise NodeConfigError(str(exc)) from None
    ros = argv[cut:]
    extra = _overrides(args)
    if extra:
        ros = (ros or ["--ros-args"]) + extra
    return [argv[0], *ros]


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point (``attitude-view``)."""
    stop = install_stop_handlers()  # the stack's one scheme, first: a signal sets ``stop``
    # Below every node of the stack for the scheduler, from the first thread on (the
    # middleware's and Rerun's threads inherit it): a display yields to the loop.
    with contextlib.suppress(OSError):
        os.nice(VIEW_NICE)
    try:
        argv = parse_cli(list(sys.argv if args is None else args))
    except NodeConfigError as exc:
        print(f"attitude-view: {exc}", file=sys.stderr, flush=True)
        return EXIT_BAD_PARAMETER

    from attitude_common.ros_util import run_configured_node

    return run_configured_node(NODE_NAME, param_specs(), config_from_values, run, stop,
                               argv, failures=(ViewError,),
                               failure_code=EXIT_BAD_PARAMETER, failure_prefix="",
                               prog="attitude-view")


if __name__ == "__main__":
    sys.exit(main())
