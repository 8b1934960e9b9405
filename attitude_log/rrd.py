"""The Rerun recording of a run (``recording.rrd``), and the viewer that opens it.

What ``attitude-log report`` adds to the run report (``attitude_log.report``), from the same
columns (``report.load_series``). On the timeline ``sim_time`` (the recorded stamps, from the
first ControllerState): ``world/body/actual`` and ``world/body/desired`` (``Transform3D``
rotations of the body axes from the true and desired MRPs, with ``TransformAxes3D``), and
``plots/e`` (the controller's), ``plots/e_truth`` (q_d − q from the truth, where the log has
it), ``plots/omega_tilde``, ``plots/theta_hat`` (a law that adapts), ``plots/tau``
(``Scalars``).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from attitude_common.mrp import THETA_ORDER

if TYPE_CHECKING:
    from attitude_log.report import LogSeries

RRD_NAME = "recording.rrd"
TIMELINE = "sim_time"


def mrp_to_quat_batch(sigma: np.ndarray) -> np.ndarray:
    """Scalar-last unit quaternions (n,4) of MRP rows (n,3), as ``mrp.mrp_to_quat``."""
    s = np.einsum("ij,ij->i", sigma, sigma)
    return np.column_stack((2.0 * sigma / (1.0 + s)[:, None], (1.0 - s) / (1.0 + s)))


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
    ok = (np.isfinite(d.e_truth).all(axis=1) if d.e_truth is not None
          else np.zeros(len(d.t_state), bool))
    plots = (("e", d.t_state, d.e, ["e1", "e2", "e3"]),
             ("e_truth", d.t_state[ok], d.e_truth[ok] if d.e_truth is not None else d.e[ok],
              ["e1 (truth)", "e2 (truth)", "e3 (truth)"]),
             ("omega_tilde", d.t_truth, d.omega_tilde, ["w~1", "w~2", "w~3"]),
             ("theta_hat", d.t_state if d.adaptive else d.t_state[:0], d.theta_hat,
              list(THETA_ORDER)),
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
