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
  Python; a campaign compiles them (``attitude_campaign.engine_hosted``).

Naming a law (``load_law``): ``paper`` (the paper's law, ``AdaptiveController``, which keeps
its own input stage inside its kernel), a built-in name (``filtered_pd``), the name of an
entry point of the group ``attitude_stack.controllers`` of an installed package,
``package.module:Class``, or ``path/to/file.py:Class`` (relative paths from the scenario's or
campaign's folder).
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
from attitude_ctrl.host_kernels import host_accept, host_input, host_output, host_state0
from attitude_ctrl.law_kernels import CODE_PASS, check_measurement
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

PAPER = "paper"  #: the paper's law: AdaptiveController, not a hosted law
#: built-in hosted laws: name -> module:Class
BUILTIN_LAWS: dict[str, str] = {"filtered_pd": "attitude_ctrl.filtered_pd:FilteredPD"}
ENTRY_POINT_GROUP = "attitude_stack.controllers"
NAN6 = (math.nan,) * 6
Vec3 = tuple[float, float, float]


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


class KernelLaw(ControlLaw):
    """A law written as kernels (module docstring): the form the compiled engine runs.

    Subclasses set ``init`` and ``update`` (and ``estimate`` when ``adaptive``) as
    ``staticmethod``s of numba-compatible functions; helpers they call must be kernels too
    (``@attitude_common.kernel.kernel``), or the compile fails and says which.
    """

    # staticmethods of kernels (typed Any: a callable class attribute would read as a method)
    init: ClassVar[Any]  #: init(prm) -> state
    update: ClassVar[Any]  #: update(state, prm, stamp_ns, q, r0, r1, r2, r3) -> (state, tau_B)
    estimate: ClassVar[Any] = None  #: estimate(state) -> θ̂ (6) [kg·m²]; adaptive laws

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
    """The law class ``spec`` names (module docstring; not ``paper``, which is not hosted).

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
    if spec == PAPER:
        raise LawError("law: 'paper' is the stack's own law (AdaptiveController), not a "
                       "hosted one")
    # an entry point has a plain name; module:Class and file.py:Class are not looked up
    target = BUILTIN_LAWS.get(spec) or (None if ":" in spec else _entry_point(spec)) or spec
    where, sep, attr = target.rpartition(":")
    if not sep or not where or not attr:
        known = ", ".join([PAPER, *BUILTIN_LAWS, *_entry_point_names()])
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
    """A law with the host's rules around it; the interface of ``AdaptiveController`` (the
    controller node, the scalar loop and the campaign's scalar engine use either).

    ``screen``/``step`` refuse what the input stage refuses (state untouched, counted, the
    last torque held); an accepted sample steps the law with the continuous MRP set; a
    non-finite torque is refused (a KernelLaw's new state is dropped; a plain law keeps
    what its own step did); the torque is clipped per axis.
    """

    def __init__(self, law: ControlLaw, params: HostParams | None = None) -> None:
        self.law = law
        self.params = params if params is not None else HostParams()
        self._max2 = self.params.max_norm2
        self._lim = self.params.limit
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
    def theta_hat(self) -> np.ndarray:
        """The law's θ̂ (6,) [kg·m²] (NaN for a law that does not adapt)."""
        return np.array(self.law.theta_hat(), dtype=float)

    @property
    def p(self) -> np.ndarray:
        """No filter state of the host's own: zeros (ControllerState's p)."""
        return np.zeros(3)

    @property
    def started(self) -> bool:
        """True once a sample has been accepted since the last reset."""
        return bool(self._hst[0])

    def _telemetry(self, stamp_ns: int, code: int, accepted: bool, dt_s: float
                   ) -> ControllerTelemetry:
        z = np.zeros(3)
        return self.telemetry(stamp_ns, STATUS_VALUES[code], accepted, dt_s, np.array(self._e),
                              z, z.copy(), np.array(self._tau), self.theta_hat,
                              self._saturated, bool(self._hst[3]))

    def _reject(self, stamp_ns: int, code: int) -> tuple[np.ndarray, ControllerTelemetry]:
        self.count_rejection(code)
        return np.array(self._tau), self._telemetry(stamp_ns, code, False, 0.0)

    def screen(self, stamp_ns: int, sigma_BN: Any, stale: bool = False
               ) -> ControllerTelemetry | None:
        """The measurement checks before a reference is at hand (``AdaptiveController.
        screen``): the rejection's telemetry, or None when the sample passes."""
        q = as_vec3(sigma_BN, "sigma_BN")
        # host_input's measurement half: its reference half waits for the reference
        code = check_measurement(self._hst[0], self._hst[1], self._max2, int(stamp_ns), q,
                                 stale)
        if code == CODE_PASS:
            return None
        return self._reject(int(stamp_ns), code)[1]

    def step(self, stamp_ns: int, sigma_BN: Any, ref: ReferenceSample, stale: bool = False
             ) -> tuple[np.ndarray, ControllerTelemetry]:
        """One sample: the input stage, the law, the output stage (class docstring).

        Returns
        -------
        tau_B : ndarray (3,)
            The torque to command [N·m] (the last accepted one on a refusal).
        telemetry : ControllerTelemetry
            e = q_d − q (the set used), τ_B, θ̂, status and counters; e_f and p are zeros.
        """
        if not isinstance(stamp_ns, int | np.integer):
            raise TypeError(f"stamp_ns: expected an integer number of ns, got {stamp_ns!r}")
        stamp_ns = int(stamp_ns)
        r = _ref4(ref)
        hst = self._hst
        code, qv, shadowed = host_input(hst, self._max2, stamp_ns,
                                        as_vec3(sigma_BN, "sigma_BN"), *r, stale)
        if code != CODE_PASS:
            return self._reject(stamp_ns, code)
        law = self.law
        raw: Any
        if isinstance(law, KernelLaw):
            st, raw = law.propose(stamp_ns, qv, r)
        else:
            st, raw = None, law.step(stamp_ns, qv, ref)
        code, tau, saturated = host_output(as_vec3(raw, "tau_B"), self._lim)
        if code != CODE_PASS:
            return self._reject(stamp_ns, code)
        if isinstance(law, KernelLaw):
            law.state = st  # type: ignore[assignment]  # set: KernelLaw proposed it
        self._hst, code = host_accept(hst, stamp_ns, qv, shadowed)
        self.count_accepted(shadowed, hst[3], hst[0], False)
        self._tau = tau
        self._e = (r[0][0] - qv[0], r[0][1] - qv[1], r[0][2] - qv[2])
        self._saturated = saturated
        dt_s = (stamp_ns - hst[1]) * 1e-9 if hst[0] else 0.0
        return np.array(tau), self._telemetry(stamp_ns, code, True, dt_s)
