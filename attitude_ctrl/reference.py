"""Desired attitude trajectories q_d(t) with closed-form first, second and third derivatives.

The controller needs q_d, q̇_d, q̈_d and q⃛_d (W_d and its derivative Ẇ_d, equations.md),
so every trajectory here gives all four analytically. MRPs are of the desired frame D
relative to inertial N (``sigma_DN``); derivatives are in 1/s, 1/s², 1/s³.

Singularity policy: MRPs are singular at an eigenangle of 360° and the controller assumes a
continuous q, so a trajectory is never switched to its shadow set. Instead every trajectory
reports ``max_mrp_norm(duration_s)``, the largest |q_d| over [0, duration_s] (computed in
closed form), and ``make_trajectory`` refuses one that exceeds the bound before it starts.
A spin about a fixed axis therefore only runs for less than one revolution (minus the
margin the bound gives: |q| = 10 ↔ eigenangle 4·atan(10) ≈ 337°).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from attitude_common.checks import finite_float
from attitude_common.mrp import mrp_to_quat, quat_compose

__all__ = [
    "HoldTrajectory",
    "PaperTrajectory",
    "ReferenceSample",
    "SlewTrajectory",
    "SpinTrajectory",
    "Trajectory",
    "TrajectoryBoundError",
    "make_trajectory",
    "septic_profile",
]


class TrajectoryBoundError(ValueError):
    """A trajectory's |q_d| exceeds the allowed MRP norm over its run."""


@dataclass(frozen=True, eq=False)
class ReferenceSample:
    """The desired attitude at one time, with the three derivatives the controller needs
    (ω_d, ω̇_d and ω̈_d follow from them, eq. 15).

    Attributes
    ----------
    q_d : ndarray (3,)
        Desired MRP σ_DN [-].
    q_d_dot, q_d_ddot, q_d_dddot : ndarray (3,)
        Its first, second and third time derivatives [1/s, 1/s², 1/s³].
    """

    q_d: np.ndarray
    q_d_dot: np.ndarray
    q_d_ddot: np.ndarray
    q_d_dddot: np.ndarray

    def is_finite(self) -> bool:
        """Whether the sample can be used: every component of q_d and of every derivative
        finite (a node refuses a non-finite reference rather than act on it).

        Returns
        -------
        bool
        """
        return bool(
            np.isfinite(self.q_d).all()
            and np.isfinite(self.q_d_dot).all()
            and np.isfinite(self.q_d_ddot).all()
            and np.isfinite(self.q_d_dddot).all()
        )


class Trajectory(Protocol):
    """Anything with a closed-form sample and an MRP-norm bound over a run."""

    def sample(self, t_s: float) -> ReferenceSample:
        """The reference at one time, in closed form (no integration, any order of calls).

        Parameters
        ----------
        t_s : float
            Time since the run's start [s].

        Returns
        -------
        ReferenceSample
            q_d [-] and its first three derivatives [1/s, 1/s², 1/s³].
        """
        ...

    def max_mrp_norm(self, duration_s: float) -> float:
        """How close the run comes to the MRP singularity, checked before a run starts.

        Parameters
        ----------
        duration_s : float
            Length of the run [s], >= 0.

        Returns
        -------
        float
            The largest |q_d(t)| [-] for t in [0, duration_s] (inf: it reaches the
            singularity).
        """
        ...


def _finite_vec3(value: Any, name: str) -> tuple[float, float, float]:
    v = np.asarray(value, dtype=float)
    if v.shape != (3,):
        raise ValueError(f"{name}: expected 3 components, got shape {v.shape}")
    if not np.isfinite(v).all():
        raise ValueError(f"{name}: not finite")
    return (float(v[0]), float(v[1]), float(v[2]))


