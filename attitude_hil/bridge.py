"""hil_bridge: a hardware device in the plant's place on the ROS graph.

Same topics, types and QoS as ``plant_node`` (publishes ``AttitudeMRP`` on /attitude, and
in lockstep ``/clock``; consumes ``TorqueCommand`` on /torque_cmd), plus ``LinkHealth`` on
/hil/link_health. Each authenticated ATTITUDE frame from the device
(``attitude_hil.protocol``) becomes one AttitudeMRP; every TorqueCommand answering a
device sample becomes one TORQUE frame. Frames that fail a check (length, CRC, HMAC tag,
direction, sequence window) are counted and never acted on. Messages go out and come in as
CDR bytes (``attitude_common.cdr``) and the torque subscription is waited on with
``LeanSpinner``, as on the plant's lockstep path: no rosidl objects, no stock executor
after the start.

Time modes (``time_mode``, the device announces its own in a HELLO frame and the two must
agree; a device that sends no HELLO is a realtime device):

- ``realtime``: the device samples on its own clock. A reader thread takes frames from the
  link and publishes them; the main thread takes torques and sends frames. Stamp = device
  time_ns + offset, offset = min over the last frames of (ROS time at reception - device
  time_ns), i.e. the device clock aligned to ROS time plus the smallest one-way delay seen;
  stamps are kept strictly increasing. When the device is silent for longer than
  ``stale_timeout_s``, the last attitude is published again marked ``stale`` at
  ``rate_hz`` (the controller holds its states); the next good frame resumes the loop.
  The clock mapping and the stale-link state machine are the pure core
  ``attitude_hil.link_clock`` (``DeviceClock``, ``LinkWatch``); this node holds its lock
  around them (reader thread and main thread share them).
- ``lockstep``: the device steps (HELLO flag STEP): sample k carries time_ns = k * period.
  The bridge owns /clock as the lockstep plant does (every ``clock_period_s`` of sim time,
  and at the first and last samples), publishes sample k with seq k and stamp k * period,
  waits for the torque answering it (same seq and stamp), sends it, and the device
  integrates exactly that period with it. Same numbers as the simulated lockstep plant.
"""

from __future__ import annotations

import collections
import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Header

from attitude_common import cdr
from attitude_common import interfaces as itf
from attitude_common.answers import AnswerLedger, TorqueIntake
from attitude_common.cli import Exit
from attitude_common.lockstep import EXIT_LOCKSTEP_TIMEOUT, AnswerWait, ClockTicks
from attitude_common.params import NodeConfigError, apply_sched_priority
from attitude_common.ros_util import (
    LeanSpinner,
    StackNode,
    answer_wait_turn,
    qos_profile,
    run_node,
    wait_for_start,
)
from attitude_hil.link import Link, LinkError, SerialLink, UdpLink
from attitude_hil.link_clock import DeviceClock
from attitude_hil.node_params import BRIDGE_PARAMS, PARITY
from attitude_hil.protocol import (
    FLAG_HELD,
    FLAG_SATURATED,
    SEQ_MAX,
    Frame,
    KeyFileError,
    MsgType,
    ProtocolError,
    Torque,
    encode,
    load_key,
    pack_torque,
)
from attitude_hil.session import DeviceSession, Resend
from msg_defs.msg import AttitudeMRP, LinkHealth, TorqueCommand

EXIT_DEVICE_MODE = Exit.DEVICE_MODE  # the device's HELLO contradicts time_mode or rate_hz
PARAMS = BRIDGE_PARAMS  # declared by this node (specs: attitude_hil.node_params)


class DeviceModeError(RuntimeError):
    """The device's HELLO contradicts the bridge's configuration."""


