"""Campaign files: load, check every key before any trial starts, resolve.

A campaign is a YAML mapping::

    name: paper_dispersed            # used in the results folder's name
    description: free text
    scenario: paper                  # base scenario: shipped name, or a path (relative to
                                     # the campaign file) of a launch_scripts scenario file
    overrides: {duration_s: 60.0}    # optional: scenario keys set in the base for every trial
    trials: 1000                     # number of trials (indices 0..trials-1)
    seed: 20261216                   # campaign seed; trial i draws from (seed, i)
    controllers:                     # the controllers flown on the same dispersed trials,
      paper: {}                      # each with its options (a list of names: no options):
      mrp_feedback: {K: 10.0, P: 20.0, gyro_noise_std_rad_s: 1.0e-4}
                                     # any controller: omega_limit_rad_s (divergence stop),
                                     # mrp_feedback: mrp_feedback.MrpFeedbackParams fields,
                                     # nominal_inertia: inertia_B (default: the base
                                     # scenario's plant.J_B)
    dispersions:                     # scenario key it sets -> its distribution
      plant.J_B: {inertia: {principal: [[18, 24], [15, 19], [12, 16]], rotation: uniform}}
      rate_hz: {choice: [50.0, 100.0]}

A dispersion key is a scenario key: a run-level number (``duration_s``, ``rate_hz``,
``transport_delay_samples``), ``<node>.<parameter>`` for the reference, controller or plant
node, or ``reference.params.<name>`` for a trajectory parameter. The distributions
themselves are ``attitude_campaign.dispersions.parse_dispersion``'s. Everything is checked
here, naming the key: the campaign's own keys, the base scenario (``scenario.load``), each
dispersion key and distribution, the controllers, and the scenario of the first trials
with their dispersed values (an impossible bound shows up there at the latest).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from attitude_campaign.dispersions import NODE_SECTIONS, RUN_LEVEL_KEYS
from launch_scripts import scenario as scenario_mod

CAMPAIGN_DIR = Path(__file__).resolve().parent.parent / "launch_scripts" / "campaigns"
CAMPAIGN_KEYS = {
    "name": "campaign name (used in the results folder's name)",
    "description": "free text",
    "scenario": "base scenario: shipped name or scenario file path",
    "overrides": "scenario keys set in the base scenario for every trial",
    "trials": "number of trials",
    "seed": "campaign seed (integer >= 0)",
    "controllers": "controllers to fly: a list of names or a mapping name -> options",
    "dispersions": "mapping scenario key -> distribution",
}
#: trials whose scenarios are checked in full before the run starts
N_CHECKED_TRIALS = 4


class CampaignError(ValueError):
    """A campaign file has an unknown key or a bad value; the message names the key."""


@dataclass
class Campaign:
    """A resolved campaign: the base scenario mapping and everything a trial needs."""

    name: str
    base: dict[str, Any]  #: raw scenario mapping (launch_scripts scenario format)
    trials: int
    seed: int
    controllers: dict[str, dict[str, Any]]  #: name -> options
    dispersions: dict[str, dict[str, Any]]  #: scenario key -> distribution spec
    description: str = ""
    source: str = ""  #: where it was read from
    parsed: list[Any] = field(default_factory=list, repr=False)  #: Dispersion objects

    def as_dict(self) -> dict[str, Any]:
        """The resolved campaign, as written to the results folder's campaign.yaml (it loads
        back with ``from_mapping``)."""
        return {"name": self.name, "description": self.description,
                "scenario": copy.deepcopy(self.base), "trials": self.trials,
                "seed": self.seed,
                "controllers": copy.deepcopy(self.controllers),
                "dispersions": copy.deepcopy(self.dispersions)}

    def with_selection(self, trials: int | None = None,
                       controllers: Sequence[str] | None = None) -> Campaign:
        """A copy with ``trials`` and/or a subset of the controllers (CLI overrides)."""
        out = copy.copy(self)
        if trials is not None:
            out.trials = _check_trials(trials, "--trials")
        if controllers is not None:
            unknown = [c for c in controllers if c not in self.controllers]
            if unknown or not controllers:
                raise CampaignError(
                    f"--controllers: {', '.join(unknown) or '(none)'} not among the "
                    f"campaign's controllers ({', '.join(self.controllers)})")
            out.controllers = {c: self.controllers[c] for c in controllers}
        return out


def resolve_path(name_or_path: str | Path) -> Path:
    """A campaign file by path, or by name among the shipped ones (``paper_dispersed``)."""
    return scenario_mod.shipped_file(name_or_path, CAMPAIGN_DIR, "campaign", CampaignError)


def _check_trials(value: Any, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise CampaignError(f"{key}: expected an integer >= 1, got {value!r}")
    return value


def load(name_or_path: str | Path) -> Campaign:
    """Read, check and resolve a campaign file (CampaignError naming the key)."""
    path = resolve_path(name_or_path)
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except yaml.YAMLError as exc:
        raise CampaignError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(raw, dict):
        raise CampaignError(f"{path}: expected a mapping at the top level")
    base_ref = raw.get("scenario", "paper")
    if isinstance(base_ref, str):
        rel = path.parent / base_ref
        ref_path = rel if rel.is_file() else base_ref
        try:
            base_path = scenario_mod.resolve_path(ref_path)
        except scenario_mod.ScenarioError as exc:
            raise CampaignError(f"scenario: {exc}") from None
        try:
            base = yaml.safe_load(base_path.read_text(encoding="utf-8")) or {}
        except yaml.YAMLError as exc:
            raise CampaignError(f"scenario: {base_path}: not valid YAML ({exc})") from None
        raw = dict(raw, scenario=base)
    return from_mapping(raw, source=str(path))


def from_mapping(raw: Mapping[str, Any], source: str = "", check: bool = True) -> Campaign:
    """Check and resolve a campaign mapping whose ``scenario`` is a scenario mapping (a
    resolved campaign.yaml, or ``load``'s after reading the base file). ``check=False``
    (a worker reading the campaign.yaml this module wrote) skips the scenario checks and
    only parses the dispersions."""
    for key in raw:
        if key not in CAMPAIGN_KEYS:
            raise CampaignError(f"{key}: unknown campaign key (known: "
                                f"{', '.join(CAMPAIGN_KEYS)})")
    base = raw.get("scenario")
    if not isinstance(base, dict):
        raise CampaignError(f"scenario: expected a scenario name, path or mapping, got "
                            f"{base!r}")
    base = copy.deepcopy(base)
    overrides = raw.get("overrides") or {}
    if not isinstance(overrides, dict):
        raise CampaignError(f"overrides: expected a mapping of scenario keys, got "
                            f"{overrides!r}")
    for key, value in overrides.items():
        _set_key(base, str(key), value, "overrides")
    base["mode"] = "lockstep"  # a trial is virtual time, whatever the base says
    law = (base.get("controller") or {}).get("law", "paper") if isinstance(
        base.get("controller") or {}, dict) else "paper"
    if law != "paper":
        raise CampaignError(f"scenario: controller.law: {law!r}: a campaign names its laws "
                            f"under controllers: (e.g. mine: {{law: {law}}}); the base "
                            f"scenario's controller section is the paper law's")
    sc = check_scenario(base, "scenario", Path(source).parent if source else None) \
        if check else None
    trials = _check_trials(raw.get("trials", 100), "trials")
    seed = raw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise CampaignError(f"seed: expected an integer >= 0, got {seed!r}")
    controllers = _controllers(raw.get("controllers", ["paper"]),
                               Path(source).parent if source else None)
    if "nominal_inertia" in controllers and "inertia_B" not in controllers["nominal_inertia"]:
        # the nominal inertia is the base scenario's (what the user believes J is)
        from sim_plant.dynamics import PAPER_INERTIA_B

        J = (base.get("plant") or {}).get("J_B", PAPER_INERTIA_B)
        try:
            controllers["nominal_inertia"] = dict(controllers["nominal_inertia"], inertia_B=[
                float(x) for x in np.asarray(J, dtype=float).reshape(9)])
        except (TypeError, ValueError):
            raise CampaignError(f"scenario: plant.J_B: not 9 numbers ({J!r}), needed by "
                                f"nominal_inertia") from None
    dispersions = raw.get("dispersions") or {}
    if not isinstance(dispersions, dict):
        raise CampaignError(f"dispersions: expected a mapping scenario key -> distribution, "
                            f"got {dispersions!r}")
    from attitude_campaign.dispersions import DispersionError, parse_dispersion

    parsed = []
    for k, spec in dispersions.items():
        key = str(k)
        if sc is not None:
            check_dispersion_key(sc, key)
        try:
            parsed.append(parse_dispersion(key, spec))
        except DispersionError as exc:
            msg = str(exc)
            raise CampaignError(f"dispersions.{msg}" if msg.startswith(key)
                                else f"dispersions.{key}: {msg}") from None
    camp = Campaign(name=str(raw.get("name") or (sc.name if sc else "campaign")), base=base,
                    trials=trials, seed=seed,
                    controllers=controllers,
                    dispersions={str(k): copy.deepcopy(v) for k, v in dispersions.items()},
                    description=str(raw.get("description", "")), source=source,
                    parsed=parsed)
    if check:
        check_first_trials(camp)
    return camp


def _controllers(value: Any, base_dir: Path | None = None) -> dict[str, dict[str, Any]]:
    """The ``controllers`` section: name -> options, each checked (``engine_options``). A
    name outside ``trial.CONTROLLERS`` must name its hosted law (``law:``); a law file's
    relative path is taken from the campaign file's folder and recorded absolute."""
    from attitude_campaign.trial import CONTROLLERS
    from attitude_ctrl.laws import LawError, resolve_law_spec

    if isinstance(value, str):
        value = [value]
    if isinstance(value, list):
        value = {name: {} for name in value}
    if not isinstance(value, dict) or not value:
        raise CampaignError(f"controllers: expected a list of names or a mapping name -> "
                            f"options, got {value!r}")
    out: dict[str, dict[str, Any]] = {}
    for name, given in value.items():
        options = given or {}
        if not isinstance(options, dict):
            raise CampaignError(f"controllers.{name}: expected a mapping of options, got "
                                f"{options!r}")
        if name not in CONTROLLERS and "law" not in options:
            raise CampaignError(f"controllers.{name}: unknown controller (known: "
                                f"{', '.join(CONTROLLERS)}; or a law of your own: "
                                f"{name}: {{law: module:Class or path/file.py:Class, its "
                                f"parameters...}}, docs/controllers.md)")
        options = dict(options)
        try:
            if "law" in options:
                if name in CONTROLLERS:
                    raise ValueError(f"law: {name} is a built-in controller; give your law "
                                     f"another name")
                options["law"] = resolve_law_spec(options["law"], base_dir)
            engine_options(str(name), options)
        except (ValueError, LawError) as exc:
            raise CampaignError(f"controllers.{name}: {exc}") from None
        out[str(name)] = options
    return out


#: options every controller takes (``trial``'s engines)
COMMON_OPTIONS = ("omega_limit_rad_s", "block")


def engine_options(controller: str, options: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """The engines' ``options`` of a controller's campaign-file options: the common ones
    (``omega_limit_rad_s`` [rad/s], ``block``) as they are, for ``mrp_feedback`` its
    gains and gyro model (``mrp_feedback.MrpFeedbackParams`` fields) under ``mrp_feedback``, for
    ``nominal_inertia`` its ``inertia_B`` (the nominal inertia [kg·m²], 9 values; the
    campaign fills in the base scenario's ``plant.J_B``) as ``nominal_inertia_B``.
    ValueError naming an option no engine takes, or a bad value."""
    from attitude_campaign import trial
    from attitude_ctrl import registry
    from attitude_ctrl.mrp_feedback import MrpFeedbackParams

    rest = dict(options or {})
    out = {k: rest.pop(k) for k in COMMON_OPTIONS if k in rest}
    if "omega_limit_rad_s" in out:
        trial.omega_limit(out)
    if "block" in out and (isinstance(out["block"], bool) or not isinstance(out["block"], int)
                           or out["block"] < 1):
        raise ValueError(f"block: expected an integer >= 1, got {out['block']!r}")
    builtin = registry.BUILTIN.get(controller)
    if "law" in rest or (builtin is not None and builtin.law_options):
        out.update(_law_options(controller, rest))
    elif controller == "mrp_feedback":
        MrpFeedbackParams.from_mapping(rest)
        if rest:
            out["mrp_feedback"] = rest
    elif controller == "nominal_inertia" and "inertia_B" in rest:
        from sim_plant.dynamics import RigidBodyParams

        J = rest.pop("inertia_B")
        try:
            J = RigidBodyParams(J_B=J).J_B  # symmetric positive definite, 3x3 or 9 values
        except ValueError as exc:
            raise ValueError(f"inertia_B: {exc}") from None
        out["nominal_inertia_B"] = [float(x) for x in J.reshape(9)]
        if rest:
            raise ValueError(f"{', '.join(sorted(rest))}: unknown option (known: "
                             f"{', '.join((*COMMON_OPTIONS, 'inertia_B'))})")
    elif rest:
        raise ValueError(f"{', '.join(sorted(rest))}: unknown option (known: "
                         f"{', '.join(COMMON_OPTIONS)})")
    return out or None


#: the rate sensor's options of a law that needs a rate (``trial.rate_sensor``)
RATE_SENSOR_OPTIONS = ("gyro_noise_std_rad_s", "gyro_bias_rad_s")


def _law_options(controller: str, rest: dict[str, Any]) -> dict[str, Any]:
    """A hosted law's engine options: ``law`` (its spec) and ``law_params`` (its parameters,
    checked against its ``PARAMS``: ``laws.make_law``); for a law that needs a rate, its
    rate sensor's ``gyro_*`` options apart (``rate_sensor``)."""
    from attitude_campaign.trial import rate_sensor
    from attitude_ctrl.laws import load_law, make_law

    spec = rest.pop("law", controller)
    cls = load_law(spec)
    out: dict[str, Any] = {"law": spec}
    if "rate" in cls.NEEDS:
        sensor = {k: rest.pop(k) for k in RATE_SENSOR_OPTIONS if k in rest}
        if sensor:
            out["rate_sensor"] = sensor
            rate_sensor(out)  # checked
    params = dict(rest)
    rest.clear()
    make_law(cls, params)
    out["law_params"] = params
    return out


def _set_key(raw: dict[str, Any], key: str, value: Any, where: str) -> None:
    """Set scenario key ``key`` (dotted, as a dispersion names it) in a raw mapping; any
    run-level key but the node sections (``dispersions.set_scenario_key``)."""
    from attitude_campaign.dispersions import set_scenario_key

    sections = (*NODE_SECTIONS, "recorder", "hil", "discovery")
    set_scenario_key(raw, key, value, lambda msg: CampaignError(f"{where}.{msg}"),
                     [k for k in scenario_mod.RUN_KEYS if k not in NODE_SECTIONS], sections,
                     nested=True)


def check_scenario(raw: Mapping[str, Any], where: str,
                   folder: Path | None = None) -> scenario_mod.Scenario:
    """The scenario loader's checks on a raw mapping (``scenario.resolve``, what
    ``load`` runs on a file's mapping; relative paths in it from ``folder``, the campaign
    file's); CampaignError naming ``where`` and the key."""
    try:
        return scenario_mod.resolve(dict(raw), (folder or Path(".")) / "scenario.yaml")
    except scenario_mod.ScenarioError as exc:
        raise CampaignError(f"{where}: {exc}") from None


def check_dispersion_key(sc: scenario_mod.Scenario, key: str) -> None:
    """The key names something the base scenario has (CampaignError naming it)."""
    where = f"dispersions.{key}"
    parts = key.split(".")
    if len(parts) == 1:
        if key not in RUN_LEVEL_KEYS:
            raise CampaignError(f"{where}: unknown scenario key (a run-level one is one of "
                                f"{', '.join(RUN_LEVEL_KEYS)}; a node parameter is "
                                f"<node>.<parameter>)")
        return
    section, rest = parts[0], ".".join(parts[1:])
    if section not in NODE_SECTIONS:
        raise CampaignError(f"{where}: unknown scenario key ({section!r} is not one of "
                            f"{', '.join(NODE_SECTIONS)})")
    params = sc.params_for(section)
    if section == "reference" and parts[1] == "params" and len(parts) == 3:
        from attitude_ctrl.reference import trajectory_parameter_names

        known = trajectory_parameter_names(params["trajectory"])
        if parts[2] not in known:
            raise CampaignError(f"{where}: unknown parameter of trajectory "
                                f"{params['trajectory']!r} (known: {', '.join(known)})")
        return
    if rest not in params or "." in rest:
        raise CampaignError(f"{where}: unknown parameter of {section} (known: "
                            f"{', '.join(sorted(k for k in params if '.' not in k))})")
    if rest == "time_mode" or rest in RUN_LEVEL_KEYS:
        raise CampaignError(f"{where}: set by the launcher from the run-level keys; disperse "
                            f"the run-level key instead")


def check_first_trials(camp: Campaign, n: int = N_CHECKED_TRIALS) -> None:
    """Make the first trials and check each one's dispersed scenario in full, so that a
    value no scenario accepts stops the campaign before any trial starts."""
    from attitude_campaign.trial import make_trial

    for index in range(min(n, camp.trials)):
        try:  # make_trial checks the dispersed scenario with scenario.load
            spec = make_trial(camp.base, camp.parsed, camp.seed, index)
        except ValueError as exc:
            raise CampaignError(f"dispersions: {exc}") from None
        for key, value in spec.dispersed.items():
            if not _finite_tree(value):
                raise CampaignError(f"dispersions.{key}: trial {index} drew a non-finite "
                                    f"value {value!r}")


def _finite_tree(value: Any) -> bool:
    if isinstance(value, bool | str):
        return True
    if isinstance(value, int | float):
        return math.isfinite(value)
    if isinstance(value, list | tuple):
        return all(_finite_tree(v) for v in value)
    try:
        return bool(np.all(np.isfinite(np.asarray(value, dtype=float))))
    except (TypeError, ValueError):
        return True
