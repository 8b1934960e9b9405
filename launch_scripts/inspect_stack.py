"""``attitude-stack scenarios | topics | echo TOPIC | params NODE``: what ships, and what a
running stack is doing, without a ROS install (``ros2cli`` is not available as wheels).

* ``scenarios``: the shipped scenarios (name, mode, duration, description).
* ``topics``: every topic on the graph with its type, publishing and subscribing nodes and,
  with ``--measure-s S``, the messages per second each one carried over S seconds.
* ``echo TOPIC``: the next ``--count`` messages of a topic, as YAML-like text.
* ``params NODE``: a node's parameters and their values, through its parameter services.

Each joins the graph as a small rclpy node of its own (``attitude_stack_inspect``) under the
discovery settings of ``run`` (``--domain-id``, ``--discovery-range``, ``--static-peers``,
the scenario-free part of ``launch_scripts.config.resolve_discovery``). Results go to
stdout, diagnostics to stderr; exit 0, 1 when the topic or node is not found or sent
nothing in time, 2 for a bad argument (docs/cli.md).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, cast

import yaml

from attitude_common import interfaces as itf
from attitude_common.cli import Exit
from launch_scripts import config
from launch_scripts.config import ScenarioError
from launch_scripts.processes import node_env
from launch_scripts.scenario import SCENARIO_DIR


class InspectError(RuntimeError):
    """The topic or node asked for is not on the graph, or answered nothing in time."""


# -- library -------------------------------------------------------------------------------------
def shipped_scenarios() -> list[dict[str, Any]]:
    """name, mode, duration_s, plant_kind and description of every shipped scenario."""
    out = []
    for path in sorted(SCENARIO_DIR.glob("*.yaml")):
        raw = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
        out.append({"name": path.stem, "mode": raw.get("mode", "lockstep"),
                    "duration_s": raw.get("duration_s"),
                    "plant_kind": raw.get("plant_kind", "sim"),
                    "description": raw.get("description", "")})
    return out


@contextmanager
def graph_node(settle_s: float) -> Iterator[Any]:
    """A node of this process's own on the graph, ``settle_s`` after it joined (discovery)."""
    import rclpy
    from rclpy.node import Node

    from attitude_common.ros_util import private_context

    context = private_context()
    node = Node("attitude_stack_inspect", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        end = time.monotonic() + settle_s
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        cast(Any, node).executor_ = executor   # the graph node carries its executor
        yield node
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


def _spin(node: Any, seconds: float, until: Callable[[], bool] = lambda: False) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end and not until():
        node.executor_.spin_once(timeout_sec=0.05)


def _own(name: str) -> bool:
    return name.startswith("attitude_stack_inspect") or name.startswith("_")


def topic_table(node: Any) -> list[dict[str, Any]]:
    """topic, type, publishers and subscribers (node names; this tool left out)."""
    rows = []
    for name, types in sorted(node.get_topic_names_and_types()):
        if name in ("/rosout", "/parameter_events"):
            continue
        pubs = sorted({i.node_name for i in node.get_publishers_info_by_topic(name)
                       if not _own(i.node_name)})
        subs = sorted({i.node_name for i in node.get_subscriptions_info_by_topic(name)
                       if not _own(i.node_name)})
        rows.append({"topic": name, "type": ",".join(types), "publishers": pubs,
                     "subscribers": subs})
    return rows


def settled_topic_table(node: Any, patience_s: float) -> list[dict[str, Any]]:
    """``topic_table`` once two looks 0.5 s apart agree (discovery still going on a loaded
    host adds endpoints), at most ``patience_s`` [s] more."""
    rows = topic_table(node)
    end = time.monotonic() + patience_s
    while time.monotonic() < end:
        _spin(node, 0.5)
        again = topic_table(node)
        if again == rows:
            break
        rows = again
    return rows


def _qos(node: Any, topic: str) -> Any:
    """The stack's QoS for one of its topics; for another, best effort (matches any
    publisher), transient local when every publisher keeps its last messages."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from attitude_common.ros_util import qos_profile

    try:
        return qos_profile(itf.topic_by_name(topic))
    except KeyError:
        pass
    infos = node.get_publishers_info_by_topic(topic)
    durable = bool(infos) and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                  for i in infos)
    return QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if durable
                      else DurabilityPolicy.VOLATILE)


def _subscribe(node: Any, topic: str, type_name: str, callback: Callable[[Any], None],
               raw: bool = False) -> Any:
    from attitude_common.msg_types import message_class

    return node.create_subscription(message_class(type_name), topic, callback,
                                    _qos(node, topic), raw=raw)


def measure_rates(node: Any, rows: Sequence[dict[str, Any]], seconds: float) -> dict[str, float]:
    """Messages per second on each topic of ``rows`` over ``seconds`` of wall time."""
    counts = {r["topic"]: 0 for r in rows}
    subs = []
    for r in rows:
        topic = r["topic"]

        def count(_msg: Any, topic: str = topic) -> None:
            counts[topic] += 1
        subs.append(_subscribe(node, topic, r["type"].split(",")[0], count, raw=True))
    _spin(node, 0.5)                         # matching
    counts = dict.fromkeys(counts, 0)
    t0 = time.monotonic()
    _spin(node, seconds)
    wall = time.monotonic() - t0
    for s in subs:
        node.destroy_subscription(s)
    return {t: n / wall for t, n in counts.items()}


def to_plain(msg: Any) -> Any:
    """A message as plain Python data (dicts, lists, numbers, strings)."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {f: to_plain(getattr(msg, f)) for f in msg.get_fields_and_field_types()}
    if isinstance(msg, list | tuple) or type(msg).__name__ == "ndarray" or \
            type(msg).__name__ == "array":
        return [to_plain(x) for x in msg]
    if isinstance(msg, bytes):
        return list(msg)
    if hasattr(msg, "item"):
        return msg.item()
    return msg


def echo(node: Any, topic: str, count: int, timeout_s: float) -> list[Any]:
    """The next ``count`` messages on ``topic`` (InspectError if none in ``timeout_s``)."""
    _spin(node, timeout_s, until=lambda: topic in dict(node.get_topic_names_and_types()))
    types = dict(node.get_topic_names_and_types())
    if topic not in types:
        raise InspectError(f"TOPIC: {topic} is not on the graph (attitude-stack topics "
                           f"lists what is)")
    got: list[Any] = []
    sub = _subscribe(node, topic, types[topic][0], got.append)
    _spin(node, timeout_s, until=lambda: len(got) >= count)
    node.destroy_subscription(sub)
    if not got:
        raise InspectError(f"{topic}: no message within {timeout_s:g} s")
    return got[:count]


def parameters(node: Any, target: str, names: Sequence[str], timeout_s: float) -> dict[str, Any]:
    """name -> value of a running node's parameters (all of them when ``names`` is empty)."""
    from rclpy.parameter import parameter_value_to_python
    from rclpy.parameter_client import AsyncParameterClient

    target = target if target.startswith("/") else "/" + target

    def running_nodes() -> set[str]:
        return {f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces()}

    # discovery of a busy graph can take longer than the settle time: wait for the node
    # as long as the timeout allows before calling it missing
    _spin(node, timeout_s, until=lambda: target in running_nodes())
    running = running_nodes()
    if target not in running:
        raise InspectError(f"NODE: {target} is not on the graph (running: "
                           f"{', '.join(sorted(r for r in running if not _own(r[1:]))) or 'none'})")
    client = AsyncParameterClient(node, target)
    if not client.wait_for_services(timeout_sec=timeout_s):
        raise InspectError(f"{target}: serves no parameter services within {timeout_s:g} s")

    def result(future: Any) -> Any:
        node.executor_.spin_until_future_complete(future, timeout_sec=timeout_s)
        if not future.done():
            raise InspectError(f"{target}: no answer within {timeout_s:g} s")
        return future.result()

    wanted = list(names) or sorted(result(client.list_parameters()).result.names)
    values = result(client.get_parameters(wanted)).values
    return {n: parameter_value_to_python(v) for n, v in zip(wanted, values, strict=True)}


# -- command line ---------------------------------------------------------------------------------
def _join(args: argparse.Namespace) -> None:
    """Take the discovery settings of ``args`` into this process's environment."""
    config.discovery_from_run(args)
    d = config.resolve_discovery(config.cli_discovery(args), None)
    os.environ.update(node_env(d))
    if not d.static_peers:
        os.environ.pop("ROS_STATIC_PEERS", None)


def cmd_scenarios(args: argparse.Namespace) -> int:
    rows = shipped_scenarios()
    width = max(len(r["name"]) for r in rows)
    for r in rows:
        print(f"{r['name']:<{width}}  {r['mode']:<8}  {r['duration_s']:>6g} s  "
              f"{r['plant_kind']:<3}  {r['description']}")
    print(f"(files in {SCENARIO_DIR}; campaigns: attitude-campaign list)", file=sys.stderr)
    return Exit.OK


def cmd_topics(args: argparse.Namespace) -> int:
    _join(args)
    with graph_node(args.discovery_wait_s) as node:
        rows = settled_topic_table(node, args.discovery_wait_s)
        rates = measure_rates(node, rows, args.measure_s) if args.measure_s > 0 else None
    if not rows:
        print("attitude-stack topics: no topic on the graph (is a stack running under these "
              "discovery settings?)", file=sys.stderr)
        return Exit.FAILED
    width = max(len(r["topic"]) for r in rows)
    for r in rows:
        rate = f"  {rates[r['topic']]:9.1f} msg/s" if rates is not None else ""
        print(f"{r['topic']:<{width}}  {r['type']:<34}{rate}  pub: "
              f"{','.join(r['publishers']) or '-'}  sub: {','.join(r['subscribers']) or '-'}")
    return Exit.OK


def cmd_echo(args: argparse.Namespace) -> int:
    _join(args)
    with graph_node(args.discovery_wait_s) as node:
        msgs = echo(node, args.topic, args.count, args.timeout_s)
    for m in msgs:
        print(yaml.safe_dump(to_plain(m), sort_keys=False, default_flow_style=None).rstrip())
        print("---")
    return Exit.OK


def cmd_params(args: argparse.Namespace) -> int:
    _join(args)
    with graph_node(args.discovery_wait_s) as node:
        values = parameters(node, args.node, args.names, args.timeout_s)
    for name, value in values.items():   # one "name: value" line each (YAML)
        text = yaml.safe_dump(value, default_flow_style=True, width=2**30)
        print(f"{name}: {text.split(chr(10) + '...')[0].strip()}")
    return Exit.OK


def _guard(func: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        try:
            return func(args)
        except (InspectError, ScenarioError) as exc:
            print(f"attitude-stack {args.command}: {exc}", file=sys.stderr)
            return Exit.USAGE if isinstance(exc, ScenarioError) else Exit.FAILED
        except KeyboardInterrupt:
            return Exit.INTERRUPTED
    return run


def add_parsers(sub: Any) -> None:
    """``scenarios``, ``topics``, ``echo``, ``params``: sub-commands of attitude-stack."""
    s = sub.add_parser("scenarios", help="list the shipped scenarios",
                       description="The shipped scenarios: name, mode, duration, plant, "
                       "description (attitude-stack run NAME runs one).")
    s.set_defaults(func=cmd_scenarios)

    def live(name: str, help_text: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_text, description=help_text + " (a running stack; "
                           "no ROS install needed).")
        p.add_argument("--discovery-wait-s", type=float, default=2.0, metavar="S",
                       help="time given to discovery before looking at the graph [s]")
        config.add_discovery_arguments(p)
        config.add_run_folder_argument(p, "look at the stack")
        return p

    t = live("topics", "list the topics of a running stack with their types, publishers "
             "and subscribers")
    t.add_argument("--measure-s", type=float, default=0.0, metavar="S",
                   help="also count each topic's messages over S seconds and show the rate "
                   "(subscribes to every topic meanwhile; 0: no count) [s]")
    t.set_defaults(func=_guard(cmd_topics))
    e = live("echo", "print the next messages of a topic of a running stack")
    e.add_argument("topic", metavar="TOPIC", help="the topic, e.g. /controller/status")
    e.add_argument("--count", type=int, default=1, metavar="N", help="messages to print")
    e.add_argument("--timeout-s", type=float, default=10.0, metavar="S",
                   help="give up when no message came within S seconds [s]")
    e.set_defaults(func=_guard(cmd_echo))
    p = live("params", "print the parameters of a running node")
    p.add_argument("node", metavar="NODE", help="the ROS node name: controller, reference, "
                   "plant, hil_bridge, recorder (attitude-stack topics shows who runs)")
    p.add_argument("names", nargs="*", metavar="NAME",
                   help="parameters to print (default: all of them)")
    p.add_argument("--timeout-s", type=float, default=10.0, metavar="S",
                   help="wait this long for the node's parameter services [s]")
    p.set_defaults(func=_guard(cmd_params))
