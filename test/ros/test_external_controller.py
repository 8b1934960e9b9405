"""A controller node the stack does not host (docs/controllers.md), flown with
``attitude-stack run --remote controller``: the example in examples/external_controller.

Real processes on the test's domain: the launcher and the example node, which imports
nothing of the project but msg_defs.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from stack_util import messages

from attitude_common import interfaces as itf

pytestmark = [pytest.mark.ros]

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "external_controller" / \
    "filtered_pd_node.py"


def _launch(env: dict[str, str], out: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "launch_scripts.launcher", "run", "paper",
                             "--remote", "controller", "--out", str(out), "--quiet", *args],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
def test_the_example_external_controller_flies_a_lockstep_run(
        ros_env: dict[str, str], tmp_path: Path) -> None:
    out = tmp_path / "run"
    launcher = _launch(ros_env, out, "--duration-s", "10")
    node = subprocess.Popen([sys.executable, str(EXAMPLE), "--mode", "lockstep"], env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    _o, err = launcher.communicate(timeout=300)
    node_out, _e = node.communicate(timeout=60)   # it leaves when /stack/session says ended
    assert launcher.returncode == 0, err
    assert node.returncode == 0, node_out
    # every sample the plant published, 10 s at 100 Hz and t = 0
    assert "external controller done: 1001 samples answered" in node_out, node_out
    # the run folder says who flew: an external controller, without the stack's parameters
    hosts = yaml.safe_load((out / "hosts.yaml").read_text())
    ctrl = hosts["nodes"]["controller"]
    assert ctrl["where"] == "external" and ctrl["first_seen"] <= ctrl["last_seen"], ctrl
    config = yaml.safe_load((out / "config.yaml").read_text())
    assert "controller" not in config and config["external_nodes"] == ["controller"]
    assert not (out / "params" / "controller.yaml").exists()
    # its answers are the run's: recorded (the recorder's writer check takes it as the
    # run's controller), every one up to the last sample the launcher waits for
    torques = messages(out / "bag", itf.TORQUE.name)
    assert len(torques) in (1000, 1001) and [t.seq for t in torques] == list(range(len(torques)))
    # the report judges it from the truth; it does not adapt: no θ̂ figure or metrics
    summary = json.loads((out / "report" / "summary.json").read_text())
    assert summary["e_source"] == "truth" and "theta_hat_final" not in summary
    assert not (out / "report" / "fig3_inertia_estimates.png").exists()
    assert (out / "report" / "fig2_angular_velocity_error.png").exists()
    assert summary["e_controller_minus_truth_max"] <= 1e-12
    assert summary["e_norm_final"] < 0.5   # |e(0)| = 1: the PD closes the loop


def test_a_controller_under_another_name_is_named_in_the_timeout(
        ros_env: dict[str, str], tmp_path: Path) -> None:
    """The example started under another node name: the launcher's remote-timeout error
    says a node with the controller's endpoints has another name, instead of blaming
    discovery alone."""
    node = subprocess.Popen([sys.executable, str(EXAMPLE), "--mode", "lockstep", "--ros-args",
                             "-r", "__node:=my_controller"], env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        launcher = _launch(ros_env, tmp_path / "run", "--duration-s", "2",
                           "--remote-timeout-s", "8")
        _o, err = launcher.communicate(timeout=120)
    finally:
        node.terminate()
        node.communicate(timeout=30)
    assert launcher.returncode != 0
    assert ("the graph has 'my_controller' with the endpoints of 'controller' but another "
            "name") in err, err
