"""The running stack end to end: real processes, real DDS, real MCAP files.

One lockstep run of the paper scenario through the launcher (module fixture), checked
against the in-process sampled-data loop and the continuous-time solution, read back with two
independent readers; a second identical run for determinism; start-up failures.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from stack_util import messages, run_stack, stamp_s, vec

from attitude_common import interfaces as itf
from attitude_ctrl import controller_node, reference_node
from attitude_ctrl.controller import ControllerParams
from attitude_ctrl.reference import PaperTrajectory
from attitude_log.reader import read_bag, read_metadata
from sim_plant import plant_node
from sim_plant.closed_loop import continuous_closed_loop, run_sampled

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.xdist_group("stack")]

DURATION_S = 20.0
STACK_TOPICS = {itf.CLOCK.name, itf.ATTITUDE.name, itf.REFERENCE.name, itf.TORQUE.name,
                itf.CONTROLLER_STATE.name, itf.CONTROLLER_STATUS.name, itf.PLANT_TRUTH.name}


def _default(specs: tuple, name: str) -> float:
    return next(s.default for s in specs if s.name == name)


@pytest.fixture(scope="module")
def paper_runs(tmp_path_factory: pytest.TempPathFactory,
               domain_env_factory: Callable[[], dict[str, str]]) -> tuple[Path, Path]:
    """Two lockstep runs of the paper scenario, each on its own DDS domain."""
    runs = []
    for _ in range(2):
        out = tmp_path_factory.mktemp("paper") / "run"
        run_stack(domain_env_factory(), out, "paper", "--duration-s", str(DURATION_S),
                  "--no-report")
        runs.append(out)
    return runs[0], runs[1]


def test_run_folder_and_exit_codes(paper_runs: tuple[Path, Path]) -> None:
    run = paper_runs[0]
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["mode"] == "lockstep" and cfg["duration_s"] == DURATION_S
    assert cfg["controller"]["k_s"] == 49.0
    for node in ("recorder", "reference", "controller", "plant"):
        log = (run / "logs" / f"{node}.log").read_text()
        assert f"{node}" in log and "Traceback" not in log, log
    assert "lockstep run complete" in (run / "logs" / "plant.log").read_text()
    # no answer before the plant and the recorder were both matched (a late recorder once
    # missed the first 614 torques under load)
    assert "outputs matched: /torque_cmd 2" in (run / "logs" / "controller.log").read_text()


def test_every_topic_recorded_and_counts_match_metadata(paper_runs: tuple[Path, Path]) -> None:
    bag = paper_runs[0] / "bag"
    info = read_metadata(bag)
    meta_counts = {t["topic_metadata"]["name"]: t["message_count"]
                   for t in info["topics_with_message_count"]}
    assert {t for t, n in meta_counts.items() if n > 0} >= STACK_TOPICS
    # the recorder's own account: every publisher followed from its first message, no gap
    health = json.loads(info["custom_data"]["attitude_stack.recording"])
    assert health["complete"] is True, health
    assert set(health["first_sequence"].values()) == {1}, health
    n_samples = round(DURATION_S * 100) + 1
    assert meta_counts[itf.ATTITUDE.name] == n_samples
    # /clock at the first and last samples and every clock_period_s of sim time between
    clock_every = round(_default(plant_node.PARAMS, "clock_period_s") * 100)
    assert meta_counts[itf.CLOCK.name] == len(range(0, n_samples, clock_every)) + (
        (n_samples - 1) % clock_every != 0)
    # one reference per sample, plus those published lockstep_lead_s ahead of the last tick
    lead = round(_default(reference_node.PARAMS, "lockstep_lead_s") * 100)
    assert meta_counts[itf.REFERENCE.name] == n_samples + lead
    # every sample but the last (the run ends after publishing it) is answered
    assert meta_counts[itf.TORQUE.name] >= n_samples - 1
    assert meta_counts[itf.CONTROLLER_STATE.name] == meta_counts[itf.TORQUE.name]
    # the low-rate status: exact copies of the state every status_period_s of stamp time
    every = round(_default(controller_node.PARAMS, "status_period_s") * 100)
    state_bytes = [m.data for m in read_bag(bag, topics=[itf.CONTROLLER_STATE.name])]
    status_bytes = [m.data for m in read_bag(bag, topics=[itf.CONTROLLER_STATUS.name])]
    assert status_bytes == state_bytes[::every]

    # independent reader 1: rosbags, with the types taken from the schemas in the file
    from rosbags.highlevel import AnyReader

    counts: dict[str, int] = {}
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic == itf.CONTROLLER_STATE.name and counts[conn.topic] == 50:
                msg = reader.deserialize(raw, conn.msgtype)
                assert len(msg.theta_hat) == 6 and math.isfinite(msg.e.x)
    assert counts == {t: n for t, n in meta_counts.items() if n > 0}
    assert sum(counts.values()) == info["message_count"]

    # independent reader 2: mcap-ros2-support decoding every message
    from mcap_ros2.reader import read_ros2_messages

    mcap_counts: dict[str, int] = {}
    for f in info["relative_file_paths"]:
        for m in read_ros2_messages(str(bag / f)):
            mcap_counts[m.channel.topic] = mcap_counts.get(m.channel.topic, 0) + 1
            if m.channel.topic == itf.ATTITUDE.name:
                assert m.ros_msg.seq == mcap_counts[m.channel.topic] - 1
    assert mcap_counts == counts


def test_recorded_loop_matches_in_process_and_continuous_solution(
        paper_runs: tuple[Path, Path]) -> None:
    bag = paper_runs[0] / "bag"
    states = messages(bag, itf.CONTROLLER_STATE.name)
    t = np.array([stamp_s(s.header) for s in states])
    e = np.array([vec(s.e) for s in states])
    theta = np.array([list(s.theta_hat) for s in states])
    assert np.all(np.diff(t) > 0) and t[0] == 0.0
    # the same cores in one process: the ROS graph must not change a single number
    ref = run_sampled(PaperTrajectory(), 100.0, DURATION_S, ControllerParams())
    n = len(t)
    np.testing.assert_allclose(e, ref.e[:n], rtol=0, atol=1e-12)
    np.testing.assert_allclose(theta, ref.theta_hat[:n], rtol=1e-12, atol=1e-9)
    # and e decreases as in the continuous-time solution
    cont = continuous_closed_loop(PaperTrajectory(), t, ControllerParams())
    rms_c = np.sqrt(np.mean(np.sum(cont["e"] ** 2, axis=1)))
    rms_d = np.sqrt(np.mean(np.sum((e - cont["e"]) ** 2, axis=1)))
    assert rms_d <= 0.05 * rms_c, (rms_d, rms_c)
    e_norm = np.linalg.norm(e, axis=1)
    assert e_norm[-1] < 0.25 * e_norm[0]


def test_two_lockstep_runs_record_identical_contents(paper_runs: tuple[Path, Path]) -> None:
    a, b = (paper_runs[0] / "bag", paper_runs[1] / "bag")
    for topic in sorted(STACK_TOPICS):
        da = [m.data for m in read_bag(a, topics=[topic])]
        db = [m.data for m in read_bag(b, topics=[topic])]
        assert len(da) == len(db) and da == db, f"{topic} differs between two runs"


def test_node_failing_at_start_fails_the_launcher(ros_env: dict[str, str],
                                                  tmp_path: Path) -> None:
    scenario = tmp_path / "bad.yaml"
    scenario.write_text(yaml.safe_dump({
        "name": "bad", "duration_s": 5.0,
        # passes scenario checks, but the plant gives up before the stack is matched
        "plant": {"start_timeout_s": 0.1}}))
    proc = run_stack(ros_env, tmp_path / "run", str(scenario), check=False, timeout_s=120)
    assert proc.returncode != 0
    assert "plant exited with code 4" in proc.stderr, proc.stderr
    assert "start condition not met" in proc.stderr
    for node in ("recorder", "reference", "controller"):
        log = (tmp_path / "run" / "logs" / f"{node}.log").read_text()
        assert "Traceback" not in log


@pytest.mark.parametrize(("content", "key"), [
    ({"plant": {"J_B": [1.0, 2.0, 0, 0, 1, 0, 0, 0, 1]}}, "J_B"),
    ({"controller": {"k_s": -1.0}}, "controller.k_s"),
    ({"controller": {"gamma": [1.0, 1.0, 1.0, 1.0, 1.0, 0.0]}}, "gamma"),
    ({"controler": {}}, "controler"),
    ({"plant": {"inertia": 3}}, "plant.inertia"),
    ({"reference": {"trajectory": "slew", "params": {"axes": [1, 0, 0]}}}, "params.axes"),
    ({"rate_hz": 0.5}, "rate_hz"),
    # the sparse /clock needs the reference ahead by a clock period, or the loop stalls
    ({"plant": {"clock_period_s": 0.2}, "reference": {"lockstep_lead_s": 0.1}},
     "reference.lockstep_lead_s"),
    ({"reference": {"lockstep_lead_s": 20.0}}, "controller.buffer_size"),
    ({"recorder": {"poll_period_s": 2.0}}, "recorder.poll_period_s"),
])
def test_bad_scenario_rejected_before_any_process(tmp_path: Path, content: dict,
                                                  key: str) -> None:
    scenario = tmp_path / "bad.yaml"
    scenario.write_text(yaml.safe_dump(content))
    proc = run_stack(dict(os.environ), tmp_path / "run", str(scenario), check=False,
                     timeout_s=60)
    assert proc.returncode == 2   # a bad scenario: usage (docs/cli.md)
    assert key in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "run").exists(), "a process started / a folder was written"


def test_report_figures_and_summary_match_the_log(paper_runs: tuple[Path, Path],
                                                   tmp_path: Path) -> None:
    import json

    from attitude_log.report import write_report

    out = write_report(paper_runs[0] / "bag", tmp_path / "report")
    for name in ("fig1_attitude_error", "fig2_angular_velocity_error",
                 "fig3_inertia_estimates", "fig4_control_torque"):
        png = out / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    summary = json.loads((out / "summary.json").read_text())
    states = messages(paper_runs[0] / "bag", itf.CONTROLLER_STATE.name)
    assert summary["samples"] == len(states)
    assert summary["e_norm_final"] == pytest.approx(float(np.linalg.norm(vec(states[-1].e))))
    assert summary["theta_hat_final"]["J12"] == pytest.approx(states[-1].theta_hat[3])
    assert summary["theta_true"]["J12"] == 1.2
    # ω̃ from truth: the loop tracks, so it shrinks over the run
    assert summary["omega_tilde_norm_final_rad_s"] < summary["omega_tilde_rms_rad_s"]
    # e is judged from the truth; a noise-free lockstep run's controller saw exactly that
    assert summary["e_source"] == "truth"
    assert summary["e_controller_minus_truth_max"] <= 1e-12
    assert summary["controller"]["e_norm_final"] == pytest.approx(summary["e_norm_final"])


def test_realtime_run_tracks(ros_env: dict[str, str], tmp_path: Path) -> None:
    """Wall-clock timers at 100 Hz for 6 s: every node in its own process, the loop closes.

    Loose bounds: a loaded 2-core CI machine may make ticks late (that is what the realtime
    benchmark measures); here we check that the stack works in this mode.
    """
    out = tmp_path / "rt"
    run_stack(ros_env, out, "paper", "--mode", "realtime", "--duration-s", "6",
              timeout_s=180)
    # the report of a realtime run has all four figures: e and ω̃ come from the truth with
    # the reference brought to each truth stamp (no reference shares a realtime stamp)
    for name in ("fig1_attitude_error", "fig2_angular_velocity_error",
                 "fig3_inertia_estimates", "fig4_control_torque"):
        assert (out / "report" / f"{name}.png").stat().st_size > 10_000, name
    summary = json.loads((out / "report" / "summary.json").read_text())
    assert summary["e_source"] == "truth" and "omega_tilde_rms_rad_s" in summary
    assert summary["omega_tilde_norm_final_rad_s"] < summary["omega_tilde_rms_rad_s"]
    # the controller brings its newest reference to each sample as the report does (within
    # the Taylor step's error: it may bring one a little newer than the sample back)
    assert summary["e_controller_minus_truth_max"] < 1e-6, summary
    states = messages(out / "bag", itf.CONTROLLER_STATE.name)
    assert len(states) >= 0.6 * 600, len(states)
    stamps = np.array([stamp_s(s.header) for s in states])
    assert np.all(np.diff(stamps) > 0)
    stepped = [s for s in states if s.status in (s.STATUS_OK, s.STATUS_INITIALIZED)]
    assert len(stepped) >= 0.9 * len(states)  # only the first few wait for a reference
    e = np.array([np.linalg.norm(vec(s.e)) for s in stepped])
    assert e[0] > 0.9  # |e(0)| = |q_d(0)| = 1 for the paper scenario
    assert e[-1] < 0.5 * e[0], (e[0], e[-1])


def test_ctrl_c_stops_cleanly_with_a_complete_log(ros_env: dict[str, str],
                                                  tmp_path: Path) -> None:
    """SIGINT to the launcher mid-run (a terminal's Ctrl-C): the nodes stop in order and the
    bag is finalized and readable."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "launch_scripts.launcher", "run", "paper",
                             "--duration-s", "600", "--out", str(out), "--no-report"],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.monotonic() + 60
    plant_log = out / "logs" / "plant.log"
    while time.monotonic() < deadline and not (
            plant_log.exists() and "plant started" in plant_log.read_text()):
        time.sleep(0.2)
    time.sleep(2.0)
    proc.send_signal(signal.SIGINT)
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err   # interrupted (docs/cli.md), not "run complete"
    assert "interrupted; stopped cleanly" in err and "run complete" not in err
    assert _out.strip() == str(out)      # the run folder, on stdout
    info = read_metadata(out / "bag")  # finalized: metadata.yaml written at close
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in info["topics_with_message_count"]}
    assert counts[itf.ATTITUDE.name] > 100
    # the recorder stopped last: every torque answer the controller sent is in the log
    assert counts[itf.TORQUE.name] >= counts[itf.ATTITUDE.name] - 1
    assert sum(1 for _ in read_bag(out / "bag")) == info["message_count"]
