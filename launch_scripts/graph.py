"""The launch layer's ROS graph code (rclpy): the launcher's own node with the start gate,
and the two ends of the remote protocol. Nothing else in ``launch_scripts`` creates an rclpy
node but the inspection commands (``inspect_stack``).

* ``GraphWatch``: the launcher's node. It checks the live graph against the run's expected
  one (``config.expected_graph``), names the run's own writers to the recorder
  (``/stack/run_writers``), waits for ``/stack/trigger`` (``--start-trigger``), gives the
  start signal (``/stack/start``), reads the progress (``/controller/status``, and the
  HIL link's ``/hil/link_health``) from the run's own writers only (``OwnTopic``) and waits
  for the recorder to catch up at the end.
* ``SessionEndpoint``: the launcher's end of the remote protocol, on ``GraphWatch``'s node:
  it announces the run on ``/stack/session`` and hears the remote nodes' reports on
  ``/stack/remote_nodes``.
* ``RemoteNodeEndpoint``: the other host's end (``attitude-stack node``), on an rclpy
  context and node of its own.

The remote protocol's topics and QoS are ``attitude_common.interfaces.SESSION`` and
``REMOTE_NODES``. Its messages are JSON objects in ``std_msgs/String``: the protocol runs
between two tools of this project, never between the stack's nodes; a text body lets a
field be added without rebuilding ``msg_defs`` on the other host (which may run an older
checkout: the digest check, not the message type, decides whether it may join), and
``attitude-stack echo /stack/session`` shows it as it is. What the fields mean and who
checks them is ``launch_scripts.remote``'s business; this module only carries them (a body
that is not a JSON object is dropped here).
"""

from __future__ import annotations

import collections
import json
import time
from collections.abc import Callable, Mapping
from typing import Any

from attitude_common import interfaces as itf


def _decoded(msg: Any) -> dict[str, Any] | None:
    """The JSON object in a std_msgs/String, or None for any other body."""
    try:
        body = json.loads(msg.data)
    except ValueError:
        return None
    return body if isinstance(body, dict) else None


