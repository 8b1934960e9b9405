"""reference_node: publishes the desired attitude q_d and its first three derivatives.

The trajectory is a closed-form core (``attitude_ctrl.reference``) chosen by the
``trajectory`` parameter; its own parameters are ``<trajectory>.<name>`` (for instance
``slew.axis``, ``slew.angle_rad``). The trajectory is refused before anything is published if
|q_d| would exceed ``max_mrp_norm`` within ``duration_s``.

Time modes: ``lockstep`` publishes one reference for every sample stamp k / ``rate_hz``,
``lockstep_lead_s`` ahead of the plant's ``/clock`` ticks (see ``on_clock``); ``realtime``
publishes at ``rate_hz`` on the node clock. The trajectory's time is t = (stamp - epoch_ns)
[s].
"""

from __future__ import annotations

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Header

from attitude_common import cdr
from attitude_common import interfaces as itf
from attitude_common.checkpoint import CheckpointError, CheckpointWriter, read_record
from attitude_common.params import NodeConfigError, apply_sched_priority
from attitude_common.rclpy_internals import parameter_overrides
from attitude_common.ros_util import (
    LeanSpinner,
    StackNode,
    qos_profile,
    run_node,
    stamp_to_ns,
    wait_until_listed,
)
from attitude_ctrl.node_checkpoint import ReferenceCheckpoint
from attitude_ctrl.node_params import REFERENCE_PARAMS
from attitude_ctrl.reference import (
    TRAJECTORY_NAMES,
    LeadSchedule,
    OffGridTickError,
    Trajectory,
    make_trajectory,
    trajectory_parameter_names,
)
from msg_defs.msg import AttitudeReference

PARAMS = REFERENCE_PARAMS  # declared by this node (specs: attitude_ctrl.node_params)


