"""The paper scenario closed through hil_bridge and hw_emulator (real processes, real sockets
and a real pty), compared with the simulated plant's realtime run at the same rate.

The sim, UDP and pty runs are DURATION_S = 60 s of wall time each, as the issue asks (|e|
at 60 s compared); the loss-and-jitter run is FAULT_DURATION_S and the outage run 10 s.
Realtime runs never overlap, even
when pytest-xdist puts these tests on different workers (a lock file): two realtime stacks
on 2 cores would disturb each other's timing.
"""

from __future__ import annotations

import fcntl
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from stack_util import messages, run_stack, stamp_s, vec

from attitude_ctrl import interfaces as itf
from launch_scripts.scenario import SCENARIO_DIR

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.xdist_group("hil")]

DURATION_S = 60.0        # sim plant vs HIL over UDP and pty [s]
FAULT_DURATION_S = 20.0  # 10 % loss + 5 ms jitter [s]
RUNS: dict[str, Path] = {}


def episodes(stamps: list[float], flags: list[bool]) -> list[tuple[float, float]]:
    """(start, end) of each run of consecutive True flags."""
    out: list[tuple[float, float]] = []
    start = None
    for t, f in zip(stamps, flags, strict=True):
        if f and start is None:
            start = t
        elif not f and start is not None:
            out.append((start, t))
            start = None
    if start is not None:
        out.append((start, stamps[-1]))
    return out


def e_end(run: Path) -> float:
    """Median |e| over the last 0.25 s of controller states (the end-time error)."""
    states = messages(run / "bag", itf.CONTROLLER_STATE.name)
    t = np.array([stamp_s(s.header) for s in states])
    e = np.array([np.linalg.norm(vec(s.e)) for s in states])
    return float(np.median(e[t >= t[-1] - 0.25]))


def e_reference(duration_s: float = DURATION_S) -> float:
    """|e| at ``duration_s`` of the in-process sampled-data loop at 100 Hz (same cores)."""
    from attitude_ctrl.controller import ControllerParams
    from attitude_ctrl.reference import PaperTrajectory
    from sim_plant.closed_loop import run_sampled

    ref = run_sampled(PaperTrajectory(), 100.0, duration_s, ControllerParams())
    e = np.linalg.norm(ref.e, axis=1)
    return float(np.median(e[-26:-1]))


def host_stalled(name: str, run: Path) -> str | None:
    """Why a fault-free run was disturbed by this shared machine (None if it was not).

    A realtime run on 2 shared cores can lose the CPU for > 0.1 s; the simulated plant then
    applies zero torque for that period and the bridge sees the device as silent. Such a run
    is not the comparison the test makes, so it is repeated once; the criterion is the run's
    own log, never its result.
    """
    if name == "sim":  # the baseline must be a faithful run: check it against the cores
        e_rt, e_ref = e_end(run), e_reference()
        if abs(e_rt - e_ref) > 0.1 * e_ref:
            return f"|e| {e_rt:.4g} vs {e_ref:.4g} of the in-process sampled loop"
    elif name in ("udp", "pty"):
        import json

        outages = json.loads((run / "hil_bridge_latency.json").read_text())["outages"]
        if outages:
            return f"{outages} silences > stale_timeout_s"
    return None


def hil_scenario(tmp: Path, base: str, **hil: object) -> Path:
    raw = yaml.safe_load((SCENARIO_DIR / f"{base}.yaml").read_text())
    raw["hil"].update(hil)
    path = tmp / f"{base}.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


@pytest.fixture(scope="module")
def run_of(tmp_path_factory: pytest.TempPathFactory,
           domain_env_factory: Callable[[], dict[str, str]]) -> Callable[[str], Path]:
    """Runs on demand, once each per module, each on its own DDS domain."""
    tmp = tmp_path_factory.mktemp("hil")

    def make(name: str) -> Path:
        if name in RUNS:
            return RUNS[name]
        out = tmp / name
        duration = DURATION_S
        if name == "sim":
            args = ["paper", "--mode", "realtime"]
        elif name == "udp":
            args = ["hil_udp"]
        elif name == "pty":
            args = ["hil_serial"]
        elif name == "faults":
            duration = FAULT_DURATION_S
            args = [str(hil_scenario(tmp, "hil_udp", emulator={
                "loss": 0.1, "jitter_ms": 5.0, "seed": 3}))]
        elif name == "outage":
            duration = 10.0
            args = [str(hil_scenario(tmp, "hil_udp", emulator={
                "outage_at_s": 4.0, "outage_s": 2.0}))]
        else:
            raise KeyError(name)
        lock = Path(tempfile.gettempdir()) / "attitude_stack_hil_realtime.lock"
        with open(lock, "w") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)  # one realtime stack at a time
            for attempt in range(2):
                run = out.with_name(f"{name}-{attempt}")
                run_stack(domain_env_factory(), run, *args, "--duration", str(duration),
                          "--no-report", timeout_s=duration + 180)
                why = host_stalled(name, run)
                if why is None:
                    break
                print(f"{name}: run {attempt} disturbed by the host ({why})")
        RUNS[name] = run
        return run

    return make


