"""What the live view costs the running stack (issue #14's goal: the loop not measurably
slowed), in one benchmark run, A/B interleaved:

- lockstep throughput of the paper scenario (sim samples per wall second) with and without
  ``--view``;
- realtime 100 Hz attitude-to-torque latency p50/p99 (DDS source timestamps in the bag: the
  torque's publish time minus the attitude's), with and without ``--view``, with a stall
  probe per CPU beside the run (``attitude_common.stall_probe``) so that the answers a host
  stall overlaps are counted apart (``p99 own``);
- the CPU share and peak RSS of the viewer node and of the web page server it starts, at
  100 Hz realtime.

No browser is attached (a browser on this 2-core machine competes with the stack for CPU,
which is not the viewer's cost); the viewer serves its gRPC stream all the same.

Run: ``python -m bench.view_bench [--quick]``; writes bench/results/view.{md,json}.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import socket
from pathlib import Path
from typing import Any

import numpy as np
import psutil

from attitude_common import cdr
from attitude_common import interfaces as itf
from attitude_common.stall_probe import overlaps
from attitude_log.reader import read_bag
from bench import stack_bench as sb
from bench.stack_bench import _start_probes, _stop_probes

RESULTS = Path(__file__).parent / "results"
STARTUP_S = 8.0   # steady CPU: counted from this long after a process started [s]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _name(p: psutil.Process) -> str:
    cmd = p.cmdline()
    if any(c.endswith("attitude_view.viewer_node") for c in cmd):
        return "viewer_node"
    if cmd and Path(cmd[0]).name == "rerun":
        return "rerun_web_server"
    node = next((c.rsplit(".", 1)[-1] for c in cmd if c.endswith("_node")), None)
    return node or ("launcher" if any("launch_scripts.launcher" in c for c in cmd)
                    else Path(cmd[0]).name if cmd else "?")


def run_stack(args: list[str], view: bool) -> tuple[Path, dict[str, dict[str, float]]]:
    """The launcher as a process (``--view`` on free ports when ``view``); each process's
    CPU share [% of one core] over its lifetime and from STARTUP_S on, and its peak RSS
    [MiB] (``stack_bench.run_stack``)."""
    extra = ["--view", "--view-grpc-port", str(_free_port()), "--view-web-port",
             str(_free_port())] if view else []
    return sb.run_stack(args, extra, name_of=_name, startup_s=STARTUP_S,
                        prefix="view_bench_")


def lockstep(duration_s: float, view: bool) -> dict[str, Any]:
    """Samples per wall second of the paper scenario in lockstep (plant log times)."""
    out, per = run_stack(["paper", "--duration", str(duration_s)], view)
    return {"view": view, **sb.lockstep_rate(out, duration_s), "processes": per}


def realtime(duration_s: float, view: bool) -> dict[str, Any]:
    """One realtime 100 Hz run: latency percentiles (all, and outside host stalls)."""
    probes = _start_probes(duration_s + 120.0)
    try:
        out, per = run_stack(["paper", "--mode", "realtime", "--rate", "100", "--duration",
                              str(duration_s)], view)
    finally:
        stalls, _fifo = _stop_probes(probes)
    bag = out / "bag"
    att = {cdr.decode_attitude(m.data).seq: m.publish_time_ns
           for m in read_bag(bag, topics=[itf.ATTITUDE.name])}
    pairs = [(att[s.seq], m.publish_time_ns)
             for m in read_bag(bag, topics=[itf.TORQUE.name])
             if (s := cdr.decode_torque(m.data)).seq in att]
    pa = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    lat = (pa[:, 1] - pa[:, 0]) * 1e-6
    own = lat[~overlaps(stalls, pa[:, 0], pa[:, 1])]
    return {"view": view, "answered": len(lat), "load_1min": os.getloadavg()[0],
            "latency_p50_ms": float(np.percentile(lat, 50)),
            "latency_p99_ms": float(np.percentile(lat, 99)),
            "latency_own_p99_ms": float(np.percentile(own, 99)) if len(own) else float("nan"),
            "host_stalls": len(stalls), "processes": per}


def _cpu(r: dict[str, Any], name: str) -> str:
    """CPU over the process's life [% of a core], steady CPU (after STARTUP_S), peak RSS."""
    p = r["processes"].get(name)
    if not p:
        return "-"
    steady = p.get("steady_cpu_percent")
    return (f"{p['cpu_percent']:.1f} % ({'-' if steady is None else f'{steady:.1f} %'}) / "
            f"{p['peak_rss_MiB']:.0f} MiB")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer, shorter runs")
    ap.add_argument("--rounds", type=int, default=5, help="A/B rounds of each kind "
                    "(default 5; 1 with --quick)")
    args = ap.parse_args(argv)
    rounds = 1 if args.quick else max(1, args.rounds)
    load_before = os.getloadavg()
    lock_s, rt_s = (10.0, 15.0) if args.quick else (30.0, 30.0)
    lock: list[dict[str, Any]] = []
    rt: list[dict[str, Any]] = []
    for i in range(rounds):   # A/B interleaved, the order alternating
        for view in ((False, True) if i % 2 == 0 else (True, False)):
            lock.append(lockstep(lock_s, view))
            print(f"lockstep view={view}: {lock[-1]['samples_per_s']:.0f} samples/s",
                  flush=True)
    for i in range(rounds):
        for view in ((False, True) if i % 2 == 0 else (True, False)):
            rt.append(realtime(rt_s, view))
            print(f"realtime view={view}: p99 {rt[-1]['latency_p99_ms']:.2f} ms "
                  f"(own {rt[-1]['latency_own_p99_ms']:.2f} ms), viewer "
                  f"{_cpu(rt[-1], 'viewer_node')}", flush=True)

    def med(rows: list[dict[str, Any]], view: bool, key: str) -> float:
        return float(np.median([r[key] for r in rows if r["view"] == view]))

    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    load = f"load average {load_before[0]:.1f} before, {os.getloadavg()[0]:.1f} after"
    lines = [
        "# Live view cost (`--view`)", "",
        f"Generated by `python -m bench.view_bench{' --quick' if args.quick else ''}` on "
        f"{when}: {platform.python_version()} {platform.platform()}, "
        f"{psutil.cpu_count()} CPUs ({load}: other work shared the machine). Paper scenario, "
        "recorder on; with and without `attitude-stack run --view` (web mode, no browser "
        "attached), interleaved.", "",
        f"## Lockstep throughput ({lock_s:g} s of sim time)", "",
        "CPU: over the process's life, (steady: from 8 s after its start, imports done), "
        "% of one core.", "",
        "| run | view | samples/s | viewer node CPU (steady) / RSS | web page server | "
        "recorder CPU |",
        "|---:|:---|---:|---:|---:|---:|"]
    lines += [f"| {i + 1} | {'on' if r['view'] else 'off'} | {r['samples_per_s']:.0f} | "
              f"{_cpu(r, 'viewer_node')} | {_cpu(r, 'rerun_web_server')} | "
              f"{_cpu(r, 'recorder_node')} |"
              for i, r in enumerate(lock)]
    off, on = med(lock, False, "samples_per_s"), med(lock, True, "samples_per_s")
    # each round's on/off ratio (same hour), and how far apart the off runs alone are
    ratios = [b["samples_per_s"] / a["samples_per_s"] for a, b in
              (sorted(lock[2 * k:2 * k + 2], key=lambda r: r["view"]) for k in range(rounds))]
    offs = [r["samples_per_s"] for r in lock if not r["view"]]
    lines += ["", f"Median: **{off:.0f} samples/s without, {on:.0f} with** "
              f"({100 * (on - off) / off:+.1f} %). Per round, on / off: median "
              f"{np.median(ratios):.3f} (range {min(ratios):.3f}-{max(ratios):.3f}); the off "
              f"runs alone span {min(offs):.0f}-{max(offs):.0f} samples/s "
              f"({100 * (max(offs) - min(offs)) / np.median(offs):.0f} % of their median).",
              "",
              f"## Realtime 100 Hz ({rt_s:g} s)", "",
              "| run | view | answered | latency p50 | p99 | p99 own | host stalls | "
              "viewer node CPU (steady) / RSS | web page server | controller CPU |",
              "|---:|:---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {i + 1} | {'on' if r['view'] else 'off'} | {r['answered']} | "
              f"{r['latency_p50_ms']:.2f} ms | {r['latency_p99_ms']:.2f} ms | "
              f"{r['latency_own_p99_ms']:.2f} ms | {r['host_stalls']} | "
              f"{_cpu(r, 'viewer_node')} | {_cpu(r, 'rerun_web_server')} | "
              f"{_cpu(r, 'controller_node')} |" for i, r in enumerate(rt)]
    lines += ["", f"Median p99: **{med(rt, False, 'latency_p99_ms'):.2f} ms without, "
              f"{med(rt, True, 'latency_p99_ms'):.2f} ms with** (outside host stalls: "
              f"{med(rt, False, 'latency_own_p99_ms'):.2f} / "
              f"{med(rt, True, 'latency_own_p99_ms'):.2f} ms).", "",
              "The viewer reads the recorder's display feed (`/display/<topic>`: the newest "
              "message of each topic, at most 30 a second, best effort, keep-last 1), so the "
              "loop's publishers have no reader more with the view than without; what is "
              "left is the viewer's and the recorder's CPU beside the loop.", ""]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "view.md").write_text("\n".join(lines), encoding="utf-8")
    (RESULTS / "view.json").write_text(json.dumps({"generated": when, "lockstep": lock,
                                                   "realtime": rt}, indent=2),
                                       encoding="utf-8")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
