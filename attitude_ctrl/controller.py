"""Velocity-free adaptive attitude tracking controller (paper eqs. 18-20, 29-30), sampled.

Continuous-time law (equations.md), using the measured MRP q and the reference only:

    e   = q_d − q
    e_f = −k e + p,         ṗ = −(k+1) p + (k²+1) e,      p(0) = k e(0),  k = 1 + k_s
    τ   = Tᵀ(q) [W_d θ̂ − k e_f + e]
    θ̂   = Γ ∫ W_dᵀ(e + e_f) + Γ W_dᵀ e − Γ ∫ Ẇ_dᵀ e + c,   c = θ̂(0) − Γ W_d(0)ᵀ e(0)

Discretization (measured, see docs/algorithms.md): the filter ṗ uses the exact
first-order-hold (ramp-invariant) update over the actual sample interval h = t_n − t_{n−1},
treating e as linear between the previous and the current sample (causal: both are known
at t_n). With a = k+1, b = k²+1, x = a h, Φ = e^{−x}:

    p_n = Φ p_{n−1} + b (β_prev e_{n−1} + β_cur e_n)
    β_prev = (1 − Φ(1 + x)) / (a x),   β_cur = (1 − Φ)/a − β_prev

The two integrals of eq. 30 use the trapezoidal rule over the same h. "zoh"
(p_n = Φ p_{n−1} + b (1−Φ)/a e_{n−1}) and "rectangular" (forward Euler) are kept as
baselines for the benchmark only. No ω, no ė and no differentiation of q is used anywhere:
W_d and Ẇ_d come from the reference's closed-form q_d, q̇_d, q̈_d, q⃛_d.

Input stage: either MRP set is accepted. σ and its shadow set −σ/|σ|² are the same
attitude, and sources differ in which they report (attitude sensors the short set |σ| ≤ 1,
the simulated plant by default the continuous set); a switch between them is a jump of
|σ| + 1/|σ| ≥ 2 in q that the filter would take for a huge error step. Each accepted sample
uses whichever of σ, −σ/|σ|² is nearer (Euclidean, in MRP space) the last accepted q — the
q_d of the same stamp on the first sample and on a gap restart — which is the continuous
branch whenever q moves less than 1 per sample, and the identity on a continuous input. The
two distances compare in closed form: the shadow is nearer r iff 2 σ·r < |σ|² − 1 (σ = 0
and a |σ|² that overflows keep σ). Telemetry counts the samples that used the shadow
(``n_shadowed``) and the choice changes (``n_input_switches``).

Rejected samples (non-finite measurement or reference, stamp not after the last accepted
one, non-finite result) leave every state untouched; the step then returns the last
accepted torque (zero before the first) with ``accepted=False`` and a status/counter in the
telemetry. A sample interval longer than ``max_step_s`` is accepted as a *filter restart*:
p is re-initialized to k e (e_f = 0) and θ̂ continues from its last value, because
interpolating e linearly across a long gap is not meaningful.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from attitude_common.checks import as_float, positive_float
from attitude_ctrl._vec3 import (
    J_mul,
    PT_mul,
    TT_mul,
    Vec3,
    Vec6,
    WdotT_mul,
    WT_mul,
    cross,
    ref_rates,
)
from attitude_ctrl.reference import ReferenceSample

__all__ = [
    "STATUS_VALUES",
    "AdaptiveController",
    "ControllerParams",
    "ControllerTelemetry",
    "foh_coefficients",
    "zoh_coefficients",
]

DISCRETIZATIONS = ("foh", "zoh")
INTEGRATIONS = ("trapezoid", "rectangular")

STATUS_OK = "ok"
STATUS_INITIALIZED = "initialized"
STATUS_RESTARTED = "restarted_after_gap"
STATUS_BAD_MEAS = "rejected_nonfinite_measurement"
STATUS_BAD_REF = "rejected_nonfinite_reference"
STATUS_STALE = "rejected_stale_stamp"
STATUS_BAD_OUT = "rejected_nonfinite_output"
STATUS_OUT_OF_RANGE = "rejected_measurement_out_of_range"
STATUS_SOURCE_STALE = "held_stale_source"
STATUS_NONE = "not_started"
STATUS_VALUES: tuple[str, ...] = (
    STATUS_NONE,
    STATUS_INITIALIZED,
    STATUS_OK,
    STATUS_RESTARTED,
    STATUS_BAD_MEAS,
    STATUS_BAD_REF,
    STATUS_STALE,
    STATUS_BAD_OUT,
    STATUS_OUT_OF_RANGE,
    STATUS_SOURCE_STALE,
)


def _tuple_of_floats(value: Any, n: int, name: str) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: not numeric ({value!r})") from None
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected {n} values, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: not finite")
    return tuple(float(x) for x in arr)


@dataclass(frozen=True)
class ControllerParams:
    """Controller gains and options; validated on construction (ValueError names the field)."""

    k_s: float = 49.0  #: extra filter/feedback gain k_s > 0 [-]; k = 1 + k_s (paper: k = 50)
    #: diagonal of Γ [kg·m²·s per unit of W_dᵀ·e integral], all > 0 (paper's values)
    gamma: tuple[float, ...] = (5e4, 5e4, 5e4, 1e5, 1e5, 1e5)
    #: θ̂(0) in THETA_ORDER [kg·m²] (paper: zero)
    theta_hat0: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    #: per-axis saturation of the commanded torque [N·m]; None = no limit
    torque_limit_N_m: float | None = None
    #: filter discretization: "foh" (ramp-invariant, default) or "zoh" (baseline)
    discretization: str = "foh"
    #: eq. 30 integrals: "trapezoid" (default) or "rectangular" (forward Euler, baseline)
    integration: str = "trapezoid"
    #: a sample interval above this [s] restarts the filter (p = k e); θ̂ is kept
    max_step_s: float = 0.5
    #: measurements with |σ_BN| above this [-] are rejected as implausible; inf = no bound
    max_attitude_norm: float = math.inf

    def __post_init__(self) -> None:
        object.__setattr__(self, "k_s", positive_float(self.k_s, "k_s"))
        gamma = _tuple_of_floats(self.gamma, 6, "gamma")
        for i, g in enumerate(gamma):
            if g <= 0.0:
                raise ValueError(f"gamma: entry {i} must be > 0 (got {g})")
        object.__setattr__(self, "gamma", gamma)
        object.__setattr__(
            self, "theta_hat0", _tuple_of_floats(self.theta_hat0, 6, "theta_hat0")
        )
        if self.torque_limit_N_m is not None:
            object.__setattr__(
                self,
                "torque_limit_N_m",
                positive_float(self.torque_limit_N_m, "torque_limit_N_m"),
            )
        if self.discretization not in DISCRETIZATIONS:
            raise ValueError(
                f"discretization: must be one of {DISCRETIZATIONS} (got {self.discretization!r})"
            )
        if self.integration not in INTEGRATIONS:
            raise ValueError(
                f"integration: must be one of {INTEGRATIONS} (got {self.integration!r})"
            )
        object.__setattr__(self, "max_step_s", positive_float(self.max_step_s, "max_step_s"))
        if self.max_attitude_norm != math.inf:
            object.__setattr__(self, "max_attitude_norm",
                               positive_float(self.max_attitude_norm, "max_attitude_norm"))

    @property
    def k(self) -> float:
        """Filter/feedback gain k = 1 + k_s [-] (eq. 20)."""
        return 1.0 + self.k_s

    @classmethod
    def from_k(cls, k: float, **kwargs: Any) -> ControllerParams:
        """Build from k directly (k > 1), e.g. the paper's k = 50."""
        kf = as_float(k, "k")
        if not math.isfinite(kf) or kf <= 1.0:
            raise ValueError(f"k: must be finite and > 1 (k = 1 + k_s, k_s > 0), got {k!r}")
        return cls(k_s=kf - 1.0, **kwargs)


