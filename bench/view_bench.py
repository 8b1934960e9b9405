"""What the live view costs a realtime run (issue #14's goal: the loop not measurably
slowed), in one benchmark run, three arms interleaved (the order rotating per round):
``off`` (no view), ``feed`` (``--view``: the viewer reads the recorder's display feed, the
default of a recording run) and ``stack`` (``--view --view-source stack``: the viewer
subscribes to the loop's topics themselves, as before the feed):

- realtime 100 Hz attitude-to-torque latency p50/p99 (DDS source timestamps in the bag: the
  torque's publish time minus the attitude's), with a stall probe per CPU beside the run
  (``bench.stall_probe``) so that the answers a host stall overlaps are counted
  apart (``p99 own``);
- the CPU share and peak RSS of the viewer node and of the web page server it starts, at
  100 Hz realtime.

No browser is attached (a browser on this 2-core machine competes with the stack for CPU,
which is not the viewer's cost); the viewer serves its gRPC stream all the same. The view's
cost to lockstep throughput is ``bench/view_paired.py``'s: paired windows of one run resolve
the few per cent that whole runs on this host cannot (this benchmark's whole-run lockstep
arm, which overlapped it, is merged into it).

Run: ``python -m bench.view_bench [--quick] [--rt-rounds N]``; writes
bench/results/view.{md,json}.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
from pathlib import Path
from typing import Any

import numpy as np
import psutil

from attitude_common import cdr
from attitude_common import interfaces as itf
from attitude_common.ports import free_port
from attitude_log.reader import read_bag
from bench import stack_bench as sb
from bench.common import Figure, split_title, start_probes, stop_probes, write_result
from bench.stall_probe import overlaps

STARTUP_S = 8.0   # steady CPU: counted from this long after a process started [s]


def _name(p: psutil.Process) -> str:
    cmd = p.cmdline()
    if any(c.endswith("attitude_view.viewer_node") for c in cmd):
        return "viewer_node"
    if cmd and Path(cmd[0]).name == "rerun":
        return "rerun_web_server"
    node = next((c.rsplit(".", 1)[-1] for c in cmd if c.endswith("_node")), None)
    return node or ("launcher" if any("launch_scripts.launcher" in c for c in cmd)
                    else Path(cmd[0]).name if cmd else "?")


ARMS = ("off", "feed", "stack")


def run_stack(args: list[str], arm: str) -> tuple[Path, dict[str, dict[str, float]]]:
    """The launcher as a process (``--view`` on free ports unless ``arm`` is off; ``stack``
    adds ``--view-source stack``); each process's CPU share [% of one core] over its
    lifetime and from STARTUP_S on, and its peak RSS [MiB] (``stack_bench.run_stack``)."""
    extra = [] if arm == "off" else [
        "--view", "--no-hold", "--view-grpc-port", str(free_port()),
        "--view-web-port", str(free_port())]
    if arm == "stack":
        extra += ["--view-source", "stack"]
    return sb.run_stack(args, extra, name_of=_name, startup_s=STARTUP_S,
                        prefix="view_bench_", series=True)


def realtime(duration_s: float, arm: str) -> dict[str, Any]:
    """One realtime 100 Hz run: latency percentiles (all, and outside host stalls)."""
    probes = start_probes(duration_s + 120.0)
    try:
        out, per = run_stack(["paper", "--mode", "realtime", "--rate-hz", "100", "--duration-s",
                              str(duration_s)], arm)
        for row in per.values():
            row.pop("series", None)
    finally:
        stalls, _fifo = stop_probes(probes)
    bag = out / "bag"
    att = {cdr.decode_attitude(m.data).seq: m.publish_time_ns
           for m in read_bag(bag, topics=[itf.ATTITUDE.name])}
    pairs = [(att[s.seq], m.publish_time_ns)
             for m in read_bag(bag, topics=[itf.TORQUE.name])
             if (s := cdr.decode_torque(m.data)).seq in att]
    pa = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    lat = (pa[:, 1] - pa[:, 0]) * 1e-6
    own = lat[~overlaps(stalls, pa[:, 0], pa[:, 1])]
    return {"arm": arm, "answered": len(lat), "load_1min": os.getloadavg()[0],
            "latency_p50_ms": float(np.percentile(lat, 50)),
            "latency_p99_ms": float(np.percentile(lat, 99)),
            "latency_own_p99_ms": float(np.percentile(own, 99)) if len(own) else float("nan"),
            "host_stalls": len(stalls), "processes": per}


def _cpu(r: dict[str, Any], name: str) -> str:
    """A process's CPU [% of a core]: in the plant's run window where known (lockstep),
    else steady (after STARTUP_S); over its life in brackets; peak RSS."""
    p = r["processes"].get(name)
    if not p:
        return "-"
    main = p.get("run_cpu_percent", p.get("steady_cpu_percent"))
    return (f"{'-' if main is None else f'{main:.1f} %'} ({p['cpu_percent']:.1f} %) / "
            f"{p['peak_rss_MiB']:.0f} MiB")


def _rotated(i: int) -> tuple[str, ...]:
    """Round ``i``'s order of the arms (each arm first, middle and last in turn)."""
    k = i % len(ARMS)
    return ARMS[k:] + ARMS[:k]


