"""The ``stack`` engine: each trial a real lockstep run of the nodes, with its MCAP log.

A trial's scenario (``TrialSpec.scenario``, the launcher's format) is written to
``<logs>/<index>-<controller>/trial.yaml`` and flown by the launcher in its own process
(``python -m launch_scripts.launcher run trial.yaml --out <run>``), on a DDS domain that no
other run on this machine holds (``attitude_common.dds_domain.acquire_domain``), discovery
on this host only. Its metrics come from the recorded log through the project's one log
loader (``attitude_log.report.load_run``) and the same metric function as the core engine
(``attitude_campaign.trial.metrics_from_series``), so both engines report the same numbers for
the same e, τ, θ̂. The stack flies the stack's own controller only (``paper``):
``known_inertia`` needs Γ = 0, which the controller node refuses, and ``mrp_feedback`` is a
campaign baseline with no node.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from attitude_campaign.campaign import CampaignError

STACK_CONTROLLERS = ("paper",)


class StackTrialError(RuntimeError):
    """The launcher failed for a trial; the message holds the tail of its output."""


def check_controllers(controllers: Mapping[str, Any]) -> None:
    """CampaignError naming a controller the stack cannot fly (before any trial starts)."""
    bad = [c for c in controllers if c not in STACK_CONTROLLERS]
    if bad:
        raise CampaignError(f"--engine stack: controller {', '.join(bad)} has no node (the "
                            f"stack flies {', '.join(STACK_CONTROLLERS)}; use --controllers "
                            f"{','.join(STACK_CONTROLLERS)} or --engine core)")


def run_dir_of(logs: Path, index: int, controller: str) -> Path:
    """The launcher's run folder of one trial (its log is ``<run>/bag``)."""
    return Path(logs) / f"{index:06d}-{controller}"


def trial_scenario(spec: Any) -> dict[str, Any]:
    """The trial's scenario as the launcher reads it: lockstep, recorded, no run report."""
    raw = dict(spec.scenario)
    raw.update(mode="lockstep", record=True, report=False, name=f"trial{spec.index:06d}")
    return raw


def fly(spec: Any, controller: str, logs: Path, timeout_s: float | None = None) -> Path:
    """Run one trial with the launcher; returns its run folder (StackTrialError if not)."""
    from attitude_common.dds_domain import acquire_domain

    run = run_dir_of(logs, spec.index, controller)
    scen_dir = Path(logs) / "scenarios"
    scen_dir.mkdir(parents=True, exist_ok=True)
    scen = scen_dir / f"{spec.index:06d}-{controller}.yaml"
    with open(scen, "w", encoding="utf-8") as f:
        yaml.safe_dump(_plain(trial_scenario(spec)), f, sort_keys=False)
    if run.exists():  # a rerun, or a batch Dask ran again after a worker died
        import shutil

        shutil.rmtree(run)
    duration = float(spec.scenario.get("duration_s", 120.0))
    timeout = timeout_s if timeout_s is not None else 120.0 + 20.0 * duration
    domain, handle = acquire_domain()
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


def result_from_log(spec: Any, controller: str, run: Path) -> Any:
    """The trial's TrialResult from its recorded log (the core engine's metric function)."""
    from attitude_campaign import trial
    from attitude_log.report import load_run

    d = load_run(run / "bag")
    t_s = np.asarray(d.t_state, dtype=float)
    return trial.result_from_series(
        spec, controller, t_s=t_s, e=np.asarray(d.e, dtype=float),
        tau_B=np.asarray(d.torque, dtype=float),
        theta_hat=np.asarray(d.theta_hat, dtype=float),
        n_rejected=int(d.n_rejected_attitude))


def stack_engine(logs: Path, options: Mapping[str, Any] | None = None) -> Any:
    """The engine function ``(specs, controller) -> [TrialResult]`` writing under ``logs``."""
    if options:
        raise CampaignError(f"--engine stack: controller options {sorted(options)} are not "
                            f"available (the node takes its parameters from the scenario)")

    def run(specs: Sequence[Any], controller: str) -> list[Any]:
        check_controllers({controller: {}})
        return [result_from_log(s, controller, fly(s, controller, logs)) for s in specs]

    return run
