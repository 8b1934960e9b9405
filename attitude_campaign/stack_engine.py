"""The ``stack`` engine: each trial a real lockstep run of the nodes, with its MCAP log.

A trial's scenario (``TrialSpec.scenario``, the launcher's format) is written to
``<logs>/scenarios/<index>-<controller>.yaml`` and flown by the launcher in its own process
(``python -m launch_scripts.launcher run FILE --out <logs>/<index>-<controller>``), on a DDS
domain that no other run on this machine holds (``attitude_common.domains``), discovery
on this host only. Its metrics come from the recorded log through the project's log loader
(``attitude_log.report.load_series``) and the core engines' rules (the divergence stop, then
``trial.result_from_series``), so every engine reports the same numbers for the same e, τ,
θ̂. The stack flies the stack's own controller node with the registry's law
(``attitude_ctrl.registry``): ``paper`` as the scenario says, ``known_inertia`` and
``nominal_inertia`` with adaptation off and θ̂(0) = θ of the true or the nominal inertia,
``filtered_pd`` and a user's law with their parameters. ``mrp_feedback`` needs a measured
rate, which the stack has no sensor for: campaigns fly it on the core engine.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from attitude_campaign.campaign import CampaignError

#: ControllerState.STATUS_RESTARTED (msg_defs): the first sample after a gap > max_step_s
STATUS_RESTARTED = 4


class StackTrialError(RuntimeError):
    """The launcher failed for a trial; the message holds the tail of its output."""


def flies(controller: str, options: Mapping[str, Any] | None = None) -> bool:
    """True when the stack can fly ``controller`` (``attitude_ctrl.registry.stack_flies``:
    every law the controller node hosts, i.e. all but one that needs a rate measurement)."""
    from attitude_ctrl import registry

    try:
        return registry.stack_flies(registry.lookup(controller, options))
    except Exception:  # an unknown controller or a law that does not load: no node either
        return False


def check_controllers(controllers: Mapping[str, Any]) -> None:
    """CampaignError naming a controller the stack cannot fly (before any trial starts)."""
    bad = [c for c, opts in controllers.items() if not flies(c, opts)]
    if bad:
        raise CampaignError(f"engine stack: controller {', '.join(bad)} has no node (it needs "
                            f"a measured rate, which the stack has no sensor for; use "
                            f"--engine core)")


def run_dir_of(logs: Path, index: int, controller: str) -> Path:
    """The launcher's run folder of one trial (its log is ``<run>/bag``)."""
    return Path(logs) / f"{index:06d}-{controller}"


