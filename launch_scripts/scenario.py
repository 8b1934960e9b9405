"""Scenario files: load, check every key and value before any process starts, resolve.

A scenario is a YAML mapping with a few run-level keys and one section per node; each node
section holds that node's parameters by their declared names (see the node's ``PARAMS``), so
a scenario can set anything a node accepts and nothing it does not. Values are checked
twice before launch: against the parameter specs (type, range, choices) and by building the
cores' own frozen parameter objects, so a bad inertia or gain fails here, naming the key.

A numeric key also takes a number that YAML 1.1 (PyYAML) leaves as a string, such as
``noise_std: 1e-4`` (``attitude_common.numeric.number_from_text``: a float key gets the
float, an integer key only an integer literal); non-finite numbers are refused.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from attitude_common.numeric import number_from_text
from attitude_common.params import NodeConfigError, ParamSpec, check_values
from attitude_ctrl.laws import LawError, resolve_law_spec
from attitude_ctrl.node_params import REFERENCE_PARAMS, controller_specs, make_core
from attitude_ctrl.reference import make_trajectory, trajectory_parameter_names
from attitude_log.recorder_params import param_specs as recorder_param_specs
from launch_scripts.config import ScenarioError, discovery_section
from launch_scripts.supervision import supervision_section
from sim_plant.node_params import PLANT_PARAMS, plant_params

SCENARIO_DIR = Path(__file__).parent / "scenarios"
RUN_KEYS = {
    "name": "scenario name (used in the run folder's name)",
    "description": "free text",
    "mode": "lockstep | realtime",
    "duration_s": "simulated (lockstep) or wall (realtime) time to run [s]",
    "rate_hz": "sample and control rate [Hz]",
    "transport_delay_samples": "lockstep: computation latency emulated by the plant [samples]",
    "record": "record every topic to bag/ (true/false)",
    "report": "write report/ after the run (true/false)",
    "reference": "reference_node parameters, plus params: {trajectory parameters}",
    "controller": "controller_node parameters",
    "plant": "plant_node parameters",
    "recorder": "recorder_node parameters",
    "plant_kind": "sim (plant_node, default) | hil (hil_bridge to a device or hw_emulator)",
    "hil": "hil link settings: hil_bridge parameters, start_emulator, emulator faults",
    "discovery": "ROS 2 discovery: range (LOCALHOST | SUBNET | OFF | SYSTEM_DEFAULT), "
                 "static_peers [addresses], domain_id (docs/deployment.md)",
    "supervision": "per node: restart, max_restarts, within_s, delay_s (docs/supervision.md)",
}
MODES = ("lockstep", "realtime")
PLANT_KINDS = ("sim", "hil")
# hil: bridge parameters the launcher sets itself (from run-level keys or the run folder)
HIL_LAUNCHER_SET = frozenset({"time_mode", "duration_s", "rate_hz", "start_mode",
                              "min_attitude_subscribers", "latency_log", "clock_period_s",
                              "lockstep_timeout_s"})
# hil.emulator: hw_emulator fault settings -> (default, low, high, unit)
HIL_EMULATOR_KEYS: dict[str, tuple[float, float, float, str]] = {
    "latency_ms": (0.0, 0.0, 10_000.0, "ms"),
    "jitter_ms": (0.0, 0.0, 10_000.0, "ms"),
    "loss": (0.0, 0.0, 1.0, "-"),
    "duplicate": (0.0, 0.0, 1.0, "-"),
    "corrupt": (0.0, 0.0, 1.0, "-"),
    "outage_at_s": (-1.0, -1.0, 1e6, "s"),
    "outage_s": (0.0, 0.0, 1e6, "s"),
    "seed": (0, 0, 2**31 - 1, "-"),
    "resend_s": (0.1, 1e-3, 60.0, "s"),  # lockstep: unanswered sample sent again after this
    "sched_priority": (0, 0, 99, "-"),  # SCHED_FIFO priority of the emulator; 0: default
}
# hil.emulator: hw_emulator choice settings -> (default, choices)
HIL_EMULATOR_CHOICES: dict[str, tuple[str, tuple[str, ...]]] = {
    "mrp_set": ("continuous", ("continuous", "short")),  # short: |sigma| <= 1, as sensors
    "rtt_log": ("off", ("off", "on")),  # on: hw_emulator_rtt.json, every sample's round trip
}


@dataclass
class Scenario:
    """A resolved scenario: run-level settings and each node's full parameter set."""

    name: str
    mode: str
    duration_s: float
    rate_hz: float
    transport_delay_samples: int
    record: bool
    report: bool
    description: str = ""
    nodes: dict[str, dict[str, Any]] = field(default_factory=dict)
    plant_kind: str = "sim"
    # hil only: {"bridge": hil_bridge params, "start_emulator": bool, "emulator": faults}
    hil: dict[str, Any] = field(default_factory=dict)
    # the checked discovery: section (launch_scripts.config.discovery_section); {}: none
    discovery: dict[str, Any] = field(default_factory=dict)
    #: node -> its restart policy (launch_scripts.supervision), defaults filled in
    supervision: dict[str, Any] = field(default_factory=dict)
    #: the reference node's trajectory as resolved (``attitude_ctrl.reference``), and its
    #: parameters as given: what a campaign trial flies (not written to config.yaml)
    trajectory: Any = field(default=None, compare=False, repr=False)
    trajectory_params: dict[str, Any] = field(default_factory=dict, compare=False,
                                              repr=False)
    #: the plant's parameters as ``resolve`` checked them (``sim_plant.plant.PlantParams``
    #: of ``nodes["plant"]``): a campaign trial flies this object, not a second build of it
    plant_params: Any = field(default=None, compare=False, repr=False)

    def params_for(self, node: str) -> dict[str, Any]:
        """The full parameter set of ``node`` (``reference``, ``controller``, ``plant``,
        ``recorder``) as the node declares it: what its params file holds. A copy."""
        if node not in self.nodes:
            raise ScenarioError(f"{node}: not a node of this scenario (its nodes: "
                                f"{', '.join(self.nodes)})")
        return dict(self.nodes[node])

    def as_dict(self) -> dict[str, Any]:
        """The resolved config, as written to the run folder's config.yaml."""
        return {"name": self.name, "description": self.description, "mode": self.mode,
                "duration_s": self.duration_s, "rate_hz": self.rate_hz,
                "transport_delay_samples": self.transport_delay_samples,
                "record": self.record, "report": self.report, "plant_kind": self.plant_kind,
                **({"hil": self.hil} if self.plant_kind == "hil" else {}),
                **({"discovery": _plain(self.discovery)} if self.discovery else {}),
                "supervision": {n: asdict(p) for n, p in self.supervision.items()},
                **self.nodes}


