"""Sampled-data closed loop (controller + plant in one process) vs continuous time.

The continuous-time reference below is written independently of attitude_ctrl/sim_plant:
its own q_d (the paper's formula), its own T(q), P(q), and W_d built from the paper's
eq. 7 definitions J* = PᵀJP, C* = −J*ṪP − PᵀS(JPq̇)P (not the Euler-regressor route the
library uses), with dθ̂/dt = Γ W_dᵀ(ė + e_f + e) — legal here because the test knows ω.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from attitude_ctrl.controller import ControllerParams
from attitude_ctrl.paper_law import paper_controller
from attitude_ctrl.reference import PaperTrajectory
from sim_plant.closed_loop import ClosedLoopResult, continuous_closed_loop, run_sampled
from sim_plant.plant import PlantParams, RigidBodyPlant

J_TRUE = np.array([[20.0, 1.2, 0.9], [1.2, 17.0, 1.4], [0.9, 1.4, 15.0]])
J_INV = np.linalg.inv(J_TRUE)
K = 50.0
GAMMA = np.array([5.0, 5.0, 5.0, 10.0, 10.0, 10.0]) * 1e4
# unit inertia matrices dJ/dθ_j for θ = [J11 J22 J33 J12 J13 J23]
J_UNITS = np.zeros((6, 3, 3))
for _j, (_a, _b) in enumerate([(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]):
    J_UNITS[_j, _a, _b] = J_UNITS[_j, _b, _a] = 1.0
I3 = np.eye(3)
# S(a) = Σ_k a_k S(e_k): rows are the flattened S(e_k)
SKEW_BASIS = np.array(
    [[0, 0, 0, 0, 0, -1, 0, 1, 0], [0, 0, 1, 0, 0, 0, -1, 0, 0], [0, -1, 0, 1, 0, 0, 0, 0, 0]],
    dtype=float,
)


def _S(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _qd(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Paper eq. 58: q_d = ½[cos .2t, sin .2t, √3] tan(π/4), and two derivatives."""
    c, s = math.cos(0.2 * t), math.sin(0.2 * t)
    q = 0.5 * np.array([c, s, math.sqrt(3.0)])
    qd = 0.5 * np.array([-0.2 * s, 0.2 * c, 0.0])
    qdd = 0.5 * np.array([-0.04 * c, -0.04 * s, 0.0])
    return q, qd, qdd


def _T(q: np.ndarray) -> np.ndarray:
    return 0.5 * (0.5 * (1.0 - q @ q) * I3 + _S(q) + np.outer(q, q))


def _W_eq7(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """W (3,6) column by column from eq. 7: W θ = J*(q) q̈ + C*(q, q̇) q̇, with
    J*_j = PᵀJ_jP and C*_j q̇ = −J*_j Ṫ P q̇ − Pᵀ S(J_j P q̇) P q̇ for each unit inertia J_j."""
    P = np.linalg.inv(_T(q))
    Tdot = 0.5 * (-(q @ qd) * I3 + _S(qd) + np.outer(qd, q) + np.outer(q, qd))
    Jstar = P.T @ J_UNITS @ P  # (6,3,3)
    v = P @ qd
    SJv = ((J_UNITS @ v) @ SKEW_BASIS).reshape(6, 3, 3)  # S(J_j v)
    cols = Jstar @ (qdd - Tdot @ v) - (SJv @ v) @ P  # (x @ P) = Pᵀ x, row-wise
    return cols.T


def continuous_reference(t_eval: np.ndarray, rtol: float = 1e-9) -> tuple[np.ndarray, ...]:
    """Paper scenario in continuous time: returns e(t_eval) (n,3) and θ̂(t_eval) (n,6)."""

    def f(t: float, x: np.ndarray) -> np.ndarray:
        q, w, p, th = x[:3], x[3:6], x[6:9], x[9:]
        qd, qd_dot, qd_ddot = _qd(t)
        e = qd - q
        ef = -K * e + p
        W = _W_eq7(qd, qd_dot, qd_ddot)
        T = _T(q)
        tau = T.T @ (W @ th - K * ef + e)
        qdot = T @ w
        wdot = J_INV @ (tau - np.cross(w, J_TRUE @ w))
        eta = (qd_dot - qdot) + ef + e
        return np.concatenate(
            [qdot, wdot, -(K + 1.0) * p + (K * K + 1.0) * e, GAMMA * (W.T @ eta)]
        )

    q0 = np.zeros(3)
    x0 = np.concatenate([q0, np.zeros(3), K * (_qd(0.0)[0] - q0), np.zeros(6)])
    sol = solve_ivp(
        f, (0.0, t_eval[-1]), x0, method="DOP853", rtol=rtol, atol=1e-11, t_eval=t_eval
    )
    assert sol.success
    qd = np.array([_qd(t)[0] for t in t_eval])
    return qd - sol.y[:3].T, sol.y[9:].T


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(x * x, axis=1))))