def trial_scenario(spec: Any, controller: str = "paper",
                   options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The trial's scenario as the launcher reads it: lockstep, recorded, no run report, the
    controller section set from the registry's entry (``attitude_ctrl.registry``) by the
    rule of ``trial.controller_law``: the scenario's section (only its host parameters for a
    law whose parameters are its options: ``filtered_pd``, a user's), the law, the inputs
    (θ̂(0) = the true or the nominal inertia), the options' ``law_params``, the fixed
    parameters (adaptation off)."""
    import copy

    from attitude_common.mrp import theta_from_inertia
    from attitude_ctrl import registry
    from attitude_ctrl.node_params import HOST_PARAMS
    from sim_plant.dynamics import PAPER_INERTIA_B

    entry = registry.lookup(controller, options)
    raw = copy.deepcopy(dict(spec.scenario))
    raw.update(mode="lockstep", record=True, report=False, name=f"trial{spec.index:06d}")
    given = raw.get("controller") or {}
    if entry.law_options:  # the law's parameters are its options: the host's kept alone
        host = {s.name for s in HOST_PARAMS}
        ctrl = {k: v for k, v in given.items() if k in host}
    else:
        ctrl = dict(given)
    ctrl["law"] = entry.law
    J = None
    if "theta_true" in entry.inputs:
        J = (raw.get("plant") or {}).get("J_B", PAPER_INERTIA_B)
    elif "nominal_inertia" in entry.inputs:
        J = (options or {}).get("nominal_inertia_B")
        if J is None:
            raise ValueError(f"{controller}: needs the nominal inertia (option "
                             f"nominal_inertia_B)")
    if J is not None:
        theta = theta_from_inertia(np.asarray(J, dtype=float).reshape(3, 3))
        ctrl["theta_hat0"] = [float(x) for x in theta]
    ctrl.update(dict((options or {}).get("law_params") or {}))
    ctrl.update(entry.fixed)
    raw["controller"] = ctrl
    return raw


def fly(spec: Any, controller: str, logs: Path, timeout_s: float | None = None,
        options: Mapping[str, Any] | None = None) -> Path:
    """Run one trial with the launcher; returns its run folder (StackTrialError if not)."""
    from attitude_common.domains import reserve_domain

    run = run_dir_of(logs, spec.index, controller)
    scen_dir = Path(logs) / "scenarios"
    scen_dir.mkdir(parents=True, exist_ok=True)
    scen = scen_dir / f"{spec.index:06d}-{controller}.yaml"
    with open(scen, "w", encoding="utf-8") as f:
        yaml.safe_dump(_plain(trial_scenario(spec, controller, options)), f, sort_keys=False)
    if run.exists():  # a rerun, or a batch Dask ran again after a worker died
        import shutil

        shutil.rmtree(run)
    duration = float(spec.scenario.get("duration_s", 120.0))
    timeout = timeout_s if timeout_s is not None else 120.0 + 20.0 * duration
    domain, handle = reserve_domain()
    try:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain),
                   ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
        cmd = [sys.executable, "-m", "launch_scripts.launcher", "run", str(scen),
               "--out", str(run), "--quiet", "--no-report"]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True,
                              timeout=timeout, check=False)
    finally:
        handle.close()
    if proc.returncode != 0:
        tail = "\n".join(proc.stderr.strip().splitlines()[-15:])
        raise StackTrialError(f"trial {spec.index}: the launcher exited with code "
                              f"{proc.returncode}:\n{tail}")
    return run


def _plain(value: Any) -> Any:
    from attitude_campaign.manifest import plain

    return plain(value)


def _topic_columns(paths: Any, topic: str, fields: list[str]) -> dict[str, np.ndarray]:
    """Columns of one topic, last message per stamp, in stamp order (``load_series``'s way)."""
    from attitude_log import columns
    from attitude_log.report import _last_per_stamp, _schema_texts

    ros_type, text = _schema_texts(paths)[topic]
    raw = columns.collect_topics(paths, [topic]).get(topic, [])
    cols = columns.decode_columns(ros_type, text, raw,
                                  ["header.stamp.sec", "header.stamp.nanosec", *fields])
    stamps, idx = _last_per_stamp(columns.stamps_of(cols))
    out = {k: np.asarray(cols[k])[idx] for k in fields}
    out["stamp_ns"] = stamps
    return out


def result_from_log(spec: Any, controller: str, run: Path,
                    options: Mapping[str, Any] | None = None) -> Any:
    """The trial's TrialResult from its recorded log, by the core engines' rules.

    e (the controller's, in the series), τ, θ̂ per sample from ControllerState and |e| from
    the truth (q_d − σ_BN at the state stamps: the project's log loader,
    ``attitude_log.report.load_series``), the true rate from PlantTruth. The run is cut where
    the core engines stop it (a non-finite torque or |ω_BN_B| above ``omega_limit_rad_s``
    after the answer to a sample: "diverged"); the metrics of the samples kept come from
    ``trial.result_from_series`` (the one metric path of every engine). ``filter_restarts``
    counts the ControllerStates with STATUS_RESTARTED; ``rejections`` the node's rejected
    attitude, reference and stamp inputs.
    """
    from attitude_campaign import trial
    from attitude_common import interfaces as itf
    from attitude_ctrl.metrics import truth_error
    from attitude_log import columns
    from attitude_log.report import load_series

    paths = columns.open_log(run / "bag", verify_crc=False)
    series = load_series(paths)
    d = series.run
    cfg = trial.trial_config(spec)
    n_rows = cfg.n_last + 1
    t_s = np.asarray(d.t_state, dtype=float)
    if len(t_s) != n_rows:
        raise StackTrialError(f"trial {spec.index}: the log has {len(t_s)} controller states, "
                              f"the run has {n_rows} samples")
    st = _topic_columns(paths, itf.CONTROLLER_STATE.name,
                        ["status", "n_rejected_attitude", "n_rejected_reference",
                         "n_rejected_stamp"])
    truth = _topic_columns(paths, itf.PLANT_TRUTH.name, ["omega.x", "omega.y", "omega.z"])
    omega = np.column_stack([truth["omega.x"], truth["omega.y"], truth["omega.z"]])
    if d.e_truth is None or len(series.q_true) != n_rows:
        raise StackTrialError(f"trial {spec.index}: the log has no /plant/truth at every "
                              f"sample to judge the controller by")
    # judged by the truth at each sample, as the core engines judge it (metrics.truth_error)
    e_n = np.array([math.sqrt(x * x + y * y + z * z) for x, y, z in (
        truth_error(qd, qt) for qd, qt in zip(series.q_desired, series.q_true,
                                                    strict=True))])
    tau_n = np.linalg.norm(np.asarray(d.torque, dtype=float), axis=1)
    w_lim2 = trial.omega_limit(options) ** 2
    # PlantTruth at stamp n is the state the controller answered at sample n
    w2 = np.full(n_rows, np.nan)
    k = min(len(omega), n_rows)
    w2[:k] = np.einsum("ij,ij->i", omega[:k], omega[:k])
    bad = np.nonzero(~((w2 <= w_lim2) & np.isfinite(tau_n)))[0]
    status = "diverged" if len(bad) else "ok"
    n_run = int(bad[0]) + 1 if len(bad) else n_rows
    last = n_run - 1
    restarts = int(np.count_nonzero(st["status"][:n_run] == STATUS_RESTARTED))
    rejections = int(st["n_rejected_attitude"][last] + st["n_rejected_reference"][last]
                     + st["n_rejected_stamp"][last])
    e, tau, theta = (np.asarray(x, dtype=float)[:n_run] for x in (d.e, d.torque, d.theta_hat))
    res = trial.result_from_series(spec, controller, t_s[:n_run], e, tau, theta, rejections,
                                   filter_restarts=restarts, status=status,
                                   e_norm=e_n[:n_run], tau_norm=tau_n[:n_run])
    res.series = {"t_s": t_s[:n_run], "e": e, "tau_B": tau, "theta_hat": theta}
    return res


def stack_engine(logs: Path, options: Mapping[str, Any] | None = None) -> Any:
    """The engine function ``(specs, controller) -> [TrialResult]`` writing under ``logs``."""

    def run(specs: Sequence[Any], controller: str) -> list[Any]:
        check_controllers({controller: options or {}})
        return [result_from_log(s, controller, fly(s, controller, logs, options=options),
                                options) for s in specs]

    return run
