"""The ``core`` engine: every trial of every controller flown by one compiled call.

Each trial of a batch is one call of the one trial loop (``engine_kernel.fly``) compiled by
numba (``attitude_common.kernel.jit``): specialized to a built-in law and cached on disk
(``engine_kernel.fly_paper``...), or compiled in this process with a user's KernelLaw
(``compiled_entry``). The law (``attitude_ctrl.registry``: the paper's, its baselines, a
user's) and the plant come from their one source, with the trial's own rate, transport
delay, disturbance, published-set switching, torque limits, noise, filter restarts and
rejections. No trial leaves the compiled path, except one whose plant integrator is the
reference DOP853 (scipy) or whose law has no compiled form (a plain ``ControlLaw``): the
scalar loop (``trial.run_scalar``) flies those, with the same host.

What Python prepares per trial (``prepare``, a ``TrialArgs``): the law's state and
parameters (``trial.controller_law``), the plant's (``plant_kparams``), the reference table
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
from attitude_campaign.trial import (
    TrialConfig,
    TrialResult,
    TrialSpec,
    controller_law,
    failed,
    gyro_noise,
    host_params,
    omega_limit,
    rate_sensor,
    result_from_series,
    run_scalar,
    trial_config,
)
from attitude_common.kernel import COMPILE_OPTIONS, KernelError, compile_timed, jit, numba_reason
from attitude_ctrl import registry
from attitude_ctrl.laws import BUILTIN_LAWS, ControlLaw, KernelLaw, load_law
from attitude_ctrl.metrics import THRESHOLDS, metrics_from_row
from sim_plant.loop import ZERO_TORQUE_B, LoopExecutive, LoopParams
from sim_plant.plant import plant_kparams
from sim_plant.plant_kernel import plant_state0

__all__ = ["KernelError", "compiled_entry", "engine_line", "prepare", "reference_table",
           "result_of", "run_batch", "schedule", "warm"]

#: the settle-time thresholds of the compiled metrics (``metrics.THRESHOLDS``), read-only
THRESHOLDS_ARRAY = np.array(THRESHOLDS, dtype=float)
THRESHOLDS_ARRAY.setflags(write=False)
#: how the compiled trial loop was made ready in this process: {"seconds": s, "source": ...}
COMPILE_INFO: dict[str, Any] = {}
#: law class -> (compiled entry, seconds, source), or the KernelError it failed with;
#: "rates": the compiled reference_rates
_FLY: dict[Any, Any] = {}


def compiled_rates() -> Any:
    """The compiled ``engine_kernel.reference_rates`` (made once per process)."""
    if "rates" not in _FLY:
        _FLY["rates"] = jit(ek.reference_rates)
    return _FLY["rates"]


def _builtin_entry(cls: type[KernelLaw]) -> Any:
    """The cached entry of a built-in law class (``engine_kernel.BUILTIN_ENTRIES``), or None."""
    for name, fn in ek.BUILTIN_ENTRIES.items():
        if BUILTIN_LAWS.get(name) == f"{cls.__module__}:{cls.__qualname__}":
            return fn
    return None


def compiled_entry(cls: type[ControlLaw]) -> tuple[Any, float, str]:
    """The compiled trial loop of a KernelLaw class: (entry, seconds, source), made once per
    process and class.

    A built-in law's entry is the one loop specialized to it (``engine_kernel.fly_paper``...),
    cached on disk; a user's law gets the same loop compiled here with its own kernels
    (``numba.njit``, numba's defaults for the law's functions, not cached: numba would key it
    on the law's name, not its source, so an edited law could load stale code). A two-sample
    trial at rest compiles it (``_tiny_trial``).

    Raises
    ------
    KernelError
        Not a KernelLaw, numba is missing, or the kernels do not compile (the message says
        which law and why).
    """
    if not (isinstance(cls, type) and issubclass(cls, KernelLaw)):
        raise KernelError(f"law {cls!r}: not a KernelLaw, it has no compiled form")
    if cls in _FLY:
        made = _FLY[cls]
        if isinstance(made, KernelError):  # failed once in this process: the same reason
            raise made
        return made  # type: ignore[no-any-return]  # (entry, seconds, source)
    try:
        _FLY[cls] = _compile_entry(cls)
    except KernelError as exc:
        _FLY[cls] = exc
        raise
    return _FLY[cls]  # type: ignore[no-any-return]  # (entry, seconds, source)


def _compile_entry(cls: type[KernelLaw]) -> tuple[Any, float, str]:
    """``compiled_entry``'s work: the entry made and compiled by a two-sample trial."""
    t0 = time.perf_counter()
    builtin = _builtin_entry(cls)
    source = "compiled"
    if builtin is not None:
        from attitude_common.kernel import cache_dir

        fn = jit(builtin)
        if any(cache_dir(builtin).rglob("*.nbi")):
            source = "loaded from the cache"
    try:
        law = cls(None)
    except Exception as exc:  # its defaults are what the compile trial flies
        raise KernelError(f"law {cls.label()}: cannot be built with its default parameters "
                          f"to compile it ({type(exc).__name__}: {exc})") from exc
    try:
        if builtin is None:
            fn = _user_entry(cls)
        fn(_tiny_trial(law))
    except Exception as exc:  # numba's TypingError...: say which law and why
        raise KernelError(f"law {cls.label()}: its kernels cannot be compiled "
                          f"({type(exc).__name__}: {numba_reason(exc)}); every function it "
                          f"calls must be a kernel (docs/controllers.md)") from exc
    return fn, time.perf_counter() - t0, source


def _user_entry(cls: type[KernelLaw]) -> Any:
    """The one loop compiled with a user's law (``compiled_entry``)."""
    import numba

    def njit(fn: Any) -> Any:  # a law's own kernels, numba's defaults (an already-jitted one
        return numba.njit(getattr(fn, "py_func", fn))  # as its Python function)

    jit(ek.nan_estimate, cache=False)  # registers every recorded kernel with numba
    est = njit(cls.estimate) if cls.estimate is not None else ek.nan_estimate
    if cls.engine_update is not None:
        upd = njit(cls.engine_update)
    else:
        law_update = njit(cls.update)
        if "rate" in cls.NEEDS:
            def adapt(st: Any, prm: Any, stamp: Any, q: Any, ref: Any, omega: Any) -> Any:
                return law_update(st, prm, stamp, q, ref[0], ref[1], ref[2], ref[3], omega)
        else:
            def adapt(st: Any, prm: Any, stamp: Any, q: Any, ref: Any, omega: Any) -> Any:
                return law_update(st, prm, stamp, q, ref[0], ref[1], ref[2], ref[3])
        upd = numba.njit(adapt)
    fly = ek.fly

    def fly_law(a: Any) -> Any:
        return fly(upd, est, a)

    return numba.njit(cache=False, **COMPILE_OPTIONS)(fly_law)


def warm(classes: Sequence[type[ControlLaw]] = ()) -> dict[str, Any]:
    """Make the compiled trial loops ready in this process and say how long it took.

    Flies a two-sample trial of each built-in law (which compiles its entry, or loads it
    from the disk cache) and of each KernelLaw of ``classes``, and records ``COMPILE_INFO``:
    ``seconds`` (wall time [s]), ``cache`` (the cache directory of the paper's entry) and
    ``source`` ("compiled" or "loaded from the cache").

    Returns
    -------
    dict
        ``COMPILE_INFO``.

    Raises
    ------
    KernelError
        A kernel cannot be compiled or its cache not written (the message says why).
    """
    from attitude_common.kernel import cache_dir

    todo = [load_law(n) for n in ek.BUILTIN_ENTRIES] + [
        c for c in classes if isinstance(c, type) and issubclass(c, KernelLaw)]
    if COMPILE_INFO and all(c in _FLY for c in todo):
        return COMPILE_INFO
    t0 = time.perf_counter()
    sources = [compiled_entry(c)[2] for c in todo]
    compile_timed(compiled_rates(), np.zeros((2, ek.REF_COLUMNS)))
    COMPILE_INFO.update(seconds=time.perf_counter() - t0 + COMPILE_INFO.get("seconds", 0.0),
                        cache=str(cache_dir(ek.fly_paper)),
                        source="compiled" if "compiled" in sources else "loaded from the cache")
    return COMPILE_INFO


def _tiny_trial(law: KernelLaw) -> ek.TrialArgs:
    """A two-sample trial at rest with ``law`` (the argument types of every real trial)."""
    from sim_plant.plant import PlantParams

    ref = np.zeros((2, ek.REF_COLUMNS))
    ref[:, 0] = 0.1
    return ek.TrialArgs(
        lst=law.state, lprm=law.prm, max_norm2=math.inf, lim=math.inf, gap_ns=law.gap_ns(),
        as_measured=not type(law).CONTINUOUS_SET,
        kst=plant_state0((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), kprm=plant_kparams(PlantParams()),
        n_last=1, period_ns=10_000_000, ref=ref, src=np.array([-1], dtype=np.int64),
        noise=np.zeros((0, 3)), gyro_bias=(0.0, 0.0, 0.0), gyro=np.zeros((0, 3)), w_lim2=100.0,
        e_norm=np.zeros(2), tau_norm=np.zeros(2), rec=np.zeros((0, ek.REC_COLUMNS)),
        thresholds=THRESHOLDS_ARRAY, metrics=np.zeros(len(THRESHOLDS) + 4))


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


def prepare(spec: TrialSpec, cfg: TrialConfig, law: KernelLaw,
            options: Mapping[str, Any] | None, record: bool) -> ek.TrialArgs:
    """The compiled loop's arguments for one trial (module docstring).

    Parameters
    ----------
    spec, cfg : TrialSpec, TrialConfig
        The trial and its resolved configuration.
    law : KernelLaw
        The controller's law for this trial (``trial.controller_law``).
    options : mapping or None
        The engine options (``trial`` module docstring).
    record : bool
        Record the series.

    Returns
    -------
    TrialArgs
    """
    rows = cfg.n_last + 1
    host = host_params(cfg)
    bias: tuple[float, ...] = (0.0, 0.0, 0.0)
    gyro = None
    if "rate" in type(law).NEEDS:
        sensor = rate_sensor(options)
        bias = tuple(sensor.gyro_bias_rad_s)
        gyro = gyro_noise(spec, sensor, rows)
    p = cfg.plant
    return ek.TrialArgs(
        lst=law.state, lprm=law.prm, max_norm2=host.max_norm2, lim=host.limit,
        gap_ns=law.gap_ns(), as_measured=not type(law).CONTINUOUS_SET,
        kst=plant_state0(p.sigma0, p.omega0), kprm=plant_kparams(p),
        n_last=cfg.n_last, period_ns=cfg.period_ns, ref=reference_table(cfg),
        src=schedule(cfg.period_ns, cfg.delay_samples, cfg.n_last), noise=noise_of(cfg),
        gyro_bias=bias, gyro=gyro if gyro is not None else np.zeros((0, 3)),
        w_lim2=omega_limit(options) ** 2, e_norm=np.empty(rows), tau_norm=np.empty(rows),
        rec=np.zeros((rows if record else 0, ek.REC_COLUMNS)), thresholds=THRESHOLDS_ARRAY,
        metrics=np.empty(len(THRESHOLDS) + 4))


def fly(spec: TrialSpec, controller: str, options: Mapping[str, Any] | None = None,
        record: bool = False) -> TrialResult:
    """Trial ``spec`` flown with ``controller`` (``attitude_ctrl.registry``) and the engine
    ``options`` through the compiled loop, its series kept with ``record``; the scalar loop
    for a plain ControlLaw or the reference integrator (DOP853, scipy). Raises for a bad
    trial (``run_batch`` catches). Returns its TrialResult."""
    cfg = trial_config(spec)
    law = controller_law(controller, cfg, options)
    if cfg.plant.integrator != "rk4" or not isinstance(law, KernelLaw):
        return run_scalar(spec, controller, options=options, record=record)
    args = prepare(spec, cfg, law, options, record)
    return result_of(spec, controller, cfg, args, compiled_entry(type(law))[0](args), record)


def result_of(spec: TrialSpec, controller: str, cfg: TrialConfig, args: ek.TrialArgs,
              out: tuple[Any, ...], record: bool) -> TrialResult:
    """The TrialResult of a compiled trial: the loop's arguments ``args`` (``prepare``, its
    arrays now filled) and its return value ``out``; the series with ``record``."""
    n_run, diverged, counts, theta = out
    return series_result(spec, controller, cfg, n_run, diverged, sum(counts[:5]), counts[5],
                         theta, args.e_norm, args.tau_norm, args.rec if record else None,
                         args.metrics)


def series_result(spec: TrialSpec, controller: str, cfg: TrialConfig, n_run: int,  # noqa: PLR0913  a compiled loop's outputs, flat as numba returns them
                  diverged: bool, n_rejected: int, n_restart: int, theta: Any,
                  e_norm: np.ndarray, tau_norm: np.ndarray, rec: np.ndarray | None,
                  row: np.ndarray) -> TrialResult:
    """The TrialResult of the compiled loop (``engine_kernel.fly``):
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
        A controller of ``attitude_ctrl.registry`` (a user's law: its options' ``law``).
    options : mapping, optional
        ``trial`` module docstring (``omega_limit_rad_s``, ``mrp_feedback``,
        ``nominal_inertia_B``, ``law``, ``law_params``).
    record : bool
        Keep per-sample series in each result (tests).
    stats : dict, optional
        Filled with ``engine`` ("compiled" or "plain": a law without the compiled form),
        ``compiled`` (trials the compiled loop flew), ``scalar`` (plain-law and DOP853
        trials) and ``compile`` ({"seconds", "source"} of the law's loop).

    Returns
    -------
    list of TrialResult
        In the order of ``specs``; a trial that raises, or a law that cannot be loaded or
        compiled, is "failed" with the reason, the others go on.
    """
    try:
        cls = registry.lookup(controller, options).law_class()
        compiled = isinstance(cls, type) and issubclass(cls, KernelLaw)
        if compiled:
            _entry, seconds, source = compiled_entry(cls)
            compiled_rates()
    except Exception as exc:
        if stats is not None:
            stats.update(engine="failed", compiled=0, scalar=0, error=str(exc))
        return [failed(s, controller, exc) for s in specs]
    out: list[TrialResult] = []
    for spec in specs:
        try:
            out.append(fly(spec, controller, options, record))
        except Exception as exc:
            out.append(failed(spec, controller, exc))
    if stats is not None:
        ok = [r.status != "failed" for r in out]
        n_scalar = sum(1 for spec, good in zip(specs, ok, strict=True)
                       if good and (not compiled or _is_dop853(spec)))
        stats.update(engine="compiled" if compiled else "plain", scalar=n_scalar,
                     compiled=sum(ok) - n_scalar)
        if compiled:
            stats["compile"] = {"seconds": seconds, "source": source}
    return out


def _is_dop853(spec: TrialSpec) -> bool:
    return str((spec.scenario.get("plant") or {}).get("integrator", "rk4")) != "rk4"


def engine_line(controller: str, options: Mapping[str, Any] | None) -> str:
    """The progress line of a controller's engine: its law compiled here first (a law whose
    kernels do not compile is said here, before any trial), or why the plain engine flies it.

    Parameters
    ----------
    controller : str
        The controller's name in the campaign.
    options : mapping or None
        Its engine options (``campaign.engine_options``).

    Returns
    -------
    str
        One line for the campaign's progress output.
    """
    try:
        cls = registry.lookup(controller, options).law_class()
    except Exception as exc:
        return f"controller {controller}: the law cannot be loaded ({exc}); its trials fail"
    if not issubclass(cls, KernelLaw):
        return (f"controller {controller}: law {cls.label()} has no compiled form (a plain "
                f"ControlLaw): the plain engine, the scalar loop in Python, flies it")
    try:
        _fn, seconds, source = compiled_entry(cls)
    except Exception as exc:
        return f"controller {controller}: {exc}; its trials fail"
    return f"controller {controller}: law {cls.label()} {source} in {seconds:.1f} s"
