"""Host floor: what a paced two-process exchange costs on this machine, with no stack at all.

The HIL device round trip (device ATTITUDE frame -> bridge -> /attitude -> controller ->
/torque_cmd -> bridge -> TORQUE frame -> device) holds one DDS round trip between two
processes and two UDP hops. This benchmark measures the two parts alone, paced at the loop
rate as the stack runs (a process that sleeps between samples pays the wake-up of an idle
CPU, a back-to-back ping-pong does not):

* ``udp``: a bare UDP echo between two processes over loopback, no ROS;
* ``dds``: a bare rclpy ping-pong (``bench/pingpong.py``'s pong, the stack's message types and
  QoS), the pinger sleeping to each period's deadline.

A stall probe per CPU (``bench/stall_probe.py``) runs beside; round trips a host stall
overlaps are counted apart. The DDS p99 (outside stalls) plus the UDP echo's
shortest round trip is a floor under the device round trip's p99: no bridge can beat it on
this host.

Run: ``python -m bench.host_floor [--count N] [--rate HZ]`` prints the table; ``make bench``
(bench/run_all.py) writes it to bench/results/host_floor.md. The ``udp-echo``, ``udp-ping``
and ``dds-ping`` roles are the benchmark's own child processes.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from typing import Any

import numpy as np

from attitude_common.ports import free_port
from bench.common import start_probes, stop_probes
from bench.stall_probe import overlaps


def _pace(t0_ns: int, k: int, period_ns: int) -> None:
    """Sleep to the k-th period's deadline (steady clock)."""
    due = t0_ns + (k + 1) * period_ns
    while (left := due - time.monotonic_ns()) > 0:
        time.sleep(left * 1e-9)


def udp_echo(port: int) -> None:
    """Answer every datagram on 127.0.0.1:``port`` with itself until killed."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    while True:
        data, addr = sock.recvfrom(2048)
        sock.sendto(data, addr)


def udp_ping(port: int, count: int, rate_hz: float) -> dict[str, list[int]]:
    """``count`` paced 64-byte round trips to the echo: wall start [ns] and rtt [ns] each."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(1.0)
    period_ns = round(1e9 / rate_hz)
    payload = bytes(64)
    for _ in range(20):  # warm up
        sock.sendto(payload, ("127.0.0.1", port))
        sock.recvfrom(2048)
    start, rtt = [], []
    t0 = time.monotonic_ns()
    for k in range(count):
        _pace(t0, k, period_ns)
        wall, s = time.time_ns(), time.monotonic_ns()
        sock.sendto(payload, ("127.0.0.1", port))
        sock.recvfrom(2048)
        rtt.append(time.monotonic_ns() - s)
        start.append(wall)
    return {"start_wall_ns": start, "rtt_ns": rtt}


