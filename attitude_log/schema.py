"""The rosbag2 MCAP format shared by the bag writer, reader and salvage scanner.

Library only (no rclpy). What rosbag2 (Jazzy) writes with its MCAP storage plugin: the
constants of the layout (``metadata.yaml`` version, MCAP profile, encodings), ``BagError``,
the ``ros2msg`` schema text of a type, byte for byte as rosbag2 builds it from the installed
``.msg`` files (``message_definition_text``), its RIHS01 hash, and the offered-QoS records of
``metadata.yaml`` (``qos_dict``). ``docs/logs.md`` describes the format; the writer is
``attitude_log.writer``, the reader ``attitude_log.reader``, the salvage scanner of cut-off
files ``attitude_log.salvage``.
"""

from __future__ import annotations

import json
import os
import re
import sys
from functools import cache
from pathlib import Path
from typing import Any

# rosbag2 in Jazzy (0.26) writes and reads metadata version 9: offered_qos_profiles as a YAML
# list with policy names, type_description_hash (v7+), ros_distro (v8+).
ROSBAG2_METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
STORAGE_ID = "mcap"
MCAP_PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
METADATA_FILE = "metadata.yaml"
DEFINITION_SEPARATOR = "=" * 80
COMPRESSIONS = ("zstd", "lz4", "none")
INFINITE_DURATION_NS = 2**63 - 1   # RMW_DURATION_INFINITE [ns]

# Which clock a log's message log times are on: metadata.yaml custom_data key, and an MCAP
# metadata record of that name written before the first chunk (so a cut-off file keeps it).
TIMELINE_KEY = "attitude_stack.log_time"
TIMELINE_SIM = "sim_time"          # ROS time of the run: the header stamp (/clock's clock) [ns]
TIMELINE_RECEPTION = "reception"   # the recorder's middleware reception time [ns since epoch]
TIMELINES = (TIMELINE_SIM, TIMELINE_RECEPTION)

# Field types of .msg files that are not messages (rosbag2's list, plus wstring).
_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring"})
_TYPE_NAME = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/(?:(msg|srv|action)/)?([A-Za-z][A-Za-z0-9_]*)$")
_QOS_CHOICES = {
    "history": ("system_default", "keep_last", "keep_all", "unknown"),
    "reliability": ("system_default", "reliable", "best_effort", "unknown", "best_available"),
    "durability": ("system_default", "transient_local", "volatile", "unknown", "best_available"),
    "liveliness": ("system_default", "automatic", "manual_by_topic", "unknown",
                   "best_available"),
}


class BagError(ValueError):
    """A bag cannot be written or read as asked; the message says which path and why."""


# --------------------------------------------------------------------------- schemas


def ament_prefixes() -> list[Path]:
    """Install prefixes to search for interface files: ``$AMENT_PREFIX_PATH``, then this
    interpreter's prefix (the venv, where the ROS wheels install ``share/``)."""
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if Path(sys.prefix) not in prefixes:
        prefixes.append(Path(sys.prefix))
    return prefixes


def _split_type(ros_type: str) -> tuple[str, str, str]:
    """("pkg", "msg", "Type") of "pkg/msg/Type" or "pkg/Type"; BagError otherwise."""
    match = _TYPE_NAME.match(ros_type)
    if match is None:
        raise BagError(f"not a ROS type name: {ros_type!r} (expected pkg/msg/Type)")
    return match[1], match[2] or "msg", match[3]


def interface_file(ros_type: str, suffix: str = ".msg") -> Path:
    """The installed ``share/<pkg>/<msg>/<Type><suffix>`` of ``ros_type``, found like
    ament_index does (first prefix that has the package wins)."""
    pkg, kind, name = _split_type(ros_type)
    searched = []
    for prefix in ament_prefixes():
        marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / pkg
        share = prefix / "share" / pkg
        if marker.exists() or share.is_dir():
            path = share / kind / f"{name}{suffix}"
            if path.is_file():
                return path
            searched.append(str(path))
    raise BagError(f"no {suffix} file for {ros_type!r} (looked in "
                   f"{searched or [str(p / 'share' / pkg) for p in ament_prefixes()]}); "
                   "is its interface package installed?")


def _dependencies(text: str, package: str) -> list[str]:
    """Message types the fields of a .msg text refer to, sorted as rosbag2 does (std::set)."""
    deps = set()
    for line in text.splitlines():
        tokens = line.split()
        if len(tokens) < 2 or tokens[0].startswith("#"):
            continue
        base = tokens[0].split("[", 1)[0].split("<=", 1)[0]
        if base in _PRIMITIVES:
            continue
        deps.add(base if "/" in base else f"{package}/{base}")
    return sorted(deps)


@cache
def message_definition_text(ros_type: str) -> str:
    """Full ``ros2msg`` schema text of ``ros_type``, byte for byte as rosbag2's MCAP plugin
    writes it: the type's .msg text as installed (comments kept), then for every dependency,
    depth first, each once: a newline, 80 '=', ``MSG: pkg/Type`` and that type's .msg text."""
    seen: set[str] = set()

    def expand(name: str, depth: int) -> str:
        if depth > 50:
            raise BagError(f"message definition of {ros_type!r} nests deeper than 50 levels")
        text = interface_file(name).read_text(encoding="utf-8")
        out = text
        for dep in _dependencies(text, _split_type(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out += f"\n{DEFINITION_SEPARATOR}\nMSG: {dep}\n" + expand(dep, depth + 1)
        return out

    return expand(ros_type, 0)


@cache
def type_description_hash(ros_type: str) -> str:
    """RIHS01 hash of ``ros_type`` from its installed type description (``<Type>.json``,
    generated by rosidl since Iron); "" when the package installs none."""
    try:
        path = interface_file(ros_type, ".json")
    except BagError:
        return ""
    pkg, kind, name = _split_type(ros_type)
    full = f"{pkg}/{kind}/{name}"
    for entry in json.loads(path.read_text(encoding="utf-8")).get("type_hashes", []):
        if entry.get("type_name") == full:
            return str(entry.get("hash_string", ""))
    return ""


# --------------------------------------------------------------------------- QoS


def _duration(ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def qos_dict(*, depth: int = 0, history: str = "keep_last", reliability: str = "reliable",  # noqa: PLR0913  the QoS fields of a rosbag2 profile, keyword-only
             durability: str = "volatile", liveliness: str = "automatic",
             deadline_ns: int = INFINITE_DURATION_NS, lifespan_ns: int = INFINITE_DURATION_NS,
             liveliness_lease_duration_ns: int = INFINITE_DURATION_NS,
             avoid_ros_namespace_conventions: bool = False) -> dict[str, Any]:
    """One offered QoS profile as metadata version 9 stores it (policy names, durations as
    sec/nsec; depth [messages], durations [ns]). Unknown policy names raise BagError."""
    policies = {"history": history, "reliability": reliability, "durability": durability,
                "liveliness": liveliness}
    for key, value in policies.items():
        if value not in _QOS_CHOICES[key]:
            raise BagError(f"QoS {key} {value!r} is not one of {_QOS_CHOICES[key]}")
    return {
        "history": history, "depth": int(depth), "reliability": reliability,
        "durability": durability, "deadline": _duration(deadline_ns),
        "lifespan": _duration(lifespan_ns), "liveliness": liveliness,
        "liveliness_lease_duration": _duration(liveliness_lease_duration_ns),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }
