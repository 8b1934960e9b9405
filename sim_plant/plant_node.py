"""plant_node: the simulated spacecraft on the ROS graph.

Publishes **only** ``AttitudeMRP`` as its output interface (``PlantTruth`` goes on its own
topic for logs and evaluation, and can be turned off) and consumes ``TorqueCommand``. All
dynamics live in ``sim_plant.plant.RigidBodyPlant``.

Time modes:

- ``lockstep`` (default): the plant owns sim time. At each sample k it publishes the
  attitude and the truth at t_k (and ``/clock`` at the first and last samples and every
  ``clock_period_s`` of sim time between), waits for the ``TorqueCommand`` that answers sample k
  (same seq and stamp), then integrates [t_k, t_k+1] with that torque held (or, with
  ``transport_delay_samples`` = N, the torque that answered sample k-N). If no answer comes
  within ``lockstep_timeout_s`` of wall time the node exits with code 3 and says why.
- ``realtime``: a wall-clock timer at ``rate_hz``; each tick integrates up to now and
  publishes the attitude. A torque acts from its arrival on (the integration is split at the
  arrival, never back-dated) until the next one, and for at most ``torque_timeout_s``: zero
  torque after that (each such sample counted, warned).

The loop rules (hold, delay, arrival, timeout, period bookkeeping) are
``sim_plant.loop.LoopExecutive``'s; this node moves bytes and calls it.
"""

from __future__ import annotations

import collections
import math

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Header

from attitude_common import cdr
from attitude_common import interfaces as itf
from attitude_common.answers import AnswerLedger, TorqueIntake
from attitude_common.checkpoint import CheckpointError, CheckpointWriter, read_record
from attitude_common.cli import Exit
from attitude_common.lockstep import AnswerWait, ClockTicks
from attitude_common.params import NodeConfigError, apply_sched_priority
from attitude_common.ros_util import (
    LeanSpinner,
    StackNode,
    answer_wait_turn,
    qos_profile,
    run_node,
    stamp_to_ns,
    wait_for_start,
    wait_until_listed,
)
from msg_defs.msg import AttitudeMRP, PlantTruth, RecorderStatus, TorqueCommand
from sim_plant.loop import LoopExecutive, LoopParams
from sim_plant.node_checkpoint import PlantCheckpoint
from sim_plant.node_params import PLANT_PARAMS, plant_params
from sim_plant.plant import RigidBodyPlant

EXIT_RECORDER_TIMEOUT = Exit.RECORDER_TIMEOUT

PARAMS = PLANT_PARAMS  # declared by this node (specs: sim_plant.node_params)


