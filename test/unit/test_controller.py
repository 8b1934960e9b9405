"""The paper's law in the one host (``paper_law.paper_controller``): discrete equations
against a re-implementation written here (numpy matrices, filter coefficients by numerical
quadrature), FOH exactness, reset, rejection, saturation, the gap restart and parameter
validation."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.integrate import quad, solve_ivp

from attitude_common.mrp import T_of, nearer_mrp_set, regressor_W, regressor_W_dot, shadow_set
from attitude_ctrl.controller import (
    STATUS_VALUES,
    ControllerParams,
    foh_coefficients,
    zoh_coefficients,
)
from attitude_ctrl.laws import HostedController
from attitude_ctrl.paper_law import paper_controller
from attitude_ctrl.reference import HoldTrajectory, PaperTrajectory, ReferenceSample

MS = 1_000_000  # ns per ms


def _ref_at(t: float) -> ReferenceSample:
    return PaperTrajectory().sample(t)


def _meas(n: int) -> np.ndarray:
    """A smooth, non-trivial fake measurement sequence."""
    return np.array([0.1 * math.sin(0.3 * n), 0.05 * n / (1 + 0.01 * n), 0.2 * math.cos(0.1 * n)])


# -- reference implementation of the discrete law ------------------------------------------
def _quad_coeffs(a: float, h: float) -> tuple[float, float, float]:
    """x_n = Φx + β_prev u_prev + β_cur u_cur for ẋ = −a x + u, u linear over [0, h]."""
    bp = quad(lambda s: math.exp(-a * (h - s)) * (1 - s / h), 0, h, epsabs=1e-15)[0]
    bc = quad(lambda s: math.exp(-a * (h - s)) * (s / h), 0, h, epsabs=1e-15)[0]
    return math.exp(-a * h), bp, bc


class _Reference:
    """Eqs. 18-20, 29-30 with FOH filter and trapezoidal integrals, plainly in numpy."""

    def __init__(self, p: ControllerParams) -> None:
        self.k = 1.0 + p.k_s
        self.G = np.array(p.gamma)
        self.th0 = np.array(p.theta_hat0)
        self.started = False

    def step(self, t_ns: int, q: np.ndarray, r: ReferenceSample) -> dict[str, np.ndarray]:
        k = self.k
        e = r.q_d - q
        W = regressor_W(r.q_d, r.q_d_dot, r.q_d_ddot)
        Wd = regressor_W_dot(r.q_d, r.q_d_dot, r.q_d_ddot, r.q_d_dddot)
        if not self.started:
            p = k * e
            self.I1 = np.zeros(6)
            self.I2 = np.zeros(6)
            self.c = self.th0 - self.G * (W.T @ e)
        else:
            h = (t_ns - self.t_ns) * 1e-9
            phi, bp, bc = _quad_coeffs(k + 1.0, h)
            p = phi * self.p + (k * k + 1.0) * (bp * self.e + bc * e)
        ef = -k * e + p
        g1 = W.T @ (e + ef)
        g2 = Wd.T @ e
        if self.started:
            self.I1 = self.I1 + 0.5 * h * (self.g1 + g1)
            self.I2 = self.I2 + 0.5 * h * (self.g2 + g2)
        theta = self.G * (self.I1 + W.T @ e - self.I2) + self.c
        tau = T_of(q).T @ (W @ theta - k * ef + e)
        self.started = True
        self.t_ns, self.e, self.p, self.g1, self.g2 = t_ns, e, p, g1, g2
        return {"p": p, "e_f": ef, "theta_hat": theta, "tau_B": tau, "e": e}


@settings(max_examples=15, deadline=None)
@given(
    st.lists(st.integers(1, 40), min_size=5, max_size=25),
    st.floats(5.0, 80.0),
    st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6),
)
def test_step_equals_reference_implementation(
    gaps_ms: list[int], k_s: float, theta0: list[float]
) -> None:
    """Random variable intervals (1-40 ms), gains and θ̂(0)."""
    params = ControllerParams(k_s=k_s, theta_hat0=tuple(theta0))
    ctrl = paper_controller(params)
    ref = _Reference(params)
    t_ns = 3 * MS
    for n, gap in enumerate([0, *gaps_ms]):
        t_ns += gap * MS
        r = _ref_at(t_ns * 1e-9)
        q = _meas(n)
        tau, tel = ctrl.step(t_ns, q, r)
        want = ref.step(t_ns, q, r)
        assert tel.accepted
        assert tel.status == ("initialized" if n == 0 else "ok")
        for key in ("e", "p", "e_f", "theta_hat", "tau_B"):
            got = getattr(tel, key)
            scale = max(1.0, float(np.abs(want[key]).max()))
            np.testing.assert_allclose(got, want[key], rtol=0, atol=1e-9 * scale, err_msg=key)
        np.testing.assert_array_equal(tau, tel.tau_B)
    assert tel.n_steps == len(gaps_ms) + 1


def test_first_sample_initializes_as_the_paper() -> None:
    """p(0) = k e(0) → e_f(0) = 0; θ̂(0) as set; τ(0) = Tᵀ(q)[W_d θ̂(0) + e]."""
    th0 = (18.0, 16.0, 14.0, 1.0, 1.0, 1.0)
    ctrl = paper_controller(ControllerParams(theta_hat0=th0))
    r = _ref_at(0.0)
    q = np.array([0.01, -0.02, 0.03])
    tau, tel = ctrl.step(0, q, r)
    e = r.q_d - q
    assert tel.status == "initialized" and tel.accepted and tel.dt_s == 0.0
    np.testing.assert_allclose(tel.p, 50.0 * e, atol=1e-15)
    np.testing.assert_allclose(tel.e_f, 0.0, atol=1e-14)
    np.testing.assert_allclose(tel.theta_hat, th0, atol=1e-9)
    W = regressor_W(r.q_d, r.q_d_dot, r.q_d_ddot)
    np.testing.assert_allclose(tau, T_of(q).T @ (W @ np.array(th0) + e), atol=1e-12)


@pytest.mark.parametrize("h", [1e-6, 1e-4, 1e-3, 0.01, 0.05, 0.5])
def test_filter_coefficients_match_quadrature(h: float) -> None:
    for a in (2.0, 51.0, 500.0):
        np.testing.assert_allclose(foh_coefficients(a, h), _quad_coeffs(a, h), rtol=1e-9,
                                   atol=1e-18)
        phi, c0, zero = zoh_coefficients(a, h)
        assert zero == 0.0 and phi == pytest.approx(math.exp(-a * h))
        ref = quad(lambda s, a=a: math.exp(-a * (h - s)), 0, h)[0]
        assert c0 == pytest.approx(ref, rel=1e-12)


def test_foh_filter_is_exact_for_a_ramp_error_and_uses_the_stamps() -> None:
    """Hold q_d, measurement moving linearly → e linear in time: the FOH p equals the
    continuous solution of ṗ = −(k+1)p + (k²+1)e whatever the (variable) intervals."""
    k = 50.0
    hold = HoldTrajectory((0.1, 0.2, 0.3)).sample(0.0)
    rate = np.array([0.02, -0.01, 0.03])

    def q_at(t: float) -> np.ndarray:
        return np.array([0.05, 0.0, -0.05]) + rate * t

    stamps = np.cumsum([0, 7, 13, 2, 40, 5, 21, 100, 3]) * MS
    ctrl = paper_controller()
    for s in stamps:
        _, tel = ctrl.step(int(s), q_at(s * 1e-9), hold)
    e0 = hold.q_d - q_at(0.0)
    sol = solve_ivp(
        lambda t, p: -(k + 1) * p + (k * k + 1) * (hold.q_d - q_at(t)),
        (0.0, stamps[-1] * 1e-9), k * e0, method="DOP853", rtol=1e-12, atol=1e-14,
    )
    np.testing.assert_allclose(tel.p, sol.y[:, -1], rtol=1e-9, atol=1e-12)
    # ZOH is not exact for a ramp (the measured reason it is not used)
    zoh = paper_controller(ControllerParams(discretization="zoh"))
    for s in stamps:
        _, tz = zoh.step(int(s), q_at(s * 1e-9), hold)
    assert np.abs(tz.p - sol.y[:, -1]).max() > 1e-4


def _run(ctrl: HostedController, n0: int, n1: int, t_off_ns: int = 0) -> list[np.ndarray]:
    out = []
    for n in range(n0, n1):
        t_ns = t_off_ns + n * 10 * MS
        tau, _ = ctrl.step(t_ns, _meas(n), _ref_at(t_ns * 1e-9))
        out.append(tau)
    return out


def test_reset_mid_run_really_clears_state() -> None:
    fresh = _run(paper_controller(), 0, 30)
    ctrl = paper_controller()
    _run(ctrl, 0, 50)
    assert ctrl.started and ctrl.n_steps == 50
    assert np.abs(ctrl.theta_hat).max() > 1e-3 and np.abs(ctrl.p).max() > 1e-3
    ctrl.step(0, np.array([np.nan, 0, 0]), _ref_at(0.0))  # a rejection counter too
    ctrl.reset()
    assert not ctrl.started and ctrl.n_steps == 0 and ctrl.n_rejected_measurement == 0
    np.testing.assert_array_equal(ctrl.theta_hat, np.zeros(6))
    # after reset, stamps restart from 0 (an earlier stamp is accepted) and the outputs are
    # exactly those of a fresh controller, although θ̂, p and the integrals had moved
    again = _run(ctrl, 0, 30)
    np.testing.assert_array_equal(np.array(again), np.array(fresh))


BAD_KINDS = ("nan_meas", "inf_meas", "nan_ref", "inf_ref_dddot", "same_stamp", "older_stamp",
             "huge_meas", "stale_source")
MAX_NORM = 3.0  # max_attitude_norm of the controllers in the rejection test [-]


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 15), st.sampled_from(BAD_KINDS), st.integers(0, 2))
def test_rejected_input_leaves_every_state_untouched(at: int, kind: str, comp: int) -> None:
    ctrl = paper_controller(ControllerParams(max_attitude_norm=MAX_NORM))
    clean = paper_controller(ControllerParams(max_attitude_norm=MAX_NORM))
    taus_clean = _run(clean, 0, 25)
    taus = _run(ctrl, 0, at)
    snap = ctrl.state_snapshot()
    counters = ctrl.counters
    t_ns = at * 10 * MS
    q = _meas(at)
    r = _ref_at(t_ns * 1e-9)
    stale = False
    if kind == "huge_meas":  # just above the bound, on one axis
        q = np.zeros(3)
        q[comp] = np.nextafter(MAX_NORM, np.inf)
        status, idx = "rejected_measurement_out_of_range", 0
    elif kind == "stale_source":
        stale = True
        status, idx = "held_stale_source", 3
    elif kind.endswith("meas"):
        q = q.copy()
        q[comp] = np.nan if kind == "nan_meas" else -np.inf
        status, idx = "rejected_nonfinite_measurement", 0
    elif kind.endswith("ref") or kind == "inf_ref_dddot":
        bad = r.q_d_dddot.copy() if kind == "inf_ref_dddot" else r.q_d.copy()
        bad[comp] = np.inf if kind == "inf_ref_dddot" else np.nan
        r = (ReferenceSample(r.q_d, r.q_d_dot, r.q_d_ddot, bad) if kind == "inf_ref_dddot"
             else ReferenceSample(bad, r.q_d_dot, r.q_d_ddot, r.q_d_dddot))
        status, idx = "rejected_nonfinite_reference", 1
    else:
        if at == 0:  # nothing accepted yet: any stamp is new
            return
        t_ns = (at - 1) * 10 * MS - (0 if kind == "same_stamp" else comp * MS + MS)
        status, idx = "rejected_stale_stamp", 2
    tau, tel = ctrl.step(t_ns, q, r, stale)
    assert not tel.accepted and tel.status == status
    assert status in STATUS_VALUES
    assert ctrl.state_snapshot() == snap
    want_counters = list(counters)
    want_counters[idx] += 1
    assert list(ctrl.counters) == want_counters
    assert [tel.n_rejected_measurement, tel.n_rejected_reference, tel.n_rejected_stamp,
            tel.n_stale, tel.n_steps] == want_counters
    # screen() (the node's check before a reference is at hand) refuses a measurement the
    # same way and counts it once more; it passes a bad reference (it never sees one)
    refused = ctrl.screen(t_ns, q, stale)
    if idx == 1:
        assert refused is None and list(ctrl.counters) == want_counters
    else:
        assert refused is not None and refused.status == status and not refused.accepted
        want_counters[idx] += 1
        assert list(ctrl.counters) == want_counters
    assert ctrl.state_snapshot() == snap
    # the last good torque (zero before any) is returned
    np.testing.assert_array_equal(tau, taus[-1] if taus else np.zeros(3))
    # and the run continues exactly as if the bad sample had never arrived
    rest = _run(ctrl, at, 25)
    np.testing.assert_array_equal(np.array(taus + rest), np.array(taus_clean))


def test_check_order_decides_the_counter_and_inputs_refused_before_the_core_count() -> None:
    """A doubly bad sample lands in the first check's counter (non-finite, |q| bound, stamp,
    source-stale): the order ControllerState's counters have always had on the wire."""
    ctrl = paper_controller(ControllerParams(max_attitude_norm=1.5))
    _run(ctrl, 0, 5)
    old = 2 * 10 * MS  # before the last accepted stamp
    assert ctrl.screen(old, np.array([np.nan, 0.0, 0.0]), True).status == \
        "rejected_nonfinite_measurement"
    assert ctrl.screen(old, np.array([0.0, 2.0, 0.0]), True).status == \
        "rejected_measurement_out_of_range"
    assert ctrl.screen(old, np.array([0.0, 1.5, 0.0]), True).status == "rejected_stale_stamp"
    assert ctrl.screen(10**12, np.array([0.0, 1.5, 0.0]), True).status == "held_stale_source"
    assert ctrl.screen(10**12, np.array([0.0, 1.5, 0.0])) is None
    ctrl.note_rejected_input("reference")
    ctrl.note_rejected_input("measurement")
    ctrl.note_rejected_input("stale")  # dropped as too old on arrival
    assert ctrl.counters == (3, 1, 1, 2, 5)
    with pytest.raises(ValueError, match="kind"):
        ctrl.note_rejected_input("torque")
    # unbounded by default: the core alone accepts any finite |q| (the node sets the bound)
    assert paper_controller().screen(0, np.array([1e150, 0.0, 0.0])) is None


