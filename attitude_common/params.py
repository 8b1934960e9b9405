"""Parameter specs of the stack's nodes, importable without rclpy.

``ParamSpec`` (default, unit, meaning, range or choices) and ``NodeConfigError`` are shared by
the nodes (which declare the specs through ``attitude_common.ros_util.declare_parameters``) and
by the scenario schema (which checks a scenario file against the same specs without starting
ROS). ``rcl_interfaces`` is imported only when a node asks for a descriptor.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from attitude_common.cli import Exit
from attitude_common.numeric import integral_hint, number_from_text

if TYPE_CHECKING:
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.node import Node

EXIT_BAD_PARAMETER = Exit.USAGE  # docs/cli.md, "Exit codes"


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

    def coerce(self, value: Any, key: str | None = None) -> Any:
        """``value`` checked against this spec's type (the default's), range and choices, a
        numeric string such as '1e-4' read as a number (``attitude_common.numeric``); an int
        for a float parameter becomes a float. NodeConfigError naming ``key`` (default: the
        parameter's name) otherwise: what a scenario, a campaign and a hosted law's
        parameters are all checked with.

        Parameters
        ----------
        value : Any
            The given value (from YAML or a mapping).
        key : str, optional
            The name the message uses (e.g. ``controller.Kp``).

        Returns
        -------
        Any
            The value as the node declares it.
        """
        key = key or self.name
        d = self.default
        if isinstance(d, bool):
            if not isinstance(value, bool):
                raise NodeConfigError(f"{key}: expected true/false, got {value!r}")
        elif isinstance(d, float):
            value = number_from_text(value)
            if not _finite_number(value):
                raise NodeConfigError(f"{key}: expected a finite number [{self.unit}], got "
                                      f"{value!r}")
            value = float(value)
        elif isinstance(d, int):
            value = number_from_text(value, integer=True)
            if isinstance(value, bool) or not isinstance(value, int):
                raise NodeConfigError(f"{key}: expected an integer [{self.unit}], got "
                                      f"{value!r}{integral_hint(value)}")
        elif isinstance(d, str):
            if not isinstance(value, str):
                raise NodeConfigError(f"{key}: expected a string, got {value!r}")
        elif isinstance(d, list) and d and isinstance(d[0], str):
            if not isinstance(value, list) or not all(isinstance(x, str) for x in value):
                raise NodeConfigError(f"{key}: expected a list of strings, got {value!r}")
        elif isinstance(d, list):
            value = _number_list(value, key, self.unit, len(d))
        if (problem := self.problem(value)) is not None:
            raise NodeConfigError(f"{key}: {problem}")
        return value

    def descriptor(self) -> ParameterDescriptor:
        """The rcl_interfaces descriptor a node declares this parameter with."""
        from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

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


def _finite_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(
        value)


def _number_list(value: Any, key: str, unit: str, n: int) -> list[float]:
    """``value`` as a list of ``n`` finite floats (``ParamSpec.coerce``)."""
    if isinstance(value, list | tuple):
        value = [number_from_text(x) for x in value]
    if not isinstance(value, list) or not all(_finite_number(x) for x in value):
        raise NodeConfigError(f"{key}: expected a list of finite numbers [{unit}], got "
                              f"{value!r}")
    if len(value) != n:
        raise NodeConfigError(f"{key}: expected {n} values, got {len(value)}")
    return [float(x) for x in value]


def check_values(specs: tuple[ParamSpec, ...] | list[ParamSpec], given: Any,
                 section: str) -> dict[str, Any]:
    """Every parameter of ``specs``: the given value checked (``ParamSpec.coerce``) or the
    default. NodeConfigError naming ``section.key`` for a bad or unknown key.

    Parameters
    ----------
    specs : sequence of ParamSpec
        The parameters.
    given : mapping or None
        The given values by name.
    section : str
        The prefix of the names in messages (``controller``).

    Returns
    -------
    dict
        name -> value, in the order of ``specs``.
    """
    given = {} if given is None else given
    if not isinstance(given, dict):
        raise NodeConfigError(f"{section}: expected a mapping of parameters, got {given!r}")
    by_name = {s.name: s for s in specs}
    out: dict[str, Any] = {}
    for key, value in given.items():
        if key not in by_name:
            raise NodeConfigError(f"{section}.{key}: unknown parameter (known: "
                                  f"{', '.join(sorted(by_name))})")
        out[key] = by_name[key].coerce(value, f"{section}.{key}")
    return {s.name: out[s.name] if s.name in out else _copy(s.default) for s in specs}


def _copy(value: Any) -> Any:
    return list(value) if isinstance(value, list) else value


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
