"""The loop executive (sim_plant.loop), no ROS: each rule against expectations written here
independently (hand-computed pieces, a last-non-dropped rule, an independent integration)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from sim_plant.loop import ZERO_TORQUE_B, LoopExecutive, LoopParams, torque_segments
from sim_plant.plant import PlantParams, RigidBodyPlant

MS = 1_000_000  # ns
J = np.array([[20.0, 1.2, 0.9], [1.2, 17.0, 1.4], [0.9, 1.4, 15.0]])


class Recorder:
    """A plant core stand-in that records each step(tau_B, dt_s)."""

    def __init__(self) -> None:
        self.calls: list[tuple[tuple[float, ...], float]] = []

    def step(self, tau_B: object, dt_s: float) -> None:
        self.calls.append((tuple(float(x) for x in tau_B), dt_s))  # type: ignore[attr-defined]


def vec(i: int) -> tuple[float, float, float]:
    return (float(i + 1), -0.5 * (i + 1), 0.25)


commands = st.lists(st.one_of(st.none(), st.integers(0, 50).map(vec)), min_size=1,
                    max_size=40)


@settings(max_examples=60, deadline=None)
@given(cmds=commands, delay=st.integers(0, 5))
def test_delay_of_n_samples_and_dropped_samples_hold(cmds: list, delay: int) -> None:
    """Applied over [t_k, t_k+1]: the newest command given at or before sample k - N
    (a dropped sample gives none), zero before the first; one full period each."""
    rec = Recorder()
    loop = LoopExecutive(LoopParams(period_ns=10 * MS, delay_samples=delay), rec.step)
    for c in cmds:
        loop.sample(c)
    for k, (tau, dt) in enumerate(rec.calls):
        given_ = [c for c in cmds[:max(k - delay + 1, 0)] if c is not None]
        assert tau == (given_[-1] if given_ else ZERO_TORQUE_B), k
        assert dt == 0.01
    assert loop.k == len(cmds) and loop.t_ns == len(cmds) * 10 * MS
    assert loop.stamp_ns == loop.t_ns
    assert loop.n_held == sum(c is None for c in cmds)
    assert loop.n_commands == len(cmds) - loop.n_held
    assert loop.n_expired == loop.n_uncommanded == 0


@settings(max_examples=60, deadline=None)
@given(cmds=commands, delay=st.integers(0, 3),
       timeout_ms=st.one_of(st.none(), st.integers(1, 35)))
def test_sample_is_command_at_t_k_plus_advance(cmds: list, delay: int,
                                               timeout_ms: int | None) -> None:
    """The sampled entry point is the event rules with arrivals at the sample times."""
    p = LoopParams(period_ns=10 * MS, delay_samples=delay,
                   torque_timeout_ns=None if timeout_ms is None else timeout_ms * MS)
    a, b = Recorder(), Recorder()
    la, lb = LoopExecutive(p, a.step), LoopExecutive(p, b.step)
    for k, c in enumerate(cmds):
        la.sample(c)
        lb.command(k * 10 * MS, c)
        lb.advance((k + 1) * 10 * MS)
    assert a.calls == b.calls
    assert la.telemetry() == lb.telemetry()


def test_arrival_splits_the_period_and_timeout_zeroes_it() -> None:
    """Event mode, hand-computed: a torque arriving 2 ms into a period acts for the last 8
    ms; with a 100 ms timeout it stops 100 ms after its arrival; samples counted."""
    rec = Recorder()
    loop = LoopExecutive(LoopParams(period_ns=10 * MS, torque_timeout_ns=100 * MS),
                         rec.step, start_ns=None)
    t0 = 1_000 * MS
    assert loop.advance(t0) is False and rec.calls == []  # sets the start only
    assert loop.k == 0 and loop.n_uncommanded == 0
    tau = (1.5, -0.5, 0.25)
    loop.command(t0 + 2 * MS, tau)
    assert loop.advance(t0 + 10 * MS) is True
    assert loop.advance(t0 + 20 * MS) is True
    assert loop.advance(t0 + 110 * MS) is False  # expired at t0 + 102 ms
    assert loop.advance(t0 + 120 * MS) is False
    z = ZERO_TORQUE_B
    assert rec.calls == [(z, 0.002), (tau, 0.008), (tau, 0.01), (tau, 0.082), (z, 0.008),
                         (z, 0.01)]
    assert (loop.k, loop.n_expired, loop.n_uncommanded) == (4, 2, 0)
    # a new command ends the zero stretch at its arrival
    loop.command(t0 + 125 * MS, (0.0, 1.0, 0.0))
    loop.advance(t0 + 130 * MS)
    assert rec.calls[-2:] == [(z, 0.005), ((0.0, 1.0, 0.0), 0.005)]
    assert loop.elapsed_ns == 130 * MS


def test_uncommanded_samples_counted_and_two_arrivals_in_one_period() -> None:
    rec = Recorder()
    loop = LoopExecutive(LoopParams(period_ns=10 * MS, torque_timeout_ns=50 * MS), rec.step)
    assert loop.advance(10 * MS) is False and loop.n_uncommanded == 1
    loop.command(13 * MS, (1.0, 0.0, 0.0))
    loop.command(17 * MS, (2.0, 0.0, 0.0))
    loop.command(16 * MS, (3.0, 0.0, 0.0))  # stamped before the plant's time: never back-dated
    loop.advance(20 * MS)
    assert rec.calls == [(ZERO_TORQUE_B, 0.01), (ZERO_TORQUE_B, 0.003), ((1.0, 0.0, 0.0), 0.004),
                         ((3.0, 0.0, 0.0), 0.003)]
    assert loop.rx_ns == 17 * MS and loop.n_uncommanded == 1 and loop.k == 2


@settings(max_examples=200, deadline=None)
@given(t0=st.integers(0, 10**6), length=st.integers(0, 10**6),
       rx_back=st.one_of(st.none(), st.integers(0, 2 * 10**6)),
       timeout=st.one_of(st.none(), st.integers(1, 10**6)))
def test_segments_cover_the_interval_and_zero_exactly_after_the_timeout(
        t0: int, length: int, rx_back: int | None, timeout: int | None) -> None:
    t1 = t0 + length
    rx = None if rx_back is None else t0 - rx_back
    segs = torque_segments(t0, t1, rx, timeout)
    if length == 0:
        assert segs == []
        return
    assert segs[0][0] == t0 and segs[-1][1] == t1
    assert all(a < b for a, b, _ in segs)
    assert all(segs[i][1] == segs[i + 1][0] for i in range(len(segs) - 1))
    for a, b, acts in segs:  # every instant: acts iff before rx + timeout
        for t in (a, (a + b) // 2, b - 1):
            expect = rx is None or timeout is None or t < rx + timeout
            assert acts == expect, (t, segs)


def _rhs(t: float, x: np.ndarray, u: Callable[[float], Sequence[float]]) -> np.ndarray:
    """Written here: Euler's equation and MRP kinematics."""
    s, w = x[:3], x[3:]
    ss = s @ s
    S = np.array([[0.0, -s[2], s[1]], [s[2], 0.0, -s[0]], [-s[1], s[0], 0.0]])
    sdot = 0.25 * ((1.0 - ss) * np.eye(3) + 2.0 * S + 2.0 * np.outer(s, s)) @ w
    wdot = np.linalg.solve(J, np.asarray(u(t)) - np.cross(w, J @ w))
    return np.concatenate([sdot, wdot])


