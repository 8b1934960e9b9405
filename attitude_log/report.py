"""Report of a recorded run: the paper's Figures 1-4 as PNG and a summary.json.

Reads a log written by the recorder (a bag folder, its run folder, or one .mcap file alone:
``columns.resolve_log``): ``ControllerState`` for
e, θ̂ and τ; ``PlantTruth`` and ``AttitudeReference`` for the angular-velocity tracking error
ω̃ = ω_d − ω with ω_d = P(q_d) q̇_d (truth is used here, for evaluation only; the controller
never saw it). The true inertia, for the dashed lines, comes from the run's config.yaml.
A HIL run's ``LinkHealth`` reports add the link's totals to summary.json (``link``,
``n_rejected_link``: frames the bridge dropped, which the controller never saw).

Two entry points share one loader, the figures and the summary: ``write_report`` (the
launcher's report of a finished run, every sample plotted) and ``write_log_report``
(``attitude-log report``: plots of more than ``PLOT_POINTS`` samples thinned by striding, the
summary still from every sample, plus the Rerun recording of ``attitude_log.rrd``).
``load_series`` decodes whole topics column-wise with numpy from the CDR bytes and the schema
text stored in the log (``columns.decode_columns``), no rclpy message objects, so a one-hour
100 Hz log reports in seconds and well under 1 GiB.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from attitude_common import interfaces as itf
from attitude_common.mrp import THETA_ORDER, theta_from_inertia
from attitude_ctrl.metrics import error_metrics, truth_error
from attitude_log import columns
from attitude_log.rrd import RRD_NAME, write_rrd
from attitude_log.schema import BagError

PLOT_POINTS = 50_000          # largest number of samples drawn per plotted series (log report)
# LinkHealth (hil_bridge, /hil/link_health) counters, cumulative since the bridge started
LINK_COUNTERS = ("frames_in", "frames_out", "crc_failures", "auth_failures", "replays",
                 "malformed", "gaps")
# the frames the bridge dropped (never acted on): the link's rejections
LINK_REJECTIONS = ("auth_failures", "replays", "crc_failures", "malformed")


@dataclass
class RunData:
    """Time series of one run, each on its own stamps [s of sim/ROS time]."""

    t_state: np.ndarray        # (n,) ControllerState stamps, from the first one
    e: np.ndarray              # (n,3) attitude error
    theta_hat: np.ndarray      # (n,6) estimate, THETA_ORDER [kg m^2]
    torque: np.ndarray         # (n,3) commanded torque [N m]
    t_truth: np.ndarray        # (m,) PlantTruth stamps with a reference brought to them
    omega_tilde: np.ndarray    # (m,3) ω_d − ω [rad/s] at t_truth
    theta_true: np.ndarray | None  # (6,) from config.yaml, if known
    n_rejected_attitude: int
    link: dict[str, int] | None = None  # link_summary of /hil/link_health; None: no link
    #: the plant's (or the bridge's) torque commands that answered no sample it published,
    #: rejected (another stack or a stray publisher on the domain); None: not in this log
    n_rejected_unmatched: int | None = None
    #: (n,3) e = q_d − q_true at the state stamps t_state [-] (NaN where no truth sample has
    #: that stamp): the error judged from the truth, whatever the controller reports; None
    #: without /plant/truth (a HIL run: the controller's e stands)
    e_truth: np.ndarray | None = None
    #: (n,) which states the controller stepped (``STEPPED_STATUS``): a held or
    #: no-reference state repeats an older e, so only these compare with the truth's e
    stepped: np.ndarray | None = None
    #: whether the controller reports an estimate (θ̂ finite): a law that does not adapt
    #: fills θ̂ with NaN, and the report then draws no Fig. 3 and gives no θ metrics
    adaptive: bool = True
    #: the run's node restarts (the run folder's restarts.json, ``launch_scripts.
    #: supervision.Restart``), each with ``t_s`` (its restored stamp, on t_state's axis, or
    #: None) and ``samples_without_fresh_torque`` from the log; empty: none or not known
    restarts: list[dict[str, Any]] = field(default_factory=list)


VEC = ("x", "y", "z")


@dataclass
class LogSeries:
    """Everything the report and the Rerun view draw, on the stamps of each topic."""

    run: RunData
    t0_ns: int                    # stamp of the first ControllerState [ns]
    t_attitude: np.ndarray        # (a,) [s from t0]: true and desired attitude
    q_true: np.ndarray            # (a,3) MRP from PlantTruth (or AttitudeMRP without truth)
    q_desired: np.ndarray         # (a,3) q_d at the same stamps


def _vec_cols(prefix: str) -> list[str]:
    return [f"{prefix}.{c}" for c in VEC]


def _stack(cols: dict[str, np.ndarray], prefix: str) -> np.ndarray:
    return np.column_stack([cols[k] for k in _vec_cols(prefix)]).astype(float)


def _last_per_stamp(stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique stamps and, for each, the index of its last occurrence (a repeated
    stamp, a held sample, keeps the last message)."""
    rev = stamps[::-1]
    uniq, first_in_rev = np.unique(rev, return_index=True)
    return uniq, len(stamps) - 1 - first_in_rev


