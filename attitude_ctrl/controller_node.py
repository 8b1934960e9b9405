"""controller_node: the velocity-free adaptive controller on the ROS graph.

Subscribes to exactly two topics, the attitude samples (``AttitudeMRP``) and the reference
(``AttitudeReference``); publishes ``TorqueCommand`` and ``ControllerState`` once per attitude
sample. It never sees an angular velocity. All algorithm lives in the law (the paper's by
default, ``attitude_ctrl.paper_law``; any other with ``law``: ``docs/controllers.md``) and
the one host around every law (``attitude_ctrl.laws.HostedController``); this node converts
messages, pairs each sample with the reference at its stamp (``ReferenceBuffer``) and
publishes. Either MRP set
may arrive (a sensor's short set or the continuous one): the core's input stage chooses, and
the node only logs a line when that choice changes.

Time modes: ``lockstep`` pairs a sample with the reference stamped exactly at the sample's
stamp (deterministic); ``realtime`` brings the newest reference to the sample's stamp with
its derivatives.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException

from attitude_common import cdr
from attitude_common import interfaces as itf
from attitude_common.checkpoint import CheckpointError, CheckpointWriter, read_record
from attitude_common.params import NodeConfigError, apply_sched_priority
from attitude_common.ros_util import (
    EXIT_START_TIMEOUT,
    LeanSpinner,
    StackNode,
    declare_parameters,
    qos_profile,
    run_node,
    wait_until_listed,
)
from attitude_ctrl.controller import (
    STATUS_BAD_MEAS,
    STATUS_INITIALIZED,
    STATUS_OUT_OF_RANGE,
    STATUS_RESTARTED,
    STATUS_SOURCE_STALE,
    STATUS_STALE,
    ControllerTelemetry,
)
from attitude_ctrl.laws import HostedController
from attitude_ctrl.node_checkpoint import NodeCheckpoint
from attitude_ctrl.node_params import CONTROLLER_PARAMS, LAW_PARAM, controller_specs, make_core
from attitude_ctrl.reference import ReferenceSample
from attitude_ctrl.reference_buffer import ReferenceBuffer
from msg_defs.msg import AttitudeMRP, AttitudeReference, ControllerState, TorqueCommand

PARAMS = CONTROLLER_PARAMS  # declared by this node (specs: attitude_ctrl.node_params)

ZERO3 = (0.0, 0.0, 0.0)

STATUS_CODES = {
    "ok": ControllerState.STATUS_OK,
    STATUS_INITIALIZED: ControllerState.STATUS_INITIALIZED,
    STATUS_RESTARTED: ControllerState.STATUS_RESTARTED,
}

#: status_text of a sample the core refused (other refusals carry the core's status name)
HOLD_TEXT = {
    STATUS_BAD_MEAS: "attitude rejected: non-finite q",
    STATUS_STALE: "attitude rejected: stamp does not advance",
    STATUS_SOURCE_STALE: "attitude marked stale by its source",
}


def reference_from_cdr(ref: cdr.ReferenceSampleCdr) -> ReferenceSample:
    return ReferenceSample(np.array(ref.q_d), np.array(ref.q_d_dot), np.array(ref.q_d_ddot),
                           np.array(ref.q_d_dddot))


class ControllerNode(StackNode):
    """Thin wrapper: messages -> the host's step (``laws.HostedController``) -> messages."""

    def __init__(self) -> None:
        # the law first: its parameters (the paper's, or a hosted law's PARAMS) follow it
        super().__init__("controller", (LAW_PARAM,))
        self.v.update(declare_parameters(self, controller_specs(self.v["law"])[1:]))
        values = self.v
        self.core: HostedController = make_core(values)
        self.lockstep = values["time_mode"] == "lockstep"
        self.refs = ReferenceBuffer("exact" if self.lockstep else "extrapolate",
                                    capacity=values["buffer_size"],
                                    max_age_s=values["reference_max_age_s"])
        self.capacity = values["buffer_size"]
        self.pending: dict[int, cdr.AttitudeSample] = {}  # lockstep: samples awaiting a reference
        self.last: ControllerTelemetry | None = None  # last accepted step's telemetry
        self.input_shadowed = False  # the core's input stage used the shadow MRP set
        self.torque_pub = self.create_publisher(TorqueCommand, itf.TORQUE.name,
                                                qos_profile(itf.TORQUE))
        self.state_pub = self.create_publisher(ControllerState, itf.CONTROLLER_STATE.name,
                                               qos_profile(itf.CONTROLLER_STATE))
        self.status_pub = self.create_publisher(ControllerState, itf.CONTROLLER_STATUS.name,
                                                qos_profile(itf.CONTROLLER_STATUS))
        self.status_period_ns = round(values["status_period_s"] * 1e9)
        self.next_status_ns: int | None = None  # stamp from which the next status is due
        # a restart (a valid checkpoint at checkpoint_path): the state it holds, and in
        # lockstep the plant's history of samples, in which the waited one is (docs/
        # supervision.md)
        self.replayed_until_ns = -1   # samples stamped up to this were answered before [ns]
        self.n_replayed = 0           # ... and skipped on their second delivery
        # the last answer: (seq, stamp [ns], TorqueCommand, ControllerState as CDR); the same
        # sample again (a restarted plant sends its pending sample once more) gets the same
        # answer again, bytes and all
        self.last_answer: tuple[int, int, bytes, bytes] | None = None
        self.restored: NodeCheckpoint | None = None
        self.ckpt: CheckpointWriter | None = None
        # a warm standby (standby_for_pid): idle until that process ends, then it restores
        # and answers (``take_over``)
        self.standby_for = int(values["standby_for_pid"])
        if self.standby_for and (self.lockstep or not values["checkpoint_path"]):
            raise NodeConfigError("standby_for_pid: a standby runs in realtime and takes over "
                                  "from checkpoint_path; set time_mode realtime and "
                                  "checkpoint_path")
        if values["checkpoint_path"] and not self.standby_for:
            self.restored = self.restore(values["checkpoint_path"], values["law"])
            self.ckpt = self.open_checkpoint()
        self.draining = False   # a restored realtime node: skipping its stale backlog
        self.attitude_sub = self.create_subscription(
            AttitudeMRP, itf.ATTITUDE.name, self.on_attitude,
            qos_profile(itf.ATTITUDE, history=self.restored is not None and self.lockstep),
            raw=True)
        self.create_subscription(AttitudeReference, itf.REFERENCE.name, self.on_reference,
                                 qos_profile(itf.REFERENCE), raw=True)
        self.max_age_ns = 0 if self.lockstep else round(values["max_sample_age_s"] * 1e9)
        self.min_torque_subscribers = values["min_torque_subscribers"]
        self.match_timeout_s = values["match_timeout_s"]
        apply_sched_priority(values["sched_priority"], self)
        core = self.core
        law = (f"law {core.law.label()} ({values['law']}), adaptive={core.law.adaptive}"
               + (f", k={1.0 + values['k_s']:g}, discretization={values['discretization']}"
                  if "k_s" in values and "discretization" in values else ""))
        self.get_logger().info(f"controller ready: {law}, mode={values['time_mode']}")
        if (ck := self.restored) is not None:
            self.get_logger().info(
                f"restored from {values['checkpoint_path']}: the state after seq {ck.seq} "
                f"(t = {ck.stamp_ns * 1e-9:.3f} s, {self.core.n_steps} steps); samples up to "
                f"it are skipped, its answer is sent again")

    def skip_backlog(self) -> None:
        """A restored realtime node, once it may answer: the samples that queued while it
        waited (for its outputs' match and its adoption) are gone stale; they are taken and
        skipped (``n_replayed``), and the next fresh one is answered. A restored lockstep
        node instead answers from the plant's history (the waited sample is in it; the
        samples it answered before are skipped by stamp)."""
        if self.lockstep:
            return
        self.draining = True
        spinner = LeanSpinner(self, [self.attitude_sub])
        while spinner.spin_once(0.0):
            pass
        self.draining = False
        self.get_logger().info(f"skipped {self.n_replayed} samples that queued up while "
                               f"restarting; answering from the next one")

    # -- the checkpoint ----------------------------------------------------------------
    def open_checkpoint(self) -> CheckpointWriter:
        try:
            return CheckpointWriter(self.v["checkpoint_path"])
        except CheckpointError as exc:
            raise NodeConfigError(f"checkpoint_path: {exc}") from None

    def take_over(self) -> None:
        """A standby whose primary ended: restore the checkpoint it left (none: start
        afresh), write our own from now on, and answer from the next sample."""
        ck = self.restore(self.v["checkpoint_path"], self.v["law"])
        self.restored = ck
        # what it took over from, for the launcher's record (the checkpoint file moves on
        # at our first answer): RUN/state/<node name>.takeover.json, written atomically
        record = Path(self.v["checkpoint_path"]).with_name(f"{self.get_name()}.takeover.json")
        tmp = record.with_suffix(".tmp")
        tmp.write_text(json.dumps({"pid": self.standby_for,
                                   "restored_seq": None if ck is None else ck.seq,
                                   "restored_stamp_ns": None if ck is None else ck.stamp_ns}),
                       encoding="utf-8")
        tmp.replace(record)
        self.ckpt = self.open_checkpoint()
        self.standby_for = 0
        self.get_logger().info(
            "took over: " + (f"the state after seq {ck.seq} (t = {ck.stamp_ns * 1e-9:.3f} s); "
                             f"answering from the next sample" if ck is not None else
                             "no checkpoint: from the initial state"))

    def restore(self, path: str, law: str) -> NodeCheckpoint | None:
        """Go on from the checkpoint at ``path`` when there is a valid one (None: none, a
        first start). NodeConfigError naming ``checkpoint_path`` when it cannot be read or
        belongs to another law."""
        try:
            ck = read_record(path, NodeCheckpoint)
            if ck is None:
                return None
            if ck.law != law:
                raise CheckpointError(f"{path}: a checkpoint of law {ck.law!r}, and this node "
                                      f"flies {law!r}")
            self.core.restore(ck.core)
        except (CheckpointError, TypeError, ValueError) as exc:
            raise NodeConfigError(f"checkpoint_path: {exc}") from None
        self.replayed_until_ns = ck.stamp_ns
        self.next_status_ns = ck.next_status_ns
        self.input_shadowed = ck.input_shadowed
        self.last = self.core.last_accepted()
        self.last_answer = (ck.seq, ck.stamp_ns, ck.torque, ck.state)
        return ck

    # -- inputs ------------------------------------------------------------------------
    # Both subscriptions are raw: samples are decoded by attitude_common.cdr and answers are
    # encoded by it, so no rosidl Python object is built on the lockstep path.
    def refuse(self, kind: str, why: str) -> None:
        """An input that never reaches a step: counted by the core (``kind``, see
        controller.InputCounters.note_rejected_input), one throttled warning, no answer."""
        self.core.note_rejected_input(kind)
        if self.log_gate("refused_input"):
            self.get_logger().warning(why)

    def decoded(self, decode: Any, data: bytes, kind: str, what: str) -> Any:
        """``decode(data)``, or None with the input refused (``kind``) when the bytes are
        malformed (nothing to answer: without a seq and stamp no answer could be paired)."""
        try:
            return decode(data)
        except cdr.CdrError as exc:
            self.refuse(kind, f"rejected malformed {what} ({exc})")
            return None

    def on_reference(self, data: bytes) -> None:
        if (msg := self.decoded(cdr.decode_reference, data, "reference", "reference")) is None:
            return
        stamp_ns = msg.stamp_ns
        if not self.refs.add(stamp_ns, reference_from_cdr(msg)):
            self.refuse("reference", f"rejected non-finite reference at {stamp_ns} ns")
            return
        if self.lockstep and stamp_ns in self.pending:
            self.step(self.pending.pop(stamp_ns))

    def on_attitude(self, data: bytes) -> None:
        if self.standby_for:   # a standby: matched, idle
            return
        if (msg := self.decoded(cdr.decode_attitude, data, "measurement",
                                "attitude sample")) is None:
            return
        stamp_ns = msg.stamp_ns
        last = self.last_answer
        if last is not None and msg.seq == last[0] and stamp_ns == last[1]:
            self.torque_pub.publish(last[2])   # the same sample again: the same answer
            self.state_pub.publish(last[3])
            return
        if stamp_ns <= self.replayed_until_ns or self.draining:   # answered before the
            self.n_replayed += 1                                  # restart, or gone stale
            return
        if self.max_age_ns and (age_ns := self.get_clock().now().nanoseconds - stamp_ns) > \
                self.max_age_ns:
            # answering it would act on a state gone
            self.refuse("stale", f"seq {msg.seq}: dropped, {age_ns * 1e-9:.3f} s old on "
                                 f"arrival (max_sample_age_s)")
            return
        # the core's checks, before a reference is at hand: a bad sample is answered now
        refused = self.core.screen(stamp_ns, np.array(msg.q), msg.stale)
        if refused is not None:
            self.hold(msg, refused)
            return
        if self.lockstep and self.refs.lookup(stamp_ns) is None:
            self.pending[stamp_ns] = msg
            while len(self.pending) > self.capacity:
                self.pending.pop(min(self.pending))
            return
        self.step(msg)

    # -- the step ----------------------------------------------------------------------
    def step(self, msg: cdr.AttitudeSample) -> None:
        stamp_ns = msg.stamp_ns
        ref = self.refs.lookup(stamp_ns)
        if ref is None:
            self.publish(msg, None, ControllerState.STATUS_NO_REFERENCE,
                         "no reference at this stamp")
            return
        _tau, tel = self.core.step(stamp_ns, np.array(msg.q), ref, msg.stale)
        if self.lockstep:
            self.refs.discard_before(stamp_ns)
        if tel.accepted:
            if tel.shadowed != self.input_shadowed:
                self.input_shadowed = tel.shadowed
                self.log_input_set(msg, tel)
            self.publish(msg, tel, STATUS_CODES.get(tel.status, ControllerState.STATUS_OK), "")
        else:
            self.hold(msg, tel)

    def log_input_set(self, msg: cdr.AttitudeSample, tel: ControllerTelemetry) -> None:
        """One line when the core's input stage changes MRP set (the source switched sets;
        the core keeps q continuous, docs/algorithms.md "Either MRP set")."""
        q = msg.q
        norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
        used = "its shadow set -q/|q|^2" if tel.shadowed else "the set as given"
        if self.log_gate("shadow_set"):
            self.get_logger().info(
                f"seq {msg.seq}: attitude |q| = {norm:.4g} taken as {used} (the set nearer the "
                f"last accepted q, or q_d on a (re)start); {tel.n_input_switches} set changes, "
                f"{tel.n_shadowed} samples on the shadow set so far")

    def hold(self, msg: cdr.AttitudeSample, tel: ControllerTelemetry) -> None:
        """Answer a sample the core refused (its state untouched): last command, HELD."""
        if tel.status == STATUS_OUT_OF_RANGE:
            norm = math.hypot(*msg.q)
            why = (f"attitude rejected: |q| = {norm:.3g}"
                   f" is above max_attitude_norm = {self.core.params.max_attitude_norm:g}")
        else:
            why = HOLD_TEXT.get(tel.status, tel.status)
        if self.log_gate("held"):
            self.get_logger().warning(f"seq {msg.seq}: {why}")
        self.publish(msg, None, ControllerState.STATUS_HELD, why)

    def publish(self, msg: cdr.AttitudeSample, tel: ControllerTelemetry | None, status: int,
                text: str) -> None:
        """One TorqueCommand and one ControllerState answering sample ``msg`` (the state
        also on /controller/status every status_period_s of stamp time)."""
        core = self.core
        if tel is not None and tel.accepted:
            self.last = tel
        shown = tel if tel is not None else self.last
        stamp_ns = msg.stamp_ns
        frame = msg.frame_id.encode()
        tau = tuple(shown.tau_B) if shown is not None else ZERO3
        held = tel is None or not tel.accepted
        saturated = bool(shown.saturated) if shown is not None else False
        torque = cdr.encode_torque(stamp_ns, frame, msg.seq, tau, saturated, held)
        self.torque_pub.publish(torque)
        state = cdr.encode_state(
            stamp_ns, frame, msg.seq,
            tuple(shown.e) if shown is not None else ZERO3,
            tuple(shown.e_f) if shown is not None else ZERO3,
            tuple(core.p), tau, tuple(core.theta_hat),
            core.counters,
            status, text.encode())
        self.state_pub.publish(state)
        if self.next_status_ns is None or stamp_ns >= self.next_status_ns or \
                stamp_ns < self.next_status_ns - self.status_period_ns:
            self.status_pub.publish(state)
            self.next_status_ns = stamp_ns + self.status_period_ns
        self.last_answer = (msg.seq, stamp_ns, torque, state)
        if self.ckpt is not None:   # after the answer went out: the state it leaves
            # a plain tuple in NodeCheckpoint's field order (pickling the NamedTuple itself
            # costs twice as much, 5.3 against 2.6 µs); read back by name
            self.ckpt.write((self.v["law"], core.checkpoint(), stamp_ns, msg.seq,
                             self.next_status_ns, self.input_shadowed, torque, state))

    def wait_for_outputs(self) -> None:
        """Before the first answer: ``min_torque_subscribers`` on /torque_cmd, and every
        publisher matched with every subscriber the graph shows on its topic (the plant's
        start gate does the same for its outputs). Exit code 4 after ``match_timeout_s``."""
        if self.min_torque_subscribers <= 0:
            return
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        deadline = steady.now().nanoseconds + round(self.match_timeout_s * 1e9)
        pubs = (self.torque_pub, self.state_pub, self.status_pub)

        def unmatched() -> list[str]:
            out = [f"{p.topic_name} {p.get_subscription_count()}/{n}" for p in pubs
                   if p.get_subscription_count() < (n := self.count_subscribers(p.topic_name))]
            if (n := self.torque_pub.get_subscription_count()) < self.min_torque_subscribers:
                out.append(f"{itf.TORQUE.name} {n}/{self.min_torque_subscribers} (minimum)")
            return out

        while missing := unmatched():
            if steady.now().nanoseconds > deadline:
                self.get_logger().error(f"outputs not matched within match_timeout_s = "
                                        f"{self.match_timeout_s:g} s: {', '.join(missing)}")
                raise SystemExit(EXIT_START_TIMEOUT)
            if not self.context.ok():
                raise ExternalShutdownException()
            time.sleep(0.02)  # answering nothing yet: the samples wait in the reader
        self.get_logger().info("outputs matched: " + ", ".join(
            f"{p.topic_name} {p.get_subscription_count()}" for p in pubs))

    def wait_for_adoption(self) -> None:
        """A restored node (or a standby), before its first answer, with
        ``await_run_writers``: until the launcher's list of the run's writers names its new
        torque writer (``ros_util.wait_until_listed``); exit code 4 after
        ``match_timeout_s``."""
        if self.v["await_run_writers"]:
            wait_until_listed(self, self.torque_pub, self.match_timeout_s)

    def mark_ready(self) -> None:
        """A restored node about to answer: its checkpoint once more, as a new generation
        (the same state), which tells the launcher's hang rule that this instance is up:
        from now on, no answer for hang_s while a sample waits is a hang."""
        if self.ckpt is not None and self.restored is not None:
            self.ckpt.write(tuple(self.restored))

    def send_restored_answer(self) -> None:
        """The restored answer once more: the plant may wait on it (a kill between the
        answer and its delivery); a plant that had it takes the copy as a repeat, and the
        recorder writes it once (docs/supervision.md)."""
        if self.last_answer is not None:   # (the restored one: nothing answered since)
            self.torque_pub.publish(self.last_answer[2])
            self.state_pub.publish(self.last_answer[3])


