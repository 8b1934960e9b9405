"""An external controller node: the stack's controller contract in plain rclpy.

A node the stack does not host (written as one would write it in C++ or Rust: nothing of
this project is imported but the message definitions, ``msg_defs``). It flies a
velocity-free PD law on filtered differences of the attitude error,

    e = q_d − q,   ė_f ← ė_f + (h ω_c / (1 + h ω_c)) ((e_k − e_{k−1}) / h − ė_f),
    τ_B = T(q)ᵀ (Kp e + Kd ė_f),   T(q) = ¼ ((1 − qᵀq) I + 2 [q×] + 2 q qᵀ),

and follows every rule of ``docs/controllers.md``, "A controller node in any language":

- its ROS node name is ``controller``; it takes ``/attitude`` and ``/reference`` and gives
  ``/torque_cmd``, ``/controller/state`` (every sample) and ``/controller/status`` (every
  0.5 s of stamp time), with the QoS of the contract;
- each answer carries the seq and the stamp of the sample it answers;
- lockstep (``--mode lockstep``, on sim time): a sample is stepped with the reference of
  that very stamp, held until it comes; realtime: with the newest reference, brought to the
  sample's stamp by its first derivative;
- the start gate: no answer before ``/torque_cmd`` has ``--min-torque-subscribers`` matched
  readers (the plant and the recorder);
- θ̂ (it does not adapt) is NaN in ``/controller/state``;
- it exits 0 when ``/stack/session`` says the run ended.

Run beside ``attitude-stack run paper --remote controller`` on the run's domain
(``ROS_DOMAIN_ID`` from the printed command or the run folder's ``discovery.yaml``):

    python examples/external_controller/filtered_pd_node.py --mode lockstep
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from msg_defs.msg import AttitudeMRP, AttitudeReference, ControllerState, TorqueCommand

DEPTH = 2000                     # the stack's history depth on its per-sample topics


def qos(transient_local: bool = False) -> QoSProfile:
    """The contract's QoS: reliable, keep-last 2000; /reference also transient-local."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if transient_local
                                  else DurabilityPolicy.VOLATILE))


def ns(stamp: object) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec  # type: ignore[attr-defined]  # a builtin_interfaces Time


def vec(v: object) -> tuple[float, float, float]:
    return (v.x, v.y, v.z)  # type: ignore[attr-defined]  # a geometry_msgs Vector3


class FilteredPD:
    """The law alone: e, the filtered difference ė_f and τ_B; ``reset`` clears it."""

    def __init__(self, kp: float, kd: float, cutoff_rad_s: float) -> None:
        self.kp, self.kd, self.wc = kp, kd, cutoff_rad_s
        self.reset()

    def reset(self) -> None:
        self.last: tuple[int, tuple[float, float, float]] | None = None
        self.ef_dot = (0.0, 0.0, 0.0)

    def step(self, stamp_ns: int, q: tuple[float, ...], q_d: tuple[float, ...]
             ) -> tuple[tuple[float, ...], tuple[float, ...]]:
        e = tuple(q_d[i] - q[i] for i in range(3))
        if self.last is not None and stamp_ns > self.last[0]:
            h = (stamp_ns - self.last[0]) * 1e-9
            g = h * self.wc / (1.0 + h * self.wc)
            self.ef_dot = tuple(self.ef_dot[i] + g * ((e[i] - self.last[1][i]) / h
                                                      - self.ef_dot[i]) for i in range(3))
        self.last = (stamp_ns, e)  # type: ignore[assignment]  # e: a 3-tuple built by a generator
        u = tuple(self.kp * e[i] + self.kd * self.ef_dot[i] for i in range(3))
        qq = q[0] ** 2 + q[1] ** 2 + q[2] ** 2
        # T(q)ᵀ u = ¼ ((1 − qᵀq) u − 2 q × u + 2 q (qᵀu))
        qu = q[0] * u[0] + q[1] * u[1] + q[2] * u[2]
        cross = (q[1] * u[2] - q[2] * u[1], q[2] * u[0] - q[0] * u[2],
                 q[0] * u[1] - q[1] * u[0])
        tau = tuple(0.25 * ((1.0 - qq) * u[i] - 2.0 * cross[i] + 2.0 * q[i] * qu)
                    for i in range(3))
        return tau, e