class HilBridge(StackNode):
    """Device link <-> AttitudeMRP (+ /clock in lockstep) / TorqueCommand / LinkHealth."""

    def __init__(self) -> None:
        super().__init__("hil_bridge", PARAMS)
        v = self.v
        self.lockstep = v["time_mode"] == "lockstep"
        self.key = self.checked_key()
        self.period_ns = round(1e9 / v["rate_hz"])
        self.duration_ns = round(v["duration_s"] * 1e9)
        self.frame_id = v["frame_id"].encode()
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.lock = threading.Lock()
        # the protocol's state on this side (rclpy-free: attitude_hil.session), under the lock
        self.session = DeviceSession(self.lockstep, self.period_ns,
                                     round(v["stale_timeout_s"] * 1e9), v["time_mode"],
                                     v["rate_hz"])
        self.device_clock = DeviceClock()  # device time_ns -> ROS stamps
        self.n_stale_published = 0
        self.last_q: tuple[float, float, float] | None = None
        self.last_seq = 0
        self.rx_mono: dict[int, int] = {}
        self.latency_ns: collections.deque[int] = collections.deque(maxlen=200_000)
        # realtime, per answered sample [ns]: frame in -> published, published -> torque
        # taken (DDS + controller), torque taken -> frame sent
        self.pub_mono: dict[int, int] = {}
        self.split_ns: collections.deque[tuple[int, int, int]] = collections.deque(
            maxlen=200_000)
        self.tx_seq = 0
        self.n_published = 0  # device samples published since the start
        self.n_late = 0       # realtime: torques sent after a newer device frame had arrived
        # the samples a TorqueCommand may answer (attitude_common.answers): the one waited on
        # in lockstep; in realtime the newest answer_window_s of them (shared by the reader
        # thread, which publishes, and the main thread, which takes torques: under the lock)
        self.ledger = AnswerLedger(1 if self.lockstep else max(
            2, math.ceil(v["answer_window_s"] * v["rate_hz"])))
        self.intake = TorqueIntake(self.ledger, SEQ_MAX, self.lock)
        self.started = v["start_mode"] == "subscribers"
        self.live = False  # the start condition is met (signal and matched subscribers)
        self.running = True
        self.answers: dict[int, cdr.TorqueSample] = {}
        self.attitude_pub = self.create_publisher(AttitudeMRP, itf.ATTITUDE.name,
                                                  qos_profile(itf.ATTITUDE, history=True))
        self.health_pub = self.create_publisher(LinkHealth, itf.LINK_HEALTH.name,
                                                qos_profile(itf.LINK_HEALTH))
        self.clock_pub = (self.create_publisher(ClockMsg, itf.CLOCK.name,
                                                qos_profile(itf.CLOCK))
                          if self.lockstep else None)
        self.torque_sub = self.create_subscription(TorqueCommand, itf.TORQUE.name,
                                                   self.on_torque, qos_profile(itf.TORQUE),
                                                   raw=True)
        if not self.started:
            self.create_subscription(Header, itf.START.name, self.on_start,
                                     qos_profile(itf.START))
        self.link = self.open_link()
        self.reader: threading.Thread | None = None
        if not self.lockstep:
            self.reader = threading.Thread(target=self.read_loop, name="hil_rx", daemon=True)
            self.reader.start()
        self.executor_ = SingleThreadedExecutor(context=self.context)
        self.executor_.add_node(self)
        apply_sched_priority(v["sched_priority"], self)
        self.get_logger().info(f"hil_bridge ready: {v['transport']} link, {v['time_mode']}, "
                               f"device rate {v['rate_hz']:g} Hz"
                               + ("" if self.lockstep else
                                  f", stale after {v['stale_timeout_s']:g} s"))

    def checked_key(self) -> bytes:
        """The rules between parameters, checked at start (NodeConfigError naming the
        parameter), and the pre-shared key read from ``key_file``."""
        v = self.v
        if self.lockstep and self.get_parameter("use_sim_time").value:
            raise NodeConfigError("use_sim_time: the lockstep bridge owns /clock; run it "
                                  "with use_sim_time false")
        if v["serial_stopbits"] not in (1.0, 1.5, 2.0):
            raise NodeConfigError(f"serial_stopbits: {v['serial_stopbits']} is not 1, 1.5 or 2")
        if not v["key_file"]:
            raise NodeConfigError("key_file: required (path of the pre-shared key)")
        try:
            return load_key(v["key_file"])
        except KeyFileError as exc:
            raise NodeConfigError(str(exc)) from None

    def open_link(self) -> Link:
        v = self.v
        try:
            if v["transport"] == "udp":
                return UdpLink(self.key, (v["udp_bind_host"], v["udp_bind_port"]),
                               (v["device_host"], v["device_port"]))
            if not v["serial_device"]:
                raise NodeConfigError("serial_device: required with transport serial")
            deadline = time.monotonic() + v["open_timeout_s"]
            while not Path(v["serial_device"]).exists() and time.monotonic() < deadline:
                time.sleep(0.05)
            return SerialLink(self.key, v["serial_device"], v["serial_baudrate"],
                              v["serial_bytesize"], PARITY[v["serial_parity"]],
                              v["serial_stopbits"])
        except LinkError as exc:
            name = "udp_bind_port" if v["transport"] == "udp" else "serial_device"
            raise NodeConfigError(f"{name}: {exc}") from None

    # -- device -> bridge: the checks are the session's (attitude_hil.session) ------------
    def on_item(self, item: Frame | ProtocolError, rx_mono: int) -> None:
        """One received item through the session's checks; act on what passes."""
        with self.lock:
            got = self.session.receive(item, rx_mono)
        if isinstance(got, ProtocolError):
            if self.log_gate("rejected_frame"):
                self.get_logger().warning(f"rejected frame: {got}")
            return
        if got.hello is not None:
            if got.first:
                mode = "lockstep (STEP)" if got.hello.step else "realtime"
                self.get_logger().info(f"device HELLO: {mode}, period {got.hello.period_ns} ns")
            return
        if self.lockstep:
            self.on_sample_lockstep(got.frame, got.q, rx_mono)
        else:
            self.on_sample_realtime(got.frame, got.q, rx_mono, got.resumed)

    # -- realtime ------------------------------------------------------------------------
    def read_loop(self) -> None:
        """Reader thread (realtime): link -> checks -> /attitude."""
        while self.running:
            try:
                items = self.link.recv(0.05)
            except (LinkError, OSError) as exc:
                if self.running:
                    if self.log_gate("link_receive"):
                        self.get_logger().error(f"link receive failed: {exc}")
                    time.sleep(0.05)
                continue
            for item in items:
                try:
                    self.on_item(item, time.monotonic_ns())
                except Exception as exc:  # rclpy after shutdown (context invalid)
                    if not rclpy.ok(context=self.context):
                        return
                    if self.log_gate("frame_handling"):
                        self.get_logger().error(f"frame handling failed: {exc!r}")

    def on_sample_realtime(self, item: Frame, q: tuple[float, float, float],
                           rx_mono: int, resumed: bool) -> None:
        ros_now = self.get_clock().now().nanoseconds
        with self.lock:
            publish = self.live and self.session.mode_error is None
            stamp_ns = self.device_clock.stamp(item.time_ns, ros_now, publish)
            self.last_q, self.last_seq = q, item.seq
            if not publish:
                return
            self.rx_mono[item.seq] = rx_mono
            self.n_published += 1
            self.ledger.published(item.seq, stamp_ns)
            if len(self.rx_mono) > 1000:
                self.rx_mono.pop(min(self.rx_mono))
        if resumed:
            self.get_logger().info(f"device frames resumed at seq {item.seq}")
        self.attitude_pub.publish(cdr.encode_attitude(stamp_ns, self.frame_id, q, item.seq))
        self.pub_mono[item.seq] = time.monotonic_ns()
        if len(self.pub_mono) > 1000:
            self.pub_mono.pop(next(iter(self.pub_mono)))

    # -- bridge -> device --------------------------------------------------------------
    def send_torque(self, answers_seq: int, payload: bytes, rx: int | None) -> None:
        now = time.monotonic_ns()
        with self.lock:
            self.tx_seq += 1
            frame = encode(self.key, MsgType.TORQUE, self.tx_seq, now, payload)
            self.session.sent()
        self.link.send(frame)
        if rx is not None:
            self.latency_ns.append(time.monotonic_ns() - rx)

    @staticmethod
    def torque_payload(cmd: cdr.TorqueSample, answers_seq: int) -> bytes:
        flags = (FLAG_SATURATED if cmd.saturated else 0) | (FLAG_HELD if cmd.held else 0)
        return pack_torque(Torque(answers_seq, cmd.torque, flags))

    def on_torque(self, data: bytes) -> None:
        """A raw TorqueCommand through the plant side's intake (``answers.TorqueIntake``, the
        plant node's too): malformed, non-finite, out-of-range and unmatched ones are not
        sent."""
        t_take = time.monotonic_ns()
        if (cmd := self.take_torque(self.intake, data, "not sent:")) is None:
            return
        if self.lockstep:
            self.answers[cmd.seq] = cmd
            return
        with self.lock:
            rx = self.rx_mono.pop(int(cmd.seq), None)
            if rx is not None and int(cmd.seq) < self.last_seq:
                self.n_late += 1
        self.send_torque(cmd.seq, self.torque_payload(cmd, cmd.seq), rx)
        pub = self.pub_mono.pop(int(cmd.seq), None)
        if rx is not None and pub is not None:
            self.split_ns.append((pub - rx, t_take - pub, time.monotonic_ns() - t_take))

    # -- lockstep ------------------------------------------------------------------------
    @property
    def n_unmatched(self) -> int:
        """TorqueCommands not sent: they answer no sample this bridge published."""
        return self.ledger.n_unmatched

    def on_sample_lockstep(self, item: Frame, q: tuple[float, float, float],
                           rx_mono: int) -> None:
        """A device sample in lockstep (``DeviceSession.lockstep_sample``): held until it is
        published, an answer sent again, or an unexpected one logged."""
        got = self.session.lockstep_sample(item, q)
        if isinstance(got, Resend):
            self.send_torque(got.seq, got.payload, None)
        elif got is None:
            if self.log_gate("unexpected_sample"):
                self.get_logger().warning(f"lockstep: device sample "
                                          f"{item.time_ns // self.period_ns} while waiting for "
                                          f"{self.session.k_next}; ignored")
        elif self.live:  # latency from the first copy seen after the start
            self.rx_mono.setdefault(got, rx_mono)

    def poll_link(self, timeout_s: float) -> None:
        for item in self.link.recv(timeout_s):
            self.on_item(item, time.monotonic_ns())

    def check_mode(self) -> None:
        if self.session.mode_error is not None:
            self.get_logger().error(self.session.mode_error)
            raise SystemExit(EXIT_DEVICE_MODE)

    def run_lockstep(self) -> None:
        """Publish sample k, wait for its answer, send it; the device steps one period."""
        timeout_ns = round(self.v["lockstep_timeout_s"] * 1e9)
        spinner = LeanSpinner(self, [self.torque_sub])
        ticks = ClockTicks(max(round(self.v["clock_period_s"] * 1e9), 1))
        health_period_ns = round(self.v["health_period_s"] * 1e9)
        next_health_ns = 0
        ses = self.session
        while True:
            # 1. the device's sample k_next (after a HELLO with STEP)
            deadline = self.steady.now().nanoseconds + timeout_ns
            while not ses.ready():
                self.check_mode()
                if self.steady.now().nanoseconds > deadline:
                    what = ("no HELLO with the STEP flag" if ses.hello is None else
                            f"no sample {ses.k_next}")
                    self.get_logger().error(
                        f"lockstep: {what} from the device within lockstep_timeout_s = "
                        f"{self.v['lockstep_timeout_s']:g} s; is it running, in lockstep, "
                        f"and are the link settings right?")
                    raise SystemExit(EXIT_LOCKSTEP_TIMEOUT)
                self.poll_link(0.05)
            self.check_mode()
            k, stamp_ns = ses.k_next, ses.k_next * self.period_ns
            tick = ticks.due(stamp_ns, self.done(stamp_ns))
            self.ledger.published(k, stamp_ns)
            assert ses.pending_q is not None  # ready()
            self.attitude_pub.publish(cdr.encode_attitude(stamp_ns, self.frame_id,
                                                          ses.pending_q, k))
            if tick and self.clock_pub is not None:
                self.clock_pub.publish(cdr.encode_clock(stamp_ns))
            self.n_published += 1
            self.rx_mono.setdefault(k, time.monotonic_ns())  # held from before the start
            if stamp_ns >= next_health_ns:
                next_health_ns = stamp_ns + health_period_ns
                self.publish_health(stamp_ns)
            if self.done(stamp_ns):
                break
            # 2. the controller's answer to sample k (copies from the device meanwhile)
            wait = AnswerWait(k, stamp_ns, self.steady.now().nanoseconds, timeout_ns)
            while (answer := wait.take(self.answers)) is None:
                answer_wait_turn(self, wait, self.steady.now().nanoseconds, self.clock_pub,
                                 self.v["lockstep_timeout_s"], "is the controller running?")
                if spinner.spin_once(0.005) == 0:
                    self.poll_link(0.0)
            # 3. to the device, answering the newest copy of the sample
            payload = self.torque_payload(answer, ses.k_copy_seq)
            self.send_torque(ses.k_copy_seq, payload, self.rx_mono.pop(k, None))
            ses.answered(payload)
        self.get_logger().info(f"lockstep run complete: {ses.k_next + 1} samples")

    def done(self, stamp_ns: int) -> bool:
        return self.duration_ns > 0 and stamp_ns >= self.duration_ns

    # -- realtime main loop: torques, stale check, health -------------------------------
    def run_realtime(self) -> None:
        spinner = LeanSpinner(self, [self.torque_sub])
        period_ns = self.period_ns
        health_ns = round(self.v["health_period_s"] * 1e9)
        t0 = time.monotonic_ns()
        next_stale, next_health = t0 + period_ns, t0 + health_ns
        while rclpy.ok(context=self.context):
            now = time.monotonic_ns()
            if self.duration_ns and now - t0 >= self.duration_ns:
                break
            self.check_mode()
            if now >= next_stale:
                next_stale = max(next_stale + period_ns, now)
                self.stale_check(now)
            if now >= next_health:
                next_health = max(next_health + health_ns, now)
                self.publish_health()
            wake = min(next_stale, next_health, t0 + self.duration_ns if self.duration_ns
                       else next_stale)
            spinner.spin_once(max(wake - time.monotonic_ns(), 0) * 1e-9)

    def stale_check(self, now: int) -> None:
        # frames waiting in the socket/tty mean this process was late, not the device silent
        with self.lock:
            silent, newly = self.session.watch.check(now, self.link.pending)
            if not silent:
                return
            q, seq = self.last_q, self.last_seq
            # stamped now; not part of the device-stamp sequence (frames received later
            # keep their own device sample times)
            stamp_ns = self.get_clock().now().nanoseconds
        if newly:
            self.get_logger().warning(f"device silent for more than stale_timeout_s = "
                                      f"{self.v['stale_timeout_s']:g} s: publishing stale "
                                      f"attitude (outage {self.session.watch.n_outages})")
            # stale=True as decided under the lock above: the reader thread may end the
            # episode (a frame arrives) before publish_health reads the state again
            self.publish_health(stale=True)
        if q is not None:
            self.n_stale_published += 1
            with self.lock:
                self.ledger.published(seq, stamp_ns)
            self.attitude_pub.publish(cdr.encode_attitude(stamp_ns, self.frame_id, q, seq,
                                                          stale=True))

    # -- common ----------------------------------------------------------------------------
    def on_start(self, _msg: Header) -> None:
        self.started = True

    def publish_health(self, stamp_ns: int | None = None, stale: bool | None = None) -> None:
        """LinkHealth, stamped with ROS time (realtime) or the sample's sim time (lockstep);
        ``stale`` overrides the watch's current state (the message that opens an outage)."""
        with self.lock:
            ses = self.session
            c = dict(ses.counts)
            msg = LinkHealth(frames_in=c["frames_in"], frames_out=c["frames_out"],
                             crc_failures=c["crc"], auth_failures=c["auth"],
                             replays=c["replay"], malformed=c["malformed"],
                             gaps=ses.window.gaps, rtt_ms=float(ses.rtt_ms),
                             torque_unmatched=self.n_unmatched,
                             stale=ses.watch.stale if stale is None else stale)
        stamp_ns = self.get_clock().now().nanoseconds if stamp_ns is None else stamp_ns
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        self.health_pub.publish(msg)

    def spin(self) -> None:
        def spin_once() -> None:
            self.executor_.spin_once(timeout_sec=0.02)
            if self.lockstep:  # read (and hold) what the device sends before the start
                self.poll_link(0.0)

        wait_for_start(self, lambda: self.started, self.attitude_pub, self.torque_sub,
                       self.v["min_attitude_subscribers"], self.v["start_timeout_s"],
                       spin_once)
        self.live = True
        self.get_logger().info("hil_bridge started")
        if self.lockstep:
            self.run_lockstep()
        else:
            self.run_realtime()
            self.stop_reader()  # the last LinkHealth and the latency log then agree
        self.publish_health(self.session.k_next * self.period_ns if self.lockstep else None)
        for pub in (self.attitude_pub, self.clock_pub, self.health_pub):
            if pub is not None and not pub.wait_for_all_acked(Duration(seconds=2.0)):
                self.get_logger().warning(f"{pub.topic_name}: not every subscriber "
                                          f"acknowledged the last sample within 2 s")

    def stop_reader(self) -> None:
        self.running = False
        if self.reader is not None:
            self.reader.join(timeout=1.0)

    def stats(self) -> dict:
        lat = np.array(self.latency_ns, dtype=float) * 1e-6
        with self.lock:
            ses = self.session
            data = {"mode": self.v["time_mode"], "n": int(lat.size), **dict(ses.counts),
                    "gaps": ses.window.gaps, "outages": ses.watch.n_outages,
                    "stale_published": self.n_stale_published,
                    "published": self.n_published,
                    "unanswered": self.n_published - int(lat.size), "late": self.n_late,
                    "torque_unmatched": self.n_unmatched,
                    "resent_in": ses.n_resent_in, "resent_out": ses.n_resent_out,
                    "unexpected": ses.n_unexpected,
                    "device_hello": (None if ses.hello is None else
                                     {"step": ses.hello.step,
                                      "period_ns": ses.hello.period_ns})}
        if lat.size:
            data.update(p50_ms=float(np.percentile(lat, 50)),
                        p99_ms=float(np.percentile(lat, 99)), max_ms=float(lat.max()))
        if self.split_ns:
            split = np.array(self.split_ns, dtype=float) * 1e-6
            data["split_ms"] = {
                name: {"p50": float(np.percentile(split[:, i], 50)),
                       "p99": float(np.percentile(split[:, i], 99))}
                for i, name in enumerate(("frame_in_to_published", "published_to_torque_taken",
                                          "torque_taken_to_frame_sent"))}
        return data

    def summary(self) -> str:
        d = self.stats()
        lat_text = (f"latency p50 {d['p50_ms']:.3f} ms p99 {d['p99_ms']:.3f} ms"
                    if d["n"] else "latency n/a")
        return (f"frames in {d['frames_in']} out {d['frames_out']}, crc {d['crc']}, auth "
                f"{d['auth']}, replays {d['replay']}, malformed {d['malformed']}, gaps "
                f"{d['gaps']}, outages {d['outages']}, stale published "
                f"{d['stale_published']}, torques answering no sample (not sent) "
                f"{d['torque_unmatched']}, {lat_text}")

    def close(self) -> None:
        """Stop the reader, close the link, write the latency log, shut the executor down
        (while its guard conditions are valid; see PlantNode.close)."""
        self.stop_reader()
        self.link.close()
        self.get_logger().info("hil_bridge run complete: " + self.summary())
        if self.v["latency_log"]:
            Path(self.v["latency_log"]).write_text(json.dumps(self.stats(), indent=2) + "\n",
                                                   encoding="utf-8")
        self.executor_.shutdown(timeout_sec=0)


def main(args: list[str] | None = None) -> int:
    return run_node(HilBridge, "hil_bridge", args, spin=lambda node: node.spin(),
                    ros_name="hil_bridge", specs=PARAMS, summary=__doc__ or "")


if __name__ == "__main__":
    raise SystemExit(main())
