"""In-process sampled-data closed loop (controller + plant, no ROS) and its continuous twin.

``run_sampled`` reproduces what the ROS graph does in lockstep: at each sample t_n the
plant publishes its measurement, the controller steps, and the plant integrates
[t_n, t_{n+1}] with a torque held. With ``delay_samples = d`` the torque applied over
[t_n, t_{n+1}] is the command computed at t_{n−d} (zero before the first), i.e. a transport
delay of d samples. Hold, delay and the period bookkeeping are the loop executive's
(``sim_plant.loop``), the same rules as the plant node's and the device emulator's.
``continuous_closed_loop`` integrates the same equations in continuous time with
``solve_ivp`` (used by the benchmark; the unit tests use their own independent
implementation and check this one against it).

This module may import attitude_ctrl (it knows the controller's step API); attitude_ctrl
never imports sim_plant.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from attitude_common.mrp import T_of, regressor_W
from attitude_ctrl.controller import ControllerParams
from attitude_ctrl.paper_law import paper_controller
from attitude_ctrl.reference import Trajectory
from sim_plant.dynamics import rigid_body_rhs
from sim_plant.loop import LoopExecutive, LoopParams
from sim_plant.plant import PlantParams, RigidBodyPlant

__all__ = ["ClosedLoopResult", "continuous_closed_loop", "run_sampled"]


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """Time histories at the samples (rows); NaN after a divergence stop."""

    t_s: np.ndarray  #: (n,) [s]
    e: np.ndarray  #: (n, 3) attitude error q_d − q at the samples (true attitude) [-]
    theta_hat: np.ndarray  #: (n, 6) [kg·m²]
    tau_B: np.ndarray  #: (n, 3) command computed at each sample [N·m]
    sigma_BN: np.ndarray  #: (n, 3) true continuous MRP [-]
    omega_BN_B: np.ndarray  #: (n, 3) true rate [rad/s]
    bounded: bool  #: False when |e| exceeded the divergence bound or went non-finite
    n_samples_run: int  #: samples actually simulated


#: the per-sample arrays of a ClosedLoopResult: name -> shape of one row
SERIES: dict[str, tuple[int, ...]] = {"t_s": (), "e": (3,), "theta_hat": (6,), "tau_B": (3,),
                                      "sigma_BN": (3,), "omega_BN_B": (3,)}


def run_sampled(  # noqa: PLR0913  the in-process loop's settings, each with its default
    trajectory: Trajectory,
    rate_hz: float,
    duration_s: float,
    controller_params: ControllerParams | None = None,
    plant_params: PlantParams | None = None,
    delay_samples: int = 0,
    drop_samples: Collection[int] = (),
    divergence_norm: float = 10.0,
    record: bool = True,
) -> ClosedLoopResult:
    """Run controller and plant in one process at ``rate_hz`` for ``duration_s`` [s].

    Samples n = 0..N with N = round(duration_s·rate_hz); the controller steps at every
    sample except those in ``drop_samples`` (the plant then keeps the previous command:
    a dropped measurement). Stops early (``bounded=False``) if |e| > divergence_norm.

    Parameters
    ----------
    trajectory : Trajectory
        Reference q_d(t) with its derivatives.
    rate_hz : float
        Sample rate of measurement and control [Hz], finite and > 0.
    duration_s : float
        Simulated time [s].
    controller_params, plant_params : ControllerParams, PlantParams, optional
        Defaults: the paper's gains and spacecraft.
    delay_samples : int
        Transport delay of the torque command [samples], >= 0.
    drop_samples : collection of int
        Sample indices whose measurement is dropped (no controller step).
    divergence_norm : float
        Bound on |e| [-] above which the run stops as diverged.
    record : bool
        Keep the per-sample arrays (False: only the summary fields).

    Returns
    -------
    ClosedLoopResult
        Per-sample t [s], e [-], τ_B [N·m], θ̂ [kg·m²], σ_BN [-], ω_BN_B [rad/s] and the
        bounded flag.
    """
    if rate_hz <= 0.0 or not math.isfinite(rate_hz):
        raise ValueError("rate_hz: must be finite and > 0")
    if delay_samples < 0:
        raise ValueError("delay_samples: must be >= 0")
    period_ns = round(1e9 / rate_hz)
    n_total = round(duration_s * rate_hz)
    ctrl = paper_controller(controller_params)
    plant = RigidBodyPlant(plant_params)
    rows = n_total + 1 if record else 1
    arr = {name: np.full((rows, *shape), np.nan) for name, shape in SERIES.items()}
    loop = LoopExecutive(LoopParams(period_ns=period_ns, delay_samples=delay_samples),
                         plant.step)
    drops = set(drop_samples)
    bounded = True
    n = 0
    div2 = divergence_norm * divergence_norm
    for n in range(n_total + 1):
        stamp = n * period_ns
        ref = trajectory.sample(stamp * 1e-9)
        tau = None if n in drops else ctrl.step(stamp, plant.measurement(), ref)[0]
        cmd = np.asarray(loop.command(stamp, tau))  # a dropped sample holds the last one
        sig = plant.sigma_BN
        e = ref.q_d - sig
        row = n if record else 0
        for name, value in (("t_s", stamp * 1e-9), ("e", e), ("theta_hat", ctrl.theta_hat),
                            ("tau_B", cmd), ("sigma_BN", sig),
                            ("omega_BN_B", plant.omega_BN_B)):
            arr[name][row] = value
        ee = float(e @ e)
        if not ee <= div2 or not np.isfinite(cmd).all():
            bounded = False
            break
        if n == n_total:
            break
        loop.advance(stamp + period_ns)  # [t_n, t_n+1] with the (delayed) command held
    return ClosedLoopResult(**arr, bounded=bounded, n_samples_run=n + 1)


def continuous_closed_loop(
    trajectory: Trajectory,
    t_eval: np.ndarray,
    controller_params: ControllerParams | None = None,
    plant_params: PlantParams | None = None,
    rtol: float = 1e-10,
    atol: float = 1e-12,
) -> dict[str, np.ndarray]:
    """Continuous-time closed loop (eqs. 1-2, 18-20, 29 and dθ̂/dt = Γ W_dᵀ(ė + e_f + e)).

    State [q, ω, p, θ̂]; θ̂(0) = theta_hat0, p(0) = k e(0). Disturbance, saturation and
    noise of ``plant_params`` are ignored (the reference is the ideal loop).

    Parameters
    ----------
    trajectory : Trajectory
        Reference q_d(t) with its derivatives.
    t_eval : ndarray, shape (n,)
        Output times [s], increasing from 0.
    controller_params, plant_params : ControllerParams, PlantParams, optional
        Defaults: the paper's gains and spacecraft.
    rtol, atol : float
        solve_ivp (DOP853) tolerances [-].

    Returns
    -------
    dict of str to ndarray
        "t_s" (n,) [s], "e" (n, 3) [-], "theta_hat" (n, 6) [kg·m²] at ``t_eval``.
    """
    cp = controller_params if controller_params is not None else ControllerParams()
    pp = plant_params if plant_params is not None else PlantParams()
    body = pp.body
    k = cp.k
    gamma = np.array(cp.gamma)

    def f(t: float, x: np.ndarray) -> np.ndarray:
        q, p, th = x[:3], x[6:9], x[9:15]
        r = trajectory.sample(t)
        e = r.q_d - q
        ef = -k * e + p
        W = regressor_W(r.q_d, r.q_d_dot, r.q_d_ddot)
        T = T_of(q)
        tau = T.T @ (W @ th - k * ef + e)
        dx = np.empty(15)
        dx[:6] = rigid_body_rhs(t, x[:6], tau, body)  # the plant's own equations
        dx[6:9] = -(k + 1.0) * p + (k * k + 1.0) * e
        dx[9:15] = gamma * (W.T @ ((r.q_d_dot - dx[:3]) + ef + e))
        return dx

    r0 = trajectory.sample(0.0)
    q0 = np.array(pp.sigma0)
    x0 = np.concatenate([q0, pp.omega0, k * (r0.q_d - q0), cp.theta_hat0])
    t_eval = np.asarray(t_eval, dtype=float)
    sol = solve_ivp(
        f, (0.0, float(t_eval[-1])), x0, method="DOP853", rtol=rtol, atol=atol, t_eval=t_eval
    )
    if not sol.success:  # pragma: no cover
        raise RuntimeError(f"continuous closed loop failed: {sol.message}")
    y = sol.y.T
    q_d = np.array([trajectory.sample(t).q_d for t in t_eval])
    return {"t_s": sol.t, "e": q_d - y[:, :3], "theta_hat": y[:, 9:15]}