def test_split_period_matches_an_independent_integration() -> None:
    """A 10 ms period, torque 1 before the arrival at 3.7 ms, torque 2 after, expiring at
    8.1 ms: the executive's pieces on the DOP853 plant equal one solve_ivp of the piecewise
    torque (events not used: dense steps across the jumps)."""
    plant = RigidBodyPlant(PlantParams(J_B=J, omega0=(0.3, -0.2, 0.5), sigma0=(0.1, 0.2, -0.1),
                                       integrator="dop853"))
    loop = LoopExecutive(LoopParams(period_ns=10 * MS, torque_timeout_ns=int(4.4 * MS)),
                         plant.step)
    tau1, tau2 = (2.0, -1.0, 0.5), (-3.0, 4.0, 1.0)
    loop.command(0, tau1)
    loop.advance(10 * MS)
    loop.command(int(13.7 * MS), tau2)
    loop.advance(20 * MS)

    def u(t: float) -> tuple[float, ...]:
        if t < 0.01:
            return tau1 if t < 0.0044 else (0.0, 0.0, 0.0)
        if t < 0.0137:
            return (0.0, 0.0, 0.0)
        return tau2 if t < 0.0181 else (0.0, 0.0, 0.0)

    x0 = np.array([0.1, 0.2, -0.1, 0.3, -0.2, 0.5])
    sol = solve_ivp(lambda t, x: _rhs(t, x, u), (0.0, 0.02), x0, method="DOP853", rtol=1e-12,
                    atol=1e-14, max_step=1e-5)
    assert sol.success
    np.testing.assert_allclose(plant.state, sol.y[:, -1], rtol=0, atol=1e-10)
    assert plant.stamp_ns == 20 * MS


