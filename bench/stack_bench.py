"""Benchmarks of the running stack (all nodes as separate processes, plus the recorder).

- lockstep throughput: sim samples per wall second of the paper scenario, next to a bare
  two-process rclpy ping-pong measured in the same run (target: >= 0.5 x ping-pong);
- realtime at 100 Hz and 500 Hz: attitude-to-torque latency p50/p99 (DDS source timestamps
  recorded in the bag: the torque's publish time minus the attitude's), missed or late
  periods (attitude intervals above 1.5 periods), CPU share and peak RSS of every process;
  with a stall probe per CPU beside the run, so that late periods and slow answers are
  split into those the host caused (its virtual CPUs stopped) and the stack's own.

Run: ``python -m bench.stack_bench [--quick]``; writes bench/results/stack.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import psutil

from attitude_common import interfaces as itf
from attitude_log.reader import read_bag
from bench.common import (
    STALL_THRESHOLD_MS,
    Figure,
    stack_env,
    start_probes,
    stop_probes,
    write_result,
)
from bench.stall_probe import overlaps

LOG_TIME = re.compile(r"\[(\d+\.\d+)\] \[plant\]: (plant started|lockstep run complete)")


def pingpong(count: int) -> dict[str, float]:
    """The bare two-process ping-pong of bench/pingpong.py."""
    env = stack_env()
    pong = subprocess.Popen([sys.executable, "-m", "bench.pingpong", "pong"], env=env)
    try:
        out = subprocess.run([sys.executable, "-m", "bench.pingpong", "ping", "--count",
                              str(count)], env=env, capture_output=True, text=True, check=True,
                             timeout=300)
    finally:
        pong.terminate()
        pong.wait(timeout=20)
    return json.loads(out.stdout)


def _node_name(p: psutil.Process) -> str:
    """A process's name in the tables: its node module's, else ``launcher``."""
    return next((c.rsplit(".", 1)[-1] for c in p.cmdline() if c.endswith("_node")),
                "launcher")


def run_stack(args: list[str], extra: list[str] | None = None,
              name_of: Callable[[psutil.Process], str] = _node_name,
              startup_s: float | None = None, prefix: str = "stack_bench_",
              series: bool = False) -> tuple[Path, dict[str, dict[str, Any]]]:
    """Run the launcher as a process (``run *args --out ... *extra``); sample every process
    of its tree every 0.2 s meanwhile.

    Returns the run folder and, per process (``name_of``), its CPU share over its life
    (``cpu_percent``, % of one core), its CPU time (``cpu_s`` [s]), its peak RSS
    (``peak_rss_MiB``) and, with
    ``startup_s`` [s], its CPU share from that long after it started
    (``steady_cpu_percent``; None when it lived shorter); with ``series``, its samples
    ``(system time [s], CPU time [s])`` (``series``), to take the CPU of a window.
    """
    out = Path(tempfile.mkdtemp(prefix=prefix)) / "run"
    proc = subprocess.Popen([sys.executable, "-m", "launch_scripts.launcher", "run", *args,
                             "--out", str(out), "--quiet", "--no-report", *(extra or [])],
                            env=stack_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    launcher = psutil.Process(proc.pid)
    stats: dict[int, dict[str, Any]] = {}
    while proc.poll() is None:
        try:
            procs = [launcher, *launcher.children(recursive=True)]
        except psutil.NoSuchProcess:
            break
        for p in procs:
            try:
                with p.oneshot():
                    s = stats.setdefault(p.pid, {"rss": 0, "t0": time.monotonic()})
                    # named at every sample: a child seen between its fork and its exec
                    # still has its parent's command line (a viewer's web server once
                    # stood in for the viewer, with the viewer's name)
                    s["name"] = name_of(p)
                    s["rss"] = max(s["rss"], p.memory_info().rss)
                    ct = p.cpu_times()
                    s["cpu"] = ct.user + ct.system
                    s["t1"] = time.monotonic()
                    if series:
                        s.setdefault("series", []).append((time.time(), s["cpu"]))
                    if startup_s is not None and "steady_t0" not in s and \
                            s["t1"] - s["t0"] >= startup_s:
                        s["steady_t0"], s["steady_cpu0"] = s["t1"], s["cpu"]
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                continue
        time.sleep(0.2)
    _, err = proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"launcher failed: {err}")
    per: dict[str, dict[str, Any]] = {}
    # one row per name; should two processes share one, the busier (more CPU seconds)
    for s in sorted(stats.values(), key=lambda s: s.get("cpu", 0)):
        row = per[s["name"]] = {
            "cpu_percent": 100 * s.get("cpu", 0) / max(s["t1"] - s["t0"], 1e-9),
            "cpu_s": s.get("cpu", 0.0)}
        if startup_s is not None:
            row["steady_cpu_percent"] = 100 * (s["cpu"] - s["steady_cpu0"]) / max(
                s["t1"] - s["steady_t0"], 1e-9) if "steady_t0" in s else None
        row["peak_rss_MiB"] = s["rss"] / 2**20
        if series:
            row["series"] = s.get("series", [])
    return out, per


def cpu_between(series: list[tuple[float, float]], t0: float, t1: float) -> float:
    """CPU time [s] a process spent between system times ``t0`` and ``t1`` [s], linearly
    interpolated between its samples (``run_stack(series=True)``); 0 without samples."""
    if not series:
        return 0.0
    ts = np.array([t for t, _ in series])
    cpu = np.array([c for _, c in series])
    return float(np.interp(t1, ts, cpu) - np.interp(t0, ts, cpu))


def plant_window(out: Path) -> tuple[float, float]:
    """System times [s] of the plant log's "plant started" and "lockstep run complete"."""
    times = {m.group(2): float(m.group(1))
             for m in LOG_TIME.finditer((out / "logs" / "plant.log").read_text())}
    return times["plant started"], times["lockstep run complete"]


