"""Fidelity of the sampled loop vs the continuous-time solution, across rates and delays.

Paper scenario, 60 s. For each control rate (20 ... 1000 Hz) and transport delay (0 or 1
sample), the sampled-data loop (controller + RK4 plant, torque held over each period) is
compared at the samples with a tight continuous-time solve_ivp (DOP853, rtol 1e-10):

* ``e_rms_rel``: RMS over the samples of |e_s − e_c|, divided by RMS |e_c|;
* ``theta_rel``: |θ̂_s(60 s) − θ̂_c(60 s)| / |θ̂_c(60 s)|;
* ``bounded``: |e| ≤ 10 throughout (else the time it left the bound).

Variants: the chosen FOH filter + trapezoidal eq. 30 integrals, the plain ZOH filter
(baseline) and FOH + rectangular integrals. A second table runs 400 s (e → 0, θ̂4..6 →
J12, J13, J23). Run: ``python -m bench.fidelity`` (prints markdown).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from attitude_ctrl.controller import ControllerParams
from attitude_ctrl.reference import PaperTrajectory
from sim_plant.closed_loop import continuous_closed_loop, run_sampled

RATES_HZ = (20, 50, 100, 200, 500, 1000)
DELAYS = (0, 1)
DURATION_S = 60.0
VARIANTS: dict[str, dict[str, str]] = {
    "foh_trapezoid": {"discretization": "foh", "integration": "trapezoid"},
    "zoh_trapezoid": {"discretization": "zoh", "integration": "trapezoid"},
    "foh_rectangular": {"discretization": "foh", "integration": "rectangular"},
}
THETA_TRUE_OFFDIAG = (1.2, 0.9, 1.4)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(x * x, axis=1))))


def fidelity_table(progress: bool = True) -> dict[str, Any]:
    """All rates × delays × variants against one continuous-time reference."""
    traj = PaperTrajectory()
    t0 = time.perf_counter()
    t_ref = np.arange(round(DURATION_S * 1000) + 1) / 1000.0
    cont = continuous_closed_loop(traj, t_ref, ControllerParams(), rtol=1e-10, atol=1e-12)
    t_cont = time.perf_counter() - t0
    if progress:
        print(f"continuous reference: {t_cont:.1f} s", flush=True)
    rows = []
    for rate in RATES_HZ:
        stride = 1000 // rate
        e_c = cont["e"][::stride]
        th_c = cont["theta_hat"][-1]
        for delay in DELAYS:
            row: dict[str, Any] = {"rate_hz": rate, "delay_samples": delay}
            for name, opts in VARIANTS.items():
                res = run_sampled(traj, rate, DURATION_S, ControllerParams(**opts),
                                  delay_samples=delay)
                entry: dict[str, Any] = {"bounded": res.bounded}
                if res.bounded:
                    entry["e_rms_rel"] = _rms(res.e - e_c) / _rms(e_c)
                    entry["theta_rel"] = float(
                        np.linalg.norm(res.theta_hat[-1] - th_c) / np.linalg.norm(th_c)
                    )
                    entry["theta_hat_60s"] = res.theta_hat[-1].tolist()
                else:
                    entry["left_bound_at_s"] = float(res.t_s[res.n_samples_run - 1])
                row[name] = entry
            rows.append(row)
            if progress:
                f = row["foh_trapezoid"]
                print(f"{rate:5d} Hz delay {delay}: FOH e {f.get('e_rms_rel', math.nan):.3%}",
                      flush=True)
    return {
        "duration_s": DURATION_S,
        "continuous": {"rtol": 1e-10, "atol": 1e-12, "wall_s": t_cont,
                       "theta_hat_60s": cont["theta_hat"][-1].tolist(),
                       "e_rms": _rms(cont["e"])},
        "rows": rows,
    }


def long_run_table(duration_s: float = 400.0, rates: tuple[int, ...] = (100, 500),
                   with_continuous: bool = True) -> dict[str, Any]:
    """e and θ̂4..6 after a long run (the paper: θ̂4..6 → 1.2, 0.9, 1.4)."""
    traj = PaperTrajectory()
    out: dict[str, Any] = {"duration_s": duration_s, "runs": []}
    truth = np.array(THETA_TRUE_OFFDIAG)
    for rate in rates:
        res = run_sampled(traj, rate, duration_s, ControllerParams())
        last = res.t_s >= duration_s - 50.0
        e_norm = np.linalg.norm(res.e, axis=1)
        out["runs"].append({
            "rate_hz": rate,
            "bounded": res.bounded,
            "e_norm_at_60s": float(e_norm[round(60 * rate)]),
            "e_norm_max_last_50s": float(e_norm[last].max()),
            "theta_hat_end": res.theta_hat[-1].tolist(),
            "offdiag_max_dev_last_50s": float(np.abs(res.theta_hat[last, 3:] - truth).max()),
        })
    if with_continuous:
        t = np.linspace(duration_s - 50.0, duration_s, 501)
        t_eval = np.concatenate([[0.0, 60.0], t])
        cont = continuous_closed_loop(traj, t_eval, ControllerParams(), rtol=1e-9, atol=1e-11)
        e_norm = np.linalg.norm(cont["e"], axis=1)
        out["continuous"] = {
            "e_norm_at_60s": float(e_norm[1]),
            "e_norm_max_last_50s": float(e_norm[2:].max()),
            "theta_hat_end": cont["theta_hat"][-1].tolist(),
            "offdiag_max_dev_last_50s": float(np.abs(cont["theta_hat"][2:, 3:] - truth).max()),
        }
    return out


def _pct(entry: dict[str, Any], key: str) -> str:
    if not entry["bounded"]:
        return f"diverged ({entry['left_bound_at_s']:.2f} s)"
    return f"{100.0 * entry[key]:.3g} %"


def to_markdown(fid: dict[str, Any], long: dict[str, Any] | None = None) -> str:
    """Both tables as markdown."""
    lines = [
        f"Paper scenario, {fid['duration_s']:g} s; reference: continuous-time DOP853 "
        f"(rtol {fid['continuous']['rtol']:g}), RMS|e_c| = {fid['continuous']['e_rms']:.4g}.",
        "",
        "| rate [Hz] | delay | FOH+trap: RMS e err | θ̂(60) err | bounded "
        "| ZOH+trap (baseline): RMS e err | θ̂(60) err | bounded "
        "| FOH+rect: RMS e err | θ̂(60) err |",
        "|---:|---:|---:|---:|:---:|---:|---:|:---:|---:|---:|",
    ]
    for row in fid["rows"]:
        f, z, r = row["foh_trapezoid"], row["zoh_trapezoid"], row["foh_rectangular"]
        fb = "yes" if f["bounded"] else "no"
        zb = "yes" if z["bounded"] else "no"
        lines.append(
            f"| {row['rate_hz']} | {row['delay_samples']} "
            f"| {_pct(f, 'e_rms_rel')} | {_pct(f, 'theta_rel')} | {fb} "
            f"| {_pct(z, 'e_rms_rel')} | {_pct(z, 'theta_rel')} | {zb} "
            f"| {_pct(r, 'e_rms_rel')} | {_pct(r, 'theta_rel')} |"
        )
    if long is not None:
        lines += [
            "",
            f"Long run, {long['duration_s']:g} s, FOH + trapezoid, no delay "
            f"(true J12, J13, J23 = {THETA_TRUE_OFFDIAG}):",
            "",
            "| run | \\|e\\| at 60 s | max \\|e\\| last 50 s | θ̂4..6 at end "
            "| max \\|θ̂4..6 − true\\| last 50 s |",
            "|---|---:|---:|---|---:|",
        ]
        runs = [(f"{r['rate_hz']} Hz sampled", r) for r in long["runs"]]
        if "continuous" in long:
            runs.append(("continuous time", long["continuous"]))
        for name, r in runs:
            th = ", ".join(f"{x:.4f}" for x in r["theta_hat_end"][3:])
            lines.append(
                f"| {name} | {r['e_norm_at_60s']:.3g} | {r['e_norm_max_last_50s']:.3g} "
                f"| {th} | {r['offdiag_max_dev_last_50s']:.3g} |"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    print(to_markdown(fidelity_table(), long_run_table()))
