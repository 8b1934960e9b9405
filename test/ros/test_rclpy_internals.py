"""The private rclpy APIs of attitude_common.rclpy_internals, exercised against the installed
rclpy: an rclpy upgrade that changes one fails here, naming it, before any node misbehaves.

In-process, own rclpy Context, no other process.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
import rclpy
from rclpy.node import Node
from std_msgs.msg import Header

from attitude_common import rclpy_internals as internals

pytestmark = pytest.mark.ros


@pytest.fixture
def node(ros_env: dict[str, str]) -> Iterator[Node]:
    context = rclpy.Context()
    rclpy.init(args=["prog", "--ros-args", "-p", "declared:=1", "-p", "typo_name:=2.5"],
               context=context, signal_handler_options=rclpy.SignalHandlerOptions.NO)
    n = Node("internals_probe", context=context)
    try:
        yield n
    finally:
        n.destroy_node()
        rclpy.shutdown(context=context)


def test_wait_set_waits_on_subscriptions_and_reports_them_ready(node: Node) -> None:
    sub = node.create_subscription(Header, "/internals_probe", lambda _m: None, 10, raw=True)
    pub = node.create_publisher(Header, "/internals_probe", 10)
    try:
        ws = internals.wait_set(1, 0, node.context)
    except Exception as exc:  # the point is to name what broke
        pytest.fail(f"rclpy_internals.wait_set: _rclpy.WaitSet changed: {exc!r}")
    deadline = time.monotonic() + 10
    ready: list = []
    while not ready and time.monotonic() < deadline:
        pub.publish(Header())
        ws.clear_entities()
        ws.add_subscription(sub.handle)
        ws.wait(100_000_000)
        ready = ws.get_ready_entities("subscription")
    assert sub.handle.pointer in ready, "rclpy_internals.wait_set: readiness not reported"
    taken = sub.handle.take_message(sub.msg_type, sub.raw)
    assert taken is not None and isinstance(taken[0], bytes) and "source_timestamp" in taken[1]


def test_callback_signature_is_told_apart(node: Node) -> None:
    plain = node.create_subscription(Header, "/a", lambda _m: None, 10)
    with_info = node.create_subscription(Header, "/b", lambda _m, _i: None, 10)
    try:
        assert internals.takes_message_info(with_info) is True
        assert internals.takes_message_info(plain) is False
    except AttributeError as exc:
        pytest.fail(f"rclpy_internals.takes_message_info: Subscription._callback_type "
                    f"changed: {exc!r}")


def test_parameter_overrides_name_undeclared_ones(node: Node) -> None:
    try:
        overrides = internals.parameter_overrides(node)
    except AttributeError as exc:
        pytest.fail(f"rclpy_internals.parameter_overrides: Node._parameter_overrides "
                    f"changed: {exc!r}")
    assert set(overrides) >= {"declared", "typo_name"}
    assert overrides["typo_name"].value == 2.5


def test_rcl_errors_are_exception_types() -> None:
    assert all(isinstance(e, type) and issubclass(e, BaseException)
               for e in internals.RCL_ERRORS), "rclpy_internals.RCL_ERRORS changed"


def test_no_other_module_touches_rclpy_internals() -> None:
    """The confinement itself: no module of the stack but rclpy_internals names them."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    private = ("implementation_singleton", "_rclpy.", "._callback_type", "._parameter_overrides",
               ".handle.", ".handle)")  # C handles of subscriptions and services
    offenders = []
    for pkg in ("attitude_ctrl", "sim_plant", "launch_scripts", "bench", "attitude_log",
                "attitude_hil", "attitude_view", "attitude_campaign", "attitude_common"):
        for f in (root / pkg).rglob("*.py"):
            if f.name == "rclpy_internals.py":
                continue
            text = f.read_text(encoding="utf-8")
            offenders += [f"{f.relative_to(root)}: {p}" for p in private if p in text]
            # the product initializes rclpy in one place (the benches measure plain rclpy)
            if "rclpy.init(" in text and f.name != "ros_util.py" and pkg != "bench":
                offenders.append(f"{f.relative_to(root)}: rclpy.init (use ros_util)")
    assert not offenders, offenders


def test_gid_taker_gives_each_message_its_writers_gid(node: Node) -> None:
    """GidTaker (rcl_take_serialized_message through ctypes): the same bytes and message
    info as rclpy's own take, plus the writer's GID, which equals the graph's endpoint GID
    of that publisher; two publishers are told apart. Breaks, naming the accessor, when an
    upgrade changes rcl's or rmw's structs."""
    sub = node.create_subscription(Header, "/internals_gid", lambda _m: None, 10, raw=True)
    pubs = [node.create_publisher(Header, "/internals_gid", 10) for _ in range(2)]
    try:
        taker = internals.GidTaker(sub)
    except (OSError, AttributeError) as exc:
        pytest.fail(f"rclpy_internals.GidTaker: librcl/librcutils not usable: {exc!r}")
    deadline = time.monotonic() + 10
    while (sub.get_publisher_count() < 2 or len(node.get_publishers_info_by_topic(
            "/internals_gid")) < 2) and time.monotonic() < deadline:
        time.sleep(0.05)
    gids = {bytes(i.endpoint_gid) for i in node.get_publishers_info_by_topic("/internals_gid")}
    assert len(gids) == 2
    for i, pub in enumerate(pubs):
        pub.publish(Header(frame_id=f"from {i}"))
    got: list[tuple[bytes, dict]] = []
    while len(got) < 2 and time.monotonic() < deadline:
        if (taken := taker.take()) is not None:
            got.append(taken)
        else:
            time.sleep(0.01)
    taker.close()
    assert len(got) == 2, "rclpy_internals.GidTaker: messages not taken"
    from rclpy.serialization import deserialize_message

    frames = [deserialize_message(data, Header).frame_id for data, _ in got]
    assert sorted(frames) == ["from 0", "from 1"]
    writers = [info["publisher_gid"] for _, info in got]
    assert set(writers) == gids, "rclpy_internals.GidTaker: publisher_gid is not the writer's"
    for _, info in got:
        assert info["publication_sequence_number"] == 1
        assert info["source_timestamp"] > 0 and info["received_timestamp"] > 0


def test_publisher_gid_is_the_graphs_endpoint_gid(node: Node) -> None:
    """publisher_gid (rcl's rmw handle, the rmw implementation's GID through ctypes): each
    of two publishers' GIDs is the one the graph shows for it, and they differ."""
    pubs = [node.create_publisher(Header, "/internals_pub_gid", 10) for _ in range(2)]
    try:
        mine = [internals.publisher_gid(p) for p in pubs]
    except (OSError, AttributeError, RuntimeError) as exc:
        pytest.fail(f"rclpy_internals.publisher_gid: not usable: {exc!r}")
    deadline = time.monotonic() + 10
    while len(node.get_publishers_info_by_topic("/internals_pub_gid")) < 2 and \
            time.monotonic() < deadline:
        time.sleep(0.05)
    graph = {bytes(i.endpoint_gid) for i in node.get_publishers_info_by_topic(
        "/internals_pub_gid")}
    assert len(set(mine)) == 2 and set(mine) == graph
