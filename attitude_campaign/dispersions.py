"""Dispersions of a Monte Carlo campaign: one distribution per scenario key (pure numpy).

A campaign file maps the dotted scenario key a dispersion sets to its distribution; each
trial draws every dispersion, in the order the file lists them, from its own generator
``trial_rng(seed, index)`` = ``Generator(PCG64(SeedSequence(seed, spawn_key=(index,))))``,
so trial i is the same whatever the number of trials (and whichever worker runs it).
Changing the list (adding, removing, reordering dispersions) changes the draws.

Keys: a run-level key (``rate_hz``, ``transport_delay_samples``, ``duration_s``) or
``section.parameter`` (``plant.J_B``, ``plant.sigma0``, ``plant.omega0``,
``plant.noise_std``, ``controller.k_s``, ``reference.params.eigenangle_rad``...); the key
is checked against the scenario when a trial is made (``trial.make_trial``).

YAML syntax of each distribution (numbers may be written ``1e-4``: YAML 1.1 strings that
spell a number are read as that number, ``attitude_common.numeric``)::

    rate_hz: {choice: [50, 100, 200]}                  # one of the values, equally likely
    transport_delay_samples: {choice: {values: [0, 1, 2], weights: [0.5, 0.3, 0.2]}}
    plant.noise_std: {uniform: [0.0, 1e-4]}            # uniform on [lo, hi]
    controller.k_s: {normal: {mean: 49, std: 5}}       # Gaussian
    controller.k_s: {normal: {mean: 49, std: 5, truncate: [30, 70]}}   # conditioned on [lo, hi]
    plant.omega0: {uniform: [-0.05, 0.05], size: 3}    # a vector of 3 iid draws of one law
    plant.omega0: [{uniform: [-0.1, 0.1]}, {normal: {mean: 0, std: 0.01}}, 0.0]
                                                       # per component (a number: fixed)
    plant.sigma0: {so3_uniform: {}}                    # attitude uniform over SO(3), as the
                                                       # short-set MRP (|σ| <= 1)
    plant.J_B:                                         # a physical inertia tensor [kg m^2]
      inertia:
        principal: [[18, 22], [15, 19], [13, 17]]      # [lo, hi] (or a number) per moment
        rotation: uniform                              # uniform | none (principal axes = body)

Law details: ``normal`` with ``truncate`` is sampled by rejection (the bounds must hold at
least 1e-6 of the mass, else DispersionError). ``so3_uniform`` draws a uniform unit
quaternion (Shoemake 1992: u1, u2, u3 ~ U[0, 1)), takes the hemisphere w >= 0 and maps it
to the MRP v / (1 + w). ``inertia`` draws the principal moments uniformly in the box and
keeps only draws satisfying the triangle inequality (each moment <= the sum of the other
two: a real mass distribution), then J = R diag(m) Rᵀ with R uniform over SO(3)
(``rotation: uniform``) or R = I; the result is exactly symmetric and positive definite,
9 numbers row-major. Bounds that admit (almost) no physical tensor raise DispersionError at
parse time, before any trial.

Every error is a ``DispersionError`` (a ValueError) whose message starts with the key.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from attitude_common.numeric import number_from_text

__all__ = [
    "Choice",
    "Dispersion",
    "DispersionError",
    "Fixed",
    "InertiaDispersion",
    "Normal",
    "So3Uniform",
    "Uniform",
    "Vector",
    "parse_dispersion",
    "parse_dispersions",
    "so3_uniform_quaternion",
    "trial_rng",
]

#: the smallest share of draws an inertia box or a truncation must accept
MIN_ACCEPTANCE = 1e-6
_INERTIA_PROBE_DRAWS = 200_000  # fixed-seed draws that estimate an inertia box's acceptance
_MAX_TRIES = 10_000_000  # rejection samplers give up after this many draws (never in practice)


class DispersionError(ValueError):
    """A dispersion is malformed or impossible; the message names the scenario key."""


def trial_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of trial ``index`` of the campaign with ``seed`` (both ints >= 0).

    ``Generator(PCG64(SeedSequence(seed, spawn_key=(index,))))``: independent streams per
    trial, the same for a trial whatever the number of trials.
    """
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed),
                                                                      spawn_key=(int(index),))))


