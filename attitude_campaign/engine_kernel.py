"""The compiled core engine's trial loop: one loop for every law, one trial per call.

``fly`` is the campaign's sampled loop written over the kernels: the one host's stages
(``attitude_ctrl.host_kernels``: the input stage, the output stage, the one tally rule)
around the law's ``engine_update`` (the paper's, mrp_feedback's, filtered_pd's or a user's
law, passed in as a kernel), the plant from ``sim_plant.plant_kernel``, in the order of the
scalar loop (``trial.run_scalar``: ``laws.HostedController`` and ``RigidBodyPlant`` around
the same kernels, the ``LoopExecutive``), so its numbers are the scalar loop's. It holds no
equation of its own. Its inputs are one named structure (``TrialArgs``). The built-in laws
have an entry each (``fly_paper``...: the loop specialized to the law, cached on disk);
``attitude_campaign.batch`` compiles them (``attitude_common.kernel.jit``), makes a user's
law's entry, and feeds them arrays:

* the reference at every stamp (``ref``, rows × ``REF_COLUMNS``: q_d, q̇_d, q̈_d, q⃛_d, then
  the desired rates ω_d, ω̇_d, ω̈_d of ``ref_rates``), sampled in Python from the trial's
  trajectory, the rates computed from it by ``reference_rates`` (compiled): one table shared
  by the trials of one grid, so the rates are not recomputed per trial and sample;
* the loop rules as a schedule (``src``: the index of the command that acts over period n,
  −1 for the zero torque before the first one), which ``sim_plant.loop.LoopExecutive`` itself
  decides (``batch.schedule``): hold, transport delay, one piece per period;
* the noise streams drawn in Python from each trial's own generators (MRP noise, gyro noise),
  one row per sample, numpy's numbers as the scalar plant draws them.

A law that needs a rate measurement gets the rate sensor's (``rate_measurement``: the true
rate plus the trial's gyro bias and noise). After the controller answers sample n, a non-
finite torque or |ω_BN_B|² > ``w_lim2`` stops the trial (diverged); the per-sample |e| and
|τ| (and, with ``record``, the series) are written into the caller's arrays, and the trial's
metrics (``attitude_ctrl.metrics.series_metrics``, the same numbers as ``ErrorMetrics``)
into ``metrics``.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from attitude_common.kernel import entry, kernel
from attitude_ctrl._vec3 import ref_rates
from attitude_ctrl.filtered_pd import pd_update
from attitude_ctrl.host_kernels import host_accept, host_input, host_output, host_state0, tally
from attitude_ctrl.law_kernels import (
    CODE_PASS,
    nearer_set,
    paper_estimate,
    paper_update_rates,
)
from attitude_ctrl.metrics import series_metrics
from attitude_ctrl.mrp_feedback import mrpf_engine_update, mrpf_estimate
from sim_plant.plant_kernel import X_STATE, plant_publish, plant_step, true_sigma

__all__ = ["BUILTIN_ENTRIES", "REC_COLUMNS", "REF_COLUMNS", "TrialArgs", "fly",
           "fly_filtered_pd", "fly_mrp_feedback", "fly_paper", "nan_estimate",
           "reference_rates"]
#: columns of the record array: e (3), τ_B (3), θ̂ (6), σ_BN continuous (3), ω_BN_B (3)
REC_COLUMNS = 18
#: columns of the reference table: q_d, q̇_d, q̈_d, q⃛_d (12), ω_d, ω̇_d, ω̈_d (9)
REF_COLUMNS = 21


@entry
def reference_rates(ref: np.ndarray) -> None:
    """Fill columns 12..20 of a reference table with ω_d [rad/s], ω̇_d [rad/s²] and ω̈_d
    [rad/s³] of ``ref_rates`` of columns 0..11 (q_d and its derivatives), row by row.

    Parameters
    ----------
    ref : ndarray (rows, REF_COLUMNS)
        Columns 0..11 given; 12..20 written.
    """
    for n in range(ref.shape[0]):
        w, wd, wdd = ref_rates((ref[n, 0], ref[n, 1], ref[n, 2]),
                               (ref[n, 3], ref[n, 4], ref[n, 5]),
                               (ref[n, 6], ref[n, 7], ref[n, 8]),
                               (ref[n, 9], ref[n, 10], ref[n, 11]))
        for i in range(3):
            ref[n, 12 + i] = w[i]
            ref[n, 15 + i] = wd[i]
            ref[n, 18 + i] = wdd[i]


@kernel
def first_sample(kst: tuple, kprm: tuple, noise: np.ndarray) -> tuple:
    """The plant's first published sample, with its noise: (the plant's state, q [-])."""
    kst, pub = plant_publish(kst, kprm)
    if noise.shape[0] > 0:
        return kst, (pub[0] + noise[0, 0], pub[1] + noise[0, 1], pub[2] + noise[0, 2])
    return kst, pub


@kernel
def after_answer(n: int, n_last: int, q_d: tuple, e: tuple, tau: tuple, theta: tuple,
                 kst: tuple, kprm: tuple, hist: np.ndarray, src: np.ndarray,
                 noise: np.ndarray, period_ns: int, w_lim2: float, e_norm: np.ndarray,
                 tau_norm: np.ndarray, rec: np.ndarray) -> tuple:
    """What every compiled loop does after the controller answered sample n (its e [-], τ_B
    [N·m] and θ̂ [kg·m²]; q_d [-] the sample's reference): |e| from the truth (q_d − σ_BN of
    the plant's state at the sample, σ_BN in the set nearer q_d: the attitude error whichever
    set a law tracks; the campaign judges any controller by the truth) and |τ| written, the
    record row (with the controller's own e), the runaway check, then the plant flown over
    period n with the command the schedule says acts there, and the next published sample
    (with its noise).

    Returns
    -------
    tuple
        (stop the loop, diverged, the plant's state, the next measured q [-]).
    """
    s = true_sigma(kst)
    v, _shadow = nearer_set(s, q_d)  # the attitude's set nearer q_d: e whichever set it tracks
    et = (q_d[0] - v[0], q_d[1] - v[1], q_d[2] - v[2])
    tn = math.sqrt(tau[0] * tau[0] + tau[1] * tau[1] + tau[2] * tau[2])
    e_norm[n] = math.sqrt(et[0] * et[0] + et[1] * et[1] + et[2] * et[2])
    tau_norm[n] = tn
    x = kst[X_STATE]
    if rec.shape[0] > 0:
        for i in range(3):
            rec[n, i] = e[i]
            rec[n, 3 + i] = tau[i]
            rec[n, 12 + i] = s[i]
            rec[n, 15 + i] = x[3 + i]
        for i in range(6):
            rec[n, 6 + i] = theta[i]
    zero = (0.0, 0.0, 0.0)
    if not (x[3] * x[3] + x[4] * x[4] + x[5] * x[5] <= w_lim2 and math.isfinite(tn)):
        return True, True, kst, zero
    if n == n_last:
        return True, False, kst, zero
    hist[n, 0] = tau[0]
    hist[n, 1] = tau[1]
    hist[n, 2] = tau[2]
    j = src[n]
    u = (hist[j, 0], hist[j, 1], hist[j, 2]) if j >= 0 else zero
    kst, _applied = plant_step(kst, kprm, u, period_ns * 1e-9, period_ns)
    kst, pub = plant_publish(kst, kprm)
    if noise.shape[0] > 0:
        return False, False, kst, (pub[0] + noise[n + 1, 0], pub[1] + noise[n + 1, 1],
                                   pub[2] + noise[n + 1, 2])
    return False, False, kst, pub


@kernel
def finish(n: int, period_ns: int, e_norm: np.ndarray, tau_norm: np.ndarray,
           thresholds: np.ndarray, metrics: np.ndarray) -> int:
    """The metrics of the n + 1 samples flown into ``metrics`` (``series_metrics``, on the
    scalar loop's stamps: whole ns, then seconds); returns n + 1."""
    m = n + 1
    t = np.empty(m)
    for k in range(m):
        t[k] = (k * period_ns) * 1e-9
    series_metrics(t, e_norm, tau_norm, m, thresholds, metrics)
    return m


class TrialArgs(NamedTuple):
    """Everything one trial of the compiled loop takes (``fly``), by name: the law, the
    host's settings, the plant, the sample grid with its reference table and schedule, the
    sensors' noise, the runaway bound, and the arrays the loop fills."""

    lst: tuple  #: the law's initial state (``init(prm)``)
    lprm: tuple  #: the law's parameter tuple (``pack``)
    max_norm2: float  #: the host's input bound max_attitude_norm² [-]
    lim: float  #: the host's per-axis torque limit [N·m] (inf: none)
    gap_ns: int  #: the law's restart gap [ns] (0: none)
    as_measured: bool  #: hand the law σ_BN as measured, not the continuous set
    kst: tuple  #: the plant's state at t = 0 (``plant_kernel``)
    kprm: tuple  #: the plant's parameters
    n_last: int  #: the last sample's index N (samples 0..N)
    period_ns: int  #: sample period [ns]
    ref: np.ndarray  #: (N+1, REF_COLUMNS) reference table (``reference_rates``)
    src: np.ndarray  #: (N,) int64: the command acting over period n (−1: zero torque)
    noise: np.ndarray  #: (N+1, 3) or (0, 3): MRP noise of each published sample [-]
    gyro_bias: tuple  #: rate sensor bias [rad/s] (a law that needs a rate)
    gyro: np.ndarray  #: (N+1, 3) or (0, 3): rate sensor noise of each sample [rad/s]
    w_lim2: float  #: runaway bound |ω|² [rad²/s²]
    e_norm: np.ndarray  #: (N+1,) filled with |e| [-] by the truth
    tau_norm: np.ndarray  #: (N+1,) filled with |τ| [N·m]
    rec: np.ndarray  #: (N+1, REC_COLUMNS) or (0, REC_COLUMNS): the series when recorded
    thresholds: np.ndarray  #: the settle-time thresholds of the metrics [-]
    metrics: np.ndarray  #: (k + 4,) filled with the metrics (``series_metrics``)


@kernel(inline=True)
def ref_row7(ref: np.ndarray, n: int) -> tuple:
    """Row n of a reference table: q_d [-], q̇_d [1/s], q̈_d [1/s²], q⃛_d [1/s³], ω_d
    [rad/s], ω̇_d [rad/s²], ω̈_d [rad/s³] (a law's ``engine_update`` takes these)."""
    return ((ref[n, 0], ref[n, 1], ref[n, 2]), (ref[n, 3], ref[n, 4], ref[n, 5]),
            (ref[n, 6], ref[n, 7], ref[n, 8]), (ref[n, 9], ref[n, 10], ref[n, 11]),
            (ref[n, 12], ref[n, 13], ref[n, 14]), (ref[n, 15], ref[n, 16], ref[n, 17]),
            (ref[n, 18], ref[n, 19], ref[n, 20]))


@kernel(inline=True)
def rate_measurement(kst: tuple, bias: tuple, gyro: np.ndarray, n: int) -> tuple:
    """The rate sensor at sample n: the true ω_BN_B plus bias plus noise [rad/s]."""
    x = kst[X_STATE]
    if gyro.shape[0] > 0:
        return ((x[3] + bias[0]) + gyro[n, 0], (x[4] + bias[1]) + gyro[n, 1],
                (x[5] + bias[2]) + gyro[n, 2])
    return ((x[3] + bias[0]) + 0.0, (x[4] + bias[1]) + 0.0, (x[5] + bias[2]) + 0.0)


@kernel
def fly(update: Any, estimate: Any, a: TrialArgs) -> tuple:
    """Fly one trial with one law (module docstring): the one trial loop of every law.

    Parameters
    ----------
    update : kernel
        The law's ``engine_update(state, prm, stamp_ns, q, ref, omega) -> (state, τ_B)``.
    estimate : kernel
        The law's ``estimate(state) -> θ̂`` (``nan_estimate`` for a law that does not adapt).
    a : TrialArgs
        The trial.

    Returns
    -------
    tuple
        (samples flown, diverged, the counters (``host_kernels.COUNTERS``), final θ̂ (6
        floats) [kg·m²]).
    """
    # the fields read once: a NamedTuple's field read inside the loop costs ~15 % of it
    # (0.37 -> 0.32 µs per trial-step, one trial, best of 30, 2026-12-24)
    n_last, period_ns, ref_t, lprm, lim = a.n_last, a.period_ns, a.ref, a.lprm, a.lim
    max_norm2, gap_ns, as_measured, kprm = a.max_norm2, a.gap_ns, a.as_measured, a.kprm
    src, noise, gyro_bias, gyro, w_lim2 = a.src, a.noise, a.gyro_bias, a.gyro, a.w_lim2
    e_norm, tau_norm, rec = a.e_norm, a.tau_norm, a.rec
    hist = np.zeros((n_last + 1, 3))
    kst, q = first_sample(a.kst, kprm, noise)
    hst = host_state0()
    lst = a.lst
    tau = (0.0, 0.0, 0.0)
    e = (0.0, 0.0, 0.0)
    theta = estimate(lst)
    counts = (0, 0, 0, 0, 0, 0)
    diverged = False
    n = 0
    for n in range(n_last + 1):
        stamp = n * period_ns
        ref = ref_row7(ref_t, n)
        r0 = ref[0]
        code, qv, shadowed, restart = host_input(hst, max_norm2, gap_ns, stamp, q, r0,
                                                 ref[1], ref[2], ref[3], False)
        if code == CODE_PASS:
            st, raw = update(lst, lprm, stamp, q if as_measured else qv, ref,
                             rate_measurement(kst, gyro_bias, gyro, n))
            code, out, _sat = host_output(raw, lim)
            if code == CODE_PASS:
                lst = st
                hst, code = host_accept(hst, stamp, qv, shadowed, restart)
                tau = out
                qe = nearer_set(q, r0)[0] if as_measured else qv  # laws.HostedController
                e = (r0[0] - qe[0], r0[1] - qe[1], r0[2] - qe[2])
                theta = estimate(lst)
        counts = tally(code, counts)
        stop, diverged, kst, q = after_answer(n, n_last, r0, e, tau, theta, kst, kprm, hist,
                                              src, noise, period_ns, w_lim2, e_norm,
                                              tau_norm, rec)
        if stop:
            break
    m = finish(n, period_ns, e_norm, tau_norm, a.thresholds, a.metrics)
    return m, diverged, counts, theta


@kernel
def nan_estimate(st: tuple) -> tuple:
    """θ̂ of a law that does not adapt: NaN (6)."""
    return (math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)


@kernel(inline=True)
def paper_engine_update(st: tuple, prm: tuple, stamp_ns: int, q: tuple, ref: tuple,
                        omega: tuple) -> tuple:
    """The paper's law with the desired rates of the table (``law_kernels.paper_update``)."""
    return paper_update_rates(st, prm, stamp_ns, q, ref[0], ref[1], ref[2], ref[3], ref[4],
                              ref[5], ref[6])


@kernel(inline=True)
def pd_engine_update(st: tuple, prm: tuple, stamp_ns: int, q: tuple, ref: tuple,
                     omega: tuple) -> tuple:
    """``filtered_pd``'s update (``filtered_pd.pd_update``) in the loop's form."""
    return pd_update(st, prm, stamp_ns, q, ref[0], ref[1], ref[2], ref[3])


# The built-in laws' trials: the one loop, specialized per law and cached on disk (numba
# caches an entry point by its own signature; one with the law's kernels as arguments would
# never hit the cache). A user's law gets the same loop compiled in its process (batch).
@entry
def fly_paper(a: TrialArgs) -> tuple:
    """``fly`` with the paper's law (paper, known_inertia, nominal_inertia)."""
    return fly(paper_engine_update, paper_estimate, a)


@entry
def fly_mrp_feedback(a: TrialArgs) -> tuple:
    """``fly`` with mrp_feedback."""
    return fly(mrpf_engine_update, mrpf_estimate, a)


@entry
def fly_filtered_pd(a: TrialArgs) -> tuple:
    """``fly`` with filtered_pd."""
    return fly(pd_engine_update, nan_estimate, a)


#: the cached entry of each built-in law, by its ``laws.load_law`` name
BUILTIN_ENTRIES: dict[str, Any] = {"paper": fly_paper, "mrp_feedback": fly_mrp_feedback,
                                   "filtered_pd": fly_filtered_pd}
