"""What every node of the stack shares: parameters with descriptors, QoS, conversions, main.

Node layer only (imports rclpy); the cores never import this module.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any, TypeVar

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Vector3
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from attitude_common import cdr
from attitude_common.cli import Exit, node_cli
from attitude_common.interfaces import TopicSpec
from attitude_common.lockstep import EXIT_LOCKSTEP_TIMEOUT, AnswerWait
from attitude_common.log_gate import LogGate
from attitude_common.params import EXIT_BAD_PARAMETER, NodeConfigError, ParamSpec

# LeanSpinner: re-exported, the nodes import it from here
from attitude_common.rclpy_internals import RCL_ERRORS, LeanSpinner
from attitude_common.shutdown import ignore_stop_signals, install_stop_handlers

EXIT_START_TIMEOUT = Exit.START_TIMEOUT  # the start gate: the start condition never came


def declare_parameters(node: Node, specs: Sequence[ParamSpec]) -> dict[str, Any]:
    """Declare ``specs`` on ``node`` and return their values, checked against the specs.

    Raises NodeConfigError naming the parameter for a wrong type, a value out of range or
    not among the choices. Parameters the node does not know (``use_sim_time``...) are left
    to rclpy.
    """
    values: dict[str, Any] = {}
    for spec in specs:
        try:
            param = node.declare_parameter(spec.name, spec.default, spec.descriptor())
        except ParameterException as exc:  # type mismatch or out of the descriptor's range
            raise NodeConfigError(f"{spec.name}: {exc}") from None
        except Exception as exc:  # rclpy raises a few unrelated types for bad overrides
            raise NodeConfigError(f"{spec.name}: {exc}") from None
        value = param.value
        if isinstance(spec.default, float) and isinstance(value, int):
            value = float(value)
        if isinstance(value, float) and not np.isfinite(value):
            raise NodeConfigError(f"{spec.name}: must be finite, got {value}")
        if (problem := spec.problem(value)) is not None:
            raise NodeConfigError(f"{spec.name}: {problem}")
        values[spec.name] = list(value) if isinstance(value, tuple | list | np.ndarray) else value
    node.add_on_set_parameters_callback(_accept_all)
    return values


def _accept_all(_params: list[Any]) -> SetParametersResult:
    """Read-only descriptors already guard what must not change; accept anything else,
    including parameters this node does not declare (``use_sim_time`` must keep working)."""
    return SetParametersResult(successful=True)


def qos_profile(spec: TopicSpec, history: bool = False) -> QoSProfile:
    """The rclpy QoS of a stack topic; ``history``: this endpoint takes part in the topic's
    ``offered_history`` (its writers, and a reader that asks for the history)."""
    durable = spec.transient_local or (history and spec.offered_history)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if durable else DurabilityPolicy.VOLATILE)


def vec3(msg: Vector3) -> np.ndarray:
    return np.array((msg.x, msg.y, msg.z), dtype=float)


def to_vector3(v: Sequence[float] | np.ndarray) -> Vector3:
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(stamp_ns: int) -> Time:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


def wait_for_start(node: Node, started: Callable[[], bool], attitude_pub: Any,
                   torque_sub: Any, min_attitude_subscribers: int, timeout_s: float,
                   spin_once: Callable[[], None], other_pubs: Sequence[Any] = ()) -> None:
    """The start gate of whatever takes the plant's place (this node, the HIL bridge).

    Waits until the start signal came (``started``), the attitude publisher has
    ``min_attitude_subscribers`` matched subscribers and a torque publisher is matched, and
    the attitude publisher and ``other_pubs`` have matched every subscriber the graph shows
    on their topics: a count alone is fooled by an observer (a test's listener, a viewer)
    that matched before the recorder, which then missed the first samples (seen). After
    ``timeout_s`` [s] of steady time it logs what is missing and exits with code 4.
    """
    steady = Clock(clock_type=ClockType.STEADY_TIME)
    deadline = steady.now().nanoseconds + round(timeout_s * 1e9)
    pubs = [attitude_pub, *(p for p in other_pubs if p is not None)]

    def unmatched() -> list[str]:
        return [f"{p.topic_name} {p.get_subscription_count()}/{n}" for p in pubs
                if p.get_subscription_count() < (n := node.count_subscribers(p.topic_name))]

    def ready() -> bool:
        return (started() and attitude_pub.get_subscription_count() >= min_attitude_subscribers
                and torque_sub.get_publisher_count() >= 1 and not unmatched())

    while not ready():
        if steady.now().nanoseconds > deadline:
            node.get_logger().error(
                f"start condition not met within start_timeout_s = {timeout_s:g} s: attitude "
                f"subscribers {attitude_pub.get_subscription_count()}/"
                f"{min_attitude_subscribers}, torque publishers "
                f"{torque_sub.get_publisher_count()}/1, start signal "
                f"{'received' if started() else 'missing'}, subscribers on the graph not yet "
                f"matched: {unmatched() or 'none'}")
            raise SystemExit(EXIT_START_TIMEOUT)
        spin_once()


def answer_wait_turn(node: Node, wait: AnswerWait, now_ns: int, clock_pub: Any,
                     timeout_s: float, hint: str) -> bool:
    """One turn of a lockstep node's wait for the answer to ``wait``'s sample, at ``now_ns``
    [ns, steady clock]: publish the first /clock tick again when ``wait`` says so (returns
    True then), and past the deadline log which sample went unanswered in
    ``timeout_s`` [s] (with ``hint``) and exit with EXIT_LOCKSTEP_TIMEOUT."""
    retried = clock_pub is not None and wait.retry_clock(now_ns)
    if retried:
        node.get_logger().warning(f"no answer to seq {wait.seq} yet: publishing /clock "
                                  f"{wait.stamp_ns * 1e-9:.3f} s again")
        clock_pub.publish(cdr.encode_clock(wait.stamp_ns))
    if wait.timed_out(now_ns):
        node.get_logger().error(
            f"lockstep: no torque answered sample seq {wait.seq} (t = "
            f"{wait.stamp_ns * 1e-9:.3f} s) within lockstep_timeout_s = {timeout_s:g} s; "
            f"{hint}")
        raise SystemExit(EXIT_LOCKSTEP_TIMEOUT)
    return retried


class StackNode(Node):
    """A node of the stack: its declared parameters, checked (``v``: name -> value, from
    ``specs``; NodeConfigError naming a bad one), and a gate for the warnings of its input
    paths (``log_gate``: at most one per kind and second, decided cheaply, see
    ``attitude_common.log_gate``)."""

    def __init__(self, name: str, specs: Sequence[ParamSpec]) -> None:
        super().__init__(name)
        self.log_gate = LogGate(1.0)
        self.v = declare_parameters(self, specs)

    def take_torque(self, intake: Any, data: bytes, refused: str) -> cdr.TorqueSample | None:
        """A raw TorqueCommand through a plant-side node's ``intake``
        (``attitude_common.answers.TorqueIntake``): the command to act on, or None for one
        it refused (counted there; one gated warning here, ``refused`` its verb: "rejected",
        "not sent")."""
        taken = intake.take(data)
        if taken.refused is None:
            return taken.cmd  # type: ignore[no-any-return]  # TorqueIntake.take's
        if self.log_gate(taken.refused):
            self.get_logger().warning(f"{refused} {taken.why}")
        return None


def wait_until_listed(node: Node, pub: Any, timeout_s: float) -> None:
    """A restarted node, before it publishes (docs/supervision.md): return once the
    launcher's list of the run's writers (``/stack/run_writers``, transient local: the
    recorder writes only listed writers) names ``pub``'s writer. A restarted node has a new
    DDS identity, and the launcher lists it once the graph shows every topic of the new
    instance. SystemExit(EXIT_START_TIMEOUT) after ``timeout_s`` [s]."""
    from attitude_common import interfaces as itf
    from attitude_common.rclpy_internals import publisher_gid
    from msg_defs.msg import RunWriters

    mine = publisher_gid(pub)
    listed = [False]

    def heard(msg: Any) -> None:
        gids = bytes(msg.gids)
        listed[0] = listed[0] or any(gids[i:i + 16] == mine for i in range(0, len(gids), 16))

    sub = node.create_subscription(RunWriters, itf.RUN_WRITERS.name, heard,
                                   qos_profile(itf.RUN_WRITERS))
    steady = Clock(clock_type=ClockType.STEADY_TIME)
    deadline = steady.now().nanoseconds + round(timeout_s * 1e9)
    spinner = LeanSpinner(node, [sub])
    try:
        while not listed[0]:
            if steady.now().nanoseconds > deadline:
                node.get_logger().error(f"restored, but {itf.RUN_WRITERS.name} did not name "
                                        f"this node's writers within {timeout_s:g} s")
                raise SystemExit(EXIT_START_TIMEOUT)
            if not node.context.ok():
                raise ExternalShutdownException()
            spinner.spin_once(0.05)
    finally:
        node.destroy_subscription(sub)
    node.get_logger().info(f"{itf.RUN_WRITERS.name} names this node's writers")


@contextmanager
def scoped_environ(env: Mapping[str, str] | None) -> Iterator[None]:
    """``env``'s variables in ``os.environ`` for the block only, then as they were ("" unsets
    one for the block). For an rclpy context that must join a run's discovery: the
    middleware reads ROS_DOMAIN_ID and the discovery settings when the context starts, and
    Fast DDS its profiles file when the context's participant is made, at its first node:
    create both inside the block. The process's own environment is left as it was."""
    saved = {k: os.environ.get(k) for k in (env or {})}
    try:
        for key, value in (env or {}).items():
            if value:
                os.environ[key] = value
            else:
                os.environ.pop(key, None)
        yield
    finally:
        for key, old in saved.items():
            if old is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = old