@runtime_checkable
class Dispersion(Protocol):
    """A distribution that sets one scenario key."""

    @property
    def key(self) -> str:
        """The scenario key it sets."""
        ...

    def sample(self, rng: np.random.Generator) -> float | int | np.ndarray:
        """One draw (a number, or a float array for a vector key)."""
        ...

    def to_jsonable(self) -> Any:
        """The distribution in the campaign-file syntax (JSON/YAML-able)."""
        ...


def _number(key: str, value: Any, what: str) -> float:
    x = number_from_text(value)
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        raise DispersionError(f"{key}: {what} must be a finite number, got {value!r}")
    return float(x)


def _bounds(key: str, value: Any, what: str) -> tuple[float, float]:
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise DispersionError(f"{key}: {what} must be [lo, hi], got {value!r}")
    lo, hi = _number(key, value[0], f"{what} lo"), _number(key, value[1], f"{what} hi")
    if lo > hi:
        raise DispersionError(f"{key}: {what} has lo {lo:g} > hi {hi:g}")
    return lo, hi


@dataclass(frozen=True)
class Fixed:
    """A constant (a fixed component of a per-component vector)."""

    key: str
    value: float

    def sample(self, rng: np.random.Generator) -> float:
        return self.value

    def to_jsonable(self) -> Any:
        return self.value


@dataclass(frozen=True)
class Uniform:
    """Uniform on [lo, hi] (``{uniform: [lo, hi]}``)."""

    key: str
    lo: float
    hi: float

    def sample(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.lo, self.hi))

    def to_jsonable(self) -> Any:
        return {"uniform": [self.lo, self.hi]}


def _normal_cdf(x: float) -> float:
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


@dataclass(frozen=True)
class Normal:
    """Gaussian N(mean, std²), optionally conditioned on [lo, hi] (rejection sampling)."""

    key: str
    mean: float
    std: float
    truncate: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if not self.std >= 0.0:
            raise DispersionError(f"{self.key}: normal std must be >= 0, got {self.std:g}")
        if self.truncate is not None:
            lo, hi = self.truncate
            if self.std == 0.0:
                if not lo <= self.mean <= hi:
                    raise DispersionError(f"{self.key}: normal mean {self.mean:g} with std 0 "
                                          f"is outside truncate [{lo:g}, {hi:g}]")
                return
            mass = (_normal_cdf((hi - self.mean) / self.std)
                    - _normal_cdf((lo - self.mean) / self.std))
            if not mass >= MIN_ACCEPTANCE:
                raise DispersionError(
                    f"{self.key}: truncate [{lo:g}, {hi:g}] holds {mass:.3g} of the normal's "
                    f"mass (mean {self.mean:g}, std {self.std:g}); below {MIN_ACCEPTANCE:g}")

    def sample(self, rng: np.random.Generator) -> float:
        if self.truncate is None:
            return float(rng.normal(self.mean, self.std))
        lo, hi = self.truncate
        for _ in range(_MAX_TRIES):
            x = float(rng.normal(self.mean, self.std))
            if lo <= x <= hi:
                return x
        raise DispersionError(  # pragma: no cover - excluded by the mass check
            f"{self.key}: truncated normal drew nothing in range")

    def to_jsonable(self) -> Any:
        spec: dict[str, Any] = {"mean": self.mean, "std": self.std}
        if self.truncate is not None:
            spec["truncate"] = list(self.truncate)
        return {"normal": spec}


@dataclass(frozen=True)
class Choice:
    """One of ``values`` (numbers or strings), with optional ``weights`` (normalized)."""

    key: str
    values: tuple[Any, ...]
    weights: tuple[float, ...] | None = None

    def sample(self, rng: np.random.Generator) -> Any:
        if self.weights is None:
            i = int(rng.integers(len(self.values)))
        else:
            i = int(rng.choice(len(self.values), p=np.asarray(self.weights)))
        return self.values[i]

    def to_jsonable(self) -> Any:
        if self.weights is None:
            return {"choice": list(self.values)}
        return {"choice": {"values": list(self.values), "weights": list(self.weights)}}