def _unit_axis(value: Any, name: str) -> tuple[float, float, float]:
    a = np.asarray(_finite_vec3(value, name))
    n = float(np.sqrt(a @ a))
    if n < 1e-12:
        raise ValueError(f"{name}: must be a non-zero vector")
    a = a / n
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class PaperTrajectory:
    """The paper's q_d (section 6): q_d = k̂_d(t) tan(φ_d/4) on a cone about the z axis.

    k̂_d = [sin c cos ωt, sin c sin ωt, cos c] with cone half-angle c = 30° (so
    k̂_d = ½[cos 0.2t, sin 0.2t, √3]), rate ω = 0.2 rad/s and φ_d = π rad (|q_d| = 1).
    The defaults are the paper's; ValueError names a non-finite parameter.

    Parameters
    ----------
    rate_rad_s : float
        Cone rate ω [rad/s].
    eigenangle_rad : float
        φ_d [rad], in (−2π, 2π); |q_d| = |tan(φ_d/4)|.
    cone_half_angle_rad : float
        Angle c of k̂_d from the z axis [rad].
    """

    rate_rad_s: float = 0.2  #: cone rate ω [rad/s]
    eigenangle_rad: float = math.pi  #: φ_d [rad], |q_d| = tan(φ_d/4)
    cone_half_angle_rad: float = math.pi / 6.0  #: angle of k̂_d from the z axis [rad]

    def __post_init__(self) -> None:
        finite_float(self.rate_rad_s, "rate_rad_s")
        finite_float(self.cone_half_angle_rad, "cone_half_angle_rad")
        phi = finite_float(self.eigenangle_rad, "eigenangle_rad")
        if not -2.0 * math.pi < phi < 2.0 * math.pi:
            raise ValueError("eigenangle_rad: must lie in (-2π, 2π) (MRP singular at ±2π)")

    def sample(self, t_s: float) -> ReferenceSample:
        """q_d [-] and derivatives at t_s [s] (``Trajectory.sample``)."""
        g = math.tan(self.eigenangle_rad / 4.0)
        w = self.rate_rad_s
        r = g * math.sin(self.cone_half_angle_rad)
        z = g * math.cos(self.cone_half_angle_rad)
        c = math.cos(w * t_s)
        s = math.sin(w * t_s)
        return ReferenceSample(
            q_d=np.array([r * c, r * s, z]),
            q_d_dot=np.array([-r * w * s, r * w * c, 0.0]),
            q_d_ddot=np.array([-r * w * w * c, -r * w * w * s, 0.0]),
            q_d_dddot=np.array([r * w**3 * s, -r * w**3 * c, 0.0]),
        )

    def max_mrp_norm(self, duration_s: float) -> float:
        """|q_d| = |tan(φ_d/4)| [-] for all t (``Trajectory.max_mrp_norm``)."""
        return abs(math.tan(self.eigenangle_rad / 4.0))


@dataclass(frozen=True)
class HoldTrajectory:
    """Hold a fixed attitude σ_hold (all derivatives zero): a regulation run.

    Parameters
    ----------
    sigma_hold : 3 floats
        The MRP to hold [-], finite.
    """

    sigma_hold: tuple[float, float, float] = (0.0, 0.0, 0.0)  #: MRP to hold

    def __post_init__(self) -> None:
        object.__setattr__(self, "sigma_hold", _finite_vec3(self.sigma_hold, "sigma_hold"))

    def sample(self, t_s: float) -> ReferenceSample:
        """Constant q_d [-], zero derivatives, at any t_s [s] (``Trajectory.sample``)."""
        z = np.zeros(3)
        return ReferenceSample(np.array(self.sigma_hold), z, z.copy(), z.copy())

    def max_mrp_norm(self, duration_s: float) -> float:
        """|σ_hold| [-] (``Trajectory.max_mrp_norm``)."""
        return float(np.linalg.norm(self.sigma_hold))