class ExternalController(Node):
    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__("controller", parameter_overrides=[
            Parameter("use_sim_time", value=args.mode == "lockstep")])
        self.lockstep = args.mode == "lockstep"
        self.law = FilteredPD(args.kp, args.kd, args.cutoff_rad_s)
        self.min_readers = args.min_torque_subscribers
        self.refs: dict[int, AttitudeReference] = {}
        self.newest_ref: AttitudeReference | None = None
        self.pending: list[AttitudeMRP] = []
        self.last_status_ns: int | None = None
        self.n_steps = 0
        self.ended = False
        self.torque_pub = self.create_publisher(TorqueCommand, "/torque_cmd", qos())
        self.state_pub = self.create_publisher(ControllerState, "/controller/state", qos())
        self.status_pub = self.create_publisher(ControllerState, "/controller/status", qos())
        self.create_subscription(AttitudeMRP, "/attitude", self.on_attitude, qos())
        self.create_subscription(AttitudeReference, "/reference", self.on_reference,
                                 qos(transient_local=True))
        self.create_subscription(String, "/stack/session", self.on_session, QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        # a wall-clock retry of the gate: a sample held by it is answered even if nothing
        # else arrives (a lockstep plant sends nothing more until it is answered)
        from rclpy.clock import Clock, ClockType

        self.create_timer(0.01, self.drain, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"external controller ready ({args.mode})")

    def on_session(self, msg: String) -> None:
        try:
            state = json.loads(msg.data).get("state")
        except ValueError:
            return
        if state == "ended":
            self.ended = True

    def on_reference(self, msg: AttitudeReference) -> None:
        if self.lockstep:
            self.refs[ns(msg.header.stamp)] = msg
        elif self.newest_ref is None or ns(msg.header.stamp) > ns(self.newest_ref.header.stamp):
            self.newest_ref = msg
        self.drain()

    def on_attitude(self, msg: AttitudeMRP) -> None:
        self.pending.append(msg)
        self.drain()

    def drain(self) -> None:
        """Step every waiting sample that has its reference, in order; none before the
        torque topic's readers are matched (the start gate)."""
        if self.torque_pub.get_subscription_count() < self.min_readers:
            return
        while self.pending:
            sample = self.pending[0]
            stamp = ns(sample.header.stamp)
            if self.lockstep:
                ref = self.refs.pop(stamp, None)
                if ref is None:
                    return      # the reference of this stamp is not here yet
                q_d = vec(ref.q_d)
            else:
                ref = self.newest_ref
                if ref is None:
                    return
                dt = (stamp - ns(ref.header.stamp)) * 1e-9
                q_d = tuple(a + b * dt for a, b in zip(vec(ref.q_d), vec(ref.q_d_dot),
                                                       strict=True))
            self.pending.pop(0)
            self.answer(sample, stamp, q_d)

    def answer(self, sample: AttitudeMRP, stamp: int, q_d: tuple[float, ...]) -> None:
        tau, e = self.law.step(stamp, vec(sample.q), q_d)
        if not all(math.isfinite(x) for x in tau):
            tau = (0.0, 0.0, 0.0)
        self.n_steps += 1
        cmd = TorqueCommand(seq=sample.seq)
        cmd.header.stamp = sample.header.stamp
        cmd.torque.x, cmd.torque.y, cmd.torque.z = tau
        self.torque_pub.publish(cmd)
        st = ControllerState(seq=sample.seq, n_steps=self.n_steps,
                             status=ControllerState.STATUS_OK, theta_hat=[math.nan] * 6)
        st.header.stamp = sample.header.stamp
        st.e.x, st.e.y, st.e.z = e
        st.e_f.x, st.e_f.y, st.e_f.z = self.law.ef_dot
        st.torque.x, st.torque.y, st.torque.z = tau
        self.state_pub.publish(st)
        if self.last_status_ns is None or stamp - self.last_status_ns >= 500_000_000:
            self.last_status_ns = stamp
            self.status_pub.publish(st)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="the run's mode (default lockstep: on sim time, exact pairing)")
    p.add_argument("--kp", type=float, default=200.0, help="proportional gain [N m] "
                   "(default 200)")
    p.add_argument("--kd", type=float, default=220.0, help="derivative gain [N m s] "
                   "(default 220)")
    p.add_argument("--cutoff-rad-s", type=float, default=20.0,
                   help="cutoff of the difference filter [rad/s] (default 20)")
    p.add_argument("--min-torque-subscribers", type=int, default=2,
                   help="matched /torque_cmd readers before the first answer (default 2: "
                   "the plant and the recorder)")
    args, ros_args = p.parse_known_args(sys.argv[1:] if argv is None else argv)
    rclpy.init(args=[sys.argv[0], *ros_args])   # --ros-args ... (a remap, a log level) too
    node = ExternalController(args)
    try:
        while rclpy.ok() and not node.ended:
            rclpy.spin_once(node, timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    finally:
        node.get_logger().info(f"external controller done: {node.n_steps} samples answered")
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