class ReferenceNode(StackNode):
    """Thin wrapper: Trajectory.sample(t) -> AttitudeReference."""

    def __init__(self) -> None:
        super().__init__("reference", PARAMS)
        v = self.v
        self.trajectory = self.build_trajectory(v)
        self.pub = self.create_publisher(AttitudeReference, itf.REFERENCE.name,
                                         qos_profile(itf.REFERENCE))
        self.n_published = 0
        self.frame_id = v["frame_id"].encode()
        self.trajectory_name = v["trajectory"].encode()
        self.epoch_ns = v["epoch_ns"]
        self.schedule = LeadSchedule(round(1e9 / v["rate_hz"]),
                                     round(v["lockstep_lead_s"] * 1e9))
        self.n_rejected_clock = 0
        # lockstep, under supervision: the schedule at the last tick (docs/supervision.md)
        self.ckpt: CheckpointWriter | None = None
        self.restored = False
        if v["checkpoint_path"] and v["time_mode"] == "lockstep":
            try:
                ck = read_record(v["checkpoint_path"], ReferenceCheckpoint)
                self.ckpt = CheckpointWriter(v["checkpoint_path"])
            except CheckpointError as exc:
                raise NodeConfigError(f"checkpoint_path: {exc}") from None
            if ck is not None:
                self.schedule.next_k, self.schedule.last_tick_ns = ck.next_k, ck.last_tick_ns
                self.restored = True
                self.get_logger().info(f"restored from {v['checkpoint_path']}: references "
                                       f"from sample {ck.next_k} on")
        if v["time_mode"] == "lockstep":
            self.create_subscription(ClockMsg, itf.CLOCK.name, self.on_clock,
                                     qos_profile(itf.CLOCK))
        else:
            self.running = not v["wait_for_start"]
            if self.running and self.epoch_ns == 0:
                self.epoch_ns = self.get_clock().now().nanoseconds
            if not self.running:
                self.create_subscription(Header, itf.START.name, self.on_start,
                                         qos_profile(itf.START))
            self.create_timer(1.0 / v["rate_hz"], self.on_timer)
        apply_sched_priority(v["sched_priority"], self)
        self.get_logger().info(f"reference ready: trajectory {v['trajectory']!r}, "
                               f"mode {v['time_mode']}")

    def build_trajectory(self, v: dict) -> Trajectory:
        """Declare ``<trajectory>.<param>`` for the chosen trajectory and build it."""
        name = v["trajectory"]
        known = trajectory_parameter_names(name)
        prefix = f"{name}."
        for key in parameter_overrides(self):
            if key.startswith(prefix) and key[len(prefix):] not in known:
                raise NodeConfigError(f"{key}: unknown parameter of trajectory {name!r} "
                                      f"(known: {', '.join(known) or 'none'})")
            other = key.split(".", 1)[0]
            if "." in key and other in TRAJECTORY_NAMES and other != name:
                raise NodeConfigError(f"{key}: given, but trajectory is {name!r}")
        params = {}
        for p in known:
            param = self.declare_parameter(
                prefix + p, descriptor=ParameterDescriptor(
                    dynamic_typing=True, read_only=True,
                    description=f"parameter {p} of the {name} trajectory (units in its name)"))
            if param.value is not None:
                params[p] = list(param.value) if isinstance(param.value, list | tuple) \
                    else param.value
        try:
            return make_trajectory(name, params, max_mrp_norm=v["max_mrp_norm"],
                                   duration_s=v["duration_s"])
        except ValueError as exc:
            raise NodeConfigError(f"{name} trajectory: {exc}") from None

    def on_clock(self, msg: ClockMsg) -> None:
        """Lockstep: publish the references of every sample up to this tick + the lead.

        The plant ticks ``/clock`` only every ``clock_period_s``; publishing ahead puts
        each reference on the graph before the plant publishes its sample, which takes this
        node off the critical path of a lockstep sample (plant -> controller -> plant).
        Each stamp goes out once, so the controller's exact pairing is unchanged; a tick
        off the sample grid is rejected and counted (nothing is published for it).
        """
        if self.ckpt is not None:   # before the tick's references go out
            self.ckpt.write((self.schedule.next_k, self.schedule.last_tick_ns))
        try:
            stamps = self.schedule.due(stamp_to_ns(msg.clock))
        except OffGridTickError as exc:
            self.n_rejected_clock += 1
            if self.log_gate("off_grid_clock"):
                self.get_logger().error(f"{exc} ({self.n_rejected_clock} rejected)")
            return
        for stamp_ns in stamps:
            self.publish_at(stamp_ns)

    def on_start(self, msg: Header) -> None:
        if not self.running:
            self.epoch_ns = stamp_to_ns(msg.stamp) or self.get_clock().now().nanoseconds
            self.running = True

    def on_timer(self) -> None:
        if self.running:
            self.publish_at(self.get_clock().now().nanoseconds)

    def publish_at(self, stamp_ns: int) -> None:
        """The reference at ``stamp_ns``, as CDR bytes (``attitude_common.cdr``: no rosidl
        object to build and convert for each of them)."""
        r = self.trajectory.sample((stamp_ns - self.epoch_ns) * 1e-9)
        self.pub.publish(cdr.encode_reference(
            stamp_ns, self.frame_id, tuple(r.q_d), tuple(r.q_d_dot), tuple(r.q_d_ddot),
            tuple(r.q_d_dddot), self.trajectory_name))
        self.n_published += 1


def _spin(node: ReferenceNode) -> None:
    """Lockstep has subscriptions only: the lean spinner; realtime needs rclpy's timers."""
    if node.v["time_mode"] == "lockstep":
        if node.restored and node.v["await_run_writers"]:
            wait_until_listed(node, node.pub, 60.0)
        LeanSpinner(node).spin()
    else:
        rclpy.spin(node)


def main(args: list[str] | None = None) -> int:
    return run_node(ReferenceNode, "reference_node", args, spin=_spin, ros_name="reference",
                    specs=PARAMS, summary=__doc__ or "")


if __name__ == "__main__":
    raise SystemExit(main())