def so3_uniform_quaternion(rng: np.random.Generator) -> np.ndarray:
    """A unit quaternion uniform over SO(3), scalar-last [x, y, z, w] with w >= 0.

    Shoemake, "Uniform random rotations", Graphics Gems III (1992): u1, u2, u3 ~ U[0, 1).
    """
    u1, u2, u3 = rng.random(3)
    a, b = math.sqrt(1.0 - u1), math.sqrt(u1)
    q = np.array([a * math.sin(2.0 * math.pi * u2), a * math.cos(2.0 * math.pi * u2),
                  b * math.sin(2.0 * math.pi * u3), b * math.cos(2.0 * math.pi * u3)])
    return -q if q[3] < 0.0 else q


def _quat_to_dcm(q: np.ndarray) -> np.ndarray:
    """A rotation matrix of a unit quaternion (the convention does not matter for R J Rᵀ)."""
    x, y, z, w = q
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)]])


@dataclass(frozen=True)
class So3Uniform:
    """An attitude uniform over SO(3) as its short-set MRP (3,) [-] (``{so3_uniform: {}}``)."""

    key: str

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        q = so3_uniform_quaternion(rng)
        return q[:3] / (1.0 + q[3])

    def to_jsonable(self) -> Any:
        return {"so3_uniform": {}}


def _triangle_ok(m: np.ndarray) -> np.ndarray:
    """Triangle inequality of principal moments (last axis of size 3)."""
    a, b, c = m[..., 0], m[..., 1], m[..., 2]
    return (a <= b + c) & (b <= a + c) & (c <= a + b)


@dataclass(frozen=True)
class InertiaDispersion:
    """A physical inertia tensor J_B (9 numbers, row-major) [kg·m²] (module docstring)."""

    key: str
    principal: tuple[tuple[float, float], ...]  # [lo, hi] per principal moment [kg·m²]
    rotation: str = "uniform"

    def __post_init__(self) -> None:
        if self.rotation not in ("uniform", "none"):
            raise DispersionError(f"{self.key}: inertia rotation must be uniform or none, "
                                  f"got {self.rotation!r}")
        if len(self.principal) != 3:
            raise DispersionError(f"{self.key}: inertia principal needs 3 moments")
        for i, (lo, _hi) in enumerate(self.principal):
            if not lo > 0.0:
                raise DispersionError(f"{self.key}: principal moment {i + 1} lower bound "
                                      f"{lo:g} must be > 0 (positive definite)")
        lows = np.array([p[0] for p in self.principal])
        highs = np.array([p[1] for p in self.principal])
        probe = np.random.default_rng(0).uniform(lows, highs, (_INERTIA_PROBE_DRAWS, 3))
        share = float(np.mean(_triangle_ok(probe)))
        if not share >= MIN_ACCEPTANCE * 10:
            raise DispersionError(
                f"{self.key}: principal moment bounds {[list(p) for p in self.principal]} "
                f"admit no physical inertia (triangle inequality: each moment <= the sum of "
                f"the other two; {share:.3g} of the box qualifies)")

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        lo = np.array([p[0] for p in self.principal])
        hi = np.array([p[1] for p in self.principal])
        for _ in range(_MAX_TRIES):
            m = rng.uniform(lo, hi)
            if _triangle_ok(m):
                break
        else:  # pragma: no cover - excluded by the probe in __post_init__
            raise DispersionError(f"{self.key}: no physical inertia drawn")
        if self.rotation == "none":
            J = np.diag(m)
        else:
            R = _quat_to_dcm(so3_uniform_quaternion(rng))
            J = (R * m) @ R.T
            J = 0.5 * (J + J.T)
        return J.reshape(9)

    def to_jsonable(self) -> Any:
        return {"inertia": {"principal": [list(p) for p in self.principal],
                            "rotation": self.rotation}}


@dataclass(frozen=True)
class Vector:
    """A vector key: one distribution per component (``size`` iid draws of one law, or a
    list of per-component laws). Draws components in order."""

    key: str
    components: tuple[Any, ...]  # Dispersions (scalar laws)
    iid: bool = False  # True: written as {law, size: n}

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return np.array([float(c.sample(rng)) for c in self.components])

    def to_jsonable(self) -> Any:
        if self.iid:
            spec = dict(self.components[0].to_jsonable())
            spec["size"] = len(self.components)
            return spec
        return [c.to_jsonable() for c in self.components]


_LAWS = ("uniform", "normal", "choice", "so3_uniform", "inertia")


