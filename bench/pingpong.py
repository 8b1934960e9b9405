"""Bare two-process rclpy ping-pong: the yardstick for the lockstep stack's throughput.

The pinger publishes an ``AttitudeMRP`` (seq k) and spins until the ponger's
``TorqueCommand`` with seq k comes back, exactly the plant's lockstep wait; the ponger
answers from a plain ``rclpy.spin`` callback, as the controller does. Same message types and
QoS as the stack. Run: ``python -m bench.pingpong ping|pong --count N``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from attitude_common import interfaces as itf
from attitude_common.ros_util import qos_profile
from msg_defs.msg import AttitudeMRP, TorqueCommand

PING = "/bench/ping"
PONG = "/bench/pong"


def pong() -> None:
    node = Node("pong")
    pub = node.create_publisher(TorqueCommand, PONG, qos_profile(itf.TORQUE))

    def answer(msg: AttitudeMRP) -> None:
        out = TorqueCommand(seq=msg.seq)
        out.header = msg.header
        pub.publish(out)

    node.create_subscription(AttitudeMRP, PING, answer, qos_profile(itf.ATTITUDE))
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    with contextlib.suppress(KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        ex.spin()


def ping(count: int) -> dict[str, float]:
    """Round trips per second and latency percentiles [ms] over ``count`` exchanges."""
    node = Node("ping")
    got: dict[int, bool] = {}
    pub = node.create_publisher(AttitudeMRP, PING, qos_profile(itf.ATTITUDE))
    sub = node.create_subscription(TorqueCommand, PONG, lambda m: got.__setitem__(m.seq, True),
                                   qos_profile(itf.TORQUE))
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    steady = Clock(clock_type=ClockType.STEADY_TIME)
    while pub.get_subscription_count() < 1 or sub.get_publisher_count() < 1:
        ex.spin_once(timeout_sec=0.05)
    for _ in range(50):  # let the pair warm up
        ex.spin_once(timeout_sec=0.01)
    rtts = []
    t0 = steady.now().nanoseconds
    for k in range(count):
        s = steady.now().nanoseconds
        pub.publish(AttitudeMRP(seq=k))
        while k not in got:
            ex.spin_once(timeout_sec=0.05)
        del got[k]
        rtts.append((steady.now().nanoseconds - s) * 1e-6)
    wall = (steady.now().nanoseconds - t0) * 1e-9
    rtts.sort()
    return {"round_trips_per_s": count / wall, "rtt_p50_ms": rtts[len(rtts) // 2],
            "rtt_p99_ms": rtts[int(len(rtts) * 0.99)], "count": count}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("role", choices=("ping", "pong"))
    parser.add_argument("--count", type=int, default=3000)
    args = parser.parse_args(argv)
    rclpy.init()
    try:
        if args.role == "pong":
            pong()
        else:
            print(json.dumps(ping(args.count)))
    finally:
        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
