"""What every node of the stack shares: parameters with descriptors, QoS, conversions, main.

Node layer only (imports rclpy); the cores never import this module.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Vector3
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from attitude_ctrl.interfaces import TopicSpec
from attitude_ctrl.rclpy_internals import RCL_ERRORS, takes_message_info, wait_set

EXIT_BAD_PARAMETER = 2


class NodeConfigError(ValueError):
    """A node parameter has a bad value; the message names the parameter."""


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter: default, unit, meaning, allowed range or choices."""

    name: str
    default: Any
    description: str
    unit: str = ""
    low: float | None = None       # inclusive bounds, for numbers
    high: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = True         # most parameters shape the run and must not change mid-run

    def problem(self, value: Any) -> str | None:
        """Why ``value`` breaks this spec's choices or range, or None when it fits."""
        if self.choices and value not in self.choices:
            return f"{value!r} is not one of {', '.join(self.choices)}"
        if isinstance(value, int | float) and not isinstance(value, bool):
            if self.low is not None and value < self.low:
                return f"{value} is below {self.low} [{self.unit}]"
            if self.high is not None and value > self.high:
                return f"{value} is above {self.high} [{self.unit}]"
        return None

    def descriptor(self) -> ParameterDescriptor:
        text = self.description + (f" [{self.unit}]" if self.unit else "")
        if self.choices:
            text += f" (one of: {', '.join(self.choices)})"
        d = ParameterDescriptor(name=self.name, description=text, read_only=self.read_only)
        if isinstance(self.default, bool):
            return d
        if isinstance(self.default, float) and (self.low is not None or self.high is not None):
            d.floating_point_range = [FloatingPointRange(
                from_value=-sys.float_info.max if self.low is None else float(self.low),
                to_value=sys.float_info.max if self.high is None else float(self.high), step=0.0)]
        elif isinstance(self.default, int) and (self.low is not None or self.high is not None):
            d.integer_range = [IntegerRange(
                from_value=-(2**63) if self.low is None else int(self.low),
                to_value=2**63 - 1 if self.high is None else int(self.high), step=0)]
        return d


SCHED_PRIORITY = ParamSpec(
    "sched_priority", 0, "SCHED_FIFO real-time priority of every thread of this process "
    "(1-99; e.g. 80 for the realtime loop, so that no time-sharing process on the machine, "
    "such as the recorder, delays it); 0 keeps the default scheduler. Needs root or "
    "CAP_SYS_NICE", "-", low=0, high=99)


def apply_sched_priority(priority: int, node: Node | None = None) -> int:
    """Put every thread of this process (the middleware's receive threads too) under
    SCHED_FIFO at ``priority``; threads started later inherit it. Returns how many threads
    were set, and says so in ``node``'s log; 0 leaves the scheduler alone. NodeConfigError
    naming ``sched_priority`` when the process may not do it."""
    if priority == 0:
        return 0
    n = 0
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(priority))
            n += 1
        except ProcessLookupError:  # the thread ended meanwhile
            continue
        except PermissionError:
            raise NodeConfigError(f"sched_priority: {priority} needs root or CAP_SYS_NICE "
                                  f"(SCHED_FIFO was refused); use 0 for the default "
                                  f"scheduler") from None
    if node is not None:
        node.get_logger().info(f"SCHED_FIFO priority {priority} on {n} threads")
    return n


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


def qos_profile(spec: TopicSpec) -> QoSProfile:
    """The rclpy QoS of a stack topic."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local
                    else DurabilityPolicy.VOLATILE))


def vec3(msg: Vector3) -> np.ndarray:
    return np.array((msg.x, msg.y, msg.z), dtype=float)


def to_vector3(v: Sequence[float] | np.ndarray) -> Vector3:
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(stamp_ns: int) -> Time:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


class LeanSpinner:
    """Wait on a node's subscriptions and run their callbacks, with little Python per turn.

    rclpy's executors rebuild the wait set, enter a context manager per entity and go
    through generators on every turn: measured here at ~0.25 ms of Python per turn, more
    than the DDS round trip itself, and on the lockstep critical path twice per sample.
    This spinner keeps one wait set over a fixed list of subscriptions (no timers, services
    or guard conditions: the lockstep nodes have none) and drains each ready queue.
    The subscriptions must outlive the spinner. A shutdown (SIGINT, SIGTERM) is seen at the
    next turn, so keep timeouts short.
    """

    def __init__(self, node: Node, subscriptions: Sequence[Any] | None = None,
                 events: bool = False) -> None:
        """``events``: also wait on the subscriptions' QoS event handlers (message lost,
        incompatible QoS) and run their callbacks."""
        self.context = node.context
        self.subs = list(node.subscriptions if subscriptions is None else subscriptions)
        self.events = [h for s in self.subs for h in s.event_handlers] if events else []
        self._wait_set = wait_set(len(self.subs), len(self.events), self.context)
        self._with_info = [takes_message_info(s) for s in self.subs]

    def spin_once(self, timeout_s: float) -> int:
        """Wait up to ``timeout_s`` [s]; run every callback that is ready; return how many.

        Raises ExternalShutdownException once the context is shut down."""
        ws = self._wait_set
        ws.clear_entities()
        for sub in self.subs:
            ws.add_subscription(sub.handle)
        for handler in self.events:
            handler.add_to_wait_set(ws)
        ws.wait(int(timeout_s * 1e9))
        if not self.context.ok():
            raise ExternalShutdownException()
        ready = ws.get_ready_entities("subscription")
        n = 0
        for handler in self.events:
            if handler.is_ready(ws) and (data := handler.take_data()) is not None:
                handler.callback(data)
        for sub, with_info in zip(self.subs, self._with_info, strict=True):
            if sub.handle.pointer in ready:
                while (taken := self._take(sub)) is not None:
                    if with_info:
                        sub.callback(taken[0], taken[1])
                    else:
                        sub.callback(taken[0])
                    n += 1
        return n

    def _take(self, sub: Any) -> Any:
        """One message or None; a shutdown (a signal) racing the take ends the spin."""
        try:
            return sub.handle.take_message(sub.msg_type, sub.raw)
        except RuntimeError:
            if not self.context.ok():
                raise ExternalShutdownException() from None
            raise

    def spin(self) -> None:
        """Run until shutdown."""
        while True:
            self.spin_once(0.1)


def _ignore_signal(_signum: int, _frame: object) -> None:
    """Python-level no-op; rclpy's handler has already shut the context down."""


def run_node(make_node: Callable[[], Node], name: str, args: list[str] | None = None,
             spin: Callable[[Node], None] | None = None) -> int:
    """Init rclpy, build the node, spin it until shutdown; return the process exit code.

    A NodeConfigError at construction prints one line naming the parameter and returns 2
    (no traceback). SIGINT and SIGTERM end the spin cleanly and return 0. ``spin`` replaces
    ``rclpy.spin`` for nodes that run their own loop (the lockstep plant); it may raise
    SystemExit with the node's exit code.
    """
    # rclpy's own handler shuts the context down on SIGINT/SIGTERM, which ends the spin
    # (ExternalShutdownException). The Python KeyboardInterrupt it chains to would land on
    # an arbitrary line, even in the cleanup below, and print a traceback into the log.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _ignore_signal)
    rclpy.init(args=sys.argv if args is None else args)
    node: Node | None = None
    try:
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
