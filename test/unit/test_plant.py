"""Rigid-body plant: conservation laws, RK4 vs DOP853, an independent quaternion
integration, the options (saturation, disturbance, noise, shadow switching) and validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.integrate import solve_ivp

from sim_plant.dynamics import (
    RigidBodyParams,
    angular_momentum_N,
    dcm_BN,
    kinetic_energy,
    rigid_body_rhs,
)
from sim_plant.plant import DisturbanceParams, NonFiniteTorqueError, PlantParams, RigidBodyPlant

J_PAPER = np.array([[20.0, 1.2, 0.9], [1.2, 17.0, 1.4], [0.9, 1.4, 15.0]])


# -- independent references written here --------------------------------------------------
def _quat_rhs(t: float, y: np.ndarray, J: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Scalar-first Euler parameters β and Euler's equations (Schaub & Junkins eq. 3.104)."""
    b0, b1, b2, b3 = y[:4]
    w = y[4:]
    B = 0.5 * np.array([[-b1, -b2, -b3], [b0, -b3, b2], [b3, b0, -b1], [-b2, b1, b0]])
    wdot = np.linalg.solve(J, tau - np.cross(w, J @ w))
    return np.concatenate([B @ w, wdot])


def _mrp_to_beta(s: np.ndarray) -> np.ndarray:
    ss = s @ s
    return np.concatenate([[(1 - ss) / (1 + ss)], 2 * s / (1 + ss)])


def _beta_to_short_mrp(b: np.ndarray) -> np.ndarray:
    b = b / np.linalg.norm(b)
    if b[0] < 0:
        b = -b
    return b[1:] / (1 + b[0])


def _short(s: np.ndarray) -> np.ndarray:
    ss = s @ s
    return -s / ss if ss > 1.0 else s


def _rk4_reference(
    x: np.ndarray, u: np.ndarray, h: float, n: int, body: RigidBodyParams
) -> np.ndarray:
    """Textbook RK4 on rigid_body_rhs (numpy), with the same short-set switching."""
    dt = h / n
    for _ in range(n):
        k1 = rigid_body_rhs(0.0, x, u, body)
        k2 = rigid_body_rhs(0.0, x + 0.5 * dt * k1, u, body)
        k3 = rigid_body_rhs(0.0, x + 0.5 * dt * k2, u, body)
        k4 = rigid_body_rhs(0.0, x + dt * k3, u, body)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[:3] = _short(x[:3])
    return x


vec_small = arrays(np.float64, 3, elements=st.floats(-0.6, 0.6))


@settings(max_examples=40, deadline=None)
@given(vec_small, vec_small, vec_small, st.integers(1, 6))
def test_fast_rk4_equals_textbook_rk4_on_rhs(
    s0: np.ndarray, w0: np.ndarray, tau: np.ndarray, substeps: int
) -> None:
    pp = PlantParams(sigma0=tuple(s0), omega0=tuple(w0), substeps=substeps)
    plant = RigidBodyPlant(pp)
    plant.step(tau, 0.05)
    ref = _rk4_reference(np.concatenate([s0, w0]), tau, 0.05, substeps, pp.body)
    np.testing.assert_allclose(plant.sigma_BN_short, ref[:3], atol=1e-13)
    np.testing.assert_allclose(plant.omega_BN_B, ref[3:], atol=1e-13)


def test_rhs_is_euler_plus_mrp_kinematics() -> None:
    body = RigidBodyParams(J_PAPER)
    x = np.array([0.1, -0.2, 0.3, 0.4, -0.5, 0.6])
    u = np.array([1.0, 2.0, -3.0])
    dx = rigid_body_rhs(0.0, x, u, body)
    s, w = x[:3], x[3:]
    B = (1 - s @ s) * np.eye(3) + 2 * np.array(
        [[0, -s[2], s[1]], [s[2], 0, -s[0]], [-s[1], s[0], 0]]
    ) + 2 * np.outer(s, s)
    np.testing.assert_allclose(dx[:3], 0.25 * B @ w, atol=1e-15)
    np.testing.assert_allclose(J_PAPER @ dx[3:] + np.cross(w, J_PAPER @ w), u, atol=1e-13)