def omega_from_mrp_rates_batch(sigma: np.ndarray, sigma_dot: np.ndarray) -> np.ndarray:
    """ω = P(σ) σ̇ [rad/s] for rows of σ, σ̇ (n,3): ``mrp.omega_from_mrp_rates`` vectorized,
    P(σ) = 4/(1+s)² ((1−s) I − 2 S(σ) + 2 σσᵀ), s = |σ|²."""
    s = np.einsum("ij,ij->i", sigma, sigma)
    dot = np.einsum("ij,ij->i", sigma, sigma_dot)
    inner = ((1.0 - s)[:, None] * sigma_dot - 2.0 * np.cross(sigma, sigma_dot)
             + 2.0 * sigma * dot[:, None])
    return (4.0 / (1.0 + s) ** 2)[:, None] * inner


def _schema_texts(paths: columns.LogPaths) -> dict[str, tuple[str, str]]:
    """{topic: (ros type, schema text)} from the MCAP summaries."""
    out: dict[str, tuple[str, str]] = {}
    for file in paths.files():
        with open(file, "rb") as stream:
            summary = columns.open_reader(file, stream).get_summary()
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            out[ch.topic] = (schema.name, schema.data.decode("utf-8"))
    return out


def _restarts(paths: columns.LogPaths, t0_ns: int, state_ns: np.ndarray,
              attitude_ns: np.ndarray) -> list[dict[str, Any]]:
    """The run folder's restarts.json, each restart placed on the figures' time axis (its
    restored stamp from ``t0_ns``) and with the samples the plant published between the
    last answer before it and the first after it (``samples_without_fresh_torque``)."""
    path = paths.run_dir / "restarts.json" if paths.run_dir is not None else None
    if path is None or not path.is_file():
        return []
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    out = []
    for given in raw if isinstance(raw, list) else []:
        if not isinstance(given, dict):
            continue
        r = dict(given)
        t, exact = r.get("restored_t_s"), r.get("restored_stamp_ns")
        r["t_s"] = None
        if isinstance(exact, int) or isinstance(t, int | float):
            stamp = exact if isinstance(exact, int) else round(float(t or 0.0) * 1e9)
            r["t_s"] = (stamp - t0_ns) * 1e-9
            after = state_ns[state_ns > stamp]
            nxt = int(after[0]) if len(after) else None
            r["samples_without_fresh_torque"] = (
                int(np.count_nonzero((attitude_ns > stamp) & (attitude_ns < nxt)))
                if nxt is not None and len(attitude_ns) else None)
        out.append(r)
    return out


def _theta_true(paths: columns.LogPaths) -> np.ndarray | None:
    """θ of the plant's J_B in the run's config.yaml [kg m^2], if the log has one."""
    config = paths.run_dir / "config.yaml" if paths.run_dir is not None else None
    if config is None or not config.is_file():
        return None
    cfg = columns.read_yaml(config) or {}
    J = (cfg.get("plant") or {}).get("J_B") if isinstance(cfg, dict) else None
    return None if J is None else theta_from_inertia(np.array(J, dtype=float).reshape(3, 3))


#: ControllerState statuses of a stepped sample (OK, INITIALIZED, RESTARTED): its e is the
#: controller's view of that very sample
STEPPED_STATUS = (0, 1, 4)

