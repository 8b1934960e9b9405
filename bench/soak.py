"""Soak: a long realtime ``paper`` run on its own domain, the memory of every process over
time, and the loop's health (issue #31: RSS slopes ≤ 1 MB/h after the first 5 minutes).

The whole command a user types (``attitude-stack run paper --mode realtime --duration-s
T``), its processes found by their run folder on the command line. Every ``--every-s``
(60 s) the RSS of each of them (the launcher, every node) is sampled from ``/proc``; at the
end a least-squares line through the samples after ``--settle-s`` (300 s) gives each
slope [MB/h]. The loop's health comes from the run itself: stale-torque and late periods
(the plant's closing line), and |e| from the truth over time (the report's series, one point
per minute). Results: ``bench/results/soak.md`` and ``.json``.

Run: ``python -m bench.soak --duration-s 7200`` (a benchmark, not a test: it takes as long
as it says).
"""

from __future__ import annotations

import argparse
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import Figure, write_result

SLOPE_TARGET_MB_H = 1.0
#: the run's processes (the controller's warm standby too: docs/supervision.md)
NODES = ("launcher", "recorder", "reference", "controller", "plant", "controller_standby_1")


def _pids(run_dir: Path, launcher_pid: int) -> dict[str, int]:
    """node -> pid of the run's processes (their params file names the run folder)."""
    out = {"launcher": launcher_pid}
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            cmd = (p / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        for node in NODES[1:]:
            if str(run_dir / "params" / f"{node}.yaml") in cmd:
                out[node] = int(p.name)
    return out


def _rss_mb(pid: int) -> float | None:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    m = re.search(r"^VmRSS:\s+(\d+) kB", text, re.M)
    return int(m.group(1)) / 1024 if m else None


def slope_mb_h(t_s: list[float], rss_mb: list[float], settle_s: float) -> float | None:
    """The least-squares slope [MB/h] of the samples after ``settle_s``; None with fewer
    than three."""
    t, r = np.array(t_s), np.array(rss_mb)
    keep = t >= settle_s
    if keep.sum() < 3:
        return None
    return float(np.polyfit(t[keep] / 3600.0, r[keep], 1)[0])


def run(duration_s: float, every_s: float = 60.0, settle_s: float = 300.0,
        out: Path | None = None) -> dict[str, Any]:
    """Fly the soak and return what it measured."""
    run_dir = out or Path(tempfile.mkdtemp(prefix="soak-")) / "run"
    cmd = [sys.executable, "-m", "launch_scripts.launcher", "run", "paper", "--mode",
           "realtime", "--duration-s", f"{duration_s:g}", "--out", str(run_dir), "--quiet",
           "--no-report"]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    series: dict[str, dict[str, list[float]]] = {n: {"t_s": [], "rss_mb": []} for n in NODES}
    next_at = t0
    try:
        while proc.poll() is None:
            now = time.monotonic()
            if now >= next_at:
                next_at += every_s
                for node, pid in _pids(run_dir, proc.pid).items():
                    if (rss := _rss_mb(pid)) is not None:
                        series[node]["t_s"].append(now - t0)
                        series[node]["rss_mb"].append(rss)
                print(f"soak: {now - t0:7.0f} s " + " ".join(
                    f"{n} {s['rss_mb'][-1]:.1f}" for n, s in series.items() if s["rss_mb"]),
                    file=sys.stderr, flush=True)
            time.sleep(min(1.0, max(0.0, next_at - time.monotonic())))
        _out, err = proc.communicate()
    except BaseException:
        proc.send_signal(signal.SIGINT)
        proc.wait(60)
        raise
    plant_log = (run_dir / "logs" / "plant.log").read_text(errors="replace")
    m = re.search(r"realtime run complete: (\d+) samples, (\d+) stale-torque periods.*?"
                  r"(\d+) late", plant_log)
    e_minutes: list[tuple[float, float]] = []
    try:
        from attitude_log.report import judged_error, load_run

        d = load_run(run_dir / "bag")
        t, e, _tau, _source = judged_error(d)
        norm = np.linalg.norm(e, axis=1)
        for minute in range(int(t[-1] // 60) + 1):
            sel = (t >= 60 * minute) & (t < 60 * (minute + 1))
            if sel.any():
                e_minutes.append((60.0 * minute, float(np.max(norm[sel]))))
    except Exception as exc:  # the soak's memory figures stand without the log's
        print(f"soak: |e| series not read ({exc})", file=sys.stderr)
    return {
        "duration_s": duration_s, "every_s": every_s, "settle_s": settle_s,
        "exit_code": proc.returncode, "stderr_tail": err[-2000:], "run_dir": str(run_dir),
        "rss": series,
        "slopes_mb_h": {n: slope_mb_h(s["t_s"], s["rss_mb"], settle_s)
                        for n, s in series.items()},
        "samples": int(m.group(1)) if m else None,
        "stale_periods": int(m.group(2)) if m else None,
        "late_periods": int(m.group(3)) if m else None,
        "e_norm_max_per_minute": e_minutes,
    }


def to_markdown(r: dict[str, Any]) -> str:
    lines = [f"Realtime `paper` at 100 Hz for {r['duration_s']:g} s on its own domain "
             f"(exit {r['exit_code']}); RSS every {r['every_s']:g} s, slopes fitted after "
             f"{r['settle_s']:g} s.", "",
             "| process | RSS first [MB] | RSS last [MB] | slope [MB/h] | target |",
             "| --- | ---: | ---: | ---: | --- |"]
    for node, s in r["rss"].items():
        if not s["rss_mb"]:
            continue
        slope = r["slopes_mb_h"][node]
        verdict = "—" if slope is None else ("met" if slope <= SLOPE_TARGET_MB_H else "MISSED")
        lines.append(f"| {node} | {s['rss_mb'][0]:.1f} | {s['rss_mb'][-1]:.1f} | "
                     f"{'—' if slope is None else f'{slope:+.2f}'} | ≤ {SLOPE_TARGET_MB_H:g} "
                     f"MB/h: {verdict} |")
    lines += ["", f"Samples {r['samples']}, stale-torque periods {r['stale_periods']}, late "
                  f"answers {r['late_periods']}."]
    if r["e_norm_max_per_minute"]:
        tail = r["e_norm_max_per_minute"][-1]
        lines.append(f"|e| (truth), largest per minute: first minute "
                     f"{r['e_norm_max_per_minute'][0][1]:.3g}, last minute {tail[1]:.3g}.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=7200.0, help="run length [s]")
    parser.add_argument("--every-s", type=float, default=60.0, help="RSS sample period [s]")
    parser.add_argument("--settle-s", type=float, default=300.0,
                        help="samples before this are left out of the slopes [s]")
    parser.add_argument("--quick", action="store_true", help="a 10-minute soak")
    args = parser.parse_args(argv)
    duration = 600.0 if args.quick else args.duration_s
    r = run(duration, args.every_s, min(args.settle_s, duration / 2))
    md = to_markdown(r)
    print(md, flush=True)
    write_result("soak", "Soak: memory and loop health over a long realtime run", md, r,
                 figures=[Figure(f"{n} RSS slope", r["slopes_mb_h"][n], "MB/h",
                                 f"<= {SLOPE_TARGET_MB_H:g} MB/h") for n in NODES
                          if r["rss"][n]["rss_mb"]],
                 command=f"python -m bench.soak --duration-s {duration:g}")
    slopes = [v for v in r["slopes_mb_h"].values() if v is not None]
    return 0 if r["exit_code"] == 0 and all(v <= SLOPE_TARGET_MB_H for v in slopes) else 1


if __name__ == "__main__":
    raise SystemExit(main())
