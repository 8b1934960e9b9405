"""attitude-stack's command line: the parser of every sub-command (``build_parser``).

``run`` (its flags here, ``--remote`` and the discovery flags from ``remote`` and
``config``), ``node`` (``remote.add_node_parser``), and ``scenarios``, ``topics``,
``echo``, ``params`` (``inspect_stack.add_parsers``). What each command does with them,
and its exit codes (``attitude_common.cli.Exit``, docs/cli.md), is ``launcher.main``,
``remote.node_main`` and ``inspect_stack``'s. No rclpy here.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from attitude_common import interfaces as itf
from attitude_common.cli import add_renamed, conventions
from attitude_log.display_feed import DEFAULT_VIEW_RATE_HZ, MAX_RATE_HZ
from launch_scripts import inspect_stack
from launch_scripts import remote as rmt
from launch_scripts.scenario import SCENARIO_DIR


def _is_port(word: str) -> bool:
    return word.isdigit()


#: optional-value flags: they take the next word only when it is one of their values
OPTIONAL_VALUES = {"--view": (lambda w: w in ("web", "native"), "web"),
                   "--foxglove": (_is_port, "8765")}


def add_run_parser(sub: Any) -> argparse.ArgumentParser:
    """The ``run`` sub-command of attitude-stack."""
    r = sub.add_parser("run", help="run a scenario with every node in its own process",
                       description="Run a scenario with every node in its own process. "
                       "Results (the live view's address, the run folder as the last "
                       "line) go to stdout, progress and diagnostics to stderr.")
    shipped = ", ".join(sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml")))
    r.add_argument("scenario", nargs="?", default="paper",
                   help=f"scenario file or shipped scenario name: {shipped} (attitude-stack "
                   "scenarios describes them)")
    rmt.add_override_arguments(r)
    r.add_argument("--out", type=Path, help="run folder (default runs/<UTC time>-<scenario>)")
    r.add_argument("--no-report", action="store_true", help="skip the report")
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.add_argument("--view", nargs="?", const="web", choices=("web", "native"),
                   help="also run the live Rerun view: web (the value when none is given; "
                   "prints the URL) or native (needs a display); default: no view; see "
                   "docs/live_view.md")
    r.add_argument("--no-hold", action="store_true",
                   help="with --view or --foxglove: exit when the run ends instead of "
                   "serving the view until Ctrl-C")
    r.add_argument("--view-host", default="127.0.0.1",
                   help="address the live view's servers bind")
    r.add_argument("--view-grpc-port", type=int, default=9876, metavar="PORT",
                   help="Rerun gRPC port of --view")
    r.add_argument("--view-web-port", type=int, default=9090, metavar="PORT",
                   help="web viewer port of --view web")
    r.add_argument("--view-memory-mb", type=int, default=256, metavar="MB",
                   help="history the --view gRPC server keeps for late viewers [MB]")
    r.add_argument("--start-trigger", action="store_true",
                   help=f"bring the stack up, then start only once a message comes on "
                   f"{itf.TRIGGER.name} (std_msgs/Header, e.g. from a test harness or a "
                   "rig's arm switch); within the plant's start_timeout_s (60 s)")
    r.add_argument("--view-source", choices=("recorder", "stack"),
                   help="where --view reads: the recorder's display feed (default when the "
                   "run records: no extra reader on the loop's topics) or the stack's topics")
    add_renamed(r, "--view-rate-hz", "--view-rate", type=float, default=DEFAULT_VIEW_RATE_HZ,
                metavar="HZ", help=f"most --view updates per topic per second [Hz], in (0, "
                f"{MAX_RATE_HZ:g}]; the cost of the view on a lockstep run: "
                "docs/live_view.md")
    r.add_argument("--foxglove", nargs="?", const=8765, type=int, metavar="PORT",
                   help="also serve the topics over the Foxglove WebSocket protocol on PORT "
                   "(8765 when none is given; default: no Foxglove server)")
    rmt.add_run_arguments(r)
    return r


def build_parser() -> argparse.ArgumentParser:
    """attitude-stack's command line (every sub-command)."""
    parser = argparse.ArgumentParser(
        prog="attitude-stack", description="attitude-stack: run a scenario with every node in "
        "its own OS process, run one node of it on another host, list the shipped scenarios, "
        "and look at a running stack (topics, messages, parameters) without ros2cli.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_run_parser(sub)
    rmt.add_node_parser(sub)
    inspect_stack.add_parsers(sub)
    return conventions(parser)


