"""Control laws the stack hosts: the public extension point (``docs/controllers.md``).

A *law* computes a torque from the attitude and the reference, and nothing else. The stack's
controller node hosts it (``controller: {law: ...}`` in a scenario): the node does the ROS
part (pairing each sample with its reference, the start gate, status, telemetry), and the
*host* (``HostedController``, this module) does the rules every controller of the stack
follows, written once in ``attitude_ctrl.host_kernels``: the input stage (refusals, either
MRP set: the law always sees the continuous one), the refusal of a non-finite torque and the
per-axis torque limit. The same host flies the law in the campaign's scalar engine, and, for
a ``KernelLaw``, the compiled campaign engine runs its very source compiled.

Two forms:

* ``ControlLaw``: a class with ``PARAMS`` (its parameters, with units and ranges),
  ``reset()`` and ``step(stamp_ns, sigma_BN, ref) -> tau_B``. Flies everywhere; campaigns
  fly it on the plain (scalar) engine.
* ``KernelLaw``: the law as kernels (numba-compatible functions of tuples:
  ``attitude_common.kernel``): ``init(prm) -> state``, ``update(state, prm, stamp_ns, q, q_d,
  q_d_dot, q_d_ddot, q_d_dddot) -> (state, tau_B)``, optionally ``estimate(state) -> θ̂`` for
  an adaptive law, and ``pack(params) -> prm``. ``reset``/``step`` run those functions as
  Python; a campaign compiles them into its one trial loop (``attitude_campaign.batch``).

Naming a law (``load_law``): a built-in name (``paper``, the paper's law, ``PaperLaw``;
``mrp_feedback``; ``filtered_pd``), the name of an entry point of the group
``attitude_stack.controllers`` of an installed package, ``package.module:Class``, or
``path/to/file.py:Class`` (relative paths from the scenario's or campaign's folder). The
paper's law is a ``KernelLaw`` like any other, flown by the same host; the controllers built
on these laws (``known_inertia``...) are ``attitude_ctrl.registry``'s.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.util
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from attitude_common.params import NodeConfigError, ParamSpec, check_values
from attitude_ctrl.controller import (
    STATUS_VALUES,
    ControllerTelemetry,
    InputCounters,
    as_vec3,
)
from attitude_ctrl.host_kernels import (
    H_SHADOWED,
    H_STAMP,
    H_STARTED,
    host_accept,
    host_input,
    host_output,
    host_state0,
)
from attitude_ctrl.law_kernels import CODE_OK, CODE_PASS, check_measurement, nearer_set
from attitude_ctrl.reference import ReferenceSample

__all__ = [
    "BUILTIN_LAWS",
    "ENTRY_POINT_GROUP",
    "PAPER",
    "ControlLaw",
    "HostParams",
    "HostedController",
    "KernelLaw",
    "LawError",
    "load_law",
    "resolve_law_spec",
]

PAPER = "paper"  #: the paper's law (``attitude_ctrl.paper_law.PaperLaw``)
#: the built-in laws: name -> module:Class (the controllers built on them: ``registry``)
BUILTIN_LAWS: dict[str, str] = {"paper": "attitude_ctrl.paper_law:PaperLaw",
                                "mrp_feedback": "attitude_ctrl.mrp_feedback:MrpFeedbackLaw",
                                "filtered_pd": "attitude_ctrl.filtered_pd:FilteredPD"}
ENTRY_POINT_GROUP = "attitude_stack.controllers"
NAN6 = (math.nan,) * 6
Vec3 = tuple[float, float, float]
_INTEGERS = (int, np.integer)  # a stamp's types (isinstance; built once, not per step)
#: what a law may need (``ControlLaw.NEEDS``)
NEEDS_KNOWN = ("rate",)


class LawError(ValueError):
    """A law cannot be found, loaded or configured; the message names it and says why."""


class ControlLaw:
    """Base class of a law the stack hosts (module docstring; ``docs/controllers.md``).

    Class attributes
    ----------------
    name : str
        Short name (reports, logs); default the class name.
    adaptive : bool
        True when the law estimates the inertia: ``theta_hat()`` is reported and the report
        draws the θ̂ figure. Otherwise θ̂ is NaN in ``/controller/state``.
    PARAMS : tuple of ParamSpec
        The law's parameters: name, default, description, unit, range or choices. A scenario
        sets them in its ``controller`` section beside ``law``; the node declares them as
        ROS parameters; a campaign sets them under the law's entry in ``controllers``.
    """

    name: ClassVar[str] = ""
    adaptive: ClassVar[bool] = False
    PARAMS: ClassVar[tuple[ParamSpec, ...]] = ()
    #: what the law takes beyond the attitude and the reference: ``"rate"`` (a measured body
    #: rate ω_BN_B [rad/s], handed to ``step``/``update`` as a last argument; the stack has
    #: no rate sensor, so only campaigns fly such a law)
    NEEDS: ClassVar[tuple[str, ...]] = ()
    #: True: the law is handed the MRP set nearer the last sample (continuous, whichever set
    #: the sensor sends); False: σ_BN as measured, for a law that takes either set itself
    #: (Basilisk's subMRP): such a law may bring the body to q_d the other way round, so the
    #: host's e is then taken on the set nearer q_d.
    CONTINUOUS_SET: ClassVar[bool] = True

    def __init__(self, params: Mapping[str, Any] | None = None) -> None:
        """Check ``params`` against ``PARAMS`` (defaults for the rest), run ``check`` and
        ``reset``. NodeConfigError (a ValueError) naming a bad parameter."""
        self.params: dict[str, Any] = check_values(self.PARAMS, dict(params or {}),
                                                   self.label())
        self.check(self.params)
        self._configure()
        self.reset()

    @classmethod
    def label(cls) -> str:
        """The law's name: ``name``, else the class name."""
        return cls.name or cls.__name__

    def check(self, params: Mapping[str, Any]) -> None:
        """Rules between parameters; raise ValueError naming the parameter. Default: none."""

    def _configure(self) -> None:
        """What the form derives from the checked parameters before the first ``reset``
        (a KernelLaw: its ``prm``); nothing for a plain law."""

    def reset(self) -> None:
        """Forget every state: the next sample starts the law afresh."""
        raise NotImplementedError(f"{self.label()}: reset() is not implemented")

    def step(self, stamp_ns: int, sigma_BN: Vec3, ref: ReferenceSample) -> Sequence[float]:
        """The torque for one accepted sample.

        Parameters
        ----------
        stamp_ns : int
            Stamp of the sample [ns]; later than every earlier one.
        sigma_BN : 3 floats
            Measured MRP of B relative to N [-], the set nearer the last sample (continuous).
        ref : ReferenceSample
            q_d [-], q̇_d [1/s], q̈_d [1/s²], q⃛_d [1/s³] at ``stamp_ns``.

        Returns
        -------
        3 floats
            τ_B [N·m] in the body frame (before the host's torque limit).
        """
        raise NotImplementedError(f"{self.label()}: step() is not implemented")

    def theta_hat(self) -> tuple[float, ...]:
        """The inertia estimate θ̂ (J11 J22 J33 J12 J13 J23) [kg·m²]; NaN for a law that
        does not adapt."""
        return NAN6

    def gap_ns(self) -> int:
        """The restart gap [ns]: a sample interval longer than this is a restart (the host
        starts its set choice again from q_d and counts it; the law restarts what it says it
        restarts). Default 0: no gap rule."""
        return 0

    def signals(self) -> tuple[Vec3, Vec3]:
        """(e_f, p): the law's synthesized velocity error and filter state, which
        ``/controller/state`` carries; zeros for a law without them."""
        return _ZERO3, _ZERO3

    def get_state(self) -> Any:
        """The law's whole state, for a checkpoint (``HostedController.checkpoint``): by
        default every attribute but its parameters, which the restarted node sets again. A
        law whose state holds something that cannot be pickled overrides this and
        ``set_state``."""
        return {k: v for k, v in vars(self).items() if k != "params"}

    def set_state(self, state: Any) -> None:
        """The state ``get_state`` gave, back (a restarted node's law, after ``reset``)."""
        vars(self).update(state)