def _scalar_law(key: str, spec: Any) -> Any:
    if not isinstance(spec, Mapping):
        return Fixed(key, _number(key, spec, "a fixed component"))
    laws = [k for k in spec if k in _LAWS]
    extra = [k for k in spec if k not in _LAWS and k != "size"]
    if len(laws) != 1 or extra:
        raise DispersionError(f"{key}: expected exactly one of {', '.join(_LAWS)} (and "
                              f"optionally size), got {sorted(spec)}")
    law = laws[0]
    arg = spec[law]
    if law == "uniform":
        lo, hi = _bounds(key, arg, "uniform")
        return Uniform(key, lo, hi)
    if law == "normal":
        if not isinstance(arg, Mapping) or not {"mean", "std"} <= set(arg) or \
                not set(arg) <= {"mean", "std", "truncate"}:
            raise DispersionError(f"{key}: normal needs {{mean: m, std: s}} and optionally "
                                  f"truncate: [lo, hi], got {arg!r}")
        trunc = _bounds(key, arg["truncate"], "truncate") if "truncate" in arg else None
        return Normal(key, _number(key, arg["mean"], "normal mean"),
                      _number(key, arg["std"], "normal std"), trunc)
    if law == "choice":
        weights = None
        values = arg
        if isinstance(arg, Mapping):
            if set(arg) - {"values", "weights"} or "values" not in arg:
                raise DispersionError(f"{key}: choice needs a list or {{values: [...], "
                                      f"weights: [...]}}, got {arg!r}")
            values = arg["values"]
            weights = arg.get("weights")
        if not isinstance(values, list | tuple) or not values:
            raise DispersionError(f"{key}: choice needs a non-empty list, got {values!r}")
        vals = tuple(number_from_text(v) if isinstance(v, str) else v for v in values)
        for v in vals:
            if isinstance(v, float) and not math.isfinite(v):
                raise DispersionError(f"{key}: choice value {v!r} is not finite")
        w = None
        if weights is not None:
            if not isinstance(weights, list | tuple) or len(weights) != len(vals):
                raise DispersionError(f"{key}: choice weights must be {len(vals)} numbers")
            ws = np.array([_number(key, x, "choice weight") for x in weights])
            if (ws < 0).any() or ws.sum() <= 0:
                raise DispersionError(f"{key}: choice weights must be >= 0 with a "
                                      f"positive sum")
            w = tuple(float(x) for x in ws / ws.sum())
        return Choice(key, vals, w)
    raise DispersionError(f"{key}: {law} is not a scalar law (a vector component)")


def parse_dispersion(key: str, spec: Mapping[str, Any] | Sequence[Any]) -> Dispersion:
    """The dispersion of scenario ``key`` from its campaign-file ``spec`` (module docstring).

    Parameters
    ----------
    key : str
        The dotted scenario key the dispersion sets (e.g. ``plant.J_B``).
    spec : mapping or list
        The distribution in the campaign-file syntax.

    Returns
    -------
    Dispersion
        An object with ``key``, ``sample(rng)`` and ``to_jsonable()``.

    Raises
    ------
    DispersionError
        A malformed or impossible distribution, the message starting with ``key``.
    """
    if not isinstance(key, str) or not key or key.startswith(".") or key.endswith("."):
        raise DispersionError(f"{key!r}: a dispersion key must be a dotted scenario key")
    if isinstance(spec, list | tuple):
        if not spec:
            raise DispersionError(f"{key}: an empty list of components")
        return Vector(key, tuple(_scalar_law(f"{key}[{i}]", c) for i, c in enumerate(spec)))
    if not isinstance(spec, Mapping):
        raise DispersionError(f"{key}: expected a distribution mapping (one of "
                              f"{', '.join(_LAWS)}) or a list of components, got {spec!r}")
    if "so3_uniform" in spec:
        if set(spec) != {"so3_uniform"} or spec["so3_uniform"] not in (None, {}):
            raise DispersionError(f"{key}: so3_uniform takes no options ({{so3_uniform: {{}}}})")
        return So3Uniform(key)
    if "inertia" in spec:
        arg = spec["inertia"]
        if set(spec) != {"inertia"} or not isinstance(arg, Mapping) or "principal" not in arg \
                or set(arg) - {"principal", "rotation"}:
            raise DispersionError(f"{key}: inertia needs {{principal: [[lo, hi] x 3], "
                                  f"rotation: uniform|none}}, got {spec!r}")
        principal = arg["principal"]
        if not isinstance(principal, list | tuple) or len(principal) != 3:
            raise DispersionError(f"{key}: inertia principal must list 3 moments, got "
                                  f"{principal!r}")
        bounds = []
        for i, p in enumerate(principal):
            if isinstance(p, list | tuple):
                bounds.append(_bounds(key, p, f"principal moment {i + 1}"))
            else:
                x = _number(key, p, f"principal moment {i + 1}")
                bounds.append((x, x))
        return InertiaDispersion(key, tuple(bounds), str(arg.get("rotation", "uniform")))
    size = spec.get("size")
    if size is not None:
        n = number_from_text(size, integer=True)
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise DispersionError(f"{key}: size must be an integer >= 1, got {size!r}")
        law = _scalar_law(key, {k: v for k, v in spec.items() if k != "size"})
        return Vector(key, (law,) * n, iid=True)
    return _scalar_law(key, spec)


