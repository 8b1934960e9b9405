"""The compiled core engine against Basilisk's own closed loop, measured in the same run.

Four figures (issue 22), each with Basilisk's cost measured beside it (``basilisk_loop``:
spacecraft + extForceTorque + simpleNav + attTrackingError + mrpFeedback, one RK4 step per
10 ms, trials one after the other on one core, build included; the median of three
measurements of ``BSK_TRIALS`` trials taken before, between and after the campaign runs):

* **Scale**: the shipped ``paper_dispersed``, ``--controllers paper``, 10,000 trials, 2
  workers: the whole command's wall × workers / trial-steps (cluster start, imports, the
  kernel's cache load, every trial, manifest; no report). Goal: >= 25× cheaper than
  Basilisk per trial-step.
* **No feature cliff**: the same campaign (1,000 trials) with disturbance torques (constant
  and sinusoid), short-set publication and plant and controller torque limits dispersed,
  against the plain campaign of the same trials: cost per trial-step ratio. Goal: <= 1.3.
* **Iteration**: a 40-trial campaign as a user runs it while iterating on gains
  (``attitude-campaign run paper_dispersed --trials 40 --controllers paper``, report
  included; no ``--workers``: a campaign that small flies in the coordinator) against
  Basilisk's 40 trials on one core. Goal: within Basilisk's time.
* **Memory**: 100,000 trials × 60 s, 2 workers: the coordinator's peak RSS and the wall
  time (no report). Goal: coordinator <= 500 MB.

And where a trial's cost goes (``budget``, in this process, CPU time of ``BUDGET_TRIALS``
trials of each campaign after a warm-up): the worker's per-trial steps one by one (drawing
and checking the trial, its setup, the compiled loop, the result, its manifest record).

The machine is shared (2 cores): every figure is a ratio of two costs measured minutes
apart, and the load average is recorded. Run: ``python -m bench.campaign_kernel
[--quick]`` writes bench/results/campaign_kernel.{md,json}; needs ``make basilisk``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

from bench import basilisk_loop, campaign_bench

TITLE = "Compiled core engine vs Basilisk's closed loop (same run)"
BSK_TRIALS = 10
BUDGET_TRIALS = 200  #: trials timed per campaign by ``budget`` (after 20 of warm-up)
#: the worker's per-trial steps ``budget`` times, in order
BUDGET_PARTS = ("make_trial", "setup", "compiled loop", "result", "record")
GOALS = {"scale_ratio_min": 25.0, "cliff_ratio_max": 1.3, "coordinator_mb_max": 500.0}
FEATURES = {
    "plant.disturbance_constant_N_m": {"uniform": [-0.05, 0.05], "size": 3},
    "plant.disturbance_sin_amplitude_N_m": {"uniform": [0.0, 0.05], "size": 3},
    "plant.disturbance_sin_freq_rad_s": {"uniform": [0.05, 1.0]},
    "plant.shadow_switch_norm": {"choice": [1.0, 1.5]},
    "plant.torque_limit_N_m": {"uniform": [3.0, 10.0]},
    "controller.torque_limit_N_m": {"uniform": [3.0, 10.0]},
}


def campaign_file(folder: Path, features: bool, name: str) -> Path:
    """The shipped paper_dispersed with the paper controller only (and the features)."""
    from attitude_campaign.campaign import resolve_path

    raw = yaml.safe_load(resolve_path("paper_dispersed").read_text(encoding="utf-8"))
    raw["controllers"] = {"paper": {}}
    raw["name"] = name
    if features:
        raw["dispersions"].update(FEATURES)
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False), encoding="utf-8")
    return path


def basilisk(samples: list[dict[str, Any]], trials: int = BSK_TRIALS) -> dict[str, Any]:
    """One more Basilisk measurement (appended to ``samples``)."""
    r = basilisk_loop.measure(trials, 60.0, seed=len(samples) + 1)
    r["load_average"] = list(os.getloadavg())
    samples.append(r)
    print(f"  basilisk: {r['us_per_trial_step']:.1f} us per trial-step", flush=True)
    return r


def budget(path: Path, trials: int = BUDGET_TRIALS, warmup: int = 20) -> dict[str, Any]:
    """CPU time of each per-trial step of the worker (``BUDGET_PARTS``), as
    ``worker.run_trials`` and ``batch.fly`` do them, over ``trials`` trials of campaign file
    ``path`` (``paper`` controller) after ``warmup`` trials (the grid caches filled).

    Returns
    -------
    dict
        ``ms_per_trial`` and ``us_per_trial_step`` per step, ``trial_steps`` per trial.
    """
    import time

    from attitude_campaign import batch, manifest, worker
    from attitude_campaign.campaign import load
    from attitude_campaign.trial import controller_law, make_trial, trial_config
    from attitude_ctrl.paper_law import PaperLaw

    camp = load(path)
    batch.warm()
    fly = batch.compiled_entry(PaperLaw)[0]
    cpu = dict.fromkeys(BUDGET_PARTS, 0.0)
    steps = 0
    for i in range(warmup + trials):
        c = [time.process_time()]
        spec = make_trial(camp.base, camp.parsed, camp.seed, i)
        c.append(time.process_time())
        cfg = trial_config(spec)
        args = batch.prepare(spec, cfg, controller_law("paper", cfg, None), None,  # type: ignore[arg-type]  # a KernelLaw
                             False)
        c.append(time.process_time())
        out = fly(args)
        c.append(time.process_time())
        res = batch.result_of(spec, "paper", cfg, args, out, False)
        c.append(time.process_time())
        manifest.pack(worker.record_of(res, spec, camp.seed, 0.0, "budget"))
        c.append(time.process_time())
        if i >= warmup:
            steps += int(out[0])
            for k, name in enumerate(BUDGET_PARTS):
                cpu[name] += c[k + 1] - c[k]
    return {"trials": trials, "trial_steps": steps / trials,
            "ms_per_trial": {k: v / trials * 1e3 for k, v in cpu.items()},
            "us_per_trial_step": {k: v / steps * 1e6 for k, v in cpu.items()}}


def run_bench(quick: bool = False) -> dict[str, Any]:
    n_scale, n_cliff, n_memory = (2_000, 300, 10_000) if quick else (10_000, 1_000, 100_000)
    bsk: list[dict[str, Any]] = []
    out: dict[str, Any] = {"quick": quick, "load_average_start": list(os.getloadavg())}
    with tempfile.TemporaryDirectory(prefix="campaign_kernel_") as tmp:
        plain = campaign_file(Path(tmp), False, "kernel_plain")
        feat = campaign_file(Path(tmp), True, "kernel_features")
        print("budget: per-trial CPU of the worker's steps", flush=True)
        out["budget"] = {"plain": budget(plain), "features": budget(feat)}
        basilisk(bsk)
        print(f"scale: {n_scale} trials", flush=True)
        out["scale"] = campaign_bench.run_cli(plain, n_scale, workers=2)
        print(f"cliff: {n_cliff} + {n_cliff} trials", flush=True)
        out["cliff_plain"] = campaign_bench.run_cli(plain, n_cliff, workers=2)
        out["cliff_features"] = campaign_bench.run_cli(feat, n_cliff, workers=2)
        basilisk(bsk)
        print("iteration: 40 trials", flush=True)
        out["iteration"] = campaign_bench.run_cli(plain, 40, workers=None, report=True)
        out["iteration_bsk"] = basilisk_loop.measure(40, 60.0, seed=99)
        print(f"memory: {n_memory} trials", flush=True)
        out["memory"] = campaign_bench.run_cli(plain, n_memory, workers=2)
        basilisk(bsk)
    bsk_us = statistics.median(r["us_per_trial_step"] for r in bsk)
    bsk_cpu = statistics.median(r["cpu_us_per_trial_step"] for r in bsk)
    out["basilisk"] = {"samples": bsk, "median_us_per_trial_step": bsk_us,
                       "median_cpu_us_per_trial_step": bsk_cpu}
    for key in ("scale", "cliff_plain", "cliff_features", "memory"):
        r = out[key]
        r["us_per_trial_step_per_core"] = r["wall_s"] * r["workers"] / r["trial_steps"] * 1e6
        r["ratio_to_basilisk"] = bsk_us / r["us_per_trial_step_per_core"]
        r["cpu_us_per_trial_step"] = r["cpu_s"] / r["trial_steps"] * 1e6
        r["cpu_ratio_to_basilisk"] = bsk_cpu / r["cpu_us_per_trial_step"]
    out["cliff_ratio"] = (out["cliff_features"]["us_per_trial_step_per_core"]
                          / out["cliff_plain"]["us_per_trial_step_per_core"])
    out["iteration_ratio"] = out["iteration"]["wall_s"] / out["iteration_bsk"]["wall_s"]
    out["iteration_cpu_ratio"] = out["iteration"]["cpu_s"] / out["iteration_bsk"]["cpu_s"]
    out["load_average_end"] = list(os.getloadavg())
    out["goals"] = GOALS
    return out


def to_markdown(res: dict[str, Any]) -> str:
    b = res["basilisk"]
    s, cp, cf, it, m = (res[k] for k in ("scale", "cliff_plain", "cliff_features",
                                         "iteration", "memory"))
    ib = res["iteration_bsk"]
    spread = ", ".join(f"{r['us_per_trial_step']:.1f}" for r in b["samples"])
    la = ", ".join(f"{x:.1f}" for x in res["load_average_start"] + res["load_average_end"])
    ok = {True: "met", False: "NOT met"}
    lines = [
        "Basilisk's closed loop (spacecraft + extForceTorque + simpleNav + attTrackingError + "
        "mrpFeedback, bsk 2.12.1, one RK4 step per 10 ms, one core, build included): "
        f"**{b['median_us_per_trial_step']:.1f} µs per trial-step** (median of {spread} "
        f"measured before, between and after the campaigns). Shared machine: load average "
        f"{la} (start; end).",
        "",
        "| figure | run | wall [s] | trial-steps | µs per trial-step per core (wall × workers) "
        "| vs Basilisk (wall) | CPU µs per trial-step | vs Basilisk (CPU) | goal (on wall) |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
        f"| scale | paper_dispersed, {s['trials']:,} trials, paper, 2 workers | "
        f"{s['wall_s']:.1f} | {s['trial_steps']:,} | {s['us_per_trial_step_per_core']:.3f} | "
        f"{s['ratio_to_basilisk']:.1f}× cheaper | {s['cpu_us_per_trial_step']:.3f} | "
        f"{s['cpu_ratio_to_basilisk']:.1f}× | ≥ 25×: "
        f"{ok[s['ratio_to_basilisk'] >= GOALS['scale_ratio_min']]} |",
        f"| no feature cliff | {cp['trials']:,} trials plain / with disturbances, short-set "
        f"publication, torque limits | {cp['wall_s']:.1f} / {cf['wall_s']:.1f} | "
        f"{cp['trial_steps']:,} / {cf['trial_steps']:,} | "
        f"{cp['us_per_trial_step_per_core']:.3f} / {cf['us_per_trial_step_per_core']:.3f} "
        f"(ratio {res['cliff_ratio']:.2f}) | {cp['ratio_to_basilisk']:.1f}× / "
        f"{cf['ratio_to_basilisk']:.1f}× | {cp['cpu_us_per_trial_step']:.3f} / "
        f"{cf['cpu_us_per_trial_step']:.3f} | {cp['cpu_ratio_to_basilisk']:.1f}× / "
        f"{cf['cpu_ratio_to_basilisk']:.1f}× | ≤ 1.3: "
        f"{ok[res['cliff_ratio'] <= GOALS['cliff_ratio_max']]} |",
        f"| iteration | 40 trials, whole command with report (in-process) vs Basilisk's 40 "
        f"trials on one core | {it['wall_s']:.1f} vs {ib['wall_s']:.1f} | "
        f"{it['trial_steps']:,} | — | {res['iteration_ratio']:.2f}× Basilisk's time | — | "
        f"CPU {it['cpu_s']:.1f} vs {ib['cpu_s']:.1f} s: {res['iteration_cpu_ratio']:.2f}× | "
        f"≤ 1×: "
        f"{ok[res['iteration_ratio'] <= 1.0]} |",
        f"| memory | {m['trials']:,} trials × 60 s, 2 workers, no report | {m['wall_s']:.1f} | "
        f"{m['trial_steps']:,} | {m['us_per_trial_step_per_core']:.3f} | "
        f"{m['ratio_to_basilisk']:.1f}× cheaper | {m['cpu_us_per_trial_step']:.3f} | "
        f"{m['cpu_ratio_to_basilisk']:.1f}× | coordinator {m['coordinator_peak_mb']:.0f} "
        f"MB ≤ 500: {ok[m['coordinator_peak_mb'] <= GOALS['coordinator_mb_max']]} |",
        "",
        f"Kernel compile / cache load as the campaign printed it: "
        f"{'; '.join(x for x in it.get('stderr_head', []) if 'kernel' in x) or 'n/a'}.",
    ]
    if "budget" in res:
        lines += ["", *budget_markdown(res["budget"])]
    return "\n".join(lines)


def budget_markdown(bud: dict[str, Any]) -> list[str]:
    """The per-trial budget (``budget``) as a table: CPU µs per trial-step and ms per trial
    of each step, plain campaign / with the features."""
    p, f = bud["plain"], bud["features"]
    rows = [f"Where a trial's CPU goes (one process, {p['trials']} trials of each campaign "
            f"after a warm-up, {p['trial_steps']:,.0f} trial-steps a trial): CPU µs per "
            "trial-step (ms per trial), plain / with the features. Not counted: the "
            "processes' start, imports and kernel load, Dask, the coordinator's manifest "
            "and CSV.", "",
            "| step | plain | with features |", "| --- | ---: | ---: |"]
    for name in BUDGET_PARTS:
        rows.append(f"| {name} | {p['us_per_trial_step'][name]:.3f} "
                    f"({p['ms_per_trial'][name]:.2f}) | {f['us_per_trial_step'][name]:.3f} "
                    f"({f['ms_per_trial'][name]:.2f}) |")
    tp = sum(p["us_per_trial_step"].values())
    tf = sum(f["us_per_trial_step"].values())
    rows.append(f"| total | {tp:.3f} | {tf:.3f} (ratio {tf / tp:.2f}) |")
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2,000 / 300 / 10,000 trials")
    ap.add_argument("--print-only", action="store_true", help="print, do not write results")
    args = ap.parse_args(argv)
    res = run_bench(args.quick)
    md = to_markdown(res)
    print(md)
    if not args.print_only:
        from bench.common import Figure, write_result

        write_result("campaign_kernel", TITLE, md, res, figures=[
            Figure("scale: cheaper than Basilisk per trial-step, whole 10,000-trial command",
                   res["scale"]["ratio_to_basilisk"], "×",
                   f">= {GOALS['scale_ratio_min']:g}×"),
            Figure("no feature cliff", res["cliff_ratio"], "×",
                   f"<= {GOALS['cliff_ratio_max']:g}×"),
            Figure("iteration: 40 trials vs Basilisk's on one core", res["iteration_ratio"],
                   "×", "<= 1×"),
            Figure("memory: coordinator peak", res["memory"]["coordinator_peak_mb"], "MB",
                   f"<= {GOALS['coordinator_mb_max']:g} MB")])
    met = (res["scale"]["ratio_to_basilisk"] >= GOALS["scale_ratio_min"]
           and res["cliff_ratio"] <= GOALS["cliff_ratio_max"]
           and res["iteration_ratio"] <= 1.0
           and res["memory"]["coordinator_peak_mb"] <= GOALS["coordinator_mb_max"])
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
