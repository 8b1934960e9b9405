"""One campaign trial: its spec (the dispersed scenario), its result, and the scalar engine.

``make_trial`` draws a trial's dispersions (``dispersions.trial_rng(seed, index)``) into a
copy of the base scenario's raw mapping and checks the result with the scenario loader's
own checks (``launch_scripts.scenario.resolve``, what ``load`` runs on a file's
mapping), so a trial is a scenario the stack could fly.
When the scenario has measurement noise (``plant.noise_std`` > 0) and ``plant.noise_seed``
is not dispersed, each trial gets its own noise seed from its seed sequence (recorded under
``plant.noise_seed``), so trials do not share one noise sequence.

``run_scalar`` is the reference engine: the stack's scalar in-process loop, built from its
pieces (the one host ``laws.HostedController``, ``RigidBodyPlant``, ``LoopExecutive``) as
``sim_plant.closed_loop.run_sampled`` assembles them; the controller's input rule (a sample
with a non-finite q or |q| > ``controller.max_attitude_norm`` is answered with the last
torque, untouched state, and counted) is the core's own (``law_kernels.check_measurement``).
Samples n = 0..N, N = round(duration_s·rate_hz), stamped n·round(1e9/rate_hz) ns; virtual
time whatever the scenario's mode. The compiled core engine (``batch.run_batch``) runs the
same kernels in the same order and gives the same numbers.

Trial outcome (both engines): after the controller answers sample n, a non-finite true rate
or torque, or |ω_BN_B| > ``omega_limit_rad_s`` (options, default 10 rad/s), stops the trial
there: status "diverged", metrics over the samples flown. An exception: status "failed"
with its error text. Metrics: ``attitude_ctrl.metrics`` (the names of summary.json) on e
judged by the truth (``attitude_ctrl.metrics.truth_error``: q_d − the true σ_BN in its set
nearer q_d, whatever the controller believes; its own e is in the recorded series) and the
commanded τ, plus
``theta_hat_final`` (a mapping J11..J23 as in summary.json; not for a law that does not
adapt), ``filter_restarts``,
``rejections`` (samples the node or the core rejected), ``samples`` and ``t_end_s``.

Options (``options`` mapping of both engines): ``omega_limit_rad_s`` [rad/s];
``mrp_feedback``: a mapping of ``attitude_ctrl.mrp_feedback.MrpFeedbackParams`` fields;
``nominal_inertia_B``: the inertia ``nominal_inertia`` holds θ̂ at (9 values [kg·m²]; the
campaign sets it from the base scenario's ``plant.J_B``); ``block``: accepted and ignored
(the batch engine's metrics block of earlier versions).
"""

from __future__ import annotations

import copy
import json
import math
import traceback
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from attitude_campaign.dispersions import (
    Dispersion,
    DispersionError,
    set_scenario_key,
    trial_rng,
)
from attitude_common.mrp import THETA_ORDER, theta_from_inertia
from attitude_common.numeric import number_from_text
from attitude_ctrl import registry
from attitude_ctrl.controller import ControllerParams
from attitude_ctrl.laws import ControlLaw, HostedController, HostParams, make_law
from attitude_ctrl.metrics import ErrorMetrics, truth_error
from attitude_ctrl.mrp_feedback import MrpFeedbackParams
from attitude_ctrl.reference import Trajectory
from sim_plant.loop import LoopExecutive, LoopParams
from sim_plant.plant import PlantParams, RigidBodyPlant

__all__ = [
    "CONTROLLERS",
    "DEFAULT_OMEGA_LIMIT_RAD_S",
    "TrialConfig",
    "TrialResult",
    "TrialSpec",
    "draw",
    "make_trial",
    "result_from_series",
    "run_scalar",
    "trial_config",
]

#: the built-in controllers (``attitude_ctrl.registry``)
CONTROLLERS: tuple[str, ...] = registry.names()
DEFAULT_OMEGA_LIMIT_RAD_S = 10.0