def _standby(node: ControllerNode) -> None:
    """A standby's life: matched and listed as the run's, it watches its primary's process
    (a pidfd: woken the moment it ends) while it spins, taking its references and dropping
    its samples, then takes over."""
    import os
    import select

    node.wait_for_adoption()
    try:
        fd = os.pidfd_open(node.standby_for)
    except ProcessLookupError:
        fd = -1   # it ended before we could watch it
    poller = select.poll()
    if fd >= 0:
        poller.register(fd, select.POLLIN)
    node.get_logger().info(f"standby for pid {node.standby_for}: ready")
    spinner = LeanSpinner(node)
    try:
        while fd >= 0 and not poller.poll(0):
            spinner.spin_once(0.005)
    finally:
        if fd >= 0:
            os.close(fd)
    node.take_over()


def _spin(node: ControllerNode) -> None:
    node.wait_for_outputs()
    if node.standby_for:
        _standby(node)
    elif node.restored is not None:
        node.wait_for_adoption()
        node.send_restored_answer()
        node.skip_backlog()
    node.mark_ready()
    LeanSpinner(node).spin()


def main(args: list[str] | None = None) -> int:
    return run_node(ControllerNode, "controller_node", args, spin=_spin, ros_name="controller",
                    specs=PARAMS, summary=__doc__ or "")


if __name__ == "__main__":
    raise SystemExit(main())