def lockstep_rate(out: Path, duration_s: float,
                  window: tuple[float, float] | None = None) -> dict[str, float]:
    """Samples, wall time [s] and samples per wall second of a 100 Hz lockstep run, from
    the plant log's start and completion times (``window``: ``plant_window(out)``, when the
    caller has it already)."""
    t0, t1 = window or plant_window(out)
    wall = t1 - t0
    samples = round(duration_s * 100) + 1
    return {"samples": samples, "wall_s": wall, "samples_per_s": samples / wall}


def lockstep(duration_s: float) -> dict[str, Any]:
    out, per = run_stack(["paper", "--duration-s", str(duration_s)])
    return {**lockstep_rate(out, duration_s), "processes": per}


def realtime(rate_hz: float, duration_s: float, sched_priority: int = 0,
             standby: bool = True) -> dict[str, Any]:
    """One realtime run with a stall probe per CPU beside it; late periods and slow answers
    are split into those a host stall overlaps and the stack's own. ``standby``: the
    controller's warm standby (docs/supervision.md; on by default, as a user runs it)."""
    probes = start_probes(duration_s + 120.0)
    try:
        scenario = (fifo_scenario(sched_priority, standby)
                    if sched_priority or not standby else "paper")
        out, per = run_stack([scenario, "--mode", "realtime", "--rate-hz", str(rate_hz),
                              "--duration-s", str(duration_s)])
    finally:
        stalls, fifo = stop_probes(probes)
    bag = out / "bag"
    from rclpy.serialization import deserialize_message

    from msg_defs.msg import AttitudeMRP, TorqueCommand

    att = {}
    stamps = []
    for m in read_bag(bag, topics=[itf.ATTITUDE.name]):
        msg = deserialize_message(m.data, AttitudeMRP)
        att[msg.seq] = m.publish_time_ns
        stamps.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    pairs = []
    for m in read_bag(bag, topics=[itf.TORQUE.name]):
        msg = deserialize_message(m.data, TorqueCommand)
        if msg.seq in att:
            pairs.append((att[msg.seq], m.publish_time_ns))
    pa = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    lat = (pa[:, 1] - pa[:, 0]) * 1e-6
    lat_stalled = overlaps(stalls, pa[:, 0], pa[:, 1])
    st = np.array(stamps, dtype=np.int64)
    period_ns = 1e9 / rate_hz
    gaps = np.diff(st)
    late = gaps > 1.5 * period_ns
    late_stalled = overlaps(stalls, st[:-1][late], st[1:][late])
    expected = round(duration_s * rate_hz)
    in_run = (stalls[:, 1] > st[0]) & (stalls[:, 0] < st[-1]) if len(stalls) else []
    stall_ms = (stalls[in_run, 1] - stalls[in_run, 0]) * 1e-6 if len(stalls) else np.array([])
    own = np.sort(lat[~lat_stalled])
    return {"rate_hz": rate_hz, "duration_s": duration_s, "samples": len(stamps),
            "sched_priority": sched_priority, "standby": standby,
            "expected_samples": expected,
            "late_periods": int(late.sum()),
            "late_periods_host_stall": int(late_stalled.sum()),
            "late_periods_own": int((~late_stalled).sum()),
            "missed_periods": int(max(0, expected - len(stamps))),
            "answered": len(lat),
            "latency_p50_ms": float(np.percentile(lat, 50)),
            "latency_p99_ms": float(np.percentile(lat, 99)),
            "latency_max_ms": float(lat.max()),
            "answers_after_one_period": int((lat > 1e3 / rate_hz).sum()),
            "answers_after_one_period_own": int((lat[~lat_stalled] > 1e3 / rate_hz).sum()),
            "answers_over_2ms": int((lat > 2.0).sum()),
            "answers_over_2ms_own": int((lat[~lat_stalled] > 2.0).sum()),
            "latency_own_p99_ms": float(np.percentile(own, 99)) if len(own) else float("nan"),
            "host_stalls": {"probe_sched_fifo": fifo, "count": len(stall_ms),
                            "total_ms": float(stall_ms.sum()),
                            "max_ms": float(stall_ms.max()) if len(stall_ms) else 0.0,
                            "threshold_ms": STALL_THRESHOLD_MS},
            "processes": per}


