"""Modified Rodrigues parameter (MRP) kinematics and the inertia regressor (equations.md).

Conventions (Schaub & Junkins, the paper's eq. 4-5):

* ``sigma_BN``: MRP of body frame B relative to inertial frame N, ``k_hat * tan(phi/4)``
  (dimensionless). Singular only at an eigenangle of 2π (|σ| → ∞).
* ``mrp_to_dcm(sigma_BN)`` is ``[BN]``: it maps inertial components to body components,
  ``v_B = [BN] v_N``.
* Quaternions are **scalar-last** ``[x, y, z, w]`` (the ROS ``geometry_msgs/Quaternion``
  order), with ``w = cos(phi/2)`` and ``sigma = [x, y, z] / (1 + w)``.
* ``theta = [J11, J22, J33, J12, J13, J23]`` in kg·m² (paper eq. 11, ``THETA_ORDER``).

The functions here build full matrices with numpy and are meant for clarity, tests and
non-real-time use; the controller's hot path uses the allocation-free scalar versions in
``attitude_ctrl._vec3`` (checked against these in the tests).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "THETA_ORDER",
    "Lambda",
    "P_dot",
    "P_of",
    "T_ddot",
    "T_dot",
    "T_of",
    "inertia_from_theta",
    "mrp_to_dcm",
    "mrp_to_quat",
    "nearer_mrp_set",
    "omega_from_mrp_rates",
    "quat_compose",
    "quat_to_dcm",
    "quat_to_mrp",
    "regressor_W",
    "regressor_W_dot",
    "shadow_set",
    "skew",
    "theta_from_inertia",
]

THETA_ORDER: tuple[str, ...] = ("J11", "J22", "J33", "J12", "J13", "J23")

_I3 = np.eye(3)


def _vec3(a: np.ndarray, name: str = "a") -> np.ndarray:
    """Return ``a`` as a float (3,) array or raise ValueError naming it."""
    v = np.asarray(a, dtype=float)
    if v.shape != (3,):
        raise ValueError(f"{name}: expected shape (3,), got {v.shape}")
    return v


def skew(a: np.ndarray) -> np.ndarray:
    """Cross-product matrix S(a) with S(a) b = a × b (eq. 3)."""
    a = _vec3(a)
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def T_of(sigma: np.ndarray) -> np.ndarray:
    """MRP kinematic Jacobian T(σ) with σ̇ = T(σ) ω (eq. 5); ω in rad/s, σ̇ in 1/s."""
    q = _vec3(sigma, "sigma")
    s = float(q @ q)
    return 0.5 * (0.5 * (1.0 - s) * _I3 + skew(q) + np.outer(q, q))


def P_of(sigma: np.ndarray) -> np.ndarray:
    """Closed-form inverse P(σ) = T(σ)⁻¹, so ω = P(σ) σ̇ (eq. 7)."""
    q = _vec3(sigma, "sigma")
    s = float(q @ q)
    return 4.0 / (1.0 + s) ** 2 * ((1.0 - s) * _I3 - 2.0 * skew(q) + 2.0 * np.outer(q, q))


def T_dot(sigma: np.ndarray, sigma_dot: np.ndarray) -> np.ndarray:
    """Time derivative of T(σ) along σ̇ [1/s]."""
    q = _vec3(sigma, "sigma")
    qd = _vec3(sigma_dot, "sigma_dot")
    return 0.5 * (-float(q @ qd) * _I3 + skew(qd) + np.outer(qd, q) + np.outer(q, qd))


def T_ddot(sigma: np.ndarray, sigma_dot: np.ndarray, sigma_ddot: np.ndarray) -> np.ndarray:
    """Second time derivative of T(σ) [1/s²] (T is quadratic in σ)."""
    qd = _vec3(sigma_dot, "sigma_dot")
    return T_dot(sigma, sigma_ddot) + 0.5 * (-float(qd @ qd) * _I3 + 2.0 * np.outer(qd, qd))


def P_dot(sigma: np.ndarray, sigma_dot: np.ndarray) -> np.ndarray:
    """Time derivative of P(σ) = T⁻¹: Ṗ = −P Ṫ P [1/s]."""
    P = P_of(sigma)
    return -P @ T_dot(sigma, sigma_dot) @ P


def omega_from_mrp_rates(sigma: np.ndarray, sigma_dot: np.ndarray) -> np.ndarray:
    """Angular velocity ω = P(σ) σ̇ from an MRP and its rate (eq. 7).

    Parameters
    ----------
    sigma : array_like, shape (3,)
        MRP σ [-].
    sigma_dot : array_like, shape (3,)
        Its rate σ̇ [1/s].

    Returns
    -------
    ndarray, shape (3,)
        ω [rad/s], components in the rotated frame.
    """
    return P_of(sigma) @ _vec3(sigma_dot, "sigma_dot")


def Lambda(x: np.ndarray) -> np.ndarray:
    """Λ(x) (eq. 13) such that J x = Λ(x) θ for θ in ``THETA_ORDER``."""
    x1, x2, x3 = _vec3(x, "x")
    return np.array(
        [
            [x1, 0.0, 0.0, x2, x3, 0.0],
            [0.0, x2, 0.0, x1, 0.0, x3],
            [0.0, 0.0, x3, 0.0, x1, x2],
        ]
    )


def _omega_terms(
    sigma: np.ndarray, sigma_dot: np.ndarray, sigma_ddot: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return P(σ), ω = Pσ̇ and ω̇ = P(σ̈ − Ṫω)."""
    P = P_of(sigma)
    w = P @ _vec3(sigma_dot, "sigma_dot")
    wd = P @ (_vec3(sigma_ddot, "sigma_ddot") - T_dot(sigma, sigma_dot) @ w)
    return P, w, wd