def private_context(args: Sequence[str] | None = None, *, signals: bool = False) -> Any:
    """A private rclpy Context, initialized: how every tool of the stack (the launcher's
    graph node, the remote supervisor, ``attitude-log play``/``resim``, ``attitude-stack
    topics/echo/params``) and ``run_configured_node`` start rclpy. Node processes use the
    global context instead (``run_node``: rclpy.spin and its signal scheme need it). These
    are the only two places rclpy is initialized.

    Parameters
    ----------
    args : sequence of str, optional
        Command-line arguments (``--ros-args ...``); none by default.
    signals : bool
        Install rclpy's SIGINT/SIGTERM handlers (default: no; the tools handle the signals
        themselves, ``attitude_common.shutdown``).

    Returns
    -------
    rclpy.context.Context
        Shut it down with ``rclpy.shutdown(context=...)`` (or ``context.try_shutdown()``).
    """
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    rclpy.init(args=None if args is None else list(args), context=context,
               signal_handler_options=(SignalHandlerOptions.ALL if signals
                                       else SignalHandlerOptions.NO))
    return context


def run_configured_node(name: str, specs: Sequence[ParamSpec],  # noqa: PLR0913  the node runner's hooks and CLI texts, keyword-only
                        to_config: Callable[[dict[str, Any]], Any],
                        run: Callable[[Node, Any, Any], int], stop: Any,
                        args: Sequence[str] | None = None,
                        failures: tuple[type[BaseException], ...] = (),
                        failure_code: int = 1, failure_prefix: str = "failed: ",
                        on_node: Callable[[Node], None] | None = None,
                        summary: str = "", prog: str | None = None) -> int:
    """The main of a node that runs its own loop until ``stop`` (a shutdown.StopEvent the caller
    got from ``attitude_common.shutdown`` before anything else) is set: the recorder, the
    viewer, the Foxglove endpoint.

    rclpy is initialized in a context of its own with rclpy's signal handlers off (a signal
    only sets ``stop``), the parameters are declared and frozen by ``to_config``, then
    ``run(node, config, stop)`` gives the exit code. Exit EXIT_BAD_PARAMETER with one line
    naming a bad ``--ros-args`` argument or parameter (a NodeConfigError or ValueError of
    ``to_config``); ``failure_code`` with one line for an exception among ``failures`` (or
    the exception's own ``exit_code``, e.g. ``attitude_view.servers.PortInUseError``).
    ``on_node`` sees the node once its parameters are read (e.g. to warn about unknown ones).
    ``-h``/``--help``/``--version`` before ``--ros-args`` print (``summary``, the parameters)
    and return 0 before rclpy starts (``attitude_common.cli.node_cli``; ``prog``: the
    console name, by default ``name``).
    """

    if (code := node_cli(prog or name, name, summary, specs, args)) is not None:
        return code

    try:
        context = private_context(sys.argv if args is None else args)
    except Exception as exc:  # bad --ros-args: rclpy raises its own error types
        print(f"{name}: invalid arguments: {exc}", file=sys.stderr, flush=True)
        return EXIT_BAD_PARAMETER
    node = None
    try:
        node = Node(name, context=context)
        try:
            config = to_config(declare_parameters(node, specs))
        except NodeConfigError as exc:
            print(f"{name}: invalid parameter {exc}", file=sys.stderr, flush=True)
            return EXIT_BAD_PARAMETER
        if on_node is not None:
            on_node(node)
        return run(node, config, stop)
    except failures as exc:
        print(f"{name}: {failure_prefix}{exc}", file=sys.stderr, flush=True)
        return int(getattr(exc, "exit_code", failure_code))
    finally:
        if node is not None:
            node.destroy_node()
        if context.ok():
            rclpy.shutdown(context=context)
        ignore_stop_signals()   # the process exits next: a late stop must not kill it