def test_torque_free_conservation_over_1000_s() -> None:
    """Zero torque, 1000 s at 100 Hz with the default 4 RK4 substeps: inertial angular
    momentum and kinetic energy conserved to 1e-9 relative (measured ~2e-13)."""
    plant = RigidBodyPlant(PlantParams(sigma0=(0.1, -0.2, 0.3), omega0=(0.3, -0.2, 0.5)))
    H0 = plant.angular_momentum_N()
    T0 = plant.kinetic_energy()
    zero = np.zeros(3)
    worst_H = worst_T = 0.0
    for i in range(100_000):
        plant.step(zero, 0.01)
        if i % 500 == 499:
            worst_H = max(worst_H, np.linalg.norm(plant.angular_momentum_N() - H0))
            worst_T = max(worst_T, abs(plant.kinetic_energy() - T0))
    assert plant.t_s == pytest.approx(1000.0, abs=1e-9)
    assert worst_H <= 1e-9 * np.linalg.norm(H0)
    assert worst_T <= 1e-9 * T0
    # the motion is not trivial: the body tumbles (the MRP changes a lot)
    assert np.linalg.norm(plant.omega_BN_B - np.array([0.3, -0.2, 0.5])) > 0.05


def test_momentum_helpers_match_definitions() -> None:
    body = RigidBodyParams(J_PAPER)
    s = np.array([0.2, 0.1, -0.4])
    w = np.array([0.1, 0.2, 0.3])
    assert kinetic_energy(w, body) == pytest.approx(0.5 * w @ J_PAPER @ w)
    # H_N = [NB] J ω; with the quaternion DCM written here
    b = _mrp_to_beta(s)
    b0, v = b[0], b[1:]
    S = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    C = (b0 * b0 - v @ v) * np.eye(3) + 2 * np.outer(v, v) - 2 * b0 * S
    np.testing.assert_allclose(dcm_BN(s), C, atol=1e-14)
    np.testing.assert_allclose(angular_momentum_N(s, w, body), C.T @ J_PAPER @ w, atol=1e-14)


def _torque_schedule(k: int) -> np.ndarray:
    return np.array([math.sin(0.3 * k), math.cos(0.2 * k), 0.5 * math.sin(0.05 * k)])


def test_rk4_matches_dop853_and_independent_quaternion_integration() -> None:
    """20 s of a tumbling body under a piecewise-constant torque (the MRP crosses |σ| = 1)."""
    dist = DisturbanceParams(constant_N_m=(0.05, 0.0, -0.02), sin_amplitude_N_m=(0.1, 0.2, 0.0),
                             sin_freq_rad_s=0.7, sin_phase_rad=(0.0, 1.0, 0.0))
    common = {"sigma0": (0.3, -0.4, 0.5), "omega0": (0.2, 0.5, -0.3), "disturbance": dist}
    rk4 = RigidBodyPlant(PlantParams(**common))
    dop = RigidBodyPlant(PlantParams(**common, integrator="dop853"))
    h = 0.02
    y = np.concatenate([_mrp_to_beta(np.array(common["sigma0"])), common["omega0"]])
    switched = False
    for k in range(1000):
        tau = _torque_schedule(k)
        rk4.step(tau, h)
        dop.step(tau, h)
        t0 = k * h

        def f(t: float, yy: np.ndarray, tau: np.ndarray = tau) -> np.ndarray:
            td = np.array(dist.constant_N_m) + np.array(dist.sin_amplitude_N_m) * np.sin(
                0.7 * t + np.array([0.0, 1.0, 0.0])
            )
            return _quat_rhs(t, yy, J_PAPER, tau + td)

        y = solve_ivp(f, (t0, t0 + h), y, method="DOP853", rtol=1e-12, atol=1e-13).y[:, -1]
        if k % 100 == 99:
            sq = _beta_to_short_mrp(y[:4])
            np.testing.assert_allclose(rk4.sigma_BN_short, sq, atol=1e-9)
            np.testing.assert_allclose(dop.sigma_BN_short, sq, atol=1e-10)
            np.testing.assert_allclose(rk4.omega_BN_B, y[4:], atol=1e-9)
            np.testing.assert_allclose(dop.omega_BN_B, y[4:], atol=1e-10)
            switched |= bool(np.linalg.norm(rk4.sigma_BN) > 1.0)
    assert switched  # the continuous branch went past 180°, through the internal switching
    np.testing.assert_allclose(dcm_BN(rk4.sigma_BN), dcm_BN(rk4.sigma_BN_short), atol=1e-12)


