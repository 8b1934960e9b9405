"""The compiled core engine's trial loop: one trial per call, the kernels compiled with it.

``fly_trial`` is the campaign's sampled loop written over the kernels (the paper's law or
mrp_feedback from ``attitude_ctrl.law_kernels``, the plant from ``sim_plant.plant_kernel``):
the same calls in the same order as the scalar loop (``trial.run_scalar``: the
``AdaptiveController`` / ``MrpFeedback`` and ``RigidBodyPlant`` classes around the same
kernels, the ``LoopExecutive``), so its numbers are the scalar loop's. It holds no equation of
its own. ``attitude_campaign.batch`` compiles it (``attitude_common.kernel.jit``) and feeds
it arrays:

* the reference at every stamp (``ref``, rows × ``REF_COLUMNS``: q_d, q̇_d, q̈_d, q⃛_d, then
  the desired rates ω_d, ω̇_d, ω̈_d of ``ref_rates``), sampled in Python from the trial's
  trajectory, the rates computed from it by ``reference_rates`` (compiled): one table shared
  by the trials of one grid, so the rates are not recomputed per trial and sample;
* the loop rules as a schedule (``src``: the index of the command that acts over period n,
  −1 for the zero torque before the first one), which ``sim_plant.loop.LoopExecutive`` itself
  decides (``batch.schedule``): hold, transport delay, one piece per period;
* the noise streams drawn in Python from each trial's own generators (MRP noise, gyro noise),
  one row per sample, numpy's numbers as the scalar plant draws them.

After the controller answers sample n, a non-finite torque or |ω_BN_B|² > ``w_lim2`` stops the
trial (diverged); the per-sample |e| and |τ| (and, with ``record``, the series) are written
into the caller's arrays, and the trial's metrics (``attitude_ctrl.metrics.series_metrics``,
the same numbers as ``ErrorMetrics``) into ``metrics``.
"""

from __future__ import annotations

import math

import numpy as np

from attitude_common.kernel import entry, kernel
from attitude_ctrl._vec3 import ref_rates
from attitude_ctrl.law_kernels import (
    CODE_BAD_MEAS,
    CODE_BAD_REF,
    CODE_OUT_OF_RANGE,
    CODE_PASS,
    CODE_RESTARTED,
    CODE_STALE,
    att_tracking_error,
    check_measurement,
    mrp_feedback_law,
    nearer_set,
    paper_step_rates,
    reference_rates_N_of,
)
from attitude_ctrl.metrics import series_metrics
from sim_plant.plant_kernel import plant_publish, plant_step, true_sigma

__all__ = ["LAW_MRP_FEEDBACK", "LAW_PAPER", "REC_COLUMNS", "REF_COLUMNS", "fly_trial",
           "reference_rates"]

LAW_PAPER = 0  #: paper, known_inertia, nominal_inertia (law_kernels.paper_step)
LAW_MRP_FEEDBACK = 1  #: law_kernels.att_tracking_error + mrp_feedback_law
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
def tally(code: int, counts: tuple) -> tuple:
    """``counts`` (measurement, reference, stamp and output rejections, filter restarts)
    with the step's status ``code`` (``law_kernels.CODE_*``) counted; accepted codes and
    CODE_PASS count nothing."""
    n_meas, n_ref, n_stamp, n_out, n_restart = counts
    if code == CODE_BAD_MEAS or code == CODE_OUT_OF_RANGE:  # noqa: PLR1714, SIM109
        n_meas += 1
    elif code == CODE_BAD_REF:
        n_ref += 1
    elif code == CODE_STALE:
        n_stamp += 1
    elif code == CODE_RESTARTED:
        n_restart += 1
    elif code > CODE_RESTARTED:
        n_out += 1
    return (n_meas, n_ref, n_stamp, n_out, n_restart)


@kernel
def first_sample(kst: tuple, kprm: tuple, noise: np.ndarray) -> tuple:
    """The plant's first published sample, with its noise: (the plant's state, q [-])."""
    kst, pub = plant_publish(kst, kprm)
    if noise.shape[0] > 0:
        return kst, (pub[0] + noise[0, 0], pub[1] + noise[0, 1], pub[2] + noise[0, 2])
    return kst, pub


@kernel
def ref_row(ref: np.ndarray, n: int) -> tuple:
    """q_d [-], q̇_d [1/s], q̈_d [1/s²], q⃛_d [1/s³] of row n of a reference table."""
    return ((ref[n, 0], ref[n, 1], ref[n, 2]), (ref[n, 3], ref[n, 4], ref[n, 5]),
            (ref[n, 6], ref[n, 7], ref[n, 8]), (ref[n, 9], ref[n, 10], ref[n, 11]))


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
    x = kst[0]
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