def fifo_scenario(priority: int = 80, standby: bool = True) -> str:
    """The paper scenario with the controller and the plant at SCHED_FIFO ``priority``
    (0: the default scheduler), and the controller's standby on or off."""
    import yaml

    from launch_scripts.scenario import resolve_path

    data = yaml.safe_load(resolve_path("paper").read_text(encoding="utf-8"))
    for node in ("controller", "plant"):
        if priority:
            data.setdefault(node, {})["sched_priority"] = priority
    if not standby:
        data["supervision"] = {"controller": {"standby": False}}
    path = Path(tempfile.mkdtemp(prefix="stack_bench_fifo_")) / "paper_fifo.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return str(path)


def host_timer_baseline(rate_hz: float = 100.0, duration_s: float = 10.0) -> dict[str, float]:
    """A bare Python loop sleeping to 100 Hz deadlines, no ROS: how punctual this host is.

    On a VM with stolen time this already shows late and lost periods; the realtime rows
    are to be read against it."""
    period = 1.0 / rate_hz
    ticks = []
    t_next = time.monotonic()
    end = t_next + duration_s
    while t_next < end:
        t_next += period
        time.sleep(max(0.0, t_next - time.monotonic()))
        ticks.append(time.monotonic())
    gaps = np.diff(np.array(ticks))
    return {"rate_hz": rate_hz, "duration_s": duration_s,
            "late_periods": int(np.sum(gaps > 1.5 * period)),
            "max_gap_ms": float(gaps.max() * 1e3),
            "p99_gap_ms": float(np.percentile(gaps, 99) * 1e3)}


def _fifo_label(r: dict[str, Any]) -> str:
    return ((f" FIFO {r['sched_priority']}" if r["sched_priority"] else "")
            + ("" if r.get("standby", True) else ", no standby"))


def _proc_table(per: dict[str, dict[str, float]]) -> str:
    return ", ".join(f"{n} {v['cpu_percent']:.0f} % / {v['peak_rss_MiB']:.0f} MiB"
                     for n, v in sorted(per.items()))