def septic_profile(tau: float) -> tuple[float, float, float, float]:
    """Rest-to-rest profile s(τ) = 35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷ and ds/dτ, d²s/dτ², d³s/dτ³.

    s(0) = 0, s(1) = 1, the first three derivatives vanish at both ends, s is monotone on
    [0, 1]; outside [0, 1] it is held (0 before, 1 after), so it is C³ everywhere: the
    slew's q⃛_d, which the controller uses, has no jump.

    Parameters
    ----------
    tau : float
        Normalized time [-] (0 at the start of the profile, 1 at its end).

    Returns
    -------
    (s, ds, d2s, d3s) : 4 floats
        s [-] and its derivatives with respect to τ [-]; divide by T, T², T³ for time
        derivatives of a profile lasting T [s].
    """
    if tau <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0, 0.0
    t = tau
    t2 = t * t
    t3 = t2 * t
    t4 = t3 * t
    s = t4 * (35.0 - 84.0 * t + 70.0 * t2 - 20.0 * t3)
    s1 = t3 * (140.0 - 420.0 * t + 420.0 * t2 - 140.0 * t3)
    s2 = t2 * (420.0 - 1680.0 * t + 2100.0 * t2 - 840.0 * t3)
    s3 = t * (840.0 - 5040.0 * t + 8400.0 * t2 - 4200.0 * t3)
    return s, s1, s2, s3


class _AxisRotationTrajectory:
    """q_d(t) for a rotation by φ(t) about a fixed axis â applied to a start attitude σ0.

    Quaternion (scalar-last) β_d(t) = β(â, φ(t)) ⊗ β(σ0), i.e. [DN] = [R(â, φ)][D0 N] with
    â in the start frame D0 (an eigen-axis rotation). The composition is linear in the
    rotation quaternion u(φ) = [â sin(φ/2), cos(φ/2)], so β_d = M u with constant M, and
    σ = v/(1 + w) is differentiated three times in closed form (quotient rule).
    """

    def __init__(self, axis: tuple[float, float, float], sigma0: tuple[float, float, float]):
        self._axis = np.asarray(axis, dtype=float)
        b0 = mrp_to_quat(np.asarray(sigma0))
        # Columns: the composition applied to each basis quaternion (bilinear map).
        self._M = np.column_stack([quat_compose(e, b0) for e in np.eye(4)])
        # w(φ) = M[3] · u(φ) = A sin(φ/2) + B cos(φ/2) = R cos(φ/2 − δ)
        A = float(self._M[3, :3] @ self._axis)
        B = float(self._M[3, 3])
        self._R = math.hypot(A, B)
        self._delta = math.atan2(A, B)

    def _phi(self, t_s: float) -> tuple[float, float, float, float]:
        raise NotImplementedError

    def _phi_range(self, duration_s: float) -> tuple[float, float]:
        raise NotImplementedError

    def sample(self, t_s: float) -> ReferenceSample:
        """q_d [-] and derivatives at t_s [s] (``Trajectory.sample``)."""
        phi, p1, p2, p3 = self._phi(t_s)
        a = self._axis
        c = math.cos(0.5 * phi)
        s = math.sin(0.5 * phi)
        u0 = np.array([a[0] * s, a[1] * s, a[2] * s, c])
        du = 0.5 * np.array([a[0] * c, a[1] * c, a[2] * c, -s])  # du/dφ; d²u/dφ² = −u/4
        u1 = du * p1
        u2 = -0.25 * u0 * p1 * p1 + du * p2
        u3 = -0.25 * du * p1**3 - 0.75 * u0 * p1 * p2 + du * p3
        M = self._M
        b, b1, b2, b3 = M @ u0, M @ u1, M @ u2, M @ u3
        w, w1, w2, w3 = b[3], b1[3], b2[3], b3[3]
        h = 1.0 / (1.0 + w)
        h1 = -h * h * w1
        h2 = 2.0 * h**3 * w1 * w1 - h * h * w2
        h3 = -6.0 * h**4 * w1**3 + 6.0 * h**3 * w1 * w2 - h * h * w3
        v, v1, v2, v3 = b[:3], b1[:3], b2[:3], b3[:3]
        return ReferenceSample(
            q_d=v * h,
            q_d_dot=v1 * h + v * h1,
            q_d_ddot=v2 * h + 2.0 * v1 * h1 + v * h2,
            q_d_dddot=v3 * h + 3.0 * v2 * h1 + 3.0 * v1 * h2 + v * h3,
        )

    def max_mrp_norm(self, duration_s: float) -> float:
        """Exact max |q_d| [-] over [0, duration_s] [s] (``Trajectory.max_mrp_norm``).

        |σ| = |v|/(1 + w) for the attitude quaternion (v, w) falls as w rises, and
        w = R cos(φ/2 − δ); so the max is at the φ of the range where w is least: an end of
        the range, or inside it where φ/2 − δ ≡ π (mod 2π). |σ| is evaluated there from the
        quaternion itself, |v|/(1 + w): no 1 − w, which rounds to 0 for a rotation of 1e-12."""
        lo, hi = self._phi_range(duration_s)
        candidates = [lo, hi]
        # Is there an x = φ/2 in [lo/2, hi/2] with x − δ ≡ π (mod 2π)? Then w = −R there.
        n = math.ceil((0.5 * lo - self._delta - math.pi) / (2.0 * math.pi))
        x = self._delta + math.pi + 2.0 * math.pi * n
        if x <= 0.5 * hi:
            candidates.append(2.0 * x)
        a = self._axis
        worst = 0.0
        for phi in candidates:
            c, s_ = math.cos(0.5 * phi), math.sin(0.5 * phi)
            b = self._M @ np.array([a[0] * s_, a[1] * s_, a[2] * s_, c])
            if b[3] <= -1.0 + 1e-15:
                return math.inf
            worst = max(worst, float(np.linalg.norm(b[:3])) / (1.0 + float(b[3])))
        return worst


