"""The core engine against the scalar reference loop, and both against independent checks.

* paper / known_inertia: the vectorized batch equals the scalar loop (AdaptiveController,
  RigidBodyPlant, LoopExecutive) to <= 1e-9 in e, τ, θ̂ and the true state, on dispersed
  trials with noise, transport delays, two rates and torque limits; the scalar loop equals
  sim_plant.closed_loop.run_sampled.
* the batch plant equals RigidBodyPlant's RK4 bit for bit, shadow switches included.
* mrp_feedback: batch = scalar, and both = an independent implementation written here
  (rotation matrices and a matrix logarithm for σ_BR, Ṗ for ω̇_d); it converges in the
  regulation case with Ki = 0.
* outcomes: a diverging trial stops early in both engines, a raising one is "failed" and
  the rest go on, a trial the node would reject is flown by the scalar loop; a trial's
  numbers do not depend on the batch it is in.
* metrics: the streaming ErrorMetrics equals a direct computation and report.settle_time.

Cost: about 12 s.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from attitude_campaign.baselines import KNOWN_INERTIA_GAMMA
from attitude_campaign.batch import _Group, _inertia_columns, run_batch
from attitude_campaign.dispersions import parse_dispersions
from attitude_campaign.trial import TrialSpec, make_trial, run_scalar
from attitude_common.mrp import P_dot, P_of, mrp_to_dcm, theta_from_inertia
from attitude_ctrl.controller import ControllerParams
from attitude_ctrl.metrics import ErrorMetrics, error_metrics, settle_time
from attitude_ctrl.reference import PaperTrajectory
from launch_scripts.scenario import resolve_path
from sim_plant.closed_loop import run_sampled
from sim_plant.plant import PlantParams, RigidBodyPlant

SERIES = ("e", "tau_B", "theta_hat", "sigma_BN", "omega_BN_B")
TOL = 1e-9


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


@pytest.mark.parametrize("controller", ["paper", "known_inertia"])
def test_batch_equals_the_scalar_loop(specs: list[TrialSpec], controller: str) -> None:
    st: dict = {}
    batch = run_batch(specs, controller, record=True, stats=st)
    assert st == {"vectorized": len(specs), "scalar": 0, "group_errors": []}
    for spec, b in zip(specs, batch, strict=True):
        s = run_scalar(spec, controller, record=True)
        assert b.status == "ok"
        assert_same(b, s)
        assert b.index == spec.index and b.controller == controller
        if controller == "known_inertia":  # θ̂ held at the true inertia, no adaptation
            theta = theta_from_inertia(np.array(spec.dispersed["plant.J_B"]).reshape(3, 3))
            assert (b.series["theta_hat"] == theta).all()
            assert np.abs(s.series["theta_hat"] - theta).max() <= 1e-300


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


def test_batch_plant_is_the_rigid_body_plant_bit_for_bit() -> None:
    """_Group's RK4 on columns vs RigidBodyPlant.step on random inertias, torques and
    states crossing |σ| = 1 (shadow switches, continuous set tracked)."""
    rng = np.random.default_rng(5)
    B = 5
    Js = []
    for _ in range(B):
        m = rng.uniform(10, 20, 3)
        R = Rotation.random(random_state=rng).as_matrix()
        J = R @ np.diag(m) @ R.T
        Js.append(0.5 * (J + J.T))
    plants = [RigidBodyPlant(PlantParams(J_B=J, sigma0=tuple(rng.uniform(-0.6, 0.6, 3)),
                                         omega0=tuple(rng.uniform(-5, 5, 3))))
              for J in Js]
    g = _Group.__new__(_Group)
    J = np.array([p.params.body.J_B for p in plants])
    g.Jc = np.array(_inertia_columns(J))
    g.Kc = np.array(_inertia_columns(np.array([p.params.body.J_inv for p in plants])))
    g.X = np.array([np.concatenate([p.sigma_BN, p.omega_BN_B]) for p in plants]).T
    g.K1, g.K2, g.K3, g.K4, g.Yb = (np.empty((6, B)) for _ in range(5))
    g.sc, g.t3 = np.empty((4, B)), np.empty((4, 3, B))
    g.switches = np.zeros(B, dtype=np.int64)
    g.cont_flip = np.zeros(B, dtype=bool)
    g.substeps = 4
    g.noisy = None
    n_switch = 0
    for _ in range(300):
        tau = rng.normal(0, 3, (3, B))
        for j, p in enumerate(plants):
            p.step(tau[:, j], 0.01)
        g._rk4(np.ascontiguousarray(tau), 0.01)
        n_switch += int(g.switches.sum())
        assert np.array_equal(g.X[0:3], np.array([p.sigma_BN_short for p in plants]).T)
        assert np.array_equal(g.X[3:6], np.array([p.omega_BN_B for p in plants]).T)
        assert np.array_equal(g._true_sigma(), np.array([p.sigma_BN for p in plants]).T)
        assert np.array_equal(g._publish(0), np.array([p.measurement() for p in plants]).T)
    assert n_switch > 5  # the set switching was exercised


# -- mrp_feedback ----------------------------------------------------------------------


def independent_mrp_feedback(series: dict, traj, period_s: float, K: float, P: float,
                             Ki: float, limit: float, I: np.ndarray, bias: np.ndarray
                             ) -> np.ndarray:
    """Basilisk's mrpFeedback (controlLawType 0) fed the recorded states, written
    independently: σ_BR from the matrix logarithm of [BR] = [BN][RN]ᵀ, ω̇_d = Ṗ q̇_d + P q̈_d,
    matrices throughout."""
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
            z_int = np.clip(z_int + K * (period_s if n else 0.0) * sigma_BR, -limit, limit)
            z = z_int + I @ d_w
        L = (K * sigma_BR + P * d_w + P * Ki * z - np.cross(w_RN_B + Ki * z, I @ omega)
             + I @ (np.cross(omega, w_RN_B) - dw_RN_B))
        out.append(-L)
    return np.array(out)


def test_mrp_feedback_batch_scalar_and_independent(specs: list[TrialSpec]) -> None:
    gains = {"K": 8.0, "P": 25.0, "Ki": 0.02, "integral_limit": 0.05,
             "gyro_bias_rad_s": [1e-3, -2e-3, 5e-4]}
    ds = parse_dispersions({k: v for k, v in DISPERSED.items()
                            if k not in ("plant.noise_std", "plant.torque_limit_N_m")})
    quiet = [make_trial(base_scenario(3.0), ds, 12, i) for i in range(2)]
    batch = run_batch(quiet, "mrp_feedback", options={"mrp_feedback": gains}, record=True)
    for spec, b in zip(quiet, batch, strict=True):
        assert b.status == "ok"
        assert_same(b, run_scalar(spec, "mrp_feedback", options={"mrp_feedback": gains},
                                  record=True))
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
        assert_same(b, run_scalar(spec, "mrp_feedback", options={"mrp_feedback": noisy},
                                  record=True))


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


def test_diverged_failed_and_fallback_trials() -> None:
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
    assert st["scalar"] == 1 and st["vectorized"] == 3  # rejected -> scalar; bad failed
    assert "J_B" in out[3].error and "positive definite" in out[3].error
    assert out[3].metrics == {} and out[3].e_norm_1hz == []
    assert 1 < out[1].metrics["samples"] < 401
    assert out[2].metrics["samples"] == 1
    for r, spec in zip(out, trials, strict=True):
        if r.status != "failed":
            assert_same(r, run_scalar(spec, "paper", record=True))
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
    assert run_scalar(spec, "mrp_feedback", options={"mrp_feedback": {"Kp": 1}}).status \
        == "failed"
    assert KNOWN_INERTIA_GAMMA[0] == 5e-324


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
