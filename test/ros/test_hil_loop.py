"""The paper scenario closed through hil_bridge and hw_emulator: real processes, real UDP
sockets and a real pty, every run through the launcher (``attitude-stack run``).

- Lockstep over the link is the correctness test of the HIL path: over UDP and over the
  pty it records the same attitudes, torques and θ̂ as the simulated plant's lockstep run
  of the same scenario (1e-12; they are in fact bit-equal), sample for sample.
- Realtime runs assert logical properties only (the loop closes, converges to a loose
  bound, the link's counters agree with each other and with the device's); how close a
  realtime HIL run comes to the simulated plant is a timing figure, measured by
  ``bench/hil_bench.py`` beside a host stall probe, not asserted here.

Realtime runs never overlap, even when pytest-xdist puts these tests on different workers (a
lock file): two realtime stacks on 2 cores would disturb each other's timing.
"""

from __future__ import annotations

import fcntl
import json
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from stack_util import messages, run_stack, stamp_s, vec

from attitude_common import interfaces as itf
from launch_scripts.processes import write_run_folder
from launch_scripts.scenario import SCENARIO_DIR, load

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.xdist_group("hil")]

LOCKSTEP_DURATION_S = 15.0  # sim time of the exactness runs [s]
REALTIME_DURATION_S = 20.0  # fault-free realtime runs [s]
FAULT_DURATION_S = 20.0     # 10 % loss + 5 ms jitter [s]
OUTAGE_DURATION_S = 10.0
E_LOOSE = 0.1  # |e| at 20 s: from |e(0)| = 1; the sampled loop reaches 0.02 [-]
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


def hil_scenario(tmp: Path, base: str, name: str, **hil: Any) -> Path:
    raw = yaml.safe_load((SCENARIO_DIR / f"{base}.yaml").read_text())
    for key, value in hil.items():
        if isinstance(value, dict):
            raw["hil"].setdefault(key, {}).update(value)
        else:
            raw["hil"][key] = value
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def json_of(run: Path, name: str) -> dict[str, Any]:
    return json.loads((run / name).read_text())


@pytest.fixture(scope="module")
def run_of(tmp_path_factory: pytest.TempPathFactory,
           domain_env_factory: Callable[[], dict[str, str]]) -> Callable[[str], Path]:
    """Runs on demand, once each per module, each on its own DDS domain."""
    tmp = tmp_path_factory.mktemp("hil")

    def make(name: str) -> Path:
        if name in RUNS:
            return RUNS[name]
        lockstep = name.endswith("_lockstep")
        duration = LOCKSTEP_DURATION_S if lockstep else REALTIME_DURATION_S
        args = {
            "sim_lockstep": ["paper"],
            "udp_lockstep": ["hil_udp", "--mode", "lockstep"],
            "pty_lockstep": ["hil_serial", "--mode", "lockstep"],
            "short_lockstep": [str(hil_scenario(tmp, "hil_udp", "short",
                                                emulator={"mrp_set": "short"})),
                               "--mode", "lockstep"],
            "udp": ["hil_udp"],
            "pty": ["hil_serial"],
            "faults": [str(hil_scenario(tmp, "hil_udp", "faults", emulator={
                "loss": 0.1, "jitter_ms": 5.0, "seed": 3}))],
            "outage": [str(hil_scenario(tmp, "hil_udp", "outage", emulator={
                "outage_at_s": 4.0, "outage_s": 2.0}))],
        }[name]
        if name == "faults":
            duration = FAULT_DURATION_S
        elif name == "outage":
            duration = OUTAGE_DURATION_S
        run = tmp / name
        if lockstep:
            run_stack(domain_env_factory(), run, *args, "--duration-s", str(duration),
                      "--no-report", timeout_s=duration * 20 + 120)
        else:
            lock = Path(tempfile.gettempdir()) / "attitude_stack_hil_realtime.lock"
            with open(lock, "w") as handle:
                fcntl.flock(handle, fcntl.LOCK_EX)  # one realtime stack at a time
                run_stack(domain_env_factory(), run, *args, "--duration-s", str(duration),
                          "--no-report", timeout_s=duration + 180)
        RUNS[name] = run
        return run

    return make


