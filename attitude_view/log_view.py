"""``attitude-log view LOG [--speed X]``: play a recorded log into the live view.

The same scene as the live viewer (``attitude_view.scene``), fed from the project's log
reader (``attitude_log.columns.iter_raw``) and decoded with the project's codecs, paced by
the messages' header stamps: a message is shown ``(stamp - first stamp) / speed`` after the
start (sim time in a lockstep log, whatever its log times: a log recorded before the
sim-time timeline has reception log times, 10 s of flight in 0.66 s). ``--speed 0`` plays as
fast as it can, decimated per second of stamp time instead of wall time. The true theta
comes from the run folder's ``config.yaml`` when the log is a run's recording of a simulated
plant. After the end, the servers stay up until Ctrl-C (``hold``), so the page can still be
opened.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from attitude_common.cli import Exit, add_renamed, as_flags, comma_list, conventions
from attitude_common.shutdown import StopEvent, stop_signals
from attitude_log import columns
from attitude_log.columns import LogError
from attitude_view import scene as sc
from attitude_view.servers import (
    DEFAULT_GRPC_PORT,
    DEFAULT_HOST,
    DEFAULT_MEMORY_LIMIT_MB,
    DEFAULT_WEB_PORT,
    MODES,
    RerunView,
    ViewError,
    add_server_arguments,
    start_rerun,
)

#: the command's description in its --help (plain text)
DESCRIPTION = ("Play a recorded log into the live view (the scene of attitude-view), paced by "
               "its header stamps; after the end, serve the view until Ctrl-C (--no-hold: "
               "exit).")


APP_ID = "attitude_stack"


@dataclass
class ViewLogResult:
    """What was played: messages offered and shown per topic, wall time [s], the URL."""

    offered: dict[str, int] = field(default_factory=dict)
    shown: dict[str, int] = field(default_factory=dict)
    rejected: int = 0
    wall_s: float = 0.0
    url: str = ""
    view: RerunView | None = None   # the servers, still up: the caller closes them


def theta_of_run(run_dir: Path | None) -> tuple[float, ...] | None:
    """True theta [kg m^2] of a run folder's simulated plant, None when not known."""
    from attitude_view.viewer_node import inertia_of_run

    if run_dir is None or not (run_dir / "config.yaml").is_file():
        return None
    try:
        J = inertia_of_run(run_dir)
    except ValueError:
        return None
    if not J:
        return None
    import numpy as np

    from attitude_common.mrp import theta_from_inertia

    return tuple(float(x) for x in theta_from_inertia(np.array(J).reshape(3, 3)))


def _checked(log: str | os.PathLike[str], rate: float, display_rate_hz: float,
             topics: Sequence[str] | None) -> tuple[Any, list[str]]:
    """The log's summary and the topics to show, every argument checked (LogError naming
    ``rate``, ``display_rate_hz`` or ``topics``; the CLI says its flags)."""
    if not rate >= 0:
        raise LogError(f"rate: must be >= 0 (0: as fast as possible), got {rate}")
    try:
        sc.check_rate(display_rate_hz, "display_rate_hz")
    except sc.SceneError as exc:
        raise LogError(str(exc)) from None
    summary = columns.log_info(log)
    if summary.cut_off:
        raise LogError(f"{summary.paths.where}: {summary.problem} (attitude-log recover "
                       f"first)")
    available = [n for n in summary.topics if n in sc.DECODERS]
    if topics:
        try:
            wanted = sc.check_topics(topics, "topics")
        except sc.SceneError as exc:
            raise LogError(str(exc)) from None
        chosen = columns.check_topics(wanted, summary.topics)
    else:
        chosen = [n for n in sc.VIEW_TOPICS if n in available]
    if not chosen:
        raise LogError(f"{summary.paths.where}: none of the view's topics "
                       f"{list(sc.VIEW_TOPICS)} is in the log")
    return summary, list(chosen)


def _replay(paths: Any, chosen: list[str], scene: Any, rate: float,
            stop: StopEvent | threading.Event | None, result: ViewLogResult,
            t0: float) -> None:
    """Every message of ``chosen`` into ``scene``, paced by the newest stamp at ``rate``
    (0: as fast as possible) from wall time ``t0`` [s]; undecodable ones counted."""
    first: int | None = None
    newest = 0
    for topic, _type, message in columns.iter_raw(paths, chosen):
        if stop is not None and stop.is_set():
            break
        try:
            sample = sc.DECODERS[topic](bytes(message.data))
        except ValueError:   # CdrError: skip it, count it
            result.rejected += 1
            continue
        stamp = int(sample.stamp_ns)
        if first is None:
            first = stamp
        newest = max(newest, stamp - first)   # pace by the newest stamp: never backwards
        if rate > 0:
            due = newest * 1e-9 / rate
            delay = t0 + due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            now = due
        else:
            now = newest * 1e-9
        scene.update(topic, sample, now)
    scene.flush()


