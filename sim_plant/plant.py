"""Simulated rigid spacecraft: integrates one control period at a time with the torque held.

* The commanded torque is held constant over each period (zero-order hold), clipped per
  axis to ``torque_limit_N_m`` when set; a disturbance torque (constant + sinusoid,
  evaluated continuously in time) is added.
* Integration: fixed-step RK4 with ``substeps`` steps per period (default), or scipy
  ``solve_ivp`` DOP853 (tight tolerances) for reference runs. The equations (right-hand side,
  RK4, disturbance, saturation, set bookkeeping) are ``sim_plant.plant_kernel``'s, the one
  source that the compiled campaign engine compiles; this class holds their state, checks
  its inputs and draws the noise.
* Internal MRP state: kept on the short set |σ| ≤ 1 by switching to the shadow set after a
  step where |σ| > 1 (numerically healthy; the same attitude). The *continuous* MRP (the
  branch that started at ``sigma0`` and never jumps) is what ``sigma_BN`` and, by default,
  the published ``measurement()`` report, because the controller assumes a continuous q.
* ``shadow_switch_norm`` (off by default): the published measurement switches to the other
  set when its norm exceeds this value (hysteresis; must be ≥ 1) — an emulation of an
  attitude sensor that publishes switched MRPs. The truth (``sigma_BN``) stays continuous.
* ``noise_std``: zero-mean Gaussian noise [-] on each published MRP component, seeded; drawn
  once per sample, so repeated ``measurement()`` calls for one sample agree.
* A non-finite or mis-shaped torque raises ``NonFiniteTorqueError`` (a ValueError) and
  leaves the state untouched.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from attitude_common.checks import nonneg_float
from sim_plant.dynamics import (
    PAPER_INERTIA_B,
    RigidBodyParams,
    angular_momentum_N,
    kinetic_energy,
)
from sim_plant.plant_kernel import (
    K_DIST,
    K_HAS_DIST,
    K_JK,
    K_LIMIT,
    X_CONT_FLIP,
    X_PUB_FLIP,
    X_STATE,
    X_T_NS,
    X_T_S,
    disturbance_torque,
    plant_publish,
    plant_state0,
    plant_step,
    rigid_body_rhs_f,
    saturate,
    shadow,
    true_sigma,
)

__all__ = [
    "DisturbanceParams",
    "NonFiniteTorqueError",
    "PlantParams",
    "RigidBodyPlant",
    "plant_kparams",
]

INTEGRATORS = ("rk4", "dop853")


class NonFiniteTorqueError(ValueError):
    """The torque given to the plant is not a finite (3,) vector; nothing was integrated."""


def _as_tuples(value: Any) -> Any:
    """``value`` with every list made a tuple (the kernels' state types)."""
    if isinstance(value, list | tuple):
        return tuple(_as_tuples(v) for v in value)
    return value


def _vec3(value: Any, name: str) -> tuple[float, float, float]:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: not numeric ({value!r})") from None
    if v.shape == ():
        v = np.full(3, float(v))
    if v.shape != (3,):
        raise ValueError(f"{name}: expected 3 components, got shape {v.shape}")
    if not np.isfinite(v).all():
        raise ValueError(f"{name}: not finite")
    return (float(v[0]), float(v[1]), float(v[2]))


@dataclass(frozen=True)
class DisturbanceParams:
    """τ_dist(t) = constant_N_m + sin_amplitude_N_m ⊙ sin(sin_freq_rad_s·t + sin_phase_rad)."""

    constant_N_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  #: [N·m], body frame
    sin_amplitude_N_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  #: [N·m], body frame
    sin_freq_rad_s: float = 0.0  #: [rad/s]
    sin_phase_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)  #: per axis [rad] (scalar ok)

    def __post_init__(self) -> None:
        object.__setattr__(self, "constant_N_m", _vec3(self.constant_N_m, "constant_N_m"))
        object.__setattr__(
            self, "sin_amplitude_N_m", _vec3(self.sin_amplitude_N_m, "sin_amplitude_N_m")
        )
        f = float(self.sin_freq_rad_s)
        if not math.isfinite(f):
            raise ValueError("sin_freq_rad_s: not finite")
        object.__setattr__(self, "sin_freq_rad_s", f)
        object.__setattr__(self, "sin_phase_rad", _vec3(self.sin_phase_rad, "sin_phase_rad"))

    @property
    def is_zero(self) -> bool:
        """True when the disturbance is identically zero."""
        return not any(self.constant_N_m) and not any(self.sin_amplitude_N_m)

    def torque_B(self, t_s: float) -> tuple[float, float, float]:
        """τ_dist at time t_s [s] in N·m (``plant_kernel.disturbance_torque``)."""
        return disturbance_torque((*self.constant_N_m, *self.sin_amplitude_N_m,
                                   self.sin_freq_rad_s, *self.sin_phase_rad), t_s)