@dataclass(frozen=True, eq=False)
class ControllerTelemetry:
    """One step's outputs and bookkeeping (arrays are fresh copies)."""

    e: np.ndarray  #: attitude error q_d − q (3,) [-]
    e_f: np.ndarray  #: filter output (3,) [1/s-like pseudo-velocity error]
    p: np.ndarray  #: filter state (3,)
    tau_B: np.ndarray  #: commanded torque after saturation (3,) [N·m]
    theta_hat: np.ndarray  #: θ̂ (6,) in THETA_ORDER [kg·m²]
    accepted: bool  #: False when this sample was rejected
    status: str  #: one of STATUS_VALUES
    saturated: bool  #: True when any axis of tau_B was clipped
    n_steps: int  #: accepted samples since reset
    n_rejected_measurement: int
    n_rejected_reference: int
    n_rejected_stamp: int
    n_rejected_output: int
    n_restarts: int  #: filter restarts after a gap > max_step_s
    stamp_ns: int  #: stamp of this sample [ns]
    dt_s: float  #: interval since the previous accepted sample [s] (0 on initialization)
    #: True when the input stage used the shadow set −σ/|σ|² of this sample's σ_BN (of the
    #: last accepted sample when this one was rejected, like e, e_f, p)
    shadowed: bool = False
    #: accepted samples since reset on which the input stage used the shadow set
    n_shadowed: int = 0
    #: accepted samples since reset whose set choice differs from the previous accepted
    #: sample's (= how often the source switched MRP sets)
    n_input_switches: int = 0
    #: samples its source marked stale (held, not stepped)
    n_stale: int = 0


