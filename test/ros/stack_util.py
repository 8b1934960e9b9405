"""Helpers of the end-to-end stack tests: run the launcher as a real process, read bags."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.serialization import deserialize_message

from attitude_common.msg_types import message_class
from attitude_log.reader import read_bag

TYPES: dict[str, Any] = {}


def run_stack(env: dict[str, str], out: Path, *args: str, timeout_s: float = 300.0,
              check: bool = True) -> subprocess.CompletedProcess[str]:
    """``attitude-stack run ... --out OUT`` as its own process."""
    cmd = [sys.executable, "-m", "launch_scripts.launcher", "run", *args, "--out", str(out),
           "--quiet"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s,
                          check=False)
    if check:
        assert proc.returncode == 0, f"launcher failed ({proc.returncode}):\n{proc.stderr}"
    return proc


def messages(bag: Path, topic: str) -> list[Any]:
    """Every message on ``topic``, deserialized with rclpy, in recorded order."""
    out = []
    for m in read_bag(bag, topics=[topic]):
        out.append(deserialize_message(m.data, message_class(m.ros_type)))
    return out


def vec(v: Any) -> np.ndarray:
    return np.array((v.x, v.y, v.z))


def stamp_s(h: Any) -> float:
    return h.stamp.sec + h.stamp.nanosec * 1e-9


def node_topics(probe: Any, name: str, publishers: bool) -> set[str]:
    """The topics node ``name`` publishes (or subscribes to), as ``probe`` (a node of the
    test's own) sees the graph; none before it has discovered that node."""
    from rclpy._rclpy_pybind11 import NodeNameNonExistentError

    query = (probe.get_publisher_names_and_types_by_node if publishers
             else probe.get_subscriber_names_and_types_by_node)
    try:
        return {t for t, _ in query(name, "/")}
    except NodeNameNonExistentError:
        return set()
