"""Basilisk's own closed loop, the yardstick of the campaign benchmarks (``bsk`` from PyPI).

One trial: ``spacecraft`` (rigid hub, Basilisk's default RK4, one step per 10 ms task
period) + ``extForceTorque`` + ``simpleNav`` (no noise) + ``attTrackingError`` (a fixed
``AttRefMsg``: the desired attitude) + ``mrpFeedback`` (K, P, Ki of the paper_dispersed
campaign's mrp_feedback), all in one 100 Hz task, built anew for each trial as a user's
Monte Carlo loop does (inertia and initial attitude/rate dispersed). The cost per
trial-step is the wall time of ``trials`` such trials on one core (build included) over
their number of steps. Install: ``make basilisk`` (``requirements/basilisk.txt``).

Run alone: ``python -m bench.basilisk_loop [--trials 40] [--duration 60]``.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

RATE_HZ = 100.0
_RUN_S: list[float] = []  # ExecuteSimulation's own wall time of each trial [s]


def fly(rng: np.random.Generator, duration_s: float, rate_hz: float = RATE_HZ) -> int:
    """One dispersed trial of Basilisk's loop; returns its number of task steps."""
    from Basilisk.architecture import messaging
    from Basilisk.fswAlgorithms import attTrackingError, mrpFeedback
    from Basilisk.simulation import extForceTorque, simpleNav, spacecraft
    from Basilisk.utilities import SimulationBaseClass, macros

    sim = SimulationBaseClass.SimBaseClass()
    dt_ns = macros.sec2nano(1.0 / rate_hz)
    proc = sim.CreateNewProcess("dyn")
    proc.addTask(sim.CreateNewTask("loop", dt_ns))
    sc = spacecraft.Spacecraft()
    sc.ModelTag = "sc"
    m = rng.uniform([19.0, 15.0, 12.0], [24.0, 19.0, 15.5])
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    J = q @ np.diag(m) @ q.T
    sc.hub.IHubPntBc_B = [list(r) for r in 0.5 * (J + J.T)]
    sc.hub.mHub = 500.0
    s0 = rng.normal(size=3)
    sc.hub.sigma_BNInit = [[x] for x in 0.5 * s0 / np.linalg.norm(s0)]
    sc.hub.omega_BN_BInit = [[x] for x in np.clip(rng.normal(0, 0.02, 3), -0.1, 0.1)]
    ext = extForceTorque.ExtForceTorque()
    ext.ModelTag = "ext"
    sc.addDynamicEffector(ext)
    nav = simpleNav.SimpleNav()
    nav.ModelTag = "nav"
    nav.scStateInMsg.subscribeTo(sc.scStateOutMsg)
    att = attTrackingError.attTrackingError()
    att.ModelTag = "att"
    ref = messaging.AttRefMsgPayload()
    ref.sigma_RN = [0.1, -0.2, 0.3]
    ref_msg = messaging.AttRefMsg().write(ref)
    att.attNavInMsg.subscribeTo(nav.attOutMsg)
    att.attRefInMsg.subscribeTo(ref_msg)
    fb = mrpFeedback.mrpFeedback()
    fb.ModelTag = "fb"
    fb.K, fb.P, fb.Ki, fb.integralLimit = 10.0, 20.0, -1.0, 0.1
    vc = messaging.VehicleConfigMsgPayload()
    vc.ISCPntB_B = [float(x) for x in J.reshape(9)]
    veh = messaging.VehicleConfigMsg().write(vc)
    fb.vehConfigInMsg.subscribeTo(veh)
    fb.guidInMsg.subscribeTo(att.attGuidOutMsg)
    ext.cmdTorqueInMsg.subscribeTo(fb.cmdTorqueOutMsg)
    for i, obj in enumerate((sc, nav, att, fb)):
        sim.AddModelToTask("loop", obj, 100 - i)
    sim.InitializeSimulation()
    sim.ConfigureStopTime(macros.sec2nano(duration_s))
    t0 = time.perf_counter()
    sim.ExecuteSimulation()
    _RUN_S.append(time.perf_counter() - t0)
    return round(duration_s * rate_hz) + 1


def measure(trials: int = 40, duration_s: float = 60.0, seed: int = 1) -> dict[str, Any]:
    """``trials`` trials one after the other on one core: wall time and cost per step.

    Returns
    -------
    dict
        ``trials``, ``duration_s``, ``wall_s`` and ``cpu_s`` [s], ``trial_steps``,
        ``us_per_trial_step`` and ``cpu_us_per_trial_step`` (build included),
        ``us_per_step_execute_only`` (``ExecuteSimulation`` alone).
    """
    rng = np.random.default_rng(seed)
    fly(rng, 0.1)  # imports and first-use costs out of the measurement
    _RUN_S.clear()
    c0 = time.process_time()
    t0 = time.perf_counter()
    steps = sum(fly(rng, duration_s) for _ in range(trials))
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    run = sum(_RUN_S)
    return {"trials": trials, "duration_s": duration_s, "wall_s": wall, "cpu_s": cpu,
            "trial_steps": steps, "us_per_trial_step": wall / steps * 1e6,
            "cpu_us_per_trial_step": cpu / steps * 1e6,
            "us_per_step_execute_only": run / steps * 1e6}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args(argv)
    print(measure(args.trials, args.duration))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