@dataclass(frozen=True)
class TrialSpec:
    """One trial: its index, the campaign seed, the scenario it flies and what was drawn.

    Attributes
    ----------
    index : int
        Trial index (>= 0).
    seed : int
        Campaign seed.
    scenario : mapping
        The base scenario's raw mapping with the dispersed values set (a valid scenario).
    dispersed : mapping
        Every dispersed value as used, under its dotted scenario key (JSON-able).
    """

    index: int
    seed: int
    scenario: Mapping[str, Any]
    dispersed: Mapping[str, Any]
    #: the scenario as resolved when ``make_trial`` checked it (``launch_scripts.scenario.
    #: resolve``): the engines fly this very object (``trial_config``); None when unchecked
    resolved: Any = field(default=None, compare=False, repr=False)


@dataclass
class TrialResult:
    """The outcome of one (trial, controller).

    Attributes
    ----------
    index : int
        Trial index.
    controller : str
        One of CONTROLLERS.
    status : str
        "ok" | "diverged" | "failed".
    metrics : dict
        Module docstring; empty for a failed trial.
    e_norm_1hz : list of float
        |e| [-] at the first sample at or after each whole second.
    error : str or None
        The exception of a failed trial.
    series : dict or None
        With ``record=True``: per-sample "t_s" (n,), "e" (n, 3), "tau_B" (n, 3),
        "theta_hat" (n, 6), "sigma_BN" (n, 3) and "omega_BN_B" (n, 3) (true state).
    """

    index: int
    controller: str
    status: str
    metrics: dict[str, Any]
    e_norm_1hz: list[float]
    error: str | None = None
    series: dict[str, np.ndarray] | None = None


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return [_jsonable(x) for x in value.tolist()]
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, list | tuple):
        return [_jsonable(x) for x in value]
    return value


def _set_key(scenario: dict[str, Any], key: str, value: Any) -> None:
    set_scenario_key(scenario, key, value, DispersionError)


def validate_scenario(scenario: Mapping[str, Any]) -> Any:
    """The scenario loader's checks on a raw mapping (``launch_scripts.scenario.resolve``,
    what ``load`` runs after reading the file; no file or YAML round trip); returns its
    Scenario, raises its ScenarioError (naming the key)."""
    from launch_scripts import scenario as scenario_mod

    return scenario_mod.resolve(_jsonable(dict(scenario)), "trial")


def draw(dispersions: Sequence[Dispersion], seed: int, index: int) -> dict[str, Any]:
    """Trial ``index``'s dispersed values (JSON-able), under their keys in draw order: what
    ``make_trial`` sets (without the per-trial noise seed). About 0.1 ms; the coordinator
    uses it to order trials by rate before batching.

    Parameters
    ----------
    dispersions : sequence of Dispersion
        Drawn in order from ``trial_rng(seed, index)``.
    seed, index : int
        Campaign seed and trial index (>= 0).

    Returns
    -------
    dict
        Scenario key -> value as used.
    """
    rng = trial_rng(int(seed), int(index))
    return {d.key: _jsonable(d.sample(rng)) for d in dispersions}