def test_reset_mid_run_clears_everything() -> None:
    """After a reset the executive does exactly what a fresh one does."""
    def run(loop: LoopExecutive) -> None:
        loop.advance(5 * MS)
        loop.command(7 * MS, (1.0, 2.0, 3.0))
        loop.advance(15 * MS)
        for c in [(4.0, 0.0, 0.0), None, (0.0, 5.0, 0.0)]:
            loop.command(loop.t_ns + MS, c)
            loop.advance(loop.t_ns + 10 * MS)
        loop.advance(loop.t_ns + 300 * MS)

    p = LoopParams(period_ns=10 * MS, delay_samples=2, torque_timeout_ns=30 * MS,
                   duration_ns=40 * MS)
    fresh_rec, rec = Recorder(), Recorder()
    fresh = LoopExecutive(p, fresh_rec.step, start_ns=None)
    run(fresh)
    used = LoopExecutive(p, rec.step, start_ns=None)
    run(used)
    assert used.n_expired > 0 and used.n_held == 1 and used.done
    used.reset(None)
    assert used.telemetry() == LoopExecutive(p, Recorder().step, None).telemetry()
    assert (used.tau_B, used.tau_cmd_B, used.rx_ns) == (ZERO_TORQUE_B, ZERO_TORQUE_B, None)
    assert not used.done
    rec.calls.clear()
    run(used)
    assert rec.calls == fresh_rec.calls
    assert used.telemetry() == fresh.telemetry()


def test_done_and_params() -> None:
    loop = LoopExecutive(LoopParams.from_seconds(100.0, duration_s=0.03), Recorder().step)
    assert loop.params.period_ns == 10 * MS and loop.params.duration_ns == 30 * MS
    for _ in range(3):
        assert not loop.done
        loop.sample((0.0, 0.0, 0.0))
    assert loop.done and loop.stamp_ns == 30 * MS
    assert LoopParams.from_seconds(3.0).period_ns == 333_333_333
    assert LoopParams.from_seconds(100, torque_timeout_s=0.1).torque_timeout_ns == 100 * MS
    for kw, name in (({"period_ns": 0}, "period_ns"),
                     ({"period_ns": 1, "delay_samples": -1}, "delay_samples"),
                     ({"period_ns": 1, "torque_timeout_ns": 0}, "torque_timeout_ns"),
                     ({"period_ns": 1.5}, "period_ns"),
                     ({"period_ns": 1, "duration_ns": -1}, "duration_ns")):
        with pytest.raises(ValueError, match=name):
            LoopParams(**kw)
    with pytest.raises(ValueError, match="rate_hz"):
        LoopParams.from_seconds(-1.0)
    assert math.isclose(loop._period_s, 0.01)
