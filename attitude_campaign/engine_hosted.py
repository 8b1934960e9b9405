"""Campaign engines for hosted laws (``attitude_ctrl.laws``): compiled for a KernelLaw, plain
for any other law.

``fly_hosted`` is the campaign's sampled loop with a hosted law: the host's stages
(``attitude_ctrl.host_kernels``) around the law's ``update``, the plant from
``sim_plant.plant_kernel``, in the order of the scalar loop (``trial.run_scalar`` with
``HostedController``), so a KernelLaw's numbers are the scalar loop's. The law's ``update``
and ``estimate`` are compiled with numba from the law's own source and passed in as
first-class functions; the loop itself is compiled once (``attitude_common.kernel.jit``).

A law without the compiled form (a plain ``ControlLaw``) is flown by the scalar loop, trial
by trial (``stats["engine"]`` says which). A law whose kernels do not compile fails its
trials with numba's reason (``KernelError``), never silently falling back.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from attitude_campaign.engine_kernel import (
    REC_COLUMNS,
    after_answer,
    finish,
    first_sample,
    ref_row,
    tally,
)
from attitude_common.kernel import KernelError, entry, jit, kernel, numba_reason
from attitude_ctrl.host_kernels import host_accept, host_input, host_output, host_state0
from attitude_ctrl.law_kernels import (
    CODE_PASS,
)
from attitude_ctrl.laws import ControlLaw, KernelLaw, make_law

__all__ = ["REC_COLUMNS", "compiled_law", "fly_hosted", "nan_estimate"]

@kernel
def nan_estimate(st: tuple) -> tuple:
    """θ̂ of a law that does not adapt: NaN (6)."""
    return (math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)


@entry
def fly_hosted(update: Any, estimate: Any, lst: tuple, lprm: tuple, max_norm2: float,
               lim: float, kst: tuple, kprm: tuple, n_last: int, period_ns: int,
               ref: np.ndarray, src: np.ndarray, noise: np.ndarray, w_lim2: float,
               e_norm: np.ndarray, tau_norm: np.ndarray, rec: np.ndarray,
               thresholds: np.ndarray, metrics: np.ndarray) -> tuple:
    """Fly one trial with a hosted law (module docstring).

    Parameters
    ----------
    update, estimate : compiled functions
        The law's ``update`` and ``estimate`` (``nan_estimate`` for a law that does not
        adapt).
    lst, lprm : tuple
        The law's initial state and parameter tuple.
    max_norm2 : float
        max_attitude_norm² [-].
    lim : float
        Per-axis torque limit [N·m] (inf: none).
    kst, kprm, n_last, period_ns, ref, src, noise, w_lim2, e_norm, tau_norm, rec, \
    thresholds, metrics
        As ``engine_kernel.fly_trial``'s (the plant, the sample grid, its reference table
        and schedule, the noise, the runaway bound, and the arrays filled).

    Returns
    -------
    tuple
        (samples flown, diverged, measurement, reference, stamp and output rejections,
        final θ̂ (6 floats) [kg·m²]).
    """
    hist = np.zeros((n_last + 1, 3))
    kst, q = first_sample(kst, kprm, noise)
    hst = host_state0()
    tau = (0.0, 0.0, 0.0)
    e = (0.0, 0.0, 0.0)
    theta = estimate(lst)
    counts = (0, 0, 0, 0, 0)  # engine_kernel.tally's
    diverged = False
    n = 0
    for n in range(n_last + 1):
        stamp = n * period_ns
        r0, r1, r2, r3 = ref_row(ref, n)
        code, qv, shadowed = host_input(hst, max_norm2, stamp, q, r0, r1, r2, r3, False)
        if code == CODE_PASS:
            st, raw = update(lst, lprm, stamp, qv, r0, r1, r2, r3)
            code, out, _sat = host_output(raw, lim)
            if code == CODE_PASS:
                lst = st
                hst, _status = host_accept(hst, stamp, qv, shadowed)
                tau = out
                e = (r0[0] - qv[0], r0[1] - qv[1], r0[2] - qv[2])
                theta = estimate(lst)
        counts = tally(code, counts)
        stop, diverged, kst, q = after_answer(n, n_last, r0, e, tau, theta, kst, kprm, hist,
                                              src, noise, period_ns, w_lim2, e_norm,
                                              tau_norm, rec)
        if stop:
            break
    m = finish(n, period_ns, e_norm, tau_norm, thresholds, metrics)
    return m, diverged, counts[0], counts[1], counts[2], counts[3], theta


_COMPILED: dict[Any, Any] = {}


def compiled_law(cls: type[ControlLaw]) -> tuple[Any, Any, Any, float]:
    """(compiled loop, compiled update, compiled estimate, compile seconds) of a KernelLaw,
    made and compiled once per process and class (a two-sample trial at rest compiles it:
    ``_tiny_trial``). Not cached on disk: the loop takes the law's functions as arguments
    (``attitude_common.kernel.jit``, ``cache=False``), so an edited law is never stale.

    Raises
    ------
    KernelError
        Not a KernelLaw, numba is missing, or the law's kernels do not compile (the message
        says which and why).
    """
    if not (isinstance(cls, type) and issubclass(cls, KernelLaw)):
        raise KernelError(f"law {cls!r}: not a KernelLaw, it has no compiled form")
    if cls not in _COMPILED:
        import numba

        t0 = time.perf_counter()
        if "loop" not in _COMPILED:
            _COMPILED["loop"] = jit(fly_hosted, cache=False)
        est = cls.estimate if cls.estimate is not None else nan_estimate
        made = (_COMPILED["loop"], numba.njit(cls.update), numba.njit(est))
        law = cls(None)
        try:
            made[0](*_tiny_trial(made[1], made[2], law))
        except Exception as exc:  # numba's TypingError...: say which law and why
            raise KernelError(f"law {cls.label()}: its kernels cannot be compiled "
                              f"({type(exc).__name__}: {numba_reason(exc)}); every function "
                              f"it calls must be a kernel (docs/controllers.md)") from exc
        _COMPILED[cls] = (*made, time.perf_counter() - t0)
    return _COMPILED[cls]


def _tiny_trial(update: Any, estimate: Any, law: KernelLaw) -> tuple[Any, ...]:
    """Arguments of a two-sample trial at rest (the argument types of every real trial)."""
    from attitude_campaign.batch import THRESHOLDS_ARRAY
    from attitude_campaign.engine_kernel import REF_COLUMNS
    from sim_plant.plant import PlantParams, plant_kparams
    from sim_plant.plant_kernel import plant_state0

    ref = np.zeros((2, REF_COLUMNS))
    ref[:, 0] = 0.1
    return (update, estimate, law.state, law.prm, math.inf, math.inf,
            plant_state0((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), plant_kparams(PlantParams()), 1,
            10_000_000, ref, np.array([-1], dtype=np.int64), np.zeros((0, 3)), 100.0,
            np.zeros(2), np.zeros(2), np.zeros((0, REC_COLUMNS)), THRESHOLDS_ARRAY,
            np.empty(len(THRESHOLDS_ARRAY) + 4))


def run_hosted(specs: Sequence[Any], controller: str, *,
               options: Mapping[str, Any] | None = None, record: bool = False,
               stats: dict[str, Any] | None = None) -> list[Any]:
    """Fly trials with a hosted law: the compiled loop for a KernelLaw (``fly_hosted``),
    the scalar loop for any other law. Results in the order of ``specs``; a trial that
    raises, or a law that cannot be loaded or compiled, gives "failed" results with the
    reason.

    Parameters
    ----------
    specs : sequence of TrialSpec
        The trials.
    controller : str
        The controller's name in the campaign.
    options : mapping, optional
        Engine options with ``law`` and ``law_params`` (``campaign.engine_options``).
    record : bool
        Keep per-sample series.
    stats : dict, optional
        Filled with ``engine`` ("compiled" or "plain"), ``compiled``, ``scalar`` and, for
        a compiled law, ``compile`` ({"seconds": s}).

    Returns
    -------
    list of TrialResult
    """
    from attitude_campaign import trial

    try:
        cls = trial.law_of(controller, options)
    except Exception as exc:
        return [trial.failed(s, controller, exc) for s in specs]
    if not issubclass(cls, KernelLaw):
        out = [trial.run_scalar(s, controller, options=options, record=record) for s in specs]
        if stats is not None:
            stats.update(engine="plain", compiled=0,
                         scalar=sum(1 for r in out if r.status != "failed"))
        return out
    try:
        compiled_law(cls)
    except KernelError as exc:
        return [trial.failed(s, controller, exc) for s in specs]
    out = []
    for spec in specs:
        try:
            out.append(_fly(spec, controller, cls, options, record))
        except Exception as exc:
            out.append(trial.failed(spec, controller, exc))
    if stats is not None:
        stats.update(engine="compiled", scalar=0,
                     compiled=sum(1 for r in out if r.status != "failed"),
                     compile={"seconds": _COMPILED[cls][3], "source": "compiled"})
    return out


def _fly(spec: Any, controller: str, cls: type[KernelLaw], options: Mapping[str, Any] | None,
         record: bool) -> Any:
    """One trial of a KernelLaw through the compiled loop (``run_hosted``)."""
    from attitude_campaign import batch, trial
    from sim_plant.plant import plant_kparams
    from sim_plant.plant_kernel import plant_state0

    cfg = trial.trial_config(spec)
    if cfg.plant.integrator != "rk4":  # the reference integrator is scipy's: scalar loop
        return trial.run_scalar(spec, controller, options=options, record=record)
    law = make_law(cls, (options or {}).get("law_params"))  # the class is loaded already
    assert isinstance(law, KernelLaw)
    loop, update, estimate, _s = compiled_law(cls)
    rows = cfg.n_last + 1
    p = cfg.plant
    host = trial.host_params(cfg)
    e_norm, tau_norm = np.zeros(rows), np.zeros(rows)
    rec = np.zeros((rows if record else 0, REC_COLUMNS))
    row = np.empty(len(batch.THRESHOLDS_ARRAY) + 4)
    n_run, diverged, n_meas, n_ref, n_stamp, n_out, theta = loop(
        update, estimate, law.state, law.prm, host.max_norm2, host.limit,
        plant_state0(p.sigma0, p.omega0), plant_kparams(p), cfg.n_last, cfg.period_ns,
        batch.reference_table(cfg), batch.schedule(cfg.period_ns, cfg.delay_samples,
                                                   cfg.n_last),
        batch.noise_of(cfg), trial.omega_limit(options) ** 2, e_norm, tau_norm, rec,
        batch.THRESHOLDS_ARRAY, row)
    return batch.series_result(spec, controller, cfg, n_run, diverged,
                               n_meas + n_ref + n_stamp + n_out, 0, theta, e_norm, tau_norm,
                               rec if record else None, row)


def engine_line(controller: str, options: Mapping[str, Any] | None) -> str:
    """The progress line of a hosted law: compiled here first (a law whose kernels do not
    compile is said here, before any trial), or why it flies on the plain engine.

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
    from attitude_campaign import trial

    try:
        cls = trial.law_of(controller, options)
    except Exception as exc:
        return f"controller {controller}: the law cannot be loaded ({exc}); its trials fail"
    if not issubclass(cls, KernelLaw):
        return (f"controller {controller}: law {cls.label()} has no compiled form (a plain "
                f"ControlLaw): the plain engine, the scalar loop in Python, flies it")
    try:
        seconds = compiled_law(cls)[3]
    except KernelError as exc:
        return f"controller {controller}: {exc}; its trials fail"
    return (f"controller {controller}: law {cls.label()} compiled in {seconds:.1f} s "
            f"(compiled engine; compiled again in each worker, not cached)")