def regressor_W(sigma: np.ndarray, sigma_dot: np.ndarray, sigma_ddot: np.ndarray) -> np.ndarray:
    """Regressor W with W θ = J*(σ) σ̈ + C*(σ, σ̇) σ̇ (eq. 10).

    Computed as the Euler-equation regressor mapped by Pᵀ: W = Pᵀ[Λ(ω̇) + S(ω)Λ(ω)].

    Parameters
    ----------
    sigma, sigma_dot, sigma_ddot : array_like, shape (3,)
        MRP σ [-] and its first two time derivatives [1/s], [1/s²].

    Returns
    -------
    ndarray, shape (3, 6)
        W [1/s²]; W θ with θ in ``THETA_ORDER`` [kg·m²] is a torque-like term [N·m].
    """
    P, w, wd = _omega_terms(sigma, sigma_dot, sigma_ddot)
    return P.T @ (Lambda(wd) + skew(w) @ Lambda(w))


def regressor_W_dot(
    sigma: np.ndarray,
    sigma_dot: np.ndarray,
    sigma_ddot: np.ndarray,
    sigma_dddot: np.ndarray,
) -> np.ndarray:
    """Time derivative of W along a trajectory with the given three derivatives (3,6).

    Ẇ = Ṗᵀ M + Pᵀ Ṁ with M = Λ(ω̇) + S(ω)Λ(ω), Ṁ = Λ(ω̈) + S(ω̇)Λ(ω) + S(ω)Λ(ω̇), and
    ω̈ = P(σ⃛ − T̈ω − 2Ṫω̇) from differentiating σ̈ = Ṫω + Tω̇.
    """
    P, w, wd = _omega_terms(sigma, sigma_dot, sigma_ddot)
    Td = T_dot(sigma, sigma_dot)
    Tdd = T_ddot(sigma, sigma_dot, sigma_ddot)
    wdd = P @ (_vec3(sigma_dddot, "sigma_dddot") - Tdd @ w - 2.0 * Td @ wd)
    Pd = -P @ Td @ P
    M = Lambda(wd) + skew(w) @ Lambda(w)
    Md = Lambda(wdd) + skew(wd) @ Lambda(w) + skew(w) @ Lambda(wd)
    return Pd.T @ M + P.T @ Md


def shadow_set(sigma: np.ndarray) -> np.ndarray:
    """The other MRP of the same attitude, −σ/|σ|² (|σ| = 1 ↔ 180°)."""
    q = _vec3(sigma, "sigma")
    s = float(q @ q)
    if s == 0.0:
        raise ValueError("sigma: the identity attitude has its shadow set at infinity")
    return -q / s


def nearer_mrp_set(sigma: np.ndarray, sigma_ref: np.ndarray) -> tuple[np.ndarray, bool]:
    """Of σ and its shadow set −σ/|σ|² (the same attitude), the one nearer ``sigma_ref``.

    "Nearer" is the Euclidean distance in MRP space; a tie, σ = 0 (shadow at infinity) and a
    non-finite shadow keep σ. The two sets are |σ| + 1/|σ| ≥ 2 apart, so the choice follows
    a continuous MRP branch whenever ``sigma_ref`` (the previous point of that branch) is
    less than 1 from it. This is the plain statement of the controller's input stage (the
    host's, ``host_kernels.host_input``, does it in closed form on floats: the shadow is
    nearer r iff 2 σ·r < |σ|² − 1).

    Parameters
    ----------
    sigma : array_like, shape (3,)
        MRP σ [-], either set.
    sigma_ref : array_like, shape (3,)
        MRP to be near [-] (the last accepted attitude, or q_d).

    Returns
    -------
    chosen : ndarray, shape (3,)
        σ or its shadow [-].
    shadowed : bool
        True when ``chosen`` is the shadow set.
    """
    q = _vec3(sigma, "sigma")
    r = _vec3(sigma_ref, "sigma_ref")
    with np.errstate(over="ignore"):  # a far shadow's distance may overflow: not nearer
        s = float(q @ q)
        if s == 0.0 or not np.isfinite(s):
            return q.copy(), False
        sh = -q / s
        d_sh = sh - r
        d_q = q - r
        nearer = float(d_sh @ d_sh) < float(d_q @ d_q)
    return (sh, True) if nearer else (q.copy(), False)


