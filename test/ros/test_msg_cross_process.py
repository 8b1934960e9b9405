"""Every msg_defs message crosses a process boundary over real DDS intact, field by field."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
from msg_samples import diff, fill, message_types, to_plain

pytestmark = pytest.mark.ros

HERE = Path(__file__).parent

# The names the issue fixes, so tools and tests agree on them.
REQUIRED_FIELDS = {
    "AttitudeMRP": {"header", "q", "seq"},
    "AttitudeReference": {"header", "q_d", "q_d_dot", "q_d_ddot", "q_d_dddot"},
    "TorqueCommand": {"header", "seq", "torque", "saturated"},
    "ControllerState": {"header", "e", "e_f", "p", "torque", "theta_hat", "status",
                        "n_rejected_attitude", "n_rejected_reference", "n_rejected_stamp"},
    "PlantTruth": {"header", "q", "omega", "torque_applied"},
}


def test_required_messages_and_fields_exist() -> None:
    types = message_types()
    for name, fields in REQUIRED_FIELDS.items():
        assert name in types, f"msg_defs has no {name}"
        missing = fields - set(types[name].get_fields_and_field_types())
        assert not missing, f"{name} lacks {missing}"
    assert types["ControllerState"].get_fields_and_field_types()["theta_hat"] == "double[6]"


def test_fill_sets_every_field_away_from_default() -> None:
    for name, cls in message_types().items():
        assert diff(to_plain(cls()), to_plain(fill(cls))), f"fill({name}) changed nothing"
        # and the diff finds a single-field change: the comparison can fail
        changed = fill(cls)
        changed.header.frame_id = "other"
        assert diff(to_plain(fill(cls)), to_plain(changed)) == [
            f".header.frame_id: {fill(cls).header.frame_id!r} != 'other'"]


def test_every_message_type_crosses_processes(ros_env: dict[str, str]) -> None:
    import rclpy
    from msg_sender import QOS
    from rclpy.node import Node
    from std_msgs.msg import String

    types = message_types()
    sender = subprocess.Popen([sys.executable, str(HERE / "msg_sender.py"), "--timeout-s", "60"],
                              env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = Node("xproc_receiver", context=context)
        received: dict[str, object] = {}
        for name, cls in types.items():
            node.create_subscription(cls, f"/xproc/{name}",
                                     lambda m, n=name: received.setdefault(n, m), QOS)
        ack = node.create_publisher(String, "/xproc/ack", QOS)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 45.0
        while len(received) < len(types) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
            assert sender.poll() is None, f"sender died: {sender.stdout.read()}"
        assert set(received) == set(types), f"never received {set(types) - set(received)}"
        for name, cls in types.items():
            problems = diff(to_plain(fill(cls)), to_plain(received[name]))
            assert not problems, f"{name} changed in transit: {problems}"
        ack.publish(String(data="done"))
        deadline = time.monotonic() + 20.0
        while sender.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        out = sender.communicate(timeout=10)[0]
        assert sender.returncode == 0, f"sender exit {sender.returncode}: {out}"
    finally:
        if sender.poll() is None:
            sender.kill()
            sender.wait()
        rclpy.shutdown(context=context)
