"""``attitude-log report``: the run report (``launch_scripts.report``) plus a Rerun recording.

The figures and summary.json are those of ``report.write_report`` (same figure and summary
functions, same series); the series are decoded with numpy straight from the CDR bytes
(``log_io.decode_columns``) instead of one rclpy message object per sample, so a one-hour
100 Hz log reports in seconds and well under 1 GiB. Plots of more than ``PLOT_POINTS``
samples are decimated by striding; the summary always uses every sample.

The Rerun recording (``recording.rrd``) has, on the timeline ``sim_time`` (the recorded
stamps, from the first ControllerState): ``world/body/actual`` and ``world/body/desired``
(``Transform3D`` rotations of the body axes from the true and desired MRPs, with
``TransformAxes3D``), and ``plots/e``, ``plots/omega_tilde``, ``plots/theta_hat``,
``plots/tau`` (``Scalars``).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from attitude_ctrl import interfaces as itf
from attitude_ctrl.mrp import THETA_ORDER, theta_from_inertia
from launch_scripts import log_io, report
from launch_scripts.log_io import LogError, LogPaths

PLOT_POINTS = 50_000          # largest number of samples drawn per plotted series
RRD_NAME = "recording.rrd"
TIMELINE = "sim_time"
VEC = ("x", "y", "z")


def _vec_cols(prefix: str) -> list[str]:
    return [f"{prefix}.{c}" for c in VEC]


def _stack(cols: dict[str, np.ndarray], prefix: str) -> np.ndarray:
    return np.column_stack([cols[k] for k in _vec_cols(prefix)]).astype(float)


def _last_per_stamp(stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique stamps and, for each, the index of its last occurrence (a repeated
    stamp keeps the last message, as ``report.load_run`` does)."""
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


def mrp_to_quat_batch(sigma: np.ndarray) -> np.ndarray:
    """Scalar-last unit quaternions (n,4) of MRP rows (n,3), as ``mrp.mrp_to_quat``."""
    s = np.einsum("ij,ij->i", sigma, sigma)
    return np.column_stack((2.0 * sigma / (1.0 + s)[:, None], (1.0 - s) / (1.0 + s)))


@dataclass
class LogSeries:
    """Everything the report and the Rerun view draw, on the stamps of each topic."""

    run: report.RunData
    t0_ns: int                    # stamp of the first ControllerState [ns]
    t_attitude: np.ndarray        # (a,) [s from t0]: true and desired attitude
    q_true: np.ndarray            # (a,3) MRP from PlantTruth (or AttitudeMRP without truth)
    q_desired: np.ndarray         # (a,3) q_d at the same stamps


def _schema_texts(paths: LogPaths) -> dict[str, tuple[str, str]]:
    """{topic: (ros type, schema text)} from the MCAP summaries."""
    out: dict[str, tuple[str, str]] = {}
    for file in paths.files():
        with open(file, "rb") as stream:
            summary = log_io._open_reader(file, stream).get_summary()
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            out[ch.topic] = (schema.name, schema.data.decode("utf-8"))
    return out


def load_series(paths: LogPaths) -> LogSeries:
    """The report's series (``report.RunData``, same values as ``report.load_run``) and the
    attitudes for the 3D view, decoded column-wise; LogError if the log has no states."""
    schemas = _schema_texts(paths)
    state_t, truth_t, ref_t, att_t = (itf.CONTROLLER_STATE.name, itf.PLANT_TRUTH.name,
                                      itf.REFERENCE.name, itf.ATTITUDE.name)
    wanted = [t for t in (state_t, truth_t, ref_t) if t in schemas]
    if state_t not in wanted:
        raise LogError(f"{paths.where}: no {state_t} messages to report on")
    if truth_t not in wanted and att_t in schemas:
        wanted.append(att_t)
    link_t = itf.LINK_HEALTH.name
    if link_t in schemas:
        wanted.append(link_t)
    raw = log_io.collect_topics(paths, wanted)
    stamp = ["header.stamp.sec", "header.stamp.nanosec"]

    def cols(topic: str, fields: list[str]) -> dict[str, np.ndarray]:
        ros_type, text = schemas[topic]
        return log_io.decode_columns(ros_type, text, raw.pop(topic, []), stamp + fields)

    sc = cols(state_t, [*_vec_cols("e"), *_vec_cols("torque"), "theta_hat",
                        "n_rejected_attitude"])
    ts, si = _last_per_stamp(log_io.stamps_of(sc))
    if len(ts) == 0:
        raise LogError(f"{paths.where}: no {state_t} messages to report on")
    e, tau = _stack(sc, "e")[si], _stack(sc, "torque")[si]
    theta = sc["theta_hat"].astype(float)[si]
    n_rej = int(sc["n_rejected_attitude"][si[-1]])
    del sc
    empty3 = np.zeros((0, 3))
    ref_stamps, q_d, q_d_dot = np.zeros(0, np.int64), empty3, empty3
    if ref_t in schemas:
        rc = cols(ref_t, [*_vec_cols("q_d"), *_vec_cols("q_d_dot")])
        ref_stamps, ri = _last_per_stamp(log_io.stamps_of(rc))
        q_d, q_d_dot = _stack(rc, "q_d")[ri], _stack(rc, "q_d_dot")[ri]
    truth_stamps, q_true, omega = np.zeros(0, np.int64), empty3, empty3
    if truth_t in schemas:
        tc = cols(truth_t, [*_vec_cols("q"), *_vec_cols("omega")])
        truth_stamps, ti = _last_per_stamp(log_io.stamps_of(tc))
        q_true, omega = _stack(tc, "q")[ti], _stack(tc, "omega")[ti]
    elif att_t in schemas:
        ac = cols(att_t, _vec_cols("q"))
        truth_stamps, ai = _last_per_stamp(log_io.stamps_of(ac))
        q_true = _stack(ac, "q")[ai]
    # ω̃ = ω_d − ω at stamps with both truth and reference (as report.load_run)
    common, ia, ib = np.intersect1d(truth_stamps, ref_stamps, assume_unique=True,
                                    return_indices=True)
    has_truth = truth_t in schemas
    om = (omega_from_mrp_rates_batch(q_d[ib], q_d_dot[ib]) - omega[ia]) if has_truth \
        else empty3
    link = None
    if link_t in schemas:
        hc = cols(link_t, [*report.LINK_COUNTERS, "stale"])
        link = report.link_summary(hc, hc["stale"])
        del hc
    t0 = int(ts[0])
    theta_true = None
    if paths.run_dir is not None:
        cfg = log_io.read_yaml(paths.run_dir / "config.yaml") or {}
        J = (cfg.get("plant") or {}).get("J_B") if isinstance(cfg, dict) else None
        if J is not None:
            theta_true = theta_from_inertia(np.array(J, dtype=float).reshape(3, 3))
    run = report.RunData(
        t_state=(ts - t0) * 1e-9, e=e, theta_hat=theta, torque=tau,
        t_truth=((common - t0) * 1e-9 if has_truth else np.zeros(0)), omega_tilde=om,
        theta_true=theta_true, n_rejected_attitude=n_rej, link=link)
    return LogSeries(run, t0, (common - t0) * 1e-9, q_true[ia], q_d[ib])