def by_stamp(run: Path, topic: str) -> dict[int, Any]:
    """The messages of one topic keyed by stamp [ns]; stamps are unique in lockstep."""
    out: dict[int, Any] = {}
    for m in messages(run / "bag", topic):
        ns = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        assert ns not in out, (topic, ns)
        out[ns] = m
    return out


def check_same_numbers(sim: Path, hil: Path, tol: float = 1e-12) -> int:
    """Attitudes (and their seqs), torques and θ̂ of every sample equal within ``tol``."""
    n = round(LOCKSTEP_DURATION_S * 100) + 1
    att_s, att_h = by_stamp(sim, itf.ATTITUDE.name), by_stamp(hil, itf.ATTITUDE.name)
    assert sorted(att_s) == sorted(att_h) == [k * 10_000_000 for k in range(n)]
    for ns, a in att_s.items():
        b = att_h[ns]
        assert a.seq == b.seq == ns // 10_000_000 and not b.stale
        assert np.max(np.abs(vec(a.q) - vec(b.q))) <= tol, ns
    tq_s, tq_h = by_stamp(sim, itf.TORQUE.name), by_stamp(hil, itf.TORQUE.name)
    common = sorted(set(tq_s) & set(tq_h))
    assert len(common) >= n - 1  # the last sample may be unanswered when the run ends
    for ns in common:
        assert tq_s[ns].seq == tq_h[ns].seq
        assert np.max(np.abs(vec(tq_s[ns].torque) - vec(tq_h[ns].torque))) <= tol, ns
    st_s, st_h = by_stamp(sim, itf.CONTROLLER_STATE.name), \
        by_stamp(hil, itf.CONTROLLER_STATE.name)
    assert sorted(st_s) == sorted(st_h) == sorted(tq_s)
    for ns in common:
        d = np.array(st_s[ns].theta_hat) - np.array(st_h[ns].theta_hat)
        assert np.max(np.abs(d)) <= tol, ns
    return len(common)


def test_lockstep_over_udp_and_pty_records_the_sim_plant_numbers(
        run_of: Callable[[str], Path]) -> None:
    """The correctness test of the HIL path: protocol, link, bridge and emulator add
    nothing to the numbers, over either transport."""
    sim = run_of("sim_lockstep")
    for kind in ("udp", "pty"):
        hil = run_of(f"{kind}_lockstep")
        for node in ("controller", "reference"):  # the same programs, same parameters
            assert (sim / "params" / f"{node}.yaml").read_bytes() == \
                (hil / "params" / f"{node}.yaml").read_bytes()
        assert not (hil / "logs" / "plant.log").exists()
        n = check_same_numbers(sim, hil)
        b = json_of(hil, "hil_bridge_latency.json")
        e = json_of(hil, "hw_emulator_stats.json")
        assert b["mode"] == "lockstep" and b["device_hello"] == {"step": True,
                                                                 "period_ns": 10_000_000}
        # every sample published once, answered once (the last is the end of the run)
        assert b["published"] == round(LOCKSTEP_DURATION_S * 100) + 1
        assert b["unanswered"] == 1 and b["unexpected"] == 0
        assert (b["crc"], b["auth"], b["replay"], b["malformed"], b["gaps"]) == (0,) * 5
        assert e["rejected"] == {} and e["stale_torque_ticks"] == 0
        # the device stepped once per answered sample: answers = steps + answers to copies
        assert e["frames_in"] == b["frames_out"] == b["published"] - 1 + b["resent_out"]
        assert e["answered"] == b["frames_out"] and b["resent_in"] <= e["resends"]
        health = messages(hil / "bag", itf.LINK_HEALTH.name)
        assert health and not any(h.stale for h in health)
        assert [stamp_s(h.header) for h in health] == sorted(stamp_s(h.header)
                                                             for h in health)
        print(f"{kind} lockstep: {n} samples equal to the sim plant's; resent "
              f"{b['resent_in']} device copies before/at the start")


