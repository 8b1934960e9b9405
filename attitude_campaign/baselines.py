"""Baseline controllers that a campaign flies beside the paper's (their scalar cores).

* ``known_inertia``: the paper's filter and law with θ̂ held at the true inertia and no
  adaptation: ``law_kernels.paper_step`` (the stack's own law, the one source) with
  θ̂(0) = θ_true and Γ = 5e-324 (the smallest float): every adaptation increment Γ·(...) then
  rounds away, so θ̂ stays θ_true (to 1e-300 for a zero component) (``known_inertia_params``).
  What adaptation buys at best: no one can fly it, no one knows J exactly.
* ``nominal_inertia``: the same with θ̂ held at the scenario's *nominal* inertia (the base
  scenario's ``plant.J_B``, or the controller option ``inertia_B``) while the plant's J is
  dispersed (``nominal_inertia_params``): what adaptation buys against the uncertainty a
  user really has.
* ``mrp_feedback``: Schaub's MRP feedback law as Basilisk's ``mrpFeedback`` module
  implements it, fed the true body rate (plus optional gyro noise and bias), with the
  attitude error of Basilisk's ``attTrackingError``: ``law_kernels.att_tracking_error`` and
  ``law_kernels.mrp_feedback_law`` (their docstrings have the equations). Read from
  AVSLab/basilisk (``src/fswAlgorithms/attControl/mrpFeedback``, ``controlLawType`` 0, no
  reaction wheels; ``attGuidance/attTrackingError``, no R0R offset; ``subMRP`` of
  ``rigidBodyKinematics``) and checked against Basilisk's own ``mrpFeedback`` module (``bsk``
  from PyPI, ``test/unit/test_basilisk_mrp_feedback.py``), the integral term included.
  Basilisk's "never called" flag is ``priorTime == 0``: a module first called at t = 0 gets
  dt = 0 on its second call too, so the second sample's integral increment is skipped, as
  here. The reference frame R is the desired frame D. [I] is the controller's inertia: the
  true one by default (this baseline then differs from ``known_inertia`` only by measuring
  ω), or a given nominal one. The gyro noise is one ``normal(0, std, 3)`` draw per sample.

  For the campaign metrics its attitude error is e = q_d − q with q the measured MRP on the
  set nearer q_d (the input stage's rule, ``law_kernels.nearer_set``, with q_d as the
  reference at every sample): this law works on the short set σ_BR and may bring the body to
  q_d the other way round, where the MRP continued from the start is the shadow of q_d
  (|e| = 2 for the paper's |q_d| = 1 although the attitude is right). A sample that the
  controller node would refuse (``law_kernels.check_measurement``: non-finite, or |q| above
  ``controller.max_attitude_norm``) is answered with the last torque, as the paper's law is.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from attitude_common.mrp import theta_from_inertia
from attitude_ctrl.controller import ControllerParams, as_vec3
from attitude_ctrl.law_kernels import (
    CODE_PASS,
    att_tracking_error,
    check_measurement,
    mrp_feedback_law,
    mrp_feedback_state0,
    nearer_set,
    reference_rates_N,
)
from attitude_ctrl.reference import ReferenceSample

__all__ = [
    "KNOWN_INERTIA_GAMMA",
    "MrpFeedback",
    "MrpFeedbackParams",
    "known_inertia_params",
    "mrp_feedback_kparams",
    "nominal_inertia_params",
]

#: the adaptation gain that makes AdaptiveController's θ̂ constant (module docstring)
KNOWN_INERTIA_GAMMA: tuple[float, ...] = (5e-324,) * 6


def known_inertia_params(base: ControllerParams, J_B: np.ndarray) -> ControllerParams:
    """``base`` with θ̂(0) = θ of ``J_B`` [kg·m²] and Γ = KNOWN_INERTIA_GAMMA (no adaptation).

    Parameters
    ----------
    base : ControllerParams
        The trial's controller parameters.
    J_B : array (3, 3) or (9,)
        The inertia θ̂ is held at [kg·m²]: the plant's true one (``known_inertia``) or the
        nominal one (``nominal_inertia``).

    Returns
    -------
    ControllerParams
    """
    theta = theta_from_inertia(np.asarray(J_B, dtype=float).reshape(3, 3))
    return ControllerParams(k_s=base.k_s, gamma=KNOWN_INERTIA_GAMMA,
                            theta_hat0=tuple(float(x) for x in theta),
                            torque_limit_N_m=base.torque_limit_N_m,
                            discretization=base.discretization,
                            integration=base.integration, max_step_s=base.max_step_s,
                            max_attitude_norm=base.max_attitude_norm)


#: the same law with θ̂ held at a given (nominal) inertia
nominal_inertia_params = known_inertia_params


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


def mrp_feedback_kparams(params: MrpFeedbackParams, inertia_B: Any) -> tuple[Any, ...]:
    """The kernel's parameter tuple of ``law_kernels.mrp_feedback_law``.

    ``params`` gives the gains, the integral limit and the known torque; ``inertia_B`` (3×3
    or 9 values [kg·m²], the plant's) is the controller's [I] unless ``params.inertia_B``
    names another.

    Returns
    -------
    tuple
        (K, P, Ki, integral limit, [I] (9 floats, row-major) [kg·m²], L_known [N·m]).
    """
    J = params.inertia_B if params.inertia_B is not None else inertia_B
    I9 = tuple(float(x) for x in np.asarray(J, dtype=float).reshape(9))
    return (params.K, params.P, params.Ki, params.integral_limit, I9, params.known_torque_B)


class MrpFeedback:
    """Scalar ``mrp_feedback`` core: ``step`` once per sample; ``reset`` forgets the state.

    Parameters
    ----------
    params : MrpFeedbackParams
        Gains and inputs.
    inertia_B : array (3, 3) or (9,)
        The controller's inertia [kg·m²] (``params.inertia_B`` wins when given).
    max_attitude_norm : float
        The controller node's input bound on |q| [-].
    """

    def __init__(self, params: MrpFeedbackParams, inertia_B: Sequence[float] | np.ndarray,
                 max_attitude_norm: float = math.inf) -> None:
        self.params = params
        self._prm = mrp_feedback_kparams(params, inertia_B)
        self.I = np.array(self._prm[4]).reshape(3, 3)
        self._max2 = float(max_attitude_norm) ** 2
        self._bias = params.gyro_bias_rad_s
        self.reset()

    def reset(self) -> None:
        """Back to the never-called state (integral zero, priorTime 0)."""
        self._st = mrp_feedback_state0()
        self.e = np.zeros(3)
        self.tau_B = np.zeros(3)
        self.n_steps = 0
        self.n_rejected = 0

    @property
    def int_sigma(self) -> np.ndarray:
        """Basilisk's int_sigma, ∫K σ_BR dt limited [s·N·m] (3,)."""
        return np.array(self._st[0])

    @property
    def theta_hat(self) -> np.ndarray:
        """θ of the inertia this controller uses (6,) [kg·m²] (constant)."""
        return theta_from_inertia(self.I)

    def step(self, stamp_ns: int, sigma_BN: np.ndarray, omega_BN_B: np.ndarray,
             ref: ReferenceSample, gyro_noise_rad_s: Sequence[float] = (0.0, 0.0, 0.0)
             ) -> np.ndarray:
        """Torque τ_B [N·m] (3,) at ``stamp_ns`` [ns] from the measured σ_BN [-], the TRUE
        ω_BN_B [rad/s] (the bias and ``gyro_noise_rad_s`` are added here) and the reference.

        A sample the node's input rule refuses returns the last torque, state untouched."""
        q = as_vec3(sigma_BN, "sigma_BN")
        if check_measurement(False, 0, self._max2, int(stamp_ns), q, False) != CODE_PASS:
            self.n_rejected += 1
            return self.tau_B.copy()
        w = [float(x) for x in omega_BN_B]
        b = self._bias
        omega = ((w[0] + b[0]) + gyro_noise_rad_s[0], (w[1] + b[1]) + gyro_noise_rad_s[1],
                 (w[2] + b[2]) + gyro_noise_rad_s[2])
        r = tuple(as_vec3(v) for v in (ref.q_d, ref.q_d_dot, ref.q_d_ddot, ref.q_d_dddot))
        qv, _ = nearer_set(q, r[0])
        self.e = np.array(r[0]) - np.array(qv)
        w_RN_N, dw_RN_N = reference_rates_N(r[0], r[1], r[2], r[3])
        guid = att_tracking_error(q, omega, r[0], w_RN_N, dw_RN_N)
        self._st, tau = mrp_feedback_law(self._st, self._prm, int(stamp_ns), *guid)
        self.tau_B = np.array(tau)
        self.n_steps += 1
        return self.tau_B.copy()
