"""Campaign throughput: 1,000 and 10,000 trials through ``attitude-campaign`` on Dask.

The shipped ``paper_dispersed`` campaign with the paper controller only and the rate fixed
at 100 Hz (60 s, RK4 with 4 substeps: 6,001 samples per trial; inertia, attitude, rate,
MRP noise and transport delay dispersed), run by the real command in its own process with
the embedded cluster (one single-threaded worker per core). Measured: the command's wall
time from start to exit (cluster start and stop, import, every trial, manifest and CSV; no
report), per trial-step; the coordinator's peak RSS (the command's process alone, sampled
every 20 ms with psutil) and the workers' peak RSS. Goals (issue 12): 1,000 trials <= 15 s
on this 2-core machine (< 2 µs per trial-step); coordinator <= 500 MB at 10,000 trials;
time linear in the number of trials. The growth and memory pair (1,000 and 10,000 trials)
flies 2 s trials, so that it measures what the coordinator does per trial (submit, receive,
write a line) without ten times the hour of the 60 s trials.

Run: ``python -m bench.campaign_bench [--engine core|scalar] [--trials 1000,10000]
[--growth-duration 2]`` writes bench/results/campaign.{md,json}; ``run_all`` calls
``write_results`` (1,000 trials of 60 s, then 1,000 and 10,000 of 2 s).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil
import yaml

REPO = Path(__file__).resolve().parent.parent
TITLE = "Campaign throughput (attitude-campaign, embedded Dask cluster)"
GOAL_1000_S = 15.0
GOAL_COORDINATOR_MB = 500.0
DURATION_S = 60.0
RATE_HZ = 100.0
GROWTH_DURATION_S = 2.0  #: trials of the 1,000 vs 10,000 growth and memory pair [s]


def bench_campaign(folder: Path, duration_s: float = DURATION_S) -> Path:
    """The shipped campaign, paper controller, 100 Hz, as a file in ``folder``."""
    from attitude_campaign.campaign import resolve_path

    raw = yaml.safe_load(resolve_path("paper_dispersed").read_text(encoding="utf-8"))
    raw["overrides"] = {"duration_s": duration_s, "rate_hz": RATE_HZ}
    raw["dispersions"].pop("rate_hz", None)
    raw["controllers"] = {"paper": {}}
    raw["name"] = "campaign_bench"
    path = folder / "campaign_bench.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False), encoding="utf-8")
    return path


def run_cli(camp: Path, trials: int, engine: str = "core", workers: int | None = None,
            report: bool = False) -> dict[str, Any]:
    """``attitude-campaign run CAMP --trials N`` in its own process: its wall time (start to
    exit), the CPU time of it and its worker processes (getrusage of the waited-for
    children), the coordinator's and the workers' peak RSS (psutil, every 20 ms), the
    manifest's counts and trial-steps, and the first stderr lines (the kernel's line)."""
    with tempfile.TemporaryDirectory(prefix="campaign_bench_") as tmp:
        out = Path(tmp) / "results"
        cmd = [sys.executable, "-m", "attitude_campaign.cli", "run", str(camp), "--trials",
               str(trials), "--out", str(out), "--engine", engine]
        cmd += [] if report else ["--no-report", "--quiet"]
        if workers is not None:
            cmd += ["--workers", str(workers)]
        peak_coord = 0
        peak_workers = 0
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        with subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) as proc:
            ps = psutil.Process(proc.pid)
            while proc.poll() is None:
                try:
                    peak_coord = max(peak_coord, ps.memory_info().rss)
                    for ch in ps.children(recursive=True):
                        peak_workers = max(peak_workers, ch.memory_info().rss)
                except psutil.Error:
                    pass
                time.sleep(0.02)
            _, stderr = proc.communicate()
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode != 0:
            raise RuntimeError(f"attitude-campaign failed ({proc.returncode}):\n{stderr}")
        lines = (out / "manifest.jsonl").read_text(encoding="utf-8").splitlines()
        recs = [json.loads(x) for x in lines]
        counts = {s: sum(r["status"] == s for r in recs) for s in ("ok", "diverged", "failed")}
        samples = sum(int(r["metrics"].get("samples", 0)) for r in recs)
        trial_wall = sum(float(r["wall_s"]) for r in recs)
        summary_line = next((x for x in stderr.splitlines() if "written in" in x), "")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"trials": trials, "engine": engine, "wall_s": wall, "counts": counts,
            "cpu_s": cpu,
            "trial_steps": samples, "us_per_trial_step": wall / max(samples, 1) * 1e6,
            "worker_busy_s": trial_wall,
            "coordinator_peak_mb": peak_coord / 2**20,
            "worker_peak_mb": peak_workers / 2**20,
            "workers": workers or os.cpu_count(), "summary": summary_line.strip(),
            "stderr_head": stderr.splitlines()[:3]}


def run_one(trials: int, engine: str, workers: int | None,
            duration_s: float = DURATION_S) -> dict[str, Any]:
    """One campaign of ``trials`` (this bench's campaign) through the CLI."""
    with tempfile.TemporaryDirectory(prefix="campaign_bench_") as tmp:
        res = run_cli(bench_campaign(Path(tmp), duration_s), trials, engine, workers)
    return dict(res, duration_s=duration_s)


def run_bench(trials: tuple[int, ...] = (1000, 10000), engine: str = "core",
              workers: int | None = None, duration_s: float = DURATION_S,
              growth_duration_s: float | None = None) -> dict[str, Any]:
    """``trials`` campaigns of ``duration_s`` trials; with ``growth_duration_s`` the sizes
    after the first run with trials that short (the growth and memory of 10,000 trials
    without 10x the hour)."""
    rows = [run_one(n, engine, workers,
                    duration_s if i == 0 or growth_duration_s is None else growth_duration_s)
            for i, n in enumerate(trials)]
    if growth_duration_s is not None and len(trials) > 1:
        rows.insert(1, run_one(trials[0], engine, workers, growth_duration_s))
    out: dict[str, Any] = {"rows": rows, "goal_1000_s": GOAL_1000_S,
                           "goal_coordinator_mb": GOAL_COORDINATOR_MB,
                           "load_average": list(os.getloadavg())}
    same = [r for r in rows if r["duration_s"] == rows[-1]["duration_s"]]
    if len(same) >= 2:
        a, b = same[0], same[-1]
        out["growth"] = {"trials_ratio": b["trials"] / a["trials"],
                         "wall_ratio": b["wall_s"] / a["wall_s"], "duration_s": b["duration_s"]}
    return out


def to_markdown(res: dict[str, Any]) -> str:
    lines = [
        "The shipped `paper_dispersed` campaign, paper controller, rate fixed at 100 Hz "
        "(RK4, 4 substeps), through `attitude-campaign run` with "
        "the embedded cluster; wall time from the command's start to its exit (cluster start "
        "included, no report). Load average at the end: "
        + ", ".join(f"{x:.1f}" for x in res["load_average"]) + ".",
        "",
        "| trials | s per trial | engine | workers | wall [s] | µs per trial-step "
        "| ok / diverged / failed | coordinator peak RSS [MB] | worker peak RSS [MB] |",
        "| ---: | ---: | --- | ---: | ---: | ---: | --- | ---: | ---: |",
    ]
    for r in res["rows"]:
        c = r["counts"]
        lines.append(f"| {r['trials']:,} | {r['duration_s']:g} | {r['engine']} | {r['workers']} | "
                     f"{r['wall_s']:.1f} | "
                     f"{r['us_per_trial_step']:.2f} | {c['ok']} / {c['diverged']} / "
                     f"{c['failed']} | {r['coordinator_peak_mb']:.0f} | "
                     f"{r['worker_peak_mb']:.0f} |")
    lines.append("")
    first = next((r for r in res["rows"]
                  if r["trials"] == 1000 and r["duration_s"] == DURATION_S), None)
    if first is not None:
        met = first["wall_s"] <= res["goal_1000_s"]
        lines.append(f"Goal: 1,000 trials in <= {res['goal_1000_s']:g} s: "
                     f"{'met' if met else 'NOT met'} ({first['wall_s']:.1f} s, "
                     f"{first['engine']} engine).")
    big = max(res["rows"], key=lambda r: r["trials"])
    met = big["coordinator_peak_mb"] <= res["goal_coordinator_mb"]
    lines.append(f"Goal: coordinator <= {res['goal_coordinator_mb']:g} MB at "
                 f"{big['trials']:,} trials: {'met' if met else 'NOT met'} "
                 f"({big['coordinator_peak_mb']:.0f} MB).")
    if "growth" in res:
        g = res["growth"]
        lines.append(f"Growth (trials of {g['duration_s']:g} s): {g['trials_ratio']:g}x the "
                     f"trials took {g['wall_ratio']:.2f}x the wall time.")
    return "\n".join(lines)


def write_results(write: Any, info: dict[str, Any]) -> None:
    """Run and write bench/results/campaign.{md,json} with run_all's writer."""
    t0 = time.perf_counter()
    res = run_bench(growth_duration_s=GROWTH_DURATION_S)
    md = to_markdown(res)
    print(md, flush=True)
    write("campaign", TITLE, md, res, info)
    print(f"[campaign bench: {time.perf_counter() - t0:.0f} s]", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engine", choices=("core", "scalar"), default="core")
    ap.add_argument("--trials", default="1000,10000", help="comma-separated campaign sizes")
    ap.add_argument("--workers", type=int, help="default: one per core")
    ap.add_argument("--duration", type=float, default=DURATION_S, help="s per trial")
    ap.add_argument("--growth-duration", type=float, help="s per trial of the sizes after "
                    "the first (and of a repeat of the first size): growth and memory")
    ap.add_argument("--print-only", action="store_true", help="print, do not write results")
    args = ap.parse_args(argv)
    res = run_bench(tuple(int(x) for x in args.trials.split(",")), args.engine, args.workers,
                    args.duration, args.growth_duration)
    md = to_markdown(res)
    print(md)
    if not args.print_only:
        from bench.common import machine, write_result

        write_result("campaign", TITLE, md, res, machine())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