_ZERO3 = (0.0, 0.0, 0.0)


class KernelLaw(ControlLaw):
    """A law written as kernels (module docstring): the form the compiled engine runs.

    Subclasses set ``init`` and ``update`` (and ``estimate`` when ``adaptive``) as
    ``staticmethod``s of numba-compatible functions; helpers they call must be kernels too
    (``@attitude_common.kernel.kernel``), or the compile fails and says which.
    """

    # staticmethods of kernels (typed Any: a callable class attribute would read as a method)
    init: ClassVar[Any]  #: init(prm) -> state
    #: update(state, prm, stamp_ns, q, r0, r1, r2, r3[, omega]) -> (state, tau_B); omega for
    #: a law that NEEDS "rate"
    update: ClassVar[Any]
    estimate: ClassVar[Any] = None  #: estimate(state) -> θ̂ (6) [kg·m²]; adaptive laws
    #: optional: signals_of(state) -> (e_f, p), ``signals``
    signals_of: ClassVar[Any] = None
    #: optional: gap_of(prm) -> int [ns], ``gap_ns``
    gap_of: ClassVar[Any] = None
    #: optional, for the compiled loop: engine_update(state, prm, stamp_ns, q, ref, omega)
    #: -> (state, tau_B), ``ref`` the 7 rows q_d, q̇_d, q̈_d, q⃛_d, ω_d, ω̇_d, ω̈_d (the desired
    #: rates of ``ref_rates``, computed once per grid); made from ``update`` when missing
    engine_update: ClassVar[Any] = None

    @classmethod
    def pack(cls, params: Mapping[str, Any]) -> tuple:
        """The kernels' parameter tuple ``prm`` of the checked ``params``; default: the values
        in ``PARAMS`` order (a list parameter as a tuple)."""
        return tuple(tuple(params[s.name]) if isinstance(params[s.name], list)
                     else params[s.name] for s in cls.PARAMS)

    def _configure(self) -> None:
        """``prm`` (``pack``), once: a subclass's own ``check`` leaves it alone."""
        self.prm = type(self).pack(self.params)

    def reset(self) -> None:
        """The state back to ``init(prm)``."""
        self.state: tuple = type(self).init(self.prm)

    def propose(self, stamp_ns: int, q: Vec3, ref: tuple[Vec3, Vec3, Vec3, Vec3]
                ) -> tuple[tuple, Vec3]:
        """``update`` on the current state, without keeping the new state (the host keeps
        it when the torque is accepted)."""
        st, tau = type(self).update(self.state, self.prm, stamp_ns, q, *ref)
        return st, tau

    def step(self, stamp_ns: int, sigma_BN: Vec3, ref: ReferenceSample) -> Sequence[float]:
        """``update`` on the current state, the new state kept."""
        self.state, tau = self.propose(stamp_ns, sigma_BN, _ref4(ref))
        return tau

    def theta_hat(self) -> tuple[float, ...]:
        """``estimate(state)`` for an adaptive law, else NaN."""
        est = type(self).estimate
        return NAN6 if est is None else tuple(est(self.state))

    def gap_ns(self) -> int:
        """``gap_of(prm)``, else no gap rule (0)."""
        gap = type(self).gap_of
        return 0 if gap is None else int(gap(self.prm))

    def signals(self) -> tuple[Vec3, Vec3]:
        """``signals_of(state)``, else zeros."""
        sig = type(self).signals_of
        return (_ZERO3, _ZERO3) if sig is None else sig(self.state)

    def get_state(self) -> Any:
        """The kernels' state tuple: the whole state of a KernelLaw."""
        return self.state

    def set_state(self, state: Any) -> None:
        self.state = _as_tuples(state)


