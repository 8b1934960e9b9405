"""Deterministic, distinctive instances of every msg_defs message, and a field-by-field diff.

Shared by the cross-process test and its sender process: both build the same expected
message from the type's own introspection, so a field added to a .msg file is covered
without editing the test.
"""

from __future__ import annotations

import math
from typing import Any

import msg_defs.msg
from attitude_common.msg_types import message_class

FLOAT_TYPES = {"double", "float"}
INT_BITS = {"uint8": 8, "uint16": 16, "uint32": 32, "uint64": 64, "int8": 8, "int16": 16,
            "int32": 32, "int64": 64, "octet": 8, "char": 8, "byte": 8}


def message_types() -> dict[str, type]:
    """Every message class that msg_defs generates, by name."""
    return {name: getattr(msg_defs.msg, name) for name in dir(msg_defs.msg)
            if not name.startswith("_") and hasattr(getattr(msg_defs.msg, name),
                                                    "get_fields_and_field_types")}


def _value(type_name: str, salt: int) -> Any:
    """A value of ``type_name`` that differs for each salt (and from the default)."""
    if type_name in FLOAT_TYPES:
        # exactly representable in float32 too, never 0, sign alternates
        return (-1.0) ** salt * (0.5 + salt * 0.25)
    if type_name in INT_BITS:
        bits = INT_BITS[type_name]
        unsigned = type_name.startswith(("uint", "octet", "byte", "char"))
        top = 2**bits - 1 if unsigned else 2 ** (bits - 1) - 1
        return top - salt % 5  # near the top of the range catches truncation
    if type_name == "boolean":
        return True
    if type_name == "string":
        return f"field-{salt}-µ"  # non-ASCII catches encoding slips
    raise TypeError(type_name)


def fill(msg_cls: type, salt: int = 1) -> Any:
    """Build an instance of ``msg_cls`` with every field set to a distinctive value."""
    msg = msg_cls()
    for i, (field, type_name) in enumerate(msg_cls.get_fields_and_field_types().items()):
        s = salt * 31 + i + 1
        if type_name.endswith("]"):
            base, _, size = type_name[:-1].partition("[")
            n = int(size) if size else 3
            setattr(msg, field, [_value(base, s + j) for j in range(n)])
        elif type_name.startswith("sequence<"):  # unbounded: a few distinct elements
            base = type_name[len("sequence<"):-1]
            setattr(msg, field, [_value(base, s + j) for j in range(3)])
        elif "/" in type_name:
            setattr(msg, field, fill(message_class(type_name), s))
        else:
            setattr(msg, field, _value(type_name, s))
    return msg


def to_plain(msg: Any) -> Any:
    """A message as nested dicts and lists of Python scalars, for comparison and JSON."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {f: to_plain(getattr(msg, f)) for f in msg.get_fields_and_field_types()}
    if hasattr(msg, "tolist"):
        return msg.tolist()
    if isinstance(msg, list | tuple):
        return [to_plain(v) for v in msg]
    return msg


def diff(expected: Any, actual: Any, path: str = "") -> list[str]:
    """Every leaf where ``actual`` differs from ``expected``, as 'path: expected != actual'."""
    if isinstance(expected, dict):
        out = []
        for key in expected.keys() | actual.keys():
            out += diff(expected.get(key), actual.get(key), f"{path}.{key}")
        return out
    if isinstance(expected, list):
        if not isinstance(actual, list) or len(actual) != len(expected):
            return [f"{path}: {expected!r} != {actual!r}"]
        return [d for i, (e, a) in enumerate(zip(expected, actual, strict=True))
                for d in diff(e, a, f"{path}[{i}]")]
    same = (math.isclose(expected, actual, rel_tol=0, abs_tol=0)
            if isinstance(expected, float) and isinstance(actual, float) else expected == actual)
    return [] if same else [f"{path}: {expected!r} != {actual!r}"]