@dataclass(frozen=True, eq=False)
class PlantParams:
    """Plant configuration; every option defaults to off (validated, ValueError names field)."""

    J_B: Any = PAPER_INERTIA_B  #: inertia [kg·m²], 3x3 or 9 values, symmetric pos. definite
    sigma0: tuple[float, float, float] = (0.0, 0.0, 0.0)  #: initial MRP σ_BN(0) [-]
    omega0: tuple[float, float, float] = (0.0, 0.0, 0.0)  #: initial ω_BN_B(0) [rad/s]
    substeps: int = 4  #: RK4 steps per control period [-]
    integrator: str = "rk4"  #: "rk4" (fixed step) or "dop853" (adaptive, reference runs)
    torque_limit_N_m: float | None = None  #: per-axis actuator saturation [N·m]; None = off
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)
    noise_std: float = 0.0  #: std of Gaussian noise on each published MRP component [-]
    noise_seed: int = 0  #: seed of the noise generator
    shadow_switch_norm: float | None = None  #: publish the shadow set above this |σ| (≥ 1)
    dop853_rtol: float = 1e-11  #: relative tolerance of the DOP853 option [-]
    dop853_atol: float = 1e-13  #: absolute tolerance of the DOP853 option
    body: RigidBodyParams = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "body", RigidBodyParams(J_B=self.J_B))
        object.__setattr__(self, "J_B", self.body.J_B)
        object.__setattr__(self, "sigma0", _vec3(self.sigma0, "sigma0"))
        object.__setattr__(self, "omega0", _vec3(self.omega0, "omega0"))
        if (
            isinstance(self.substeps, bool)
            or not isinstance(self.substeps, int | np.integer)
            or self.substeps < 1
        ):
            raise ValueError(f"substeps: must be an integer >= 1 (got {self.substeps!r})")
        object.__setattr__(self, "substeps", int(self.substeps))
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator: must be one of {INTEGRATORS} (got {self.integrator!r})")
        if self.torque_limit_N_m is not None:
            lim = nonneg_float(self.torque_limit_N_m, "torque_limit_N_m")
            if lim == 0.0:
                raise ValueError("torque_limit_N_m: must be > 0 (or None for no limit)")
            object.__setattr__(self, "torque_limit_N_m", lim)
        if not isinstance(self.disturbance, DisturbanceParams):
            raise ValueError("disturbance: must be a DisturbanceParams")
        object.__setattr__(self, "noise_std", nonneg_float(self.noise_std, "noise_std"))
        if isinstance(self.noise_seed, bool) or not isinstance(self.noise_seed, int | np.integer):
            raise ValueError(f"noise_seed: must be an integer (got {self.noise_seed!r})")
        if self.shadow_switch_norm is not None:
            s = nonneg_float(self.shadow_switch_norm, "shadow_switch_norm")
            if s < 1.0:
                raise ValueError("shadow_switch_norm: must be >= 1 (or None for off)")
            object.__setattr__(self, "shadow_switch_norm", s)
        for name in ("dop853_rtol", "dop853_atol"):
            if nonneg_float(getattr(self, name), name) == 0.0:
                raise ValueError(f"{name}: must be > 0")


State6 = tuple[float, float, float, float, float, float]