def test_realtime_udp_and_pty_close_the_loop(run_of: Callable[[str], Path],
                                             tmp_path: Path) -> None:
    """Logical properties of fault-free realtime HIL runs (figures: bench/hil_bench.py)."""
    sim_cfg = write_run_folder(load("paper", {"mode": "realtime",
                                              "duration_s": REALTIME_DURATION_S}),
                               tmp_path / "sim")
    for kind in ("udp", "pty"):
        hil = run_of(kind)
        for node in ("controller", "reference"):
            assert (sim_cfg / "params" / f"{node}.yaml").read_bytes() == \
                (hil / "params" / f"{node}.yaml").read_bytes()
        att = messages(hil / "bag", itf.ATTITUDE.name)
        good = [m for m in att if not m.stale]
        seqs = np.array([m.seq for m in good])
        stamps = np.array([stamp_s(m.header) for m in good])
        assert len(good) > 0 and np.all(np.diff(seqs) > 0) and np.all(np.diff(stamps) > 0)
        # stale samples (a silence > stale_timeout_s) repeat the last good sample
        last_good: dict[int, bool] = {int(s): True for s in seqs}
        assert all(int(m.seq) in last_good for m in att if m.stale)
        # the loop closes: every torque answers a published sample, and converges
        torques = messages(hil / "bag", itf.TORQUE.name)
        assert torques and {t.seq for t in torques} <= {m.seq for m in att}
        e = e_end(hil)
        print(f"{kind} realtime |e|({REALTIME_DURATION_S:g} s) = {e:.4g}")
        assert e < E_LOOSE
        # the counters agree with each other and with the device's
        b = json_of(hil, "hil_bridge_latency.json")
        dev = json_of(hil, "hw_emulator_stats.json")
        health = messages(hil / "bag", itf.LINK_HEALTH.name)
        last = health[-1]
        assert (last.crc_failures, last.auth_failures, last.replays, last.malformed) == \
            (0, 0, 0, 0)
        assert (b["crc"], b["auth"], b["replay"], b["malformed"]) == (0, 0, 0, 0)
        assert last.frames_in == b["frames_in"] and last.gaps == b["gaps"]
        assert b["published"] == len(good)  # each frame after the start published once
        assert last.frames_in >= len(good)  # plus those before the start signal
        assert last.gaps <= dev["send_errors"]  # no loss on this wire but unsendable frames
        # one TORQUE frame per TorqueCommand taken (the last ones may come after the stop)
        assert last.frames_out == b["frames_out"] <= len(torques)
        assert dev["frames_in"] <= b["frames_out"] and dev["rejected"] == {}
        assert dev["hellos"] >= 1 and b["device_hello"] == {"step": False,
                                                            "period_ns": 10_000_000}
        # a silence (host stall > stale_timeout_s) is reported when, and only when, it was
        assert (b["outages"] > 0) == any(h.stale for h in health)
        assert (b["stale_published"] > 0) == (len(att) > len(good))
        assert np.isfinite(last.rtt_ms) and last.rtt_ms > 0.0