def make_trial(base: Mapping[str, Any], dispersions: Sequence[Dispersion], seed: int,
               index: int, *, validate: bool = True) -> TrialSpec:
    """Trial ``index`` of a campaign: the base scenario with every dispersion drawn.

    Parameters
    ----------
    base : mapping
        The base scenario's raw mapping (as read from its YAML file).
    dispersions : sequence of Dispersion
        Drawn in order from ``trial_rng(seed, index)``.
    seed, index : int
        Campaign seed and trial index (>= 0).
    validate : bool
        Check the trial scenario with the scenario loader's checks (``validate_scenario``,
        about 0.3 ms); False only for a spec already checked once.

    Returns
    -------
    TrialSpec

    Raises
    ------
    DispersionError
        An unknown key, or a drawn value the scenario refuses (message names the key).
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise DispersionError(f"seed: must be an integer >= 0, got {seed!r}")
    if isinstance(index, bool) or not isinstance(index, int | np.integer) or index < 0:
        raise DispersionError(f"index: must be an integer >= 0, got {index!r}")
    scenario: dict[str, Any] = copy.deepcopy(dict(base))
    dispersed = draw(dispersions, int(seed), int(index))
    for key, value in dispersed.items():
        _set_key(scenario, key, value)
    plant = scenario.get("plant") or {}
    noise = number_from_text(plant.get("noise_std", 0.0)) if isinstance(plant, dict) else 0.0
    if "plant.noise_seed" not in dispersed and isinstance(noise, int | float) and noise > 0:
        ss = np.random.SeedSequence(int(seed), spawn_key=(int(index), 1))
        noise_seed = int(ss.generate_state(1)[0] & 0x7FFFFFFF)
        _set_key(scenario, "plant.noise_seed", noise_seed)
        dispersed["plant.noise_seed"] = noise_seed
    resolved = None
    if validate:
        try:
            resolved = validate_scenario(scenario)
        except ValueError as exc:
            raise DispersionError(f"trial {index}: {exc}") from None
    return TrialSpec(int(index), int(seed), scenario, dispersed, resolved)


# -- resolution of a (validated) trial scenario ---------------------------------------------


@dataclass(frozen=True, eq=False)
class TrialConfig:
    """What the engines need from a trial scenario (node defaults filled in)."""

    rate_hz: float  #: sample rate [Hz]
    period_ns: int  #: round(1e9 / rate_hz) [ns]
    n_last: int  #: the last sample's index N = round(duration_s · rate_hz)
    delay_samples: int  #: transport delay [samples]
    controller: ControllerParams
    plant: PlantParams
    trajectory: Trajectory
    reference_key: str  #: the reference section as canonical JSON (batch grouping)
    max_attitude_norm: float  #: the controller node's input bound [-]
    #: the scenario's controller section as the node reads it (the law's parameters)
    controller_values: Mapping[str, Any] = field(default_factory=dict)


def trial_config(trial: TrialSpec | Mapping[str, Any]) -> TrialConfig:
    """What the engines need of a trial, from its scenario as the scenario resolver resolved
    it (``launch_scripts.scenario.resolve``: the very object the launcher would run; the
    one ``make_trial`` kept, else resolved here).

    Parameters
    ----------
    trial : TrialSpec or mapping
        The trial, or a trial scenario's raw mapping (``TrialSpec.scenario``).

    Returns
    -------
    TrialConfig

    Raises
    ------
    ScenarioError
        The scenario does not resolve (names the key).
    """
    # the rclpy-free parameter modules (the nodes declare these specs): a Dask worker never
    # imports rclpy
    from attitude_ctrl.node_params import controller_params

    sc = trial.resolved if isinstance(trial, TrialSpec) else None
    if sc is None:
        sc = validate_scenario(trial.scenario if isinstance(trial, TrialSpec) else trial)
    ctrl = sc.params_for("controller")
    ref = sc.params_for("reference")
    rate, duration = float(sc.rate_hz), float(sc.duration_s)
    key = json.dumps({"trajectory": ref["trajectory"], "params": sc.trajectory_params},
                     sort_keys=True)
    return TrialConfig(rate_hz=rate, period_ns=round(1e9 / rate), n_last=round(duration * rate),
                       delay_samples=int(sc.transport_delay_samples),
                       controller=controller_params(ctrl),
                       plant=sc.plant_params, trajectory=sc.trajectory,
                       reference_key=key, max_attitude_norm=float(ctrl["max_attitude_norm"]),
                       controller_values=ctrl)


def omega_limit(options: Mapping[str, Any] | None) -> float:
    """The runaway-rate bound [rad/s] of ``options``."""
    lim = float((options or {}).get("omega_limit_rad_s", DEFAULT_OMEGA_LIMIT_RAD_S))
    if not lim > 0:
        raise ValueError("omega_limit_rad_s: must be > 0")
    return lim


def theta_dict(theta: np.ndarray) -> dict[str, float]:
    """θ̂ as summary.json writes it: {J11: .., ..., J23: ..} [kg·m²]."""
    return dict(zip(THETA_ORDER, (float(x) for x in theta), strict=True))


def gyro_rng(spec: TrialSpec) -> np.random.Generator:
    """The generator of the rate sensor's noise for this trial (a law that needs a rate)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(
        spec.seed, spawn_key=(spec.index, 2))))