class SlewTrajectory(_AxisRotationTrajectory):
    """Rest-to-rest eigen-axis slew by ``angle_rad`` about ``axis`` from ``sigma_start``.

    φ(t) = angle_rad · s((t − start_s)/duration_s) with the septic profile: q_d is held at
    σ_start before start_s and at the final attitude after start_s + duration_s, and q̇_d,
    q̈_d, q⃛_d are continuous and zero at both ends. ``axis`` is in the start frame.

    Parameters
    ----------
    axis : 3 floats
        Rotation axis â in the start frame [-], non-zero (normalized here).
    angle_rad : float
        Slew angle [rad].
    start_s : float
        When the slew begins [s].
    duration_s : float
        How long it lasts [s], > 0.
    sigma_start : 3 floats
        Start attitude σ_start [-].
    """

    def __init__(
        self,
        axis: Any = (0.0, 0.0, 1.0),
        angle_rad: float = math.pi / 2.0,
        start_s: float = 0.0,
        duration_s: float = 60.0,
        sigma_start: Any = (0.0, 0.0, 0.0),
    ) -> None:
        self.axis = _unit_axis(axis, "axis")
        self.angle_rad = finite_float(angle_rad, "angle_rad")
        self.start_s = finite_float(start_s, "start_s")
        self.duration_s = finite_float(duration_s, "duration_s")
        if self.duration_s <= 0.0:
            raise ValueError("duration_s: must be > 0")
        self.sigma_start = _finite_vec3(sigma_start, "sigma_start")
        super().__init__(self.axis, self.sigma_start)

    def _phi(self, t_s: float) -> tuple[float, float, float, float]:
        T = self.duration_s
        s, s1, s2, s3 = septic_profile((t_s - self.start_s) / T)
        a = self.angle_rad
        return a * s, a * s1 / T, a * s2 / T**2, a * s3 / T**3

    def _phi_range(self, duration_s: float) -> tuple[float, float]:
        a = self.angle_rad
        if self.start_s >= duration_s:  # the slew never starts within the run
            return 0.0, 0.0
        s_end = septic_profile((duration_s - self.start_s) / self.duration_s)[0]
        s_begin = septic_profile(-self.start_s / self.duration_s)[0]
        return min(a * s_begin, a * s_end), max(a * s_begin, a * s_end)


