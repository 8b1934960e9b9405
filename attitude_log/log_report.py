"""``attitude-log report``: the run report (``attitude_log.report``) plus a Rerun recording.

The figures and summary.json are those of ``report.write_report`` (same figure and summary
functions, same loader ``report.load_series``, which decodes the series with numpy straight
from the CDR bytes, ``columns.decode_columns``), so a one-hour 100 Hz log reports in seconds
and well under 1 GiB. Plots of more than ``PLOT_POINTS``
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
from pathlib import Path
from typing import Any

import numpy as np

from attitude_common.mrp import THETA_ORDER
from attitude_log import columns, report
from attitude_log.columns import LogError, LogPaths
from attitude_log.report import LogSeries, load_series, omega_from_mrp_rates_batch

__all__ = ["LogSeries", "load_series", "mrp_to_quat_batch", "omega_from_mrp_rates_batch",
           "write_log_report", "write_rrd"]

PLOT_POINTS = 50_000          # largest number of samples drawn per plotted series
RRD_NAME = "recording.rrd"
TIMELINE = "sim_time"


def mrp_to_quat_batch(sigma: np.ndarray) -> np.ndarray:
    """Scalar-last unit quaternions (n,4) of MRP rows (n,3), as ``mrp.mrp_to_quat``."""
    s = np.einsum("ij,ij->i", sigma, sigma)
    return np.column_stack((2.0 * sigma / (1.0 + s)[:, None], (1.0 - s) / (1.0 + s)))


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
    paths = columns.open_log(log)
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
    return report.summary(load_series(columns.open_log(log)).run)