def mrp_to_quat(sigma: np.ndarray) -> np.ndarray:
    """Unit quaternion of an MRP.

    Parameters
    ----------
    sigma : array_like, shape (3,)
        MRP σ [-], either set.

    Returns
    -------
    ndarray, shape (4,)
        Scalar-last ``[x, y, z, w]`` [-], unit norm; w < 0 when |σ| > 1.
    """
    q = _vec3(sigma, "sigma")
    s = float(q @ q)
    out = np.empty(4)
    out[:3] = 2.0 * q / (1.0 + s)
    out[3] = (1.0 - s) / (1.0 + s)
    return out


def quat_to_mrp(quat: np.ndarray, short: bool = True) -> np.ndarray:
    """MRP of a scalar-last quaternion ``[x, y, z, w]`` (normalized here).

    ``short=True`` returns the set with |σ| ≤ 1 (uses −quat when w < 0); ``short=False``
    maps the quaternion as given, σ = v/(1 + w).
    """
    qq = np.asarray(quat, dtype=float)
    if qq.shape != (4,):
        raise ValueError(f"quat: expected shape (4,), got {qq.shape}")
    n = float(np.sqrt(qq @ qq))
    if not np.isfinite(n) or n == 0.0:
        raise ValueError("quat: not a finite non-zero quaternion")
    qq = qq / n
    if short and qq[3] < 0.0:
        qq = -qq
    return qq[:3] / (1.0 + qq[3])


def mrp_to_dcm(sigma: np.ndarray) -> np.ndarray:
    """Direction cosine matrix [BN] of σ_BN: v_B = [BN] v_N."""
    q = _vec3(sigma, "sigma")
    s = float(q @ q)
    S = skew(q)
    return _I3 + (8.0 * S @ S - 4.0 * (1.0 - s) * S) / (1.0 + s) ** 2


def quat_to_dcm(quat: np.ndarray) -> np.ndarray:
    """[BN] of a scalar-last quaternion ``[x, y, z, w]`` (same convention as mrp_to_dcm)."""
    qq = np.asarray(quat, dtype=float)
    if qq.shape != (4,):
        raise ValueError(f"quat: expected shape (4,), got {qq.shape}")
    qq = qq / np.sqrt(qq @ qq)
    v, w = qq[:3], qq[3]
    return (w * w - v @ v) * _I3 + 2.0 * np.outer(v, v) - 2.0 * w * skew(v)


def quat_compose(quat_FB: np.ndarray, quat_BN: np.ndarray) -> np.ndarray:
    """Scalar-last quaternion of [FN] = [FB][BN] (successive rotations: first BN, then FB)."""
    b2 = np.asarray(quat_FB, dtype=float)
    b1 = np.asarray(quat_BN, dtype=float)
    x2, y2, z2, w2 = b2
    x1, y1, z1, w1 = b1
    return np.array(
        [
            x2 * w1 + w2 * x1 + z2 * y1 - y2 * z1,
            y2 * w1 - z2 * x1 + w2 * y1 + x2 * z1,
            z2 * w1 + y2 * x1 - x2 * y1 + w2 * z1,
            w2 * w1 - x2 * x1 - y2 * y1 - z2 * z1,
        ]
    )


def theta_from_inertia(J: np.ndarray) -> np.ndarray:
    """Inertia parameters θ from an inertia matrix.

    Parameters
    ----------
    J : array_like, shape (3, 3)
        Symmetric inertia matrix [kg·m²].

    Returns
    -------
    ndarray, shape (6,)
        θ in ``THETA_ORDER`` (J11 J22 J33 J12 J13 J23) [kg·m²].
    """
    J = np.asarray(J, dtype=float)
    if J.shape != (3, 3):
        raise ValueError(f"J: expected shape (3, 3), got {J.shape}")
    return np.array([J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]])


def inertia_from_theta(theta: np.ndarray) -> np.ndarray:
    """Inertia matrix from inertia parameters θ (inverse of theta_from_inertia).

    Parameters
    ----------
    theta : array_like, shape (6,)
        θ in ``THETA_ORDER`` [kg·m²].

    Returns
    -------
    ndarray, shape (3, 3)
        Symmetric inertia matrix J [kg·m²].
    """
    t = np.asarray(theta, dtype=float)
    if t.shape != (6,):
        raise ValueError(f"theta: expected shape (6,), got {t.shape}")
    return np.array([[t[0], t[3], t[4]], [t[3], t[1], t[5]], [t[4], t[5], t[2]]])
