"""foxglove: the stack's topics over the Foxglove WebSocket protocol (``attitude-stack run
--foxglove [PORT]``, or ``python -m attitude_view.foxglove_server``).

What ``foxglove_bridge`` gives a ROS user, for this stack, with the foxglove-sdk server
(``foxglove.start_server``, bound to 127.0.0.1 unless ``host`` opens it): every topic of
``topics`` is a channel with message encoding ``cdr`` and its ``ros2msg`` schema, the same
schema text the recorder writes into MCAP (``attitude_log.schema.message_definition_text``), so
Foxglove's ROS panels decode the CDR bytes as they came off DDS (forwarded untouched). One
more channel, ``FRAME_TOPIC`` (``foxglove.FrameTransform``), carries the body frame relative
to the reference frame (``reference`` -> ``body``) and the reference relative to the inertial
frame (``inertial`` -> ``reference``), for the 3D panel.

Off the control path, like the viewer: best-effort, volatile, keep-last ``queue_depth``
subscriptions drained every 1/``poll_rate_hz``; depth 1 forwards the newest message per topic
per poll (a display), a deeper queue forwards every message a poll period holds.

Exit 0 on SIGINT/SIGTERM, 2 for a bad parameter, 11 for a port in use (naming it), 1
otherwise (docs/cli.md).
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from attitude_common import cdr
from attitude_common import interfaces as itf
from attitude_common.mrp import mrp_to_quat, quat_compose
from attitude_common.params import EXIT_BAD_PARAMETER, NodeConfigError, ParamSpec
from attitude_common.shutdown import StopEvent, install_stop_handlers
from attitude_view.servers import DEFAULT_HOST, ViewError, check_port_free

if TYPE_CHECKING:
    from rclpy.node import Node

NODE_NAME = "foxglove"
DEFAULT_PORT = 8765
FRAME_TOPIC = "/view/frames"
INERTIAL_FRAME, REFERENCE_FRAME, BODY_FRAME = "inertial", "reference", "body"
SPIN_TIMEOUT_S = 0.1     # longest wait per turn [s]
VIEW_NICE = 10           # nice increment of this process (the loop's nodes: 0)


def quat_BR(sigma_BN: Sequence[float], sigma_RN: Sequence[float]) -> np.ndarray:
    """Scalar-last quaternion of the body frame B relative to the reference frame R.

    Parameters
    ----------
    sigma_BN, sigma_RN : sequence of 3 floats
        MRPs of B and of R relative to N [-].

    Returns
    -------
    numpy.ndarray, shape (4,)
        ``[x, y, z, w]`` whose rotation maps B coordinates to R coordinates (``[RB]``, what a
        ROS / Foxglove transform with parent R and child B holds), w >= 0.
    """
    q_bn = mrp_to_quat(np.asarray(sigma_BN, dtype=float))
    q_rn = mrp_to_quat(np.asarray(sigma_RN, dtype=float))
    q_nr = np.array([-q_rn[0], -q_rn[1], -q_rn[2], q_rn[3]])
    q = quat_compose(q_bn, q_nr)   # [BR] = [BN][NR] in mrp's convention: rotation [RB]
    return -q if q[3] < 0 else q


@dataclass(frozen=True)
class FoxgloveConfig:
    """The endpoint's validated parameters."""

    topics: tuple[str, ...]
    host: str
    port: int               # WebSocket port [-]
    poll_rate_hz: float     # queue drains per second [Hz]
    queue_depth: int        # subscription history [messages]


def param_specs() -> tuple[ParamSpec, ...]:
    """The declared parameters."""
    return (
        ParamSpec("topics", [s.name for s in itf.RECORDED_TOPICS], "topics to serve (from "
                  "attitude_common.interfaces)"),
        ParamSpec("host", DEFAULT_HOST, "address the WebSocket server binds; 127.0.0.1 "
                  "serves this machine only"),
        ParamSpec("port", DEFAULT_PORT, "WebSocket port (ws://host:port, subprotocol "
                  "foxglove.sdk.v1)", "-", low=1, high=65535),
        ParamSpec("poll_rate_hz", 30.0, "queue drains per second", "Hz", low=1.0, high=1000.0),
        ParamSpec("queue_depth", 1, "history of each best-effort subscription; 1 forwards "
                  "the newest message per topic per poll", "messages", low=1, high=10000),
    )


def config_from_values(values: Mapping[str, Any]) -> FoxgloveConfig:
    """Check the parameters; NodeConfigError naming the one that is wrong."""
    raw = values["topics"]
    names = [raw] if isinstance(raw, str) else [str(n) for n in raw or ()]
    topics: list[str] = []
    for name in names:
        try:
            itf.topic_by_name(name)
        except KeyError as exc:
            raise NodeConfigError(f"topics: {exc.args[0]}") from None
        if name not in topics:
            topics.append(name)
    if not topics:
        raise NodeConfigError("topics: empty; name at least one topic")
    host = str(values["host"]).strip()
    if not host:
        raise NodeConfigError("host: empty; 127.0.0.1 serves this machine only")
    return FoxgloveConfig(tuple(topics), host, int(values["port"]),
                          float(values["poll_rate_hz"]), int(values["queue_depth"]))


