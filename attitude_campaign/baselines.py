"""Baseline controllers that a campaign flies beside the paper's (scalar reference cores).

* ``known_inertia``: the paper's filter and law (``AdaptiveController``) with θ̂ held at the
  true inertia and no adaptation. The scalar reference is the stack's own
  ``AdaptiveController`` with θ̂(0) = θ_true and Γ = 5e-324 (the smallest float): every
  adaptation increment Γ·(...) then rounds away, so θ̂ stays θ_true (to 1e-300 for a zero
  component) and the step is otherwise the stack's, line for line (``known_inertia_params``).
  The batch engine skips the adaptation instead.
* ``mrp_feedback``: Schaub's MRP feedback law as Basilisk's ``mrpFeedback`` module
  implements it, fed the true body rate (plus optional gyro noise and bias), with the
  attitude error of Basilisk's ``attTrackingError``. Read from AVSLab/basilisk (develop,
  commit babdff7a60ae9654f269059f28d83c604ed8c5ad):
  ``src/fswAlgorithms/attControl/mrpFeedback/mrpFeedback.c`` (``Update_mrpFeedback``,
  ``controlLawType`` 0, no reaction wheels) and
  ``src/fswAlgorithms/attGuidance/attTrackingError/attTrackingError.c``
  (``computeAttitudeError``, no R0R offset) with ``subMRP`` of
  ``src/architecture/utilities/rigidBodyKinematics.c``::

      σ_BR = subMRP(σ_BN, σ_RN)  (short set),  ω_RN_B = [BN] ω_RN_N,  ω̇_RN_B = [BN] ω̇_RN_N
      δω = ω_BR_B = ω_BN_B − ω_RN_B
      Ki > 0:  ∫σ += K dt σ_BR, each component clipped to ±integral_limit;
               z = ∫σ + [I] δω          (else z = 0)
      L_r = K σ_BR + P δω + P Ki z − (ω_RN_B + Ki z) × ([I] ω_BN_B)
            + [I](ω_BN_B × ω_RN_B − ω̇_RN_B) + L_known
      τ = −L_r

  dt is the time since the previous call, 0 on the first one. (Basilisk flags "no previous
  call" with priorTime == 0, so a module first called at t = 0 also gets dt = 0 on its
  second call; here only the first call has dt = 0.) The reference frame R is the desired
  frame D: σ_RN = q_d, ω_RN_N = [RN]ᵀ ω_d and ω̇_RN_N = [RN]ᵀ ω̇_d with ω_d = P(q_d) q̇_d
  and ω̇_d = P(q_d)(q̈_d − Ṫ ω_d) in R components (the derivative of ω_RN is the same seen
  from N or R). [I] is the controller's inertia: the true one by default (this baseline then
  differs from ``known_inertia`` only by measuring ω), or a given nominal one.

  For the campaign metrics its attitude error is e = q_d − q with q the measured MRP on the
  set nearer q_d (the input stage's rule with q_d as the reference at every sample): this
  law works on the short set σ_BR and may bring the body to q_d the other way round, where
  the MRP continued from the start is the shadow of q_d (|e| = 2 for the paper's |q_d| = 1
  although the attitude is right).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from attitude_common.mrp import mrp_to_dcm, theta_from_inertia
from attitude_ctrl._vec3 import ref_rates
from attitude_ctrl.controller import ControllerParams
from attitude_ctrl.reference import ReferenceSample

__all__ = [
    "KNOWN_INERTIA_GAMMA",
    "MrpFeedback",
    "MrpFeedbackParams",
    "known_inertia_params",
    "reference_frame_rates",
    "sub_mrp",
]

#: the adaptation gain that makes AdaptiveController's θ̂ constant (module docstring)
KNOWN_INERTIA_GAMMA: tuple[float, ...] = (5e-324,) * 6


def known_inertia_params(base: ControllerParams, J_B: np.ndarray) -> ControllerParams:
    """``base`` with θ̂(0) = θ of ``J_B`` [kg·m²] and Γ = KNOWN_INERTIA_GAMMA."""
    theta = theta_from_inertia(np.asarray(J_B, dtype=float).reshape(3, 3))
    return ControllerParams(k_s=base.k_s, gamma=KNOWN_INERTIA_GAMMA,
                            theta_hat0=tuple(float(x) for x in theta),
                            torque_limit_N_m=base.torque_limit_N_m,
                            discretization=base.discretization,
                            integration=base.integration, max_step_s=base.max_step_s)


def _floats(value: Any, n: int, name: str) -> tuple[float, ...]:
    try:
        a = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"mrp_feedback.{name}: not numeric ({value!r})") from None
    if a.shape != (n,) or not np.isfinite(a).all():
        raise ValueError(f"mrp_feedback.{name}: expected {n} finite numbers, got {value!r}")
    return tuple(float(x) for x in a)


@dataclass(frozen=True)
class MrpFeedbackParams:
    """Gains and inputs of the ``mrp_feedback`` baseline (validated; ValueError names the
    field). Defaults: for the paper's ~17 kg·m² inertia the linearized loop
    4J σ̈ + 4P σ̇ + K σ = 0 has poles near −0.36 and −0.82 rad/s."""

    K: float = 20.0  #: proportional gain on σ_BR [N·m] (Basilisk's K)
    P: float = 20.0  #: rate error gain [N·m·s] (Basilisk's P)
    Ki: float = 0.0  #: integral gain [1/s]; <= 0 turns the integral off (Basilisk's rule)
    integral_limit: float = 0.1  #: per-component bound of ∫K σ_BR dt [s·N·m] (> 0)
    #: the controller's inertia, 9 values row-major [kg·m²]; None: the plant's true one
    inertia_B: tuple[float, ...] | None = None
    gyro_noise_std_rad_s: float = 0.0  #: Gaussian noise on each measured ω component [rad/s]
    gyro_bias_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  #: gyro bias [rad/s]
    known_torque_B: tuple[float, float, float] = (0.0, 0.0, 0.0)  #: L_known [N·m]

    def __post_init__(self) -> None:
        for name in ("K", "P", "Ki", "integral_limit", "gyro_noise_std_rad_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"mrp_feedback.{name}: expected a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.K < 0 or self.P < 0:
            raise ValueError("mrp_feedback.K, P: must be >= 0")
        if self.integral_limit <= 0:
            raise ValueError("mrp_feedback.integral_limit: must be > 0")
        if self.gyro_noise_std_rad_s < 0:
            raise ValueError("mrp_feedback.gyro_noise_std_rad_s: must be >= 0")
        object.__setattr__(self, "gyro_bias_rad_s",
                           _floats(self.gyro_bias_rad_s, 3, "gyro_bias_rad_s"))
        object.__setattr__(self, "known_torque_B",
                           _floats(self.known_torque_B, 3, "known_torque_B"))
        if self.inertia_B is not None:
            object.__setattr__(self, "inertia_B", _floats(self.inertia_B, 9, "inertia_B"))

    @classmethod
    def from_mapping(cls, values: Any) -> MrpFeedbackParams:
        """From an options mapping (unknown keys refused, naming them)."""
        values = dict(values or {})
        known = set(cls.__dataclass_fields__)
        for key in values:
            if key not in known:
                raise ValueError(f"mrp_feedback.{key}: unknown option (known: "
                                 f"{', '.join(sorted(known))})")
        return cls(**values)


def sub_mrp(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Basilisk's ``subMRP(q1, q2)``: the MRP of the rotation from q2 to q1, short set."""
    s1 = np.array(q1, dtype=float)
    q2 = np.asarray(q2, dtype=float)
    det = 1.0 + float(s1 @ s1) * float(q2 @ q2) + 2.0 * float(s1 @ q2)
    if abs(det) < 0.1:
        s1 = -s1 / float(s1 @ s1)
        det = 1.0 + float(s1 @ s1) * float(q2 @ q2) + 2.0 * float(s1 @ q2)
    q = 2.0 * np.cross(s1, q2) + (1.0 - float(q2 @ q2)) * s1 - (1.0 - float(s1 @ s1)) * q2
    q = q / det
    mag = float(q @ q)
    return -q / mag if mag > 1.0 else q