def test_independent_W_matches_paper_parametrization() -> None:
    """Sanity of the test's own W: W θ_true equals J* q̈ + C* q̇ built directly from J."""
    q, qd, qdd = _qd(1.3)
    theta = np.array([20.0, 17.0, 15.0, 1.2, 0.9, 1.4])
    P = np.linalg.inv(_T(q))
    Tdot = 0.5 * (-(q @ qd) * I3 + _S(qd) + np.outer(qd, q) + np.outer(q, qd))
    Jstar = P.T @ J_TRUE @ P
    Cstar = -Jstar @ Tdot @ P - P.T @ _S(J_TRUE @ P @ qd) @ P
    np.testing.assert_allclose(_W_eq7(q, qd, qdd) @ theta, Jstar @ qdd + Cstar @ qd, atol=1e-12)


def test_sampled_loop_tracks_continuous_time_solution() -> None:
    """Issue 3 tolerances, paper scenario, 60 s: one continuous solve, three sampled runs.

    500 Hz, no delay: RMS(e_s − e_c) ≤ 0.5 % RMS(e_c) and θ̂(60) within 0.5 %;
    50 Hz, 1 sample delay: both within 5 %; 20 Hz, 1 sample delay: bounded, within 15 %.
    """
    t500 = np.arange(30001) / 500.0
    e_c, th_c = continuous_reference(t500)
    assert 0.05 < _rms(e_c) < 1.0  # the reference is non-trivial
    failures = []
    for rate, delay, tol in ((500, 0, 0.005), (50, 1, 0.05), (20, 1, 0.15)):
        res = run_sampled(PaperTrajectory(), rate, 60.0, ControllerParams(), delay_samples=delay)
        assert res.bounded, f"{rate} Hz diverged"
        stride = 500 // rate
        ec = e_c[::stride]
        assert ec.shape == res.e.shape
        rel_e = _rms(res.e - ec) / _rms(ec)
        rel_th = float(np.linalg.norm(res.theta_hat[-1] - th_c[-1]) / np.linalg.norm(th_c[-1]))
        if not (rel_e <= tol and rel_th <= tol):
            failures.append(f"{rate} Hz delay {delay}: e {rel_e:.3%}, θ̂ {rel_th:.3%} > {tol:.1%}")
    assert not failures, failures


def test_zoh_filter_baseline_is_much_worse() -> None:
    """The measured fact behind choosing FOH: the ZOH filter at 100 Hz leaves the bound."""
    res = run_sampled(PaperTrajectory(), 100, 20.0, ControllerParams(discretization="zoh"))
    foh = run_sampled(PaperTrajectory(), 100, 20.0, ControllerParams())
    assert foh.bounded
    assert not res.bounded


def test_library_continuous_reference_matches_independent_one() -> None:
    """sim_plant.closed_loop.continuous_closed_loop (used by the bench) agrees with ours."""
    t = np.linspace(0.0, 8.0, 81)
    e_c, th_c = continuous_reference(t)
    lib = continuous_closed_loop(PaperTrajectory(), t, ControllerParams())
    np.testing.assert_allclose(lib["e"], e_c, atol=1e-7)
    np.testing.assert_allclose(lib["theta_hat"], th_c, rtol=1e-6, atol=1e-5)


def test_dropped_samples_handled_by_variable_interval() -> None:
    """Dropping every 7th measurement at 200 Hz (intervals of 5 and 10 ms) barely matters."""
    full = run_sampled(PaperTrajectory(), 200, 20.0, ControllerParams())
    drops = set(range(3, 4001, 7))
    dropped = run_sampled(PaperTrajectory(), 200, 20.0, ControllerParams(), drop_samples=drops)
    assert dropped.bounded
    rel = _rms(dropped.e - full.e) / _rms(full.e)
    assert rel < 0.005, rel  # measured 0.09 %


