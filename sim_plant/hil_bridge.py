"""hil_bridge: a hardware device in the plant's place on the ROS graph.

Same topics, types and QoS as ``plant_node`` (publishes ``AttitudeMRP`` on /attitude,
consumes ``TorqueCommand`` on /torque_cmd), plus ``LinkHealth`` on /hil/link_health. Each
authenticated ATTITUDE frame from the device (``sim_plant.hil_protocol``) becomes one
AttitudeMRP with the device's seq and its sample time mapped to ROS time; every
TorqueCommand becomes one TORQUE frame. Frames that fail a check (length, CRC, HMAC tag,
sequence window) are counted and never acted on.

Realtime only (a device runs on wall-clock time). When the device is silent for longer than
``stale_timeout_s``, the bridge publishes the last attitude marked ``stale`` at ``rate_hz``
(the controller holds its states) and reports it; the next good frame resumes the loop.

Time mapping: stamp = device time_ns + offset, offset = min over the last frames of
(ROS time at reception - device time_ns), i.e. the device clock aligned to ROS time plus the
smallest one-way delay seen; stamps are kept strictly increasing.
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
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Header

from attitude_ctrl import interfaces as itf
from attitude_ctrl.ros_util import (
    SCHED_PRIORITY,
    NodeConfigError,
    ParamSpec,
    apply_sched_priority,
    declare_parameters,
    ns_to_stamp,
    qos_profile,
    run_node,
    to_vector3,
    vec3,
)
from msg_defs.msg import AttitudeMRP, LinkHealth, TorqueCommand
from sim_plant.hil_link import Link, LinkError, SerialLink, UdpLink
from sim_plant.hil_protocol import (
    FLAG_HELD,
    FLAG_SATURATED,
    SEQ_MAX,
    Frame,
    KeyFileError,
    MsgType,
    ProtocolError,
    SeqWindow,
    Torque,
    encode,
    load_key,
    pack_torque,
    unpack_attitude,
)
from sim_plant.plant_node import wait_for_start

OFFSET_WINDOW = 256  # frames over which the clock offset's minimum is taken
# parameter value -> pyserial's parity letter (words: YAML reads a bare N as false)
PARITY = {"none": "N", "even": "E", "odd": "O", "mark": "M", "space": "S"}

PARAMS = (
    ParamSpec("transport", "udp", "link to the device", choices=("udp", "serial")),
    ParamSpec("udp_bind_host", "127.0.0.1", "udp: local address to receive device frames on"),
    ParamSpec("udp_bind_port", 47000, "udp: local port", "-", low=1, high=65535),
    ParamSpec("device_host", "127.0.0.1", "udp: the device's address"),
    ParamSpec("device_port", 47001, "udp: the device's port", "-", low=1, high=65535),
    ParamSpec("serial_device", "", "serial: device path (e.g. /dev/ttyUSB0 or a pty)"),
    ParamSpec("serial_baudrate", 115200, "serial: line rate", "bit/s", low=50, high=4_000_000),
    ParamSpec("serial_bytesize", 8, "serial: data bits", "bits", low=5, high=8),
    ParamSpec("serial_parity", "none", "serial: parity",
              choices=tuple(PARITY)),
    ParamSpec("serial_stopbits", 1.0, "serial: stop bits (1, 1.5 or 2)", "bits", low=1.0,
              high=2.0),
    ParamSpec("open_timeout_s", 10.0, "serial: wall time to wait for the device path to appear",
              "s", low=0.0),
    ParamSpec("key_file", "", "pre-shared HMAC key file (hex, mode 600); required"),
    ParamSpec("rate_hz", 100.0, "the device's nominal sample rate (stale samples are "
              "published at this rate)", "Hz", low=1.0, high=10000.0),
    ParamSpec("stale_timeout_s", 0.1, "device silence after which the attitude is stale", "s",
              low=1e-3),
    ParamSpec("health_period_s", 0.1, "period of LinkHealth reports", "s", low=0.01),
    ParamSpec("time_mode", "realtime", "must be realtime: a device runs on wall-clock time",
              choices=("lockstep", "realtime")),
    ParamSpec("duration_s", 0.0, "wall time to run after the start; 0 runs until stopped", "s",
              low=0.0),
    ParamSpec("start_mode", "subscribers", "subscribers: start once matched; signal: also "
              "wait for the launcher's /stack/start", choices=("subscribers", "signal")),
    ParamSpec("min_attitude_subscribers", 1, "matched attitude subscribers needed to start",
              "-", low=0, high=100),
    ParamSpec("start_timeout_s", 60.0, "wall time to wait for the start condition", "s",
              low=0.1),
    ParamSpec("frame_id", "body", "frame_id of the published attitude"),
    ParamSpec("latency_log", "", "write the bridge latency (device frame in -> torque frame "
              "out) percentiles as JSON here at exit; empty: do not"),
    SCHED_PRIORITY,
)


class HilBridge(Node):
    """Device link <-> AttitudeMRP / TorqueCommand / LinkHealth."""

    def __init__(self) -> None:
        super().__init__("hil_bridge")
        v = declare_parameters(self, PARAMS)
        self.v = v
        if v["time_mode"] != "realtime":
            raise NodeConfigError("time_mode: hil_bridge runs in realtime only (a device runs "
                                  "on wall-clock time)")
        if v["serial_stopbits"] not in (1.0, 1.5, 2.0):
            raise NodeConfigError(f"serial_stopbits: {v['serial_stopbits']} is not 1, 1.5 or 2")
        if not v["key_file"]:
            raise NodeConfigError("key_file: required (path of the pre-shared key)")
        try:
            self.key = load_key(v["key_file"])
        except KeyFileError as exc:
            raise NodeConfigError(str(exc)) from None
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.lock = threading.Lock()
        self.window = SeqWindow()
        self.counts = dict(frames_in=0, frames_out=0, crc=0, auth=0, replay=0, malformed=0)
        self.rtt_ms = math.nan
        self.stale = False
        self.n_stale_published = 0
        self.n_outages = 0
        self.last_rx_mono: int | None = None
        self.last_q: tuple[float, float, float] | None = None
        self.last_seq = 0
        self.last_stamp_ns = 0
        self.offsets: collections.deque[int] = collections.deque(maxlen=OFFSET_WINDOW)
        self.rx_mono: dict[int, int] = {}
        self.latency_ns: collections.deque[int] = collections.deque(maxlen=200_000)
        self.tx_seq = 0
        self.n_published = 0  # device frames published since the start
        self.n_late = 0       # torques sent after a newer device frame had arrived
        self.started = v["start_mode"] == "subscribers"
        self.t_start_mono: int | None = None
        self.running = True
        self.attitude_pub = self.create_publisher(AttitudeMRP, itf.ATTITUDE.name,
                                                  qos_profile(itf.ATTITUDE))
        self.health_pub = self.create_publisher(LinkHealth, itf.LINK_HEALTH.name,
                                                qos_profile(itf.LINK_HEALTH))
        self.torque_sub = self.create_subscription(TorqueCommand, itf.TORQUE.name,
                                                   self.on_torque, qos_profile(itf.TORQUE))
        if not self.started:
            self.create_subscription(Header, itf.START.name, self.on_start,
                                     qos_profile(itf.START))
        self.link = self.open_link()
        self.reader = threading.Thread(target=self.read_loop, name="hil_rx", daemon=True)
        self.reader.start()
        self.create_timer(1.0 / v["rate_hz"], self.on_stale_check)
        self.create_timer(v["health_period_s"], self.publish_health)
        self.executor_ = SingleThreadedExecutor(context=self.context)
        self.executor_.add_node(self)
        apply_sched_priority(v["sched_priority"], self)
        self.get_logger().info(f"hil_bridge ready: {v['transport']} link, device rate "
                               f"{v['rate_hz']:g} Hz, stale after {v['stale_timeout_s']:g} s")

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

    # -- device -> ROS (reader thread) ---------------------------------------------------
    def read_loop(self) -> None:
        while self.running:
            try:
                items = self.link.recv(0.05)
            except (LinkError, OSError) as exc:
                if self.running:
                    self.get_logger().error(f"link receive failed: {exc}",
                                            throttle_duration_sec=1.0)
                    time.sleep(0.05)
                continue
            for item in items:
                try:
                    self.on_item(item, time.monotonic_ns())
                except Exception as exc:  # rclpy after shutdown (context invalid)
                    if not rclpy.ok(context=self.context):
                        return
                    self.get_logger().error(f"frame handling failed: {exc!r}",
                                            throttle_duration_sec=1.0)

    def reject(self, exc: ProtocolError) -> None:
        with self.lock:
            self.counts[exc.kind] += 1
        self.get_logger().warning(f"rejected frame: {exc}", throttle_duration_sec=1.0)

    def on_item(self, item: Frame | ProtocolError, rx_mono: int) -> None:
        """Check one received frame and, if it passes, publish it."""
        if isinstance(item, ProtocolError):
            self.reject(item)
            return
        try:
            if item.type != MsgType.ATTITUDE:
                raise ProtocolError("malformed", f"unexpected {item.type.name} frame")
            att = unpack_attitude(item.payload)
            with self.lock:
                self.window.check(item.seq)
        except ProtocolError as exc:
            self.reject(exc)
            return
        ros_now = self.get_clock().now().nanoseconds
        with self.lock:
            self.counts["frames_in"] += 1
            was_stale = self.stale
            self.stale = False
            self.last_rx_mono = rx_mono
            if att.ack_seq and 0 < att.ack_time_ns <= rx_mono:
                rtt = rx_mono - att.ack_time_ns - att.ack_delay_ns
                if rtt >= 0:
                    self.rtt_ms = rtt * 1e-6
            self.offsets.append(ros_now - item.time_ns)
            stamp_ns = max(item.time_ns + min(self.offsets), self.last_stamp_ns + 1)
            self.last_q, self.last_seq = att.q, item.seq
            if not self.started:
                return
            self.last_stamp_ns = stamp_ns
            self.rx_mono[item.seq] = rx_mono
            self.n_published += 1
            if len(self.rx_mono) > 1000:
                self.rx_mono.pop(min(self.rx_mono))
        if was_stale:
            self.get_logger().info(f"device frames resumed at seq {item.seq}")
        self.publish_attitude(att.q, item.seq, stamp_ns, stale=False)

    def publish_attitude(self, q: tuple[float, float, float], seq: int, stamp_ns: int,
                         stale: bool) -> None:
        msg = AttitudeMRP(q=to_vector3(q), seq=seq, stale=stale)
        msg.header.stamp = ns_to_stamp(stamp_ns)
        msg.header.frame_id = self.v["frame_id"]
        self.attitude_pub.publish(msg)

    # -- ROS -> device (executor thread) -------------------------------------------------
    def on_torque(self, msg: TorqueCommand) -> None:
        tau = vec3(msg.torque)
        if not np.all(np.isfinite(tau)) or msg.seq > SEQ_MAX:
            self.get_logger().warning(f"not sent: non-finite torque or seq out of range "
                                      f"(seq {msg.seq})", throttle_duration_sec=1.0)
            return
        flags = (FLAG_SATURATED if msg.saturated else 0) | (FLAG_HELD if msg.held else 0)
        payload = pack_torque(Torque(int(msg.seq), (tau[0], tau[1], tau[2]), flags))
        now = time.monotonic_ns()
        with self.lock:
            self.tx_seq += 1
            frame = encode(self.key, MsgType.TORQUE, self.tx_seq, now, payload)
            self.counts["frames_out"] += 1
            rx = self.rx_mono.pop(int(msg.seq), None)
            if rx is not None and int(msg.seq) < self.last_seq:
                self.n_late += 1
        self.link.send(frame)
        if rx is not None:
            self.latency_ns.append(time.monotonic_ns() - rx)

    # -- timers --------------------------------------------------------------------------
    def on_start(self, _msg: Header) -> None:
        self.started = True

    def on_stale_check(self) -> None:
        if not self.started:
            return
        now = time.monotonic_ns()
        limit = round(self.v["stale_timeout_s"] * 1e9)
        with self.lock:
            silent = self.last_rx_mono is None or now - self.last_rx_mono > limit
        # frames waiting in the socket/tty mean this process was late, not the device silent
        if not silent or self.link.pending():
            return
        with self.lock:
            newly = not self.stale
            self.stale = True
            q, seq = self.last_q, self.last_seq
            # stamped now; not part of the device-stamp sequence (frames received later
            # keep their own device sample times)
            stamp_ns = self.get_clock().now().nanoseconds
        if newly:
            self.n_outages += 1
            self.get_logger().warning(f"device silent for more than stale_timeout_s = "
                                      f"{self.v['stale_timeout_s']:g} s: publishing stale "
                                      f"attitude (outage {self.n_outages})")
            self.publish_health()
        if q is not None:
            self.n_stale_published += 1
            self.publish_attitude(q, seq, stamp_ns, stale=True)

    def publish_health(self) -> None:
        with self.lock:
            c = dict(self.counts)
            msg = LinkHealth(frames_in=c["frames_in"], frames_out=c["frames_out"],
                             crc_failures=c["crc"], auth_failures=c["auth"],
                             replays=c["replay"], malformed=c["malformed"],
                             gaps=self.window.gaps, rtt_ms=float(self.rtt_ms),
                             stale=self.stale)
        msg.header.stamp = self.get_clock().now().to_msg()
        self.health_pub.publish(msg)

    # -- running -------------------------------------------------------------------------
    def spin(self) -> None:
        wait_for_start(self, lambda: self.started, self.attitude_pub, self.torque_sub,
                       self.v["min_attitude_subscribers"], self.v["start_timeout_s"],
                       lambda: self.executor_.spin_once(timeout_sec=0.05))
        self.get_logger().info("hil_bridge started")
        t0 = time.monotonic()
        duration = self.v["duration_s"]
        while rclpy.ok(context=self.context) and (duration <= 0
                                                   or time.monotonic() - t0 < duration):
            self.executor_.spin_once(timeout_sec=0.05)
        self.publish_health()

    def summary(self) -> str:
        with self.lock:
            c = dict(self.counts)
            gaps = self.window.gaps
        lat = np.array(self.latency_ns, dtype=float) * 1e-6
        lat_text = (f"latency p50 {np.percentile(lat, 50):.3f} ms p99 "
                    f"{np.percentile(lat, 99):.3f} ms" if lat.size else "latency n/a")
        return (f"frames in {c['frames_in']} out {c['frames_out']}, crc {c['crc']}, auth "
                f"{c['auth']}, replays {c['replay']}, malformed {c['malformed']}, gaps {gaps}, "
                f"outages {self.n_outages}, stale published {self.n_stale_published}, "
                f"{lat_text}")

    def close(self) -> None:
        """Stop the reader, close the link, write the latency log, shut the executor down
        (while its guard conditions are valid; see PlantNode.close)."""
        self.running = False
        self.reader.join(timeout=1.0)
        self.link.close()
        self.get_logger().info("hil_bridge run complete: " + self.summary())
        if self.v["latency_log"]:
            lat = np.array(self.latency_ns, dtype=float) * 1e-6
            with self.lock:
                data = {"n": int(lat.size), **dict(self.counts), "gaps": self.window.gaps,
                        "outages": self.n_outages, "published": self.n_published,
                        "unanswered": self.n_published - int(lat.size), "late": self.n_late}
            if lat.size:
                data.update(p50_ms=float(np.percentile(lat, 50)),
                            p99_ms=float(np.percentile(lat, 99)), max_ms=float(lat.max()))
            Path(self.v["latency_log"]).write_text(json.dumps(data, indent=2) + "\n",
                                                   encoding="utf-8")
        self.executor_.shutdown(timeout_sec=0)


def main(args: list[str] | None = None) -> int:
    return run_node(HilBridge, "hil_bridge", args, spin=lambda node: node.spin())


if __name__ == "__main__":
    raise SystemExit(main())