def _plain(section: dict[str, Any]) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in section.items()}


def shipped_file(name_or_path: str | Path, folder: Path, kind: str,
                 error: type[Exception]) -> Path:
    """A file by path, or by name among the ``*.yaml`` shipped in ``folder``.

    Parameters
    ----------
    name_or_path : str or Path
        A path to an existing file, or the stem of a shipped file (``paper``).
    folder : Path
        Where the shipped files are.
    kind : str
        What they are (``scenario``, ``campaign``): the key the error names.
    error : type of Exception
        Raised, listing the shipped names, when neither is a file.

    Returns
    -------
    Path
        The file.
    """
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = folder / f"{name_or_path}.yaml"
    if shipped.is_file():
        return shipped
    known = ", ".join(sorted(p.stem for p in folder.glob("*.yaml")))
    raise error(f"{kind}: no file {str(name_or_path)!r} and no shipped {kind} of that name "
                f"(shipped: {known or 'none'})")


def resolve_path(name_or_path: str | Path) -> Path:
    """A scenario file by path, or by name among the shipped ones (``paper``, ``slew``...)."""
    return shipped_file(name_or_path, SCENARIO_DIR, "scenario", ScenarioError)


def _check_value(section: str, spec: ParamSpec, value: Any) -> Any:
    """``value`` of ``section.<spec.name>`` checked by the spec (``ParamSpec.coerce``: type,
    range, choices, numeric strings); ScenarioError naming the key otherwise."""
    try:
        return spec.coerce(value, f"{section}.{spec.name}")
    except NodeConfigError as exc:
        raise ScenarioError(str(exc)) from None


