"""Sender process of the cross-process interface test.

Publishes one filled instance of every msg_defs message on ``/xproc/<Type>`` (reliable,
transient-local, so a late subscriber still gets it) and keeps spinning until the receiver
says ``done`` on ``/xproc/ack`` or the timeout passes. Exit 0 on ack, 3 on timeout.
"""

from __future__ import annotations

import argparse
import sys

import rclpy
from msg_samples import fill, message_types
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.TRANSIENT_LOCAL)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--timeout-s", type=float, default=60.0)
    args = parser.parse_args(argv)
    rclpy.init()
    node = Node("xproc_sender")
    acked: list[str] = []
    node.create_subscription(String, "/xproc/ack", lambda m: acked.append(m.data), QOS)
    pubs = {name: node.create_publisher(cls, f"/xproc/{name}", QOS)
            for name, cls in message_types().items()}
    for name, pub in pubs.items():
        pub.publish(fill(message_types()[name]))
    print(f"sender: published {sorted(pubs)}", flush=True)
    end = node.get_clock().now().nanoseconds + int(args.timeout_s * 1e9)
    while "done" not in acked and node.get_clock().now().nanoseconds < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    node.destroy_node()
    rclpy.shutdown()
    return 0 if "done" in acked else 3


if __name__ == "__main__":
    sys.exit(main())