def _as_tuples(value: Any) -> Any:
    """``value`` with every list made a tuple (a state read back keeps the kernels' types)."""
    if isinstance(value, list | tuple):
        return tuple(_as_tuples(v) for v in value)
    return value


def _ref4(ref: ReferenceSample) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    return (as_vec3(ref.q_d, "ref.q_d"), as_vec3(ref.q_d_dot, "ref.q_d_dot"),
            as_vec3(ref.q_d_ddot, "ref.q_d_ddot"), as_vec3(ref.q_d_dddot, "ref.q_d_dddot"))


# -- finding a law --------------------------------------------------------------------------


def resolve_law_spec(spec: str, base_dir: str | Path | None = None) -> str:
    """``spec`` as it is recorded (config.yaml, a campaign's resolved file): a file path made
    absolute from ``base_dir`` (default: the working directory); any other name unchanged.
    LawError for a file that does not exist."""
    if not isinstance(spec, str) or not spec.strip():
        raise LawError(f"law: expected a law name or module:Class, got {spec!r}")
    where, _, attr = spec.rpartition(":")
    if where and (where.endswith(".py") or "/" in where):
        path = Path(where)
        if not path.is_absolute():
            path = Path(base_dir or ".") / path
        path = path.resolve()
        if not path.is_file():
            raise LawError(f"law: {spec!r}: no file {path}")
        return f"{path}:{attr}"
    return spec