class SpinTrajectory(_AxisRotationTrajectory):
    """Constant-rate spin: rotation by φ(t) = angle0_rad + rate_rad_s·t about ``axis`` applied
    to ``sigma0`` (axis in the start frame, so also body-fixed: a pure spin).

    |q_d| grows without bound as the accumulated rotation nears 360°: use
    ``max_mrp_norm`` / ``make_trajectory`` to keep the run short enough.

    Parameters
    ----------
    axis : 3 floats
        Spin axis in the start frame [-], non-zero (normalized here).
    rate_rad_s : float
        Spin rate [rad/s].
    angle0_rad : float
        Rotation already applied at t = 0 [rad].
    sigma0 : 3 floats
        Start attitude [-].
    """

    def __init__(
        self,
        axis: Any = (0.0, 0.0, 1.0),
        rate_rad_s: float = 0.05,
        angle0_rad: float = 0.0,
        sigma0: Any = (0.0, 0.0, 0.0),
    ) -> None:
        self.axis = _unit_axis(axis, "axis")
        self.rate_rad_s = finite_float(rate_rad_s, "rate_rad_s")
        self.angle0_rad = finite_float(angle0_rad, "angle0_rad")
        self.sigma0 = _finite_vec3(sigma0, "sigma0")
        super().__init__(self.axis, self.sigma0)

    def _phi(self, t_s: float) -> tuple[float, float, float, float]:
        return self.angle0_rad + self.rate_rad_s * t_s, self.rate_rad_s, 0.0, 0.0

    def _phi_range(self, duration_s: float) -> tuple[float, float]:
        a = self.angle0_rad
        b = a + self.rate_rad_s * duration_s
        return min(a, b), max(a, b)


@dataclass(frozen=True)
class _Spec:
    factory: Any
    params: tuple[str, ...] = field(default_factory=tuple)


_TRAJECTORIES: dict[str, _Spec] = {
    "paper": _Spec(PaperTrajectory, ("rate_rad_s", "eigenangle_rad", "cone_half_angle_rad")),
    "hold": _Spec(HoldTrajectory, ("sigma_hold",)),
    "slew": _Spec(
        SlewTrajectory, ("axis", "angle_rad", "start_s", "duration_s", "sigma_start")
    ),
    "spin": _Spec(SpinTrajectory, ("axis", "rate_rad_s", "angle0_rad", "sigma0")),
}

TRAJECTORY_NAMES: tuple[str, ...] = tuple(_TRAJECTORIES)


def make_trajectory(
    name: str,
    params: dict[str, Any] | None = None,
    max_mrp_norm: float = 10.0,
    duration_s: float = 3600.0,
) -> Trajectory:
    """Build a trajectory by name from a parameter dict.

    Parameters
    ----------
    name : str
        "paper", "hold", "slew" or "spin".
    params : dict, optional
        The trajectory's parameters (``trajectory_parameter_names(name)``), units as their
        names say (``_s`` [s], ``_rad`` [rad], ``_rad_s`` [rad/s], MRPs [-]).
    max_mrp_norm : float
        Largest |q_d| [-] allowed within the run.
    duration_s : float
        Length of the run [s] over which the bound is checked.

    Returns
    -------
    Trajectory
        An object whose ``sample(t_s)`` gives q_d [-] and its first three derivatives
        [1/s, 1/s², 1/s³].

    Raises ValueError naming an unknown trajectory or parameter, and TrajectoryBoundError
    (a ValueError) when |q_d| would exceed ``max_mrp_norm`` within [0, duration_s].
    """
    if name not in _TRAJECTORIES:
        raise ValueError(f"trajectory: unknown name {name!r} (known: {', '.join(_TRAJECTORIES)})")
    bound = finite_float(max_mrp_norm, "max_mrp_norm")
    if bound <= 0.0:
        raise ValueError("max_mrp_norm: must be > 0")
    run = finite_float(duration_s, "duration_s")
    if run < 0.0:
        raise ValueError("duration_s: must be >= 0")
    spec = _TRAJECTORIES[name]
    params = dict(params or {})
    for key in params:
        if key not in spec.params:
            raise ValueError(
                f"{name}.{key}: unknown parameter (known: {', '.join(spec.params)})"
            )
    traj: Trajectory = spec.factory(**params)
    peak = traj.max_mrp_norm(run)
    if not peak <= bound:
        raise TrajectoryBoundError(
            f"trajectory {name!r}: |q_d| reaches {peak:.4g} > max_mrp_norm={bound:g} within "
            f"duration_s={run:g} s (MRPs are singular at an eigenangle of 360°); shorten the "
            f"run, reduce the rotation or raise max_mrp_norm"
        )
    return traj


