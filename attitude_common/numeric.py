"""Numbers that YAML 1.1 leaves as strings, for the loaders of scenario (and campaign) files.

PyYAML implements YAML 1.1, whose float pattern needs a dot: ``1e-4``, ``-2E3`` and ``1e3``
load as the *strings* '1e-4', '-2E3', '1e3', while YAML 1.2 and the ROS 2 parameter-file
parser (rcl_yaml_param_parser) read them as floats. ``number_from_text`` turns such a string
back into the number it spells, so a file means the same to our checks as to ROS.

The rules (``test/unit/test_scenario_numbers.py``):

- only a string that is exactly a decimal number is converted: optional sign, digits with an
  optional dot (or a leading dot), optional exponent (``1e-4``, ``-2E3``, ``+1.5e+2``,
  ``.5``, ``3.``). No surrounding spaces, underscores, hex, ``inf`` or ``nan``.
- a float key (``integer=False``) gets a float; a result that is not finite (``1e400``)
  is not converted, so the caller's check refuses it.
- an integer key (``integer=True``) gets an int only from an integer literal (``'42'``,
  ``'-7'``). ``'1e3'`` stays a string and is refused: in YAML 1.2 and in a ROS 2 parameter
  file it is a float, and a float is refused for an integer parameter there and here
  (``integral_hint`` lets the message suggest ``1000``).

No rclpy and nothing but the standard library: any loader can import it.
"""

from __future__ import annotations

import math
import re
from typing import Any

_DECIMAL = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_INTEGER = re.compile(r"[+-]?[0-9]+")


def number_from_text(value: Any, *, integer: bool = False) -> Any:
    """The number a string ``value`` spells (float, or int with ``integer``), per the module
    rules; any other value, and a string that is not such a number, unchanged (the caller
    refuses it, naming its key)."""
    if not isinstance(value, str):
        return value
    if integer:
        return int(value) if _INTEGER.fullmatch(value) else value
    if not _DECIMAL.fullmatch(value):
        return value
    x = float(value)
    return x if math.isfinite(x) else value


def integral_hint(value: Any) -> str:
    """`` (write N)`` when ``value`` (a number or a numeric string) is a whole number given
    in a float form, for an integer key's error message; "" otherwise."""
    x = number_from_text(value) if isinstance(value, str) else value
    if isinstance(x, float) and math.isfinite(x) and x.is_integer():
        return f" (write {int(x)})"
    return ""


__all__ = ["integral_hint", "number_from_text"]
