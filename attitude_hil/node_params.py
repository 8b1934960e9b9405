"""The declared parameters of the HIL bridge node, importable without rclpy.

The node declares these specs (``attitude_common.ros_util.declare_parameters``); the scenario
schema (``launch_scripts.scenario``) checks a scenario's ``hil`` section against them without
starting ROS.
"""

from __future__ import annotations

from attitude_common.params import SCHED_PRIORITY, ParamSpec

# parameter value -> pyserial's parity letter (words: YAML reads a bare N as false)
PARITY = {"none": "N", "even": "E", "odd": "O", "mark": "M", "space": "S"}

BRIDGE_PARAMS = (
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
    ParamSpec("rate_hz", 100.0, "the device's nominal sample rate (realtime: stale samples "
              "are published at this rate; lockstep: the device's HELLO period must be "
              "this period)", "Hz", low=1.0, high=10000.0),
    ParamSpec("stale_timeout_s", 0.1, "realtime: device silence after which the attitude is "
              "stale", "s", low=1e-3),
    ParamSpec("answer_window_s", 0.1, "realtime: a TorqueCommand is sent to the device only "
              "when its seq and stamp are those of one of the samples published in the last "
              "answer_window_s (at rate_hz; at least the newest 2); anything else answers no "
              "sample of this bridge and is counted (LinkHealth torque_unmatched), never sent",
              "s", low=1e-3, high=10.0),
    ParamSpec("health_period_s", 0.1, "period of LinkHealth reports (lockstep: of sim time)",
              "s", low=0.01),
    ParamSpec("time_mode", "realtime", "realtime: the device samples on its own clock; "
              "lockstep: the device steps one period per answered sample (HELLO flag STEP) "
              "and the bridge owns /clock", choices=("lockstep", "realtime")),
    ParamSpec("duration_s", 0.0, "time to run after the start (realtime: wall, lockstep: "
              "sim time); 0 runs until stopped", "s", low=0.0),
    ParamSpec("clock_period_s", 0.05, "lockstep: sim time between /clock messages (as "
              "plant_node's)", "s", low=0.0, high=60.0),
    ParamSpec("lockstep_timeout_s", 10.0, "lockstep: wall time to wait for the controller's "
              "answer or the device's next sample before giving up", "s", low=0.01),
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