def test_lockstep_short_mrp_set_converges_like_the_continuous_one(
        run_of: Callable[[str], Path]) -> None:
    """The device reports the short set (|σ| <= 1, the shadow set above 1) as sensors do;
    the controller's input stage takes either set, so the loop is the unswitched one."""
    short, cont = run_of("short_lockstep"), run_of("sim_lockstep")
    att = messages(short / "bag", itf.ATTITUDE.name)
    norms = np.array([np.linalg.norm(vec(m.q)) for m in att])
    cnorms = np.array([np.linalg.norm(vec(m.q))
                       for m in messages(cont / "bag", itf.ATTITUDE.name)])
    assert norms.max() <= 1.0 + 1e-12
    assert cnorms.max() > 1.0  # the paper's cone crosses |σ| = 1: the sets do differ
    st_s = by_stamp(short, itf.CONTROLLER_STATE.name)
    st_c = by_stamp(cont, itf.CONTROLLER_STATE.name)
    assert sorted(st_s) == sorted(st_c)
    e_s = np.array([np.linalg.norm(vec(st_s[k].e)) for k in sorted(st_s)])
    e_c = np.array([np.linalg.norm(vec(st_c[k].e)) for k in sorted(st_c)])
    th = np.array([list(st_s[k].theta_hat) for k in sorted(st_s)])
    th_c = np.array([list(st_c[k].theta_hat) for k in sorted(st_c)])
    print(f"short set: |e| end {e_s[-1]:.4g} vs continuous {e_c[-1]:.4g}; max |de| "
          f"{np.max(np.abs(e_s - e_c)):.3g}, max |dtheta| {np.max(np.abs(th - th_c)):.3g}")
    assert np.max(np.abs(e_s - e_c)) <= 1e-9
    assert np.max(np.abs(th - th_c)) <= 1e-6 * max(1.0, np.max(np.abs(th_c)))


def test_loss_and_jitter_still_converge(run_of: Callable[[str], Path]) -> None:
    hil = run_of("faults")
    e_hil = e_end(hil)
    print(f"|e|({FAULT_DURATION_S:g} s), 10 % loss + 5 ms jitter: {e_hil:.4g}")
    assert e_hil < E_LOOSE
    last = messages(hil / "bag", itf.LINK_HEALTH.name)[-1]
    dev = json_of(hil, "hw_emulator_stats.json")
    n = last.frames_in + last.gaps
    assert 0.05 <= last.gaps / n <= 0.15, (last.gaps, n)  # ~10 % of device frames lost
    # a gap is a frame lost on the wire, or one overtaken by the next (5 ms jitter) and
    # then rejected as out of order: never acted on
    assert 0 < last.gaps - last.replays <= dev["lost_out"]
    assert last.replays <= last.gaps


def test_outage_reported_and_recovered(run_of: Callable[[str], Path]) -> None:
    hil = run_of("outage")
    health = messages(hil / "bag", itf.LINK_HEALTH.name)
    eps = episodes([stamp_s(h.header) for h in health], [h.stale for h in health])
    assert eps, "no LinkHealth reported the outage"
    assert not health[-1].stale
    b = json_of(hil, "hil_bridge_latency.json")
    dev = json_of(hil, "hw_emulator_stats.json")
    assert b["outages"] >= 1 and dev["lost_out"] > 0 and dev["lost_in"] > 0
    # every device frame lost in the outage is counted as a gap, and only those
    assert health[-1].gaps == dev["lost_out"] and health[-1].replays == 0
    att = messages(hil / "bag", itf.ATTITUDE.name)
    stale = [m for m in att if m.stale]
    assert len(stale) == b["stale_published"] > 0
    start, end = max(eps, key=lambda e: e[1] - e[0])
    longest = [m for m in stale if start - 0.2 <= stamp_s(m.header) <= end + 0.2]
    assert longest and len({m.seq for m in longest}) == 1  # the last good sample, repeated
    good_before = [m.seq for m in att if not m.stale and
                   stamp_s(m.header) < stamp_s(longest[0].header)]
    assert longest[0].seq == good_before[-1]
    states = messages(hil / "bag", itf.CONTROLLER_STATE.name)
    held = [s for s in states if s.status == s.STATUS_HELD]
    assert states[-1].n_stale == len(stale) and len(held) >= len(stale)
    t_stale_end = max(stamp_s(m.header) for m in longest)
    after = [s for s in states if stamp_s(s.header) > t_stale_end]
    assert after and after[-1].n_steps > after[0].n_steps  # the loop runs again
    assert after[-1].status == after[-1].STATUS_OK
    e = np.linalg.norm(vec(after[-1].e))
    assert np.isfinite(e) and e < 0.5, e