def foh_coefficients(a: float, h_s: float) -> tuple[float, float, float]:
    """Ramp-invariant discretization of ẋ = −a x + u over h_s with u linear in time.

    Parameters
    ----------
    a : float
        Pole of the filter [1/s], > 0 (the controller's a = k + 1).
    h_s : float
        Sample interval [s], > 0.

    Returns
    -------
    tuple of float
        (Φ [-], β_prev [s], β_cur [s]) with x_n = Φ x_{n−1} + β_prev u_{n−1} + β_cur u_n.
    """
    x = a * h_s
    phi = math.exp(-x)
    if x < 1e-4:  # series: avoid cancellation in 1 − Φ(1 + x)
        g = x * (0.5 - x * (1.0 / 3.0 - x * (0.125 - x / 30.0)))  # (1 − Φ(1+x))/x
        c0 = h_s * (1.0 - x * (0.5 - x * (1.0 / 6.0 - x / 24.0)))  # (1 − Φ)/a
    else:
        g = (-math.expm1(-x) - x * phi) / x
        c0 = -math.expm1(-x) / a
    b_prev = g / a
    return phi, b_prev, c0 - b_prev


def zoh_coefficients(a: float, h_s: float) -> tuple[float, float, float]:
    """Step-invariant (zero-order-hold on the previous input) version of foh_coefficients.

    Parameters
    ----------
    a : float
        Pole of the filter [1/s], > 0.
    h_s : float
        Sample interval [s], > 0.

    Returns
    -------
    tuple of float
        (Φ [-], β_prev [s], 0.0): x_n = Φ x_{n−1} + β_prev u_{n−1}.
    """
    x = a * h_s
    return math.exp(-x), -math.expm1(-x) / a, 0.0


_ZERO3 = (0.0, 0.0, 0.0)
_INF = math.inf
_new_object = object.__new__
_ZERO6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _as3(v: Any, name: str) -> list[float]:
    """A 3-vector as a list of Python floats (fast for a float (3,) ndarray)."""
    if type(v) is np.ndarray and v.shape == (3,):
        return v.tolist()
    a = np.asarray(v, dtype=float)
    if a.shape != (3,):
        raise ValueError(f"{name}: expected 3 components, got shape {a.shape}")
    return a.tolist()


def _finite3(v: Sequence[float]) -> bool:
    return math.isfinite(v[0] + v[1] + v[2])


def _axpy6(x: Vec6, a: float, y: Vec6, z: Vec6) -> Vec6:
    """x + a (y + z) for 6-tuples (one trapezoid / rectangle step of an integral)."""
    return (
        x[0] + a * (y[0] + z[0]),
        x[1] + a * (y[1] + z[1]),
        x[2] + a * (y[2] + z[2]),
        x[3] + a * (y[3] + z[3]),
        x[4] + a * (y[4] + z[4]),
        x[5] + a * (y[5] + z[5]),
    )


def _theta6(g: Vec6, i1: Vec6, wte: Vec6, i2: Vec6, c: Vec6) -> Vec6:
    """θ̂ = Γ (I1 + W_dᵀe − I2) + c (eq. 30 with the initial-estimate constant)."""
    return (
        g[0] * (i1[0] + wte[0] - i2[0]) + c[0],
        g[1] * (i1[1] + wte[1] - i2[1]) + c[1],
        g[2] * (i1[2] + wte[2] - i2[2]) + c[2],
        g[3] * (i1[3] + wte[3] - i2[3]) + c[3],
        g[4] * (i1[4] + wte[4] - i2[4]) + c[4],
        g[5] * (i1[5] + wte[5] - i2[5]) + c[5],
    )


