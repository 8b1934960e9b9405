"""The ``core`` engine: every trial flown by one compiled call of the kernels.

Each trial of a batch is one call of ``engine_kernel.fly_trial`` compiled by numba
(``attitude_common.kernel.jit``, cached on disk): the paper's law (or a baseline) and the
plant from their one source (``attitude_ctrl.law_kernels``, ``sim_plant.plant_kernel``), with
the trial's own rate, transport delay, disturbance, published-set switching, torque limits,
noise, filter restarts and rejections. No trial leaves the compiled path, except one whose
plant integrator is the reference DOP853 (scipy), flown by the scalar loop
(``trial.run_scalar``) with the same kernels.

What Python prepares per trial (``prepare``): the parameters as kernel tuples (the classes'
own ``paper_params`` / ``plant_kparams`` / ``mrp_feedback_kparams``), the reference table
and the loop schedule (both cached per sample grid: ``reference_table``, with the desired
rates computed once per grid by the compiled ``engine_kernel.reference_rates``, and
``schedule``), and the noise streams from the trial's generators. The metrics are computed in
the compiled loop (``attitude_ctrl.metrics.series_metrics``: the numbers of ``ErrorMetrics``,
the one metric definition of every engine; ``test_campaign_engine`` checks both agree
exactly) and put in the result by ``trial.result_from_series``.

Compilation: the first call in a process loads the compiled code from the cache (about a
second) or compiles it (``warm`` measures which; the campaign prints it before the first
trial). A kernel that cannot be compiled raises ``KernelError``: there is no interpreted
fallback.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from attitude_campaign import engine_kernel as ek
from attitude_campaign.baselines import MrpFeedbackParams, mrp_feedback_kparams
from attitude_campaign.trial import (
    CONTROLLERS,
    TrialConfig,
    TrialResult,
    TrialSpec,
    controller_params_of,
    failed,
    gyro_noise,
    omega_limit,
    result_from_series,
    run_scalar,
    trial_config,
)
from attitude_common.kernel import KernelError, compile_timed, jit
from attitude_common.mrp import theta_from_inertia
from attitude_ctrl.controller import paper_params
from attitude_ctrl.law_kernels import mrp_feedback_state0, paper_state0
from attitude_ctrl.metrics import THRESHOLDS, metrics_from_row
from sim_plant.loop import ZERO_TORQUE_B, LoopExecutive, LoopParams
from sim_plant.plant import plant_kparams
from sim_plant.plant_kernel import plant_state0

__all__ = ["KernelError", "prepare", "reference_table", "result_of", "run_batch", "schedule",
           "warm"]

_FLY: dict[str, Any] = {}  # "fly", "rates": the compiled entry points of this process
#: the settle-time thresholds of the compiled metrics (``metrics.THRESHOLDS``), read-only
THRESHOLDS_ARRAY = np.array(THRESHOLDS, dtype=float)
THRESHOLDS_ARRAY.setflags(write=False)
#: how the compiled trial loop was made ready in this process: {"seconds": s, "source": ...}
COMPILE_INFO: dict[str, Any] = {}


def compiled() -> Any:
    """The compiled ``fly_trial`` (made once per process; compiled at its first call)."""
    if "fly" not in _FLY:
        _FLY["fly"] = jit(ek.fly_trial)
    return _FLY["fly"]


def compiled_rates() -> Any:
    """The compiled ``engine_kernel.reference_rates`` (made once per process)."""
    if "rates" not in _FLY:
        _FLY["rates"] = jit(ek.reference_rates)
    return _FLY["rates"]


def warm() -> dict[str, Any]:
    """Make the compiled trial loop ready in this process and say how long it took.

    Flies a two-sample trial of each law (which compiles the kernel, or loads it from the
    disk cache) and records ``COMPILE_INFO``: ``seconds`` (wall time [s]), ``cache`` (the
    cache directory) and ``source`` ("compiled" or "loaded from the cache").

    Returns
    -------
    dict
        ``COMPILE_INFO``.

    Raises
    ------
    KernelError
        The kernel cannot be compiled or its cache not written (the message says why).
    """
    if COMPILE_INFO:
        return COMPILE_INFO
    from attitude_common.kernel import cache_dir

    fly = compiled()
    where = cache_dir(ek.fly_trial)
    cached = any(where.rglob("*.nbi"))
    t0 = time.perf_counter()
    for law in (ek.LAW_PAPER, ek.LAW_MRP_FEEDBACK):
        args = _tiny_trial(law)
        compile_timed(fly, *args)
    compile_timed(compiled_rates(), np.zeros((2, ek.REF_COLUMNS)))
    COMPILE_INFO.update(seconds=time.perf_counter() - t0, cache=str(where),
                        source="loaded from the cache" if cached else "compiled")
    return COMPILE_INFO


def _tiny_trial(law: int) -> tuple[Any, ...]:
    """Arguments of a two-sample trial at rest (the argument types of every real trial)."""
    from attitude_ctrl.controller import ControllerParams
    from sim_plant.plant import PlantParams

    pprm = paper_params(ControllerParams())
    mprm = mrp_feedback_kparams(MrpFeedbackParams(), np.eye(3))
    kprm = plant_kparams(PlantParams())
    ref = np.zeros((2, ek.REF_COLUMNS))
    ref[:, 0] = 0.1
    return (law, paper_state0(pprm[4]), pprm, mrp_feedback_state0(), mprm, (0.0, 0.0, 0.0),
            (1.0, 1.0, 1.0, 0.0, 0.0, 0.0), math.inf, plant_state0((0.0, 0.0, 0.0),
                                                                   (0.0, 0.0, 0.0)),
            kprm, 1, 10_000_000, ref, np.array([-1], dtype=np.int64), np.zeros((0, 3)),
            np.zeros((0, 3)), 100.0, np.zeros(2), np.zeros(2), np.zeros((0, ek.REC_COLUMNS)),
            THRESHOLDS_ARRAY, np.zeros(len(THRESHOLDS) + 4))


def reference_table(cfg: TrialConfig) -> np.ndarray:
    """q_d, q̇_d, q̈_d, q⃛_d at every stamp n·period_ns of the trial, then the desired rates
    ω_d, ω̇_d, ω̈_d from them (the compiled ``engine_kernel.reference_rates``), read-only;
    cached per (trajectory, period, N): the trials of one grid share one table.

    Parameters
    ----------
    cfg : TrialConfig
        The trial.

    Returns
    -------
    ndarray (N+1, engine_kernel.REF_COLUMNS)
        [-, 1/s, 1/s², 1/s³, rad/s, rad/s², rad/s³].
    """
    return _reference_table(cfg.reference_key, cfg.period_ns, cfg.n_last, cfg.trajectory)


_REF_CACHE: dict[tuple[str, int, int], np.ndarray] = {}
_REF_CACHE_MAX = 16


def _reference_table(key: str, period_ns: int, n_last: int, traj: Any) -> np.ndarray:
    k = (key, period_ns, n_last)
    table = _REF_CACHE.get(k)
    if table is None:
        table = np.empty((n_last + 1, ek.REF_COLUMNS))
        for n in range(n_last + 1):
            s = traj.sample(n * period_ns * 1e-9)
            table[n, 0:3] = s.q_d
            table[n, 3:6] = s.q_d_dot
            table[n, 6:9] = s.q_d_ddot
            table[n, 9:12] = s.q_d_dddot
        compiled_rates()(table)
        table.setflags(write=False)
        if len(_REF_CACHE) >= _REF_CACHE_MAX:
            _REF_CACHE.pop(next(iter(_REF_CACHE)))
        _REF_CACHE[k] = table
    return table


@functools.lru_cache(maxsize=64)
def schedule(period_ns: int, delay_samples: int, n_last: int) -> np.ndarray:
    """Which command acts over each period, as ``LoopExecutive`` decides it (N,) int64.

    The executive is driven as the scalar loop drives it (``command(t_n, command n)``,
    ``advance(t_{n+1})``) with command *tokens* (the sample index) instead of torques; it
    must answer with one piece per period of the full period (no timeout in a campaign).

    Parameters
    ----------
    period_ns : int
        Sample period [ns].
    delay_samples : int
        Transport delay [samples].
    n_last : int
        The last sample's index N.

    Returns
    -------
    ndarray (N,) of int64
        Entry n: the index of the command acting over [t_n, t_{n+1}], −1 for zero torque.
    """
    pieces: list[tuple[Any, float]] = []
    loop = LoopExecutive(LoopParams(period_ns=period_ns, delay_samples=delay_samples),
                         lambda tau, dt: pieces.append((tau, dt)))
    out = np.empty(n_last, dtype=np.int64)
    for n in range(n_last):
        pieces.clear()
        loop.command(n * period_ns, (n, n, n))
        loop.advance((n + 1) * period_ns)
        if len(pieces) != 1 or pieces[0][1] != period_ns * 1e-9:
            raise RuntimeError(f"loop executive: period {n} is not one piece ({pieces})")
        tok = pieces[0][0]
        out[n] = -1 if tok is ZERO_TORQUE_B else int(tok[0])
    out.setflags(write=False)
    return out


def prepare(spec: TrialSpec, cfg: TrialConfig, controller: str,
            options: Mapping[str, Any] | None, record: bool) -> tuple[Any, ...]:
    """``fly_trial``'s arguments for one trial (module docstring).

    Parameters
    ----------
    spec, cfg : TrialSpec, TrialConfig
        The trial and its resolved configuration.
    controller : str
        One of ``trial.CONTROLLERS``.
    options : mapping or None
        The engine options (``trial`` module docstring).
    record : bool
        Record the series.

    Returns
    -------
    tuple
        The arguments, in ``fly_trial``'s order.
    """
    rows = cfg.n_last + 1
    J_B = cfg.plant.J_B
    if controller == "mrp_feedback":
        mp = MrpFeedbackParams.from_mapping((options or {}).get("mrp_feedback"))
        mprm = mrp_feedback_kparams(mp, J_B)
        pprm = paper_params(cfg.controller)
        law = ek.LAW_MRP_FEEDBACK
        bias = tuple(mp.gyro_bias_rad_s)
        theta_mrp = tuple(float(x) for x in theta_from_inertia(np.array(mprm[4]).reshape(3, 3)))
        gyro = gyro_noise(spec, mp, rows)
    else:
        mprm = _unused_mrp_kparams()
        pprm = paper_params(controller_params_of(controller, cfg, options))
        law = ek.LAW_PAPER
        bias = (0.0, 0.0, 0.0)
        theta_mrp = pprm[4]
        gyro = None
    p = cfg.plant
    noise = noise_of(cfg)
    return (law, paper_state0(pprm[4]), pprm, mrp_feedback_state0(), mprm, bias, theta_mrp,
            cfg.max_attitude_norm ** 2, plant_state0(p.sigma0, p.omega0), plant_kparams(p),
            cfg.n_last, cfg.period_ns, reference_table(cfg),
            schedule(cfg.period_ns, cfg.delay_samples, cfg.n_last), noise,
            gyro if gyro is not None else np.zeros((0, 3)), omega_limit(options) ** 2,
            np.empty(rows), np.empty(rows),
            np.zeros((rows if record else 0, ek.REC_COLUMNS)), THRESHOLDS_ARRAY,
            np.empty(len(THRESHOLDS) + 4))


@functools.lru_cache(maxsize=1)
def _unused_mrp_kparams() -> tuple[Any, ...]:
    """A valid mrp_feedback parameter tuple for a paper-law trial (which does not read it)."""
    return mrp_feedback_kparams(MrpFeedbackParams(), np.eye(3))


def fly(spec: TrialSpec, controller: str, options: Mapping[str, Any] | None = None,
        record: bool = False) -> TrialResult:
    """Trial ``spec`` flown with ``controller`` (one of ``trial.CONTROLLERS``) and the engine
    ``options`` through the compiled loop, its series kept with ``record``; raises for a bad
    trial (``run_batch`` catches). Returns its TrialResult."""
    cfg = trial_config(spec)
    if cfg.plant.integrator != "rk4":  # the reference integrator is scipy's: scalar loop
        return run_scalar(spec, controller, options=options, record=record)
    args = prepare(spec, cfg, controller, options, record)
    return result_of(spec, controller, cfg, args, compiled()(*args), record)


def result_of(spec: TrialSpec, controller: str, cfg: TrialConfig, args: tuple[Any, ...],
              out: tuple[Any, ...], record: bool) -> TrialResult:
    """The TrialResult of a compiled trial: ``fly_trial``'s arguments ``args`` (``prepare``,
    its arrays now filled) and its return value ``out``; the series with ``record``."""
    n_run, diverged, n_meas, n_ref, n_stamp, n_out, n_restart, theta = out
    return series_result(spec, controller, cfg, n_run, diverged,
                         n_meas + n_ref + n_stamp + n_out, n_restart, theta,
                         args[17], args[18], args[19] if record else None, args[21])


def series_result(spec: TrialSpec, controller: str, cfg: TrialConfig, n_run: int,  # noqa: PLR0913  a compiled loop's outputs, flat as numba returns them
                  diverged: bool, n_rejected: int, n_restart: int, theta: Any,
                  e_norm: np.ndarray, tau_norm: np.ndarray, rec: np.ndarray | None,
                  row: np.ndarray) -> TrialResult:
    """The TrialResult of any compiled loop (``fly_trial``, ``engine_hosted.fly_hosted``):
    its samples flown, outcome, counters and final θ̂, its |e| and |τ|, its metrics row and,
    when recorded, its record array (``engine_kernel.REC_COLUMNS``)."""
    t = (np.arange(n_run, dtype=np.int64) * cfg.period_ns) * 1e-9
    res = result_from_series(spec, controller, t, e=None, tau_B=None,
                             theta_hat=np.array(theta), n_rejected=n_rejected,
                             filter_restarts=n_restart,
                             status="diverged" if diverged else "ok",
                             e_norm=e_norm[:n_run], tau_norm=tau_norm[:n_run],
                             metrics=metrics_from_row(row))
    if rec is not None:
        r = rec[:n_run]
        res.series = {"t_s": t, "e": r[:, 0:3].copy(), "tau_B": r[:, 3:6].copy(),
                      "theta_hat": r[:, 6:12].copy(), "sigma_BN": r[:, 12:15].copy(),
                      "omega_BN_B": r[:, 15:18].copy()}
    return res


def noise_of(cfg: TrialConfig) -> np.ndarray:
    """The MRP noise of every published sample of the trial (N+1, 3) [-], from its plant's
    noise seed as the scalar plant draws it; (0, 3) without noise."""
    p = cfg.plant
    rows = cfg.n_last + 1
    return (np.random.default_rng(int(p.noise_seed)).normal(0.0, p.noise_std, (rows, 3))
            if p.noise_std > 0.0 else np.zeros((0, 3)))


def run_batch(specs: Sequence[TrialSpec], controller: str, *,
              options: Mapping[str, Any] | None = None, record: bool = False,
              stats: dict[str, Any] | None = None) -> list[TrialResult]:
    """Fly a batch of trials with one controller, one compiled call each.

    Parameters
    ----------
    specs : sequence of TrialSpec
        The trials (any mix of rates, delays, disturbances...).
    controller : str
        One of ``trial.CONTROLLERS``.
    options : mapping, optional
        ``trial`` module docstring (``omega_limit_rad_s``, ``mrp_feedback``,
        ``nominal_inertia_B``).
    record : bool
        Keep per-sample series in each result (tests).
    stats : dict, optional
        Filled with ``compiled`` (trials the compiled loop flew), ``scalar`` (DOP853
        trials) and ``compile`` (``COMPILE_INFO``).

    Returns
    -------
    list of TrialResult
        In the order of ``specs``; a trial that raises is "failed", the others go on.

    Raises
    ------
    KernelError
        The compiled loop cannot be made (never a silent fallback).
    """
    if controller not in CONTROLLERS:
        err = ValueError(f"controller: {controller!r} is not one of {', '.join(CONTROLLERS)}")
        return [failed(s, controller, err) for s in specs]
    info = warm()
    out: list[TrialResult] = []
    n_scalar = 0
    for spec in specs:
        try:
            r = fly(spec, controller, options, record)
        except KernelError:
            raise
        except Exception as exc:
            r = failed(spec, controller, exc)
        out.append(r)
    if stats is not None:
        for spec, r in zip(specs, out, strict=True):
            if r.status != "failed" and _is_dop853(spec):
                n_scalar += 1
        stats.update(compiled=sum(1 for r in out if r.status != "failed") - n_scalar,
                     scalar=n_scalar, compile=dict(info))
    return out


def _is_dop853(spec: TrialSpec) -> bool:
    return str((spec.scenario.get("plant") or {}).get("integrator", "rk4")) != "rk4"