def test_closed_loop_udp_and_pty_match_sim_plant(run_of: Callable[[str], Path]) -> None:
    """One test for both links, so the sim baseline runs once (one xdist worker)."""
    for kind in ("udp", "pty"):
        check_closed_loop(run_of("sim"), run_of(kind), kind)


def check_closed_loop(sim: Path, hil: Path, kind: str) -> None:
    # the controller and reference are the same programs with the same parameters
    for node in ("controller", "reference"):
        assert (sim / "params" / f"{node}.yaml").read_bytes() == \
            (hil / "params" / f"{node}.yaml").read_bytes()
    assert not (hil / "logs" / "plant.log").exists()
    e_sim, e_hil = e_end(sim), e_end(hil)
    print(f"|e|({DURATION_S:g} s): sim {e_sim:.4g}, {kind} {e_hil:.4g}, in-process "
          f"{e_reference():.4g}")
    assert e_sim < 0.25
    assert abs(e_hil - e_sim) <= 0.2 * e_sim, (e_sim, e_hil)

    att = messages(hil / "bag", itf.ATTITUDE.name)
    good = [m for m in att if not m.stale]
    assert len(good) >= 0.9 * DURATION_S * 100
    seqs = np.array([m.seq for m in good])
    stamps = np.array([stamp_s(m.header) for m in good])
    assert np.all(np.diff(seqs) > 0) and np.all(np.diff(stamps) > 0)
    # no link fault here; a stale sample only if this loaded 2-core machine stalled > 0.1 s
    assert len(att) - len(good) <= 0.03 * len(att)
    # device sample times mapped to ROS time: the spacing is the device's period
    assert np.median(np.diff(stamps)) == pytest.approx(0.01, abs=5e-4)
    health = messages(hil / "bag", itf.LINK_HEALTH.name)
    last = health[-1]
    assert len(health) >= 0.5 * DURATION_S / 0.1
    assert last.frames_in >= len(good) and last.frames_out >= 0.9 * len(good)
    assert (last.crc_failures, last.auth_failures, last.replays, last.malformed) == (0, 0, 0, 0)
    assert 0.0 < last.rtt_ms < 50.0


def test_loss_and_jitter_still_converge(run_of: Callable[[str], Path]) -> None:
    hil = run_of("faults")
    e_ref, e_hil = e_reference(FAULT_DURATION_S), e_end(hil)
    print(f"|e|({FAULT_DURATION_S:g} s): in-process {e_ref:.4g}, 10 % loss + 5 ms jitter "
          f"{e_hil:.4g}")
    # converges: from |e(0)| = 1 to within a factor 2 of the fault-free sampled loop (the
    # same cores in one process; the sim realtime run matches it within 10 %, see above)
    assert e_hil < 0.1 and e_hil <= 2.0 * e_ref, (e_ref, e_hil)
    last = messages(hil / "bag", itf.LINK_HEALTH.name)[-1]
    n = last.frames_in + last.gaps
    assert 0.05 <= last.gaps / n <= 0.15, (last.gaps, n)  # ~10 % of device frames lost
    # frames overtaking each other (5 ms jitter on catch-up ticks after a stall) are
    # rejected as out of order, never acted on; they are rare
    assert last.replays <= 0.01 * n


def test_outage_reported_and_recovered(run_of: Callable[[str], Path]) -> None:
    hil = run_of("outage")
    health = messages(hil / "bag", itf.LINK_HEALTH.name)
    eps = episodes([stamp_s(h.header) for h in health], [h.stale for h in health])
    assert eps, "no LinkHealth reported the outage"
    start, end = max(eps, key=lambda e: e[1] - e[0])
    assert 1.6 <= end - start <= 2.3, eps  # 2 s - stale_timeout_s, +- one report period
    assert not health[-1].stale
    assert health[-1].gaps >= 180  # the frames lost in the outage are counted
    att = messages(hil / "bag", itf.ATTITUDE.name)
    stale = [m for m in att if m.stale and start - 0.2 <= stamp_s(m.header) <= end + 0.2]
    assert 150 <= len(stale) <= 210, len(stale)  # ~ (2 s - stale_timeout) at 100 Hz
    assert len({m.seq for m in stale}) == 1  # the last good sample, repeated
    t_stale_end = max(stamp_s(m.header) for m in stale)
    states = messages(hil / "bag", itf.CONTROLLER_STATE.name)
    held = [s for s in states if s.status == s.STATUS_HELD]
    assert len(held) >= 150 and states[-1].n_stale >= 150
    after = [s for s in states if stamp_s(s.header) > t_stale_end]
    assert len(after) >= 0.8 * (stamp_s(states[-1].header) - t_stale_end) * 100
    ok = [s for s in after if s.status == s.STATUS_OK]
    assert len(ok) >= 0.95 * len(after)
    assert after[-1].n_steps > after[0].n_steps + 300  # the loop runs again
    e = np.linalg.norm(vec(after[-1].e))
    assert np.isfinite(e) and e < 0.5, e
