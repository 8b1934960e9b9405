"""Rigid-body attitude dynamics in MRPs as a pure right-hand side (paper eqs. 1-2, 5).

    J ω̇ = −ω × Jω + τ,      σ̇ = T(σ) ω,   T(σ) = ½[½(1 − σᵀσ) I + S(σ) + σσᵀ]

State ``x = [sigma_BN (3), omega_BN_B (3)]``: MRP of body B w.r.t. inertial N
(dimensionless) and body angular velocity in body components [rad/s]; input ``u = tau_B``
is the *total* body torque [N·m] (control + disturbance). This module deliberately does
not import attitude_ctrl: the plant is written independently of the controller's math.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim_plant.plant_kernel import rigid_body_rhs_f

__all__ = [
    "PAPER_INERTIA_B",
    "RigidBodyParams",
    "angular_momentum_N",
    "dcm_BN",
    "kinetic_energy",
    "rigid_body_rhs",
]

#: The paper's inertia (eq. 57) [kg·m²].
PAPER_INERTIA_B: tuple[tuple[float, ...], ...] = (
    (20.0, 1.2, 0.9),
    (1.2, 17.0, 1.4),
    (0.9, 1.4, 15.0),
)


def _inertia_array(value: Any, name: str) -> np.ndarray:
    try:
        J = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: not numeric") from None
    if J.shape == (9,):
        J = J.reshape(3, 3)
    if J.shape != (3, 3):
        raise ValueError(f"{name}: expected a 3x3 matrix (or 9 values), got shape {J.shape}")
    if not np.isfinite(J).all():
        raise ValueError(f"{name}: not finite")
    scale = float(np.abs(J).max())
    if scale == 0.0:
        raise ValueError(f"{name}: not positive definite (zero matrix)")
    if float(np.abs(J - J.T).max()) > 1e-12 * scale:
        raise ValueError(f"{name}: not symmetric")
    J = 0.5 * (J + J.T)
    if float(np.linalg.eigvalsh(J).min()) <= 1e-12 * scale:
        raise ValueError(f"{name}: not positive definite")
    return J


@dataclass(frozen=True, eq=False)
class RigidBodyParams:
    """Inertia J_B [kg·m²] (symmetric positive definite, checked) and its inverse."""

    J_B: np.ndarray = field(default_factory=lambda: np.array(PAPER_INERTIA_B))
    J_inv: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        J = _inertia_array(self.J_B, "J_B")
        J.setflags(write=False)
        Ji = np.linalg.inv(J)
        Ji = 0.5 * (Ji + Ji.T)
        Ji.setflags(write=False)
        object.__setattr__(self, "J_B", J)
        object.__setattr__(self, "J_inv", Ji)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, RigidBodyParams) and bool(np.array_equal(self.J_B, other.J_B))

    def __hash__(self) -> int:
        return hash(self.J_B.tobytes())


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def rigid_body_rhs(t: float, x: np.ndarray, u: np.ndarray, params: RigidBodyParams) -> np.ndarray:
    """Rigid-body attitude dynamics and MRP kinematics, in python-control's f(t, x, u, params):
    ``plant_kernel.rigid_body_rhs_f`` (the one source) on arrays.

    Parameters
    ----------
    t : float
        Time [s]; unused (the dynamics are time-invariant), kept for the solver signature.
    x : ndarray, shape (6,)
        State [σ_BN (MRP of B relative to N) [-], ω_BN_B (body rate in B) [rad/s]].
    u : array_like, shape (3,)
        Total torque on the body τ_B [N·m], body components.
    params : RigidBodyParams
        Inertia J_B [kg·m²] and its inverse.

    Returns
    -------
    ndarray, shape (6,)
        dx/dt = [σ̇_BN [1/s], ω̇_BN_B [rad/s²]].
    """
    J = params.J_B
    K = params.J_inv
    s0, s1, s2, w0, w1, w2 = np.asarray(x, dtype=float).tolist()
    u0, u1, u2 = np.asarray(u, dtype=float).tolist()
    JK = (J[0, 0], J[0, 1], J[0, 2], J[1, 1], J[1, 2], J[2, 2],
          K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2], K[2, 2])
    return np.array(rigid_body_rhs_f(s0, s1, s2, w0, w1, w2, u0, u1, u2,
                                     tuple(float(v) for v in JK)))


def dcm_BN(sigma_BN: np.ndarray) -> np.ndarray:
    """Direction cosine matrix [BN] (v_B = [BN] v_N) from an MRP.

    Parameters
    ----------
    sigma_BN : array_like, shape (3,)
        MRP of B relative to N [-]; either shadow set gives the same matrix.

    Returns
    -------
    ndarray, shape (3, 3)
        [BN] [-], orthonormal.
    """
    s = np.asarray(sigma_BN, dtype=float)
    ss = float(s @ s)
    S = _skew(s)
    return np.eye(3) + (8.0 * S @ S - 4.0 * (1.0 - ss) * S) / (1.0 + ss) ** 2


def kinetic_energy(omega_BN_B: np.ndarray, params: RigidBodyParams) -> float:
    """Rotational kinetic energy ½ ωᵀJω [J] of body rate ``omega_BN_B`` (3,) [rad/s] with
    the inertia J_B [kg·m²] of ``params``; conserved without torque."""
    w = np.asarray(omega_BN_B, dtype=float)
    return 0.5 * float(w @ params.J_B @ w)


def angular_momentum_N(
    sigma_BN: np.ndarray, omega_BN_B: np.ndarray, params: RigidBodyParams
) -> np.ndarray:
    """Angular momentum in inertial components H_N = [BN]ᵀ J ω.

    Parameters
    ----------
    sigma_BN : array_like, shape (3,)
        MRP of B relative to N [-].
    omega_BN_B : array_like, shape (3,)
        Body rate ω_BN in B [rad/s].
    params : RigidBodyParams
        Inertia J_B [kg·m²].

    Returns
    -------
    ndarray, shape (3,)
        H_N [N·m·s]; conserved without torque.
    """
    return dcm_BN(sigma_BN).T @ (params.J_B @ np.asarray(omega_BN_B, dtype=float))