def rate_sensor(options: Mapping[str, Any] | None) -> MrpFeedbackParams:
    """The rate sensor of a law that needs a rate: the gyro noise and bias
    (``MrpFeedbackParams``' ``gyro_*`` fields) of the options' ``rate_sensor`` mapping (a
    law given by ``law:``), else of their ``mrp_feedback`` mapping (the built-in entry's
    options, its gains beside)."""
    opts = options or {}
    return MrpFeedbackParams.from_mapping(opts.get("rate_sensor") or opts.get("mrp_feedback"))


def gyro_noise(spec: TrialSpec, params: MrpFeedbackParams, rows: int) -> np.ndarray | None:
    """The rate sensor's noise at every sample (rows, 3) [rad/s], one draw per sample from
    ``gyro_rng``; None without noise."""
    if params.gyro_noise_std_rad_s <= 0:
        return None
    return gyro_rng(spec).normal(0.0, params.gyro_noise_std_rad_s, (rows, 3))


def controller_law(controller: str, cfg: TrialConfig, options: Mapping[str, Any] | None
                   ) -> ControlLaw:
    """The law ``controller`` flies this trial with (``attitude_ctrl.registry``).

    The law's parameters, each step over the one before (``stack_engine.trial_scenario``
    builds the stack's controller section by the same rule):

    1. the trial scenario's controller section, as the controller node reads it (the paper's
       law and the controllers on it); none for a law whose parameters are its options
       (``Controller.law_options``: filtered_pd, a user's law);
    2. the inputs the entry needs from the trial: ``theta_true`` (θ̂(0) = θ of the plant's
       J_B), ``nominal_inertia`` (θ̂(0) = θ of the options' ``nominal_inertia_B``),
       ``inertia`` (mrp_feedback's gains of the options' ``mrp_feedback``, [I] = the plant's
       J_B unless given);
    3. the options' ``law_params``;
    4. the entry's fixed parameters (adaptation off).

    Raises
    ------
    ValueError
        An unknown controller, a missing input, or a parameter the law refuses (LawError).
    """
    entry = registry.lookup(controller, options)
    cls = entry.law_class()
    names = {s.name for s in cls.PARAMS}
    params: dict[str, Any] = {} if entry.law_options else {
        k: v for k, v in cfg.controller_values.items() if k in names}
    if "theta_true" in entry.inputs:
        params["theta_hat0"] = _theta_of(cfg.plant.J_B)
    if "nominal_inertia" in entry.inputs:
        J = (options or {}).get("nominal_inertia_B")
        if J is None:
            raise ValueError(f"{controller}: needs the nominal inertia (option "
                             f"nominal_inertia_B; a campaign takes the base scenario's)")
        params["theta_hat0"] = _theta_of(J)
    if "inertia" in entry.inputs:
        params.update(rate_sensor(options).law_params(cfg.plant.J_B))
    params.update((options or {}).get("law_params") or {})
    params.update(entry.fixed)
    return make_law(cls, params)


def _theta_of(J_B: Any) -> list[float]:
    return [float(x) for x in theta_from_inertia(np.asarray(J_B, dtype=float).reshape(3, 3))]


