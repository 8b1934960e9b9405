"""Run metrics of the attitude error and torque, one implementation for every caller.

A run's summary.json (``attitude_log.report.summary``) and a campaign trial's metrics
(``attitude_campaign``, both engines) come from ``ErrorMetrics``: a streaming reduction
over the samples, fed in blocks of rows, vectorized over a batch of runs (columns), with
per-run row counts so that a run stopped early (a diverged trial) ends where it stopped.
``error_metrics`` is the one-run form of it.

Metrics (names as in summary.json):

* ``e_norm_final`` [-]: |e| at the last sample.
* ``e_rms`` [-]: sqrt(mean over the samples of |e|²).
* ``time_e_below_<thr>_s`` [s] for ``thr`` in ``THRESHOLDS`` (``time_e_below_0.01_s``...):
  the first sample time after which |e| stays below ``thr`` (the first sample's time if it
  never reaches it; None when the last sample is not below).
* ``torque_norm_max_N_m`` [N·m]: the largest |τ| over the samples.
* ``torque_effort_N2_m2_s`` [N²·m²·s]: Σ_k |τ_k|² (t_{k+1} − t_k), each sample's command
  held until the next sample (the last one acts over no interval).

``series_metrics`` is the same reduction of one whole run written as a kernel
(``attitude_common.kernel``): the compiled campaign engine computes a trial's metrics in its
trial loop with it, and ``test_campaign_engine`` checks that it gives ``ErrorMetrics``'
numbers exactly (the same operations in the same order).

Pure numpy, no rclpy.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from attitude_common.kernel import kernel
from attitude_ctrl.controller import as_vec3
from attitude_ctrl.law_kernels import nearer_set

__all__ = ["THRESHOLDS", "ErrorMetrics", "error_metrics", "metric_names", "metrics_from_row",
           "series_metrics", "settle_time"]

#: |e| thresholds of the settle times [-]
THRESHOLDS: tuple[float, ...] = (1e-2, 1e-3)


def metric_names() -> tuple[str, ...]:
    """The metric names, in the order ``ErrorMetrics.result`` returns them.

    Returns
    -------
    tuple of str
        Names as in summary.json; each ends in its unit (``_s``, ``_N_m``...) unless
        dimensionless.
    """
    return ("e_norm_final", "e_rms", *(f"time_e_below_{thr:g}_s" for thr in THRESHOLDS),
            "torque_norm_max_N_m", "torque_effort_N2_m2_s")


def settle_time(t: np.ndarray, norm: np.ndarray, threshold: float) -> float | None:
    """When a run's ``norm`` has settled below ``threshold``, by the same rule as
    ``error_metrics`` (so both give the same value).

    Parameters
    ----------
    t : ndarray (n,)
        Sample times [s], increasing.
    norm : ndarray (n,)
        The norm (|e| [-], or any other) at those times.
    threshold : float
        The bound, in ``norm``'s unit.

    Returns
    -------
    float or None
        The first sample time [s] after which ``norm`` stays below ``threshold`` (the first
        sample's time if it never reaches it); None if the last sample is not below.
    """
    acc = ErrorMetrics(1, (threshold,))
    norm = np.asarray(norm, dtype=float)
    acc.update(np.asarray(t, dtype=float), norm[:, None], np.zeros((len(norm), 1)))
    return acc.run_result(0)[f"time_e_below_{threshold:g}_s"]


class ErrorMetrics:
    """Streaming metrics of ``n_runs`` runs sampled on common times.

    ``update`` takes consecutive blocks of samples: times (m,) [s], |e| (m, n_runs) [-],
    |τ| (m, n_runs) [N·m], and optionally how many leading rows of the block each run has
    (a run that stopped). ``result`` gives, per metric name, an array over the runs (NaN
    for a settle time that is None, or for a run with no sample).

    Parameters
    ----------
    n_runs : int
        Number of runs (columns).
    thresholds : tuple of float
        The |e| thresholds of the settle times [-].
    """

    def __init__(self, n_runs: int, thresholds: tuple[float, ...] = THRESHOLDS) -> None:
        self.n_runs = n = int(n_runs)
        self.thresholds = tuple(thresholds)
        self.count = np.zeros(n, dtype=np.int64)
        self.sum_e2 = np.zeros(n)
        self.e_final = np.full(n, np.nan)
        self.tau_max = np.full(n, np.nan)
        self.effort = np.zeros(n)
        self.t_first = np.full(n, np.nan)
        self.settle = np.full((len(self.thresholds), n), np.nan)  # NaN: nothing above yet
        self.pending = np.zeros((len(self.thresholds), n), dtype=bool)  # last row above
        self.any_above = np.zeros((len(self.thresholds), n), dtype=bool)
        self._tau2_last = np.zeros(n)  # |τ|² of each run's last row so far
        self._t_last = np.full(n, np.nan)

    def update(self, t_s: np.ndarray, e_norm: np.ndarray, torque_norm: np.ndarray,
               rows: np.ndarray | None = None) -> None:
        """Consume a block of samples.

        Parameters
        ----------
        t_s : ndarray (m,)
            Sample times [s], after the previous block's.
        e_norm : ndarray (m, n_runs)
            |e| [-].
        torque_norm : ndarray (m, n_runs)
            |τ| [N·m].
        rows : ndarray (n_runs,) of int, optional
            Leading rows of the block that belong to each run (default all m); a run with
            fewer has stopped and takes no later rows.
        """
        t = np.asarray(t_s, dtype=float)
        m = len(t)
        if m == 0:
            return
        e = np.asarray(e_norm, dtype=float).reshape(m, self.n_runs)
        tn = np.asarray(torque_norm, dtype=float).reshape(m, self.n_runs)
        full = rows is None or bool(np.all(np.asarray(rows) >= m))
        if full:
            r = np.full(self.n_runs, m)
            valid = None
        else:
            r = np.minimum(np.asarray(rows, dtype=np.int64), m)
            valid = np.arange(m)[:, None] < r[None, :]
        has = r > 0
        first = has & (self.count == 0)
        self.t_first[first] = t[0]
        e2 = e * e if valid is None else np.where(valid, e * e, 0.0)
        # sums accumulate row after row (np.add.accumulate is sequential): the same numbers
        # however the rows are split in blocks or runs in columns
        self.sum_e2 = np.add.accumulate(np.vstack([self.sum_e2, e2]), axis=0)[-1]
        last = np.maximum(r - 1, 0)
        cols = np.arange(self.n_runs)
        self.e_final = np.where(has, e[last, cols], self.e_final)
        tmax = (tn if valid is None else np.where(valid, tn, -np.inf)).max(axis=0)
        self.tau_max = np.where(has, np.fmax(self.tau_max, tmax), self.tau_max)
        tau2 = tn * tn
        dt = np.diff(t)
        inner = tau2[:-1] * dt[:, None]
        if valid is not None:
            inner = np.where(valid[1:], inner, 0.0)
        cont = has & (self.count > 0)  # the previous block's last command held until t[0]
        start = self.effort + np.where(cont, self._tau2_last * (t[0] - self._t_last), 0.0)
        self.effort = np.add.accumulate(np.vstack([start, inner]), axis=0)[-1]
        self._tau2_last = np.where(has, tau2[last, cols], self._tau2_last)
        self._t_last = np.where(has, t[last], self._t_last)
        for i, thr in enumerate(self.thresholds):
            above = e >= thr if valid is None else (e >= thr) & valid
            blk_any = above.any(axis=0)
            last_above = m - 1 - np.argmax(above[::-1], axis=0)
            # runs whose last above-row is inside the block: settle after it (None if it is
            # the run's last row so far: pending until a later row shows)
            inside = blk_any & (last_above < last)
            at_end = blk_any & (last_above >= last)
            nxt = np.minimum(last_above + 1, m - 1)
            self.settle[i] = np.where(inside, t[nxt], self.settle[i])
            resolved = has & ~blk_any & self.pending[i]  # pending from before, now below
            self.settle[i] = np.where(resolved, t[0], self.settle[i])
            self.pending[i] = np.where(has, at_end, self.pending[i])
            self.any_above[i] |= blk_any
        self.count += r

    def result(self) -> dict[str, np.ndarray]:
        """The metrics of every run so far.

        Returns
        -------
        dict of str to ndarray (n_runs,)
            Metric name (``metric_names()``, units in the names) -> value per run; NaN for
            a settle time not reached and for a run with no sample.
        """
        n = np.where(self.count > 0, self.count, 1)
        out: dict[str, np.ndarray] = {
            "e_norm_final": self.e_final.copy(),
            "e_rms": np.where(self.count > 0, np.sqrt(self.sum_e2 / n), np.nan),
        }
        for i, thr in enumerate(self.thresholds):
            s = np.where(self.any_above[i], self.settle[i], self.t_first)
            out[f"time_e_below_{thr:g}_s"] = np.where(self.pending[i], np.nan, s)
        out["torque_norm_max_N_m"] = self.tau_max.copy()
        out["torque_effort_N2_m2_s"] = np.where(self.count > 0, self.effort, np.nan)
        return out

    def run_result(self, j: int) -> dict[str, float | None]:
        """The metrics of one run, as a summary.json or manifest line holds them.

        Parameters
        ----------
        j : int
            Run (column) index, 0 <= j < n_runs.

        Returns
        -------
        dict of str to float or None
            Metric name -> value in the unit its name says; None for a settle time never
            reached.
        """
        res = self.result()
        out: dict[str, float | None] = {}
        for name, arr in res.items():
            out[name] = _summary_value(name, float(arr[j]))
        return out


def error_metrics(t_s: np.ndarray, e: np.ndarray, torque_B: np.ndarray,
                  thresholds: tuple[float, ...] = THRESHOLDS) -> dict[str, Any]:
    """The metrics (module docstring) of one run.

    Parameters
    ----------
    t_s : ndarray (n,)
        Sample times [s].
    e : ndarray (n, 3)
        Attitude error q_d − q [-].
    torque_B : ndarray (n, 3)
        Commanded torque at each sample [N·m].
    thresholds : tuple of float
        |e| thresholds of the settle times [-].

    Returns
    -------
    dict
        Metric name -> float (None for a settle time never reached).
    """
    acc = ErrorMetrics(1, thresholds)
    acc.update(np.asarray(t_s, dtype=float), np.linalg.norm(np.asarray(e, dtype=float), axis=1),
               np.linalg.norm(np.asarray(torque_B, dtype=float), axis=1))
    return acc.run_result(0)


@kernel
def series_metrics(t_s: np.ndarray, e_norm: np.ndarray, torque_norm: np.ndarray, m: int,
                   thresholds: np.ndarray, out: np.ndarray) -> None:
    """The metrics of one run's first ``m`` samples into ``out``: ``ErrorMetrics`` fed the
    whole run at once, in the same operations and order (so the same numbers).

    Parameters
    ----------
    t_s : ndarray (>= m,)
        Sample times [s], increasing.
    e_norm : ndarray (>= m,)
        |e| [-].
    torque_norm : ndarray (>= m,)
        |τ| [N·m].
    m : int
        Samples of the run (>= 0).
    thresholds : ndarray (k,)
        The |e| thresholds of the settle times [-] (``THRESHOLDS``).
    out : ndarray (k + 4,)
        Filled in ``metric_names()`` order: e_norm_final [-], e_rms [-], the k settle times
        [s] (NaN: None), torque_norm_max_N_m [N·m], torque_effort_N2_m2_s [N²·m²·s]; every
        entry NaN when m = 0.
    """
    k = thresholds.shape[0]
    if m <= 0:
        for i in range(k + 4):
            out[i] = math.nan
        return
    sum_e2 = 0.0  # sequential sums, as np.add.accumulate in ErrorMetrics.update
    effort = 0.0
    tau_max = torque_norm[0]
    for j in range(m):
        x = e_norm[j]
        sum_e2 = sum_e2 + x * x
        y = torque_norm[j]
        if math.isnan(y) or math.isnan(tau_max):  # max propagates NaN, as ndarray.max
            tau_max = math.nan
        elif y > tau_max:
            tau_max = y
        if j + 1 < m:
            effort = effort + (y * y) * (t_s[j + 1] - t_s[j])
    out[0] = e_norm[m - 1]
    out[1] = math.sqrt(sum_e2 / m)
    for i in range(k):
        thr = thresholds[i]
        last_above = -1
        for j in range(m - 1, -1, -1):
            if e_norm[j] >= thr:
                last_above = j
                break
        if last_above < 0:  # never above: settled from the first sample
            out[2 + i] = t_s[0]
        elif last_above >= m - 1:  # above at the end: not settled (None)
            out[2 + i] = math.nan
        else:
            out[2 + i] = t_s[last_above + 1]
    out[2 + k] = tau_max
    out[3 + k] = effort


def metrics_from_row(row: np.ndarray) -> dict[str, float | None]:
    """``series_metrics``' output as ``ErrorMetrics.run_result`` returns it (a settle time
    of NaN is None).

    Parameters
    ----------
    row : ndarray (len(THRESHOLDS) + 4,)
        ``series_metrics``' ``out``.

    Returns
    -------
    dict of str to float or None
        Metric name -> value (units in the names).
    """
    out: dict[str, float | None] = {}
    for name, v in zip(metric_names(), row.tolist(), strict=True):
        out[name] = _summary_value(name, v)
    return out


def _summary_value(name: str, x: float) -> float | None:
    """A metric as a run's summary gives it: a settle time never reached (NaN) is None."""
    return None if (name.startswith("time_e_below") and math.isnan(x)) else x


def truth_error(q_d: np.ndarray, sigma_BN: np.ndarray) -> tuple[float, float, float]:
    """The attitude error by the truth, as every report and campaign engine judges a
    controller: q_d − σ_BN with σ_BN (the true attitude) in its MRP set nearer q_d
    (``law_kernels.nearer_set``), so the error of the attitude whichever set a law tracks
    [-]. The compiled engines' ``engine_kernel.after_answer`` computes the same, in the same
    order.

    Parameters
    ----------
    q_d : ndarray (3,)
        Desired MRP [-].
    sigma_BN : ndarray (3,)
        True MRP [-], either set.

    Returns
    -------
    3 floats
        e [-].
    """
    a, b, c = as_vec3(q_d, "q_d")
    v, _shadow = nearer_set(as_vec3(sigma_BN, "sigma_BN"), (a, b, c))
    return (a - v[0], b - v[1], c - v[2])
