"""Simulated rigid spacecraft: integrates one control period at a time with the torque held.

* The commanded torque is held constant over each period (zero-order hold), clipped per
  axis to ``torque_limit_N_m`` when set; a disturbance torque (constant + sinusoid,
  evaluated continuously in time) is added.
* Integration: fixed-step RK4 with ``substeps`` steps per period (default, hand-written on
  floats for speed), or scipy ``solve_ivp`` DOP853 (tight tolerances) for reference runs.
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
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from attitude_common.checks import nonneg_float
from sim_plant.dynamics import (
    PAPER_INERTIA_B,
    RigidBodyParams,
    angular_momentum_N,
    kinetic_energy,
    rigid_body_rhs,
)

__all__ = [
    "DisturbanceParams",
    "NonFiniteTorqueError",
    "PlantParams",
    "RigidBodyPlant",
]

INTEGRATORS = ("rk4", "dop853")


class NonFiniteTorqueError(ValueError):
    """The torque given to the plant is not a finite (3,) vector; nothing was integrated."""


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
        """τ_dist at time t_s [s] in N·m."""
        c = self.constant_N_m
        a = self.sin_amplitude_N_m
        ph = self.sin_phase_rad
        f = self.sin_freq_rad_s
        return (
            c[0] + a[0] * math.sin(f * t_s + ph[0]),
            c[1] + a[1] * math.sin(f * t_s + ph[1]),
            c[2] + a[2] * math.sin(f * t_s + ph[2]),
        )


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


def _make_rk4(body: RigidBodyParams) -> Callable[..., tuple[State6, int]]:
    """Build a float-only RK4 integrator over one period for this inertia.

    Returns ``period(x, tau, t0, h, n, dist)`` → (x_new, number of shadow switches); ``dist``
    is None or a function t ↦ τ_dist(t). The state is switched to the shadow set after any
    substep that leaves |σ| > 1.
    """
    (J00, J01, J02), (_, J11, J12), (_, _, J22) = body.J_B.tolist()
    (K00, K01, K02), (_, K11, K12), (_, _, K22) = body.J_inv.tolist()

    def rhs(
        s0: float, s1: float, s2: float, w0: float, w1: float, w2: float,
        u0: float, u1: float, u2: float,
    ) -> State6:  # fmt: skip
        ss = s0 * s0 + s1 * s1 + s2 * s2
        a = 0.25 * (1.0 - ss)
        d = 0.5 * (s0 * w0 + s1 * w1 + s2 * w2)
        h0 = J00 * w0 + J01 * w1 + J02 * w2
        h1 = J01 * w0 + J11 * w1 + J12 * w2
        h2 = J02 * w0 + J12 * w1 + J22 * w2
        r0 = u0 - (w1 * h2 - w2 * h1)
        r1 = u1 - (w2 * h0 - w0 * h2)
        r2 = u2 - (w0 * h1 - w1 * h0)
        return (
            a * w0 + 0.5 * (s1 * w2 - s2 * w1) + d * s0,
            a * w1 + 0.5 * (s2 * w0 - s0 * w2) + d * s1,
            a * w2 + 0.5 * (s0 * w1 - s1 * w0) + d * s2,
            K00 * r0 + K01 * r1 + K02 * r2,
            K01 * r0 + K11 * r1 + K12 * r2,
            K02 * r0 + K12 * r1 + K22 * r2,
        )

    def period(
        x: State6,
        tau: tuple[float, float, float],
        t0: float,
        h_period: float,
        n: int,
        dist: Callable[[float], tuple[float, float, float]] | None,
    ) -> tuple[State6, int]:
        s0, s1, s2, w0, w1, w2 = x
        u0, u1, u2 = tau
        h = h_period / n
        hh = 0.5 * h
        h6 = h / 6.0
        switches = 0
        ua = ub = uc = tau
        for i in range(n):
            if dist is not None:
                t = t0 + i * h
                da, db, dc = dist(t), dist(t + hh), dist(t + h)
                ua = (u0 + da[0], u1 + da[1], u2 + da[2])
                ub = (u0 + db[0], u1 + db[1], u2 + db[2])
                uc = (u0 + dc[0], u1 + dc[1], u2 + dc[2])
            a0, a1, a2, a3, a4, a5 = rhs(s0, s1, s2, w0, w1, w2, *ua)
            b0, b1, b2, b3, b4, b5 = rhs(
                s0 + hh * a0, s1 + hh * a1, s2 + hh * a2,
                w0 + hh * a3, w1 + hh * a4, w2 + hh * a5, *ub,
            )  # fmt: skip
            c0, c1, c2, c3, c4, c5 = rhs(
                s0 + hh * b0, s1 + hh * b1, s2 + hh * b2,
                w0 + hh * b3, w1 + hh * b4, w2 + hh * b5, *ub,
            )  # fmt: skip
            d0, d1, d2, d3, d4, d5 = rhs(
                s0 + h * c0, s1 + h * c1, s2 + h * c2,
                w0 + h * c3, w1 + h * c4, w2 + h * c5, *uc,
            )  # fmt: skip
            s0 += h6 * (a0 + 2.0 * (b0 + c0) + d0)
            s1 += h6 * (a1 + 2.0 * (b1 + c1) + d1)
            s2 += h6 * (a2 + 2.0 * (b2 + c2) + d2)
            w0 += h6 * (a3 + 2.0 * (b3 + c3) + d3)
            w1 += h6 * (a4 + 2.0 * (b4 + c4) + d4)
            w2 += h6 * (a5 + 2.0 * (b5 + c5) + d5)
            ss = s0 * s0 + s1 * s1 + s2 * s2
            if ss > 1.0:
                s0 = -s0 / ss
                s1 = -s1 / ss
                s2 = -s2 / ss
                switches += 1
        return (s0, s1, s2, w0, w1, w2), switches

    return period


def _shadow(s: tuple[float, float, float]) -> tuple[float, float, float]:
    ss = s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
    if ss == 0.0:
        return (math.inf, math.inf, math.inf)
    return (-s[0] / ss, -s[1] / ss, -s[2] / ss)


class RigidBodyPlant:
    """The simulated spacecraft: ``step(tau_B, period_s)`` advances one control period."""

    def __init__(self, params: PlantParams | None = None) -> None:
        self.params = params if params is not None else PlantParams()
        self._period = _make_rk4(self.params.body)
        d = self.params.disturbance
        self._dist = None if d.is_zero else d.torque_B
        self.reset()

    def reset(self) -> None:
        """Back to t = 0, the initial state, and a fresh noise generator."""
        p = self.params
        s = p.sigma0
        ss = s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
        long_branch = ss > 1.0
        s_int = _shadow(s) if long_branch else s
        self._x: State6 = (*s_int, *p.omega0)
        self._cont_flip = long_branch  # continuous σ = shadow(internal) when True
        self._pub_flip = long_branch  # published σ (before noise) = shadow(internal) when True
        self._t_ns = 0
        self._t_s = 0.0
        self._tau_applied: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._tau_dist: tuple[float, float, float] = (
            self._dist(0.0) if self._dist is not None else (0.0, 0.0, 0.0)
        )
        self._rng = np.random.default_rng(int(p.noise_seed))
        self._publish()

    # -- state views ------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Simulation time [s]."""
        return self._t_s

    @property
    def stamp_ns(self) -> int:
        """Simulation time as integer nanoseconds (sum of rounded periods)."""
        return self._t_ns

    @property
    def sigma_BN(self) -> np.ndarray:
        """True MRP, continuous branch (starts at sigma0, never switched) (3,)."""
        s = self._x[:3]
        return np.array(_shadow(s) if self._cont_flip else s)

    @property
    def sigma_BN_short(self) -> np.ndarray:
        """True MRP on the short set |σ| ≤ 1 (3,)."""
        return np.array(self._x[:3])

    @property
    def omega_BN_B(self) -> np.ndarray:
        """True body rate [rad/s] (3,)."""
        return np.array(self._x[3:])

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
        return np.array(self._tau_dist)

    def measurement(self) -> np.ndarray:
        """Published MRP at the current sample: continuous (or switched) set plus noise."""
        return self._meas.copy()

    def kinetic_energy(self) -> float:
        """½ ωᵀJω [J]."""
        return kinetic_energy(self.omega_BN_B, self.params.body)

    def angular_momentum_N(self) -> np.ndarray:
        """Inertial angular momentum [N·m·s]."""
        return angular_momentum_N(self.sigma_BN_short, self.omega_BN_B, self.params.body)

    # -- stepping -----------------------------------------------------------------------
    def _publish(self) -> None:
        s = self._x[:3]
        lim = self.params.shadow_switch_norm
        if lim is not None:
            pub = _shadow(s) if self._pub_flip else s
            if pub[0] * pub[0] + pub[1] * pub[1] + pub[2] * pub[2] > lim * lim:
                self._pub_flip = not self._pub_flip
            pub = _shadow(s) if self._pub_flip else s
        else:
            pub = _shadow(s) if self._cont_flip else s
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
        lim = self.params.torque_limit_N_m
        if lim is not None:
            t = [min(lim, max(-lim, x)) for x in t]
        tau3 = (t[0], t[1], t[2])
        if self.params.integrator == "rk4":
            x, switches = self._period(
                self._x, tau3, self._t_s, h, self.params.substeps, self._dist
            )
        else:
            x, switches = self._dop853(tau3, h)
        if switches % 2:
            self._cont_flip = not self._cont_flip
            self._pub_flip = not self._pub_flip
        self._x = x
        self._tau_applied = tau3
        self._t_ns += round(h * 1e9)
        self._t_s = self._t_ns * 1e-9
        if self._dist is not None:
            self._tau_dist = self._dist(self._t_s)
        self._publish()

    def _dop853(self, tau: tuple[float, float, float], h: float) -> tuple[State6, int]:
        body = self.params.body
        dist = self._dist
        u_const = np.array(tau)

        def f(t: float, x: np.ndarray) -> np.ndarray:
            u = u_const if dist is None else u_const + np.array(dist(t))
            return rigid_body_rhs(t, x, u, body)

        t0 = self._t_s
        from scipy.integrate import solve_ivp  # ~1 s of import: only reference runs need it

        sol = solve_ivp(
            f,
            (t0, t0 + h),
            np.array(self._x),
            method="DOP853",
            rtol=self.params.dop853_rtol,
            atol=self.params.dop853_atol,
        )
        if not sol.success:  # pragma: no cover - DOP853 does not fail on this smooth RHS
            raise RuntimeError(f"DOP853 failed: {sol.message}")
        xe = sol.y[:, -1].tolist()
        s = (xe[0], xe[1], xe[2])
        ss = s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
        switches = 0
        if ss > 1.0:
            s = _shadow(s)
            switches = 1
        return (s[0], s[1], s[2], xe[3], xe[4], xe[5]), switches
