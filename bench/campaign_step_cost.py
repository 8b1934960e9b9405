"""Cost per trial-step of the compiled ``core`` engine per controller, beside the scalar loop
and Basilisk's closed loop measured in the same run (one core, in this process).

A trial-step is one sample of one trial: the controller step, the loop rules and one
control period of the plant (4 RK4 substeps). Trials are the paper scenario at 100 Hz with
dispersed inertia, initial attitude and rate, MRP noise and transport delay (0-2 samples),
the same for every engine. The compiled engine (``attitude_campaign.batch.run_batch``: one
numba call per trial, setup included: resolving each trial, the noise, the metrics) flies
``n`` trials per controller after its kernel was loaded (``warm``, the first-use time is
reported); the scalar loop (``trial.run_scalar``: the same kernels as Python) flies two;
Basilisk (``bench.basilisk_loop``) flies ten. Wall and CPU time (``time.process_time``) are
reported with the load average: other work on this 2-core machine stretches wall time, CPU
time much less.

Usage: ``python -m bench.campaign_step_cost [--quick]`` writes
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

from attitude_campaign import batch
from attitude_campaign.batch import run_batch
from attitude_campaign.dispersions import parse_dispersions
from attitude_campaign.trial import make_trial, run_scalar
from bench import basilisk_loop
from launch_scripts.scenario import resolve_path

RESULTS = Path(__file__).resolve().parent / "results"
GOAL_RATIO = 25.0  # compiled engine vs Basilisk per trial-step (issue 22's scale goal)
DISPERSIONS = {
    "plant.J_B": {"inertia": {"principal": [[18, 22], [15, 19], [13, 17]],
                              "rotation": "uniform"}},
    "plant.sigma0": {"so3_uniform": {}},
    "plant.omega0": {"uniform": [-0.05, 0.05], "size": 3},
    "plant.noise_std": {"uniform": [0.0, 1e-4]},
    "transport_delay_samples": {"choice": [0, 1, 2]},
}
CONTROLLERS = ("paper", "known_inertia", "nominal_inertia", "mrp_feedback")
OPTIONS: dict[str, Any] = {
    "nominal_inertia": {"nominal_inertia_B": [20.0, 1.2, 0.9, 1.2, 17.0, 1.4, 0.9, 1.4, 15.0]},
    "mrp_feedback": {"mrp_feedback": {"K": 10.0, "P": 20.0, "gyro_noise_std_rad_s": 1e-4}},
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
    """Measure every row (module docstring)."""
    load0 = os.getloadavg()[0]
    duration = 20.0 if quick else 60.0
    n = 40 if quick else 200
    specs = trials(n, duration)
    info = batch.warm()
    rows = []
    for controller in CONTROLLERS:
        res, wall, cpu = _timed(lambda c=controller: run_batch(specs, c,
                                                               options=OPTIONS.get(c)))
        steps = sum(r.metrics.get("samples", 0) for r in res)
        rows.append({"engine": "core (compiled)", "controller": controller, "trials": n,
                     "trial_steps": steps, "wall_s": wall, "cpu_s": cpu,
                     "wall_us": wall / steps * 1e6, "cpu_us": cpu / steps * 1e6,
                     "ok": sum(r.status == "ok" for r in res)})
    for controller in ("paper", "mrp_feedback"):
        res, wall, cpu = _timed(lambda c=controller: [
            run_scalar(s, c, options=OPTIONS.get(c)) for s in specs[:2]])
        steps = sum(r.metrics.get("samples", 0) for r in res)
        rows.append({"engine": "scalar (kernels as Python)", "controller": controller,
                     "trials": 2, "trial_steps": steps, "wall_s": wall, "cpu_s": cpu,
                     "wall_us": wall / steps * 1e6, "cpu_us": cpu / steps * 1e6,
                     "ok": sum(r.status == "ok" for r in res)})
    b = basilisk_loop.measure(10, duration)
    rows.append({"engine": "Basilisk closed loop", "controller": "mrpFeedback", "trials": 10,
                 "trial_steps": b["trial_steps"], "wall_s": b["wall_s"], "cpu_s": b["cpu_s"],
                 "wall_us": b["us_per_trial_step"], "cpu_us": b["cpu_us_per_trial_step"],
                 "ok": 10})
    paper = rows[0]
    return {"duration_s": duration, "rate_hz": 100.0, "substeps": 4, "rows": rows,
            "compile": info, "ratio_cpu": b["cpu_us_per_trial_step"] / paper["cpu_us"],
            "ratio_wall": b["us_per_trial_step"] / paper["wall_us"], "goal_ratio": GOAL_RATIO,
            "load_average_1min": [load0, os.getloadavg()[0]]}


def to_markdown(res: dict[str, Any]) -> str:
    """The table and the ratio to Basilisk."""
    c = res["compile"]
    lines = [
        f"Paper scenario, {res['duration_s']:g} s at {res['rate_hz']:g} Hz, "
        f"{res['substeps']} RK4 substeps, dispersed inertia / attitude / rate / noise / delay, "
        f"one core in one process. Load average (1 min) {res['load_average_1min'][0]:.1f} "
        f"before, {res['load_average_1min'][1]:.1f} after (2 cores): wall time includes other "
        "work, CPU time is this process's. Kernel first use in this process: "
        f"{c['source']} in {c['seconds']:.1f} s.",
        "",
        "| engine | controller | trials | trial-steps | wall [s] | CPU [s] | wall / trial-step "
        "[µs] | CPU / trial-step [µs] | ok |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in res["rows"]:
        lines.append(f"| {r['engine']} | {r['controller']} | {r['trials']} | "
                     f"{r['trial_steps']} | {r['wall_s']:.2f} | {r['cpu_s']:.2f} | "
                     f"{r['wall_us']:.3f} | {r['cpu_us']:.3f} | {r['ok']} |")
    lines += [
        "",
        f"The compiled engine (paper) per trial-step is {res['ratio_cpu']:.1f}× cheaper than "
        f"Basilisk's closed loop in CPU time ({res['ratio_wall']:.1f}× in wall time), in this "
        f"process, setup and metrics included (goal of the whole campaign command: ≥ "
        f"{res['goal_ratio']:g}×, bench/results/campaign_kernel.md).",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Measure, print and write bench/results/campaign_core.{md,json}; 1 if the goal is
    missed."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="40 trials of 20 s instead of 200 of 60 s")
    args = ap.parse_args(argv)
    res = run(quick=args.quick)
    md = to_markdown(res)
    print(md, flush=True)
    info = {"python": sys.version.split()[0], "numpy": np.__version__,
            "platform": platform.platform(), "cpu_count": os.cpu_count(),
            "utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")}
    RESULTS.mkdir(parents=True, exist_ok=True)
    header = (f"# Campaign core engine (compiled): cost per trial-step\n\nGenerated by `python "
              f"bench/campaign_step_cost.py` on {info['utc']}: Python {info['python']}, numpy "
              f"{info['numpy']}, {info['platform']}, {info['cpu_count']} CPUs.\n\n")
    for name, text in (("campaign_core.md", header + md + "\n"),
                       ("campaign_core.json", json.dumps({"machine": info, **res}, indent=2)
                        + "\n")):
        tmp = RESULTS / f"{name}.tmp"
        with tmp.open("w", encoding="utf-8") as f:
            f.write(text)
        tmp.replace(RESULTS / name)
    return 0 if res["ratio_cpu"] >= GOAL_RATIO else 1


if __name__ == "__main__":
    sys.exit(main())