def host_params(cfg: TrialConfig) -> HostParams:
    """The host's settings of a trial: its input bound and torque limit (its controller
    section)."""
    return HostParams(max_attitude_norm=cfg.max_attitude_norm,
                      torque_limit_N_m=cfg.controller.torque_limit_N_m)


def failed(spec: TrialSpec, controller: str, exc: BaseException) -> TrialResult:
    """The result of a trial that raised."""
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" ({tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno})" if tb else ""
    return TrialResult(spec.index, controller, "failed", {}, [],
                       error=f"{type(exc).__name__}: {exc}{where}")


def run_scalar(spec: TrialSpec, controller: str, *, options: Mapping[str, Any] | None = None,
               record: bool = False) -> TrialResult:
    """Fly one trial with one controller in the scalar in-process loop (the reference).

    Parameters
    ----------
    spec : TrialSpec
        The trial.
    controller : str
        One of CONTROLLERS.
    options : mapping, optional
        Module docstring.
    record : bool
        Keep the per-sample series in ``TrialResult.series``.

    Returns
    -------
    TrialResult
        Status "ok", "diverged" or "failed" (never raises for a bad trial).
    """
    try:
        return _run_scalar(spec, controller, options, record)
    except Exception as exc:
        return failed(spec, controller, exc)


def _run_scalar(spec: TrialSpec, controller: str, options: Mapping[str, Any] | None,
                record: bool) -> TrialResult:
    cfg = trial_config(spec)
    w_lim2 = omega_limit(options) ** 2
    plant = RigidBodyPlant(cfg.plant)
    n_last = cfg.n_last
    rows = n_last + 1
    ctrl = HostedController(controller_law(controller, cfg, options), host_params(cfg))
    gyro = bias = None
    if ctrl.needs_rate:
        sensor = rate_sensor(options)
        bias = sensor.gyro_bias_rad_s
        gyro = gyro_noise(spec, sensor, rows)
    loop = LoopExecutive(LoopParams(period_ns=cfg.period_ns, delay_samples=cfg.delay_samples),
                         plant.step)
    t = (np.arange(rows, dtype=np.int64) * cfg.period_ns) * 1e-9
    e_n = np.full(rows, np.nan)
    tau_n = np.full(rows, np.nan)
    rec = {name: np.full((rows, m), np.nan) for name, m in
           (("e", 3), ("tau_B", 3), ("theta_hat", 6), ("sigma_BN", 3), ("omega_BN_B", 3))} \
        if record else {}
    theta = ctrl.theta_hat
    status = "ok"
    n = 0
    traj = cfg.trajectory
    for n in range(rows):
        stamp = n * cfg.period_ns
        ref = traj.sample(stamp * 1e-9)
        q = plant.measurement()
        omega = None
        if bias is not None:  # the rate sensor: true rate, bias, noise (engine_kernel's)
            w0, w1, w2 = plant.omega_BN_B.tolist()
            g = gyro[n] if gyro is not None else (0.0, 0.0, 0.0)
            omega = ((w0 + bias[0]) + g[0], (w1 + bias[1]) + g[1], (w2 + bias[2]) + g[2])
        tau, tel = ctrl.step(stamp, q, ref, omega_BN_B=omega)
        e = tel.e
        theta = tel.theta_hat
        loop.command(stamp, tau)
        e0, e1, e2 = truth_error(ref.q_d, plant.sigma_BN)  # the controller's own e: recorded
        t0, t1, t2 = tau.tolist()
        e_n[n] = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        tau_n[n] = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        w0, w1, w2 = w = plant.omega_BN_B.tolist()
        if record:
            rec["e"][n] = e
            rec["tau_B"][n] = tau
            rec["theta_hat"][n] = theta
            rec["sigma_BN"][n] = plant.sigma_BN
            rec["omega_BN_B"][n] = w
        if not (w0 * w0 + w1 * w1 + w2 * w2 <= w_lim2 and math.isfinite(tau_n[n])):
            status = "diverged"
            break
        if n == n_last:
            break
        loop.advance(stamp + cfg.period_ns)
    n_run = n + 1
    res = result_from_series(spec, controller, t[:n_run], e=None, tau_B=None,
                             theta_hat=theta, n_rejected=ctrl.n_rejected + ctrl.n_stale,
                             filter_restarts=ctrl.n_restarts, status=status,
                             e_norm=e_n[:n_run], tau_norm=tau_n[:n_run])
    if record:
        res.series = {"t_s": t[:n_run].copy(), **{k: v[:n_run].copy() for k, v in rec.items()}}
    return res


