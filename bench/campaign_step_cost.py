"""Cost per trial-step of the campaign ``core`` engine against batch size, beside the scalar loop.

A trial-step is one sample of one trial: the controller step, the loop rules and one
control period of the plant (4 RK4 substeps). Trials are the paper scenario at 100 Hz with
dispersed inertia, initial attitude and rate, MRP noise and transport delay (0-2 samples),
the same for every engine. For each batch size the batch goes once through
``attitude_campaign.batch.run_batch`` (setup included: resolving each trial, the per-stamp
reference maps); the scalar loop (``trial.run_scalar``) flies single trials. Both wall and
CPU time (``time.process_time``) are reported, with the load average: other work on this
2-core machine stretches wall time, CPU time much less. The issue's goal, 1,000 trials of
60 s at 100 Hz in <= 15 s on 2 workers, is < ~2 µs per trial-step per core at batch 1000.

Usage: ``python bench/campaign_step_cost.py [--quick]`` writes
``bench/results/campaign_core.md`` and ``.json``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from attitude_campaign.batch import run_batch
from attitude_campaign.dispersions import parse_dispersions
from attitude_campaign.trial import make_trial, run_scalar
from launch_scripts.scenario import resolve_path

RESULTS = Path(__file__).resolve().parent / "results"
GOAL_US = 2.0  # per trial-step per core at batch 1000 (the 15 s goal)
DISPERSIONS = {
    "plant.J_B": {"inertia": {"principal": [[18, 22], [15, 19], [13, 17]],
                              "rotation": "uniform"}},
    "plant.sigma0": {"so3_uniform": {}},
    "plant.omega0": {"uniform": [-0.05, 0.05], "size": 3},
    "plant.noise_std": {"uniform": [0.0, 1e-4]},
    "transport_delay_samples": {"choice": [0, 1, 2]},
}


def trials(n: int, duration_s: float) -> list[Any]:
    """n dispersed paper trials of duration_s [s] at 100 Hz (checked by the loader)."""
    base = yaml.safe_load(resolve_path("paper").read_text(encoding="utf-8"))
    base["duration_s"] = duration_s
    ds = parse_dispersions(DISPERSIONS)
    return [make_trial(base, ds, 20261216, i) for i in range(n)]


def _timed(fn: Any) -> tuple[Any, float, float]:
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def run(quick: bool = False) -> dict[str, Any]:
    """Measure; returns the rows of the table and the projection to the issue's campaign."""
    duration = 5.0 if quick else 10.0
    sizes = (1, 10, 100, 250, 500, 1000)
    specs = trials(max(sizes), duration)
    steps = round(duration * 100) + 1
    rows: list[dict[str, Any]] = []
    load0 = os.getloadavg()[0]
    for controller in ("paper", "known_inertia", "mrp_feedback"):
        for B in (sizes if controller == "paper" else (1000,)):
            stats: dict[str, Any] = {}
            res, wall, cpu = _timed(lambda B=B, c=controller, st=stats: run_batch(
                specs[:B], c, stats=st))
            assert stats["vectorized"] == B, stats
            n_ok = sum(r.status == "ok" for r in res)
            rows.append({"engine": "core", "controller": controller, "batch": B,
                         "trial_steps": B * steps, "wall_s": wall, "cpu_s": cpu,
                         "wall_us": wall / (B * steps) * 1e6,
                         "cpu_us": cpu / (B * steps) * 1e6, "ok": n_ok})
        n_scalar = 2 if quick else 4
        res, wall, cpu = _timed(lambda c=controller, k=n_scalar: [run_scalar(s, c)
                                                                   for s in specs[:k]])
        rows.append({"engine": "scalar", "controller": controller, "batch": 1,
                     "trial_steps": n_scalar * steps, "wall_s": wall, "cpu_s": cpu,
                     "wall_us": wall / (n_scalar * steps) * 1e6,
                     "cpu_us": cpu / (n_scalar * steps) * 1e6,
                     "ok": sum(r.status == "ok" for r in res)})
    # the trials' own setup: make_trial with the loader's checks
    _, _wall, cpu_mk = _timed(lambda: trials(200, duration))
    # batch 1000 at two durations: the per-step slope and the per-batch setup
    big = next(r for r in rows if r["engine"] == "core" and r["controller"] == "paper"
               and r["batch"] == 1000)
    short = trials(1000, 2.0)
    _, _wall, cpu_short = _timed(lambda: run_batch(short, "paper"))
    slope_us = (big["cpu_s"] - cpu_short) / (1000 * (steps - 201)) * 1e6
    setup_s = cpu_short - slope_us * 1e-6 * 1000 * 201
    campaign_steps = 1000 * 6001
    engine_s = setup_s + slope_us * 1e-6 * campaign_steps
    projected = {"cpu_us_per_trial_step": slope_us, "setup_s_per_1000": setup_s,
                 "cpu_us_per_trial_step_60s": engine_s / campaign_steps * 1e6,
                 "core_s_one_core": engine_s, "core_s_two_workers": engine_s / 2,
                 "make_trial_ms": cpu_mk / 200 * 1e3,
                 "make_trial_s_two_workers": cpu_mk / 200 * 1000 / 2,
                 "goal_us": GOAL_US,
                 "met": engine_s / campaign_steps * 1e6 <= GOAL_US}
    return {"duration_s": duration, "rate_hz": 100.0, "substeps": 4, "rows": rows,
            "projection": projected, "load_average_1min": [load0, os.getloadavg()[0]]}


