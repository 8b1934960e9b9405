"""The compiled core engine against the scalar reference loop, and both against independent
checks.

* paper / known_inertia / nominal_inertia / mrp_feedback: the compiled engine (one numba call
  per trial over the kernels) equals the scalar loop (the one host, RigidBodyPlant and the
  LoopExecutive around the same kernels, run as Python) to <= 1e-12 relative in
  e, τ, θ̂ and the true state and in every metric, on dispersed trials with noise, transport
  delays, two rates, torque limits, disturbance torques, short-set publication and filter
  restarts (none of them leaves the compiled path); the scalar loop equals
  sim_plant.closed_loop.run_sampled.
* mrp_feedback = an independent implementation written here (rotation matrices and a matrix
  logarithm for σ_BR, Ṗ for ω̇_d, Basilisk's priorTime rule); it converges in the regulation
  case with Ki = 0.
* outcomes: a diverging trial stops early in both engines, a raising one is "failed" and
  the rest go on, samples the node rejects are counted; a trial's numbers do not depend on
  the batch it is in; the loop schedule is the LoopExecutive's.
* metrics: the streaming ErrorMetrics equals a direct computation and report.settle_time;
  the compiled engine's metrics (series_metrics) are ErrorMetrics' bit for bit.

Cost: about 30 s (the first run compiles the kernel: about 10 s more).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from attitude_campaign.batch import run_batch, schedule
from attitude_campaign.dispersions import parse_dispersions
from attitude_campaign.trial import TrialSpec, make_trial, run_scalar
from attitude_common.kernel import jit
from attitude_common.mrp import P_dot, P_of, mrp_to_dcm, theta_from_inertia
from attitude_ctrl.controller import ControllerParams
from attitude_ctrl.metrics import (
    THRESHOLDS,
    ErrorMetrics,
    error_metrics,
    metrics_from_row,
    series_metrics,
    settle_time,
)
from attitude_ctrl.reference import PaperTrajectory
from launch_scripts.scenario import resolve_path
from sim_plant.closed_loop import run_sampled
from sim_plant.plant import DisturbanceParams, PlantParams, RigidBodyPlant, plant_kparams
from sim_plant.plant_kernel import plant_publish, plant_state0, plant_step, true_sigma

SERIES = ("e", "tau_B", "theta_hat", "sigma_BN", "omega_BN_B")
TOL = 1e-9  # against the independent implementations
SAME = 1e-12  # compiled engine vs scalar loop: the same kernels run (relative)
NOMINAL = [20.0, 1.2, 0.9, 1.2, 17.0, 1.4, 0.9, 1.4, 15.0]


def base_scenario(duration_s: float) -> dict:
    base = yaml.safe_load(resolve_path("paper").read_text(encoding="utf-8"))
    base["duration_s"] = duration_s
    return base


DISPERSED = {
    "plant.J_B": {"inertia": {"principal": [[18, 22], [15, 19], [13, 17]],
                              "rotation": "uniform"}},
    "plant.sigma0": {"so3_uniform": {}},
    "plant.omega0": {"uniform": [-0.05, 0.05], "size": 3},
    "plant.noise_std": {"choice": [0.0, 1e-4]},
    "rate_hz": {"choice": [50.0, 100.0]},
    "transport_delay_samples": {"choice": [0, 1, 2]},
    "controller.k_s": {"uniform": [40.0, 60.0]},
    "controller.torque_limit_N_m": {"choice": [0.0, 8.0]},
    "plant.torque_limit_N_m": {"choice": [0.0, 6.0]},
}
#: the plant features that once left the vectorized path: disturbances, short-set publication
FEATURES = dict(DISPERSED, **{
    "plant.disturbance_constant_N_m": {"uniform": [-0.05, 0.05], "size": 3},
    "plant.disturbance_sin_amplitude_N_m": {"uniform": [0.0, 0.05], "size": 3},
    "plant.disturbance_sin_freq_rad_s": {"uniform": [0.1, 2.0]},
    "plant.shadow_switch_norm": {"choice": [0.0, 1.0, 1.2]},
})


@pytest.fixture(scope="module")
def specs() -> list[TrialSpec]:
    ds = parse_dispersions(DISPERSED)
    out = [make_trial(base_scenario(3.0), ds, 11, i) for i in range(6)]
    d = [s.dispersed for s in out]
    # the handful covers what must be covered: both rates, a delay, noise, limits
    assert {x["rate_hz"] for x in d} == {50.0, 100.0}
    assert any(x["transport_delay_samples"] > 0 for x in d)
    assert any(x["plant.noise_std"] > 0 for x in d)
    assert any(x["controller.torque_limit_N_m"] > 0 for x in d)
    assert any(x["plant.torque_limit_N_m"] > 0 for x in d)
    return out


@pytest.fixture(scope="module")
def feature_specs() -> list[TrialSpec]:
    out = [make_trial(base_scenario(3.0), parse_dispersions(FEATURES), 13, i)
           for i in range(5)]
    d = [s.dispersed for s in out]
    assert any(x["plant.shadow_switch_norm"] > 0 for x in d)
    assert any(x["plant.shadow_switch_norm"] == 0 for x in d)
    return out


def assert_same(a, b, tol: float = TOL) -> None:
    assert a.status == b.status, (a.error, b.error)
    assert a.series is not None and b.series is not None
    assert np.array_equal(a.series["t_s"], b.series["t_s"])
    for name in SERIES:
        x, y = a.series[name], b.series[name]
        if a.status == "diverged":  # a runaway grows rounding with it: 1e-9 of its size
            scale = np.maximum(1.0, np.abs(y).max(axis=1, keepdims=True))
            dev = float(np.max(np.abs(x - y) / scale))
        else:
            dev = float(np.max(np.abs(x - y)))
        assert dev <= tol, (name, dev)
    for key, x in a.metrics.items():
        y = b.metrics[key]
        if isinstance(x, dict):
            assert x.keys() == y.keys()
            size = max(abs(v) for v in y.values()) if a.status == "diverged" else 1.0
            assert max(abs(x[k] - y[k]) for k in x) <= tol * max(1.0, size)
        elif x is None or y is None:
            assert x == y, key
        else:
            assert abs(x - y) <= tol * max(1.0, abs(y)), (key, x, y)  # e_rms, effort...


def assert_equal_engines(a, b) -> None:
    """The compiled engine and the scalar loop: the same kernels, the same numbers (to
    SAME relative; 0 seen)."""
    assert a.status == b.status, (a.error, b.error)
    assert a.e_norm_1hz == pytest.approx(b.e_norm_1hz, rel=SAME, abs=0.0)
    for name in SERIES:
        x, y = a.series[name], b.series[name]
        assert x.shape == y.shape
        assert float(np.max(np.abs(x - y) / np.maximum(1.0, np.abs(y)))) <= SAME, name
    for key, x in a.metrics.items():
        y = b.metrics[key]
        if isinstance(x, dict):
            assert x.keys() == y.keys()
            assert all(abs(x[k] - y[k]) <= SAME * max(1.0, abs(y[k])) for k in x), key
        elif x is None or y is None:
            assert x == y, key
        else:
            assert abs(x - y) <= SAME * max(1.0, abs(y)), (key, x, y)


def options_of(controller: str) -> dict | None:
    return {"nominal_inertia_B": NOMINAL} if controller == "nominal_inertia" else None


@pytest.mark.parametrize("controller", ["paper", "known_inertia", "nominal_inertia"])
def test_compiled_engine_equals_the_scalar_loop(specs: list[TrialSpec], controller: str
                                                ) -> None:
    st: dict = {}
    opts = options_of(controller)
    batch = run_batch(specs, controller, options=opts, record=True, stats=st)
    assert st["compiled"] == len(specs) and st["scalar"] == 0
    for spec, b in zip(specs, batch, strict=True):
        s = run_scalar(spec, controller, options=opts, record=True)
        assert b.status == "ok"
        assert_equal_engines(b, s)
        assert b.index == spec.index and b.controller == controller
        held = {"known_inertia": np.array(spec.dispersed["plant.J_B"]),
                "nominal_inertia": np.array(NOMINAL)}.get(controller)
        if held is not None:  # θ̂ held at that inertia, no adaptation
            theta = theta_from_inertia(held.reshape(3, 3))
            assert np.abs(b.series["theta_hat"] - theta).max() <= 1e-300
        else:
            assert np.abs(np.diff(b.series["theta_hat"], axis=0)).max() > 0  # it adapts


@pytest.mark.parametrize("controller", ["paper", "mrp_feedback"])
def test_plant_features_stay_on_the_compiled_path(feature_specs: list[TrialSpec],
                                                  controller: str) -> None:
    """Disturbances, short-set publication and torque limits: compiled = scalar."""
    st: dict = {}
    batch = run_batch(feature_specs, controller, record=True, stats=st)
    assert st["compiled"] == len(feature_specs)
    for spec, b in zip(feature_specs, batch, strict=True):
        assert b.status == "ok"
        assert_equal_engines(b, run_scalar(spec, controller, record=True))
    # the published set really switched where asked (the controller's input stage)
    switched = [b for b, s in zip(batch, feature_specs, strict=True)
                if s.dispersed["plant.shadow_switch_norm"] > 0]
    assert switched


def test_filter_restarts_are_flown_compiled() -> None:
    """A period longer than max_step_s restarts the filter at every sample."""
    base = base_scenario(3.0)
    base["rate_hz"] = 5.0
    base["controller"]["max_step_s"] = 0.1
    spec = make_trial(base, [], 0, 0)
    (b,) = run_batch([spec], "paper", record=True)
    s = run_scalar(spec, "paper", record=True)
    assert b.metrics["filter_restarts"] == 15 == s.metrics["filter_restarts"]
    assert_equal_engines(b, s)


def test_schedule_is_the_loop_executives() -> None:
    """Command n acts over period n + delay; zero torque before the first one."""
    assert schedule(10_000_000, 0, 4).tolist() == [0, 1, 2, 3]
    assert schedule(10_000_000, 2, 5).tolist() == [-1, -1, 0, 1, 2]


def test_scalar_loop_is_the_stacks_closed_loop() -> None:
    """run_scalar of an undispersed trial = sim_plant.closed_loop.run_sampled (no noise: the
    controller's e is the true e)."""
    spec = make_trial(base_scenario(3.0), [], 0, 0)
    r = run_scalar(spec, "paper", record=True)
    ref = run_sampled(PaperTrajectory(), 100.0, 3.0, ControllerParams(), PlantParams())
    assert r.status == "ok" and ref.bounded
    for mine, theirs in (("e", ref.e), ("tau_B", ref.tau_B), ("theta_hat", ref.theta_hat),
                         ("sigma_BN", ref.sigma_BN), ("omega_BN_B", ref.omega_BN_B)):
        assert np.array_equal(r.series[mine], theirs), mine


def _fly_plant(kst, kprm, tau, period_ns, out):  # an entry point over the plant kernels
    for n in range(tau.shape[0]):
        kst, _u = plant_step(kst, kprm, (tau[n, 0], tau[n, 1], tau[n, 2]), period_ns * 1e-9,
                             period_ns)
        kst, pub = plant_publish(kst, kprm)
        s = true_sigma(kst)
        x = kst[0]
        for i in range(3):
            out[n, i] = x[i]
            out[n, 3 + i] = x[3 + i]
            out[n, 6 + i] = s[i]
            out[n, 9 + i] = pub[i]
    return kst


def test_compiled_plant_kernels_are_the_rigid_body_plant_bit_for_bit() -> None:
    """plant_kernel compiled (numba) vs RigidBodyPlant.step (the same kernels as Python) on
    random inertias, torques and states crossing |σ| = 1 (shadow switches, continuous set
    tracked), with a disturbance, saturation and short-set publication."""
    fly = jit(_fly_plant)
    rng = np.random.default_rng(5)
    n_switch = 0
    for j in range(4):
        m = rng.uniform(10, 20, 3)
        R = Rotation.random(random_state=rng).as_matrix()
        J = 0.5 * (R @ np.diag(m) @ R.T + (R @ np.diag(m) @ R.T).T)
        pp = PlantParams(J_B=J, sigma0=tuple(rng.uniform(-0.6, 0.6, 3)),
                         omega0=tuple(rng.uniform(-5, 5, 3)), torque_limit_N_m=2.5,
                         shadow_switch_norm=1.0 + 0.2 * j,
                         disturbance=DisturbanceParams(constant_N_m=(0.1, -0.2, 0.05),
                                                       sin_amplitude_N_m=(0.3, 0.1, 0.2),
                                                       sin_freq_rad_s=0.7 + j))
        plant = RigidBodyPlant(pp)
        tau = rng.normal(0, 3, (300, 3))
        out = np.empty((300, 12))
        fly(plant_state0(pp.sigma0, pp.omega0), plant_kparams(pp), tau, 10_000_000, out)
        for n in range(300):
            plant.step(tau[n], 0.01)
            assert np.array_equal(out[n, 0:3], plant.sigma_BN_short)
            assert np.array_equal(out[n, 3:6], plant.omega_BN_B)
            assert np.array_equal(out[n, 6:9], plant.sigma_BN)
            assert np.array_equal(out[n, 9:12], plant.measurement())
        n_switch += int(np.sum(np.abs(np.diff(out[:, 9:12], axis=0)).max(axis=1) > 0.5))
    assert n_switch > 5  # the set switching was exercised


# -- mrp_feedback ----------------------------------------------------------------------


def independent_mrp_feedback(series: dict, traj, period_s: float, K: float, P: float,
                             Ki: float, limit: float, I: np.ndarray, bias: np.ndarray
                             ) -> np.ndarray:
    """Basilisk's mrpFeedback (controlLawType 0) fed the recorded states, written
    independently: σ_BR from the matrix logarithm of [BR] = [BN][RN]ᵀ, ω̇_d = Ṗ q̇_d + P q̈_d,
    matrices throughout. Basilisk's priorTime rule: the module first called at t = 0 has
    dt = 0 on its first two calls."""
    out = []
    z_int = np.zeros(3)
    for n, t in enumerate(series["t_s"]):
        ref = traj.sample(t)
        BN = mrp_to_dcm(series["sigma_BN"][n])
        BR = BN @ mrp_to_dcm(ref.q_d).T
        rv = Rotation.from_matrix(BR).as_rotvec()  # BR = exp(S(rv)); [BR] of σ: exp(−φ S(k))
        ang = np.linalg.norm(rv)
        sigma_BR = -rv / ang * np.tan(ang / 4.0) if ang > 0 else np.zeros(3)
        if sigma_BR @ sigma_BR > 1.0:
            sigma_BR = -sigma_BR / (sigma_BR @ sigma_BR)
        w_d = P_of(ref.q_d) @ ref.q_d_dot
        dw_d = P_dot(ref.q_d, ref.q_d_dot) @ ref.q_d_dot + P_of(ref.q_d) @ ref.q_d_ddot
        w_RN_B, dw_RN_B = BR @ w_d, BR @ dw_d
        omega = series["omega_BN_B"][n] + bias
        d_w = omega - w_RN_B
        z = np.zeros(3)
        if Ki > 0:
            z_int = np.clip(z_int + K * (period_s if n >= 2 else 0.0) * sigma_BR, -limit,
                            limit)
            z = z_int + I @ d_w
        L = (K * sigma_BR + P * d_w + P * Ki * z - np.cross(w_RN_B + Ki * z, I @ omega)
             + I @ (np.cross(omega, w_RN_B) - dw_RN_B))
        out.append(-L)
    return np.array(out)


def test_mrp_feedback_compiled_scalar_and_independent(specs: list[TrialSpec]) -> None:
    gains = {"K": 8.0, "P": 25.0, "Ki": 0.02, "integral_limit": 0.05,
             "gyro_bias_rad_s": [1e-3, -2e-3, 5e-4]}
    ds = parse_dispersions({k: v for k, v in DISPERSED.items()
                            if k not in ("plant.noise_std", "plant.torque_limit_N_m")})
    quiet = [make_trial(base_scenario(3.0), ds, 12, i) for i in range(2)]
    batch = run_batch(quiet, "mrp_feedback", options={"mrp_feedback": gains}, record=True)
    for spec, b in zip(quiet, batch, strict=True):
        assert b.status == "ok"
        assert_equal_engines(b, run_scalar(spec, "mrp_feedback",
                                           options={"mrp_feedback": gains}, record=True))
        I = np.array(spec.dispersed["plant.J_B"]).reshape(3, 3)
        tau = independent_mrp_feedback(b.series, PaperTrajectory(), 1.0 / spec.dispersed[
            "rate_hz"], 8.0, 25.0, 0.02, 0.05, I, np.array(gains["gyro_bias_rad_s"]))
        assert float(np.abs(tau - b.series["tau_B"]).max()) <= TOL
    # gyro noise, a nominal inertia, noisy attitude, delays: batch = scalar
    noisy = dict(gains, gyro_noise_std_rad_s=1e-4,
                 inertia_B=[20.0, 1.2, 0.9, 1.2, 17.0, 1.4, 0.9, 1.4, 15.0])
    some = specs[:2]
    for spec, b in zip(some, run_batch(some, "mrp_feedback", options={"mrp_feedback": noisy},
                                       record=True), strict=True):
        assert_equal_engines(b, run_scalar(spec, "mrp_feedback",
                                           options={"mrp_feedback": noisy}, record=True))


def test_mrp_feedback_regulation_converges_without_integral() -> None:
    base = base_scenario(40.0)
    base["reference"] = {"trajectory": "hold", "params": {"sigma_hold": [0.1, -0.2, 0.3]}}
    base["plant"]["omega0"] = [0.02, -0.01, 0.03]
    base["rate_hz"] = 20.0
    spec = make_trial(base, [], 0, 0)
    (r,) = run_batch([spec], "mrp_feedback", options={"mrp_feedback": {
        "K": 20.0, "P": 20.0, "Ki": 0.0}}, record=True)
    assert r.status == "ok"
    e = np.linalg.norm(r.series["e"], axis=1)
    w = np.linalg.norm(r.series["omega_BN_B"], axis=1)
    assert e[0] > 0.3 and e[-1] < 1e-4 and w[-1] < 1e-4
    assert r.metrics["time_e_below_0.001_s"] is not None


def test_mrp_feedback_error_is_taken_on_the_set_nearer_q_d() -> None:
    """The law works on the short set σ_BR and may bring the body to q_d the other way
    round: the MRP continued from the start then ends at the shadow of q_d (|q_d| = 1 on the
    paper's cone, so |q_d − σ| → 2) although the attitude is right; the campaign's e uses
    the measured set nearer q_d."""
    base = base_scenario(20.0)
    base["rate_hz"] = 50.0
    base["plant"]["sigma0"] = [-0.17764764295493138, -0.35989246405971753, -0.0151717046572083]
    base["plant"]["omega0"] = [-0.010199614406790234, 0.010675448300224677, 0.014051016211835693]
    spec = make_trial(base, [], 0, 0)
    (r,) = run_batch([spec], "mrp_feedback", record=True)
    q_d = np.array([PaperTrajectory().sample(t).q_d for t in r.series["t_s"]])
    continued = np.linalg.norm(q_d - r.series["sigma_BN"], axis=1)
    assert continued[-1] > 1.99  # the continued branch: the shadow of q_d
    assert r.metrics["e_norm_final"] < 5e-3
    assert np.allclose(np.linalg.norm(r.series["e"], axis=1)[-1], r.metrics["e_norm_final"])


# -- outcomes ------------------------------------------------------------------------------


def test_diverged_failed_and_rejecting_trials() -> None:
    base = base_scenario(4.0)
    good = make_trial(base, [], 0, 0)
    zoh = copy.deepcopy(base)
    zoh["controller"]["discretization"] = "zoh"  # diverges at 100 Hz (docs/algorithms.md)
    diverging = make_trial(zoh, [], 0, 1)
    spin = copy.deepcopy(base)
    spin["plant"]["omega0"] = [12.0, 0.0, 0.0]  # a runaway rate from the start
    runaway = make_trial(spin, [], 0, 2)
    broken = copy.deepcopy(base)
    broken["plant"]["J_B"] = [1.0, 0, 0, 0, -1.0, 0, 0, 0, 1.0]
    bad = TrialSpec(3, 0, broken, {})  # not through make_trial: the engine must cope
    tight = copy.deepcopy(base)
    tight["plant"]["sigma0"] = [0.5, 0.5, 0.3]
    tight["controller"]["max_attitude_norm"] = 0.75  # the node rejects the first samples
    rejected = make_trial(tight, [], 0, 4)
    trials = [good, diverging, runaway, bad, rejected]
    st: dict = {}
    out = run_batch(trials, "paper", record=True, stats=st)
    assert [r.status for r in out] == ["ok", "diverged", "diverged", "failed", "ok"]
    assert st["scalar"] == 0 and st["compiled"] == 4  # every trial compiled; bad failed
    assert "J_B" in out[3].error and "positive definite" in out[3].error
    assert out[3].metrics == {} and out[3].e_norm_1hz == []
    assert 1 < out[1].metrics["samples"] < 401
    assert out[2].metrics["samples"] == 1
    for r, spec in zip(out, trials, strict=True):
        if r.status != "failed":
            assert_equal_engines(r, run_scalar(spec, "paper", record=True))
    assert out[4].metrics["rejections"] > 0
    # a trial's numbers do not depend on its batch
    (alone,) = run_batch([good], "paper", record=True)
    assert alone.metrics == out[0].metrics and alone.e_norm_1hz == out[0].e_norm_1hz
    for name in SERIES:
        assert np.array_equal(alone.series[name], out[0].series[name])


def test_bad_controller_or_options_fail_every_trial() -> None:
    spec = make_trial(base_scenario(1.0), [], 0, 0)
    (r,) = run_batch([spec], "pid")
    assert r.status == "failed" and "pid" in r.error
    (r,) = run_batch([spec], "mrp_feedback", options={"mrp_feedback": {"Kp": 1.0}})
    assert r.status == "failed" and "mrp_feedback.Kp" in r.error
    (r,) = run_batch([spec], "nominal_inertia")
    assert r.status == "failed" and "nominal_inertia_B" in r.error
    assert run_scalar(spec, "mrp_feedback", options={"mrp_feedback": {"Kp": 1}}).status \
        == "failed"


# -- metrics -------------------------------------------------------------------------------


def test_streaming_metrics_equal_the_direct_computation() -> None:
    rng = np.random.default_rng(1)
    n = 1000
    t = np.arange(n) * 0.01
    e = np.exp(-t / 2.0)[:, None] * rng.normal(0, 0.2, (n, 3))
    tau = rng.normal(0, 1, (n, 3))
    e[950] = [0.02, 0, 0]  # a late excursion above 1e-2
    direct = error_metrics(t, e, tau)
    en = np.linalg.norm(e, axis=1)
    tn = np.linalg.norm(tau, axis=1)
    assert direct["e_norm_final"] == en[-1]
    assert np.isclose(direct["e_rms"], np.sqrt(np.mean(en**2)), rtol=1e-14)
    assert direct["time_e_below_0.01_s"] == t[951]
    for thr in (1e-2, 1e-3):
        assert direct[f"time_e_below_{thr:g}_s"] == settle_time(t, en, thr)
    assert direct["torque_norm_max_N_m"] == tn.max()
    assert np.isclose(direct["torque_effort_N2_m2_s"], np.sum(tn[:-1] ** 2 * 0.01),
                      rtol=1e-12)
    # fed in blocks, three runs, one stopping early at row 650
    acc = ErrorMetrics(3)
    E = np.stack([en, en[::-1], en], axis=1)
    T = np.stack([tn, tn, tn], axis=1)
    stop = np.array([n, n, 650])
    for b0 in range(0, n, 128):
        b1 = min(n, b0 + 128)
        acc.update(t[b0:b1], E[b0:b1], T[b0:b1], np.clip(stop - b0, 0, b1 - b0))
    for j, (ej, m) in enumerate(((en, n), (en[::-1], n), (en, 650))):
        one = error_metrics(t[:m], np.stack([ej[:m], 0 * ej[:m], 0 * ej[:m]], 1), tau[:m])
        got = acc.run_result(j)
        for key, x in one.items():
            assert (got[key] is None and x is None) or np.isclose(got[key], x, rtol=1e-12), key
    assert acc.run_result(1)["time_e_below_0.001_s"] is None  # ends above the threshold


def _error_metrics_of(t: np.ndarray, en: np.ndarray, tn: np.ndarray) -> dict:
    acc = ErrorMetrics(1)
    acc.update(t, en[:, None], tn[:, None])
    return acc.run_result(0)


def test_compiled_metrics_are_error_metrics_exactly() -> None:
    """series_metrics (the compiled engine's metrics), compiled and as Python, gives
    ErrorMetrics' numbers bit for bit: settled, never above, above at the end, one sample,
    a non-finite torque (a diverged trial's last sample), no sample."""
    fn = jit(series_metrics)
    thr = np.array(THRESHOLDS)
    rng = np.random.default_rng(7)
    n = 2001
    t = (np.arange(n, dtype=np.int64) * 10_000_000) * 1e-9
    base = np.exp(-t) * np.abs(rng.normal(0, 0.3, n))
    ends_above = base.copy()
    ends_above[-1] = 0.5
    never = np.full(n, 1e-5)
    late = base.copy()
    late[1500] = 0.02
    cases = [(base, n), (ends_above, n), (never, n), (late, n), (base, 1), (late, 1600)]
    tn = np.abs(rng.normal(0, 2.0, n))
    tn_nan = tn.copy()
    tn_nan[999] = np.nan
    for en, m in cases:
        for tau in (tn, tn_nan):
            want = _error_metrics_of(t[:m], en[:m], tau[:m])
            for f in (fn, series_metrics):
                out = np.zeros(len(THRESHOLDS) + 4)
                f(t, en, tau, m, thr, out)
                got = metrics_from_row(out)
                assert got.keys() == want.keys()
                for k, w in want.items():
                    g = got[k]
                    assert (g is None and w is None) or g == w or (
                        np.isnan(g) and np.isnan(w)), (k, m, g, w)
    out = np.zeros(len(THRESHOLDS) + 4)
    fn(t, base, tn, 0, thr, out)
    assert np.all(np.isnan(out))


def test_compiled_trial_metrics_are_error_metrics_exactly(specs: list[TrialSpec]) -> None:
    """A compiled trial's metrics equal ErrorMetrics on the same |e| (by the truth:
    metrics.truth_error of q_d and the recorded true σ_BN) and |τ| series."""
    from attitude_campaign.batch import reference_table
    from attitude_campaign.trial import trial_config
    from attitude_ctrl.metrics import truth_error

    for spec, r in zip(specs, run_batch(specs, "paper", record=True), strict=True):
        s = r.series
        q_d = reference_table(trial_config(spec))[:len(s["t_s"]), 0:3]
        en = np.array([math.sqrt(x * x + y * y + z * z) for x, y, z in (
            truth_error(a, b) for a, b in zip(q_d, s["sigma_BN"], strict=True))])
        tn = np.linalg.norm(s["tau_B"], axis=1)
        want = _error_metrics_of(s["t_s"], en, tn)
        assert {k: r.metrics[k] for k in want} == want