def test_saturation_and_nonfinite_torque() -> None:
    plant = RigidBodyPlant(PlantParams(torque_limit_N_m=0.5))
    ref = RigidBodyPlant(PlantParams())
    plant.step(np.array([2.0, -3.0, 0.1]), 0.1)
    ref.step(np.array([0.5, -0.5, 0.1]), 0.1)
    np.testing.assert_array_equal(plant.tau_applied_B, [0.5, -0.5, 0.1])
    np.testing.assert_allclose(plant.omega_BN_B, ref.omega_BN_B, atol=0)
    before = (plant.t_s, plant.stamp_ns, plant.state.tolist(), plant.measurement().tolist())
    for bad in ([np.nan, 0, 0], [0, np.inf, 0], [1.0, 2.0]):
        with pytest.raises(NonFiniteTorqueError, match="tau_B"):
            plant.step(np.array(bad), 0.1)
    with pytest.raises(ValueError, match="period_s"):
        plant.step(np.zeros(3), 0.0)
    after = (plant.t_s, plant.stamp_ns, plant.state.tolist(), plant.measurement().tolist())
    assert after == before
    assert issubclass(NonFiniteTorqueError, ValueError)


def test_constant_disturbance_adds_to_the_torque() -> None:
    a = RigidBodyPlant(PlantParams(disturbance=DisturbanceParams(constant_N_m=(0.1, 0.2, 0.3))))
    b = RigidBodyPlant(PlantParams())
    for _ in range(50):
        a.step(np.array([1.0, 0.0, 0.0]), 0.01)
        b.step(np.array([1.1, 0.2, 0.3]), 0.01)
    np.testing.assert_allclose(a.state, b.state, atol=1e-15)
    np.testing.assert_array_equal(a.tau_applied_B, [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(a.tau_disturbance_B, [0.1, 0.2, 0.3])


def test_measurement_noise_is_seeded_and_has_the_right_spread() -> None:
    pp = PlantParams(noise_std=1e-3, noise_seed=7)
    a, b = RigidBodyPlant(pp), RigidBodyPlant(pp)
    c = RigidBodyPlant(PlantParams(noise_std=1e-3, noise_seed=8))
    samples = []
    for _ in range(2000):
        assert np.array_equal(a.measurement(), a.measurement())  # one draw per sample
        assert np.array_equal(a.measurement(), b.measurement())
        samples.append(a.measurement() - a.sigma_BN)
        a.step(np.zeros(3), 0.01)
        b.step(np.zeros(3), 0.01)
    assert not np.array_equal(a.measurement(), c.measurement())
    s = np.array(samples)
    assert s.std() == pytest.approx(1e-3, rel=0.05)
    assert abs(s.mean()) < 1e-4
    # truth is untouched by noise
    np.testing.assert_array_equal(a.sigma_BN, np.zeros(3))
    a.reset()
    np.testing.assert_array_equal(a.measurement() - a.sigma_BN, samples[0])


def test_shadow_switching_of_the_published_measurement() -> None:
    """Spin about z at 1 rad/s for 10 s (570°): the continuous MRP runs past |σ| = 1 and
    grows; with shadow_switch_norm = 1.5 the published one stays ≤ 1.5 and switches with
    hysteresis; both always describe the true attitude."""
    spin = {"omega0": (0.0, 0.0, 1.0), "J_B": np.diag([10.0, 10.0, 10.0])}
    off = RigidBodyPlant(PlantParams(**spin))
    on = RigidBodyPlant(PlantParams(**spin, shadow_switch_norm=1.5))
    prev = off.measurement()
    n_switch = 0
    max_on = max_off = 0.0
    for _ in range(1000):
        off.step(np.zeros(3), 0.01)
        on.step(np.zeros(3), 0.01)
        m_off, m_on = off.measurement(), on.measurement()
        if off.t_s < 5.5:  # before 315°: the continuous branch has no jumps
            assert np.linalg.norm(m_off - prev) < 0.1
        prev = m_off
        np.testing.assert_array_equal(m_off, off.sigma_BN)
        np.testing.assert_allclose(dcm_BN(m_on), dcm_BN(on.sigma_BN), atol=1e-9)
        max_on = max(max_on, float(np.linalg.norm(m_on)))
        max_off = max(max_off, float(np.linalg.norm(m_off)))
        if np.linalg.norm(m_on) < 1.0 / 1.5 + 1e-3 and np.linalg.norm(m_off) > 1.5:
            n_switch += 1
    assert max_on <= 1.5 + 1e-9
    assert n_switch > 0
    # the continuous branch went far past the switching norm: near 360° it is huge (and after
    # 360° it continues as tan(φ/4) < 0: the one genuine discontinuity of MRPs)
    assert max_off > 20.0
    assert off.sigma_BN[2] == pytest.approx(math.tan(10.0 / 4.0), abs=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"J_B": [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]}, "J_B: not symmetric"),
        ({"J_B": np.diag([1.0, -1.0, 2.0])}, "J_B: not positive definite"),
        ({"J_B": np.eye(4)}, "J_B"),
        ({"J_B": [[1, 0, 0], [0, np.nan, 0], [0, 0, 1]]}, "J_B: not finite"),
        ({"sigma0": (0, np.nan, 0)}, "sigma0"),
        ({"omega0": (0, 0)}, "omega0"),
        ({"substeps": 0}, "substeps"),
        ({"substeps": 2.5}, "substeps"),
        ({"integrator": "euler"}, "integrator"),
        ({"torque_limit_N_m": 0.0}, "torque_limit_N_m"),
        ({"torque_limit_N_m": np.nan}, "torque_limit_N_m"),
        ({"noise_std": -1.0}, "noise_std"),
        ({"noise_seed": 1.5}, "noise_seed"),
        ({"shadow_switch_norm": 0.5}, "shadow_switch_norm"),
    ],
)
def test_plant_parameter_validation(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        PlantParams(**kwargs)


def test_disturbance_and_body_validation() -> None:
    with pytest.raises(ValueError, match="constant_N_m"):
        DisturbanceParams(constant_N_m=(0.0, math.inf, 0.0))
    with pytest.raises(ValueError, match="sin_freq_rad_s"):
        DisturbanceParams(sin_freq_rad_s=math.nan)
    with pytest.raises(ValueError, match="J_B: not positive definite"):
        RigidBodyParams(np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
    body = RigidBodyParams()
    np.testing.assert_allclose(body.J_B, J_PAPER)
    np.testing.assert_allclose(body.J_inv @ body.J_B, np.eye(3), atol=1e-14)
    assert PlantParams(J_B=list(J_PAPER.ravel())).body == body


def test_reset_restores_initial_state() -> None:
    plant = RigidBodyPlant(PlantParams(sigma0=(0.0, 0.0, 2.0), omega0=(0.1, 0.0, 0.0)))
    np.testing.assert_allclose(plant.sigma_BN, [0.0, 0.0, 2.0])  # long branch as given
    for _ in range(10):
        plant.step(np.ones(3), 0.1)
    plant.reset()
    assert plant.t_s == 0.0 and plant.stamp_ns == 0
    np.testing.assert_allclose(plant.sigma_BN, [0.0, 0.0, 2.0])
    np.testing.assert_allclose(plant.omega_BN_B, [0.1, 0.0, 0.0])