def result_from_series(spec: TrialSpec, controller: str, t_s: np.ndarray,  # noqa: PLR0913  every engine's one metric path: any engine's series and counts
                       e: np.ndarray | None, tau_B: np.ndarray | None, theta_hat: np.ndarray,
                       n_rejected: int = 0, *, filter_restarts: int = 0, status: str = "ok",
                       e_norm: np.ndarray | None = None,
                       tau_norm: np.ndarray | None = None,
                       metrics: Mapping[str, float | None] | None = None) -> TrialResult:
    """A TrialResult from a trial's per-sample series (any engine: the one metric path).

    Parameters
    ----------
    spec : TrialSpec
        The trial.
    controller : str
        The controller flown.
    t_s : ndarray (n,)
        Sample times from the first sample [s] (whole ns, as stamps give them).
    e, tau_B : ndarray (n, 3), or None with ``e_norm`` / ``tau_norm``
        e [-] (by the truth, ``attitude_ctrl.metrics.truth_error``) and commanded τ [N·m] at
        each sample.
    theta_hat : ndarray (6,) or (n, 6)
        The final (or per-sample) θ̂ [kg·m²].
    n_rejected : int
        Samples rejected (node and core).
    filter_restarts : int
        Filter restarts after a gap.
    status : str
        "ok" or "diverged".
    e_norm, tau_norm : ndarray (n,), optional
        |e| and |τ| when already computed.
    metrics : mapping, optional
        The ``ErrorMetrics`` metrics of these series when already computed (the compiled
        engine's ``metrics.series_metrics``: the same numbers), as ``run_result`` gives them.

    Returns
    -------
    TrialResult
    """
    t = np.asarray(t_s, dtype=float)
    en = np.linalg.norm(np.asarray(e, dtype=float), axis=1) if e_norm is None else e_norm
    tn = np.linalg.norm(np.asarray(tau_B, dtype=float), axis=1) if tau_norm is None \
        else tau_norm
    if metrics is None:
        acc = ErrorMetrics(1)
        acc.update(t, en[:, None], tn[:, None])
        metrics = acc.run_result(0)
    out: dict[str, Any] = dict(metrics)
    th = np.asarray(theta_hat, dtype=float)
    th = th[-1] if th.ndim == 2 else th
    if not np.isnan(th).all():  # a law that does not adapt has no θ̂ to report
        out["theta_hat_final"] = theta_dict(th)
    out.update(filter_restarts=int(filter_restarts),
                   rejections=int(n_rejected), samples=len(t),
                   t_end_s=float(t[-1]) if len(t) else 0.0)
    return TrialResult(spec.index, controller, status, out, decimate_1hz(t, en))


def decimate_1hz(t_s: np.ndarray, values: np.ndarray) -> list[float]:
    """``values`` at the first sample at or after each whole second of ``t_s`` [s]."""
    if len(t_s) == 0:
        return []
    stamps = np.round(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64)
    j = np.arange(int(stamps[-1] // 1_000_000_000) + 1, dtype=np.int64) * 1_000_000_000
    k = np.searchsorted(stamps, j, side="left")
    return [float(values[i]) for i in k if i < len(values)]