def test_nonfinite_output_is_rejected() -> None:
    ctrl = paper_controller()
    _run(ctrl, 0, 3)
    snap = ctrl.state_snapshot()
    _, tel = ctrl.step(30 * MS, np.array([1e160, 1e160, 1e160]), _ref_at(0.03))
    assert tel.status == "rejected_nonfinite_output" and not tel.accepted
    assert tel.n_rejected_output == 1
    assert ctrl.state_snapshot() == snap


def test_saturation_clips_the_output_only() -> None:
    lim = 0.05
    sat = paper_controller(ControllerParams(torque_limit_N_m=lim))
    free = paper_controller()
    any_sat = False
    for n in range(40):
        t_ns = n * 10 * MS
        a, ta = sat.step(t_ns, _meas(n), _ref_at(t_ns * 1e-9))
        b, tb = free.step(t_ns, _meas(n), _ref_at(t_ns * 1e-9))
        np.testing.assert_array_equal(a, np.clip(b, -lim, lim))
        assert ta.saturated == bool(np.any(np.abs(b) > lim))
        any_sat |= ta.saturated
        np.testing.assert_array_equal(ta.theta_hat, tb.theta_hat)
    assert any_sat


def test_gap_longer_than_max_step_restarts_the_filter_and_keeps_theta() -> None:
    ctrl = paper_controller(ControllerParams(max_step_s=0.1))
    _run(ctrl, 0, 20)
    th = ctrl.theta_hat
    t_ns = 19 * 10 * MS + 150 * MS
    q = _meas(40)
    r = _ref_at(t_ns * 1e-9)
    _, tel = ctrl.step(t_ns, q, r)
    assert tel.accepted and tel.status == "restarted_after_gap" and tel.n_restarts == 1
    # a restart re-chooses the MRP set like a first sample: nearer q_d (here the shadow of
    # this |q| = 1.44 sample; the last accepted q would have kept it as given)
    q_used, shadowed = nearer_mrp_set(q, r.q_d)
    assert shadowed and tel.shadowed
    np.testing.assert_allclose(tel.p, 50.0 * (r.q_d - q_used), atol=1e-14)
    np.testing.assert_allclose(tel.theta_hat, th, atol=1e-9)
    _, tel = ctrl.step(t_ns + 10 * MS, _meas(41), _ref_at(t_ns * 1e-9 + 0.01))
    assert tel.status == "ok" and tel.n_restarts == 1
    # exactly max_step_s is still a normal step
    c2 = paper_controller(ControllerParams(max_step_s=0.1))
    c2.step(0, _meas(0), _ref_at(0.0))
    assert c2.step(100 * MS, _meas(1), _ref_at(0.1))[1].status == "ok"