class PlantNode(StackNode):
    """Thin wrapper: RigidBodyPlant <-> AttitudeMRP / TorqueCommand / PlantTruth / clock."""

    def __init__(self) -> None:
        super().__init__("plant", PARAMS)
        v = self.v
        self.plant = RigidBodyPlant(plant_params(v))
        self.period_ns = round(1e9 / v["rate_hz"])
        self.lockstep = v["time_mode"] == "lockstep"
        if self.lockstep and self.get_parameter("use_sim_time").value:
            raise NodeConfigError("use_sim_time: the lockstep plant owns /clock; run it with "
                                  "use_sim_time false")
        self.duration_ns = round(v["duration_s"] * 1e9)
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        # the loop rules; realtime times are on the steady clock (intervals and torque ages)
        self.loop = LoopExecutive(
            LoopParams(period_ns=self.period_ns,
                       delay_samples=v["transport_delay_samples"] if self.lockstep else 0,
                       torque_timeout_ns=(None if self.lockstep
                                          else round(v["torque_timeout_s"] * 1e9)),
                       duration_ns=self.duration_ns),
            self.plant.step, start_ns=0 if self.lockstep else None)
        # the samples a torque may answer (seq and stamp): the one waited on in lockstep,
        # the newest that torque_timeout_s still covers in realtime (attitude_common.answers)
        self.ledger = AnswerLedger(1 if self.lockstep else max(
            2, math.ceil(v["torque_timeout_s"] * v["rate_hz"]) + 1))
        self.intake = TorqueIntake(self.ledger)
        self.n_mismatched = 0
        self.n_clock_retries = 0
        self.answers: dict[int, cdr.TorqueSample] = {}
        self.started = v["start_mode"] == "subscribers"
        self.attitude_pub = self.create_publisher(AttitudeMRP, itf.ATTITUDE.name,
                                                  qos_profile(itf.ATTITUDE, history=True))
        self.truth_pub = (self.create_publisher(PlantTruth, itf.PLANT_TRUTH.name,
                                                qos_profile(itf.PLANT_TRUTH))
                          if v["publish_truth"] else None)
        self.clock_pub = (self.create_publisher(ClockMsg, itf.CLOCK.name, qos_profile(itf.CLOCK))
                          if self.lockstep else None)
        self.torque_sub = self.create_subscription(TorqueCommand, itf.TORQUE.name,
                                                   self.on_torque, qos_profile(itf.TORQUE),
                                                   raw=True)
        self.frame_id = v["frame_id"].encode()
        # flow control (lockstep): samples not yet on the recorder's disk, oldest first, as
        # (stamp [ns], steady publish time [ns]); the recorder's durable watermark [ns]
        self.flow = self.lockstep and v["record_flow_control"]
        self.undurable: collections.deque[tuple[int, int]] = collections.deque()
        self.durable_ns = -1
        self.n_holds = 0
        self.hold_ns = 0
        self.recorder_sub = (self.create_subscription(
            RecorderStatus, itf.RECORDER_STATUS.name, self.on_recorder_status,
            qos_profile(itf.RECORDER_STATUS)) if self.flow else None)
        if not self.started:
            self.create_subscription(Header, itf.START.name, self.on_start,
                                     qos_profile(itf.START))
        self.executor_ = SingleThreadedExecutor(context=self.context)
        self.executor_.add_node(self)
        # a restart (a valid checkpoint at checkpoint_path): the state at the sample it
        # was about to publish (lockstep) or had published (realtime); docs/supervision.md
        self.restored: PlantCheckpoint | None = None
        self.ckpt: CheckpointWriter | None = None
        if v["checkpoint_path"]:
            self.restored = self.restore(v["checkpoint_path"])
            try:
                self.ckpt = CheckpointWriter(v["checkpoint_path"])
            except CheckpointError as exc:
                raise NodeConfigError(f"checkpoint_path: {exc}") from None
        apply_sched_priority(v["sched_priority"], self)
        self.get_logger().info(
            f"plant ready: {v['time_mode']} at {v['rate_hz']:g} Hz, "
            f"duration {v['duration_s']:g} s, delay {v['transport_delay_samples']} samples")

    # -- the checkpoint ----------------------------------------------------------------
    def restore(self, path: str) -> PlantCheckpoint | None:
        """Go on from the checkpoint at ``path`` when there is a valid one (None: none, a
        first start). NodeConfigError naming ``checkpoint_path`` otherwise."""
        try:
            ck = read_record(path, PlantCheckpoint)
            if ck is None:
                return None
            self.plant.restore(ck.plant)
            self.loop.restore(ck.loop)
            self.ledger.restore(ck.ledger)
        except (CheckpointError, TypeError, ValueError) as exc:
            raise NodeConfigError(f"checkpoint_path: {exc}") from None
        self.intake.n_refused = ck.n_refused
        self.n_mismatched, self.n_clock_retries = ck.n_mismatched, ck.n_clock_retries
        self.get_logger().info(
            f"restored from {path}: sample {self.loop.k} at t = "
            f"{self.plant.stamp_ns * 1e-9:.3f} s; it goes out again")
        return ck

    def write_checkpoint(self, next_tick_ns: int) -> None:
        """The whole state now (``PlantCheckpoint``'s fields, a plain tuple)."""
        if self.ckpt is not None:
            self.ckpt.write((self.plant.checkpoint(), self.loop.checkpoint(),
                             self.ledger.checkpoint(), self.intake.n_refused,
                             self.n_mismatched, self.n_clock_retries, next_tick_ns))

    # -- inputs ------------------------------------------------------------------------
    def on_start(self, _msg: Header) -> None:
        self.started = True

    def on_torque(self, data: bytes) -> None:
        """A raw ``TorqueCommand`` through the plant side's intake (``answers.TorqueIntake``:
        decoded by ``attitude_common.cdr``, no rosidl objects on the lockstep path;
        malformed, non-finite and unmatched ones rejected and counted)."""
        if (cmd := self.take_torque(self.intake, data, "rejected")) is None:
            return
        if self.lockstep:
            self.answers[cmd.seq] = cmd
            return
        self.loop.command(self.steady.now().nanoseconds, cmd.torque)  # acts from now on

    @property
    def n_rejected_torque(self) -> int:
        """Torques rejected as malformed or non-finite."""
        return self.intake.n_refused

    @property
    def n_rejected_unmatched(self) -> int:
        """Torques rejected because they answer no sample this plant published."""
        return self.ledger.n_unmatched

    def on_recorder_status(self, msg: RecorderStatus) -> None:
        self.durable_ns = max(self.durable_ns, stamp_to_ns(msg.durable_stamp))

    def hold_for_recorder(self, spinner: LeanSpinner) -> None:
        """Flow control: return once no sample published more than ``recorder_hold_s`` ago
        is missing from the recorder's disk. Holding changes only when the next sample goes
        out, never what it holds, so the run stays deterministic; it lets a recorder that
        fell behind under load catch up before its backlog outgrows the crash promise."""
        hold_ns = round(self.v["recorder_hold_s"] * 1e9)
        pending = self.undurable
        since = None
        while True:
            while pending and pending[0][0] <= self.durable_ns:
                pending.popleft()
            now = self.steady.now().nanoseconds
            if not pending or now - pending[0][1] <= hold_ns:
                break
            if since is None:
                since = now
                self.n_holds += 1
            elif now - since > round(self.v["lockstep_timeout_s"] * 1e9):
                self.get_logger().error(
                    f"record_flow_control: the recorder's durable data stayed at t = "
                    f"{self.durable_ns * 1e-9:.3f} s for lockstep_timeout_s = "
                    f"{self.v['lockstep_timeout_s']:g} s (sample t = {pending[0][0] * 1e-9:.3f}"
                    f" s waits); is the recorder running and publishing "
                    f"{itf.RECORDER_STATUS.name}?")
                raise SystemExit(EXIT_RECORDER_TIMEOUT)
            spinner.spin_once(0.01)
        if since is not None:
            self.hold_ns += now - since

    @property
    def seq(self) -> int:
        """Samples taken: the seq of the current sample."""
        return self.loop.k

    @property
    def n_stale_torque(self) -> int:
        """Realtime samples taken with no torque in force (timed out, or none yet)."""
        return self.loop.n_expired + self.loop.n_uncommanded

    # -- outputs -----------------------------------------------------------------------
    def publish_sample(self, stamp_ns: int, tick: bool = False) -> None:
        """Attitude first: each DDS publish costs ~0.1 ms here, and only the attitude is on
        the lockstep critical path (the reference for this stamp went out ahead); truth and
        (with ``tick``) the clock go out while the controller computes. Messages go out as
        CDR bytes from ``attitude_common.cdr`` (a rosidl object costs 5-30 us to build and
        convert, per message)."""
        p = self.plant
        seq = self.loop.k
        self.ledger.published(seq, stamp_ns)  # before it goes out: it may be answered now
        self.attitude_pub.publish(cdr.encode_attitude(stamp_ns, self.frame_id,
                                                      tuple(p.measurement()), seq))
        if tick and self.clock_pub is not None:
            self.clock_pub.publish(cdr.encode_clock(stamp_ns))
        if self.truth_pub is not None:
            self.truth_pub.publish(cdr.encode_truth(
                stamp_ns, self.frame_id, seq, tuple(p.sigma_BN), tuple(p.omega_BN_B),
                tuple(p.tau_applied_B), tuple(p.tau_disturbance_B), self.n_rejected_torque,
                self.n_rejected_unmatched))

    def close(self) -> None:
        """Shut the executor down while its guard conditions are still valid: left to the
        garbage collector after rclpy's shutdown, it prints an ignored InvalidHandle."""
        self.executor_.shutdown(timeout_sec=0)

    # -- running -----------------------------------------------------------------------
    def wait_for_start(self) -> None:
        wait_for_start(self, lambda: self.started, self.attitude_pub, self.torque_sub,
                       self.v["min_attitude_subscribers"], self.v["start_timeout_s"],
                       lambda: self.executor_.spin_once(timeout_sec=0.05),
                       other_pubs=(self.truth_pub,))

    def spin(self) -> None:
        self.wait_for_start()
        if self.restored is not None and self.v["await_run_writers"]:
            wait_until_listed(self, self.attitude_pub, self.v["start_timeout_s"])
        self.get_logger().info("plant started")
        (self.run_lockstep if self.lockstep else self.run_realtime)()
        self.flush_outputs()

    def flush_outputs(self, timeout_s: float = 2.0) -> None:
        """Before exiting, wait until every subscriber acknowledged the last samples: a
        process that exits right after a reliable publish can take them with it."""
        for pub in (self.attitude_pub, self.truth_pub, self.clock_pub):
            if pub is not None and not pub.wait_for_all_acked(Duration(seconds=timeout_s)):
                self.get_logger().warning(f"{pub.topic_name}: not every subscriber "
                                          f"acknowledged the last sample within {timeout_s} s")

    def run_lockstep(self) -> None:
        loop = self.loop
        timeout_ns = round(self.v["lockstep_timeout_s"] * 1e9)
        spinner = LeanSpinner(self, [self.torque_sub] + (
            [self.recorder_sub] if self.recorder_sub is not None else []))
        wall0 = next_progress = self.steady.now().nanoseconds
        ticks = ClockTicks(max(round(self.v["clock_period_s"] * 1e9), 1))
        if self.restored is not None:
            ticks.next_tick_ns = self.restored.next_tick_ns
        hint = (f"is the controller running, and is the reference node's lockstep_lead_s >= "
                f"clock_period_s = {self.v['clock_period_s']:g} s?")
        while True:
            seq, stamp_ns, last = loop.k, loop.t_known_ns, loop.done  # sampled: k * period
            if self.flow:
                self.hold_for_recorder(spinner)
            # just before the sample goes out (after a hold for the recorder: the launcher's
            # hang rule reads a checkpointed sample as one the controller has)
            self.write_checkpoint(ticks.next_tick_ns)
            tick = ticks.due(stamp_ns, last)
            self.publish_sample(stamp_ns, tick)
            if self.flow:
                self.undurable.append((stamp_ns, self.steady.now().nanoseconds))
            if last:
                break
            wait = AnswerWait(seq, stamp_ns, self.steady.now().nanoseconds, timeout_ns)
            while (answer := wait.take(self.answers)) is None:
                # the reference answers a repeated tick by repeating that reference
                if answer_wait_turn(self, wait, self.steady.now().nanoseconds, self.clock_pub,
                                    self.v["lockstep_timeout_s"], hint):
                    self.n_clock_retries += 1
                spinner.spin_once(0.05)
            self.n_mismatched += wait.mismatched
            loop.sample(answer.torque)  # finite: checked on arrival; [t_k, t_k+1], seq += 1
            now = self.steady.now().nanoseconds
            if now >= next_progress:
                next_progress = now + round(self.v["progress_period_s"] * 1e9)
                self.get_logger().info(
                    f"sim {stamp_ns * 1e-9:.2f} s, wall {(now - wall0) * 1e-9:.1f} s, "
                    f"seq {loop.k}")
        held = (f"; held {self.n_holds} times ({self.hold_ns * 1e-9:.2f} s) for the recorder"
                if self.flow else "")
        self.get_logger().info(f"lockstep run complete: {seq + 1} samples, "
                               f"{self.n_rejected_torque} torques rejected (malformed or "
                               f"non-finite), {self.n_rejected_unmatched} unmatched, "
                               f"{self.ledger.n_repeated} repeated{held}")

    def run_realtime(self) -> None:
        """Ticks at ``rate_hz`` on the steady clock. Each tick integrates up to now on the
        steady clock (the ROS system clock can be set or slewed while running; an interval
        must not be), each torque from its arrival on (``LoopExecutive.command`` in
        ``on_torque``), and stamps the sample with ROS time.

        The wait between ticks is ``LeanSpinner``'s (the torque subscription and the
        parameter services), not rclpy's executor: the executor costs about 0.34 ms of CPU
        per message (measured: a 200 Hz stray publisher added 1.1 s of plant CPU in a 15 s
        run, 3,193 messages, and stale-torque periods under load), the spinner drains every
        queued message per wake-up. A tick that comes late is taken at once; ticks missed
        meanwhile are skipped, as an rclpy timer does."""
        clock = self.get_clock()
        loop = self.loop
        if self.restored is None:
            loop.reset(self.steady.now().nanoseconds)
        # restored: the next tick integrates from the checkpoint's time to now, with the
        # torque then in force for at most torque_timeout_s, zero after (the loop's rules)

        def tick() -> None:
            k = loop.k
            in_force = loop.advance(self.steady.now().nanoseconds)
            if loop.k == k:
                return  # no time has passed
            if not in_force:
                what = ("no torque yet" if loop.rx_ns is None else
                        f"torque older than torque_timeout_s = "
                        f"{self.v['torque_timeout_s']:g} s")
                if self.log_gate("stale_torque"):
                    self.get_logger().warning(f"{what}: applying zero ({self.n_stale_torque} "
                                              f"so far)")
            self.publish_sample(clock.now().nanoseconds, tick=True)
            self.write_checkpoint(0)

        if self.restored is None:
            self.publish_sample(clock.now().nanoseconds, tick=True)
            self.write_checkpoint(0)
        spinner = LeanSpinner(self, [self.torque_sub])
        period = self.period_ns
        next_tick = self.steady.now().nanoseconds + period
        while rclpy.ok(context=self.context) and not loop.done:
            now = self.steady.now().nanoseconds
            if now >= next_tick:
                tick()
                next_tick += period * max(1, -(-(now - next_tick + 1) // period))
            spinner.spin_once(max(0, next_tick - self.steady.now().nanoseconds) * 1e-9)
        self.get_logger().info(f"realtime run complete: {self.seq + 1} samples, "
                               f"{self.n_stale_torque} stale-torque periods "
                               f"({loop.n_uncommanded} before the first torque), "
                               f"{self.n_rejected_torque} torques rejected (malformed or "
                               f"non-finite), {self.n_rejected_unmatched} unmatched, "
                               f"{self.ledger.n_late} late")


def main(args: list[str] | None = None) -> int:
    return run_node(PlantNode, "plant_node", args, spin=lambda node: node.spin(),
                    ros_name="plant", specs=PARAMS, summary=__doc__ or "")


if __name__ == "__main__":
    raise SystemExit(main())

