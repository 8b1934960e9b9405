"""Checks of numeric parameters of the pure cores, one wording for every core.

The cores' parameter classes (controller, plant, reference trajectories) take numbers from
scenario files, ROS parameters and Python callers alike; a bad one is refused with a
ValueError naming the parameter. Pure Python, no numpy, no rclpy.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["as_float", "finite_float", "nonneg_float", "positive_float"]


def as_float(value: Any, name: str) -> float:
    """``float(value)``, or ValueError naming ``name`` when it is not a number.

    Parameters
    ----------
    value : Any
        The parameter as given, in its own unit.
    name : str
        The parameter's name (it carries the unit).

    Returns
    -------
    float
        The number, in the parameter's unit (not checked for finiteness).
    """
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: not a number ({value!r})") from None


def finite_float(value: Any, name: str) -> float:
    """``as_float``, and ValueError ``<name>: not finite`` for inf or NaN."""
    x = as_float(value, name)
    if not math.isfinite(x):
        raise ValueError(f"{name}: not finite")
    return x


def positive_float(value: Any, name: str) -> float:
    """``as_float``, and ValueError unless finite and > 0."""
    x = as_float(value, name)
    if not math.isfinite(x) or x <= 0.0:
        raise ValueError(f"{name}: must be finite and > 0 (got {value!r})")
    return x


def nonneg_float(value: Any, name: str) -> float:
    """``as_float``, and ValueError unless finite and >= 0."""
    x = as_float(value, name)
    if not math.isfinite(x) or x < 0.0:
        raise ValueError(f"{name}: must be finite and >= 0 (got {value!r})")
    return x