def test_integration_and_discretization_options_differ() -> None:
    outs = {}
    for disc in ("foh", "zoh"):
        for integ in ("trapezoid", "rectangular"):
            c = paper_controller(ControllerParams(discretization=disc, integration=integ))
            outs[disc, integ] = np.array(_run(c, 0, 20))
    keys = list(outs)
    for i in range(len(keys)):
        for j in range(i + 1, len(keys)):
            assert np.abs(outs[keys[i]] - outs[keys[j]]).max() > 1e-9, (keys[i], keys[j])


def test_programming_errors_raise() -> None:
    ctrl = paper_controller()
    with pytest.raises(TypeError, match="stamp_ns"):
        ctrl.step(0.01, np.zeros(3), _ref_at(0.0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="3 components"):
        ctrl.step(0, np.zeros(4), _ref_at(0.0))
    with pytest.raises(ValueError, match="sigma_BN"):
        ctrl.step(0, np.zeros((3, 1)), _ref_at(0.0))
    r = _ref_at(0.0)
    with pytest.raises(ValueError, match=r"ref\.q_d_ddot"):
        ctrl.step(0, np.zeros(3), ReferenceSample(r.q_d, r.q_d_dot, np.zeros(2), r.q_d_dddot))
    assert not ctrl.started
    ctrl.step(np.int64(5), np.zeros(3), _ref_at(0.0))  # numpy integers are fine
    assert ctrl.last_stamp_ns == 5
    # plain sequences are accepted and give the same result as arrays
    a, _ = paper_controller().step(0, [0.1, 0.2, 0.3], _ref_at(0.0))
    b, _ = paper_controller().step(0, np.array([0.1, 0.2, 0.3]), _ref_at(0.0))
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"k_s": 0.0}, "k_s"),
        ({"k_s": -1.0}, "k_s"),
        ({"k_s": math.nan}, "k_s"),
        ({"gamma": (1, 1, 1, 1, 1, 0)}, "gamma"),
        ({"gamma": (1, 1, 1, 1, 1, -2)}, "gamma"),
        ({"gamma": (1, 1, 1, 1, 1)}, "gamma"),
        ({"gamma": (1, 1, 1, 1, 1, math.nan)}, "gamma"),
        ({"theta_hat0": (0, 0, 0)}, "theta_hat0"),
        ({"theta_hat0": (0, 0, 0, 0, 0, math.inf)}, "theta_hat0"),
        ({"torque_limit_N_m": 0.0}, "torque_limit_N_m"),
        ({"torque_limit_N_m": math.nan}, "torque_limit_N_m"),
        ({"discretization": "tustin"}, "discretization"),
        ({"integration": "simpson"}, "integration"),
        ({"max_step_s": 0.0}, "max_step_s"),
        ({"max_attitude_norm": 0.0}, "max_attitude_norm"),
        ({"max_attitude_norm": math.nan}, "max_attitude_norm"),
    ],
)
def test_controller_parameter_validation(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        ControllerParams(**kwargs)


def test_k_is_one_plus_k_s() -> None:
    assert ControllerParams().k == 50.0
    assert ControllerParams.from_k(50.0) == ControllerParams()
    for bad in (1.0, 0.5, math.nan):
        with pytest.raises(ValueError, match="k: must be"):
            ControllerParams.from_k(bad)


# -- input stage: either MRP set ---------------------------------------------------------
def _axis_angle_mrp(axis: np.ndarray, phi: float) -> np.ndarray:
    """The continuous MRP branch of a rotation φ [rad] about ``axis``: â tan(φ/4)."""
    return axis / np.linalg.norm(axis) * math.tan(phi / 4.0)


def _path(a0: list[float], a1: list[float], phi0: float, phi1: float, n: int) -> np.ndarray:
    """n samples of a continuous MRP path: angle φ0 → φ1 about an axis turning a0 → a1."""
    out = []
    for i in range(n):
        s = i / (n - 1)
        axis = (1.0 - s) * np.array(a0) + s * np.array(a1)
        out.append(_axis_angle_mrp(axis, phi0 + (phi1 - phi0) * s))
    return np.array(out)


axis_st = st.tuples(st.floats(0.0, math.pi), st.floats(0.0, 2.0 * math.pi)).map(
    lambda a: [math.sin(a[0]) * math.cos(a[1]), math.sin(a[0]) * math.sin(a[1]), math.cos(a[0])]
)  # unit axes, by polar and azimuth angle


@settings(max_examples=40, deadline=None)
@given(
    axis_st,
    st.lists(st.floats(-0.4, 0.4), min_size=3, max_size=3),
    st.floats(-1.6 * math.pi, 1.6 * math.pi),
    st.floats(-1.6 * math.pi, 1.6 * math.pi),
    st.lists(st.booleans(), min_size=80, max_size=80),
    st.sampled_from(["mask", "short", "long"]),
)
def test_input_stage_recovers_the_continuous_branch_whatever_set_is_given(
    a0: list[float], da: list[float], phi0: float, phi1: float, mask: list[bool], kind: str
) -> None:
    """A continuous MRP path (|σ| up to 3.1, crossing |σ| = 1 on most draws) given to the
    controller as a random mix of the two sets, as the short set (a sensor) or as the long
    set, gives the same outputs as the continuous path itself, and the set the input stage
    chose (q = q_d − e) is a continuous branch: the path, or its shadow throughout when the
    first sample's shadow is nearer q_d."""
    path = _path(a0, list(np.array(a0) + np.array(da)), phi0, phi1, 80)
    q_d0 = _ref_at(0.0).q_d
    start_shadowed = nearer_mrp_set(path[0], q_d0)[1]
    norms = np.linalg.norm(path, axis=1)
    if start_shadowed:
        assume(norms.min() > 1e-3)  # the shadow branch passes 360° otherwise
    branch = np.array([shadow_set(q) for q in path]) if start_shadowed else path
    steps = np.linalg.norm(np.diff(branch, axis=0), axis=1)
    assume(steps.max() < 0.9)  # the rule's condition: |Δq| < 1 per sample on the branch
    if kind == "short":
        flip = norms > 1.0
    elif kind == "long":
        flip = norms < 1.0
    else:
        flip = np.array(mask)
    flip &= norms > 1e-3  # a shadow of 1e3 at most
    given_q = np.array([shadow_set(q) if f else q for q, f in zip(path, flip, strict=True)])
    cont = paper_controller()
    mixed = paper_controller()
    chosen = []
    for n in range(80):
        t_ns = n * 10 * MS
        r = _ref_at(t_ns * 1e-9)
        _, tc = cont.step(t_ns, path[n], r)
        _, tm = mixed.step(t_ns, given_q[n], r)
        for key in ("e", "p", "e_f", "theta_hat", "tau_B"):
            want = getattr(tc, key)
            scale = max(1.0, float(np.abs(want).max()))
            np.testing.assert_allclose(getattr(tm, key), want, rtol=0, atol=1e-12 * scale,
                                       err_msg=key)
        chosen.append(r.q_d - tm.e)
    chosen_arr = np.array(chosen)
    np.testing.assert_allclose(chosen_arr, branch, rtol=1e-12, atol=1e-14)
    # counters: samples on which the given set was replaced, and changes of that choice
    used = [bool(f) != bool(start_shadowed) for f in flip]
    assert tm.n_shadowed == sum(used)
    assert tm.n_input_switches == sum(a != b for a, b in itertools.pairwise(used))


def test_input_stage_is_the_identity_on_a_continuous_input() -> None:
    """Continuous input nearer q_d than its shadow at the start: never replaced, so the
    arithmetic is that of a controller without the input stage (bit-identical)."""
    path = _path([0.1, 0.3, 1.0], [0.5, -0.2, 1.0], 0.2, 1.5 * math.pi, 200)  # |σ| to 2.4
    ctrl = paper_controller()
    for n, q in enumerate(path):
        t_ns = n * 10 * MS
        _, tel = ctrl.step(t_ns, q, _ref_at(t_ns * 1e-9))
        assert not tel.shadowed
        np.testing.assert_array_equal(tel.e, _ref_at(t_ns * 1e-9).q_d - q)
    assert tel.n_shadowed == 0 and tel.n_input_switches == 0


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-4.0, 4.0), min_size=3, max_size=3),
    st.lists(st.floats(-4.0, 4.0), min_size=3, max_size=3),
)
def test_first_sample_takes_the_set_nearer_q_d_as_the_plain_rule(
    sigma: list[float], q_d: list[float]
) -> None:
    """The step's closed form (shadow nearer r iff 2σ·r < |σ|² − 1) against the plain
    distances of mrp.nearer_mrp_set, with r = q_d on the first sample."""
    q = np.array(sigma)
    r = np.array(q_d)
    s = float(q @ q)
    # away from ties (|Δd²| below rounding, e.g. |σ| = 1 with r = 0) either choice is right
    assume(s == 0.0 or abs(2.0 * float(q @ r) - (s - 1.0)) > 1e-9 * (1.0 + s + abs(float(q @ r))))
    want, want_sh = nearer_mrp_set(q, r)
    _, tel = paper_controller().step(0, q, HoldTrajectory(tuple(q_d)).sample(0.0))
    assert tel.shadowed == want_sh and tel.n_shadowed == int(want_sh)
    np.testing.assert_allclose(r - tel.e, want, rtol=1e-14, atol=1e-14)