def _decimated(d: report.RunData) -> report.RunData:
    """``d`` with at most PLOT_POINTS samples per series (stride), for drawing only."""
    def stride(n: int) -> slice:
        return slice(None, None, max(1, -(-n // PLOT_POINTS)))

    s, m = stride(len(d.t_state)), stride(len(d.t_truth))
    return report.RunData(d.t_state[s], d.e[s], d.theta_hat[s], d.torque[s], d.t_truth[m],
                          d.omega_tilde[m], d.theta_true, d.n_rejected_attitude, d.link)


def write_figures(d: report.RunData, out_dir: Path) -> None:
    """The four PNGs and summary.json of ``report.write_report``, from ``d`` (plots thinned)."""
    report.write_figures(d, out_dir, plot=_decimated(d))


def write_rrd(series: LogSeries, path: Path, application_id: str = "attitude_stack") -> Path:
    """The Rerun recording of ``series`` at ``path`` (see the module docstring)."""
    import rerun as rr

    d = series.run
    rec = rr.RecordingStream(application_id, recording_id=f"attitude-log:{path}")
    rec.save(str(path))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for name, q in (("actual", series.q_true), ("desired", series.q_desired)):
        entity = f"world/body/{name}"
        rec.log(entity, rr.TransformAxes3D(1.0 if name == "actual" else 0.7), static=True)
        if len(q):
            rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE,
                                                            duration=series.t_attitude)],
                             columns=rr.Transform3D.columns(quaternion=mrp_to_quat_batch(q)))
    plots = (("e", d.t_state, d.e, ["e1", "e2", "e3"]),
             ("omega_tilde", d.t_truth, d.omega_tilde, ["w~1", "w~2", "w~3"]),
             ("theta_hat", d.t_state, d.theta_hat, list(THETA_ORDER)),
             ("tau", d.t_state, d.torque, ["tau1", "tau2", "tau3"]))
    for name, t, values, labels in plots:
        if not len(t):
            continue
        entity = f"plots/{name}"
        rec.log(entity, rr.SeriesLines(names=labels), static=True)
        rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                         columns=rr.Scalars.columns(scalars=np.ascontiguousarray(values)))
    rec.flush()
    rec.disconnect()
    return path


def default_report_dir(paths: LogPaths) -> Path:
    """``<run>/report`` for a log inside a run folder, else ``<bag>/../report``; for a
    single .mcap file not in a run, ``<stem>_report`` beside it
    (``LogPaths.default_output``)."""
    return paths.default_output("report")


def write_log_report(log: str | os.PathLike[str], out_dir: Path | None = None) -> Path:
    """``attitude-log report``: figures, summary.json and recording.rrd into ``out_dir``
    (default ``default_report_dir``); LogError for an unusable log. Never writes into the
    bag folder."""
    paths = log_io.open_log(log)
    out = Path(out_dir) if out_dir is not None else default_report_dir(paths)
    if paths.inside_input(out):
        raise LogError(f"refusing to write a report into the input {paths.where}")
    series = load_series(paths)
    write_figures(series.run, out)
    write_rrd(series, out / RRD_NAME)
    return out


def has_display() -> bool:
    """True where a viewer window can open (X11 or Wayland display set)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_viewer(rrd: Path) -> str:
    """Start the Rerun viewer on ``rrd`` in the background where a display exists; the
    message to show the user either way."""
    if not has_display():
        return (f"no display (DISPLAY/WAYLAND_DISPLAY unset): not starting the viewer; open "
                f"{rrd} with `rerun {rrd}` on a machine with a display")
    exe = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    subprocess.Popen([exe, str(rrd)], start_new_session=True,
                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return f"started the Rerun viewer on {rrd}"


def summary_dict(log: str | os.PathLike[str]) -> dict[str, Any]:
    """summary.json's content for a log without writing anything (for tests and bench)."""
    return report.summary(load_series(log_io.open_log(log)).run)