def _figures(results: dict[str, Any]) -> list[Figure]:
    """The headline figures of a run of this benchmark."""
    rt100 = results["realtime"][0]
    return [Figure("lockstep throughput / bare ping-pong (median)", results["ratio_median"],
                   "×", ">= 0.5"),
            Figure("realtime 100 Hz latency p99", rt100["latency_p99_ms"], "ms", "<= 2 ms"),
            Figure("realtime 100 Hz latency p99 outside host stalls",
                   rt100["latency_own_p99_ms"], "ms"),
            Figure("realtime 100 Hz late periods (the stack's own)",
                   rt100["late_periods_own"], "periods", "0")]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short runs (smoke test)")
    parser.add_argument("--rounds", type=int, default=3,
                        help="interleaved ping-pong / lockstep rounds (the host's speed "
                             "drifts by 1.5x within minutes; the ratio is taken per round)")
    args = parser.parse_args(argv)
    dur = 10.0 if args.quick else 60.0
    rounds = []
    for _ in range(1 if args.quick else args.rounds):
        pp = pingpong(1000 if args.quick else 5000)
        ls = lockstep(dur / 2)
        ls["ratio_to_pingpong"] = ls["samples_per_s"] / pp["round_trips_per_s"]
        rounds.append({"pingpong": pp, "lockstep": ls})
    results: dict[str, Any] = {
        "generated": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": f"{platform.python_version()} {platform.platform()}, {os.cpu_count()} CPUs",
        "rounds": rounds,
        "ratio_median": float(np.median([r["lockstep"]["ratio_to_pingpong"] for r in rounds])),
        "realtime": [realtime(100.0, dur), realtime(100.0, dur, standby=False),
                     *([realtime(100.0, dur, sched_priority=80)]
                       if os.geteuid() == 0 else []),
                     realtime(500.0, dur)],
        "host_timer": host_timer_baseline(),
    }
    lines = [
        "Every node its own process, recorder on.", "",
        "## Lockstep throughput", "",
        "Ping-pong and lockstep interleaved, the ratio taken within each round (target "
        ">= 0.5).", "",
        "| round | bare ping-pong (2 processes) | paper scenario | ratio |",
        "|---:|---:|---:|---:|",
    ]
    for i, r in enumerate(rounds, 1):
        pp, ls = r["pingpong"], r["lockstep"]
        lines.append(f"| {i} | {pp['round_trips_per_s']:.0f} round trips/s (RTT p50 "
                     f"{pp['rtt_p50_ms']:.2f} ms) | {ls['samples_per_s']:.0f} samples/s "
                     f"({ls['samples']} samples) | {ls['ratio_to_pingpong']:.2f} |")
    lines += ["", f"Median ratio: **{results['ratio_median']:.2f}**.", "",
              f"CPU / peak RSS (last round, whole process lifetimes): "
              f"{_proc_table(rounds[-1]['lockstep']['processes'])}", "",
              "## Realtime", "",
              "A stall probe per CPU (`bench/stall_probe.py`, SCHED_FIFO 99, waking "
              "every "
              f"0.5 ms) runs beside the stack; a gap above {STALL_THRESHOLD_MS:g} ms there is a "
              "host stall: no process of this machine could have run. Late periods and slow "
              "answers that a host stall overlaps are counted apart from the stack's own. "
              "FIFO 80: controller and plant with `sched_priority: 80` (SCHED_FIFO).", "",
              "| rate | samples / expected | late periods (own) | answered | after one "
              "period (own) | latency p50 | p99 | p99 own | > 2 ms (own) | max | "
              "host stalls in the run |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results["realtime"]:
        h = r["host_stalls"]
        lines.append(
            f"| {r['rate_hz']:g} Hz{_fifo_label(r)} | "
            f"{r['samples']} / {r['expected_samples']} | "
            f"{r['late_periods']} ({r['late_periods_own']}) | {r['answered']} | "
            f"{r['answers_after_one_period']} ({r['answers_after_one_period_own']}) | "
            f"{r['latency_p50_ms']:.2f} ms | "
            f"{r['latency_p99_ms']:.2f} ms | {r['latency_own_p99_ms']:.2f} ms | "
            f"{r['answers_over_2ms']} ({r['answers_over_2ms_own']}) | "
            f"{r['latency_max_ms']:.1f} ms | {h['count']}, {h['total_ms'] / 1e3:.1f} s in all, "
            f"longest {h['max_ms']:.0f} ms |")
    h = results["host_timer"]
    lines += ["", f"Host baseline, no ROS: a bare Python loop sleeping to {h['rate_hz']:g} Hz "
              f"deadlines for {h['duration_s']:g} s had {h['late_periods']} late periods, "
              f"longest gap {h['max_gap_ms']:.1f} ms (p99 {h['p99_gap_ms']:.1f} ms)."]
    for r in results["realtime"]:
        lines += ["", f"{r['rate_hz']:g} Hz{_fifo_label(r)} CPU / peak "
                  f"RSS: {_proc_table(r['processes'])}"]
    write_result("stack", "Running-stack benchmarks", "\n".join(lines), results,
                 figures=_figures(results))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
