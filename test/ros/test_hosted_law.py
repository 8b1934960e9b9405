"""A user's control law in one file outside the repository, flown with no change to the
project (docs/controllers.md, "A law the stack hosts"): ``attitude-stack run`` in lockstep
and realtime, HIL lockstep, ``attitude-log resim``, and a campaign beside ``paper`` and
``filtered_pd`` on the compiled engine and on the real node stack.

The law is written into the test's temporary folder: a KernelLaw (a PD on the filtered
difference of e with a feedforward of the reference's rate), so every engine runs its own
source. Real processes on the test's own domain.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from stack_util import messages, run_stack, vec

from attitude_common import interfaces as itf

pytestmark = [pytest.mark.ros]

LAW_SOURCE = '''
"""My law: T(q)^T (Kp e + Kd (filtered difference of e) + Kf q_d_dot)."""
import math

from attitude_common.params import ParamSpec
from attitude_ctrl._vec3 import TT_mul  # a kernel of the project: T(q)^T v
from attitude_ctrl.laws import KernelLaw


def init(prm):
    return (False, 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def update(st, prm, stamp_ns, q, r0, r1, r2, r3):
    kp, kd, wc, kf = prm
    e = (r0[0] - q[0], r0[1] - q[1], r0[2] - q[2])
    d = st[3]
    if st[0]:  # a dirty derivative: the difference of e through exp(-wc h)
        h = (stamp_ns - st[1]) * 1e-9
        a = math.exp(-wc * h)
        de = ((e[0] - st[2][0]) / h, (e[1] - st[2][1]) / h, (e[2] - st[2][2]) / h)
        d = (a * d[0] + (1.0 - a) * de[0], a * d[1] + (1.0 - a) * de[1],
             a * d[2] + (1.0 - a) * de[2])
    u = (kp * e[0] + kd * d[0] + kf * r1[0], kp * e[1] + kd * d[1] + kf * r1[1],
         kp * e[2] + kd * d[2] + kf * r1[2])
    return (True, stamp_ns, e, d), TT_mul(q, u)


class MyPD(KernelLaw):
    name = "my_pd"
    PARAMS = (ParamSpec("Kp", 200.0, "proportional gain", "N*m", low=0.0),
              ParamSpec("Kd", 220.0, "derivative gain", "N*m*s", low=0.0),
              ParamSpec("wc", 20.0, "filter cutoff", "rad/s", low=1e-3),
              ParamSpec("Kf", 100.0, "feedforward gain on q_d_dot", "N*m*s", low=0.0))
    init = staticmethod(init)
    update = staticmethod(update)
'''


@pytest.fixture
def law_dir(tmp_path: Path) -> Path:
    """A folder outside the repository with the law and a scenario naming it relatively."""
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "my_law.py").write_text(LAW_SOURCE, encoding="utf-8")
    (folder / "lock.yaml").write_text(yaml.safe_dump({
        "name": "my_pd", "duration_s": 10.0,
        "controller": {"law": "./my_law.py:MyPD", "Kp": 180.0}}), encoding="utf-8")
    return folder


def _states(out: Path) -> list:
    return messages(out / "bag", itf.CONTROLLER_STATE.name)


def _e_norms(states: list) -> np.ndarray:
    return np.array([np.linalg.norm(vec(s.e)) for s in states
                     if s.status in (s.STATUS_OK, s.STATUS_INITIALIZED)])


@pytest.mark.slow
def test_a_law_from_a_file_flies_lockstep_and_resims_exactly(
        law_dir: Path, ros_env: dict[str, str], tmp_path: Path) -> None:
    out = tmp_path / "lock"
    run_stack(ros_env, out, str(law_dir / "lock.yaml"), timeout_s=240)
    config = yaml.safe_load((out / "config.yaml").read_text())
    ctrl = config["controller"]
    assert ctrl["law"] == f"{law_dir / 'my_law.py'}:MyPD" and ctrl["Kp"] == 180.0
    assert "k_s" not in ctrl and "gamma" not in ctrl  # the paper's gains did not fly
    states = _states(out)
    assert len(states) == 1001 and [s.seq for s in states] == list(range(1001))
    assert all(np.isnan(s.theta_hat).all() for s in states)  # it does not adapt
    e = _e_norms(states)
    assert e[0] > 0.9 and e[-1] < 0.1 * e[0], (e[0], e[-1])  # deterministic (lockstep)
    summary = json.loads((out / "report" / "summary.json").read_text())
    assert summary["e_source"] == "truth" and summary["e_controller_minus_truth_max"] <= 1e-12
    assert "theta_hat_final" not in summary
    assert not (out / "report" / "fig3_inertia_estimates.png").exists()
    # the recorded run, fed to a fresh controller process hosting the same law: exact
    proc = subprocess.run([sys.executable, "-m", "attitude_log.cli", "resim", str(out),
                           "--quiet", "--check"], env=ros_env, capture_output=True, text=True,
                          timeout=240, check=False)
    assert proc.returncode == 0, proc.stderr
    comparison = json.loads((out / "resim" / "comparison.json").read_text())
    assert comparison["exact"] and comparison["samples_compared"] == 1001, comparison


@pytest.mark.slow
def test_a_law_from_a_file_flies_realtime(law_dir: Path, ros_env: dict[str, str],
                                          tmp_path: Path) -> None:
    """Realtime (wall-clock timers): the loop closes with the user's law; judged on the
    logical outcome, not on timing."""
    out = tmp_path / "rt"
    run_stack(ros_env, out, str(law_dir / "lock.yaml"), "--mode", "realtime",
              "--duration-s", "6", timeout_s=240)
    for name in ("fig1_attitude_error", "fig2_angular_velocity_error", "fig4_control_torque"):
        assert (out / "report" / f"{name}.png").stat().st_size > 10_000, name
    assert not (out / "report" / "fig3_inertia_estimates.png").exists()
    e = _e_norms(_states(out))
    assert len(e) >= 300 and e[0] > 0.9
    assert np.sqrt(np.mean(e[-len(e) // 4:] ** 2)) < 0.2 * e[0], e[-5:]


@pytest.mark.slow
def test_a_law_from_a_file_flies_hil_lockstep(law_dir: Path, ros_env: dict[str, str],
                                              tmp_path: Path) -> None:
    """The HIL bridge and a stepping hw_emulator over UDP: the same node hosts the law."""
    from launch_scripts.scenario import SCENARIO_DIR

    raw = yaml.safe_load((SCENARIO_DIR / "hil_lockstep.yaml").read_text())
    raw.update(duration_s=8.0, name="my_pd_hil",
               controller={"law": "./my_law.py:MyPD", "Kp": 180.0})
    scenario = law_dir / "hil.yaml"
    scenario.write_text(yaml.safe_dump(raw), encoding="utf-8")
    out = tmp_path / "hil"
    run_stack(ros_env, out, str(scenario), timeout_s=300)
    states = _states(out)
    assert len(states) == 801, len(states)
    e = _e_norms(states)
    assert e[0] > 0.9 and e[-1] < 0.1 * e[0], (e[0], e[-1])
    torques = messages(out / "bag", itf.TORQUE.name)
    assert [t.seq for t in torques] == list(range(801))


@pytest.mark.slow
def test_a_law_from_a_file_flies_a_campaign_beside_paper_and_filtered_pd(
        law_dir: Path, ros_env: dict[str, str], tmp_path: Path) -> None:
    """``attitude-campaign run`` with the user's law named under ``controllers:`` (its path
    from the campaign file's folder): compiled, beside the built-ins, all trials ok; then
    one trial of it again on the real node stack, agreeing with the compiled engine."""
    (law_dir / "camp.yaml").write_text(yaml.safe_dump({
        "name": "mine", "scenario": "paper", "overrides": {"duration_s": 5.0}, "trials": 4,
        "seed": 7,
        "controllers": {"paper": {}, "filtered_pd": {},
                        "mine": {"law": "./my_law.py:MyPD", "Kp": 180.0}},
        "dispersions": {"plant.sigma0": {"so3_uniform": {}}}}), encoding="utf-8")
    out = tmp_path / "camp"
    proc = subprocess.run([sys.executable, "-m", "attitude_campaign", "run",
                           str(law_dir / "camp.yaml"), "--out", str(out)], env=ros_env,
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "controller mine: law my_pd compiled in" in proc.stderr, proc.stderr
    summary = json.loads((out / "report" / "summary.json").read_text())["controllers"]
    assert set(summary) == {"paper", "filtered_pd", "mine"}
    for name, s in summary.items():
        assert s["counts"] == {"ok": 4, "diverged": 0, "failed": 0}, (name, s["counts"])
    assert "theta_hat_final.J11" in summary["paper"]["metrics"]
    assert not any(k.startswith("theta_hat") for k in summary["mine"]["metrics"])
    # the campaign's compiled engine and the real node stack agree to 1e-9 (rerun's check)
    proc = subprocess.run([sys.executable, "-m", "attitude_campaign", "rerun", str(out), "0",
                           "--controller", "mine", "--engine", "stack"], env=ros_env,
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "reproduces the manifest's metrics" in proc.stderr, proc.stderr
    assert json.loads(proc.stdout)["status"] == "ok"


def test_a_bad_law_parameter_stops_the_node_naming_it(ros_env: dict[str, str]) -> None:
    proc = subprocess.run([sys.executable, "-m", "attitude_ctrl.controller_node", "--ros-args",
                           "-p", "law:=filtered_pd", "-p", "Kp:=-1.0"], env=ros_env,
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "invalid parameter Kp" in proc.stderr and "out of range" in proc.stderr, proc.stderr
    proc = subprocess.run([sys.executable, "-m", "attitude_ctrl.controller_node", "--ros-args",
                           "-p", "law:=no_such_law"], env=ros_env,
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2 and "law: 'no_such_law'" in proc.stderr, proc.stderr
