"""Topic names, message types and QoS of the stack's ROS graph, as plain data (no rclpy).

One place that every node, the recorder, the launcher and the log tools read, so a topic is
renamed once. QoS is described as plain values; `qos_profile()` in the node helpers turns
them into rclpy profiles.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TopicSpec:
    """One topic of the stack: name, ROS type ("pkg/msg/Type") and QoS."""

    name: str
    type: str
    # history depth [messages]: deep enough that a recorder falling behind under load for a
    # few seconds of a fast lockstep run loses nothing (reliable + keep-last drops the oldest)
    depth: int = 2000
    reliable: bool = True
    transient_local: bool = False
    #: writers keep their history for a reader that joins late and asks for it
    #: (TRANSIENT_LOCAL offered; ``qos_profile(spec, history=True)``), every other reader
    #: stays VOLATILE, so a foreign volatile writer still matches them
    offered_history: bool = False


# /clock and /reference are transient-local: a subscriber whose match completes just after
# the lockstep start still gets the first tick and the first references (a volatile one lost
# them under load, and the run stalled at seq 0). A late joiner gets recent history, which
# for these two topics is harmless (the newest clock wins; references pair by stamp).
CLOCK = TopicSpec("/clock", "rosgraph_msgs/msg/Clock", transient_local=True)
# /attitude's writers offer their history: a controller restarted from its checkpoint asks
# for it and so receives the sample the plant waits on (docs/supervision.md); the samples it
# had answered before the kill it skips by stamp.
ATTITUDE = TopicSpec("/attitude", "msg_defs/msg/AttitudeMRP", offered_history=True)
REFERENCE = TopicSpec("/reference", "msg_defs/msg/AttitudeReference", transient_local=True)
TORQUE = TopicSpec("/torque_cmd", "msg_defs/msg/TorqueCommand")
CONTROLLER_STATE = TopicSpec("/controller/state", "msg_defs/msg/ControllerState")
# The same state at a low rate (every status_period_s of stamp time), for progress displays
# and ground stations: a subscriber of /controller/state takes a DDS delivery per sample,
# which on a small machine slows the lockstep loop it watches.
# Its history is as deep as the per-sample topics': in lockstep it comes ~30 times a second,
# and a depth of 10 lost messages to a recorder that lagged by 0.3 s under load (seen).
CONTROLLER_STATUS = TopicSpec("/controller/status", "msg_defs/msg/ControllerState")
PLANT_TRUTH = TopicSpec("/plant/truth", "msg_defs/msg/PlantTruth")
LINK_HEALTH = TopicSpec("/hil/link_health", "msg_defs/msg/LinkHealth", depth=100)
# The recorder's progress: published after every flush (see msg_defs RecorderStatus); a
# lockstep plant with record_flow_control holds the loop while the log falls behind.
RECORDER_STATUS = TopicSpec("/recorder/status", "msg_defs/msg/RecorderStatus", depth=10)
# The launcher says "go" on this topic once every node of a run is matched; the header's
# stamp is the run's epoch (t = 0 of the trajectory; 0 in lockstep).
START = TopicSpec("/stack/start", "std_msgs/msg/Header", depth=1, transient_local=True)
# ``attitude-stack run --start-trigger``: the launcher sends /stack/start only once the whole
# stack is up *and* a message came on this topic (a test harness, a rig's arm switch). Early
# or late, the trigger never lets the run start before every node is matched.
TRIGGER = TopicSpec("/stack/trigger", "std_msgs/msg/Header", depth=1, transient_local=True)
# The run's own writers (msg_defs RunWriters), sent by the launcher once every node is matched
# and before /stack/start: the recorder writes only their messages, counting the rest as
# foreign (another stack or a stray node on the domain). Transient local: a recorder that
# matches late still gets it.
RUN_WRITERS = TopicSpec("/stack/run_writers", "msg_defs/msg/RunWriters", depth=1,
                        transient_local=True)

# Nodes on other hosts (``--remote``, ``attitude-stack node``; docs/deployment.md). The
# launcher announces its run here: JSON in std_msgs/String ``data`` (run_id, state waiting |
# running | ended, params_sha256 per remote node, the launcher's host). Transient local,
# depth 1: a node that joins late gets the run's current state, and only that.
SESSION = TopicSpec("/stack/session", "std_msgs/msg/String", depth=1, transient_local=True)
# Each ``attitude-stack node`` reports on this topic (JSON: run_id, node, state joined |
# refused | exited, its host, pid and log folder). Transient local: a report sent before the
# launcher matched still reaches it; a node sends three at most, so the depth loses none.
REMOTE_NODES = TopicSpec("/stack/remote_nodes", "std_msgs/msg/String", depth=50,
                         transient_local=True)

# The run's events (docs/supervision.md): one JSON object in std_msgs/String ``data`` per
# event of the launcher's supervision (a node restarted, adopted back, hung), sent by the
# launcher and recorded with the run (the launcher adds it to its recorder's topics), so a
# log and its replay show them. Reliable, depth 100, transient local: a recorder restarted
# later still gets what happened before.
EVENTS = TopicSpec("/stack/events", "std_msgs/msg/String", depth=100, transient_local=True)

# What the recorder records by default: every topic of the stack, and the clock.
RECORDED_TOPICS: tuple[TopicSpec, ...] = (
    CLOCK, ATTITUDE, REFERENCE, TORQUE, CONTROLLER_STATE, CONTROLLER_STATUS, PLANT_TRUTH,
    LINK_HEALTH,
)

# The per-sample topics whose stamps the recorder's durable watermark covers (they lead with a
# std_msgs/Header and carry one message per sample, stamped with the sample's time).
WATERMARK_TOPICS: tuple[TopicSpec, ...] = (
    ATTITUDE, REFERENCE, TORQUE, CONTROLLER_STATE, PLANT_TRUTH)

# The controller's whole world: exactly these inputs and outputs (tested on the live graph).
CONTROLLER_INPUTS: tuple[TopicSpec, ...] = (ATTITUDE, REFERENCE)
CONTROLLER_OUTPUTS: tuple[TopicSpec, ...] = (TORQUE, CONTROLLER_STATE, CONTROLLER_STATUS)


# The display feed: the recorder, which takes every message anyway, republishes the newest
# message of each of these at most ``display_rate_hz`` times a second of wall time under
# DISPLAY_PREFIX (``/display/attitude`` ...), best effort, keep-last 1. A live view that
# reads the feed adds no reader to the per-sample topics: on a 2-core host, one more reader
# there slowed the lockstep loop by 8.5 % (bench/results/view.md).
DISPLAY_PREFIX = "/display"
DISPLAY_TOPICS: tuple[TopicSpec, ...] = (
    ATTITUDE, REFERENCE, TORQUE, CONTROLLER_STATE, CONTROLLER_STATUS, PLANT_TRUTH, LINK_HEALTH)


def display_topic(spec: TopicSpec) -> TopicSpec:
    """The display feed's copy of ``spec`` (same type; best effort, volatile, keep-last 1)."""
    return TopicSpec(DISPLAY_PREFIX + spec.name, spec.type, depth=1, reliable=False)


def topic_by_name(name: str) -> TopicSpec:
    """The stack's spec for ``name``; KeyError naming it if the stack has no such topic."""
    for spec in (*RECORDED_TOPICS, START, RECORDER_STATUS, EVENTS):
        if spec.name == name:
            return spec
    raise KeyError(f"unknown topic {name!r}; the stack's topics are "
                   f"{[s.name for s in RECORDED_TOPICS]}")
