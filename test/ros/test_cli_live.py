"""The command line against a real stack (docs/cli.md): ``run --view`` in lockstep keeps the
printed URL answering after the run until Ctrl-C, with stdout carrying the URL and the run
folder; ``attitude-stack topics / echo / params`` see a running stack with no ros2cli.

~45 s for the view (30 s of it the wait the issue asks for), ~40 s for the inspection, ~12 s
for the lockstep timeout."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from attitude_common.process import stop_process
from attitude_view.servers import free_port

LAUNCHER = [sys.executable, "-m", "launch_scripts.launcher"]


def read_until(proc: subprocess.Popen[str], want: str, timeout_s: float = 120.0) -> list[str]:
    """stdout lines of ``proc`` up to and with the first that equals ``want``."""
    lines: list[str] = []
    end = time.monotonic() + timeout_s
    assert proc.stdout is not None
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            assert proc.poll() is None, f"exited {proc.returncode}: {lines}"
            continue
        lines.append(line.rstrip("\n"))
        if lines[-1] == want:
            return lines
    raise AssertionError(f"no {want!r} on stdout within {timeout_s} s: {lines}")


def test_lockstep_view_url_still_answers_30_s_after_the_run(ros_env: dict[str, str],
                                                          tmp_path: Path) -> None:
    out = tmp_path / "run"
    web, grpc = free_port(), free_port()
    # --view before the scenario: it must not take "paper" for its value
    cmd = [*LAUNCHER, "run", "--view", "paper", "--duration-s", "2", "--no-report", "--quiet",
           "--view-web-port", str(web), "--view-grpc-port", str(grpc), "--out", str(out)]
    err = tmp_path / "stderr.log"
    with open(err, "w", encoding="utf-8") as err_file:
        proc = subprocess.Popen(cmd, env=ros_env, stdout=subprocess.PIPE, stderr=err_file,
                                text=True)
        try:
            lines = read_until(proc, str(out))       # the run folder: the run is over
            ended = time.monotonic()
            url = next(ln for ln in lines if ln.startswith("live view: ")).split(": ", 1)[1]
            assert url.startswith(f"http://127.0.0.1:{web}/?url=")
            assert "run complete" in err.read_text()      # diagnostics: on stderr
            time.sleep(max(0.0, 30.0 - (time.monotonic() - ended)))
            assert proc.poll() is None, err.read_text()
            with urllib.request.urlopen(url, timeout=10) as page:
                assert page.status == 200
                assert b"<html" in page.read().lower()
            assert "keeps serving it until Ctrl-C" in err.read_text()
            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=30) == 0, err.read_text()   # the hold's normal end
        finally:
            stop_process(proc, timeout_s=60)
    viewer_log = (out / "logs" / "viewer.log").read_text()
    assert "Traceback" not in viewer_log, viewer_log


def tool(env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*LAUNCHER, *args], env=env, capture_output=True, text=True,
                          timeout=120, check=False)


def test_topics_echo_and_params_of_a_running_stack(ros_env: dict[str, str],
                                                   tmp_path: Path) -> None:
    out = tmp_path / "run"
    cmd = [*LAUNCHER, "run", "paper", "--mode", "realtime", "--duration-s", "60",
           "--no-report", "--quiet", "--out", str(out)]
    with open(tmp_path / "launcher.log", "w", encoding="utf-8") as log:
        launcher = subprocess.Popen(cmd, env=ros_env, stdout=log, stderr=subprocess.STDOUT,
                                    text=True)
        try:
            plant_log = out / "logs" / "plant.log"
            end = time.monotonic() + 90
            while not (plant_log.exists() and "plant started" in plant_log.read_text()):
                assert launcher.poll() is None and time.monotonic() < end, \
                    (tmp_path / "launcher.log").read_text()
                time.sleep(0.2)
            # the tools find the run's domain in its folder (discovery.yaml), not the env
            elsewhere = {k: v for k, v in ros_env.items() if k != "ROS_DOMAIN_ID"}
            topics = tool(elsewhere, "topics", "--run", str(out), "--measure-s", "2",
                          "--discovery-wait-s", "5")   # a loaded host discovers slowly
            assert topics.returncode == 0, topics.stderr
            rows = {ln.split()[0]: ln for ln in topics.stdout.splitlines()}
            assert "msg_defs/msg/AttitudeMRP" in rows["/attitude"]
            assert "pub: plant " in rows["/attitude"] and "controller" in rows["/attitude"]
            rate = float(rows["/attitude"].split("msg/s")[0].split()[-1])
            assert 50.0 < rate < 150.0, rows["/attitude"]        # 100 Hz, wall clock
            echo = tool(elsewhere, "echo", "/controller/status", "--count", "2", "--run",
                        str(out))
            assert echo.returncode == 0, echo.stderr
            assert echo.stdout.count("---") == 2 and "n_steps:" in echo.stdout, echo.stdout
            params = tool(ros_env, "params", "controller", "k_s", "time_mode")   # env's domain
            assert params.returncode == 0, params.stderr
            assert params.stdout.splitlines() == ["k_s: 49.0", "time_mode: realtime"]
            missing = tool(ros_env, "params", "no_such_node", "--timeout-s", "1")
            assert missing.returncode == 1 and "no_such_node is not on the graph" in \
                missing.stderr, missing.stderr
            assert launcher.poll() is None
            launcher.send_signal(signal.SIGINT)
            assert launcher.wait(timeout=60) == 130
        finally:
            stop_process(launcher, timeout_s=60)


def test_an_unanswered_lockstep_sample_fails_the_run_with_exit_3(ros_env: dict[str, str],
                                                                 tmp_path: Path) -> None:
    """docs/qos.md and docs/cli.md: a controller that stops answering (SIGSTOP) makes the
    plant exit 3 after lockstep_timeout_s, and the launcher passes that code on. ~15 s."""
    import psutil
    import yaml

    scenario = tmp_path / "stall.yaml"
    scenario.write_text(yaml.safe_dump({"name": "stall", "plant": {"lockstep_timeout_s": 2.0}}))
    out = tmp_path / "run"
    with open(tmp_path / "launcher.log", "w", encoding="utf-8") as log:
        launcher = subprocess.Popen([*LAUNCHER, "run", str(scenario), "--duration-s", "600",
                                     "--no-report", "--quiet", "--out", str(out)],
                                    env=ros_env, stdout=log, stderr=subprocess.STDOUT, text=True)
        controller = None
        try:
            plant_log = out / "logs" / "plant.log"
            end = time.monotonic() + 90
            while not (plant_log.exists() and "plant started" in plant_log.read_text()):
                assert launcher.poll() is None and time.monotonic() < end
                time.sleep(0.1)
            controller = next(p for p in psutil.Process(launcher.pid).children()
                              if "attitude_ctrl.controller_node" in " ".join(p.cmdline()))
            controller.suspend()
            end = time.monotonic() + 60
            while "lockstep_timeout_s" not in plant_log.read_text():   # the plant gave up
                assert time.monotonic() < end, plant_log.read_text()
                time.sleep(0.1)
            controller.resume()        # so that it stops on the launcher's SIGINT at once
            code = launcher.wait(timeout=60)
        finally:
            if controller is not None and controller.is_running():
                controller.resume()
            stop_process(launcher, timeout_s=60)
    text = (tmp_path / "launcher.log").read_text()
    assert code == 3, text
    assert "plant exited with code 3" in text, text
