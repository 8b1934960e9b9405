"""Cost of one CDR encode / decode per message (µs): the generated hot-path codecs of
``attitude_common.cdr`` against rclpy's ``serialize_message`` / ``deserialize_message``.

The values are those of a lockstep sample (a ``body`` / ``inertial`` frame, short status and
trajectory strings). Each figure is the median over ``repeats`` batches of ``number`` calls
(one call is too short for one clock pair). Run: ``python -m bench.codec_cost`` (prints
markdown).
"""

from __future__ import annotations

import gc
import statistics
import time
from collections.abc import Callable
from typing import Any

from attitude_common import cdr

STAMP_NS = 1_700_000_123_456_789_012
V = (0.1, -0.2, 0.3)
THETA = (20.0, 17.0, 15.0, 1.2, 0.9, 1.4)
COUNTERS = (0, 0, 0, 0, 12_000)


def _per_call_us(fn: Callable[[], Any], number: int, repeats: int) -> dict[str, float]:
    """Median, best and worst batch time per call [µs] of ``fn()``."""
    clock = time.perf_counter_ns
    batches = []
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for _ in range(repeats):
            t0 = clock()
            for _ in range(number):
                fn()
            batches.append((clock() - t0) * 1e-3 / number)
    finally:
        if gc_was:
            gc.enable()
    return {"median_us": statistics.median(batches), "min_us": min(batches),
            "max_us": max(batches), "calls": number * repeats}


def cases() -> dict[str, Callable[[], Any]]:
    """{name: call} of every encoder and decoder the nodes use, and rclpy's for comparison."""
    from rclpy.serialization import deserialize_message, serialize_message

    from msg_defs.msg import AttitudeMRP, ControllerState, TorqueCommand

    att = cdr.encode_attitude(STAMP_NS, b"body", V, 7)
    tq = cdr.encode_torque(STAMP_NS, b"body", 7, V, False, False)
    ref = cdr.encode_reference(STAMP_NS, b"inertial", V, V, V, V, b"paper")
    truth = cdr.encode_truth(STAMP_NS, b"body", 7, V, V, V, V, 0, 0)
    state = cdr.encode_state(STAMP_NS, b"body", 7, V, V, V, V, THETA, COUNTERS, 0, b"")
    state_msg = deserialize_message(state, ControllerState)
    return {
        "encode_attitude": lambda: cdr.encode_attitude(STAMP_NS, b"body", V, 7),
        "decode_attitude": lambda: cdr.decode_attitude(att),
        "encode_torque": lambda: cdr.encode_torque(STAMP_NS, b"body", 7, V, False, False),
        "decode_torque": lambda: cdr.decode_torque(tq),
        "encode_reference": lambda: cdr.encode_reference(STAMP_NS, b"inertial", V, V, V, V,
                                                         b"paper"),
        "decode_reference": lambda: cdr.decode_reference(ref),
        "encode_truth": lambda: cdr.encode_truth(STAMP_NS, b"body", 7, V, V, V, V, 0, 0),
        "decode_truth": lambda: cdr.decode_truth(truth),
        "encode_state": lambda: cdr.encode_state(STAMP_NS, b"body", 7, V, V, V, V, THETA,
                                                 COUNTERS, 0, b""),
        "decode_state": lambda: cdr.decode_state(state),
        "encode_clock": lambda: cdr.encode_clock(STAMP_NS),
        "rclpy serialize ControllerState (object given)": lambda: serialize_message(state_msg),
        "rclpy deserialize ControllerState": lambda: deserialize_message(state, ControllerState),
        "rclpy deserialize AttitudeMRP": lambda: deserialize_message(att, AttitudeMRP),
        "rclpy deserialize TorqueCommand": lambda: deserialize_message(tq, TorqueCommand),
    }


def run(number: int = 2000, repeats: int = 50) -> dict[str, dict[str, float]]:
    """Measure every case; returns {name: {median_us, min_us, max_us, calls}}."""
    return {name: _per_call_us(fn, number, repeats) for name, fn in cases().items()}


def to_markdown(results: dict[str, dict[str, float]]) -> str:
    """Results as a markdown table."""
    lines = ["| operation | median [µs] | best batch [µs] | worst batch [µs] | calls |",
             "|---|---:|---:|---:|---:|"]
    for name, r in results.items():
        lines.append(f"| {name} | {r['median_us']:.2f} | {r['min_us']:.2f} | "
                     f"{r['max_us']:.2f} | {int(r['calls'])} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(to_markdown(run()))