def test_long_run_converges_and_identifies_off_diagonal_inertia() -> None:
    """400 s at 100 Hz: e → 0 and θ̂4..6 → 1.2, 0.9, 1.4 (J12, J13, J23).

    Measured (docs/algorithms.md): max|e| over the last 50 s = 3.1e-5 (a sampling floor that
    scales with h: 6e-6 at 500 Hz; it is 6.4e-3 at 60 s), θ̂4..6(400 s) = 1.202, 0.900,
    1.390, at most 0.013 from the truth over the last 50 s. Tolerances (≈3x margin): |e| ≤
    1e-4 and each off-diagonal estimate within 0.03 kg·m² over the last 50 s.
    """
    res = run_sampled(PaperTrajectory(), 100, 400.0, ControllerParams(), record=True)
    assert res.bounded
    last = res.t_s >= 350.0
    e_norm = np.linalg.norm(res.e, axis=1)
    assert e_norm[last].max() <= 1e-4
    assert e_norm[last].max() < 0.01 * e_norm[res.t_s <= 10.0].max()
    off = res.theta_hat[last, 3:]
    assert np.abs(off - np.array([1.2, 0.9, 1.4])).max() <= 0.03, off[-1]


def _replay(res: ClosedLoopResult, plant_params: PlantParams) -> tuple[int, int, int]:
    """Re-run a delay-free run's plant with its recorded torques (deterministic: the same
    states) and a fresh controller on its measurements. Returns (samples published on the
    other set than the continuous truth, samples the controller's input stage replaced,
    samples whose torque differs from the run's)."""
    plant = RigidBodyPlant(plant_params)
    ctrl = paper_controller()
    traj = PaperTrajectory()
    other = shadowed = differ = 0
    for n in range(res.n_samples_run):
        stamp = n * 10_000_000
        meas = plant.measurement()
        other += int(np.abs(meas - plant.sigma_BN).max() > 1e-6)
        tau, tel = ctrl.step(stamp, meas, traj.sample(stamp * 1e-9))
        shadowed += int(tel.shadowed)
        differ += int(not np.array_equal(tau, res.tau_B[n]))
        if n + 1 < res.n_samples_run:
            plant.step(res.tau_B[n], 0.01)
    return other, shadowed, differ


def test_short_set_measurements_give_the_continuous_closed_loop() -> None:
    """Paper scenario, 120 s at 100 Hz, the plant publishing the shadow set whenever the
    published |σ| exceeds 1 (a sensor's short set) or 1.5 (hysteresis, a device that also
    sends long sets): the input stage makes the loop the unswitched one.

    Measured: the true |σ| exceeds 1 on 807 of 12001 samples (the controller without the
    input stage diverged at 3.08 s on the short set). At norm 1 the run is bit-identical (the
    plant publishes its internal short state and the controller forms the shadow with the
    same float operations as the plant's continuous branch); at 1.5 max|Δe| = 1.7e-14 and
    max|Δθ̂| = 2.2e-11 kg·m² (shadow of a shadow: rounding). Tolerances: 1e-12 and 1e-9.
    """
    cont = run_sampled(PaperTrajectory(), 100.0, 120.0)
    assert cont.bounded
    assert int((np.linalg.norm(cont.sigma_BN, axis=1) > 1.0).sum()) > 700
    # the unswitched loop never has its input replaced: the input stage is the identity
    assert _replay(cont, PlantParams()) == (0, 0, 0)
    for lim in (1.0, 1.5):
        pp = PlantParams(shadow_switch_norm=lim)
        sw = run_sampled(PaperTrajectory(), 100.0, 120.0, plant_params=pp)
        assert sw.bounded, lim
        other, shadowed, differ = _replay(sw, pp)
        assert other > 700 and shadowed == other and differ == 0, (lim, other, shadowed)
        assert np.abs(sw.e - cont.e).max() <= 1e-12, lim
        assert np.abs(sw.theta_hat - cont.theta_hat).max() <= 1e-9, lim
        e_end = np.linalg.norm(sw.e[-1])
        assert e_end == pytest.approx(np.linalg.norm(cont.e[-1]), rel=1e-9)
        assert e_end < 0.01