class AdaptiveController:
    """Sampled adaptive controller: ``step`` once per measurement; ``reset`` forgets all state.

    Inputs per step: the measurement stamp [ns], the measured MRP σ_BN and the reference
    sample at the same stamp. Output: torque τ_B [N·m] (3,) and ControllerTelemetry.
    """

    def __init__(self, params: ControllerParams | None = None) -> None:
        self.params = params if params is not None else ControllerParams()
        p = self.params
        self._k = p.k
        self._a = p.k + 1.0
        self._b = p.k * p.k + 1.0
        self._gamma = p.gamma
        self._coeffs = foh_coefficients if p.discretization == "foh" else zoh_coefficients
        self._trapezoid = p.integration == "trapezoid"
        self._limit = p.torque_limit_N_m
        self._max_step_ns = round(p.max_step_s * 1e9)
        self._max_norm2 = p.max_attitude_norm * p.max_attitude_norm
        self.reset()

    def reset(self) -> None:
        """Return to the never-started state: the next accepted sample re-initializes."""
        self._started = False
        self._stamp_ns = 0
        self._e: tuple[float, float, float] = _ZERO3
        self._p: tuple[float, float, float] = _ZERO3
        self._ef: tuple[float, float, float] = _ZERO3
        self._g1: tuple[float, ...] = _ZERO6  # W_dᵀ(e + e_f) at the last sample
        self._g2: tuple[float, ...] = _ZERO6  # Ẇ_dᵀ e at the last sample
        self._I1: tuple[float, ...] = _ZERO6
        self._I2: tuple[float, ...] = _ZERO6
        self._c: tuple[float, ...] = _ZERO6
        self._theta: tuple[float, ...] = self.params.theta_hat0
        self._tau: tuple[float, float, float] = _ZERO3
        self._saturated = False
        self._q: tuple[float, float, float] = _ZERO3  # last accepted q (after the input stage)
        self._shadowed = False  # the last accepted sample used the shadow set
        self._h_cache = (-1, 0.0, 0.0, 0.0)
        self.n_steps = 0
        self.n_rejected_measurement = 0
        self.n_rejected_reference = 0
        self.n_rejected_stamp = 0
        self.n_rejected_output = 0
        self.n_restarts = 0
        self.n_shadowed = 0
        self.n_input_switches = 0
        self.n_stale = 0

    # -- read-only views of the state (copies) -------------------------------------------
    @property
    def theta_hat(self) -> np.ndarray:
        """Current θ̂ (6,) [kg·m²]."""
        return np.array(self._theta)

    @property
    def p(self) -> np.ndarray:
        """Current filter state p (3,)."""
        return np.array(self._p)

    @property
    def started(self) -> bool:
        """True once a sample has been accepted since the last reset."""
        return self._started

    @property
    def last_stamp_ns(self) -> int:
        """Stamp of the last accepted sample [ns] (0 before any)."""
        return self._stamp_ns

    @property
    def counters(self) -> tuple[int, int, int, int, int]:
        """The input counters as ControllerState carries them: (n_rejected_attitude,
        n_rejected_reference, n_rejected_stamp, n_stale, n_steps), counts since reset."""
        return (self.n_rejected_measurement, self.n_rejected_reference,
                self.n_rejected_stamp, self.n_stale, self.n_steps)

    def note_rejected_input(self, kind: str) -> None:
        """Count an input refused before it could reach ``step``.

        Parameters
        ----------
        kind : str
            ``"measurement"`` (e.g. bytes that do not decode to an attitude sample),
            ``"reference"`` (malformed or non-finite reference, refused by the buffer) or
            ``"stale"`` (a sample too old on arrival to act on, counted with n_stale).
        """
        if kind == "measurement":
            self.n_rejected_measurement += 1
        elif kind == "reference":
            self.n_rejected_reference += 1
        elif kind == "stale":
            self.n_stale += 1
        else:
            raise ValueError(f"kind: expected 'measurement', 'reference' or 'stale', got "
                             f"{kind!r}")

    def state_snapshot(self) -> tuple[Any, ...]:
        """Every piece of internal state, for equality checks (tests, diagnostics)."""
        return (
            self._started,
            self._stamp_ns,
            self._e,
            self._p,
            self._ef,
            self._g1,
            self._g2,
            self._I1,
            self._I2,
            self._c,
            self._theta,
            self._tau,
            self._saturated,
            self._q,
            self._shadowed,
            self.n_steps,
            self.n_shadowed,
            self.n_input_switches,
        )

    def _telemetry(
        self, stamp_ns: int, status: str, accepted: bool, dt_s: float
    ) -> ControllerTelemetry:
        # Filled without the dataclass __init__: a frozen dataclass sets each of its 19
        # fields through object.__setattr__ (2.7 µs of a ~20 µs step, measured), one dict
        # update costs 0.7 µs. The instance is the same (frozen, same fields, same repr);
        # test_controller.py checks the field set against dataclasses.fields.
        tel = _new_object(ControllerTelemetry)
        tel.__dict__.update(
            e=np.array(self._e),
            e_f=np.array(self._ef),
            p=np.array(self._p),
            tau_B=np.array(self._tau),
            theta_hat=np.array(self._theta),
            accepted=accepted,
            status=status,
            saturated=self._saturated,
            n_steps=self.n_steps,
            n_rejected_measurement=self.n_rejected_measurement,
            n_rejected_reference=self.n_rejected_reference,
            n_rejected_stamp=self.n_rejected_stamp,
            n_rejected_output=self.n_rejected_output,
            n_restarts=self.n_restarts,
            stamp_ns=stamp_ns,
            dt_s=dt_s,
            shadowed=self._shadowed,
            n_shadowed=self.n_shadowed,
            n_input_switches=self.n_input_switches,
            n_stale=self.n_stale,
        )
        return tel

    def _reject(self, stamp_ns: int, status: str) -> tuple[np.ndarray, ControllerTelemetry]:
        if status in (STATUS_BAD_MEAS, STATUS_OUT_OF_RANGE):
            self.n_rejected_measurement += 1
        elif status == STATUS_BAD_REF:
            self.n_rejected_reference += 1
        elif status == STATUS_STALE:
            self.n_rejected_stamp += 1
        elif status == STATUS_SOURCE_STALE:
            self.n_stale += 1
        else:
            self.n_rejected_output += 1
        return np.array(self._tau), self._telemetry(stamp_ns, status, False, 0.0)

    def _check_measurement(self, stamp_ns: int, q: list[float], stale: bool) -> str | None:
        """The rejection status of a measurement, or None when it may be stepped. Order (it
        decides which counter a doubly bad sample lands in): non-finite, |q| out of range,
        stamp not after the last accepted one, marked stale by its source."""
        if not _finite3(q):
            return STATUS_BAD_MEAS
        if q[0] * q[0] + q[1] * q[1] + q[2] * q[2] > self._max_norm2:
            return STATUS_OUT_OF_RANGE
        if self._started and stamp_ns <= self._stamp_ns:
            return STATUS_STALE
        if stale:
            return STATUS_SOURCE_STALE
        return None

    def screen(
        self, stamp_ns: int, sigma_BN: np.ndarray, stale: bool = False
    ) -> ControllerTelemetry | None:
        """The measurement checks of ``step``, before a reference is at hand.

        A node answers a bad sample at once instead of holding it until its reference
        arrives. A rejection is counted here (and leaves every state untouched); a sample
        that passes is counted by the ``step`` that follows.

        Parameters
        ----------
        stamp_ns : int
            Stamp of the sample [ns].
        sigma_BN : array_like, shape (3,)
            Measured MRP of the body frame B relative to N [-], either set.
        stale : bool
            True when the source marked the sample stale (held, not stepped).

        Returns
        -------
        ControllerTelemetry or None
            The rejection's telemetry (``accepted=False``), or None when the sample passes.
        """
        status = self._check_measurement(int(stamp_ns), _as3(sigma_BN, "sigma_BN"), stale)
        if status is None:
            return None
        return self._reject(int(stamp_ns), status)[1]

    def step(
        self, stamp_ns: int, sigma_BN: np.ndarray, ref: ReferenceSample, stale: bool = False
    ) -> tuple[np.ndarray, ControllerTelemetry]:
        """Process one sample: stamp [ns], measured σ_BN (3,), reference at that stamp.

        σ_BN may be either MRP set of the attitude (short or continuous, switched at any
        sample): the input stage uses the one nearer the last accepted q (see the module
        docstring); ``telemetry.shadowed`` says whether it replaced σ_BN by −σ_BN/|σ_BN|².

        Parameters
        ----------
        stamp_ns : int
            Stamp of the sample [ns]; must be after the last accepted one.
        sigma_BN : array_like, shape (3,)
            Measured MRP of B relative to N [-], either set.
        ref : ReferenceSample
            q_d [-], q̇_d [1/s], q̈_d [1/s²], q⃛_d [1/s³] at ``stamp_ns``.
        stale : bool
            True when the source marked the sample stale (held, not stepped).

        Returns
        -------
        tau_B : ndarray, shape (3,)
            Commanded torque [N·m], body frame (the last accepted one on a rejection).
        telemetry : ControllerTelemetry
            This step's e, e_f, p, θ̂, status and counters.

        Raises TypeError/ValueError only for programming errors (non-integer stamp, wrong
        array shapes).
        """
        if not isinstance(stamp_ns, int | np.integer):
            raise TypeError(f"stamp_ns: expected an integer number of ns, got {stamp_ns!r}")
        stamp_ns = int(stamp_ns)
        q = _as3(sigma_BN, "sigma_BN")
        r0 = _as3(ref.q_d, "ref.q_d")
        r1 = _as3(ref.q_d_dot, "ref.q_d_dot")
        r2 = _as3(ref.q_d_ddot, "ref.q_d_ddot")
        r3 = _as3(ref.q_d_dddot, "ref.q_d_dddot")

        # -- input checks: a rejection leaves every state untouched --------------------
        bad = self._check_measurement(stamp_ns, q, stale)
        if bad is not None:
            return self._reject(stamp_ns, bad)
        if not (_finite3(r0) and _finite3(r1) and _finite3(r2) and _finite3(r3)):
            return self._reject(stamp_ns, STATUS_BAD_REF)

        qd = (r0[0], r0[1], r0[2])
        qd1 = (r1[0], r1[1], r1[2])
        k = self._k
        dt_ns = stamp_ns - self._stamp_ns
        first = not self._started
        restart = (not first) and dt_ns > self._max_step_ns

        # -- input stage: σ_BN or its shadow set, whichever is nearer the last accepted q
        # (q_d on the first sample and after a gap restart); the plain statement of the
        # rule is mrp.nearer_mrp_set, this is its closed form (docs/algorithms.md)
        q0, q1, q2 = q
        ss = q0 * q0 + q1 * q1 + q2 * q2
        rq = qd if (first or restart) else self._q
        shadowed = 2.0 * (q0 * rq[0] + q1 * rq[1] + q2 * rq[2]) < ss - 1.0 and ss < _INF
        qv = (-q0 / ss, -q1 / ss, -q2 / ss) if shadowed else (q0, q1, q2)
        e = (qd[0] - qv[0], qd[1] - qv[1], qd[2] - qv[2])

        # -- filter (eqs. 18-19) ---------------------------------------------------------
        if first or restart:
            p = (k * e[0], k * e[1], k * e[2])
            h = 0.0
        else:
            h = dt_ns * 1e-9
            p = self._filter_update(dt_ns, h, e)
        ef = (p[0] - k * e[0], p[1] - k * e[1], p[2] - k * e[2])

        # -- regressor products (W_d, Ẇ_d from the reference only) ---------------------
        w, wd, wdd = ref_rates(qd, qd1, (r2[0], r2[1], r2[2]), (r3[0], r3[1], r3[2]))
        g1 = WT_mul(qd, w, wd, (e[0] + ef[0], e[1] + ef[1], e[2] + ef[2]))
        wte = WT_mul(qd, w, wd, e)
        g2 = WdotT_mul(qd, qd1, w, wd, wdd, e)

        I1, I2, c, theta = self._adapt(first, restart, h, g1, wte, g2)
        tau, saturated = self._torque(theta, qd, qv, w, wd, e, ef)
        if not (math.isfinite(sum(theta)) and _finite3(tau) and _finite3(p)):  # type: ignore[arg-type]
            return self._reject(stamp_ns, STATUS_BAD_OUT)

        # -- commit ----------------------------------------------------------------------
        self._started = True
        self._stamp_ns = stamp_ns
        self._e = e
        self._p = p
        self._ef = ef
        self._g1 = g1
        self._g2 = g2
        self._I1 = I1
        self._I2 = I2
        self._c = c
        self._theta = theta
        self._tau = tau
        self._saturated = saturated
        self._q = qv
        if shadowed:
            self.n_shadowed += 1
        if shadowed != self._shadowed:
            if not first:
                self.n_input_switches += 1
            self._shadowed = shadowed
        self.n_steps += 1
        if restart:
            self.n_restarts += 1
            status = STATUS_RESTARTED
        elif first:
            status = STATUS_INITIALIZED
        else:
            status = STATUS_OK
        return np.array(tau), self._telemetry(stamp_ns, status, True, h)

    def _filter_update(self, dt_ns: int, h_s: float, e: Vec3) -> Vec3:
        """p_n of the discretized filter (eq. 18-19) over h_s = dt_ns [s] from the last
        accepted p and e; the coefficients are cached for a repeated interval."""
        hc = self._h_cache
        if hc[0] == dt_ns:
            phi, bp, bc = hc[1], hc[2], hc[3]
        else:
            phi, bp, bc = self._coeffs(self._a, h_s)
            self._h_cache = (dt_ns, phi, bp, bc)
        b = self._b
        ep = self._e
        pp = self._p
        bp *= b
        bc *= b
        return (
            phi * pp[0] + bp * ep[0] + bc * e[0],
            phi * pp[1] + bp * ep[1] + bc * e[1],
            phi * pp[2] + bp * ep[2] + bc * e[2],
        )

    def _adapt(
        self, first: bool, restart: bool, h_s: float, g1: Vec6, wte: Vec6, g2: Vec6
    ) -> tuple[Vec6, Vec6, Vec6, Vec6]:
        """Eq. 30: the two integrals over h_s [s], the constant c and θ̂ [kg·m²].

        g1 = W_dᵀ(e + e_f), wte = W_dᵀe and g2 = Ẇ_dᵀe at this sample. Returns (I1, I2, c, θ̂).
        """
        gam = self._gamma
        if first:
            t0 = self.params.theta_hat0
            c = tuple(t0[i] - gam[i] * wte[i] for i in range(6))
            return _ZERO6, _ZERO6, c, t0  # type: ignore[return-value]
        if restart:
            # keep θ̂ continuous: re-anchor the constant, integrals restart at zero
            I1 = I2 = _ZERO6
            th = self._theta
            c = tuple(th[i] - gam[i] * wte[i] for i in range(6))
        else:
            c = self._c
            if self._trapezoid:
                I1 = _axpy6(self._I1, 0.5 * h_s, self._g1, g1)
                I2 = _axpy6(self._I2, 0.5 * h_s, self._g2, g2)
            else:
                I1 = _axpy6(self._I1, h_s, self._g1, _ZERO6)
                I2 = _axpy6(self._I2, h_s, self._g2, _ZERO6)
        return I1, I2, c, _theta6(gam, I1, wte, I2, c)  # type: ignore[return-value]

    def _torque(
        self, theta: Vec6, qd: Vec3, qv: Vec3, w: Vec3, wd: Vec3, e: Vec3, ef: Vec3
    ) -> tuple[Vec3, bool]:
        """Eq. 29, τ = Tᵀ(q)[W_d θ̂ − k e_f + e] with W_d θ̂ = Pᵀ(q_d)[Ĵω̇_d + ω_d×Ĵω_d],
        then the per-axis limit. Returns (τ_B [N·m], saturated)."""
        k = self._k
        jw = J_mul(theta, w)
        jwd = J_mul(theta, wd)
        wjw = cross(w, jw)
        wth = PT_mul(qd, (jwd[0] + wjw[0], jwd[1] + wjw[1], jwd[2] + wjw[2]))
        tau = TT_mul(
            qv,
            (
                wth[0] - k * ef[0] + e[0],
                wth[1] - k * ef[1] + e[1],
                wth[2] - k * ef[2] + e[2],
            ),
        )
        lim = self._limit
        if lim is not None:
            t0, t1, t2 = tau
            if not (-lim <= t0 <= lim and -lim <= t1 <= lim and -lim <= t2 <= lim):
                return (
                    min(lim, max(-lim, t0)),
                    min(lim, max(-lim, t1)),
                    min(lim, max(-lim, t2)),
                ), True
        return tau, False
