"""What the live view costs a lockstep run, in paired windows of one run (issue #14's goal:
the loop not measurably slowed).

``bench/view_bench.py`` compares whole runs with and without ``--view``. This host's speed
drifts by up to 30 % within minutes, so a few per cent hide in that noise however many rounds
are run. Here one long lockstep run of the paper scenario (recorder on) serves every arm: a
viewer (``attitude-view``, the process ``--view`` starts, on free ports, web mode, no browser)
is started and stopped against it in turn, and the plant's throughput is counted in windows:

    off | start, settle | on | stop, quiet | off | ...

- an **off** window: no viewer (the recorder's feed sends only to a subscriber, so nothing of
  the view runs);
- an **on** window: the viewer running, from ``settle_s`` after its start (its start-up, about
  1.5 s of one core for imports and servers, is what ``--view`` spends before a run starts)
  to its stop;
- ``quiet_s`` after each stop is not counted (the viewer's exit and the graph's update).

Throughput in a window: the ``/attitude`` samples the bag holds with a publish time (the DDS
source timestamp, system clock) inside it, per second. Each on window is compared with the
mean of the off windows on either side of it, which cancels a drift that is linear over the
pair. CPU: each process's CPU time at the window's edges (psutil), so the viewer's share is
its steady share and the loop's CPU per sample is counted per window.

Arms (``--arms``): ``feed`` (the recorder's display feed at the viewer's default rate, as
``--view`` runs it), ``feed10`` / ``feed30`` (the feed, ``--rate 10`` / ``30``), ``stack``
(the loop's own topics, ``--source stack``), ``feed_idle`` / ``feed_nice`` (the feed, the
viewer under SCHED_IDLE / nice 19), and ``burn``: no viewer but a process that burns 2 ms of
CPU 30 times a second at nice 10 (5-6 % of a core, about what the viewer takes), to tell what
any such process costs the loop.

Run: ``python -m bench.view_paired [--cycles N] [--arms feed,stack] [--quick]``; writes
bench/results/view_paired.{md,json}.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil

from attitude_common import interfaces as itf
from attitude_common.ports import free_port
from attitude_common.process import stop_process
from attitude_log.reader import read_bag
from bench.common import Figure, split_title, stack_env, write_result

ARMS = {"feed": ["--view-source", "recorder"],
        "feed10": ["--view-source", "recorder", "--view-rate-hz", "10"],
        "feed30": ["--view-source", "recorder", "--view-rate-hz", "30"],
        "stack": ["--view-source", "stack"]}
#: a command the arm's viewer runs under (scheduling classes tried on it)
PREFIX = {"feed_idle": ["chrt", "--idle", "0"], "feed_nice": ["nice", "-n", "19"]}
ARMS.update({"feed_idle": ARMS["feed"], "feed_nice": ARMS["feed"], "burn": []})
#: a calibration arm: no view, a process at nice 10 that burns BURN_BUSY_S of CPU
#: BURN_RATE_HZ times a second (about what the viewer takes), to tell what any such
#: process costs the loop from what the view costs it
BURN_RATE_HZ, BURN_BUSY_S = 30.0, 0.002
BURN = ["-c", "import os, time\nos.nice(10)\nwhile True:\n    t = time.perf_counter()\n"
        f"    while time.perf_counter() - t < {BURN_BUSY_S}: pass\n"
        f"    time.sleep({1 / BURN_RATE_HZ - BURN_BUSY_S})"]
LOOP = ("plant", "controller", "reference")
STACK = (*LOOP, "recorder")
START_TIMEOUT_S = 120.0   # the stack up and the plant started [s]


def _role(p: psutil.Process) -> str | None:
    """Which of STACK a process is, from its command line, or None (the launcher runs no
    viewer here: the bench starts its own)."""
    try:
        cmd = " ".join(p.cmdline())
    except psutil.Error:
        return None
    return next((r for r in STACK if f"{r}_node" in cmd), None)


def _cpu_s(procs: dict[str, psutil.Process]) -> dict[str, float]:
    """CPU time [s] of each process now (user + system; 0 for one that is gone)."""
    out = {}
    for role, p in procs.items():
        try:
            t = p.cpu_times()
            out[role] = t.user + t.system
        except psutil.Error:
            out[role] = float("nan")
    return out


class _Window:
    """One counted window: its arm, system-time edges [s] and CPU times at both edges."""

    def __init__(self, arm: str, procs: dict[str, psutil.Process]) -> None:
        self.arm = arm
        self.procs = procs
        self.t0 = time.time()
        self.cpu0 = _cpu_s(procs)
        self.t1 = self.t0
        self.cpu1: dict[str, float] = {}

    def close(self) -> _Window:
        self.t1 = time.time()
        self.cpu1 = _cpu_s(self.procs)
        return self

    def row(self, stamps_s: np.ndarray) -> dict[str, Any]:
        return window_row(self.arm, self.t0, self.t1, self.cpu0, self.cpu1, stamps_s)


def window_row(arm: str, t0: float, t1: float, cpu0: dict[str, float],
               cpu1: dict[str, float], stamps_s: np.ndarray) -> dict[str, Any]:
    """One window's figures: the samples with a stamp in [t0, t1) (``stamps_s`` sorted,
    system time [s]) per second, the loop's CPU per sample [us] and each process's CPU
    share [% of a core] from its CPU times at the edges [s]."""
    n = int(np.searchsorted(stamps_s, t1) - np.searchsorted(stamps_s, t0))
    span = t1 - t0
    cpu = {r: cpu1[r] - cpu0[r] for r in cpu0}
    loop = sum(cpu[r] for r in LOOP)
    return {"arm": arm, "t0": t0, "t1": t1, "samples": n, "samples_per_s": n / span,
            "loop_cpu_us_per_sample": 1e6 * loop / n if n else float("nan"),
            "cpu_percent": {r: 100 * c / span for r, c in cpu.items()}}


def _wait_started(out: Path, launcher: subprocess.Popen) -> None:
    """Until the plant log says "plant started" (or the launcher failed)."""
    deadline = time.monotonic() + START_TIMEOUT_S
    log = out / "logs" / "plant.log"
    while time.monotonic() < deadline:
        if launcher.poll() is not None:
            raise RuntimeError(f"launcher exited with {launcher.returncode} before the run")
        if log.exists() and "plant started" in log.read_text(encoding="utf-8"):
            return
        time.sleep(0.2)
    raise RuntimeError(f"the plant did not start within {START_TIMEOUT_S:g} s")


def _stack_procs(launcher: subprocess.Popen) -> dict[str, psutil.Process]:
    procs: dict[str, psutil.Process] = {}
    for p in psutil.Process(launcher.pid).children(recursive=True):
        if (role := _role(p)) is not None:
            procs[role] = p
    missing = set(STACK) - set(procs)
    if missing:
        raise RuntimeError(f"not found among the launcher's children: {sorted(missing)}")
    return procs


def _start_viewer(arm: str, out: Path, env: dict[str, str]) -> subprocess.Popen:
    """The arm's viewer against the run in ``out`` (free ports, web mode), or the burner."""
    if arm == "burn":
        return subprocess.Popen([sys.executable, *BURN], env=env)
    return subprocess.Popen(
        [*PREFIX.get(arm, []), sys.executable, "-m", "attitude_view.viewer_node", "--view",
         "web", "--view-grpc-port", str(free_port()), "--view-web-port", str(free_port()),
         "--run", str(out), *ARMS[arm]],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _stop_viewer(viewer: subprocess.Popen) -> None:
    """SIGCONT (a frozen viewer must run to stop), then stop_process."""
    if viewer.poll() is None:
        viewer.send_signal(signal.SIGCONT)
    stop_process(viewer, timeout_s=20.0)


def paired(arms: list[str], cycles: int, on_s: float, off_s: float, settle_s: float,  # noqa: PLR0912  one branch per window phase and method
           quiet_s: float, method: str = "restart") -> dict[str, Any]:
    """One long lockstep run; ``cycles`` times each arm in turn, each on window between two
    off windows. ``method``: ``restart`` starts a viewer for each on window and stops it
    after; ``freeze`` starts each arm's viewer once, stopped (SIGSTOP) outside its on windows
    (SIGCONT): windows can be short, but a frozen viewer stays a matched reader, so only
    arms reading the feed qualify (the recorder's feed publishes to it all along; its cost
    is the restart method's recorder delta). Returns the windows and the per-pair ratios."""
    if method == "freeze" and (bad := [a for a in arms if a != "burn"
                                       and ARMS[a][1] != "recorder"]):
        raise ValueError(f"--method freeze: {bad} read the loop's topics; a frozen reader "
                         "there would load every window")
    tmp = Path(tempfile.mkdtemp(prefix="view_paired_"))
    out = tmp / "run"
    env = stack_env()
    launcher = subprocess.Popen(
        [sys.executable, "-m", "launch_scripts.launcher", "run", "paper", "--duration-s",
         "100000", "--out", str(out), "--quiet", "--no-report"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    windows: list[_Window] = []
    viewer_rss: list[float] = []
    frozen: dict[str, subprocess.Popen] = {}
    try:
        _wait_started(out, launcher)
        procs = _stack_procs(launcher)
        if method == "freeze":
            for arm in arms:
                frozen[arm] = _start_viewer(arm, out, env)
            time.sleep(settle_s + 6.0)   # every viewer up and matched to the feed
            for v in frozen.values():
                v.send_signal(signal.SIGSTOP)
            time.sleep(quiet_s)
        for _cycle in range(cycles):
            for arm in arms:
                w = _Window("off", procs)
                time.sleep(off_s)
                windows.append(w.close())
                viewer = frozen.get(arm) or _start_viewer(arm, out, env)
                if method == "freeze":
                    viewer.send_signal(signal.SIGCONT)
                time.sleep(settle_s)
                if viewer.poll() is not None:
                    raise RuntimeError(f"viewer ({arm}) exited with {viewer.returncode}")
                w = _Window(arm, {**procs, "viewer": psutil.Process(viewer.pid)})
                time.sleep(on_s)
                windows.append(w.close())
                viewer_rss.append(psutil.Process(viewer.pid).memory_info().rss / 2**20)
                if method == "freeze":
                    viewer.send_signal(signal.SIGSTOP)
                else:
                    _stop_viewer(viewer)
                time.sleep(quiet_s)
            if launcher.poll() is not None:
                raise RuntimeError(f"the run ended early (launcher exit {launcher.returncode})")
        windows.append(_Window("off", procs))
        time.sleep(off_s)
        windows[-1].close()
    finally:
        for v in frozen.values():
            _stop_viewer(v)
        if launcher.poll() is None:
            launcher.send_signal(signal.SIGINT)
        try:
            _, err = launcher.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            launcher.kill()
            _, err = launcher.communicate()
    stamps = np.sort(np.fromiter(
        (m.publish_time_ns for m in read_bag(out / "bag", topics=[itf.ATTITUDE.name])),
        dtype=np.int64)) * 1e-9
    rows = [w.row(stamps) for w in windows]
    shutil.rmtree(tmp, ignore_errors=True)
    pairs = pair_ratios(rows)
    return {"windows": rows, "pairs": pairs, "viewer_rss_MiB": viewer_rss,
            "launcher_stderr_tail": err[-2000:] if err else ""}


def pair_ratios(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each on window of ``rows`` (off, on, off, on, ..., off: ``_Window.row``s) against the
    mean of the off windows on either side: throughput and loop-CPU-per-sample ratios, the
    viewer's CPU share and the recorder's CPU share minus the off windows' [% of a core]."""
    if len(rows) % 2 == 0 or any((r["arm"] == "off") != (i % 2 == 0)
                                 for i, r in enumerate(rows)):
        raise ValueError("windows must alternate off, on, off, ..., off")
    pairs = []
    for i in range(1, len(rows) - 1, 2):
        on, both = rows[i], (rows[i - 1], rows[i + 1])
        off_rate = sum(r["samples_per_s"] for r in both) / 2
        off_cpu = sum(r["loop_cpu_us_per_sample"] for r in both) / 2
        off_recorder = sum(r["cpu_percent"]["recorder"] for r in both) / 2
        pairs.append({"arm": on["arm"], "ratio": on["samples_per_s"] / off_rate,
                      "loop_cpu_ratio": on["loop_cpu_us_per_sample"] / off_cpu,
                      "viewer_cpu_percent": on["cpu_percent"]["viewer"],
                      "recorder_cpu_delta_percent": on["cpu_percent"]["recorder"]
                      - off_recorder})
    return pairs


def bootstrap_ci(values: list[float], stat: Any = np.median, n: int = 10000,
                 seed: int = 1) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of ``stat`` over ``values``."""
    rng = np.random.default_rng(seed)
    v = np.asarray(values)
    boot = stat(v[rng.integers(0, len(v), size=(n, len(v)))], axis=1)
    return float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))


def _arm_summary(arms: list[str], pairs: list[dict[str, Any]], lines: list[str]
                 ) -> dict[str, Any]:
    """Per arm: the paired ratios' median, 95 % CI and mean, the loop, viewer and recorder
    CPU; one table row each appended to ``lines``."""
    summary: dict[str, Any] = {}
    for arm in arms:
        p = [x for x in pairs if x["arm"] == arm]
        ratios = [x["ratio"] for x in p]
        lo, hi = bootstrap_ci(ratios)
        vc = [x["viewer_cpu_percent"] for x in p]
        summary[arm] = {"pairs": len(p), "ratio_median": float(np.median(ratios)),
                        "ratio_ci95": [lo, hi], "ratio_mean": float(np.mean(ratios)),
                        "loop_cpu_ratio_median": float(np.median(
                            [x["loop_cpu_ratio"] for x in p])),
                        "viewer_cpu_percent_median": float(np.median(vc)),
                        "recorder_cpu_delta_percent_median": float(np.median(
                            [x["recorder_cpu_delta_percent"] for x in p]))}
        s = summary[arm]
        lines.append(
            f"| {arm} | {len(p)} | **{s['ratio_median']:.3f}** ({lo:.3f}-{hi:.3f}), "
            f"{s['ratio_mean']:.3f}, {min(ratios):.3f}-{max(ratios):.3f} | "
            f"{s['loop_cpu_ratio_median']:.3f} | {s['viewer_cpu_percent_median']:.1f} % "
            f"({min(vc):.1f}-{max(vc):.1f} %) | "
            f"{s['recorder_cpu_delta_percent_median']:+.1f} % |")
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", default="feed,stack",
                    help=f"comma-separated, of {', '.join(ARMS)} (default feed,stack)")
    ap.add_argument("--cycles", type=int, default=12, help="windows per arm (default 12)")
    ap.add_argument("--on-s", type=float, default=8.0, help="on window [s] (default 8)")
    ap.add_argument("--off-s", type=float, default=8.0, help="off window [s] (default 8)")
    ap.add_argument("--settle-s", type=float, default=4.0,
                    help="from a viewer's start to its window [s] (default 4)")
    ap.add_argument("--quiet-s", type=float, default=2.0,
                    help="from a viewer's stop to the next window [s] (default 2)")
    ap.add_argument("--method", choices=("restart", "freeze"), default="restart",
                    help="a viewer started per on window (default) or one per arm, frozen "
                         "outside its windows (feed arms only)")
    ap.add_argument("--quick", action="store_true", help="2 cycles of 4 s windows")
    args = ap.parse_args(argv)
    arms = [a for a in args.arms.split(",") if a]
    if bad := [a for a in arms if a not in ARMS]:
        ap.error(f"--arms: unknown {bad}; known: {', '.join(ARMS)}")
    if args.quick:
        args.cycles, args.on_s, args.off_s = 2, 4.0, 4.0
    load_before = os.getloadavg()
    res = paired(arms, args.cycles, args.on_s, args.off_s, args.settle_s, args.quiet_s,
                 args.method)
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    rows, pairs = res["windows"], res["pairs"]
    offs = [r["samples_per_s"] for r in rows if r["arm"] == "off"]
    lines = [
        "# Live view cost in paired windows of one lockstep run", "",
        f"Run as `python -m bench.view_paired --method {args.method} --arms "
        f"{','.join(arms)} --cycles {args.cycles}` on {when}: {platform.python_version()} "
        f"{platform.platform()}, {psutil.cpu_count()} CPUs (load average "
        f"{load_before[0]:.1f} before, {os.getloadavg()[0]:.1f} after). Paper scenario, "
        "lockstep, recorder on; a viewer (`attitude-view`, nice 10 as `--view` runs it, web "
        "mode, no browser) against the one run, "
        + ("started and stopped for each on window" if args.method == "restart" else
           "one per arm started at first, frozen (SIGSTOP) outside its on windows")
        + f": windows of {args.off_s:g} s off and {args.on_s:g} s on, counted from "
        f"{args.settle_s:g} s after the viewer's start (or SIGCONT), {args.quiet_s:g} s "
        "after its stop not counted. Each on window is compared with the mean of the off "
        "windows on either side. See the module docstring for why.", "",
        "| arm | pairs | throughput on / off: median (95 % CI), mean, range | loop CPU per "
        "sample on / off (median) | viewer CPU (median, range) | recorder CPU on - off "
        "(median) |",
        "|:---|---:|---:|---:|---:|---:|"]
    summary = _arm_summary(arms, pairs, lines)
    lines += ["", f"Off windows alone: {min(offs):.0f}-{max(offs):.0f} samples/s over the "
              f"run (median {np.median(offs):.0f}); viewer RSS at the end of its window "
              f"{min(res['viewer_rss_MiB']):.0f}-{max(res['viewer_rss_MiB']):.0f} MiB.", "",
              "| window | arm | samples/s | loop CPU per sample | viewer CPU | recorder CPU |",
              "|---:|:---|---:|---:|---:|---:|"]
    lines += [f"| {i + 1} | {r['arm']} | {r['samples_per_s']:.0f} | "
              f"{r['loop_cpu_us_per_sample']:.0f} us | "
              + (f"{r['cpu_percent']['viewer']:.1f} %" if "viewer" in r["cpu_percent"]
                 else "-")
              + f" | {r['cpu_percent']['recorder']:.1f} % |" for i, r in enumerate(rows)]
    stem = "view_paired" if args.method == "restart" else f"view_paired_{args.method}"
    write_result(stem, *split_title("\n".join(lines)),
                 {"generated": when, "args": vars(args), "summary": summary, **res},
                 figures=[Figure(f"lockstep throughput, {arm} / off (median of pairs)",
                                 s["ratio_median"], "×") for arm, s in summary.items()],
                 command=f"python -m bench.view_paired --method {args.method}")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
