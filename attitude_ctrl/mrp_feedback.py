"""``mrp_feedback``: Schaub's MRP feedback law as Basilisk's ``mrpFeedback`` implements it, a
law of the one host that NEEDS a measured body rate (``MrpFeedbackLaw``).

The equations are ``law_kernels.att_tracking_error`` and ``law_kernels.mrp_feedback_law``
(their docstrings say from where in Basilisk and how they are checked against Basilisk
itself: ``test/unit/test_basilisk_mrp_feedback.py``). The host hands the law σ_BN as
measured (``CONTINUOUS_SET = False``), as Basilisk's navigation message would: its
``subMRP`` makes σ_BR the short set whichever set comes in. The measured rate is the true
ω_BN_B plus the rate sensor's bias and noise (``MrpFeedbackParams``' ``gyro_*``): the
campaign's loops measure it, the stack has no rate sensor, so only campaigns fly this law
(``attitude_ctrl.registry``).

State: (∫σ [s·N·m], priorTime [ns], θ of [I] [kg·m²], constant). Parameters (``prm``):
(K [N·m], P [N·m·s], Ki [1/s], integral limit [s·N·m], [I] as 9 floats row-major [kg·m²],
L_known [N·m], θ of [I] [kg·m²]).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from attitude_common.kernel import kernel
from attitude_common.mrp import theta_from_inertia
from attitude_common.params import ParamSpec
from attitude_ctrl.law_kernels import (
    att_tracking_error,
    mrp_feedback_law,
    mrp_feedback_state0,
    reference_rates_N,
    reference_rates_N_of,
)
from attitude_ctrl.laws import KernelLaw

__all__ = ["MrpFeedbackLaw", "MrpFeedbackParams", "mrpf_engine_update", "mrpf_estimate",
           "mrpf_update"]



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
    """Gains and inputs of the ``mrp_feedback`` baseline in a campaign (validated; ValueError
    names the field). Defaults: for the paper's ~17 kg·m² inertia the linearized loop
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

    def law_params(self, inertia_B: Any) -> dict[str, Any]:
        """``MrpFeedbackLaw``'s parameters: these gains, and [I] = ``inertia_B`` (3×3 or 9
        values [kg·m²], the plant's) unless ``inertia_B`` is set here."""
        J = self.inertia_B if self.inertia_B is not None else inertia_B
        return {"K": self.K, "P": self.P, "Ki": self.Ki, "integral_limit": self.integral_limit,
                "inertia_B": [float(x) for x in np.asarray(J, dtype=float).reshape(9)],
                "known_torque_B": list(self.known_torque_B)}


@kernel
def _mrpf_step(st: tuple, prm: tuple, stamp_ns: int, q: tuple, r0: tuple, w_RN_N: tuple,
               dw_RN_N: tuple, omega: tuple) -> tuple:
    s_br, w_br, w_rn, dw_rn = att_tracking_error(q, omega, r0, w_RN_N, dw_RN_N)
    inner, tau = mrp_feedback_law((st[0], st[1]), prm, stamp_ns, s_br, w_br, w_rn, dw_rn)
    return (inner[0], inner[1], st[2]), tau


@kernel
def mrpf_update(st: tuple, prm: tuple, stamp_ns: int, q: tuple, r0: tuple, r1: tuple,  # noqa: PLR0913  a law's update: the host's arguments
                r2: tuple, r3: tuple, omega: tuple) -> tuple:
    """One sample (module docstring): the law's ``update``, ω_BN_B [rad/s] measured."""
    w_RN_N, dw_RN_N = reference_rates_N(r0, r1, r2, r3)
    return _mrpf_step(st, prm, stamp_ns, q, r0, w_RN_N, dw_RN_N, omega)


@kernel(inline=True)
def mrpf_engine_update(st: tuple, prm: tuple, stamp_ns: int, q: tuple, ref: tuple,
                       omega: tuple) -> tuple:
    """``mrpf_update`` with the reference's desired rates from the grid's table."""
    w_RN_N, dw_RN_N = reference_rates_N_of(ref[0], ref[4], ref[5])
    return _mrpf_step(st, prm, stamp_ns, q, ref[0], w_RN_N, dw_RN_N, omega)


@kernel
def mrpf_estimate(st: tuple) -> tuple:
    """θ of the law's [I] [kg·m²] (constant: it does not adapt)."""
    return st[2]


def _init(prm: tuple) -> tuple:
    """Basilisk's never-called state (``mrp_feedback_state0``) and θ of the law's [I]."""
    int_sigma, prior = mrp_feedback_state0()
    return (int_sigma, prior, prm[6])


class MrpFeedbackLaw(KernelLaw):
    """Basilisk's ``mrpFeedback`` with a measured rate (module docstring)."""

    name = "mrp_feedback"
    adaptive = False
    NEEDS = ("rate",)
    CONTINUOUS_SET = False  # Basilisk's module takes σ_BN as the navigation sends it
    PARAMS: ClassVar[tuple[ParamSpec, ...]] = (
        ParamSpec("K", 20.0, "proportional gain on sigma_BR (Basilisk's K)", "N*m", low=0.0),
        ParamSpec("P", 20.0, "rate error gain (Basilisk's P)", "N*m*s", low=0.0),
        ParamSpec("Ki", 0.0, "integral gain; <= 0 turns the integral off", "1/s"),
        ParamSpec("integral_limit", 0.1, "per-component bound of the integral", "s*N*m",
                  low=1e-300),
        ParamSpec("inertia_B", [20.0, 1.2, 0.9, 1.2, 17.0, 1.4, 0.9, 1.4, 15.0],
                  "the law's inertia [I], 9 values row-major (default the paper's J; a "
                  "campaign gives the plant's true one)", "kg*m^2"),
        ParamSpec("known_torque_B", [0.0, 0.0, 0.0], "known external torque L_known",
                  "N*m"),
    )
    init = staticmethod(_init)
    update = staticmethod(mrpf_update)
    engine_update = staticmethod(mrpf_engine_update)
    estimate = staticmethod(mrpf_estimate)

    @classmethod
    def pack(cls, params: Mapping[str, Any]) -> tuple:
        """(K, P, Ki, limit, [I] (9), L_known, θ of [I]) (module docstring)."""
        I9 = tuple(float(x) for x in params["inertia_B"])
        theta = theta_from_inertia(np.array(I9).reshape(3, 3))
        return (float(params["K"]), float(params["P"]), float(params["Ki"]),
                float(params["integral_limit"]), I9, tuple(params["known_torque_B"]),
                tuple(float(x) for x in theta))