class GraphWatch:
    """A small rclpy node of the launcher's own: graph checks, start signal, progress.

    ``link_health``: also keep the last /hil/link_health report (HIL runs: the link's own
    rejections, for the progress line and the final summary). ``env``: the run's discovery
    variables (``RunNetwork.discovery_env``), which the node joins with."""

    def __init__(self, link_health: bool = False, recorder: bool = False,
                 trigger: bool = False, env: Mapping[str, str] | None = None) -> None:
        import rclpy
        from rclpy.node import Node
        from std_msgs.msg import Header

        from attitude_common.ros_util import private_context, qos_profile, scoped_environ
        from msg_defs.msg import ControllerState

        self.rclpy = rclpy
        with scoped_environ(env):  # the run's discovery, for this context and its participant
            self.context = private_context()
            self.node = Node("launcher", context=self.context)
        self.start_pub = self.node.create_publisher(Header, itf.START.name, qos_profile(itf.START))
        # Progress only needs a recent state: the low-rate /controller/status copy (a
        # subscriber of the full-rate state took 10-20 % of a core at 1400 samples/s),
        # best effort, depth 1. It and the link's health are taken with their writer's GID
        # (rclpy_internals.GidTaker, on a node the executor does not spin) and read only
        # from the run's own controller and bridge (``adopt``): another stack or a stray
        # node on the domain never shows in the progress line or the summary.
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self._own_node = Node("launcher_own", context=self.context)
        self.status = OwnTopic(self._own_node, ControllerState, itf.CONTROLLER_STATUS.name,
                               "controller",
                               QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.link: OwnTopic | None = None
        if link_health:  # a few reports per second: reliable, so the last one arrives
            from msg_defs.msg import LinkHealth

            self.link = OwnTopic(self._own_node, LinkHealth, itf.LINK_HEALTH.name,
                                 "hil_bridge", QoSProfile(depth=10))
        self.run_writers_pub: Any = None
        if recorder:
            from msg_defs.msg import RunWriters

            self.run_writers_pub = self.node.create_publisher(
                RunWriters, itf.RUN_WRITERS.name, qos_profile(itf.RUN_WRITERS))
        # the run's events (itf.EVENTS; docs/supervision.md), JSON in std_msgs/String
        from std_msgs.msg import String

        self.String = String
        self.events_pub = self.node.create_publisher(String, itf.EVENTS.name,
                                                     qos_profile(itf.EVENTS))
        self.triggered = False   # a /stack/trigger came (``trigger``; --start-trigger)
        if trigger:
            self.node.create_subscription(Header, itf.TRIGGER.name, self._on_trigger,
                                          qos_profile(itf.TRIGGER))
        # the newest /recorder/status messages, in order (a bounded window: a list of all
        # of them grew the launcher by 6-7 MB/h in realtime soaks, issue #31), and how
        # many came in all
        self.recorder_status: collections.deque[Any] = collections.deque(maxlen=16)
        self.n_recorder_status = 0
        if recorder:
            from msg_defs.msg import RecorderStatus

            self.node.create_subscription(RecorderStatus, itf.RECORDER_STATUS.name,
                                          self._on_recorder_status,
                                          qos_profile(itf.RECORDER_STATUS))
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.Header = Header

    @property
    def last_state(self) -> Any:
        """The run's controller's newest /controller/status (None before the first)."""
        return self.status.last

    @property
    def last_link(self) -> Any:
        """The run's bridge's newest /hil/link_health (None: none yet, or not HIL)."""
        return None if self.link is None else self.link.last

    def _on_recorder_status(self, msg: Any) -> None:
        self.recorder_status.append(msg)
        self.n_recorder_status += 1

    def _on_trigger(self, _msg: Any) -> None:
        self.triggered = True

    def node_names(self) -> list[str]:
        """Every node name on the graph, once per node (the same name twice: two nodes)."""
        return [name for name, _ns in self.node.get_node_names_and_namespaces()]

    def publishers(self, topics: list[str]) -> dict[str, list[tuple[str, bytes]]]:
        """topic -> (node name, writer GID) of each of its publishers on the graph."""
        return {t: [(i.node_name, bytes(i.endpoint_gid))
                    for i in self.node.get_publishers_info_by_topic(t)] for t in topics}

    def adopt(self, run_id: str, writers: list[tuple[str, str, bytes]]) -> None:
        """The run's own writers are known (``own_writers``): read the status and the link
        only from them, and tell the recorder (``/stack/run_writers``)."""
        for own in (self.status, self.link):
            if own is not None:
                own.adopt(writers)
        if self.run_writers_pub is not None:
            from msg_defs.msg import RunWriters

            msg = RunWriters(run_id=run_id, topics=[w[0] for w in writers],
                             nodes=[w[1] for w in writers],
                             gids=[b for w in writers for b in w[2]])
            msg.header.stamp = self.node.get_clock().now().to_msg()
            self.run_writers_pub.publish(msg)

    def missing(self, graph: dict[str, tuple[set[str], set[str]]]) -> list[str]:
        out = []
        for topic, (pubs, subs) in graph.items():
            have_p = {i.node_name for i in self.node.get_publishers_info_by_topic(topic)}
            have_s = {i.node_name for i in self.node.get_subscriptions_info_by_topic(topic)}
            out += [f"{topic}: publisher {n}" for n in sorted(pubs - have_p)]
            out += [f"{topic}: subscriber {n}" for n in sorted(subs - have_s)]
        return out

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            self.executor.spin_once(timeout_sec=0.0)
            for own in (self.status, self.link):
                if own is not None:
                    own.take()
            time.sleep(min(left, 0.05))

    def wait_recorder_caught_up(self, stamp_ns: int | None, timeout_s: float = 15.0) -> bool:
        """After the plant ended, before the other nodes are stopped (a node that exits takes
        its unacknowledged messages with it): wait until the recorder's durable watermark
        reaches ``stamp_ns`` [ns] or, with None (the last stamp is not known: realtime, an
        interrupted run), until it stood still over two /recorder/status reports in a row
        (it reports after each flush and at least every second; the plant's outputs have
        stopped, so the watermark stops at the last sample once that is on disk, whatever
        the reference node still publishes). False after ``timeout_s`` [s]."""
        from attitude_common.ros_util import stamp_to_ns

        seen = self.n_recorder_status
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            st = self.recorder_status
            if stamp_ns is not None and st and stamp_to_ns(st[-1].durable_stamp) >= stamp_ns:
                return True
            if stamp_ns is None and self.n_recorder_status >= seen + 2 and \
                    st[-1].durable_stamp == st[-2].durable_stamp:
                return True
            self.spin(0.02)
        return False

    def send_event(self, body: Mapping[str, Any]) -> None:
        """One event of the run on ``/stack/events`` (JSON)."""
        self.events_pub.publish(self.String(data=json.dumps(dict(body), sort_keys=True)))

    def send_start(self, epoch_ns: int) -> None:
        msg = self.Header(frame_id="start")
        msg.stamp.sec, msg.stamp.nanosec = divmod(epoch_ns, 1_000_000_000)
        self.start_pub.publish(msg)

    def close(self) -> None:
        for own in (self.status, self.link):
            if own is not None:
                own.close()
        self._own_node.destroy_node()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


class OwnTopic:
    """One topic the launcher reads from the run's own writer alone (by writer GID).

    ``node_name``: the run's node that publishes it; until ``adopt`` names its writer,
    nothing is taken as the run's. ``last``: the newest message of that writer;
    ``n_foreign``: messages of other writers seen since then, ignored."""

    def __init__(self, node: Any, msg_type: Any, topic: str, node_name: str, qos: Any) -> None:
        from attitude_common.rclpy_internals import GidTaker

        self.msg_type, self.topic, self.node_name = msg_type, topic, node_name
        self.sub = node.create_subscription(msg_type, topic, lambda _m: None, qos, raw=True)
        self.taker = GidTaker(self.sub)
        self.gids: frozenset[bytes] = frozenset()
        self.last: Any = None
        self.n_foreign = 0

    def adopt(self, writers: list[tuple[str, str, bytes]]) -> None:
        self.gids = frozenset(g for topic, node, g in writers
                              if topic == self.topic and node == self.node_name)

    def take(self) -> None:
        from rclpy.serialization import deserialize_message

        while (taken := self.taker.take()) is not None:
            if taken[1]["publisher_gid"] in self.gids:
                self.last = deserialize_message(taken[0], self.msg_type)
            elif self.gids:
                self.n_foreign += 1

    def close(self) -> None:
        self.taker.close()


class SessionEndpoint:
    """The launcher's end of the remote protocol, on its own node (``GraphWatch.node``, spun
    by the launcher): ``announce`` publishes the run's state on ``/stack/session``;
    ``on_report`` gets each JSON object a remote node reports on ``/stack/remote_nodes``."""

    def __init__(self, node: Any, on_report: Callable[[dict[str, Any]], None]) -> None:
        from std_msgs.msg import String

        from attitude_common.ros_util import qos_profile

        self.String, self.node = String, node
        self.pub = node.create_publisher(String, itf.SESSION.name, qos_profile(itf.SESSION))

        def heard(msg: Any) -> None:
            if (body := _decoded(msg)) is not None:
                on_report(body)

        node.create_subscription(String, itf.REMOTE_NODES.name, heard,
                                 qos_profile(itf.REMOTE_NODES))

    def announce(self, body: Mapping[str, Any]) -> None:
        self.pub.publish(self.String(data=json.dumps(dict(body))))

    def publisher_names(self, topic: str) -> set[str]:
        """The names of the nodes that publish ``topic``, as the graph shows them."""
        return {i.node_name for i in self.node.get_publishers_info_by_topic(topic)}


class RemoteNodeEndpoint:
    """The other host's end of the remote protocol: an rclpy context and node of its own
    (``remote_supervisor_<node>``) that hears the launcher's ``/stack/session``
    (``on_session`` gets each JSON object) and publishes this host's reports on
    ``/stack/remote_nodes``."""

    def __init__(self, node_name: str, on_session: Callable[[dict[str, Any]], None],
                 env: Mapping[str, str] | None = None) -> None:
        import rclpy
        from rclpy.node import Node
        from std_msgs.msg import String

        from attitude_common.ros_util import private_context, qos_profile, scoped_environ

        self.rclpy, self.String = rclpy, String
        with scoped_environ(env):  # the node's environment, for this context and participant
            self.context = private_context()
            self.ros = Node(f"remote_supervisor_{node_name}", context=self.context)

        def heard(msg: Any) -> None:
            if (body := _decoded(msg)) is not None:
                on_session(body)

        self.session_sub = self.ros.create_subscription(String, itf.SESSION.name, heard,
                                                        qos_profile(itf.SESSION))
        self.report_pub = self.ros.create_publisher(String, itf.REMOTE_NODES.name,
                                                    qos_profile(itf.REMOTE_NODES))
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.ros)

    def report(self, body: Mapping[str, Any]) -> None:
        self.report_pub.publish(self.String(data=json.dumps(dict(body))))

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def launcher_on_graph(self) -> bool:
        """Whether a publisher of ``/stack/session`` (the run's launcher) is on the graph."""
        return self.session_sub.get_publisher_count() > 0

    def close(self) -> None:
        self.ros.destroy_node()
        self.rclpy.shutdown(context=self.context)