#: run-level scenario keys a dispersion may set (numbers)
RUN_LEVEL_KEYS = ("duration_s", "rate_hz", "transport_delay_samples")
#: the node sections of a scenario whose parameters a dispersion or an override may set
NODE_SECTIONS = ("reference", "controller", "plant")


def set_scenario_key(raw: dict[str, Any], key: str, value: Any,
                     error: Callable[[str], Exception],
                     run_keys: Sequence[str] = RUN_LEVEL_KEYS,
                     sections: Sequence[str] = NODE_SECTIONS, nested: bool = False) -> None:
    """Set the scenario key ``key`` in a raw scenario mapping, as a dispersion or a campaign
    override names it: a run-level key of ``run_keys``, ``<section>.<parameter>`` of a node
    section, or ``reference.params.<name>``; ``error(message)`` is raised for anything else
    (the message starts with the key; the caller adds where it came from).

    Parameters
    ----------
    raw : dict
        The scenario mapping, changed in place.
    key : str
        The dotted key.
    value : Any
        The value (in the key's own unit).
    error : callable
        Makes the exception of a bad key.
    run_keys : sequence of str
        The run-level keys allowed.
    sections : sequence of str
        The sections a dotted key may start with.
    nested : bool
        Any depth below the section (a campaign's overrides: ``hil.emulator.loss``); else
        ``section.parameter`` or ``reference.params.name`` only (a dispersion).
    """
    parts = key.split(".")
    if len(parts) == 1:
        if key not in run_keys:
            raise error(f"{key}: not a settable run-level key (known: {', '.join(run_keys)}; "
                        f"node parameters are section.parameter)")
        raw[key] = value
        return
    if parts[0] not in sections:
        raise error(f"{key}: unknown scenario section {parts[0]!r} (known: "
                    f"{', '.join(sections)})")
    if not nested and len(parts) > 2 and not (parts[0] == "reference"
                                              and parts[1] == "params" and len(parts) == 3):
        raise error(f"{key}: expected section.parameter (or reference.params.name)")
    set_dotted(raw, parts, value, lambda part: error(
        f"{key}: {part} is not a mapping in the scenario"))


def set_dotted(root: dict[str, Any], parts: Sequence[str], value: Any,
               not_mapping: Callable[[str], Exception]) -> None:
    """Set ``value`` at the dotted path ``parts`` (a key split at its dots, ``plant.J_B``)
    of a nested scenario mapping, making missing levels.

    Parameters
    ----------
    root : dict
        The scenario mapping, changed in place.
    parts : sequence of str
        The levels, the last one the key set.
    value : Any
        What is set (in its own unit: the scenario key's).
    not_mapping : callable
        ``not_mapping(part)`` is raised when the level ``part`` on the way is there but is
        not a mapping.
    """
    node = root
    for part in parts[:-1]:
        sub = node.get(part)
        if sub is None:
            sub = node[part] = {}
        if not isinstance(sub, dict):
            raise not_mapping(part)
        node = sub
    node[parts[-1]] = value


def parse_dispersions(specs: Mapping[str, Any]) -> list[Dispersion]:
    """Every dispersion of a campaign file's ``dispersions`` mapping, in file order."""
    if not isinstance(specs, Mapping):
        raise DispersionError(f"dispersions: expected a mapping of scenario keys, got "
                              f"{type(specs).__name__}")
    return [parse_dispersion(str(k), v) for k, v in specs.items()]