def ros_channel(topic: str, ros_type: str) -> Any:
    """A foxglove Channel of a ROS 2 topic: cdr messages, its ros2msg schema (the text the
    recorder writes to MCAP)."""
    import foxglove

    from attitude_log.schema import message_definition_text

    pkg, _, name = ros_type.split("/")
    schema = foxglove.Schema(name=f"{pkg}/msg/{name}", encoding="ros2msg",
                             data=message_definition_text(ros_type).encode())
    return foxglove.Channel(topic, schema=schema, message_encoding="cdr")


class Bridge:
    """Raw subscriptions forwarded to foxglove channels, plus the frame transforms."""

    def __init__(self, node: Node, config: FoxgloveConfig) -> None:
        from foxglove.channels import FrameTransformChannel

        from attitude_common.msg_types import message_class
        from attitude_view.viewer_node import display_qos

        self.node = node
        self.channels = {t: ros_channel(t, itf.topic_by_name(t).type) for t in config.topics}
        self.frames = FrameTransformChannel(FRAME_TOPIC)
        self.forwarded: dict[str, int] = dict.fromkeys(config.topics, 0)
        self.rejected = 0
        self._sigma_RN: tuple[float, float, float] | None = None
        qos = display_qos(config.queue_depth)
        self.subscriptions = []
        wanted = set(config.topics) | {itf.ATTITUDE.name, itf.REFERENCE.name}
        for name in sorted(wanted):
            spec = itf.topic_by_name(name)
            self.subscriptions.append(node.create_subscription(
                message_class(spec.type), name, functools.partial(self._on_message, name),
                qos, raw=True))

    def _on_message(self, topic: str, data: bytes) -> None:
        channel = self.channels.get(topic)
        if channel is not None:
            channel.log(bytes(data))
            self.forwarded[topic] += 1
        try:
            if topic == itf.REFERENCE.name:
                self._sigma_RN = cdr.decode_reference(data).q_d
            elif topic == itf.ATTITUDE.name and self._sigma_RN is not None:
                self._frames(cdr.decode_attitude(data))
        except ValueError:   # CdrError: a malformed message is counted, never fatal
            self.rejected += 1

    def _frames(self, att: cdr.AttitudeSample) -> None:
        from foxglove.messages import FrameTransform, Quaternion, Timestamp, Vector3

        assert self._sigma_RN is not None
        sec, nsec = divmod(att.stamp_ns, 1_000_000_000)
        stamp = Timestamp(sec=sec, nsec=nsec)
        zero = Vector3(x=0.0, y=0.0, z=0.0)
        q_rn = mrp_to_quat(np.asarray(self._sigma_RN, dtype=float))
        q_br = quat_BR(att.q, self._sigma_RN)
        for parent, child, q in ((INERTIAL_FRAME, REFERENCE_FRAME, q_rn),
                                 (REFERENCE_FRAME, BODY_FRAME, q_br)):
            self.frames.log(FrameTransform(
                timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                translation=zero, rotation=Quaternion(x=float(q[0]), y=float(q[1]),
                                                      z=float(q[2]), w=float(q[3]))))


def run(node: Node, config: FoxgloveConfig, stop: StopEvent) -> int:
    """Serve until ``stop`` is set."""
    import foxglove

    from attitude_common.ros_util import LeanSpinner

    check_port_free(config.host, config.port, "port")
    server = foxglove.start_server(name="attitude_stack", host=config.host, port=config.port)
    try:
        bridge = Bridge(node, config)
        spinner = LeanSpinner(node, bridge.subscriptions)
        print(f"foxglove: ws://{config.host}:{server.port} (Foxglove: open connection, "
              f"Foxglove WebSocket)", flush=True)
        period = 1.0 / config.poll_rate_hz
        while not stop.is_set():
            spinner.spin_once(SPIN_TIMEOUT_S)
            stop.wait(period)
        node.get_logger().info(f"foxglove: forwarded {bridge.forwarded}; "
                               f"rejected {bridge.rejected}")
    finally:
        server.stop()
    return 0


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point: ``python -m attitude_view.foxglove_server --ros-args -p ...``."""
    stop = install_stop_handlers()  # the stack's one scheme, first: a signal sets ``stop``
    # Below every node of the stack for the scheduler, from the first thread on (the
    # middleware's and Rerun's threads inherit it): a display yields to the loop.
    with contextlib.suppress(OSError):
        os.nice(VIEW_NICE)

    from attitude_common.ros_util import run_configured_node

    return run_configured_node(NODE_NAME, param_specs(), config_from_values, run, stop,
                               args, failures=(ViewError,),
                               failure_code=EXIT_BAD_PARAMETER, failure_prefix="",
                               summary=__doc__ or "")


if __name__ == "__main__":
    sys.exit(main())
