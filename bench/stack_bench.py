"""Benchmarks of the running stack (all nodes as separate processes, plus the recorder).

- lockstep throughput: sim samples per wall second of the paper scenario, next to a bare
  two-process rclpy ping-pong measured in the same run (target: >= 0.5 x ping-pong);
- realtime at 100 Hz and 500 Hz: attitude-to-torque latency p50/p99 (DDS source timestamps
  recorded in the bag: the torque's publish time minus the attitude's), missed or late
  periods (attitude intervals above 1.5 periods), CPU share and peak RSS of every process.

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
from pathlib import Path
from typing import Any

import numpy as np
import psutil

from attitude_ctrl import interfaces as itf
from launch_scripts.bag import read_bag

RESULTS = Path(__file__).parent / "results"
LOG_TIME = re.compile(r"\[(\d+\.\d+)\] \[plant\]: (plant started|lockstep run complete)")


def _env(domain: int) -> dict[str, str]:
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                PYTHONUNBUFFERED="1")


def pingpong(count: int, domain: int = 201) -> dict[str, float]:
    """The bare two-process ping-pong of bench/pingpong.py."""
    env = _env(domain)
    pong = subprocess.Popen([sys.executable, "-m", "bench.pingpong", "pong"], env=env)
    try:
        out = subprocess.run([sys.executable, "-m", "bench.pingpong", "ping", "--count",
                              str(count)], env=env, capture_output=True, text=True, check=True,
                             timeout=300)
    finally:
        pong.terminate()
        pong.wait(timeout=20)
    return json.loads(out.stdout)


def run_stack(args: list[str], domain: int) -> tuple[Path, dict[str, dict[str, float]]]:
    """Run the launcher as a process; sample its children's CPU time and RSS meanwhile."""
    out = Path(tempfile.mkdtemp(prefix="stack_bench_")) / "run"
    proc = subprocess.Popen([sys.executable, "-m", "launch_scripts.launcher", "run", *args,
                             "--out", str(out), "--quiet", "--no-report"], env=_env(domain),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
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
                    cmd = p.cmdline()
                    name = next((c.rsplit(".", 1)[-1] for c in cmd if c.endswith("_node")),
                                "launcher")
                    s = stats.setdefault(p.pid, {"name": name, "rss": 0, "t0": time.monotonic()})
                    s["rss"] = max(s["rss"], p.memory_info().rss)
                    ct = p.cpu_times()
                    s["cpu"] = ct.user + ct.system
                    s["t1"] = time.monotonic()
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                continue
        time.sleep(0.2)
    _, err = proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"launcher failed: {err}")
    per = {s["name"]: {"cpu_percent": 100 * s.get("cpu", 0) / max(s["t1"] - s["t0"], 1e-9),
                       "peak_rss_MiB": s["rss"] / 2**20} for s in stats.values()}
    return out, per


def lockstep(duration_s: float) -> dict[str, Any]:
    out, per = run_stack(["paper", "--duration", str(duration_s)], 202)
    times = {m.group(2): float(m.group(1))
             for m in LOG_TIME.finditer((out / "logs" / "plant.log").read_text())}
    wall = times["lockstep run complete"] - times["plant started"]
    samples = round(duration_s * 100) + 1
    return {"samples": samples, "wall_s": wall, "samples_per_s": samples / wall,
            "processes": per}


