"""MRP kinematics and regressor identities of equations.md, property-based.

Reference formulas are written here from the paper's definitions (eq. 5, 7, 13): J*, C* via
eq. 7, derivatives by central finite differences, inverses by np.linalg.inv.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from attitude_common.mrp import (
    THETA_ORDER,
    Lambda,
    P_dot,
    P_of,
    T_ddot,
    T_dot,
    T_of,
    inertia_from_theta,
    mrp_to_dcm,
    mrp_to_quat,
    nearer_mrp_set,
    quat_compose,
    quat_to_dcm,
    quat_to_mrp,
    regressor_W,
    regressor_W_dot,
    shadow_set,
    skew,
    theta_from_inertia,
)
from attitude_ctrl import _vec3 as v3

SETTINGS = settings(max_examples=60, deadline=None)
finite = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
vec = arrays(np.float64, 3, elements=finite)
theta_st = arrays(np.float64, 6, elements=st.floats(-30.0, 30.0))


def _T_ref(q: np.ndarray) -> np.ndarray:
    """Eq. 5 written out element by element."""
    q1, q2, q3 = q
    s = q @ q
    a = 0.5 * (1.0 - s)
    return 0.5 * np.array(
        [
            [a + q1 * q1, q1 * q2 - q3, q1 * q3 + q2],
            [q1 * q2 + q3, a + q2 * q2, q2 * q3 - q1],
            [q1 * q3 - q2, q2 * q3 + q1, a + q3 * q3],
        ]
    )


def _Jstar_Cstar(J: np.ndarray, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, ...]:
    """Eq. 7: J* = PᵀJP, C* = −J*ṪP − PᵀS(JPq̇)P, with P = inv(T) numerically."""
    P = np.linalg.inv(_T_ref(q))
    h = 1e-6
    Td = (_T_ref(q + h * qd) - _T_ref(q - h * qd)) / (2 * h)  # Ṫ by finite difference
    Js = P.T @ J @ P
    Cs = -Js @ Td @ P - P.T @ skew(J @ P @ qd) @ P
    return Js, Cs


def _random_spd(theta: np.ndarray) -> np.ndarray:
    A = inertia_from_theta(theta)
    return A @ A.T + np.eye(3)


@SETTINGS
@given(vec, vec)
def test_skew_is_cross_product(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_allclose(skew(a) @ b, np.cross(a, b), atol=1e-14)


@SETTINGS
@given(vec)
def test_T_matches_eq5_and_P_is_its_inverse(q: np.ndarray) -> None:
    np.testing.assert_allclose(T_of(q), _T_ref(q), atol=1e-14)
    np.testing.assert_allclose(P_of(q) @ T_of(q), np.eye(3), atol=1e-11)
    np.testing.assert_allclose(P_of(q), np.linalg.inv(_T_ref(q)), rtol=1e-10, atol=1e-10)


@SETTINGS
@given(vec, vec)
def test_T_dot_T_ddot_P_dot_match_finite_differences(q: np.ndarray, qd: np.ndarray) -> None:
    h = 1e-5
    qdd = np.array([0.3, -0.2, 0.5])

    def path(t: float) -> np.ndarray:
        return q + qd * t + 0.5 * qdd * t * t

    def vel(t: float) -> np.ndarray:
        return qd + qdd * t

    fd = (T_of(path(h)) - T_of(path(-h))) / (2 * h)
    np.testing.assert_allclose(T_dot(q, qd), fd, atol=1e-8)
    fd2 = (T_dot(path(h), vel(h)) - T_dot(path(-h), vel(-h))) / (2 * h)
    np.testing.assert_allclose(T_ddot(q, qd, qdd), fd2, atol=1e-8)
    fdp = (P_of(path(h)) - P_of(path(-h))) / (2 * h)
    scale = max(1.0, float(np.abs(fdp).max()))
    np.testing.assert_allclose(P_dot(q, qd), fdp, atol=1e-7 * scale)


@SETTINGS
@given(vec, theta_st)
def test_Lambda_linear_parametrization(x: np.ndarray, theta: np.ndarray) -> None:
    """J x = Λ(x) θ (eq. 12) for θ in THETA_ORDER."""
    J = inertia_from_theta(theta)
    np.testing.assert_allclose(J @ x, Lambda(x) @ theta, atol=1e-12)
    np.testing.assert_allclose(theta_from_inertia(J), theta)
    assert THETA_ORDER == ("J11", "J22", "J33", "J12", "J13", "J23")
    assert J[0, 1] == theta[3] and J[0, 2] == theta[4] and J[1, 2] == theta[5]


@SETTINGS
@given(vec, vec, vec, theta_st)
def test_regressor_W_equals_eq7_dynamics(
    q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, theta: np.ndarray
) -> None:
    """W(q, q̇, q̈) θ = J*(q) q̈ + C*(q, q̇) q̇ (eq. 10) with J*, C* from eq. 7."""
    J = _random_spd(theta)
    Js, Cs = _Jstar_Cstar(J, q, qd)
    lhs = regressor_W(q, qd, qdd) @ theta_from_inertia(J)
    rhs = Js @ qdd + Cs @ qd
    scale = max(1.0, float(np.abs(rhs).max()))
    np.testing.assert_allclose(lhs, rhs, atol=1e-6 * scale)


@SETTINGS
@given(vec, vec, vec, theta_st)
def test_half_Jstar_dot_minus_Cstar_is_skew(
    q: np.ndarray, qd: np.ndarray, x: np.ndarray, theta: np.ndarray
) -> None:
    """xᵀ(½J̇* − C*)x = 0 (eq. 9); J̇* by a finite difference along q̇.

    The difference is taken along the unit direction of q̇ with a step of h and scaled by
    |q̇| afterwards: a step of h·q̇ itself shrinks with a small q̇ (hypothesis found
    |q̇| = 6e-8) until the difference is rounding noise."""
    J = _random_spd(theta)
    h = 1e-6
    speed = float(np.linalg.norm(qd))
    u = qd / speed if speed > 0.0 else qd
    Jp, _ = _Jstar_Cstar(J, q + h * u, qd)
    Jm, _ = _Jstar_Cstar(J, q - h * u, qd)
    _, Cs = _Jstar_Cstar(J, q, qd)
    N = 0.5 * speed * (Jp - Jm) / (2 * h) - Cs
    scale = max(1.0, float(np.abs(N).max()))
    np.testing.assert_allclose(N + N.T, np.zeros((3, 3)), atol=1e-6 * scale)
    assert abs(x @ N @ x) <= 1e-6 * scale * max(1.0, float(x @ x))


def test_skew_property_is_not_trivial() -> None:
    """The eq. 9 check above can fail: C* alone is not skew-symmetric, nor is ½J̇*."""
    J = np.array([[20.0, 1.2, 0.9], [1.2, 17.0, 1.4], [0.9, 1.4, 15.0]])
    q, qd = np.array([0.3, -0.2, 0.5]), np.array([0.1, 0.4, -0.3])
    Js, Cs = _Jstar_Cstar(J, q, qd)
    assert float(np.abs(Cs + Cs.T).max()) > 1e-2
    Jp, _ = _Jstar_Cstar(J, q + 1e-6 * qd, qd)
    assert float(np.abs(Jp - Js).max()) > 1e-6


@SETTINGS
@given(vec, vec, vec, vec)
def test_regressor_W_dot_matches_finite_difference(
    q: np.ndarray, q1: np.ndarray, q2: np.ndarray, q3: np.ndarray
) -> None:
    """Analytic Ẇ along a cubic path q(t) = q + q1 t + q2 t²/2 + q3 t³/6 vs central FD."""
    h = 1e-6

    def W_at(t: float) -> np.ndarray:
        return regressor_W(
            q + q1 * t + q2 * t * t / 2 + q3 * t**3 / 6, q1 + q2 * t + q3 * t * t / 2, q2 + q3 * t
        )

    fd = (W_at(h) - W_at(-h)) / (2 * h)
    Wd = regressor_W_dot(q, q1, q2, q3)
    scale = max(1.0, float(np.abs(Wd).max()))
    np.testing.assert_allclose(Wd, fd, atol=2e-6 * scale)


@SETTINGS
@given(vec, vec, vec, vec, vec, theta_st)
def test_float_fast_path_matches_matrix_formulas(
    q: np.ndarray, q1: np.ndarray, q2: np.ndarray, q3: np.ndarray, x: np.ndarray, th: np.ndarray
) -> None:
    """attitude_ctrl._vec3 (the controller's hot path) equals the numpy matrix versions."""
    t = tuple
    W = regressor_W(q, q1, q2)
    Wd = regressor_W_dot(q, q1, q2, q3)
    w, wd, wdd = v3.ref_rates(t(q), t(q1), t(q2), t(q3))
    scale = max(1.0, float(np.abs(W).max()), float(np.abs(Wd).max())) * max(1.0, np.abs(x).max())
    np.testing.assert_allclose(v3.WT_mul(t(q), w, wd, t(x)), W.T @ x, atol=1e-11 * scale)
    np.testing.assert_allclose(
        v3.WdotT_mul(t(q), t(q1), w, wd, wdd, t(x)), Wd.T @ x, atol=1e-11 * scale
    )
    np.testing.assert_allclose(v3.P_mul(t(q), t(x)), P_of(q) @ x, atol=1e-12 * scale)
    np.testing.assert_allclose(v3.PT_mul(t(q), t(x)), P_of(q).T @ x, atol=1e-12 * scale)
    np.testing.assert_allclose(v3.TT_mul(t(q), t(x)), T_of(q).T @ x, atol=1e-12 * scale)
    np.testing.assert_allclose(v3.Tdot_mul(t(q), t(q1), t(x)), T_dot(q, q1) @ x, atol=1e-12 * scale)
    np.testing.assert_allclose(v3.J_mul(t(th), t(x)), inertia_from_theta(th) @ x, atol=1e-11 * 30)
    # W θ through Ĵ: Pᵀ[Ĵ ω̇ + ω × Ĵ ω]
    jw, jwd = np.array(v3.J_mul(t(th), w)), np.array(v3.J_mul(t(th), wd))
    wth = v3.PT_mul(t(q), t(jwd + np.cross(w, jw)))
    np.testing.assert_allclose(wth, W @ th, atol=1e-10 * scale * 30)


@SETTINGS
@given(vec)
def test_quaternion_dcm_and_shadow_round_trips(q: np.ndarray) -> None:
    C = mrp_to_dcm(q)
    np.testing.assert_allclose(C @ C.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(C) == pytest.approx(1.0, abs=1e-12)
    quat = mrp_to_quat(q)
    assert np.linalg.norm(quat) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(quat_to_dcm(quat), C, atol=1e-12)
    np.testing.assert_allclose(quat_to_mrp(quat, short=False), q, atol=1e-10)
    short = quat_to_mrp(quat)
    assert np.linalg.norm(short) <= 1.0 + 1e-12
    np.testing.assert_allclose(mrp_to_dcm(short), C, atol=1e-12)
    if float(q @ q) > 1e-6:
        sh = shadow_set(q)
        np.testing.assert_allclose(mrp_to_dcm(sh), C, atol=1e-9)
        np.testing.assert_allclose(shadow_set(sh), q, rtol=1e-12, atol=1e-12)


def test_mrp_convention_rotation_about_z() -> None:
    """σ = ẑ tan(φ/4) is a rotation by φ: [BN] maps inertial x̂ to (cos φ, −sin φ, 0)."""
    phi = 0.7
    C = mrp_to_dcm(np.array([0.0, 0.0, np.tan(phi / 4)]))
    np.testing.assert_allclose(C @ [1.0, 0.0, 0.0], [np.cos(phi), -np.sin(phi), 0.0], atol=1e-14)
    quat = mrp_to_quat(np.array([0.0, 0.0, np.tan(phi / 4)]))
    np.testing.assert_allclose(quat, [0.0, 0.0, np.sin(phi / 2), np.cos(phi / 2)], atol=1e-14)


@SETTINGS
@given(vec, vec)
def test_quat_compose_is_dcm_product(a: np.ndarray, b: np.ndarray) -> None:
    Q = quat_compose(mrp_to_quat(a), mrp_to_quat(b))
    np.testing.assert_allclose(quat_to_dcm(Q), mrp_to_dcm(a) @ mrp_to_dcm(b), atol=1e-12)


def test_shapes_and_errors() -> None:
    with pytest.raises(ValueError, match="sigma"):
        T_of(np.zeros(4))
    with pytest.raises(ValueError, match="theta"):
        inertia_from_theta(np.zeros(5))
    with pytest.raises(ValueError, match="sigma"):
        shadow_set(np.zeros(3))
    with pytest.raises(ValueError, match="quat"):
        quat_to_mrp(np.zeros(4))
    assert regressor_W(np.zeros(3), np.zeros(3), np.zeros(3)).shape == (3, 6)


@SETTINGS
@given(vec, vec)
def test_nearer_mrp_set_is_the_same_attitude_and_the_nearer_one(q: np.ndarray,
                                                                 r: np.ndarray) -> None:
    """nearer_mrp_set: the same attitude, never farther from the reference than the other
    set, and the closed form the controller uses (shadow nearer r iff 2 σ·r < |σ|² − 1)."""
    got, shadowed = nearer_mrp_set(q, r)
    s = float(q @ q)
    if s < 1e-6:
        assert not shadowed
        np.testing.assert_array_equal(got, q)
        return
    other = q if shadowed else shadow_set(q)
    np.testing.assert_allclose(mrp_to_dcm(got), mrp_to_dcm(q), atol=1e-9)
    assert np.linalg.norm(got - r) <= np.linalg.norm(other - r)
    # the two sets are |σ| + 1/|σ| ≥ 2 apart
    gap = np.linalg.norm(q - shadow_set(q))
    assert gap == pytest.approx(np.sqrt(s) + 1.0 / np.sqrt(s), rel=1e-12) and gap >= 2.0 - 1e-12
    margin = 2.0 * float(q @ r) - (s - 1.0)
    if abs(margin) > 1e-9 * (1.0 + s + abs(float(q @ r))):
        assert shadowed == (margin < 0.0)


@SETTINGS
@given(vec, arrays(np.float64, 3, elements=st.floats(-0.99, 0.99)))
def test_nearer_mrp_set_follows_a_branch_that_moves_less_than_one(q: np.ndarray,
                                                                    step: np.ndarray) -> None:
    """Whatever set the next point is given in, the choice nearer the previous point of a
    continuous branch is the branch's next point when it moved less than 1."""
    step = step * (0.99 / max(1.0, float(np.linalg.norm(step))))  # |Δ| < 1
    nxt = q + step
    if float(nxt @ nxt) < 1e-6:
        return
    for given_q in (nxt, shadow_set(nxt)):
        got, _ = nearer_mrp_set(given_q, q)
        np.testing.assert_allclose(got, nxt, rtol=1e-12, atol=1e-12)


def test_nearer_mrp_set_edge_cases() -> None:
    np.testing.assert_array_equal(nearer_mrp_set(np.zeros(3), np.ones(3))[0], np.zeros(3))
    big = np.array([1e160, 1e160, 1e160])  # |σ|² overflows: no computable shadow
    got, shadowed = nearer_mrp_set(big, np.zeros(3))
    assert not shadowed and np.array_equal(got, big)
    got, shadowed = nearer_mrp_set(np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 1.0]))
    assert shadowed and np.array_equal(got, [0.0, 0.0, 1.0])  # 180°: −σ is the shadow
    with pytest.raises(ValueError, match="sigma_ref"):
        nearer_mrp_set(np.zeros(3), np.zeros(2))