#: how far a reference is brought to a truth stamp at most [s]: the controller's default
#: ``reference_max_age_s``; a truth sample with no reference that near is left out
REFERENCE_MAX_AGE_S = 0.5


def reference_at(ref_stamps: np.ndarray, ref: tuple[np.ndarray, ...], t_ns: np.ndarray,
                 max_age_s: float = REFERENCE_MAX_AGE_S
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reference at each stamp of ``t_ns`` [ns], as the controller pairs them: the
    reference of that very stamp when there is one (lockstep), else the newest one before it
    brought forward with its derivatives (``reference_buffer.taylor_step``, realtime), at
    most ``max_age_s`` [s] of it.

    Parameters
    ----------
    ref_stamps : (r,) int ndarray
        Reference stamps [ns], increasing.
    ref : 4 (r, 3) ndarrays
        q_d [-] and its three derivatives at those stamps.
    t_ns : (m,) int ndarray
        The stamps wanted [ns], increasing.

    Returns
    -------
    keep : (m,) bool ndarray
        Which stamps have a reference.
    q_d, q_d_dot : (k, 3) ndarrays
        q_d [-] and q̇_d [1/s] at the kept stamps.
    """
    from attitude_ctrl.reference_buffer import taylor_step

    if len(ref_stamps) == 0 or len(t_ns) == 0:
        return np.zeros(len(t_ns), bool), np.zeros((0, 3)), np.zeros((0, 3))
    idx = np.searchsorted(ref_stamps, t_ns, side="right") - 1
    keep = idx >= 0
    dt_ns = np.where(keep, t_ns - ref_stamps[np.maximum(idx, 0)], 0)
    keep &= dt_ns <= round(max_age_s * 1e9)
    i, h = idx[keep], (dt_ns[keep] * 1e-9)[:, None]
    q_d, q_d_dot, _q2, _q3 = taylor_step(ref[0][i], ref[1][i], ref[2][i], ref[3][i], h)
    return keep, q_d, q_d_dot


def _reference_columns(cols: Any, present: bool, topic: str
                       ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """(stamps [ns], (q_d, q̇_d, q̈_d, q⃛_d) per stamp) of the reference topic, empty
    without one; ``cols(topic, fields)`` decodes a topic's columns."""
    empty3 = np.zeros((0, 3))
    if not present:
        return np.zeros(0, np.int64), (empty3, empty3, empty3, empty3)
    names = ("q_d", "q_d_dot", "q_d_ddot", "q_d_dddot")
    rc = cols(topic, [c for n in names for c in _vec_cols(n)])
    ref_stamps, ri = _last_per_stamp(columns.stamps_of(rc))
    return ref_stamps, tuple(_stack(rc, n)[ri] for n in names)


def _truth_columns(cols: Any, schemas: dict[str, Any], truth_t: str, att_t: str
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int | None]:
    """(stamps [ns], q_true [-], ω [rad/s], unmatched torques or None) from /plant/truth;
    without it the attitude samples stand for q (no ω)."""
    empty3 = np.zeros((0, 3))
    if truth_t in schemas:
        # n_rejected_unmatched since the field exists (older logs lack it)
        counted = ["n_rejected_unmatched"] if "n_rejected_unmatched" in schemas[truth_t][1] \
            else []
        tc = cols(truth_t, [*_vec_cols("q"), *_vec_cols("omega"), *counted])
        stamps, ti = _last_per_stamp(columns.stamps_of(tc))
        unmatched = int(np.max(tc["n_rejected_unmatched"])) if counted and len(ti) else None
        return stamps, _stack(tc, "q")[ti], _stack(tc, "omega")[ti], unmatched
    if att_t in schemas:
        ac = cols(att_t, _vec_cols("q"))
        stamps, ai = _last_per_stamp(columns.stamps_of(ac))
        return stamps, _stack(ac, "q")[ai], empty3, None
    return np.zeros(0, np.int64), empty3, empty3, None


def load_series(paths: columns.LogPaths) -> LogSeries:
    """The report's series (``RunData``) and the attitudes for the 3D view of a checked log,
    decoded column-wise straight from the CDR bytes (``columns.decode_columns``, with the
    schema text stored in the log); LogError if the log has no states."""
    schemas = _schema_texts(paths)
    state_t, truth_t, ref_t, att_t = (itf.CONTROLLER_STATE.name, itf.PLANT_TRUTH.name,
                                      itf.REFERENCE.name, itf.ATTITUDE.name)
    wanted = [t for t in (state_t, truth_t, ref_t) if t in schemas]
    if state_t not in wanted:
        raise columns.LogError(f"{paths.where}: no {state_t} messages to report on")
    if truth_t not in wanted and att_t in schemas:
        wanted.append(att_t)
    link_t = itf.LINK_HEALTH.name
    if link_t in schemas:
        wanted.append(link_t)
    raw = columns.collect_topics(paths, wanted)
    stamp = ["header.stamp.sec", "header.stamp.nanosec"]

    def cols(topic: str, fields: list[str]) -> dict[str, np.ndarray]:
        ros_type, text = schemas[topic]
        return columns.decode_columns(ros_type, text, raw.pop(topic, []), stamp + fields)

    sc = cols(state_t, [*_vec_cols("e"), *_vec_cols("torque"), "theta_hat",
                        "n_rejected_attitude", "status"])
    ts, si = _last_per_stamp(columns.stamps_of(sc))
    if len(ts) == 0:
        raise columns.LogError(f"{paths.where}: no {state_t} messages to report on")
    e, tau = _stack(sc, "e")[si], _stack(sc, "torque")[si]
    theta = sc["theta_hat"].astype(float)[si]
    n_rej = int(sc["n_rejected_attitude"][si[-1]])
    stepped = np.isin(sc["status"][si], STEPPED_STATUS)
    del sc
    empty3 = np.zeros((0, 3))
    ref_stamps, ref = _reference_columns(cols, ref_t in schemas, ref_t)
    truth_stamps, q_true, omega, n_unmatched = _truth_columns(cols, schemas, truth_t, att_t)
    # the reference at each truth (or attitude) stamp, brought there as the controller does
    # (reference_at): e = q_d − q and ω̃ = ω_d − ω from the truth, in lockstep and realtime
    keep, q_d_at, q_d_dot_at = reference_at(ref_stamps, ref, truth_stamps)
    common, ia = truth_stamps[keep], np.flatnonzero(keep)
    has_truth = truth_t in schemas
    om = (omega_from_mrp_rates_batch(q_d_at, q_d_dot_at) - omega[ia]) if has_truth \
        else empty3
    e_truth = None
    if has_truth:   # on the state stamps: the plant stamps its truth with each sample
        e_truth = np.full_like(e, np.nan)
        pos = np.minimum(np.searchsorted(common, ts), max(len(common) - 1, 0))
        hit = (common[pos] == ts) if len(common) else np.zeros(len(ts), bool)
        # q_true in its set nearer q_d: the attitude's error whichever set the law tracks
        e_all = np.array([truth_error(a, b) for a, b in zip(q_d_at, q_true[ia], strict=True)])
        e_truth[hit] = e_all.reshape(-1, 3)[pos[hit]]
    link = None
    if link_t in schemas:
        counted = ["torque_unmatched"] if "torque_unmatched" in schemas[link_t][1] else []
        hc = cols(link_t, [*LINK_COUNTERS, "stale", *counted])
        link = link_summary(hc, hc["stale"])
        if counted and len(hc["torque_unmatched"]):
            n_unmatched = int(np.max(hc["torque_unmatched"]))
        del hc
    t0 = int(ts[0])  # realtime stamps are ROS (epoch) time: plot from the first sample
    run = RunData(
        t_state=(ts - t0) * 1e-9, e=e, theta_hat=theta, torque=tau,
        t_truth=((common - t0) * 1e-9 if has_truth else np.zeros(0)), omega_tilde=om,
        theta_true=_theta_true(paths), n_rejected_attitude=n_rej, link=link,
        n_rejected_unmatched=n_unmatched, e_truth=e_truth, stepped=stepped,
        adaptive=bool(np.isfinite(theta).any()),
        restarts=_restarts(paths, t0, ts, truth_stamps))
    return LogSeries(run, t0, (common - t0) * 1e-9, q_true[ia], q_d_at)


def load_run(bag_dir: Path | str | columns.LogPaths) -> RunData:
    """Read the series the report needs from a log (a bag folder, a run folder or one .mcap
    file, as ``attitude-log`` takes them): ``load_series(...).run``; LogError or BagError
    (ValueErrors) if unusable."""
    paths = columns.open_log(bag_dir, verify_crc=False)   # chunk CRCs are checked on reading
    return load_series(paths).run


def link_summary(counters: dict[str, Any], stale: Any = ()) -> dict[str, int] | None:
    """The HIL link's totals from its LinkHealth reports, as parsed values.

    ``counters`` maps each of ``LINK_COUNTERS`` to that field of every report (any
    sequence of integers), ``stale`` the reports' stale flags. The counters are cumulative,
    so a total is the largest value reported (the last report's, whatever the order).
    Returns None for no reports, else the totals, ``rejected`` (the sum of
    ``LINK_REJECTIONS``: frames dropped for a bad tag, a replayed sequence number, a bad CRC
    or a malformed frame), ``reports`` and ``stale_reports``.
    """
    n = len(counters[LINK_COUNTERS[0]])
    if n == 0:
        return None
    out = {name: int(np.max(np.asarray(counters[name], dtype=np.int64)))
           for name in LINK_COUNTERS}
    out["rejected"] = sum(out[name] for name in LINK_REJECTIONS)
    out["reports"] = n
    out["stale_reports"] = int(np.count_nonzero(np.asarray(stale, dtype=bool)))
    return out


def judged_error(d: RunData) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """(t [s], e [-], τ [N m], source) the run is judged by: e from the truth at the state
    stamps that have one (``RunData.e_truth``), else the controller's own e."""
    if d.e_truth is not None:
        ok = np.isfinite(d.e_truth).all(axis=1)
        if ok.any():
            return d.t_state[ok], d.e_truth[ok], d.torque[ok], "truth"
    return d.t_state, d.e, d.torque, "controller"


def summary(d: RunData) -> dict[str, Any]:
    """Final and RMS errors, settle times, torque peak and effort (``attitude_ctrl.metrics``,
    the campaigns' implementation too), judged from the truth where the log has it
    (``e_source``; the controller's own figures under ``controller``, and the largest
    difference between the two over the samples the controller stepped), and the final
    estimate of a law that adapts."""
    t, e, tau, source = judged_error(d)
    out: dict[str, Any] = {
        "samples": len(d.t_state),
        "t_start_s": float(d.t_state[0]), "t_end_s": float(d.t_state[-1]),
        "e_source": source,
        "e_final": e[-1].tolist(),
        **error_metrics(t, e, tau),
        "n_rejected_attitude": d.n_rejected_attitude,
    }
    if source == "truth" and d.e_truth is not None:
        ok = np.isfinite(d.e_truth).all(axis=1)
        if d.stepped is not None and (ok & d.stepped).any():
            ok &= d.stepped
        out["controller"] = {"e_final": d.e[-1].tolist(),
                             **error_metrics(d.t_state, d.e, d.torque)}
        out["e_controller_minus_truth_max"] = float(
            np.max(np.linalg.norm(d.e[ok] - d.e_truth[ok], axis=1)))
    if d.adaptive:
        out["theta_hat_final"] = dict(zip(THETA_ORDER, d.theta_hat[-1].tolist(), strict=True))
    if d.n_rejected_unmatched is not None:  # torques answering no sample of the plant's
        out["n_rejected_unmatched"] = d.n_rejected_unmatched
    if d.link is not None:  # a HIL run: the link's own rejections, before the controller
        out["n_rejected_link"] = d.link["rejected"]
        out["link"] = dict(d.link)
    if len(d.t_truth):
        w = np.linalg.norm(d.omega_tilde, axis=1)
        out.update(omega_tilde_norm_final_rad_s=float(w[-1]),
                   omega_tilde_rms_rad_s=float(np.sqrt(np.mean(w ** 2))))
    if d.theta_true is not None and d.adaptive:
        out["theta_true"] = dict(zip(THETA_ORDER, d.theta_true.tolist(), strict=True))
        out["theta_error_final"] = dict(zip(
            THETA_ORDER, (d.theta_hat[-1] - d.theta_true).tolist(), strict=True))
    # every node restart of the run (docs/supervision.md), with its place on the figures
    out["restarts"] = [{k: r.get(k) for k in RESTART_KEYS} for r in d.restarts]
    return out


#: what summary.json keeps of each restart
RESTART_KEYS = ("node", "cause", "exit_code", "wall_s", "t_s", "restored_seq",
                "restored_t_s", "back_after_s", "samples_without_fresh_torque", "extra")


def _figure(path: Path, t: np.ndarray, series: np.ndarray, labels: list[str], title: str,  # noqa: PLR0913  a figure's optional panels, keyword arguments with defaults
            ylabel: str, dashed: np.ndarray | None = None, lower: str | None = None,
            also: tuple[np.ndarray, np.ndarray] | None = None,
            marks: Sequence[tuple[float, str]] = ()) -> None:
    """One figure; ``lower`` adds a second panel: ``"norm_log"`` (the vector's norm on a
    log axis: convergence over decades; ``also`` (t, norm) is drawn there dotted) or
    ``"zoom"`` (the run after its first quarter, so that the start-up transient does not
    flatten the settling values)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nrows = 1 if lower is None else 2
    fig, axes = plt.subplots(nrows, 1, figsize=(8, 4.5 * nrows), dpi=110, squeeze=False)
    ax = axes[0, 0]
    for i, label in enumerate(labels):
        (line,) = ax.plot(t, series[:, i], label=label, linewidth=1.2)
        if dashed is not None:
            ax.axhline(dashed[i], color=line.get_color(), linestyle="--", linewidth=0.9)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", ncol=2 if len(labels) > 3 else 1, fontsize=8)
    if lower == "norm_log":
        low = axes[1, 0]
        norm = np.linalg.norm(series, axis=1)
        low.semilogy(t, np.where(norm > 0, norm, np.nan), color="k", linewidth=1.0)
        if also is not None:
            low.semilogy(also[0], np.where(also[1] > 0, also[1], np.nan), color="C3",
                         linestyle=":", linewidth=1.0, label="controller's own")
            low.legend(loc="best", fontsize=8)
        low.set_xlabel("time [s]")
        low.set_ylabel(f"|{labels[0].rstrip('0123456789')}| (log)")
        low.grid(True, which="both", alpha=0.3)
    elif lower == "zoom" and len(t) > 4:
        low = axes[1, 0]
        keep = t >= t[0] + 0.25 * (t[-1] - t[0])
        for i in range(series.shape[1]):
            (line,) = low.plot(t[keep], series[keep, i], linewidth=1.2)
            if dashed is not None:
                low.axhline(dashed[i], color=line.get_color(), linestyle="--", linewidth=0.9)
        low.set_xlabel("time [s]")
        low.set_ylabel(ylabel)
        low.set_title("after the first quarter of the run", fontsize=9)
        low.grid(True, alpha=0.3)
    for ax_ in axes[:, 0]:   # the restarts (docs/supervision.md): a line and its node
        for t_mark, label in marks:
            ax_.axvline(t_mark, color="0.4", linestyle="-.", linewidth=0.8)
            ax_.annotate(f"{label} restarted", (t_mark, 1.0), xycoords=("data", "axes fraction"),
                         rotation=90, va="top", ha="right", fontsize=7, color="0.3")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_figures(d: RunData, out_dir: Path, plot: RunData | None = None) -> None:
    """fig1..fig4 PNGs of ``plot`` (default ``d``; a thinned copy for long runs) and
    summary.json of ``d`` (every sample) into ``out_dir``."""
    p = d if plot is None else plot
    out_dir.mkdir(parents=True, exist_ok=True)
    t_e, e, _tau, source = judged_error(p)
    marks = [(r["t_s"], r["node"]) for r in d.restarts if r.get("t_s") is not None]
    _figure(out_dir / "fig1_attitude_error.png", t_e, e, ["e1", "e2", "e3"],
            "Attitude tracking error e = q_d - q" + (" (from truth; the controller's own "
                                                      "|e| dotted)" if source == "truth"
                                                      else " (as the controller reports)"),
            "e [-]", lower="norm_log",
            also=(p.t_state, np.linalg.norm(p.e, axis=1)) if source == "truth" else None,
            marks=marks)
    if len(p.t_truth):
        _figure(out_dir / "fig2_angular_velocity_error.png", p.t_truth, p.omega_tilde,
                ["w~1", "w~2", "w~3"], "Angular velocity tracking error (from truth)",
                "omega_d - omega [rad/s]", marks=marks)
    if p.adaptive:   # a law that does not adapt reports no estimate (NaN): no Fig. 3
        _figure(out_dir / "fig3_inertia_estimates.png", p.t_state, p.theta_hat,
                [f"theta_hat {n}" for n in THETA_ORDER],
                "Inertia estimates (true values dashed)", "theta_hat [kg m^2]",
                p.theta_true, lower="zoom", marks=marks)
    _figure(out_dir / "fig4_control_torque.png", p.t_state, p.torque,
            ["tau1", "tau2", "tau3"], "Control torque", "tau [N m]", marks=marks)
    (out_dir / "summary.json").write_text(json.dumps(summary(d), indent=2) + "\n",
                                          encoding="utf-8")


def write_report(bag_dir: Path, out_dir: Path | None = None) -> Path:
    """Write fig1..fig4 PNGs and summary.json for the log at ``bag_dir`` (``load_run``) into
    ``out_dir`` (default ``LogPaths.default_output("report")``: ``<run>/report``, else
    beside the bag folder, or ``<stem>_report`` beside a single .mcap file)."""
    paths = columns.resolve_log(bag_dir)
    out = Path(out_dir) if out_dir is not None else paths.default_output("report")
    if paths.inside_input(out):
        raise columns.LogError(f"refusing to write a report into the input {paths.where}")
    write_figures(load_run(paths), out)
    return out


def _decimated(d: RunData) -> RunData:
    """``d`` with at most PLOT_POINTS samples per series (stride), for drawing only."""
    def stride(n: int) -> slice:
        return slice(None, None, max(1, -(-n // PLOT_POINTS)))

    s, m = stride(len(d.t_state)), stride(len(d.t_truth))
    import dataclasses

    return dataclasses.replace(
        d, t_state=d.t_state[s], e=d.e[s], theta_hat=d.theta_hat[s], torque=d.torque[s],
        t_truth=d.t_truth[m], omega_tilde=d.omega_tilde[m],
        e_truth=None if d.e_truth is None else d.e_truth[s],
        stepped=None if d.stepped is None else d.stepped[s])


def default_report_dir(paths: columns.LogPaths) -> Path:
    """``<run>/report`` for a log inside a run folder, else ``<bag>/../report``; for a
    single .mcap file not in a run, ``<stem>_report`` beside it
    (``LogPaths.default_output``)."""
    return paths.default_output("report")


def write_log_report(log: str | os.PathLike[str], out_dir: Path | None = None) -> Path:
    """``attitude-log report``: figures (thinned to ``PLOT_POINTS``), summary.json and
    recording.rrd into ``out_dir`` (default ``default_report_dir``); LogError for an unusable
    log. Never writes into the bag folder."""
    paths = columns.open_log(log)
    out = Path(out_dir) if out_dir is not None else default_report_dir(paths)
    if paths.inside_input(out):
        raise columns.LogError(f"refusing to write a report into the input {paths.where}")
    series = load_series(paths)
    write_figures(series.run, out, plot=_decimated(series.run))
    write_rrd(series, out / RRD_NAME)
    return out


def summary_dict(log: str | os.PathLike[str]) -> dict[str, Any]:
    """summary.json's content for a log without writing anything (for tests and bench)."""
    return summary(load_series(columns.open_log(log)).run)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bag", type=Path, help="bag folder (metadata.yaml + MCAP), its run "
                        "folder, or one .mcap file (that file alone)")
    parser.add_argument("--out", type=Path, help="report folder (default: <run>/report, "
                        "<bag>/../report, or <stem>_report beside a single .mcap file)")
    args = parser.parse_args(argv)
    try:
        out = write_report(args.bag, args.out)
    except (BagError, columns.LogError) as exc:
        print(f"report: {exc}", file=sys.stderr)
        return 1
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