def to_markdown(res: dict[str, Any]) -> str:
    """The table and the projection."""
    lines = [
        f"Paper scenario, {res['duration_s']:g} s at {res['rate_hz']:g} Hz, "
        f"{res['substeps']} RK4 substeps, dispersed inertia / attitude / rate / noise / delay. "
        f"Load average (1 min) {res['load_average_1min'][0]:.1f} before, "
        f"{res['load_average_1min'][1]:.1f} after (2 cores): wall time includes other work, "
        "CPU time is this process's.",
        "",
        "| engine | controller | batch | trial-steps | wall [s] | CPU [s] | wall / trial-step "
        "[µs] | CPU / trial-step [µs] | ok |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in res["rows"]:
        lines.append(f"| {r['engine']} | {r['controller']} | {r['batch']} | {r['trial_steps']} "
                     f"| {r['wall_s']:.2f} | {r['cpu_s']:.2f} | {r['wall_us']:.2f} | "
                     f"{r['cpu_us']:.2f} | {r['ok']} |")
    p = res["projection"]
    lines += [
        "",
        "Batch rows include each batch's setup (resolving the trials, the reference maps); the "
        "scalar rows fly trials one by one in the stack's in-process loop.",
        "",
        f"Batch 1000 flown again for 2 s separates the loop from the setup: "
        f"{p['cpu_us_per_trial_step']:.2f} µs CPU per trial-step plus {p['setup_s_per_1000']:.2f}"
        f" s per 1000 trials. Projection to the issue's campaign (1,000 paper trials x 60 s x "
        f"100 Hz = 6.0 M trial-steps): {p['cpu_us_per_trial_step_60s']:.2f} µs per trial-step, "
        f"{p['core_s_one_core']:.1f} s of engine CPU time on one core, "
        f"{p['core_s_two_workers']:.1f} s on two workers (goal <= {p['goal_us']:g} µs: "
        f"{'met' if p['met'] else 'NOT met'}); making the trials with the scenario loader's "
        f"checks costs {p['make_trial_ms']:.1f} ms each, {p['make_trial_s_two_workers']:.1f} s "
        f"on two workers. Cluster start and the coordinator are the runner's "
        f"(bench/results/campaign.md).",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Measure, print and write bench/results/campaign_core.{md,json}; 1 if the goal is
    missed."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="5 s trials instead of 10 s")
    args = ap.parse_args(argv)
    res = run(quick=args.quick)
    md = to_markdown(res)
    print(md, flush=True)
    info = {"python": sys.version.split()[0], "numpy": np.__version__,
            "platform": platform.platform(), "cpu_count": os.cpu_count(),
            "utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")}
    RESULTS.mkdir(parents=True, exist_ok=True)
    header = (f"# Campaign core engine: cost per trial-step\n\nGenerated by `python "
              f"bench/campaign_step_cost.py` on {info['utc']}: Python {info['python']}, numpy "
              f"{info['numpy']}, {info['platform']}, {info['cpu_count']} CPUs.\n\n")
    for name, text in (("campaign_core.md", header + md + "\n"),
                       ("campaign_core.json", json.dumps({"machine": info, **res}, indent=2)
                        + "\n")):
        tmp = RESULTS / f"{name}.tmp"
        with tmp.open("w", encoding="utf-8") as f:
            f.write(text)
        tmp.replace(RESULTS / name)
    return 0 if res["projection"]["met"] else 1


if __name__ == "__main__":
    sys.exit(main())
