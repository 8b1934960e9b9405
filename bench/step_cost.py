"""Median cost of one controller step and one plant control period (µs).

Targets (issue 3): controller step ≤ 30 µs, plant period with RK4 and 4 substeps ≤ 60 µs.
Inputs are those of a real closed-loop run of the paper's scenario at 100 Hz, so every
branch taken is the normal one. Run: ``python -m bench.step_cost`` (prints markdown).
"""

from __future__ import annotations

import gc
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from attitude_ctrl.controller import ControllerParams
from attitude_ctrl.paper_law import paper_controller
from attitude_ctrl.reference import PaperTrajectory
from sim_plant.plant import PlantParams, RigidBodyPlant

TARGETS_US = {"controller_step": 30.0, "plant_period_rk4_4": 60.0}


def _time_calls(fn: Callable[[int], Any], n: int) -> list[float]:
    """Wall time [µs] of fn(i) for i in range(n), one perf_counter_ns pair per call."""
    out = []
    clock = time.perf_counter_ns
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for i in range(n):
            t0 = clock()
            fn(i)
            out.append((clock() - t0) * 1e-3)
    finally:
        if gc_was:
            gc.enable()
    return out


def _summary(samples: list[float]) -> dict[str, float]:
    s = sorted(samples)
    return {
        "median_us": statistics.median(s),
        "p10_us": s[len(s) // 10],
        "p90_us": s[(9 * len(s)) // 10],
        "n": len(s),
    }


def run(n: int = 20000) -> dict[str, dict[str, float]]:
    """Measure every cost; returns {name: {median_us, p10_us, p90_us, n}}."""
    traj = PaperTrajectory()
    period_ns = 10_000_000
    # recorded inputs of a real closed loop (measurements, references, torques)
    plant = RigidBodyPlant()
    ctrl = paper_controller()
    meas, refs, taus = [], [], []
    for i in range(n):
        r = traj.sample(i * period_ns * 1e-9)
        m = plant.measurement()
        tau, _ = ctrl.step(i * period_ns, m, r)
        meas.append(m)
        refs.append(r)
        taus.append(tau)
        plant.step(tau, period_ns * 1e-9)

    results: dict[str, dict[str, float]] = {}
    for disc in ("foh", "zoh"):
        c = paper_controller(ControllerParams(discretization=disc))
        name = "controller_step" if disc == "foh" else "controller_step_zoh"
        results[name] = _summary(
            _time_calls(lambda i, c=c: c.step(i * period_ns, meas[i], refs[i]), n)
        )
    for substeps in (4, 1):
        p = RigidBodyPlant(PlantParams(substeps=substeps))
        results[f"plant_period_rk4_{substeps}"] = _summary(
            _time_calls(lambda i, p=p: p.step(taus[i], 0.01), n)
        )
    pdop = RigidBodyPlant(PlantParams(integrator="dop853"))
    results["plant_period_dop853"] = _summary(
        _time_calls(lambda i: pdop.step(taus[i], 0.01), max(200, n // 50))
    )
    results["reference_sample_paper"] = _summary(
        _time_calls(lambda i: traj.sample(i * 0.01), n)
    )
    return results


def to_markdown(results: dict[str, dict[str, float]]) -> str:
    """Results as a markdown table with the targets."""
    lines = [
        "| operation | median [µs] | p10 [µs] | p90 [µs] | target [µs] | n |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, r in results.items():
        target = TARGETS_US.get(name)
        if target is None:
            tgt = "—"
        else:
            tgt = f"≤ {target:g} ({'met' if r['median_us'] <= target else 'MISSED'})"
        lines.append(
            f"| {name} | {r['median_us']:.1f} | {r['p10_us']:.1f} | {r['p90_us']:.1f} | "
            f"{tgt} | {int(r['n'])} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    print(to_markdown(run()))
