"""Host stall probe: a loop pinned to one CPU at SCHED_FIFO 99 that wakes every 0.5 ms and
records every gap longer than ``--threshold-ms`` as a (start, end) wall-clock interval.

At the highest real-time priority no process of this machine can keep the probe from
running, so a gap means the virtual CPU itself was not running (the hypervisor gave the
time to someone else) or the kernel was busy. The realtime benchmark runs one probe per CPU
beside the stack and attributes each late period and each slow answer of the stack to such
a stall or to the stack itself.

``overlaps`` is that attribution: which intervals a recorded stall overlaps.

Run: ``python -m bench.stall_probe --cpu N --duration S --out FILE.json`` (needs root or
CAP_SYS_NICE for SCHED_FIFO; without it the probe runs at normal priority and says so).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time

import numpy as np


def probe(cpu: int, duration_s: float, threshold_ms: float, period_s: float = 0.0005,
          ) -> dict:
    """Stall intervals [wall ns] seen from ``cpu`` over ``duration_s``."""
    os.sched_setaffinity(0, {cpu})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(99))
        fifo = True
    except PermissionError:
        fifo = False
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__("now", True))
    threshold_ns = round(threshold_ms * 1e6)
    stalls: list[tuple[int, int]] = []
    end = time.monotonic_ns() + round(duration_s * 1e9)
    last = time.time_ns()  # wall clock: the stack's bag stamps are wall clock too
    while not stop["now"] and time.monotonic_ns() < end:
        time.sleep(period_s)
        now = time.time_ns()
        if now - last > threshold_ns:
            stalls.append((last, now))
        last = now
    return {"cpu": cpu, "sched_fifo": fifo, "threshold_ms": threshold_ms,
            "stalls_ns": stalls}


def overlaps(stalls: np.ndarray, start_ns: np.ndarray, end_ns: np.ndarray) -> np.ndarray:
    """For each interval [start, end], whether some host stall overlaps it.

    Parameters
    ----------
    stalls : (n, 2) int array [wall ns]
        Disjoint stall intervals (start, end), sorted by start.
    start_ns, end_ns : (m,) int arrays [wall ns]
        The intervals to attribute.

    Returns
    -------
    (m,) bool array
        True where a stall overlaps the interval.
    """
    if len(stalls) == 0:
        return np.zeros(len(start_ns), dtype=bool)
    # disjoint and sorted: only the last stall starting before each end can reach back
    idx = np.searchsorted(stalls[:, 0], end_ns, side="left") - 1
    return (idx >= 0) & (stalls[np.clip(idx, 0, None), 1] > start_ns)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cpu", type=int, required=True)
    parser.add_argument("--duration", type=float, required=True, help="[s]")
    parser.add_argument("--threshold-ms", type=float, default=2.0)
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    result = probe(args.cpu, args.duration, args.threshold_ms)
    with open(args.out, "w", encoding="utf-8") as f:
        json.dump(result, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