def reference_frame_rates(ref: ReferenceSample) -> tuple[np.ndarray, np.ndarray]:
    """(ω_RN_N [rad/s], ω̇_RN_N [rad/s²]) of the desired frame, inertial components."""
    qd = tuple(float(x) for x in ref.q_d)
    w, wd, _ = ref_rates(qd, tuple(float(x) for x in ref.q_d_dot),
                         tuple(float(x) for x in ref.q_d_ddot),
                         tuple(float(x) for x in ref.q_d_dddot))
    RN = mrp_to_dcm(np.array(qd))
    return RN.T @ np.array(w), RN.T @ np.array(wd)


class MrpFeedback:
    """Scalar ``mrp_feedback`` core: ``step`` once per sample; ``reset`` forgets the state.

    Parameters
    ----------
    params : MrpFeedbackParams
        Gains and inputs.
    inertia_B : array (3, 3) or (9,)
        The controller's inertia [kg·m²] (``params.inertia_B`` wins when given).
    gyro_rng : numpy Generator or None
        Source of the gyro noise (one ``normal(0, std, 3)`` per sample); needed when
        ``params.gyro_noise_std_rad_s`` > 0.
    """

    def __init__(self, params: MrpFeedbackParams, inertia_B: Sequence[float] | np.ndarray,
                 gyro_rng: np.random.Generator | None = None) -> None:
        self.params = params
        J = params.inertia_B if params.inertia_B is not None else inertia_B
        self.I = np.asarray(J, dtype=float).reshape(3, 3)
        if params.gyro_noise_std_rad_s > 0 and gyro_rng is None:
            raise ValueError("mrp_feedback: gyro noise needs a generator")
        self._rng = gyro_rng
        self.reset()

    def reset(self) -> None:
        """Back to the never-called state (integral zero)."""
        self.int_sigma = np.zeros(3)
        self.prior_ns: int | None = None
        self.e = np.zeros(3)
        self.tau_B = np.zeros(3)
        self.n_steps = 0

    @property
    def theta_hat(self) -> np.ndarray:
        """θ of the inertia this controller uses (6,) [kg·m²] (constant)."""
        return theta_from_inertia(self.I)

    def step(self, stamp_ns: int, sigma_BN: np.ndarray, omega_BN_B: np.ndarray,
             ref: ReferenceSample) -> np.ndarray:
        """Torque τ_B [N·m] (3,) from the measured σ_BN, the TRUE ω_BN_B [rad/s] (gyro noise
        and bias are added here) and the reference at ``stamp_ns`` [ns]."""
        p = self.params
        sigma = np.asarray(sigma_BN, dtype=float)
        omega = np.asarray(omega_BN_B, dtype=float) + np.array(p.gyro_bias_rad_s)
        if p.gyro_noise_std_rad_s > 0:
            omega = omega + self._rng.normal(0.0, p.gyro_noise_std_rad_s, 3)
        dt = 0.0 if self.prior_ns is None else (stamp_ns - self.prior_ns) * 1e-9
        self.prior_ns = stamp_ns
        # the campaign's e: the measured set nearer q_d (module docstring)
        rq = ref.q_d
        ss = float(sigma @ sigma)
        q = -sigma / ss if (2.0 * float(sigma @ rq) < ss - 1.0 and ss < math.inf) else sigma
        self.e = ref.q_d - q
        # attTrackingError
        w_RN_N, dw_RN_N = reference_frame_rates(ref)
        sigma_BR = sub_mrp(sigma, ref.q_d)
        BN = mrp_to_dcm(sigma)
        w_RN_B = BN @ w_RN_N
        dw_RN_B = BN @ dw_RN_N
        w_BR = omega - w_RN_B
        # mrpFeedback
        I = self.I
        z = np.zeros(3)
        if p.Ki > 0:
            self.int_sigma = self.int_sigma + p.K * dt * sigma_BR
            lim = p.integral_limit
            self.int_sigma = np.clip(self.int_sigma, -lim, lim)
            z = self.int_sigma + I @ w_BR
        Lr = p.K * sigma_BR + p.P * w_BR + p.P * (p.Ki * z)
        Lr = Lr - np.cross(w_RN_B + p.Ki * z, I @ omega)
        Lr = Lr + I @ (np.cross(omega, w_RN_B) - dw_RN_B)
        Lr = Lr + np.array(p.known_torque_B)
        self.tau_B = -Lr
        self.n_steps += 1
        return self.tau_B.copy()