def view_log(log: str | os.PathLike[str], *, rate: float = 1.0, rec: Any = None,  # noqa: PLR0913  the view's options, keyword-only, as its CLI's flags
             mode: str = "web", host: str = DEFAULT_HOST, grpc_port: int = DEFAULT_GRPC_PORT,
             web_port: int = DEFAULT_WEB_PORT, memory_limit_mb: int = DEFAULT_MEMORY_LIMIT_MB,
             display_rate_hz: float = sc.REPLAY_DISPLAY_RATE_HZ,
             topics: Sequence[str] | None = None, stop: StopEvent | threading.Event | None = None,
             on_ready: Callable[[str], None] | None = None) -> ViewLogResult:
    """Play ``log`` into a Rerun view.

    Parameters
    ----------
    log : path
        A bag folder, a run folder or an ``.mcap`` file.
    rate : float
        Speed factor over stamp time [-]; 0 plays as fast as possible.
    rec : rerun.RecordingStream or None
        Where to log (a new stream with ``mode``'s sinks when None).
    mode, host, grpc_port, web_port, memory_limit_mb
        As ``attitude_view.servers.start_rerun`` (ports [-], limit [MB]).
    display_rate_hz : float
        Most updates per topic per second [Hz] (of wall time; of stamp time with rate 0).
    topics : sequence of str or None
        Topics to show (default: those of the view the log has); LogError naming
        ``topics`` for one the view cannot show or the log does not have.
    stop : StopEvent or threading.Event or None
        Set to stop early.
    on_ready : callable or None
        Called with the URL once the servers are up, before the first message.

    Returns
    -------
    ViewLogResult
    """
    import rerun as rr

    summary, chosen = _checked(log, rate, display_rate_hz, topics)
    view: RerunView | None = None
    if rec is None:
        rec = rr.RecordingStream(APP_ID)
        view = start_rerun(rec, mode=mode, host=host, grpc_port=grpc_port,
                           web_port=web_port, memory_limit_mb=memory_limit_mb,
                           blueprint=sc.blueprint(), flags=("--grpc-port", "--web-port"))
    else:
        rec.send_blueprint(sc.blueprint())
    scene = sc.Scene(rec, display_rate_hz=display_rate_hz,
                     theta_true=theta_of_run(summary.paths.run_dir))
    if summary.sim_start_ns is not None and summary.sim_start_ns < 10**15:
        scene.set_epoch(0)   # lockstep: t is the stamp itself
    result = ViewLogResult(url=view.url if view is not None else "", view=view)
    if on_ready is not None:
        on_ready(result.url)
    t0 = time.monotonic()
    try:
        _replay(summary.paths, chosen, scene, rate, stop, result, t0)
        rec.flush(timeout_sec=10.0)
    except BaseException:
        if view is not None:
            view.close()
        raise
    result.offered, result.shown = dict(scene.offered), dict(scene.shown)
    result.wall_s = time.monotonic() - t0
    return result


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``view`` subcommand's arguments (shared with ``attitude-log view``)."""
    p.add_argument("log", help="bag folder, run folder or .mcap file")
    add_renamed(p, "--speed", "--rate", type=float, default=1.0, metavar="X",
                help="playback speed, a factor over stamp time (0: as fast as possible)")
    add_server_arguments(p, MODES[:2], defaults=True, old_rate="--display-rate",
                         rate=sc.REPLAY_DISPLAY_RATE_HZ)
    comma_list(p, "--topics", metavar="TOPIC",
               help="topics to show, comma-separated (default: all of the view)")
    p.add_argument("--no-hold", action="store_true",
                   help="exit at the end of the log instead of serving until Ctrl-C")


def run_cli(args: argparse.Namespace) -> int:
    """Run ``attitude-log view`` from parsed arguments; exit code."""
    with stop_signals() as stop:   # a signal-safe stop event (attitude_common.shutdown)
        result = view_log(args.log, rate=args.speed, mode=args.view, host=args.view_host,
                          grpc_port=args.view_grpc_port, web_port=args.view_web_port,
                          memory_limit_mb=args.view_memory_mb,
                          display_rate_hz=args.view_rate_hz, topics=args.topics, stop=stop,
                          on_ready=lambda url: print(f"attitude-log view: open {url}",
                                                     flush=True))
        print(f"attitude-log view: shown {sum(result.shown.values())} of "
              f"{sum(result.offered.values())} messages in {result.wall_s:.1f} s",
              file=sys.stderr, flush=True)
        interrupted = stop.is_set()   # before the end of the log
        view = result.view
        if view is not None:
            if not args.no_hold and not stop.is_set():
                print("attitude-log view: end of the log; serving until Ctrl-C",
                      file=sys.stderr, flush=True)
                while not stop.wait(0.5):
                    pass
            view.close()
        return Exit.INTERRUPTED if interrupted else Exit.OK


#: view_log's parameter names in errors -> the flags (attitude_common.cli.as_flags)
FLAGS = {"rate": "--speed", "display_rate_hz": "--display-rate", "topics": "--topics"}


def main(argv: list[str] | None = None) -> int:
    """``python -m attitude_view.log_view LOG [--speed X]`` (what ``attitude-log view`` runs)."""
    p = argparse.ArgumentParser(prog="attitude-log view", description=DESCRIPTION)
    add_arguments(p)
    args = conventions(p).parse_args(argv)
    try:
        return run_cli(args)
    except ViewError as exc:
        print(f"attitude-log view: {exc}", file=sys.stderr)
        return int(exc.exit_code)
    except LogError as exc:
        print(f"attitude-log view: {as_flags(exc, FLAGS)}", file=sys.stderr)
        return Exit.FAILED


if __name__ == "__main__":
    sys.exit(main())