def _section(raw: dict, section: str, specs: tuple[ParamSpec, ...],
             extra: frozenset[str] = frozenset()) -> dict[str, Any]:
    given = raw.get(section) or {}
    if isinstance(given, dict):
        given = {k: v for k, v in given.items() if k not in extra}
    try:
        return check_values(specs, given, section)
    except NodeConfigError as exc:
        raise ScenarioError(str(exc)) from None


def _controller_section(raw: dict, path: Path) -> dict[str, Any]:
    """The controller section, checked against the parameters of its ``law`` (the paper's by
    default; a hosted law's own, ``attitude_ctrl.laws``). A law file's relative path is taken
    from the scenario's folder and recorded absolute."""
    given = raw.get("controller") or {}
    if not isinstance(given, dict):
        raise ScenarioError(f"controller: expected a mapping of parameters, got {given!r}")
    try:
        law = resolve_law_spec(given.get("law", "paper"), path.parent)
        specs = controller_specs(law)
    except (LawError, NodeConfigError) as exc:
        raise ScenarioError(f"controller.{exc}") from None
    return _section({"controller": {**given, "law": law}}, "controller", specs)


def load(name_or_path: str | Path, overrides: dict[str, Any] | None = None) -> Scenario:
    """Read, check and resolve a scenario; ``overrides`` replace run-level keys."""
    path = resolve_path(name_or_path)
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{path}: not valid YAML ({exc})") from None
    return resolve(raw, path, overrides)


def resolve(raw: Any, path: str | Path = "scenario",
            overrides: dict[str, Any] | None = None) -> Scenario:
    """Check and resolve a scenario's raw mapping: the one scenario resolver (the launcher,
    ``attitude-stack node``, the campaign and its trials, ``hw-emulator``'s plant section all
    go through it or its node parameter specs). ``load`` runs it on a file's mapping, with
    the same checks and messages. ``path``: where it came from, for messages, the default
    name (its stem) and relative paths (hil key/device files, a law file) from its folder.
    ``raw``'s top level is not modified."""
    path = Path(path)
    raw, sc = _run_level(raw, path, overrides)
    ref = _section(raw, "reference", REFERENCE_PARAMS, frozenset({"params"}))
    ctrl = _controller_section(raw, path)
    plant = _section(raw, "plant", PLANT_PARAMS)
    rec = _section(raw, "recorder", recorder_param_specs(), frozenset({"output_dir"}))
    # run-level keys win over node sections, so one place sets the mode, rate and duration
    for node in (ref, ctrl, plant):
        node["time_mode"] = sc.mode
    plant.update(rate_hz=float(sc.rate_hz), duration_s=float(sc.duration_s),
                 transport_delay_samples=sc.transport_delay_samples)
    ref["rate_hz"] = float(sc.rate_hz)
    ref["duration_s"] = float(sc.duration_s)  # the bound is checked over this run
    if sc.mode == "lockstep":
        _check_lockstep_pacing(ref, ctrl, plant, float(sc.rate_hz))
    traj_params = _trajectory_params(raw, ref)
    try:  # the cores' own checks, on the resolved values
        sc.trajectory = make_trajectory(ref["trajectory"], traj_params,
                                        max_mrp_norm=ref["max_mrp_norm"],
                                        duration_s=ref["duration_s"])
        sc.trajectory_params = traj_params
        make_core(ctrl)
        sc.plant_params = plant_params(plant)
    except (ValueError, NodeConfigError) as exc:
        raise ScenarioError(str(exc)) from None
    ref_flat = dict(ref)
    ref_flat.update({f"{ref['trajectory']}.{k}": v for k, v in traj_params.items()})
    sc.nodes = {"reference": ref_flat, "controller": ctrl, "plant": plant, "recorder": rec}
    sc.discovery = discovery_section(raw.get("discovery"))
    sc.supervision = supervision_section(raw.get("supervision"))
    sc.plant_kind = raw.get("plant_kind", "sim")
    if sc.plant_kind not in PLANT_KINDS:
        raise ScenarioError(f"plant_kind: {sc.plant_kind!r} is not one of "
                            f"{', '.join(PLANT_KINDS)}")
    if sc.plant_kind == "hil":
        sc.hil = _hil_section(raw, sc, path)
    elif raw.get("hil") is not None:
        raise ScenarioError("hil: given, but plant_kind is not hil")
    return sc