@entry
# long-function: the compiled trial loop is one function so that numba compiles one loop with
# its state in registers; what it shares with the hosted-law loop is in kernels already
# (first_sample, ref_row, tally, after_answer, finish), and half of it is the docstring
def fly_trial(law: int, pst: tuple, pprm: tuple, mst: tuple, mprm: tuple, bias: tuple,
              theta_mrp: tuple, max_norm2: float, kst: tuple, kprm: tuple, n_last: int,
              period_ns: int, ref: np.ndarray, src: np.ndarray, noise: np.ndarray,
              gyro: np.ndarray, w_lim2: float, e_norm: np.ndarray, tau_norm: np.ndarray,
              rec: np.ndarray, thresholds: np.ndarray, metrics: np.ndarray
              ) -> tuple:
    """Fly one trial (module docstring).

    Parameters
    ----------
    law : int
        LAW_PAPER or LAW_MRP_FEEDBACK.
    pst, pprm : tuple
        The paper law's initial state and parameters (``law_kernels``; any valid pair for
        mrp_feedback).
    mst, mprm : tuple
        mrp_feedback's initial state and parameters (any valid pair for the paper's law).
    bias : 3 floats
        mrp_feedback's gyro bias [rad/s].
    theta_mrp : 6 floats
        θ of mrp_feedback's inertia [kg·m²] (its constant θ̂).
    max_norm2 : float
        The node's input bound max_attitude_norm² [-] (mrp_feedback; the paper's law has
        its own in ``pprm``).
    kst, kprm : tuple
        The plant's state at t = 0 and its parameters (``plant_kernel``).
    n_last : int
        The last sample's index N (samples 0..N).
    period_ns : int
        Sample period [ns].
    ref : ndarray (N+1, REF_COLUMNS)
        q_d [-], q̇_d [1/s], q̈_d [1/s²], q⃛_d [1/s³] at each stamp, then ω_d [rad/s], ω̇_d
        [rad/s²], ω̈_d [rad/s³] (``reference_rates``).
    src : ndarray (N,) of int64
        The command acting over period n (−1: zero torque).
    noise : ndarray (N+1, 3) or (0, 3)
        MRP noise of each published sample [-] (empty: none).
    gyro : ndarray (N+1, 3) or (0, 3)
        Gyro noise of each sample [rad/s] (empty: none).
    w_lim2 : float
        Runaway bound |ω|² [rad²/s²].
    e_norm, tau_norm : ndarray (N+1,)
        Filled with |e| [-] and |τ| [N·m] of each sample flown.
    rec : ndarray (N+1, REC_COLUMNS) or (0, REC_COLUMNS)
        Filled with the series when not empty.
    thresholds : ndarray (k,)
        The settle-time thresholds of the metrics [-] (``metrics.THRESHOLDS``).
    metrics : ndarray (k + 4,)
        Filled with the metrics of the samples flown (``series_metrics``).

    Returns
    -------
    tuple
        (samples flown, diverged, measurement rejections, reference rejections, stamp
        rejections, output rejections, filter restarts, final θ̂ (6 floats) [kg·m²]).
    """
    hist = np.zeros((n_last + 1, 3))
    gyro_on = gyro.shape[0] > 0
    kst, q = first_sample(kst, kprm, noise)
    tau = (0.0, 0.0, 0.0)
    e = (0.0, 0.0, 0.0)
    theta = pprm[4] if law == LAW_PAPER else theta_mrp
    counts = (0, 0, 0, 0, 0)  # rejections: measurement, reference, stamp, output; restarts
    diverged = False
    n = 0
    for n in range(n_last + 1):
        stamp = n * period_ns
        r0, r1, r2, r3 = ref_row(ref, n)
        if law == LAW_PAPER:
            w = (ref[n, 12], ref[n, 13], ref[n, 14])
            wd = (ref[n, 15], ref[n, 16], ref[n, 17])
            wdd = (ref[n, 18], ref[n, 19], ref[n, 20])
            pst, code = paper_step_rates(pst, pprm, stamp, q, r0, r1, r2, r3, w, wd, wdd,
                                         False)
            counts = tally(code, counts)
            tau = pst[11]
            e = pst[2]
            theta = pst[10]
        elif check_measurement(False, 0, max_norm2, stamp, q, False) != CODE_PASS:
            # unstarted, so only CODE_BAD_MEAS or CODE_OUT_OF_RANGE: a measurement rejection
            counts = tally(CODE_BAD_MEAS, counts)
        else:
            x = kst[0]
            if gyro_on:
                omega = ((x[3] + bias[0]) + gyro[n, 0], (x[4] + bias[1]) + gyro[n, 1],
                         (x[5] + bias[2]) + gyro[n, 2])
            else:
                omega = ((x[3] + bias[0]) + 0.0, (x[4] + bias[1]) + 0.0,
                         (x[5] + bias[2]) + 0.0)
            qv, _sh = nearer_set(q, r0)
            e = (r0[0] - qv[0], r0[1] - qv[1], r0[2] - qv[2])
            w_RN_N, dw_RN_N = reference_rates_N_of(r0, (ref[n, 12], ref[n, 13], ref[n, 14]),
                                                   (ref[n, 15], ref[n, 16], ref[n, 17]))
            s_br, w_br, w_rn, dw_rn = att_tracking_error(q, omega, r0, w_RN_N, dw_RN_N)
            mst, tau = mrp_feedback_law(mst, mprm, stamp, s_br, w_br, w_rn, dw_rn)
        stop, diverged, kst, q = after_answer(n, n_last, r0, e, tau, theta, kst, kprm, hist,
                                              src, noise, period_ns, w_lim2, e_norm,
                                              tau_norm, rec)
        if stop:
            break
    m = finish(n, period_ns, e_norm, tau_norm, thresholds, metrics)
    return m, diverged, counts[0], counts[1], counts[2], counts[3], counts[4], theta
