"""attitude-log: look at, replay, re-simulate, report on and recover the stack's logs.

Thin argparse front over one library function per subcommand (``columns.log_info``,
``play.play``, ``resim.resim``, ``report.write_log_report``, ``recover.recover``, all in
``attitude_log``). A bad input prints one line ``attitude-log <cmd>: ...`` on stderr
and exits 1; nothing is ever written over the input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from attitude_common.cli import Exit, add_renamed, as_flags, comma_list, conventions
from attitude_common.domains import JoinArgumentError
from attitude_log.columns import LogError, LogSummary
from attitude_log.schema import BagError

EXIT_OK = Exit.OK
EXIT_ERROR = Exit.FAILED
EXIT_MISMATCH = Exit.MISMATCH   # resim --check: the re-simulation differs from the log


def _status(s: LogSummary) -> str:
    if s.complete:
        return "complete (finalized)"
    return ("INCOMPLETE (finalized): " if s.missing else "CUT OFF: ") + s.problem


def _fmt_info(s: LogSummary) -> str:
    lines = [f"log:       {s.paths.where}"
             + (" (this file alone)" if s.paths.file is not None else ""),
             f"status:    {_status(s)}",
             f"files:     {', '.join(s.files)}",
             f"messages:  {s.message_count}",
             f"duration:  {s.duration_s:.3f} s of log time ("
             + ("sim time: the header stamps" if s.sim_timeline else "reception time")
             + ")"]
    if s.sim_start_ns is not None:
        lines.append(f"sim time:  {s.sim_start_ns * 1e-9:.6f} .. {(s.sim_end_ns or 0) * 1e-9:.6f}"
                     f" s (from {s.sim_source} stamps)")
    if s.foreign:
        lines.append(f"foreign:   {sum(s.foreign.values())} messages of writers outside the run, "
                     f"not recorded: " + "; ".join(
                         f"{t} {n} ({', '.join(s.foreign_writers.get(t, [])) or '?'})"
                         for t, n in s.foreign.items()))
    if s.torque_unmatched is not None:
        lines.append(f"plant:     {s.torque_unmatched} torque commands rejected as answering no "
                     f"sample the plant published (another stack or a stray publisher)")
    lines.append("topics:")
    width = max((len(n) for n in s.topics), default=0)
    for name, t in s.topics.items():
        lines.append(f"  {name:<{width}}  {t.ros_type:<32} {t.count:>9} msgs "
                     f"{s.rate_hz(name):9.2f} Hz")
    return "\n".join(lines)


def cmd_info(args: argparse.Namespace) -> int:
    from attitude_log.columns import log_info

    s = log_info(args.log)
    print(json.dumps(s.as_dict(), indent=2) if args.json else _fmt_info(s))
    return EXIT_OK


def cmd_play(args: argparse.Namespace) -> int:
    from attitude_common.domains import join_from_args
    from attitude_log.play import play

    join_from_args(args)  # onto the run's domain (--run DIR, --domain-id), before rclpy

    r = play(args.log, rate=args.speed, clock=args.clock, topics=args.topics,
             exclude=args.exclude or (), remap=args.remap or (),
             start_offset_s=args.start_offset_s, loop=args.loop, max_loops=args.loops,
             wait_for_subscribers_s=args.wait_for_subscribers_s)
    print(f"attitude-log play: {sum(r.counts.values())} messages on {len(r.counts)} topics in "
          f"{r.wall_s:.3f} s wall for {r.scheduled_s:.3f} s scheduled ({r.loops} "
          f"pass{'es' if r.loops != 1 else ''}); latest message {r.max_lateness_s * 1e3:.1f} ms "
          f"after its time", file=sys.stderr)
    return Exit.INTERRUPTED if r.interrupted else EXIT_OK


def cmd_resim(args: argparse.Namespace) -> int:
    from attitude_log.resim import resim

    r = resim(args.log, params=args.params, out_dir=args.out,
              progress=None if args.quiet else lambda n, total: print(
                  f"  {n}/{total} samples", file=sys.stderr))
    print(f"resim: {r.samples_fed} samples fed, {r.samples_compared} compared; largest "
          f"difference: torque {r.max_torque_diff_N_m:.6g} N m, theta_hat "
          f"{r.max_theta_diff_kg_m2:.6g} kg m^2 ({'exact match' if r.exact else 'differs'})")
    print(f"resim: outputs and comparison in {r.out_dir}"
          + (" (report written)" if r.report_written else ""), file=sys.stderr)
    print(r.out_dir)   # the result: the folder, stdout's last line
    return EXIT_MISMATCH if args.check and not r.exact else EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    from attitude_log.report import write_log_report
    from attitude_log.rrd import RRD_NAME, open_viewer

    out = write_log_report(args.log, args.out)
    print(out)
    if args.open:
        print(f"attitude-log report: {open_viewer(out / RRD_NAME)}", file=sys.stderr)
    return EXIT_OK


def cmd_recover(args: argparse.Namespace) -> int:
    from attitude_log.recover import recover

    r = recover(args.log, args.out)
    print(f"recovered {r.messages} messages on {len(r.topics)} topics into {r.out_dir} "
          f"({r.chunks_ok} intact chunks, {r.chunks_damaged} damaged, {r.bytes_dropped} "
          "unreadable bytes at the end)", file=sys.stderr)
    for topic, n in r.topics.items():
        print(f"  {topic}: {n}", file=sys.stderr)
    print(r.out_dir)   # the result: the new bag folder
    return EXIT_OK


def cmd_view(args: argparse.Namespace) -> int:
    """``attitude-log view``: runs ``attitude_view.log_view`` (a layer above this one) as its
    own process, by module name, with every argument after ``view`` (``main`` hands them over
    before parsing, so ``-h`` and the options reach it); its exit code is this command's."""
    import subprocess

    cmd = [sys.executable, "-m", "attitude_view.log_view", *args.args]
    return subprocess.call(cmd)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="attitude-log", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, func: Any, summary: str, description: str,
                out: str | None = None) -> argparse.ArgumentParser:
        """A LOG command (and ``--out`` with that help), calling ``func``."""
        p = sub.add_parser(name, help=summary, description=description)
        p.add_argument("log", type=Path, help="bag folder (metadata.yaml + MCAP), its run "
                       "folder, or one .mcap file (that file alone)")
        if out is not None:
            p.add_argument("--out", type=Path, help=out)
        p.set_defaults(func=func)
        return p

    p = command("info", cmd_info, "topics, counts, rates, time spans, completeness",
                "Topics, types, counts, duration, mean rates, sim-time span and whether the "
                "log was finalized, from the MCAP summary.")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")

    p = command("play", cmd_play, "republish a log with its recorded timing",
                "Republish the recorded messages with their recorded timing, like `ros2 bag "
                "play`. /clock is played only with --clock.")
    add_renamed(p, "--speed", "--rate", type=float, default=1.0, metavar="X",
                help="playback speed, a factor over the recorded timing")
    p.add_argument("--clock", action="store_true",
                   help="publish /clock from the recorded sim time (the log's /clock, else "
                   "the played messages' header stamps)")
    comma_list(p, "--topics", metavar="TOPIC",
               help="play only these topics, comma-separated (default: every recorded "
               "topic but /clock)")
    comma_list(p, "--exclude", metavar="TOPIC",
               help="do not play these topics, comma-separated (default: none)")
    from attitude_common.domains import add_join_arguments

    add_join_arguments(p, "the stack")
    comma_list(p, "--remap", metavar="OLD:=NEW",
               help="publish OLD as NEW, comma-separated (default: none)")
    add_renamed(p, "--start-offset-s", "--start-offset", type=float, default=0.0, metavar="S",
                help="skip the first S seconds of the log [s]")
    p.add_argument("--loop", action="store_true", help="start again at the end (Ctrl-C stops)")
    p.add_argument("--loops", type=int, default=None, metavar="N",
                   help="with --loop: stop after N passes (default: until Ctrl-C)")
    add_renamed(p, "--wait-for-subscribers-s", "--wait-for-subscribers", type=float,
                default=0.0, metavar="S",
                help="wait up to S seconds until every played topic has a subscriber [s]")

    p = command("resim", cmd_resim, "re-run a fresh controller on the recorded inputs",
                "Feed the recorded attitude and reference, in order, into a fresh controller "
                "process and compare torque and theta_hat with the log sample by sample.",
                out="output folder (default: <run>/resim, numbered)")
    p.add_argument("--params", type=Path, help="controller parameters overriding the recorded "
                   "ones (a ROS params file or a flat YAML mapping; default: the recorded "
                   "ones)")
    p.add_argument("--check", action="store_true",
                   help=f"exit {EXIT_MISMATCH} unless the match is exact")
    p.add_argument("--quiet", action="store_true", help="no progress lines")

    p = command("report", cmd_report, "figures, summary.json and a Rerun .rrd",
                "Figures 1-4, summary.json and a Rerun recording (recording.rrd: body axes "
                "actual vs desired, e, omega~, theta_hat, tau on the recorded timeline).",
                out="report folder (default: <run>/report)")
    p.add_argument("--open", action="store_true",
                   help="start the Rerun viewer on the recording (needs a display)")

    command("recover", cmd_recover, "salvage a log whose recorder died",
            "Salvage every intact chunk of a cut-off log into a new, complete, indexed log "
            "with a rebuilt metadata.yaml.", out="new bag folder (default: <bag>_recovered)")

    p = sub.add_parser("view", help="play a log into the live Rerun view", add_help=False,
                       description="Play a log into the live view (attitude-log view -h "
                       "lists its options).")
    p.add_argument("args", nargs=argparse.REMAINDER,
                   help="LOG [--speed X] [--view web|native] ... (attitude-log view -h "
                   "lists them)")
    p.set_defaults(func=cmd_view)
    return conventions(parser)


#: the library's parameter names in errors -> this command's flags (attitude_common.cli.as_flags)
FLAGS = {"rate": "--speed", "start_offset_s": "--start-offset-s"}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["view"]:   # its options are attitude_view.log_view's own
        return cmd_view(argparse.Namespace(args=argv[1:]))
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (LogError, BagError, JoinArgumentError) as exc:
        print(f"attitude-log {args.command}: {as_flags(exc, FLAGS)}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print(f"attitude-log {args.command}: interrupted", file=sys.stderr)
        return Exit.INTERRUPTED


if __name__ == "__main__":
    raise SystemExit(main())