def realtime(rate_hz: float, duration_s: float) -> dict[str, Any]:
    out, per = run_stack(["paper", "--mode", "realtime", "--rate", str(rate_hz),
                          "--duration", str(duration_s)], 203)
    bag = out / "bag"
    from rclpy.serialization import deserialize_message

    from msg_defs.msg import AttitudeMRP, TorqueCommand

    att = {}
    stamps = []
    for m in read_bag(bag, topics=[itf.ATTITUDE.name]):
        msg = deserialize_message(m.data, AttitudeMRP)
        att[msg.seq] = m.publish_time_ns
        stamps.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    lat = []
    for m in read_bag(bag, topics=[itf.TORQUE.name]):
        msg = deserialize_message(m.data, TorqueCommand)
        if msg.seq in att:
            lat.append((m.publish_time_ns - att[msg.seq]) * 1e-6)
    lat_a = np.sort(np.array(lat))
    period_ns = 1e9 / rate_hz
    gaps = np.diff(np.array(stamps))
    expected = round(duration_s * rate_hz)
    return {"rate_hz": rate_hz, "duration_s": duration_s, "samples": len(stamps),
            "expected_samples": expected,
            "late_periods": int(np.sum(gaps > 1.5 * period_ns)),
            "missed_periods": int(max(0, expected - len(stamps))),
            "answered": len(lat),
            "latency_p50_ms": float(np.percentile(lat_a, 50)),
            "latency_p99_ms": float(np.percentile(lat_a, 99)),
            "latency_max_ms": float(lat_a[-1]), "processes": per}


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


def _proc_table(per: dict[str, dict[str, float]]) -> str:
    return ", ".join(f"{n} {v['cpu_percent']:.0f} % / {v['peak_rss_MiB']:.0f} MiB"
                     for n, v in sorted(per.items()))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short runs (smoke test)")
    args = parser.parse_args(argv)
    dur = 10.0 if args.quick else 60.0
    results: dict[str, Any] = {
        "generated": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": f"{platform.python_version()} {platform.platform()}, {os.cpu_count()} CPUs",
        "pingpong": pingpong(1000 if args.quick else 5000),
        "lockstep": lockstep(dur / 2),
        "realtime": [realtime(r, dur) for r in (100.0, 500.0)],
        "host_timer": host_timer_baseline(),
    }
    pp = results["pingpong"]["round_trips_per_s"]
    ls = results["lockstep"]
    results["lockstep"]["ratio_to_pingpong"] = ls["samples_per_s"] / pp
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "stack.json").write_text(json.dumps(results, indent=2) + "\n")
    lines = [
        "# Running-stack benchmarks", "",
        f"Generated by `make bench` (`python -m bench.stack_bench`) on {results['generated']}: "
        f"{results['machine']}. Every node its own process, recorder on.", "",
        "## Lockstep throughput", "",
        "| run | samples/s | ratio to ping-pong |", "|---|---:|---:|",
        f"| bare ping-pong (2 processes) | {pp:.0f} round trips/s "
        f"(RTT p50 {results['pingpong']['rtt_p50_ms']:.2f} ms) | 1 |",
        f"| paper scenario, {ls['samples']} samples | {ls['samples_per_s']:.0f} | "
        f"{ls['ratio_to_pingpong']:.2f} (target >= 0.5) |", "",
        f"CPU / peak RSS: {_proc_table(ls['processes'])}", "",
        "## Realtime", "",
        "| rate | samples / expected | late periods | latency p50 | p99 | max |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results["realtime"]:
        lines.append(f"| {r['rate_hz']:g} Hz | {r['samples']} / {r['expected_samples']} | "
                     f"{r['late_periods']} | {r['latency_p50_ms']:.2f} ms | "
                     f"{r['latency_p99_ms']:.2f} ms | {r['latency_max_ms']:.2f} ms |")
    h = results["host_timer"]
    lines += ["", f"Host baseline, no ROS: a bare Python loop sleeping to {h['rate_hz']:g} Hz "
              f"deadlines for {h['duration_s']:g} s had {h['late_periods']} late periods, "
              f"longest gap {h['max_gap_ms']:.1f} ms (p99 {h['p99_gap_ms']:.1f} ms)."]
    for r in results["realtime"]:
        lines += ["", f"{r['rate_hz']:g} Hz CPU / peak RSS: {_proc_table(r['processes'])}"]
    (RESULTS / "stack.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
