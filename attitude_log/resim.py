"""``attitude-log resim``: feed a recorded run into a fresh controller process and compare.

A new ``controller_node`` runs in its own process with the recorded controller parameters
(``<run>/params/controller.yaml``, else the ``controller`` section of ``config.yaml``),
optionally overridden by a parameter file, on topics remapped to a private prefix (a live
stack on the same domain is not disturbed). The recorded ``/reference`` and ``/attitude``
CDR bytes are published in stamp order, one attitude sample at a time, each waiting for the
controller's answer (lockstep). Its ``/torque_cmd`` and ``/controller/state`` are recorded
into ``<out>/bag`` and compared sample by sample (by stamp) with the recorded ones: the
largest |Δτ| [N m] and |Δθ̂| [kg m²]. A lockstep log with unchanged parameters matches
exactly (0); otherwise a comparison report (figures, comparison.json) is written.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import yaml

from attitude_common import interfaces as itf
from attitude_common.process import stop_process
from attitude_log import columns
from attitude_log.columns import LogError, LogPaths
from attitude_log.schema import TIMELINE_RECEPTION, TIMELINE_SIM, message_definition_text
from attitude_log.writer import BagWriter

ANSWER_TIMEOUT_S = 10.0     # longest wait for the controller's answer to one sample [s]
MATCH_TIMEOUT_S = 30.0      # longest wait for the controller process to be matched [s]


@dataclass
class ResimResult:
    """The outcome of one re-simulation."""

    out_dir: Path
    samples_fed: int
    samples_compared: int
    max_torque_diff_N_m: float
    max_theta_diff_kg_m2: float
    params_changed: bool
    report_written: bool

    @property
    def exact(self) -> bool:
        return self.max_torque_diff_N_m == 0.0 and self.max_theta_diff_kg_m2 == 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"out_dir": str(self.out_dir), "samples_fed": self.samples_fed,
                "samples_compared": self.samples_compared,
                "max_torque_diff_N_m": self.max_torque_diff_N_m,
                "max_theta_hat_diff_kg_m2": self.max_theta_diff_kg_m2,
                "params_changed": self.params_changed, "exact": self.exact}


def _ros_params(doc: Any, source: Path) -> dict[str, Any]:
    """The parameter mapping of a params file (``node: {ros__parameters: {...}}`` or
    ``/**: ...``) or of a flat ``{name: value}`` mapping."""
    if not isinstance(doc, dict):
        raise LogError(f"{source}: not a parameter mapping")
    for key in ("controller", "/controller", "/**"):
        section = doc.get(key)
        if isinstance(section, dict) and isinstance(section.get("ros__parameters"), dict):
            return dict(section["ros__parameters"])
    if any(isinstance(v, dict) and "ros__parameters" in v for v in doc.values()):
        raise LogError(f"{source}: no parameters for node 'controller' in it")
    return dict(doc)


def recorded_params(paths: LogPaths) -> dict[str, Any]:
    """The controller parameters the run used ({} when the log is not in a run folder)."""
    if paths.run_dir is None:
        return {}
    params_file = paths.run_dir / "params" / "controller.yaml"
    if params_file.is_file():
        return _ros_params(columns.read_yaml(params_file), params_file)
    cfg = columns.read_yaml(paths.run_dir / "config.yaml") or {}
    return dict(cfg.get("controller") or {}) if isinstance(cfg, dict) else {}


def merged_params(paths: LogPaths, override: Path | None) -> tuple[dict[str, Any], bool]:
    """(parameters for the fresh controller, whether ``override`` changed any)."""
    from attitude_common.params import NodeConfigError
    from attitude_ctrl.node_params import RUN_WIRING, controller_specs

    recorded = recorded_params(paths)
    extra = _ros_params(columns.read_yaml(override), override) if override is not None else {}
    law = extra.get("law", recorded.get("law"))
    try:  # the law's parameters (the paper's, or a hosted law's own)
        known = {p.name for p in controller_specs(law if isinstance(law, str) else None)}
    except NodeConfigError as exc:
        raise LogError(f"the run's controller: {exc}") from None
    # (never the run's checkpoint: a resim starts from the log's first sample)
    base = {k: v for k, v in recorded.items() if k in known and k not in RUN_WIRING}
    changed = False
    if override is not None:
        unknown = sorted(set(extra) - known - {"use_sim_time"})
        if unknown:
            raise LogError(f"{override}: the controller has no parameter {unknown[0]!r} "
                           f"(it has {sorted(known)})")
        extra.pop("use_sim_time", None)
        changed = any(base.get(k) != v for k, v in extra.items())
        base.update(extra)
    return base, changed


def _free_dir(path: Path) -> Path:
    """``path``, or ``path-2``, ``path-3``... the first that does not exist."""
    candidate, i = path, 1
    while candidate.exists():
        i += 1
        candidate = path.with_name(f"{path.name}-{i}")
    return candidate


def _state_arrays(datas: list[bytes], text: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps [ns], torque (n,3), theta_hat (n,6)) of ControllerState bytes, last per stamp."""
    cols = columns.decode_columns(itf.CONTROLLER_STATE.type, text, datas,
                                 ["header.stamp.sec", "header.stamp.nanosec", "torque.x",
                                  "torque.y", "torque.z", "theta_hat"])
    stamps = columns.stamps_of(cols)
    rev = stamps[::-1]
    uniq, idx = np.unique(rev, return_index=True)
    idx = len(stamps) - 1 - idx
    tau = np.column_stack([cols[f"torque.{c}"] for c in "xyz"])[idx]
    return uniq, tau, cols["theta_hat"][idx]


def resim(log: str | os.PathLike[str], params: Path | None = None,  # noqa: PLR0915  the feeder: set up, feed in stamp order, compare
          out_dir: Path | None = None, answer_timeout_s: float = ANSWER_TIMEOUT_S,
          progress: Any = None) -> ResimResult:
    """Re-simulate ``log`` (module docstring); LogError for an unusable log, bad parameters
    or a controller that fails or stops answering."""
    paths = columns.open_log(log)
    summary = columns.log_info(paths, verify_crc=False)
    for spec in (itf.ATTITUDE, itf.REFERENCE, itf.CONTROLLER_STATE):
        if spec.name not in summary.topics:
            raise LogError(f"{paths.where}: no {spec.name} messages; cannot re-simulate")
    values, changed = merged_params(paths, Path(params) if params else None)
    lockstep = values.get("time_mode", "lockstep") == "lockstep"
    out = _free_dir(Path(out_dir).absolute() if out_dir else paths.default_output("resim"))
    if paths.inside_input(out):
        raise LogError(f"refusing to write into the input {paths.where}")
    attitudes, refs, rec = _recorded_inputs(paths)
    proc, log_file, topic = _spawn_controller(out, values)
    import rclpy
    from rclpy.node import Node

    from attitude_common.ros_util import private_context

    context = private_context()
    node = Node("attitude_log_resim", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    answers: dict[str, dict[int, bytes]] = {itf.TORQUE.name: {}, itf.CONTROLLER_STATE.name: {}}
    # a lockstep log's bag is on sim time (log time = header stamp), as the recorder writes it
    writer = BagWriter(out / "bag", timeline=TIMELINE_SIM if lockstep else TIMELINE_RECEPTION)

    def record(name: str, cls_type: str, data: bytes) -> None:
        now = node.get_clock().now().nanoseconds
        writer.write(name, cls_type, data, columns.stamp_ns(data) if lockstep else now, now)

    def controller_failed() -> None:
        if proc.poll() is not None:
            log_file.flush()
            tail = (out / "controller.log").read_text(errors="replace").strip().splitlines()
            raise LogError(f"the controller exited with code {proc.returncode}: "
                           f"{tail[-1] if tail else '(no output)'}")

    try:
        pub_att, pub_ref = _endpoints(node, executor, topic, answers, record, controller_failed)
        fed = 0
        ref_stamps = {columns.stamp_ns(r) for r in refs}
        ri = 0
        for att in attitudes:
            stamp = columns.stamp_ns(att)
            while ri < len(refs) and columns.stamp_ns(refs[ri]) <= stamp:
                record(itf.REFERENCE.name, itf.REFERENCE.type, refs[ri])
                pub_ref.publish(refs[ri])
                ri += 1
            record(itf.ATTITUDE.name, itf.ATTITUDE.type, att)
            pub_att.publish(att)
            fed += 1
            if lockstep and stamp not in ref_stamps:
                continue   # a lockstep controller keeps it waiting for its reference
            deadline = time.monotonic() + answer_timeout_s
            while stamp not in answers[itf.CONTROLLER_STATE.name]:
                controller_failed()
                if time.monotonic() > deadline:
                    raise LogError(f"the controller did not answer the sample stamped "
                                   f"{stamp * 1e-9:.6f} s within {answer_timeout_s:g} s")
                executor.spin_once(timeout_sec=0.01)
            if progress is not None and fed % 1000 == 0:
                progress(fed, len(attitudes))
    finally:
        stop_process(proc, 10.0)
        log_file.close()
        node.destroy_node()
        rclpy.shutdown(context=context)
        writer.close()

    state_text = message_definition_text(itf.CONTROLLER_STATE.type)
    new = _state_arrays(list(answers[itf.CONTROLLER_STATE.name].values()), state_text)
    return _compare(out, rec, new, fed, changed)


def _recorded_inputs(paths: LogPaths) -> tuple[list[bytes], list[bytes],
                                               tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The log's attitude samples and references (CDR, in stamp order) and its recorded
    controller answers (stamps [ns], τ_B [N·m], θ̂ [kg·m²])."""
    raw = columns.collect_topics(paths, [itf.ATTITUDE.name, itf.REFERENCE.name,
                                        itf.CONTROLLER_STATE.name])
    attitudes = sorted(raw[itf.ATTITUDE.name], key=columns.stamp_ns)
    refs = sorted(raw[itf.REFERENCE.name], key=columns.stamp_ns)
    state_text = message_definition_text(itf.CONTROLLER_STATE.type)
    return attitudes, refs, _state_arrays(raw.pop(itf.CONTROLLER_STATE.name), state_text)


def _endpoints(node: Any, executor: Any, topic: dict[str, str],
               answers: dict[str, dict[int, bytes]], record: Any,
               controller_failed: Any) -> tuple[Any, Any]:
    """The feeder's publishers (attitude, reference) and its subscriptions to the fresh
    controller's answers (kept in ``answers`` by stamp and recorded), matched."""
    from attitude_common.ros_util import qos_profile
    from msg_defs.msg import AttitudeMRP, AttitudeReference, ControllerState, TorqueCommand

    def on(name: str, cls_type: str) -> Any:
        def cb(data: bytes) -> None:
            answers[name][columns.stamp_ns(data)] = data
            record(name, cls_type, data)
        return cb

    pub_att = node.create_publisher(AttitudeMRP, topic[itf.ATTITUDE.name],
                                    qos_profile(itf.ATTITUDE))
    pub_ref = node.create_publisher(AttitudeReference, topic[itf.REFERENCE.name],
                                    qos_profile(itf.REFERENCE))
    node.create_subscription(TorqueCommand, topic[itf.TORQUE.name],
                             on(itf.TORQUE.name, itf.TORQUE.type),
                             qos_profile(itf.TORQUE), raw=True)
    node.create_subscription(ControllerState, topic[itf.CONTROLLER_STATE.name],
                             on(itf.CONTROLLER_STATE.name, itf.CONTROLLER_STATE.type),
                             qos_profile(itf.CONTROLLER_STATE), raw=True)
    _wait_matched(node, executor, (pub_att, pub_ref),
                  (topic[itf.TORQUE.name], topic[itf.CONTROLLER_STATE.name]),
                  controller_failed)
    return pub_att, pub_ref


def _wait_matched(node: Any, executor: Any, pubs: tuple[Any, ...], answer_topics: tuple[str, ...],
                  controller_failed: Any) -> None:
    """Spin until the controller subscribes to ``pubs`` and publishes on ``answer_topics``
    (LogError after MATCH_TIMEOUT_S [s] or if it exits), then 0.5 s more to settle."""
    deadline = time.monotonic() + MATCH_TIMEOUT_S
    while (any(p.get_subscription_count() == 0 for p in pubs)
           or any(node.count_publishers(t) == 0 for t in answer_topics)):
        controller_failed()
        if time.monotonic() > deadline:
            raise LogError(f"the controller process did not come up within "
                           f"{MATCH_TIMEOUT_S:g} s")
        executor.spin_once(timeout_sec=0.05)
    end = time.monotonic() + 0.5   # endpoints matched both ways: let them settle
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)


def _spawn_controller(out: Path, values: dict[str, Any]
                      ) -> tuple[subprocess.Popen[bytes], IO[str], dict[str, str]]:
    """Make ``out`` (with params/controller.yaml) and start a controller node on private
    topic names; returns (process, its open log file, {recorded topic: private topic})."""
    out.mkdir(parents=True)
    (out / "params").mkdir()
    params_file = out / "params" / "controller.yaml"
    # the run's min_torque_subscribers counted the plant and the recorder; here only this
    # process listens
    params_file.write_text(yaml.safe_dump({"controller": {"ros__parameters": {
        **values, "use_sim_time": False, "min_torque_subscribers": 1}}}, sort_keys=False),
        encoding="utf-8")
    prefix = f"/attitude_log_resim_{os.getpid()}"
    topic = {s.name: prefix + s.name for s in (itf.ATTITUDE, itf.REFERENCE, itf.TORQUE,
                                               itf.CONTROLLER_STATE, itf.CONTROLLER_STATUS)}
    cmd = [sys.executable, "-m", "attitude_ctrl.controller_node", "--ros-args",
           "--params-file", str(params_file),
           *[a for old, new in topic.items() for a in ("-r", f"{old}:={new}")]]
    log_file = open(out / "controller.log", "w", encoding="utf-8")  # noqa: SIM115
    proc = subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"), start_new_session=True)
    return proc, log_file, topic


def _max_diff(a: np.ndarray, b: np.ndarray) -> float:
    """max |a − b|, where NaN on both sides (θ̂ of a law that does not adapt) is equal and
    NaN on one side only is a difference (inf)."""
    d = np.abs(a - b)
    both = np.isnan(a) & np.isnan(b)
    d = np.where(both, 0.0, np.where(np.isnan(d), np.inf, d))
    return float(np.max(d)) if d.size else 0.0


def _compare(out: Path, rec: tuple[np.ndarray, np.ndarray, np.ndarray],
             new: tuple[np.ndarray, np.ndarray, np.ndarray], fed: int,
             changed: bool) -> ResimResult:
    """Recorded vs re-simulated (stamps [ns], τ_B [N·m], θ̂ [kg·m²]) on the common stamps:
    the ResimResult, comparison.json and, when they differ or parameters changed, the
    figures."""
    rec_t, rec_tau, rec_theta = rec
    new_t, new_tau, new_theta = new
    common, ia, ib = np.intersect1d(rec_t, new_t, assume_unique=True, return_indices=True)
    if len(common) == 0:
        raise LogError("no re-simulated sample has the stamp of a recorded one")
    d_tau = _max_diff(rec_tau[ia], new_tau[ib])
    d_theta = _max_diff(rec_theta[ia], new_theta[ib])
    result = ResimResult(out, fed, len(common), d_tau, d_theta, changed, False)
    if changed or not result.exact:
        t = (common - common[0]) * 1e-9
        _compare_figures(out, t, rec_tau[ia], new_tau[ib], rec_theta[ia], new_theta[ib])
        result.report_written = True
    (out / "comparison.json").write_text(json.dumps(result.as_dict(), indent=2) + "\n",
                                         encoding="utf-8")
    return result


def _compare_figures(out: Path, t: np.ndarray, tau_a: np.ndarray, tau_b: np.ndarray,
                     th_a: np.ndarray, th_b: np.ndarray) -> None:
    """torque_compare.png and theta_hat_compare.png: recorded (solid) vs resim (dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from attitude_common.mrp import THETA_ORDER

    for name, a, b, labels, unit in (
            ("torque_compare.png", tau_a, tau_b, ["tau1", "tau2", "tau3"], "tau [N m]"),
            ("theta_hat_compare.png", th_a, th_b, list(THETA_ORDER), "theta_hat [kg m^2]")):
        fig, (ax, axd) = plt.subplots(2, 1, figsize=(8, 6), dpi=110, sharex=True)
        for i, label in enumerate(labels):
            (line,) = ax.plot(t, a[:, i], linewidth=1.1, label=f"{label} recorded")
            ax.plot(t, b[:, i], "--", color=line.get_color(), linewidth=1.1,
                    label=f"{label} resim")
            axd.plot(t, b[:, i] - a[:, i], color=line.get_color(), linewidth=1.0)
        ax.set_ylabel(unit)
        ax.set_title("recorded (solid) vs re-simulated (dashed)")
        ax.legend(fontsize=7, ncol=2)
        ax.grid(True, alpha=0.3)
        axd.set_ylabel("resim - recorded")
        axd.set_xlabel("time [s]")
        axd.grid(True, alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / name)
        plt.close(fig)
