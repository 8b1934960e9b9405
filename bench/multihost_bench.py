"""The stack on one host against the controller across a veth link (issue 13), in one run.

Two network namespaces stand for two hosts (needs root: ``ip netns``). "Same host": every
node in namespace A (discovery on LOCALHOST). "Across": the launcher, plant, reference and
recorder in A, the controller in B started with the command the launcher prints
(``attitude-stack node``), discovery SUBNET over the veth pair.

- lockstep throughput: sim samples per wall second of the paper scenario (plant log times);
- realtime at 100 Hz: attitude -> torque latency p50/p99 from the DDS source timestamps in
  the bag (the torque's publish time minus the attitude's; both namespaces share the
  machine's clock), with a stall probe per CPU beside the run (bench.stall_probe)
  so that answers a host stall overlaps are counted apart.

Run: ``python -m bench.multihost_bench [--quick]``; writes bench/results/multihost.{md,json}.
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from attitude_common import interfaces as itf
from attitude_common.domains import reserve_domain
from attitude_log.reader import read_bag
from bench.common import STALL_THRESHOLD_MS, split_title, start_probes, stop_probes, write_result
from bench.stack_bench import lockstep_rate
from bench.stall_probe import overlaps

ROOT = Path(__file__).resolve().parents[1]


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@contextmanager
def two_hosts() -> Iterator[tuple[str, str]]:
    """Namespaces A and B joined by a veth pair, 10.214.0.1 and .2; removed afterwards."""
    tag = str(os.getpid() % 100000)
    a, b = f"mbA{tag}", f"mbB{tag}"
    made = []
    try:
        for ns in (a, b):
            _ip("netns", "add", ns)
            made.append(ns)
        _ip("link", "add", f"vbA{tag}", "type", "veth", "peer", "name", f"vbB{tag}")
        for ns, veth, addr in ((a, f"vbA{tag}", "10.214.0.1"), (b, f"vbB{tag}", "10.214.0.2")):
            _ip("link", "set", veth, "netns", ns)
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", veth)
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", veth, "up")
        yield a, b
    finally:
        for ns in made:
            subprocess.run(["ip", "netns", "del", ns], check=False)


def _env(domain: int) -> dict[str, str]:
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                PYTHONUNBUFFERED="1")


def run_stack(ns_a: str, ns_b: str | None, domain: int, args: list[str]) -> Path:
    """One launcher run in ``ns_a``; with ``ns_b``, the controller there (the printed
    command) and discovery SUBNET. Returns the run folder."""
    out = Path(tempfile.mkdtemp(prefix="multihost_bench_")) / "run"
    env = _env(domain)
    cmd = [sys.executable, "-m", "launch_scripts.launcher", "run", *args, "--out", str(out),
           "--quiet", "--no-report"]
    if ns_b is not None:
        cmd += ["--remote", "controller", "--discovery-range", "SUBNET", "--remote-timeout-s", "60"]
    launcher = subprocess.Popen(["ip", "netns", "exec", ns_a, *cmd], env=env, cwd=ROOT,
                                stderr=subprocess.PIPE, text=True)
    node = None
    assert launcher.stderr is not None
    try:
        if ns_b is not None:
            for line in launcher.stderr:
                if line.startswith("  attitude-stack node controller "):
                    remote = shlex.split(line.strip())
                    node = subprocess.Popen(
                        ["ip", "netns", "exec", ns_b, sys.executable, "-m",
                         "launch_scripts.launcher", *remote[1:], "--out", str(out) + "-remote"],
                        env=env, cwd=ROOT, stderr=subprocess.DEVNULL)
                    break
        rest = launcher.stderr.read()
        if launcher.wait() != 0:
            raise RuntimeError(f"launcher failed:\n{rest}")
        if node is not None and node.wait(timeout=60) != 0:
            raise RuntimeError(f"remote controller exited with {node.returncode}")
    finally:
        for p in (launcher, node):
            if p is not None and p.poll() is None:
                p.kill()
    return out


def lockstep(ns_a: str, ns_b: str | None, domain: int, duration_s: float) -> dict[str, Any]:
    """Samples per wall second of a 100 Hz lockstep run (``stack_bench.lockstep_rate``)."""
    out = run_stack(ns_a, ns_b, domain, ["paper", "--duration-s", str(duration_s)])
    return lockstep_rate(out, duration_s)


def realtime(ns_a: str, ns_b: str | None, domain: int, duration_s: float) -> dict[str, Any]:
    """A 100 Hz realtime run; latency attitude -> torque and its split by host stalls."""
    probes = start_probes(duration_s + 120.0)
    try:
        out = run_stack(ns_a, ns_b, domain, ["paper", "--mode", "realtime", "--rate-hz", "100",
                                             "--duration-s", str(duration_s)])
    finally:
        stalls, fifo = stop_probes(probes)
    from rclpy.serialization import deserialize_message

    from msg_defs.msg import AttitudeMRP, TorqueCommand

    bag = out / "bag"
    att = {}
    for m in read_bag(bag, topics=[itf.ATTITUDE.name]):
        att[deserialize_message(m.data, AttitudeMRP).seq] = m.publish_time_ns
    pairs = [(att[s], m.publish_time_ns) for m in read_bag(bag, topics=[itf.TORQUE.name])
             if (s := deserialize_message(m.data, TorqueCommand).seq) in att]
    pa = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    lat = (pa[:, 1] - pa[:, 0]) * 1e-6
    stalled = overlaps(stalls, pa[:, 0], pa[:, 1])
    own = lat[~stalled]
    first, last = int(pa[:, 0].min()), int(pa[:, 1].max())
    in_run = (stalls[:, 1] > first) & (stalls[:, 0] < last) if len(stalls) else np.array([])
    stall_ms = (stalls[in_run, 1] - stalls[in_run, 0]) * 1e-6 if len(stalls) else np.array([])
    return {"samples": len(att), "answered": len(lat),
            "latency_p50_ms": float(np.percentile(lat, 50)),
            "latency_p99_ms": float(np.percentile(lat, 99)),
            "latency_max_ms": float(lat.max()),
            "latency_own_p50_ms": float(np.percentile(own, 50)) if len(own) else float("nan"),
            "latency_own_p99_ms": float(np.percentile(own, 99)) if len(own) else float("nan"),
            "answers_stalled": int(stalled.sum()),
            "host_stalls": {"probe_sched_fifo": fifo, "count": len(stall_ms),
                            "total_ms": float(stall_ms.sum()),
                            "max_ms": float(stall_ms.max()) if len(stall_ms) else 0.0,
                            "threshold_ms": STALL_THRESHOLD_MS}}


def render(results: dict[str, Any]) -> str:
    lines = ["# Nodes on separate hosts: same host against across a veth link", "",
             f"Run as `python -m bench.multihost_bench` on {results['generated']}: "
             f"{results['machine']}. Two network namespaces stand for two hosts; across: the "
             "controller alone in namespace B, everything else in A, Fast DDS over UDP on the "
             "veth pair (discovery SUBNET); same host: every node in A (LOCALHOST, shared "
             "memory). Configurations interleaved, in one run; recorder on.", "",
             "## Lockstep throughput (paper scenario)", "",
             "| round | same host | across the link | ratio |", "|---:|---:|---:|---:|"]
    for i, r in enumerate(results["lockstep"], 1):
        s, x = r["same_host"], r["across"]
        lines.append(f"| {i} | {s['samples_per_s']:.0f} samples/s | {x['samples_per_s']:.0f} "
                     f"samples/s | {x['samples_per_s'] / s['samples_per_s']:.2f} |")
    lines += ["", "## Realtime 100 Hz: attitude -> torque latency", "",
              "A stall probe per CPU (SCHED_FIFO 99, waking every 0.5 ms) beside each run; an "
              f"answer that a probe gap above {STALL_THRESHOLD_MS:g} ms overlaps is a host "
              "stall's, the rest are the stack's own.", "",
              "| configuration | answered / samples | p50 | p99 | p99 own | max | answers in "
              "host stalls | host stalls in the run |",
              "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, key in (("same host", "same_host"), ("across the link", "across")):
        r = results["realtime"][key]
        h = r["host_stalls"]
        lines.append(f"| {name} | {r['answered']} / {r['samples']} | "
                     f"{r['latency_p50_ms']:.2f} ms | {r['latency_p99_ms']:.2f} ms | "
                     f"{r['latency_own_p99_ms']:.2f} ms | {r['latency_max_ms']:.1f} ms | "
                     f"{r['answers_stalled']} | {h['count']}, {h['total_ms']:.0f} ms in all, "
                     f"longest {h['max_ms']:.0f} ms |")
    lines += ["", f"Load average (1, 5, 15 min) before: {results['loadavg_before']}; at the "
              f"end: {results['loadavg']} (2 CPUs: other people's work ran beside this; "
              "the lockstep rounds show how much the host's speed drifted between runs)."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short runs (smoke test)")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved lockstep rounds")
    args = parser.parse_args(argv)
    if os.geteuid() != 0:
        print("multihost_bench: needs root (ip netns); skipped", file=sys.stderr)
        return 0
    ls_dur, rt_dur = (5.0, 10.0) if args.quick else (20.0, 30.0)
    load_before = " ".join(f"{x:.2f}" for x in os.getloadavg())
    domain, handle = reserve_domain()
    try:
        with two_hosts() as (a, b):
            rounds = [{"same_host": lockstep(a, None, domain, ls_dur),
                       "across": lockstep(a, b, domain, ls_dur)}
                      for _ in range(1 if args.quick else args.rounds)]
            rt = {"same_host": realtime(a, None, domain, rt_dur),
                  "across": realtime(a, b, domain, rt_dur)}
    finally:
        handle.close()
    results = {"generated": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
               "machine": f"{platform.python_version()} {platform.platform()}, "
                          f"{os.cpu_count()} CPUs",
               "lockstep_duration_s": ls_dur, "realtime_duration_s": rt_dur,
               "lockstep": rounds, "realtime": rt,
               "loadavg_before": load_before,
               "loadavg": " ".join(f"{x:.2f}" for x in os.getloadavg())}
    md = render(results)
    write_result("multihost", *split_title(md), results,
                 command="python -m bench.multihost_bench")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