def _report_lines(rt: list[dict[str, Any]], rt_rounds: int, rt_s: float, quick: bool,
                  load_before: tuple[float, ...], when: str) -> list[str]:
    """The results page (view.md) of the measured rounds."""

    def med(rows: list[dict[str, Any]], arm: str, key: str) -> float:
        return float(np.median([r[key] for r in rows if r["arm"] == arm]))

    load = f"load average {load_before[0]:.1f} before, {os.getloadavg()[0]:.1f} after"
    lines = [
        "# Live view cost in realtime (`--view`)", "",
        f"Run as `python -m bench.view_bench{' --quick' if quick else ''}` on "
        f"{when}: {platform.python_version()} {platform.platform()}, "
        f"{psutil.cpu_count()} CPUs ({load}). Paper scenario, recorder on. Arms, "
        "interleaved with the order rotating per round: **off** (no view), **feed** "
        "(`--view`: the viewer reads the recorder's display feed, the default) and "
        "**stack** (`--view --view-source stack`: the viewer subscribes to the loop's "
        "topics, as before the feed); web mode, no browser attached. Lockstep throughput: "
        "`view_paired.md` (paired windows of one run).", "",
        f"## Realtime 100 Hz ({rt_s:g} s, {rt_rounds} rounds)", "",
        "| run | arm | answered | latency p50 | p99 | p99 own | host stalls | "
        "viewer node CPU, steady from 8 s after its start (life) / RSS | "
        "web page server | controller CPU |",
        "|---:|:---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {i + 1} | {r['arm']} | {r['answered']} | "
              f"{r['latency_p50_ms']:.2f} ms | {r['latency_p99_ms']:.2f} ms | "
              f"{r['latency_own_p99_ms']:.2f} ms | {r['host_stalls']} | "
              f"{_cpu(r, 'viewer_node')} | {_cpu(r, 'rerun_web_server')} | "
              f"{_cpu(r, 'controller_node')} |" for i, r in enumerate(rt)]
    lines += ["", "Median p99 (outside host stalls): " + ", ".join(
        f"{arm} **{med(rt, arm, 'latency_p99_ms'):.2f} ms** "
        f"({med(rt, arm, 'latency_own_p99_ms'):.2f} ms)" for arm in ARMS) + ".", "",
        "The feed: the recorder, which takes every message anyway, republishes the newest of "
        "each display topic on `/display/<topic>` at most 30 times a second (best effort, "
        "keep-last 1); with it the loop's publishers have no reader more than without a "
        "view. In the stack arm they deliver every sample of six topics to one more reader.",
        ""]
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one short round")
    ap.add_argument("--rt-rounds", type=int, default=3, help="realtime rounds (default 3)")
    args = ap.parse_args(argv)
    rt_rounds = 1 if args.quick else max(1, args.rt_rounds)
    load_before = os.getloadavg()
    rt_s = 15.0 if args.quick else 30.0
    rt: list[dict[str, Any]] = []
    for i in range(rt_rounds):
        for arm in _rotated(i):
            rt.append(realtime(rt_s, arm))
            print(f"realtime {arm}: p99 {rt[-1]['latency_p99_ms']:.2f} ms "
                  f"(own {rt[-1]['latency_own_p99_ms']:.2f} ms), viewer "
                  f"{_cpu(rt[-1], 'viewer_node')}", flush=True)

    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    lines = _report_lines(rt, rt_rounds, rt_s, args.quick, load_before, when)
    write_result("view", *split_title("\n".join(lines)), {"generated": when, "realtime": rt},
                 figures=[Figure(f"realtime 100 Hz latency p99 outside host stalls, {arm}",
                                 float(np.median([r["latency_own_p99_ms"] for r in rt
                                                  if r["arm"] == arm])), "ms")
                          for arm in ARMS],
                 command="python -m bench.view_bench")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
