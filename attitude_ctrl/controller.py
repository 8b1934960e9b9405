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

The law (``paper_law.PaperLaw``, its equations in ``law_kernels.paper_update``) is flown by
the one host (``laws.HostedController``) like every law: the input stage above, the
rejections and the torque limit are the host's (``host_kernels``); this module holds the
paper's parameters (``ControllerParams``), the telemetry and the counters.

Rejected samples (non-finite measurement or reference, stamp not after the last accepted
one, non-finite result) leave every state untouched; the step then returns the last
accepted torque (zero before the first) with ``accepted=False`` and a status/counter in the
telemetry. A sample interval longer than ``max_step_s`` is accepted as a *filter restart*:
p is re-initialized to k e (e_f = 0) and θ̂ continues from its last value, because
interpolating e linearly across a long gap is not meaningful.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from attitude_common.checks import as_float, positive_float
from attitude_ctrl.host_kernels import COUNTERS, tally
from attitude_ctrl.law_kernels import foh_coefficients, zoh_coefficients

__all__ = [
    "STATUS_VALUES",
    "ControllerParams",
    "ControllerTelemetry",
    "InputCounters",
    "foh_coefficients",
    "paper_params",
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
    #: False: θ̂ stays θ̂(0) and eq. 30 is not computed (``known_inertia``,
    #: ``nominal_inertia``: the law with θ̂ held at an inertia)
    adaptation: bool = True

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
        if not isinstance(self.adaptation, bool | np.bool_):
            raise ValueError(f"adaptation: expected true or false, got {self.adaptation!r}")
        object.__setattr__(self, "adaptation", bool(self.adaptation))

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


_new_object = object.__new__


def as_vec3(v: Any, name: str = "vector") -> tuple[float, float, float]:
    """``v`` (3 numbers: a sequence or a (3,) array) as the kernels' 3-tuple of floats (fast
    for a float (3,) ndarray: the host calls it five times a step); ValueError naming
    ``name`` for another shape."""
    if type(v) is np.ndarray and v.shape == (3,):
        x, y, z = v.tolist()
        return (x, y, z)
    a = np.asarray(v, dtype=float)
    if a.shape != (3,):
        raise ValueError(f"{name}: expected 3 components, got shape {a.shape}")
    x, y, z = a.tolist()
    return (x, y, z)


def paper_params(p: ControllerParams) -> tuple[Any, ...]:
    """The kernel's parameter tuple (``law_kernels`` PaperParams, ``PAPER_PARAMS``) of ``p``.

    The torque limit and the input bound of ``p`` are the host's (``laws.HostParams``), not
    the law's.

    Parameters
    ----------
    p : ControllerParams
        Validated gains and options.

    Returns
    -------
    tuple
        (k, k + 1, k² + 1, Γ, θ̂(0) [kg·m²], FOH, trapezoid, max_step [ns], adaptation).
    """
    k = p.k
    return (k, k + 1.0, k * k + 1.0, tuple(p.gamma), tuple(p.theta_hat0),
            p.discretization == "foh", p.integration == "trapezoid",
            round(p.max_step_s * 1e9), p.adaptation)


class InputCounters:
    """The counters the host keeps (what ControllerState carries; ``attitude_ctrl.laws.
    HostedController``), filed by the one rule of every engine (``host_kernels.tally``)."""

    #: every counter the host keeps, by name (a checkpoint stores them in this order)
    COUNTER_NAMES: ClassVar[tuple[str, ...]] = (
        "n_steps", "n_rejected_measurement", "n_rejected_reference", "n_rejected_stamp",
        "n_rejected_output", "n_restarts", "n_shadowed", "n_input_switches", "n_stale")

    def reset_counters(self) -> None:
        """Every counter back to 0."""
        self.n_steps = 0
        self.n_rejected_measurement = 0
        self.n_rejected_reference = 0
        self.n_rejected_stamp = 0
        self.n_rejected_output = 0
        self.n_restarts = 0
        self.n_shadowed = 0
        self.n_input_switches = 0
        self.n_stale = 0

    @property
    def all_counters(self) -> tuple[int, ...]:
        """Every counter, in ``COUNTER_NAMES`` order (spelled out: the node's checkpoint
        takes it every sample, and a getattr loop costs 1.3 µs)."""
        return (self.n_steps, self.n_rejected_measurement, self.n_rejected_reference,
                self.n_rejected_stamp, self.n_rejected_output, self.n_restarts,
                self.n_shadowed, self.n_input_switches, self.n_stale)

    def set_counters(self, values: tuple[int, ...]) -> None:
        """The counters from ``all_counters``' tuple (a restored checkpoint)."""
        if len(values) != len(self.COUNTER_NAMES):
            raise ValueError(f"counters: expected {len(self.COUNTER_NAMES)} values, got "
                             f"{len(values)}")
        for name, value in zip(self.COUNTER_NAMES, values, strict=True):
            setattr(self, name, int(value))

    @property
    def counters(self) -> tuple[int, int, int, int, int]:
        """The input counters as ControllerState carries them: (n_rejected_attitude,
        n_rejected_reference, n_rejected_stamp, n_stale, n_steps), counts since reset."""
        return (self.n_rejected_measurement, self.n_rejected_reference,
                self.n_rejected_stamp, self.n_stale, self.n_steps)

    @property
    def n_rejected(self) -> int:
        """Samples rejected since reset (measurement, reference, stamp and output)."""
        return (self.n_rejected_measurement + self.n_rejected_reference
                + self.n_rejected_stamp + self.n_rejected_output)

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

    def telemetry(self, stamp_ns: int, status: str, accepted: bool, dt_s: float,  # noqa: PLR0913  the fields of one ControllerTelemetry, positional: on the step path
                  e: np.ndarray, e_f: np.ndarray, p: np.ndarray, tau_B: np.ndarray,
                  theta_hat: np.ndarray, saturated: bool, shadowed: bool
                  ) -> ControllerTelemetry:
        """A step's ControllerTelemetry: its state (e, e_f, p, τ_B, θ̂, saturated, shadowed)
        with this core's counters.

        Filled without the dataclass __init__: a frozen dataclass sets each of its 19
        fields through object.__setattr__ (2.7 µs of a ~20 µs step, measured), one dict
        update costs 0.7 µs. The instance is the same (frozen, same fields, same repr);
        test_controller.py checks the field set against dataclasses.fields."""
        tel = _new_object(ControllerTelemetry)
        tel.__dict__.update(
            e=e, e_f=e_f, p=p, tau_B=tau_B, theta_hat=theta_hat, accepted=accepted,
            status=status, saturated=saturated, n_steps=self.n_steps,
            n_rejected_measurement=self.n_rejected_measurement,
            n_rejected_reference=self.n_rejected_reference,
            n_rejected_stamp=self.n_rejected_stamp,
            n_rejected_output=self.n_rejected_output, n_restarts=self.n_restarts,
            stamp_ns=stamp_ns, dt_s=dt_s, shadowed=shadowed, n_shadowed=self.n_shadowed,
            n_input_switches=self.n_input_switches, n_stale=self.n_stale)
        return tel

    @property
    def counts(self) -> tuple[int, int, int, int, int, int]:
        """The counters in ``host_kernels.COUNTERS`` order (what ``tally`` keeps)."""
        return (self.n_rejected_measurement, self.n_rejected_reference, self.n_rejected_stamp,
                self.n_rejected_output, self.n_stale, self.n_restarts)

    def count_rejection(self, code: int) -> None:
        """File the rejection ``code`` (``law_kernels.CODE_*``) under its counter
        (``host_kernels.tally``, the rule of every engine)."""
        for name, value in zip(COUNTERS, tally(code, self.counts), strict=True):
            setattr(self, name, value)

    def count_accepted(self, shadowed: bool, was_shadowed: bool, was_started: bool,
                       restarted: bool) -> None:
        """Count an accepted sample: steps, shadow-set use and switches, restarts."""
        if shadowed:
            self.n_shadowed += 1
        if shadowed != was_shadowed and was_started:
            self.n_input_switches += 1
        self.n_steps += 1
        if restarted:
            self.n_restarts += 1
