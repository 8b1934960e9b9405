"""ROS message types by name, and their flat CDR field layout: one place for both.

``message_class("pkg/msg/Type")`` imports the rosidl Python module lazily and returns the
generated class. A *layout* is the list of a message's primitive leaves in CDR order
(``Field``: dotted path, primitive kind, fixed count), which is all a CDR codec needs. It is
derived two ways, from the same ``.msg`` source:

- ``layout_of_type(ros_type)``: from the installed rosidl class's introspection
  (``get_fields_and_field_types()``, ``SLOT_TYPES``), for the hot-path codecs
  (``attitude_common.cdr``): exactly what rclpy's typesupport serializes;
- ``layout_from_definition(ros_type, text)``: from a ``ros2msg`` definition text (the schema
  a bag stores, see ``docs/logs.md``), for reading logs (``attitude_log.columns``).

``test/unit/test_cdr.py`` checks that both agree for every stack type. Importing this module
imports neither rclpy nor any message package.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from functools import cache
from typing import Any

DEFINITION_SEPARATOR = "=" * 80   # between the types of a ros2msg definition text

# .msg primitive names (the kinds of a Field) -> numpy dtype codes (little endian on the wire)
PRIMITIVES = {"bool": "u1", "byte": "u1", "char": "u1", "uint8": "u1", "int8": "i1",
              "uint16": "u2", "int16": "i2", "uint32": "u4", "int32": "i4", "uint64": "u8",
              "int64": "i8", "float32": "f4", "float64": "f8"}
# rosidl (IDL) basic type names -> .msg primitive names
_IDL_NAMES = {"boolean": "bool", "octet": "byte", "char": "char", "uint8": "uint8",
              "int8": "int8", "uint16": "uint16", "int16": "int16", "uint32": "uint32",
              "int32": "int32", "uint64": "uint64", "int64": "int64", "float": "float32",
              "double": "float64"}


class MessageTypeError(ValueError):
    """A message type that is not installed, or whose layout cannot be derived."""


@dataclass(frozen=True)
class Field:
    """One primitive leaf of a message, in CDR order."""

    path: str          # dotted field name ("header.stamp.sec", "e.x", "q[1].x")
    kind: str          # a PRIMITIVES key, "string", or "seq:<primitive>" (variable array)
    count: int = 1     # fixed array length (1 for scalars)


def split_type(ros_type: str) -> tuple[str, str, str]:
    """("pkg", "msg", "Type") of "pkg/msg/Type" or "pkg/Type"; MessageTypeError otherwise."""
    parts = ros_type.split("/")
    if len(parts) == 2 and all(parts):
        return parts[0], "msg", parts[1]
    if len(parts) == 3 and all(parts):
        return parts[0], parts[1], parts[2]
    raise MessageTypeError(f"not a ROS type name: {ros_type!r} (expected pkg/msg/Type)")


@cache
def message_class(ros_type: str) -> Any:
    """The rosidl-generated Python class of "pkg/msg/Type" (or "pkg/Type"), its module
    imported on first use; MessageTypeError if that type is not installed."""
    pkg, kind, name = split_type(ros_type)
    try:
        cls = getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError):
        raise MessageTypeError(f"message type {ros_type} is not installed") from None
    if not hasattr(cls, "get_fields_and_field_types"):
        raise MessageTypeError(f"{ros_type} is not a message class")
    return cls


# --------------------------------------------------------------------------- from rosidl


def _class_leaves(cls: Any, prefix: str, out: list[Field], depth: int) -> None:
    if depth > 20:
        raise MessageTypeError("message definition nests too deeply to decode")
    from rosidl_parser import definition as d

    for name, slot in zip(cls.get_fields_and_field_types(), cls.SLOT_TYPES, strict=True):
        path = f"{prefix}{name}"
        count, seq, base = 1, False, slot
        if isinstance(slot, d.Array):
            count, base = slot.size, slot.value_type
        elif isinstance(slot, d.AbstractSequence):
            seq, base = True, slot.value_type
        if isinstance(base, d.BasicType):
            if base.typename not in _IDL_NAMES:
                raise MessageTypeError(f"unsupported primitive {base.typename} ({path})")
            kind = _IDL_NAMES[base.typename]
            out.append(Field(path, f"seq:{kind}" if seq else kind, count))
        elif isinstance(base, (d.AbstractString, d.AbstractWString)):
            if seq or count != 1 or isinstance(base, d.AbstractWString):
                raise MessageTypeError(f"cannot decode string arrays or wstrings ({path})")
            out.append(Field(path, "string"))
        elif isinstance(base, d.NamespacedType):
            if seq:
                raise MessageTypeError(f"cannot decode arrays of messages ({path})")
            sub = message_class("/".join((*base.namespaces, base.name)))
            for i in range(count):
                _class_leaves(sub, f"{path}[{i}]." if count > 1 else f"{path}.", out,
                              depth + 1)
        else:
            raise MessageTypeError(f"unsupported field type of {path}")


@cache
def layout_of_type(ros_type: str) -> tuple[Field, ...]:
    """The flat layout of an installed type, from its rosidl class (imported lazily)."""
    out: list[Field] = []
    _class_leaves(message_class(ros_type), "", out, 0)
    return tuple(out)


# --------------------------------------------------------------------------- from text


def _parse_definitions(text: str) -> dict[str, list[tuple[str, str]]]:
    """{type name: [(field type, field name)]} of a ros2msg schema text; the first entry
    is keyed ""."""
    out: dict[str, list[tuple[str, str]]] = {}
    name = ""
    current: list[tuple[str, str]] = []
    for line in text.splitlines():
        if line.startswith(DEFINITION_SEPARATOR):
            out[name] = current
            name, current = "?", []
            continue
        if line.startswith("MSG: ") and name == "?":
            name = line[5:].strip()
            continue
        code = line.split("#", 1)[0].strip()
        if not code:
            continue
        tokens = code.split()
        if len(tokens) < 2 or "=" in tokens[1] or (len(tokens) > 2 and tokens[2].startswith("=")):
            continue   # constant
        current.append((tokens[0], tokens[1]))
    out[name] = current
    return out


def _flatten(defs: dict[str, list[tuple[str, str]]], type_key: str, package: str,
             prefix: str, out: list[Field], depth: int = 0) -> None:
    if depth > 20:
        raise MessageTypeError("message definition nests too deeply to decode")
    for ftype, fname in defs[type_key]:
        base, count, seq = ftype, 1, False
        if "[" in ftype:
            base, rest = ftype.split("[", 1)
            rest = rest.rstrip("]")
            if rest and not rest.startswith("<="):
                count = int(rest)
            else:
                seq = True
        base = base.split("<=", 1)[0]
        path = f"{prefix}{fname}"
        if base in PRIMITIVES:
            out.append(Field(path, f"seq:{base}" if seq else base, count))
        elif base in ("string", "wstring"):
            if seq or count != 1:
                raise MessageTypeError(f"cannot column-decode string arrays ({path})")
            out.append(Field(path, "string"))
        else:
            full = base if "/" in base else f"{package}/{base}"
            if full == "Header":
                full = "std_msgs/Header"
            key = full if full in defs else full.replace("/msg/", "/")
            if key not in defs:
                raise MessageTypeError(f"type {full} of {path} is not in the schema")
            if seq:
                raise MessageTypeError(f"cannot column-decode arrays of messages ({path})")
            for i in range(count):
                sub = f"{path}[{i}]." if count > 1 else f"{path}."
                _flatten(defs, key, key.split("/", 1)[0], sub, out, depth + 1)


def layout_from_definition(ros_type: str, text: str) -> tuple[Field, ...]:
    """The flat layout of ``ros_type`` from its ros2msg definition text (as a bag stores it:
    the type's .msg text, then each dependency after a separator and ``MSG: pkg/Type``)."""
    out: list[Field] = []
    _flatten(_parse_definitions(text), "", ros_type.split("/", 1)[0], "", out)
    return tuple(out)