def load_law(spec: str, base_dir: str | Path | None = None) -> type[ControlLaw]:
    """The law class ``spec`` names (module docstring).

    Parameters
    ----------
    spec : str
        ``filtered_pd``, an entry-point name, ``module:Class`` or ``file.py:Class``.
    base_dir : path, optional
        Where a relative file path starts.

    Returns
    -------
    type
        A ControlLaw subclass.

    Raises
    ------
    LawError
        Unknown name, import failure (with the error), not a ControlLaw, or a KernelLaw
        without ``init``/``update`` (or an adaptive one without ``estimate``).
    """
    return _load_resolved(resolve_law_spec(spec, base_dir))


@functools.lru_cache(maxsize=64)
def _load_resolved(spec: str) -> type[ControlLaw]:
    """``load_law`` of a resolved spec, once per process: a campaign asks for its law on
    every trial, and scanning the installed packages' entry points costs ~5 ms a time (the
    module is imported once anyway)."""
    # an entry point has a plain name; module:Class and file.py:Class are not looked up
    target = BUILTIN_LAWS.get(spec) or (None if ":" in spec else _entry_point(spec)) or spec
    where, sep, attr = target.rpartition(":")
    if not sep or not where or not attr:
        known = ", ".join([*BUILTIN_LAWS, *_entry_point_names()])
        raise LawError(f"law: {spec!r} is neither a known law ({known}) nor module:Class "
                       f"or path/file.py:Class")
    try:
        module = _import_file(Path(where)) if where.endswith(".py") else \
            importlib.import_module(where)
    except Exception as exc:
        raise LawError(f"law: {spec!r}: cannot import {where} ({type(exc).__name__}: "
                       f"{exc})") from None
    cls = getattr(module, attr, None)
    if not (isinstance(cls, type) and issubclass(cls, ControlLaw)):
        raise LawError(f"law: {spec!r}: {attr} in {where} is not a ControlLaw subclass "
                       f"(attitude_ctrl.laws.ControlLaw; docs/controllers.md)")
    _check_form(cls, spec)
    return cls


def _check_form(cls: type[ControlLaw], spec: str) -> None:
    if issubclass(cls, KernelLaw):
        missing = [n for n in ("init", "update") if not callable(getattr(cls, n, None))]
        if cls.adaptive and not callable(cls.estimate):
            missing.append("estimate")
        if missing:
            raise LawError(f"law: {spec!r}: a KernelLaw must define {', '.join(missing)} "
                           f"(staticmethods of kernels)")
    elif cls.reset is ControlLaw.reset or cls.step is ControlLaw.step:
        raise LawError(f"law: {spec!r}: a ControlLaw must define reset() and step()")
    names = [s.name for s in cls.PARAMS]
    if len(set(names)) != len(names):
        raise LawError(f"law: {spec!r}: PARAMS names a parameter twice")
    unknown = [n for n in cls.NEEDS if n not in NEEDS_KNOWN]
    if unknown:
        raise LawError(f"law: {spec!r}: NEEDS {unknown[0]!r}, which no host provides (known: "
                       f"{', '.join(NEEDS_KNOWN)})")


