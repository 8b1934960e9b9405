"""Supervision end to end (docs/supervision.md): real launcher, real node processes, real
SIGKILLs, the recorded log.

- lockstep: a controller SIGKILLed three times (the third within its first second) comes
  back from its checkpoint each time, and the log equals the uninterrupted run's byte for
  byte on every per-sample topic, with the same count of samples;
- realtime: the run completes with θ̂ restored, and the samples without a fresh torque per
  kill are counted;
- the budget spent ends the run with RESTARTS_SPENT, naming the node and the policy.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from stack_util import messages

from attitude_common import interfaces as itf
from attitude_common.checkpoint import checkpoint_path, read_checkpoint
from attitude_common.cli import Exit
from attitude_ctrl.node_checkpoint import NodeCheckpoint
from attitude_log.reader import read_bag

pytestmark = [pytest.mark.ros, pytest.mark.slow]

COMPARED = (itf.ATTITUDE, itf.REFERENCE, itf.TORQUE, itf.CONTROLLER_STATE,
            itf.CONTROLLER_STATUS, itf.PLANT_TRUTH, itf.CLOCK)


def _node_pids(run_dir: Path, node: str) -> list[int]:
    """The pids of ``node``'s processes of the run in ``run_dir`` (its params file on the
    command line)."""
    marker = str(run_dir / "params" / f"{node}.yaml")
    out = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            cmd = (p / "cmdline").read_bytes().decode(errors="replace")
            state = (p / "stat").read_text().split()[2]
        except OSError:
            continue
        if marker in cmd and "launch_scripts" not in cmd and state != "Z":
            out.append(int(p.name))
    return out


def _answered(run_dir: Path) -> NodeCheckpoint | None:
    path = checkpoint_path(run_dir, "controller")
    if not path.exists():
        return None
    got = read_checkpoint(path)
    return None if got is None else NodeCheckpoint(*got.state)


def _launch(env: dict[str, str], out: Path, scenario: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "launch_scripts.launcher", "run", str(scenario), "--out",
         str(out), "--no-report", *args], env=env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)


def _wait(launcher: subprocess.Popen, what: str, cond: Callable[[], Any],
          timeout_s: float = 120.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while not (got := cond()):
        if launcher.poll() is not None:
            _out, err = launcher.communicate()
            pytest.fail(f"the run ended while waiting for {what}:\n{err}")
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)
    return got


def _kill_controller(launcher: subprocess.Popen, out: Path, *, after_seq: int | None,
                     young_s: float | None = None, old_pid: int | None = None,
                     sig: int = signal.SIGKILL) -> int:
    """SIGKILL the controller once its checkpoint passed ``after_seq`` (or, ``young_s``,
    that long after a new instance than ``old_pid`` appeared); its pid."""
    def new_pid() -> int | None:
        pids = [p for p in _node_pids(out, "controller") if p != old_pid]
        return pids[0] if len(pids) == 1 else None

    pid = _wait(launcher, "a controller process", new_pid)
    if young_s is not None:
        time.sleep(young_s)
    else:
        _wait(launcher, f"seq {after_seq}",
              lambda: (ck := _answered(out)) is not None and ck.seq >= after_seq)
    os.kill(pid, sig)
    return pid


@contextlib.contextmanager
def _stopped_at_end(*procs: subprocess.Popen) -> Iterator[None]:
    """Whatever happens in the block, no launcher is left running after it."""
    try:
        yield
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                p.wait(30)


def _both_done(launcher: subprocess.Popen, clean: subprocess.Popen, out: Path
               ) -> tuple[str, list[dict[str, Any]]]:
    """The killed run and its uninterrupted twin, both ended well: the killed one's stderr
    and its restarts.json."""
    _out, err = launcher.communicate(timeout=240)
    clean_err = clean.communicate(timeout=240)[1]
    assert clean.returncode == 0, clean_err
    assert launcher.returncode == 0, err
    return err, json.loads((out / "restarts.json").read_text())


def _logged(run: Path, spec: itf.TopicSpec) -> list[bytes]:
    """The messages a run logged on ``spec``'s topic, in order. On /clock and /reference a
    message that repeats an earlier one byte for byte is left out: a lockstep plant whose
    first tick went unanswered for 2 s announces it again, and the reference answers with
    that tick's references again (attitude_common.lockstep.RETRY_CLOCK_NS): under load one
    run of two does that and the other does not, with or without any restart. Every other
    topic is compared whole."""
    data = [m.data for m in read_bag(run / "bag", topics=[spec.name])]
    return list(dict.fromkeys(data)) if spec in (itf.CLOCK, itf.REFERENCE) else data


def _scenario(tmp_path: Path, mode: str, duration_s: float, **extra: object) -> Path:
    from launch_scripts.scenario import SCENARIO_DIR

    raw = yaml.safe_load((SCENARIO_DIR / "paper.yaml").read_text())
    raw.update(name=f"supervised_{mode}", mode=mode, duration_s=duration_s, **extra)
    path = tmp_path / f"{mode}.yaml"
    path.write_text(yaml.safe_dump(raw), encoding="utf-8")
    return path


def test_lockstep_through_kills_and_a_hang_changes_no_number(
        domain_env_factory: Callable[[], dict[str, str]], tmp_path: Path) -> None:
    """The property users can trust: every logged sample of a lockstep run whose controller
    is SIGKILLed three times (the third within the first second of its instance) and
    SIGSTOPped once (a hang: the launcher kills it after hang_s), and its plant SIGKILLed
    once, equals the uninterrupted run's, byte for byte, with the same count of samples."""
    scenario = _scenario(tmp_path, "lockstep", 60.0,
                         supervision={"controller": {"max_restarts": 10}})
    clean_out, killed_out = tmp_path / "clean", tmp_path / "killed"
    clean = subprocess.Popen(
        [sys.executable, "-m", "launch_scripts.launcher", "run", str(scenario), "--out",
         str(clean_out), "--no-report", "--quiet"], env=domain_env_factory(),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    launcher = _launch(domain_env_factory(), killed_out, scenario)
    with _stopped_at_end(launcher, clean):
        first = _kill_controller(launcher, killed_out, after_seq=1500)
        _wait(launcher, "the restored controller's first answers",
              lambda: (ck := _answered(killed_out)) is not None and ck.seq > 1600)
        plant = _wait(launcher, "the plant", lambda: _node_pids(killed_out, "plant"))[0]
        _wait(launcher, "seq 2500", lambda: (ck := _answered(killed_out)) is not None
              and ck.seq >= 2500)
        os.kill(plant, signal.SIGKILL)
        _wait(launcher, "the restarted plant",
              lambda: [p for p in _node_pids(killed_out, "plant") if p != plant])
        second = _kill_controller(launcher, killed_out, after_seq=3500, old_pid=first)
        third = _kill_controller(launcher, killed_out, after_seq=None, young_s=0.3,
                                 old_pid=second)
        # a hang: the fourth instance SIGSTOPped; the launcher kills it after hang_s
        fourth = _wait(launcher, "a fourth controller", lambda: [
            p for p in _node_pids(killed_out, "controller") if p != third])[0]
        _wait(launcher, "seq 4500", lambda: (ck := _answered(killed_out)) is not None
              and ck.seq >= 4500)
        os.kill(fourth, signal.SIGSTOP)
        err, restarts = _both_done(launcher, clean, killed_out)
    assert [r["node"] for r in restarts] == ["controller", "plant", "controller",
                                             "controller", "controller"], restarts
    assert all(r["cause"] == "killed by SIGKILL" for r in restarts[:4])
    assert restarts[4]["cause"].startswith("hung: its process stopped for 3."), restarts[4]
    assert restarts[0]["restored_seq"] >= 1500 and restarts[1]["restored_seq"] >= 2500
    assert restarts[4]["restored_seq"] >= 4500
    assert "plant 1 times (killed by SIGKILL)" in err, err
    for spec in COMPARED:
        a, b = _logged(clean_out, spec), _logged(killed_out, spec)
        every_sample = spec not in (itf.REFERENCE, itf.CONTROLLER_STATUS, itf.CLOCK)
        assert len(a) == len(b) and (len(a) == 6001 or not every_sample), \
            (spec.name, len(a), len(b))
        differ = [i for i, (x, y) in enumerate(zip(a, b, strict=True)) if x != y]
        assert not differ, f"{spec.name}: {len(differ)} samples differ, first at {differ[:5]}"
    truth = messages(killed_out / "bag", itf.PLANT_TRUTH.name)
    assert truth[-1].n_rejected_unmatched == 0   # the repeats are no foreign commands
    events = [json.loads(m.data) for m in messages(killed_out / "bag", itf.EVENTS.name)]
    assert [e["node"] for e in events if e["event"] == "restarted"] == \
        [r["node"] for r in restarts]              # the log tells the restarts too
    assert not messages(clean_out / "bag", itf.EVENTS.name)
    from attitude_log.columns import log_info

    health = log_info(killed_out / "bag")
    assert health.complete, health.problem


@pytest.mark.parametrize("standby", [True, False], ids=["standby", "restart"])
def test_realtime_through_a_controller_kill_keeps_theta_hat(
        domain_env_factory: Callable[[], dict[str, str]], tmp_path: Path,
        standby: bool) -> None:
    """Realtime: the controller SIGKILLed 6 s in comes back from its checkpoint, and the
    run completes with exit 0.

    - With its warm standby (the default), the standby takes over from the very sample the
      dead one answered last; its first answer's θ̂ differs from that one's only by what
      the law integrates over the samples missed (each counts as much as one sample's
      change just before the kill).
    - Without (``standby: false``), a new process restores; the gap restarts the filter
      and keeps θ̂, so the first answer's θ̂ equals the last one's to 1e-2 relative.

    The samples the plant took without a fresh torque are counted (docs/supervision.md
    gives the measured figures)."""
    scenario = _scenario(tmp_path, "realtime", 15.0,
                         supervision={"controller": {"standby": standby}})
    out = tmp_path / "rt"
    launcher = _launch(domain_env_factory(), out, scenario, "--quiet")
    with _stopped_at_end(launcher):
        _kill_controller(launcher, out, after_seq=600)
        _out, err = launcher.communicate(timeout=120)
    assert launcher.returncode == 0, err
    restarts = json.loads((out / "restarts.json").read_text())
    assert len(restarts) == 1 and restarts[0]["back_after_s"] is not None
    took = restarts[0]["extra"].get("taken_over_by")
    assert (took is not None) == standby, restarts
    states = messages(out / "bag", itf.CONTROLLER_STATE.name)
    seqs = [s.seq for s in states]
    gap = int(np.argmax(np.diff(seqs))) + 1      # the first answer of the new instance
    assert seqs[gap] - seqs[gap - 1] > 1, "no gap in the answers: the kill did not land"
    assert seqs[gap - 1] == restarts[0]["restored_seq"]   # it went on from the last answer
    before = np.array(states[gap - 1].theta_hat)
    after = np.array(states[gap].theta_hat)
    assert np.all(np.abs(before) > 0), before
    missed = seqs[gap] - seqs[gap - 1]
    if standby:
        steps = np.abs(np.diff([s.theta_hat for s in states[gap - 30:gap]], axis=0))
        assert np.all(np.abs(after - before) <= 2.0 * missed * steps.max(axis=0) + 1e-9), \
            (before, after, missed)
    else:
        np.testing.assert_allclose(after, before, rtol=1e-2)
    from attitude_log.report import summary_dict

    shown = summary_dict(out / "bag")["restarts"]   # summary.json's record of it
    assert [r["node"] for r in shown] == ["controller"]
    assert shown[0]["samples_without_fresh_torque"] == missed - 1
    assert shown[0]["t_s"] is not None and shown[0]["t_s"] > 5.0
    print(f"realtime kill ({'standby' if standby else 'restart'}): {missed - 1} samples "
          f"without a fresh torque")


def test_a_spent_restart_budget_ends_the_run_naming_the_policy(
        domain_env_factory: Callable[[], dict[str, str]], tmp_path: Path) -> None:
    """max_restarts 1: the first kill is restarted, the second ends the run with exit code
    RESTARTS_SPENT and a message naming the node and the policy."""
    scenario = _scenario(tmp_path, "lockstep", 300.0,
                         supervision={"controller": {"max_restarts": 1}})
    out = tmp_path / "budget"
    launcher = _launch(domain_env_factory(), out, scenario, "--quiet")
    with _stopped_at_end(launcher):
        first = _kill_controller(launcher, out, after_seq=300, sig=signal.SIGSEGV)
        _kill_controller(launcher, out, after_seq=None, young_s=0.5, old_pid=first)
        _out, err = launcher.communicate(timeout=120)
    assert launcher.returncode == Exit.RESTARTS_SPENT, err
    assert "controller failed again (killed by SIGKILL), and its restart budget is spent: " \
           "supervision.controller.max_restarts = 1 within 60 s" in err, err
    restarts = json.loads((out / "restarts.json").read_text())
    assert [r["cause"] for r in restarts] == ["killed by SIGSEGV"], restarts


def test_without_a_restart_policy_a_killed_controller_ends_the_run(
        domain_env_factory: Callable[[], dict[str, str]], tmp_path: Path) -> None:
    """supervision.controller.restart false: today's rule, the run ends naming the node."""
    scenario = _scenario(tmp_path, "lockstep", 300.0,
                         supervision={"controller": {"restart": False}})
    out = tmp_path / "off"
    launcher = _launch(domain_env_factory(), out, scenario, "--quiet")
    with _stopped_at_end(launcher):
        plant_log = out / "logs" / "plant.log"
        _wait(launcher, "the plant's start", lambda: plant_log.exists()
              and "plant started" in plant_log.read_text())
        time.sleep(0.5)
        os.kill(_node_pids(out, "controller")[0], signal.SIGKILL)
        _out, err = launcher.communicate(timeout=120)
    assert launcher.returncode == Exit.FAILED, err
    assert "controller exited with code -9 while running" in err, err
    assert not checkpoint_path(out, "controller").exists()   # no policy, no checkpoint


STUCK_LAW = """
import time

from attitude_ctrl.laws import ControlLaw


class StuckAfter2s(ControlLaw):
    \"\"\"A proportional law that never returns from its step once t >= 2 s.\"\"\"

    name = "stuck_after_2s"

    def reset(self):
        pass

    def step(self, stamp_ns, sigma_BN, ref):
        while stamp_ns >= 2_000_000_000:
            time.sleep(0.01)
        return [10.0 * (float(ref.q_d[i]) - sigma_BN[i]) for i in range(3)]
"""


def test_a_law_stuck_in_a_loop_is_killed_as_hung_until_the_budget_is_spent(
        domain_env_factory: Callable[[], dict[str, str]], tmp_path: Path) -> None:
    """A hosted law that never returns: the controller answers nothing while a sample
    waits, so the launcher kills it after hang_s and restarts it; the restored law takes
    the same sample and hangs again, until the budget is spent (exit 13, the cause named)."""
    law = tmp_path / "stuck_law.py"
    law.write_text(STUCK_LAW, encoding="utf-8")
    scenario = _scenario(tmp_path, "lockstep", 300.0,
                         controller={"law": f"{law}:StuckAfter2s"},
                         supervision={"controller": {"max_restarts": 1, "hang_s": 2.0}})
    out = tmp_path / "stuck"
    launcher = _launch(domain_env_factory(), out, scenario)
    with _stopped_at_end(launcher):
        _out, err = launcher.communicate(timeout=180)
    assert launcher.returncode == Exit.RESTARTS_SPENT, err
    assert "controller hung: answered nothing for 2." in err, err
    assert "while sample 200 waited" in err, err
    restarts = json.loads((out / "restarts.json").read_text())
    assert len(restarts) == 1 and restarts[0]["cause"].startswith("hung: answered nothing")
    assert restarts[0]["restored_seq"] == 199


def test_a_killed_launchers_nodes_end_by_themselves_and_the_bag_is_whole(
        domain_env_factory: Callable[[], dict[str, str]], tmp_path: Path) -> None:
    """SIGKILL of the launcher mid-run: every node of the run (and the controller's standby)
    ends by itself (the kernel's SIGTERM at the launcher's death, a clean stop), and the
    recorder closed its bag, which reads as a whole log."""
    scenario = _scenario(tmp_path, "realtime", 300.0)
    out = tmp_path / "orphans"
    launcher = _launch(domain_env_factory(), out, scenario, "--quiet")
    try:
        _wait(launcher, "a few answers", lambda: (ck := _answered(out)) is not None
              and ck.seq >= 200)
        _wait(launcher, "the standby", lambda: _node_pids(out, "controller_standby_1"))
        nodes = {n: _node_pids(out, n) for n in ("recorder", "reference", "controller",
                                                 "plant", "controller_standby_1")}
        assert all(len(p) == 1 for p in nodes.values()), nodes
        launcher.kill()
        launcher.wait(10)
        deadline = time.monotonic() + 30
        while any(_node_pids(out, n) for n in nodes) and time.monotonic() < deadline:
            time.sleep(0.2)
        left = {n: _node_pids(out, n) for n in nodes if _node_pids(out, n)}
        assert not left, f"still running 30 s after the launcher died: {left}"
    finally:
        for n in ("recorder", "reference", "controller", "plant", "controller_standby_1"):
            for pid in _node_pids(out, n):
                os.kill(pid, signal.SIGKILL)
    assert (out / "bag" / "metadata.yaml").exists()     # closed, not cut off
    from attitude_log.columns import log_info

    info = log_info(out / "bag")
    assert info.topics[itf.ATTITUDE.name].count >= 200, info.topics


def test_lockstep_through_a_reference_kill_changes_no_number(
        domain_env_factory: Callable[[], dict[str, str]], tmp_path: Path) -> None:
    """The reference SIGKILLed mid-run comes back from its checkpoint (its lead schedule
    before the last tick), sends that tick's references again (the recorder writes them
    once), and the log equals the uninterrupted run's byte for byte."""
    scenario = _scenario(tmp_path, "lockstep", 30.0)
    clean_out, killed_out = tmp_path / "clean", tmp_path / "killed"
    clean = _launch(domain_env_factory(), clean_out, scenario, "--quiet")
    launcher = _launch(domain_env_factory(), killed_out, scenario)
    with _stopped_at_end(launcher, clean):
        ref = _wait(launcher, "the reference", lambda: _node_pids(killed_out, "reference"))[0]
        _wait(launcher, "seq 1000", lambda: (ck := _answered(killed_out)) is not None
              and ck.seq >= 1000)
        os.kill(ref, signal.SIGKILL)
        _err, restarts = _both_done(launcher, clean, killed_out)
    assert [r["node"] for r in restarts] == ["reference"], restarts
    for spec in COMPARED:
        a, b = _logged(clean_out, spec), _logged(killed_out, spec)
        assert a == b, (spec.name, len(a), len(b))