def trajectory_parameter_names(name: str) -> tuple[str, ...]:
    """The parameters a trajectory accepts: what a scenario's ``reference.params`` may set
    and a campaign may disperse.

    Parameters
    ----------
    name : str
        A trajectory name (``TRAJECTORY_NAMES``); ValueError for an unknown one.

    Returns
    -------
    tuple of str
        Parameter names, each ending in its unit (``_s``, ``_rad``, ``_rad_s``; MRPs [-]).
    """
    if name not in _TRAJECTORIES:
        raise ValueError(f"trajectory: unknown name {name!r} (known: {', '.join(_TRAJECTORIES)})")
    return _TRAJECTORIES[name].params


class OffGridTickError(ValueError):
    """A lockstep clock tick whose stamp is not a whole number of sample periods."""


class LeadSchedule:
    """Which reference stamps to publish, ahead of the lockstep clock.

    The plant publishes ``/clock`` only every few samples (each tick costs a DDS delivery to
    every sim-time subscriber), so at a tick t the reference node publishes every sample
    stamp k * period_ns in (already published, t + lead_ns]: the references are there before
    the plant publishes those samples, and the reference node is off the critical path. Each
    stamp is published once; a repeated tick (the plant's last-resort repeat of an unanswered
    first tick) gets its whole window again, since those references may have been lost.
    Stamps are integers [ns]; the grid starts at 0, as the plant's sample stamps do.

    Parameters
    ----------
    period_ns : int
        Sample period [ns], > 0 (the plant's).
    lead_ns : int
        How far ahead of a tick references are published [ns], >= 0.
    """

    def __init__(self, period_ns: int, lead_ns: int) -> None:
        if period_ns <= 0:
            raise ValueError(f"period_ns must be > 0, got {period_ns}")
        if lead_ns < 0:
            raise ValueError(f"lead_ns must be >= 0, got {lead_ns}")
        self.period_ns = period_ns
        self.lead_ns = lead_ns
        self.next_k = 0            # first grid index not yet published
        self.last_tick_ns: int | None = None

    def reset(self) -> None:
        """Nothing published yet (a new run)."""
        self.next_k = 0
        self.last_tick_ns = None

    def due(self, tick_ns: int) -> list[int]:
        """The stamps to publish at a clock tick.

        Parameters
        ----------
        tick_ns : int
            The tick's sim time [ns]; a whole number of periods, else OffGridTickError
            (state untouched).

        Returns
        -------
        list of int
            Sample stamps [ns], increasing: those in (already published, tick + lead], or
            the tick's whole window again for a repeated tick.
        """
        if tick_ns < 0 or tick_ns % self.period_ns:
            raise OffGridTickError(
                f"clock tick {tick_ns} ns is not a multiple of the sample period "
                f"{self.period_ns} ns: rate_hz must equal the plant's")
        k_tick = tick_ns // self.period_ns
        k_end = (tick_ns + self.lead_ns) // self.period_ns
        if tick_ns == self.last_tick_ns:
            return [k * self.period_ns for k in range(k_tick, k_end + 1)]
        start = max(self.next_k, k_tick)
        self.next_k = max(self.next_k, k_end + 1)
        self.last_tick_ns = tick_ns
        return [k * self.period_ns for k in range(start, k_end + 1)]