NodeT = TypeVar("NodeT", bound=Node)


def run_node(make_node: Callable[[], NodeT], name: str, args: list[str] | None = None,
             spin: Callable[[NodeT], None] | None = None, *, ros_name: str = "",
             specs: Sequence[ParamSpec] = (), summary: str = "") -> int:
    """Init rclpy, build the node, spin it until shutdown; return the process exit code.

    ``-h``/``--help``/``--version`` before ``--ros-args`` print the node's help (``summary``,
    its ROS node name ``ros_name`` and its parameters ``specs``) or version and return 0
    without starting rclpy (``attitude_common.cli.node_cli``).

    A NodeConfigError at construction prints one line naming the parameter and returns 2
    (no traceback). SIGINT and SIGTERM end the spin cleanly and return 0. ``spin`` replaces
    ``rclpy.spin`` for nodes that run their own loop (the lockstep plant); it may raise
    SystemExit with the node's exit code.
    """
    # The stack's one scheme (attitude_common.shutdown): the Python handlers only set a stop
    # event, installed before rclpy.init. rclpy's own handler, which init installs and which
    # chains to ours, shuts the context down from C and so ends the spin
    # (ExternalShutdownException) even inside a middleware wait. Python's default handler
    # would raise KeyboardInterrupt on an arbitrary line, even in the cleanup below.
    if (code := node_cli(name, ros_name or name, summary, specs, args)) is not None:
        return code
    install_stop_handlers()
    rclpy.init(args=sys.argv if args is None else args)
    node: Node | None = None
    try:
        # rclpy.spin's (global) executor, made before the node says it is ready: made after a
        # stop signal has shut the context down, its guard conditions fail half-built and
        # their __del__ prints tracebacks into the log (17 of 30 stops sent right after
        # "reference ready" in realtime, before this)
        rclpy.get_global_executor()
        try:
            node = make_node()
        except NodeConfigError as exc:
            print(f"{name}: invalid parameter {exc}", file=sys.stderr, flush=True)
            return EXIT_BAD_PARAMETER
        (spin or rclpy.spin)(node)
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    except RCL_ERRORS:
        if rclpy.ok():
            raise
        return 0  # the signal shut the context down under a wait or a take: a clean stop
    except SystemExit as exc:
        return int(exc.code or 0)
    finally:
        close = getattr(node, "close", None)
        if callable(close):
            close()
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        ignore_stop_signals()   # the process exits next: a late stop must not kill it