def dds_ping(count: int, rate_hz: float) -> dict[str, list[int]]:
    """``count`` paced AttitudeMRP -> TorqueCommand round trips through bench.pingpong's pong."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from attitude_common import interfaces as itf
    from attitude_common.ros_util import qos_profile
    from bench.pingpong import PING, PONG
    from msg_defs.msg import AttitudeMRP, TorqueCommand

    rclpy.init()
    try:
        node = Node("host_floor_ping")
        got: dict[int, int] = {}
        pub = node.create_publisher(AttitudeMRP, PING, qos_profile(itf.ATTITUDE))
        sub = node.create_subscription(
            TorqueCommand, PONG, lambda m: got.__setitem__(m.seq, time.monotonic_ns()),
            qos_profile(itf.TORQUE))
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        while pub.get_subscription_count() < 1 or sub.get_publisher_count() < 1:
            ex.spin_once(timeout_sec=0.05)
        period_ns = round(1e9 / rate_hz)
        start, rtt = [], []
        t0 = time.monotonic_ns()
        for k in range(count + 20):  # the first 20: warm-up
            due = t0 + (k + 1) * period_ns
            while (left := due - time.monotonic_ns()) > 0:
                ex.spin_once(timeout_sec=left * 1e-9)
            wall, s = time.time_ns(), time.monotonic_ns()
            pub.publish(AttitudeMRP(seq=k))
            while k not in got:
                ex.spin_once(timeout_sec=0.05)
            if k >= 20:
                rtt.append(got.pop(k) - s)
                start.append(wall)
        return {"start_wall_ns": start, "rtt_ns": rtt}
    finally:
        if rclpy.ok():
            rclpy.shutdown()


def _child(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "bench.host_floor", *args],
                            stdout=subprocess.PIPE, text=True, env=dict(os.environ))


def _stats(log: dict[str, list[int]], stalls: np.ndarray) -> dict[str, Any]:
    start = np.asarray(log["start_wall_ns"], dtype=np.int64)
    rtt = np.asarray(log["rtt_ns"], dtype=np.int64)
    hit = overlaps(stalls, start, start + rtt)
    own = rtt[~hit] * 1e-6
    allr = rtt * 1e-6
    return {"count": len(rtt), "overlapped_by_stalls": int(hit.sum()),
            "p50_ms": float(np.percentile(allr, 50)), "p99_ms": float(np.percentile(allr, 99)),
            "min_ms": float(allr.min()), "max_ms": float(allr.max()),
            "own_p50_ms": float(np.percentile(own, 50)) if len(own) else None,
            "own_p99_ms": float(np.percentile(own, 99)) if len(own) else None}


def run_bench(count: int = 3000, rate_hz: float = 100.0) -> dict[str, Any]:
    """Both floors, one after the other, each with the stall probes beside it."""
    out: dict[str, Any] = {"count": count, "rate_hz": rate_hz}
    port = free_port(kind="udp")
    echo = _child(["udp-echo", "--port", str(port)])
    probes = start_probes(count / rate_hz + 60.0)
    try:
        time.sleep(0.5)
        ping = _child(["udp-ping", "--port", str(port), "--count", str(count),
                       "--rate", str(rate_hz)])
        udp_log = json.loads(ping.communicate(timeout=count / rate_hz + 60)[0])
    finally:
        stalls, fifo = stop_probes(probes)
        echo.kill()
        echo.wait()
    out["udp"] = _stats(udp_log, stalls)
    out["probe_sched_fifo"] = fifo
    pong = subprocess.Popen([sys.executable, "-m", "bench.pingpong", "pong"],
                            env=dict(os.environ))
    probes = start_probes(count / rate_hz + 60.0)
    try:
        ping = _child(["dds-ping", "--count", str(count), "--rate", str(rate_hz)])
        dds_log = json.loads(ping.communicate(timeout=count / rate_hz + 120)[0])
    finally:
        stalls, _ = stop_probes(probes)
        pong.send_signal(2)
        try:
            pong.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pong.kill()
            pong.wait()
    out["dds"] = _stats(dds_log, stalls)
    # every device round trip holds one DDS round trip and two UDP hops, so its p99 is at
    # least the DDS p99 plus the two hops' shortest time: p99(X + Y) >= p99(X) + min(Y)
    dds_p99 = out["dds"]["own_p99_ms"]
    out["device_floor_p99_ms"] = (dds_p99 + out["udp"]["min_ms"]) if dds_p99 else None
    return out


def to_markdown(r: dict[str, Any]) -> list[str]:
    """The host-floor section of bench/results/hil_bench.md."""
    rows = []
    for key, what in (("udp", "bare UDP echo, 2 processes, loopback (no ROS)"),
                      ("dds", "bare rclpy ping-pong, 2 processes (stack's types and QoS)")):
        s = r[key]
        rows.append(f"| {what} | {s['count']} | {s['p50_ms']:.3f} / {s['p99_ms']:.3f} / "
                    f"{s['max_ms']:.2f} | {s['own_p99_ms']:.3f} | {s['overlapped_by_stalls']} |")
    return [
        f"## Host floor: paced two-process round trips at {r['rate_hz']:g} Hz, no stack "
        "(`bench/host_floor.py`)",
        "",
        "Each process sleeps between samples, as the stack's do; a stall probe per CPU beside.",
        "",
        "| exchange | samples | p50 / p99 / max [ms] | p99 outside stalls [ms] | "
        "overlapped by stalls |",
        "| --- | ---: | ---: | ---: | ---: |",
        *rows,
        "",
        "The device round trip holds one such DDS round trip and two UDP hops: its floor here "
        f"p99 is at least **{r['device_floor_p99_ms']:.2f} ms** (the DDS p99 outside stalls + the "
        "UDP echo's shortest round trip), before the bridge, the controller or any other "
        "process does any work.",
        "",
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("role", nargs="?", default="bench",
                        choices=("bench", "udp-echo", "udp-ping", "dds-ping"))
    parser.add_argument("--port", type=int, default=0)
    parser.add_argument("--count", type=int, default=3000)
    parser.add_argument("--rate", type=float, default=100.0, help="loop rate [Hz]")
    args = parser.parse_args(argv)
    if args.role == "udp-echo":
        udp_echo(args.port)
    elif args.role == "udp-ping":
        print(json.dumps(udp_ping(args.port, args.count, args.rate)))
    elif args.role == "dds-ping":
        print(json.dumps(dds_ping(args.count, args.rate)))
    else:
        print("\n".join(to_markdown(run_bench(args.count, args.rate))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