def _entry_point(name: str) -> str | None:
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            return str(ep.value)
    return None


def _entry_point_names() -> list[str]:
    return sorted(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP))


def _import_file(path: Path) -> Any:
    """The module of a law file, imported once per path (its own module name)."""
    path = path.resolve()
    name = f"attitude_law_{path.stem}_{hashlib.sha1(str(path).encode()).hexdigest()[:8]}"
    if name in sys.modules:
        return sys.modules[name]
    loader_spec = importlib.util.spec_from_file_location(name, path)
    if loader_spec is None or loader_spec.loader is None:
        raise ImportError(f"no loader for {path}")
    module = importlib.util.module_from_spec(loader_spec)
    sys.modules[name] = module
    try:
        loader_spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


def make_law(cls: type[ControlLaw], params: Mapping[str, Any] | None) -> ControlLaw:
    """An instance of ``cls`` with ``params``; LawError naming the law and the parameter
    (a parameter error, or an exception of the law's own constructor)."""
    try:
        return cls(params)
    except (NodeConfigError, ValueError, TypeError) as exc:
        raise LawError(f"{exc}") from None
    except Exception as exc:
        raise LawError(f"{cls.label()}: cannot be built ({type(exc).__name__}: {exc})") \
            from None


# -- the host ------------------------------------------------------------------------------


@dataclass(frozen=True)
class HostParams:
    """The host's settings (controller node parameters of every law)."""

    max_attitude_norm: float = 100.0  #: samples with |q| above this are refused [-]
    torque_limit_N_m: float | None = None  #: per-axis limit [N·m]; None: none

    @property
    def max_norm2(self) -> float:
        """max_attitude_norm² [-]."""
        return self.max_attitude_norm * self.max_attitude_norm

    @property
    def limit(self) -> float:
        """The per-axis limit [N·m] (inf: none)."""
        return math.inf if self.torque_limit_N_m is None else float(self.torque_limit_N_m)