def plant_kparams(p: PlantParams) -> tuple[Any, ...]:
    """The kernel's parameter tuple (``plant_kernel`` PlantKParams) of ``p``.

    Parameters
    ----------
    p : PlantParams
        Validated plant configuration.

    Returns
    -------
    tuple
        (J and J⁻¹ upper triangles [kg·m², 1/(kg·m²)], substeps, torque limit [N·m] (inf:
        none), disturbance (10 floats), whether there is one, switch norm² (0: off)).
    """
    (J00, J01, J02), (_, J11, J12), (_, _, J22) = p.body.J_B.tolist()
    (K00, K01, K02), (_, K11, K12), (_, _, K22) = p.body.J_inv.tolist()
    d = p.disturbance
    dist = (*d.constant_N_m, *d.sin_amplitude_N_m, d.sin_freq_rad_s, *d.sin_phase_rad)
    lim = math.inf if p.torque_limit_N_m is None else float(p.torque_limit_N_m)
    sw = 0.0 if p.shadow_switch_norm is None else float(p.shadow_switch_norm) ** 2
    return ((J00, J01, J02, J11, J12, J22, K00, K01, K02, K11, K12, K22), p.substeps, lim,
            dist, not d.is_zero, sw)


class RigidBodyPlant:
    """The simulated spacecraft: ``step(tau_B, period_s)`` advances one control period."""

    def __init__(self, params: PlantParams | None = None) -> None:
        self.params = params if params is not None else PlantParams()
        self._kp = plant_kparams(self.params)
        self.reset()

    def reset(self) -> None:
        """Back to t = 0, the initial state, and a fresh noise generator."""
        p = self.params
        self._st: tuple[Any, ...] = plant_state0(p.sigma0, p.omega0)
        self._tau_applied: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._rng = np.random.default_rng(int(p.noise_seed))
        self._publish()

    # -- state views ------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Simulation time [s]."""
        return self._st[X_T_S]

    @property
    def stamp_ns(self) -> int:
        """Simulation time as integer nanoseconds (sum of rounded periods)."""
        return self._st[X_T_NS]

    @property
    def sigma_BN(self) -> np.ndarray:
        """True MRP, continuous branch (starts at sigma0, never switched) (3,)."""
        return np.array(true_sigma(self._st))

    @property
    def sigma_BN_short(self) -> np.ndarray:
        """True MRP on the short set |σ| ≤ 1 (3,)."""
        return np.array(self._st[X_STATE][:3])

    @property
    def omega_BN_B(self) -> np.ndarray:
        """True body rate [rad/s] (3,)."""
        return np.array(self._st[X_STATE][3:])

    @property
    def state(self) -> np.ndarray:
        """[sigma_BN (continuous branch), omega_BN_B] (6,)."""
        return np.concatenate([self.sigma_BN, self.omega_BN_B])

    @property
    def tau_applied_B(self) -> np.ndarray:
        """Control torque actually applied over the last period, after saturation [N·m]."""
        return np.array(self._tau_applied)

    @property
    def tau_disturbance_B(self) -> np.ndarray:
        """Disturbance torque at the current time [N·m]."""
        if not self._kp[K_HAS_DIST]:
            return np.zeros(3)
        return np.array(disturbance_torque(self._kp[K_DIST], self._st[X_T_S]))

    def measurement(self) -> np.ndarray:
        """Published MRP at the current sample: continuous (or switched) set plus noise."""
        return self._meas.copy()

    def kinetic_energy(self) -> float:
        """½ ωᵀJω [J]."""
        return kinetic_energy(self.omega_BN_B, self.params.body)

    def angular_momentum_N(self) -> np.ndarray:
        """Inertial angular momentum [N·m·s]."""
        return angular_momentum_N(self.sigma_BN_short, self.omega_BN_B, self.params.body)

    # -- checkpoint ---------------------------------------------------------------------
    def checkpoint(self) -> tuple[Any, ...]:
        """The whole state, as plain values (a restarted plant node goes on from it,
        ``restore``): the kernel state (σ, ω, the set flips, t), the applied torque, the
        noise generator's state and the measurement drawn for the current sample."""
        noisy = self.params.noise_std > 0.0
        return (self._st, self._tau_applied,
                self._rng.bit_generator.state if noisy else None, tuple(self._meas.tolist()))

    def restore(self, ckpt: tuple[Any, ...]) -> None:
        """Go on from ``checkpoint``'s tuple: every later step and measurement is what the
        checkpointed plant's would have been. ValueError when it is not one."""
        try:
            st, tau, rng_state, meas = ckpt
            st = _as_tuples(st)
            if len(st) != len(self._st) or len(meas) != 3 or len(tau) != 3:
                raise ValueError("wrong lengths")
        except (TypeError, ValueError) as exc:
            raise ValueError(f"not a checkpoint of this plant ({exc})") from None
        self._st = st
        self._tau_applied = (float(tau[0]), float(tau[1]), float(tau[2]))
        if rng_state is not None:
            self._rng.bit_generator.state = rng_state
        self._meas = np.array(meas, dtype=float)

    # -- stepping -----------------------------------------------------------------------
    def _publish(self) -> None:
        self._st, pub = plant_publish(self._st, self._kp)
        meas = np.array(pub)
        if self.params.noise_std > 0.0:
            meas += self._rng.normal(0.0, self.params.noise_std, 3)
        self._meas = meas

    def step(self, tau_B: np.ndarray, period_s: float) -> None:
        """Integrate one period with τ_B held (after saturation) plus disturbance.

        Parameters
        ----------
        tau_B : array_like, shape (3,)
            Commanded torque [N·m], body frame; clipped to ``torque_limit_N_m`` if set.
        period_s : float
            Length of the period [s], finite and > 0.

        Raises NonFiniteTorqueError (state untouched) for a non-finite or mis-shaped torque,
        ValueError for a non-positive or non-finite period.
        """
        try:
            tau = np.asarray(tau_B, dtype=float)
        except (TypeError, ValueError):
            raise NonFiniteTorqueError(f"tau_B: not numeric ({tau_B!r})") from None
        if tau.shape != (3,):
            raise NonFiniteTorqueError(f"tau_B: expected shape (3,), got {tau.shape}")
        t = tau.tolist()
        if not math.isfinite(t[0] + t[1] + t[2]):
            raise NonFiniteTorqueError(f"tau_B: not finite ({t})")
        h = float(period_s)
        if not math.isfinite(h) or h <= 0.0:
            raise ValueError(f"period_s: must be finite and > 0 (got {period_s!r})")
        tau3 = (t[0], t[1], t[2])
        if self.params.integrator == "rk4":
            self._st, self._tau_applied = plant_step(self._st, self._kp, tau3, h,
                                                     round(h * 1e9))
        else:
            self._dop853(saturate(tau3, self._kp[K_LIMIT]), h)
        self._publish()

    def _dop853(self, tau: tuple[float, float, float], h: float) -> None:
        """The reference integrator: the same right-hand side (``rigid_body_rhs_f``) and
        disturbance through scipy's DOP853 at tight tolerances; ``tau`` is saturated."""
        from scipy.integrate import solve_ivp  # ~1 s of import: only reference runs need it

        JK, dist, has_dist = self._kp[K_JK], self._kp[K_DIST], self._kp[K_HAS_DIST]
        u0, u1, u2 = tau

        def f(t: float, x: np.ndarray) -> np.ndarray:
            d = disturbance_torque(dist, t) if has_dist else (0.0, 0.0, 0.0)
            s0, s1, s2, w0, w1, w2 = x.tolist()
            return np.array(rigid_body_rhs_f(s0, s1, s2, w0, w1, w2, u0 + d[0], u1 + d[1],
                                             u2 + d[2], JK))

        st = self._st
        t0 = st[X_T_S]
        sol = solve_ivp(f, (t0, t0 + h), np.array(st[X_STATE]), method="DOP853",
                        rtol=self.params.dop853_rtol, atol=self.params.dop853_atol)
        if not sol.success:  # pragma: no cover - DOP853 does not fail on this smooth RHS
            raise RuntimeError(f"DOP853 failed: {sol.message}")
        xe = sol.y[:, -1].tolist()
        s = (xe[0], xe[1], xe[2])
        flip = s[0] * s[0] + s[1] * s[1] + s[2] * s[2] > 1.0
        if flip:
            s = shadow(s)
        t_ns = st[X_T_NS] + round(h * 1e9)
        self._st = ((s[0], s[1], s[2], xe[3], xe[4], xe[5]), st[X_CONT_FLIP] != flip,
                    st[X_PUB_FLIP] != flip,
                    t_ns, t_ns * 1e-9)
        self._tau_applied = tau