def _run_level(raw: Any, path: Path, overrides: dict[str, Any] | None
               ) -> tuple[dict[str, Any], Scenario]:
    """The run-level keys checked (``overrides`` applied): a copy of ``raw`` and the
    Scenario without its nodes."""
    if not isinstance(raw, dict):
        raise ScenarioError(f"{path}: expected a mapping at the top level")
    raw = dict(raw)
    for key in raw:
        if key not in RUN_KEYS:
            raise ScenarioError(f"{key}: unknown scenario key (known: {', '.join(RUN_KEYS)})")
    raw.update({k: v for k, v in (overrides or {}).items() if v is not None})
    for key in ("duration_s", "rate_hz", "transport_delay_samples"):
        if key in raw:
            raw[key] = number_from_text(raw[key], integer=key == "transport_delay_samples")
    sc = Scenario(
        name=str(raw.get("name", path.stem)), description=str(raw.get("description", "")),
        mode=raw.get("mode", "lockstep"), duration_s=raw.get("duration_s", 120.0),
        rate_hz=raw.get("rate_hz", 100.0),
        transport_delay_samples=raw.get("transport_delay_samples", 0),
        record=raw.get("record", True), report=raw.get("report", True))
    if sc.mode not in MODES:
        raise ScenarioError(f"mode: {sc.mode!r} is not one of {', '.join(MODES)}")
    for key, typ in (("duration_s", (int, float)), ("rate_hz", (int, float)),
                     ("transport_delay_samples", (int,)), ("record", (bool,)),
                     ("report", (bool,))):
        value = getattr(sc, key)
        if not isinstance(value, typ) or (typ != (bool,) and isinstance(value, bool)):
            raise ScenarioError(f"{key}: bad value {value!r} ({RUN_KEYS[key]})")
    if not (sc.duration_s > 0 and math.isfinite(sc.duration_s)):
        raise ScenarioError(f"duration_s: must be finite and > 0, got {sc.duration_s}")
    if not 1.0 <= sc.rate_hz <= 10000.0:
        raise ScenarioError(f"rate_hz: must be within [1, 10000] Hz, got {sc.rate_hz}")
    if sc.transport_delay_samples < 0:
        raise ScenarioError("transport_delay_samples: must be >= 0")
    return raw, sc


def _trajectory_params(raw: dict[str, Any], ref: dict[str, Any]) -> dict[str, Any]:
    """``reference.params``, numbers read, each a parameter of the chosen trajectory."""
    traj_params = (raw.get("reference") or {}).get("params") or {}
    if not isinstance(traj_params, dict):
        raise ScenarioError("reference.params: expected a mapping of trajectory parameters")
    traj_params = {k: [number_from_text(x) for x in v] if isinstance(v, list)
                   else number_from_text(v) for k, v in traj_params.items()}
    known = trajectory_parameter_names(ref["trajectory"])
    for key in traj_params:
        if key not in known:
            raise ScenarioError(f"reference.params.{key}: unknown parameter of trajectory "
                                f"{ref['trajectory']!r} (known: {', '.join(known)})")
    return traj_params


def _check_lockstep_pacing(ref: dict[str, Any], ctrl: dict[str, Any], plant: dict[str, Any],
                           rate_hz: float) -> None:
    """The reference must run ahead of the sparse /clock by at least one clock period (or
    the loop waits for references that only the next tick brings), and the controller must
    be able to buffer what it runs ahead by."""
    lead, clock = ref["lockstep_lead_s"], plant["clock_period_s"]
    if lead < clock:
        raise ScenarioError(f"reference.lockstep_lead_s: {lead:g} s is below "
                            f"plant.clock_period_s = {clock:g} s; the lockstep loop would stall "
                            f"waiting for references")
    ahead = math.ceil(lead * rate_hz) + 2
    if ahead > ctrl["buffer_size"]:
        raise ScenarioError(f"controller.buffer_size: {ctrl['buffer_size']} cannot hold the "
                            f"{ahead} references that reference.lockstep_lead_s = {lead:g} s "
                            f"puts ahead at {rate_hz:g} Hz")