def test_input_stage_edge_cases() -> None:
    r = _ref_at(0.0)  # |q_d| = 1
    # σ = 0: the shadow is at infinity, σ is kept
    _, tel = paper_controller().step(0, np.zeros(3), r)
    assert not tel.shadowed
    np.testing.assert_array_equal(tel.e, r.q_d)
    # the shadow of q_d itself (|q_d| = 1: −q_d, 180° the other way round) becomes q_d: e = 0
    _, tel = paper_controller().step(0, -r.q_d, r)
    assert tel.shadowed
    np.testing.assert_allclose(tel.e, 0.0, atol=1e-15)
    # |σ|² overflowing has no computable shadow: kept, then rejected as before
    ctrl = paper_controller()
    _run(ctrl, 0, 3)
    _, tel = ctrl.step(30 * MS, np.array([1e160, 1e160, 1e160]), _ref_at(0.03))
    assert tel.status == "rejected_nonfinite_output" and tel.n_shadowed == 0


def test_reset_mid_run_clears_the_input_stage() -> None:
    """After a run that ended on the long branch (memory |q| = 2.4), a reset forgets it:
    the next sample chooses as on a fresh controller (nearer q_d), not nearer the old q."""
    ctrl = paper_controller()
    path = _path([0.0, 0.0, 1.0], [0.0, 0.0, 1.0], 0.0, 1.5 * math.pi, 120)  # σ_z → 2.41
    for n, q in enumerate(path):  # given as the short set
        t_ns = n * 10 * MS
        _, tel = ctrl.step(t_ns, shadow_set(q) if q @ q > 1.0 else q, _ref_at(t_ns * 1e-9))
    assert tel.shadowed and tel.n_shadowed > 10 and tel.n_input_switches == 1
    np.testing.assert_allclose(_ref_at(t_ns * 1e-9).q_d - tel.e, path[-1], rtol=1e-13)
    ctrl.reset()
    fresh = paper_controller()
    assert ctrl.state_snapshot() == fresh.state_snapshot()
    hold = HoldTrajectory((0.0, 0.0, 0.45)).sample(0.0)
    # σ = (0, 0, −0.5): nearer q_d as given (0.95 vs 1.55); its shadow (0, 0, 2) would be
    # the choice nearer the pre-reset memory (0, 0, 2.41)
    for n in range(5):
        q = np.array([0.0, 0.0, -0.5 + 0.01 * n])
        a = ctrl.step(n * 10 * MS, q, hold)
        b = fresh.step(n * 10 * MS, q, hold)
        np.testing.assert_array_equal(a[0], b[0])
        assert not a[1].shadowed and a[1].n_shadowed == 0 and a[1].n_input_switches == 0
        np.testing.assert_array_equal(a[1].e, hold.q_d - q)


def test_telemetry_is_the_dataclass_with_every_field() -> None:
    """The step fills ControllerTelemetry without its __init__ (speed): same fields, still
    frozen, and equal to one built by the dataclass constructor."""
    import dataclasses

    from attitude_ctrl.controller import ControllerTelemetry

    _, tel = paper_controller().step(0, _meas(0), _ref_at(0.0))
    names = [f.name for f in dataclasses.fields(ControllerTelemetry)]
    assert list(vars(tel)) == names
    again = ControllerTelemetry(**vars(tel))
    assert repr(again) == repr(tel)
    with pytest.raises(dataclasses.FrozenInstanceError):
        tel.accepted = False  # type: ignore[misc]
    _, bad = paper_controller().step(0, np.array([np.nan, 0, 0]), _ref_at(0.0))
    assert list(vars(bad)) == names