class HostedController(InputCounters):
    """The one host: a law with the rules of every controller of the stack around it (the
    controller node, the scalar loop and ``resim`` run every law through it; the compiled
    campaign loop runs the same host kernels).

    ``screen``/``step`` refuse what the input stage refuses (state untouched, counted, the
    last torque held); an accepted sample steps the law with the continuous MRP set; a
    non-finite torque is refused (a KernelLaw's new state is dropped; a plain law keeps
    what its own step did); the torque is clipped per axis; a sample after a gap longer
    than the law's ``gap_ns`` restarts the set choice from q_d and is counted.
    """

    def __init__(self, law: ControlLaw, params: HostParams | None = None) -> None:
        self.law = law
        self.params = params if params is not None else HostParams()
        self._max2 = self.params.max_norm2
        self._lim = self.params.limit
        cls = type(law)
        self._update = law.update if isinstance(law, KernelLaw) else None
        self._rate = "rate" in cls.NEEDS
        self._as_measured = not cls.CONTINUOUS_SET
        self._gap = law.gap_ns()
        # the telemetry's law functions, looked up once (the node's step path)
        self._estimate = law.estimate if isinstance(law, KernelLaw) else None
        self._signals = law.signals_of if isinstance(law, KernelLaw) else None
        self.reset()

    def reset(self) -> None:
        """The law and the host back to their never-started state."""
        self.law.reset()
        self._hst: tuple = host_state0()
        self._tau: Vec3 = (0.0, 0.0, 0.0)
        self._e: Vec3 = (0.0, 0.0, 0.0)
        self._saturated = False
        self.reset_counters()

    @property
    def needs_rate(self) -> bool:
        """True when the law takes a measured body rate (``step``'s ``omega_BN_B``)."""
        return self._rate

    @property
    def theta_hat(self) -> np.ndarray:
        """The law's θ̂ (6,) [kg·m²] (NaN for a law that does not adapt)."""
        return np.array(self.law.theta_hat(), dtype=float)

    @property
    def p(self) -> np.ndarray:
        """The law's filter state p (3,) (zeros for a law without one)."""
        return np.array(self.law.signals()[1])

    @property
    def started(self) -> bool:
        """True once a sample has been accepted since the last reset."""
        return bool(self._hst[H_STARTED])

    @property
    def last_stamp_ns(self) -> int:
        """Stamp of the last accepted sample [ns] (0 before any)."""
        return int(self._hst[H_STAMP])

    def checkpoint(self) -> tuple[Any, ...]:
        """The host's and the law's whole state after the last sample, for a restarted node
        to go on from (``restore``): the host state (set choice, stamp), the law's state
        (``ControlLaw.get_state``), the last torque, e and saturation, and every counter.
        Stored with pickle (``attitude_common.checkpoint``)."""
        return (self._hst, self.law.get_state(), self._tau, self._e, self._saturated,
                self.all_counters)

    def restore(self, ckpt: tuple[Any, ...]) -> None:
        """Go on from ``checkpoint``'s tuple: the next ``step`` computes exactly what the
        checkpointed controller's next step would have. ValueError when the tuple is not a
        checkpoint of this host (another law's, or damaged)."""
        try:
            hst, law_state, tau, e, saturated, counters = ckpt
            hst = _as_tuples(hst)
            if len(hst) != len(host_state0()):
                raise ValueError(f"host state of {len(hst)} values, expected "
                                 f"{len(host_state0())}")
            tau3, e3 = as_vec3(tau, "tau_B"), as_vec3(e, "e")
        except (TypeError, ValueError) as exc:
            raise ValueError(f"not a checkpoint of this controller ({exc})") from None
        self.reset()
        self.law.set_state(law_state)
        self._hst = hst
        self._tau, self._e, self._saturated = tau3, e3, bool(saturated)
        self.set_counters(tuple(counters))

    def last_accepted(self) -> ControllerTelemetry | None:
        """The telemetry of the last accepted sample as a held answer shows it (e, e_f, τ_B,
        saturation; status ok), None before any: what a restored node holds."""
        if not self.started:
            return None
        return self._telemetry(self.last_stamp_ns, CODE_OK, True, 0.0)

    def state_snapshot(self) -> tuple[Any, ...]:
        """Every piece of internal state, for equality checks (tests, diagnostics)."""
        law_state = self.law.state if isinstance(self.law, KernelLaw) else None
        return (self._hst, law_state, self._tau, self._e, self._saturated,
                self.n_steps, self.n_shadowed, self.n_input_switches, self.n_restarts)

    def _telemetry(self, stamp_ns: int, code: int, accepted: bool, dt_s: float
                   ) -> ControllerTelemetry:
        law = self.law
        if self._signals is not None:
            ef, p = self._signals(law.state)  # type: ignore[attr-defined]  # a KernelLaw
        else:
            ef, p = law.signals()
        theta = (self._estimate(law.state) if self._estimate is not None  # type: ignore[attr-defined]  # a KernelLaw
                 else law.theta_hat())
        # one fresh buffer, five views of it: one array a step instead of five (the node's
        # step path: ~0.8 µs of a ~15 µs step, measured)
        buf = np.array((*self._e, *ef, *p, *self._tau, *theta), dtype=float)
        if buf.size != 18:
            raise ValueError(f"{law.label()}: theta_hat() must give 6 values and signals() two "
                             f"3-vectors (telemetry of {buf.size - 6} values besides e, τ)")
        return self.telemetry(stamp_ns, STATUS_VALUES[code], accepted, dt_s, buf[0:3],
                              buf[3:6], buf[6:9], buf[9:12], buf[12:18], self._saturated,
                              bool(self._hst[H_SHADOWED]))

    def _reject(self, stamp_ns: int, code: int) -> tuple[np.ndarray, ControllerTelemetry]:
        self.count_rejection(code)
        return np.array(self._tau), self._telemetry(stamp_ns, code, False, 0.0)

    def screen(self, stamp_ns: int, sigma_BN: Any, stale: bool = False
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
        q = as_vec3(sigma_BN, "sigma_BN")
        # host_input's measurement half: its reference half waits for the reference
        hst = self._hst
        code = check_measurement(hst[H_STARTED], hst[H_STAMP], self._max2, int(stamp_ns), q,
                                 stale)
        if code == CODE_PASS:
            return None
        return self._reject(int(stamp_ns), code)[1]

    def step(self, stamp_ns: int, sigma_BN: Any, ref: ReferenceSample, stale: bool = False,
             omega_BN_B: Any = None) -> tuple[np.ndarray, ControllerTelemetry]:
        """One sample: the input stage, the law, the output stage (class docstring).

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
        omega_BN_B : 3 floats, optional
            The measured body rate [rad/s], for a law that needs it (``needs_rate``).

        Returns
        -------
        tau_B : ndarray (3,)
            The torque to command [N·m] (the last accepted one on a refusal).
        telemetry : ControllerTelemetry
            e = q_d − q (the set used), the law's e_f and p, τ_B, θ̂, status and counters.

        Raises TypeError/ValueError only for programming errors (non-integer stamp, wrong
        array shapes, a law that needs a rate stepped without one).
        """
        if not isinstance(stamp_ns, _INTEGERS):
            raise TypeError(f"stamp_ns: expected an integer number of ns, got {stamp_ns!r}")
        stamp_ns = int(stamp_ns)
        r = _ref4(ref)
        hst = self._hst
        q = as_vec3(sigma_BN, "sigma_BN")
        code, qv, shadowed, restart = host_input(hst, self._max2, self._gap, stamp_ns, q, *r,
                                                 stale)
        if code != CODE_PASS:
            return self._reject(stamp_ns, code)
        law = self.law
        ql = q if self._as_measured else qv
        raw: Any
        if self._update is not None:
            if self._rate:
                st, raw = self._update(law.state, law.prm, stamp_ns, ql,  # type: ignore[attr-defined]  # a KernelLaw
                                       *r, as_vec3(omega_BN_B, "omega_BN_B"))
            else:
                st, raw = self._update(law.state, law.prm, stamp_ns, ql, *r)  # type: ignore[attr-defined]  # a KernelLaw
        elif self._rate:
            st, raw = None, law.step(stamp_ns, ql, ref, as_vec3(omega_BN_B, "omega_BN_B"))  # type: ignore[call-arg]  # a law that NEEDS rate takes it
        else:
            st, raw = None, law.step(stamp_ns, ql, ref)
        if self._update is None or type(raw) is not tuple or len(raw) != 3:
            raw = as_vec3(raw, "tau_B")  # a kernel's torque is a 3-tuple of floats already
        code, tau, saturated = host_output(raw, self._lim)
        if code != CODE_PASS:
            return self._reject(stamp_ns, code)
        if self._update is not None:
            law.state = st  # type: ignore[attr-defined]  # a KernelLaw: its proposed state
        self._hst, code = host_accept(hst, stamp_ns, qv, shadowed, restart)
        self.count_accepted(shadowed, hst[H_SHADOWED], hst[H_STARTED], restart)
        self._tau = tau
        qe = nearer_set(q, r[0])[0] if self._as_measured else qv  # the e of its set choice
        self._e = (r[0][0] - qe[0], r[0][1] - qe[1], r[0][2] - qe[2])
        self._saturated = saturated
        dt_s = (stamp_ns - hst[H_STAMP]) * 1e-9 if hst[H_STARTED] and not restart else 0.0
        return np.array(tau), self._telemetry(stamp_ns, code, True, dt_s)