def _hil_section(raw: dict, sc: Scenario, path: Path) -> dict[str, Any]:  # noqa: PLR0912, PLR0915  every hil key checked in place, naming it
    """Check the ``hil:`` section; relative key/device paths are taken from the file's folder.

    Ports 0 (the defaults with ``start_emulator``) are picked by the launcher at run time;
    an empty ``key_file`` with ``start_emulator`` makes the launcher generate a per-run key.
    ``mode: lockstep`` needs a device that steps (the emulator does: ``--lockstep``).
    """
    from attitude_hil.node_params import BRIDGE_PARAMS

    if sc.transport_delay_samples:
        raise ScenarioError("transport_delay_samples: not available with plant_kind hil (the "
                            "device applies each answer to its own period); set it to 0")
    given = dict(raw.get("hil") or {})
    if not isinstance(raw.get("hil") or {}, dict):
        raise ScenarioError("hil: expected a mapping of link settings")
    start_emulator = given.pop("start_emulator", True)
    if not isinstance(start_emulator, bool):
        raise ScenarioError(f"hil.start_emulator: expected true/false, got {start_emulator!r}")
    emu_given = given.pop("emulator", None) or {}
    if not isinstance(emu_given, dict):
        raise ScenarioError("hil.emulator: expected a mapping of fault settings")
    specs = tuple(s for s in BRIDGE_PARAMS if s.name not in HIL_LAUNCHER_SET)
    by_name = {s.name: s for s in specs}
    for key in given:
        if key not in by_name:
            raise ScenarioError(f"hil.{key}: unknown setting (known: start_emulator, emulator, "
                                f"{', '.join(sorted(by_name))})")
    auto_ports = {"udp_bind_port": 0, "device_port": 0} if start_emulator else {}
    bridge: dict[str, Any] = {}
    for spec in specs:
        if spec.name in given:
            if given[spec.name] == 0 and spec.name in auto_ports:
                bridge[spec.name] = 0
            else:
                bridge[spec.name] = _check_value("hil", spec, given[spec.name])
        else:
            bridge[spec.name] = auto_ports.get(spec.name, spec.default)
    for key in ("key_file", "serial_device"):
        if bridge[key] and not Path(bridge[key]).is_absolute():
            bridge[key] = str((path.parent / bridge[key]).resolve())
    if not start_emulator:
        if not bridge["key_file"]:
            raise ScenarioError("hil.key_file: required when connecting to a device "
                                "(start_emulator: false)")
        if bridge["transport"] == "serial" and not bridge["serial_device"]:
            raise ScenarioError("hil.serial_device: required with transport serial")
    if bridge["key_file"]:
        from attitude_hil.protocol import KeyFileError, load_key

        try:
            load_key(bridge["key_file"])
        except KeyFileError as exc:
            raise ScenarioError(f"hil.{exc}") from None
    emulator: dict[str, Any] = {}
    for key, value in emu_given.items():
        if key in HIL_EMULATOR_CHOICES:
            choices = HIL_EMULATOR_CHOICES[key][1]
            if value not in choices:
                raise ScenarioError(f"hil.emulator.{key}: {value!r} is not one of "
                                    f"{', '.join(choices)}")
            continue
        if key not in HIL_EMULATOR_KEYS:
            raise ScenarioError(f"hil.emulator.{key}: unknown setting (known: "
                                f"{', '.join([*HIL_EMULATOR_KEYS, *HIL_EMULATOR_CHOICES])})")
        default, low, high, unit = HIL_EMULATOR_KEYS[key]
        number = emu_given[key] = number_from_text(value, integer=isinstance(default, int))
        if isinstance(number, bool) or not isinstance(number, int | float) or (
                isinstance(default, int) and not isinstance(number, int)):
            raise ScenarioError(f"hil.emulator.{key}: expected a number [{unit}], got {value!r}")
        if not low <= number <= high:
            raise ScenarioError(f"hil.emulator.{key}: {number} is outside [{low}, {high}] {unit}")
    for key, (default, *_rest) in HIL_EMULATOR_KEYS.items():
        emulator[key] = emu_given.get(key, default)
    for key, (choice, _choices) in HIL_EMULATOR_CHOICES.items():
        emulator[key] = emu_given.get(key, choice)
    if emu_given and not start_emulator:
        raise ScenarioError("hil.emulator: given, but start_emulator is false")
    return {"start_emulator": start_emulator, "bridge": bridge, "emulator": emulator}
