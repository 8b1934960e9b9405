"""Reference trajectories: analytic derivatives vs finite differences, profile ends,
the MRP-norm bound (closed form vs dense sampling) and make_trajectory's refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar

from attitude_common.mrp import mrp_to_dcm
from attitude_ctrl.reference import (
    HoldTrajectory,
    PaperTrajectory,
    ReferenceSample,
    SlewTrajectory,
    SpinTrajectory,
    TrajectoryBoundError,
    make_trajectory,
    septic_profile,
)

SETTINGS = settings(max_examples=40, deadline=None)
comp = st.floats(-1.0, 1.0, allow_nan=False)
axis_st = st.tuples(comp, comp, comp).filter(lambda a: sum(x * x for x in a) > 0.01)
sigma_st = st.tuples(comp, comp, comp).map(lambda a: tuple(0.5 * x for x in a))


def _check_derivatives(traj: object, t: float, h: float = 1e-5) -> None:
    """Central differences of q_d, q̇_d, q̈_d against the analytic next derivative."""
    a, b, c = traj.sample(t - h), traj.sample(t + h), traj.sample(t)  # type: ignore[attr-defined]
    pairs = (
        ("q_d", "q_d_dot"),
        ("q_d_dot", "q_d_ddot"),
        ("q_d_ddot", "q_d_dddot"),
    )
    for lo, hi in pairs:
        fd = (getattr(b, lo) - getattr(a, lo)) / (2 * h)
        exact = getattr(c, hi)
        scale = max(1.0, float(np.abs(exact).max()), float(np.abs(getattr(c, lo)).max()))
        np.testing.assert_allclose(exact, fd, atol=1e-6 * scale, err_msg=f"{hi} at t={t}")


def test_paper_trajectory_is_equation_58() -> None:
    tr = PaperTrajectory()
    for t in (0.0, 1.7, 40.0):
        r = tr.sample(t)
        np.testing.assert_allclose(
            r.q_d, 0.5 * np.array([math.cos(0.2 * t), math.sin(0.2 * t), math.sqrt(3.0)]),
            atol=1e-15,
        )
        assert np.linalg.norm(r.q_d) == pytest.approx(1.0, abs=1e-14)
        _check_derivatives(tr, t)


@SETTINGS
@given(axis_st, st.floats(-5.5, 5.5), st.floats(0.0, 3.0), st.floats(0.5, 20.0), sigma_st,
       st.floats(0.001, 0.999))
def test_slew_derivatives_match_finite_differences(
    axis: tuple, angle: float, start: float, dur: float, s0: tuple, frac: float
) -> None:
    tr = SlewTrajectory(axis, angle, start, dur, s0)
    if tr.max_mrp_norm(start + dur) > 20.0:  # too close to the singularity for an FD check
        return  # (a third derivative of 2.8e8 failed it there)
    _check_derivatives(tr, start + frac * dur, h=1e-5 * dur)


@SETTINGS
@given(axis_st, st.floats(-0.5, 0.5), st.floats(-1.0, 1.0), sigma_st, st.floats(0.0, 5.0))
def test_spin_derivatives_match_finite_differences(
    axis: tuple, rate: float, a0: float, s0: tuple, t: float
) -> None:
    tr = SpinTrajectory(axis, rate, a0, s0)
    if tr.max_mrp_norm(t + 0.01) > 20.0:  # too close to the singularity for an FD check
        return
    _check_derivatives(tr, t)


def test_slew_is_rest_to_rest_and_reaches_the_target() -> None:
    axis = np.array([1.0, -2.0, 0.5])
    angle = 2.0
    s0 = (0.1, 0.2, -0.3)
    tr = SlewTrajectory(axis, angle, start_s=5.0, duration_s=30.0, sigma_start=s0)
    for t in (0.0, 4.9, 5.0, 35.0, 100.0):
        r = tr.sample(t)
        for d in (r.q_d_dot, r.q_d_ddot, r.q_d_dddot):
            np.testing.assert_allclose(d, 0.0, atol=1e-14)
    np.testing.assert_allclose(tr.sample(0.0).q_d, s0, atol=1e-15)
    # continuity of the derivatives at both ends (they tend to zero)
    for t in (5.0 + 1e-4, 35.0 - 1e-4):
        r = tr.sample(t)
        assert np.abs(r.q_d_dot).max() < 1e-9 and np.abs(r.q_d_dddot).max() < 1e-3
    # the relative rotation [D D0] = [DN][D0N]ᵀ is by `angle` about `axis`
    R = mrp_to_dcm(tr.sample(40.0).q_d) @ mrp_to_dcm(np.array(s0)).T
    assert math.acos((np.trace(R) - 1.0) / 2.0) == pytest.approx(angle, abs=1e-12)
    np.testing.assert_allclose(R @ axis, axis, atol=1e-12)


def test_septic_profile_properties() -> None:
    taus = np.linspace(0.0, 1.0, 2001)
    vals = np.array([septic_profile(t) for t in taus])
    assert vals[0].tolist() == [0.0, 0.0, 0.0, 0.0]
    assert vals[-1].tolist() == [1.0, 0.0, 0.0, 0.0]
    assert np.all(np.diff(vals[:, 0]) >= 0.0)
    for i in range(1, 4):  # each derivative is the FD of the previous one
        fd = np.gradient(vals[:, i - 1], taus)
        np.testing.assert_allclose(vals[1:-1, i], fd[1:-1], atol=2e-3 * max(1, i * 10))
    for tau in (1e-3, 1 - 1e-3):  # third derivative small near the ends: C³ continuity
        assert abs(septic_profile(tau)[3]) < 1.0


def test_hold() -> None:
    r = HoldTrajectory((0.1, 0.2, 0.3)).sample(12.0)
    np.testing.assert_allclose(r.q_d, [0.1, 0.2, 0.3])
    assert not np.any(r.q_d_dot) and not np.any(r.q_d_dddot)
    with pytest.raises(ValueError, match="sigma_hold"):
        HoldTrajectory((0.0, math.nan, 0.0))


def _dense_max_norm(traj: object, duration: float) -> float:
    """max |q_d| on a grid, refined around the best grid point with a bounded 1-D search."""

    def norm(t: float) -> float:
        with np.errstate(all="ignore"):  # a point may sit on the 360° singularity
            n = float(np.linalg.norm(traj.sample(t).q_d))  # type: ignore[attr-defined]
        return n if math.isfinite(n) else math.inf

    ts = np.linspace(0.0, duration, 801)
    norms = [norm(t) for t in ts]
    i = int(np.argmax(norms))
    if not math.isfinite(norms[i]):
        return math.inf
    lo, hi = ts[max(i - 1, 0)], ts[min(i + 1, len(ts) - 1)]
    res = minimize_scalar(
        lambda t: -min(norm(t), 1e300),
        bounds=(lo, hi),
        method="bounded",
        options={"xatol": 1e-10 * max(1.0, duration)},
    )
    return max(norms[i], -float(res.fun))


BOUND_SETTINGS = settings(max_examples=25, deadline=None)


@BOUND_SETTINGS
@given(axis_st, st.floats(-0.3, 0.3).filter(lambda r: abs(r) > 1e-3), st.floats(-3.0, 3.0),
       sigma_st, st.floats(1.0, 40.0))
def test_spin_norm_bound_is_exact(
    axis: tuple, rate: float, a0: float, s0: tuple, duration: float
) -> None:
    """The closed-form max |q_d| over [0, T] agrees with (and bounds) dense sampling."""
    tr = SpinTrajectory(axis, rate, a0, s0)
    bound = tr.max_mrp_norm(duration)
    dense = _dense_max_norm(tr, duration)
    if not math.isfinite(bound) or bound > 1e3:
        assert dense > 10.0
        return
    assert dense <= bound * (1 + 1e-9) + 1e-12
    assert dense >= bound * (1 - 1e-6) - 1e-12


@BOUND_SETTINGS
@given(axis_st, st.floats(-6.0, 6.0), sigma_st)
def test_slew_norm_bound_is_exact(axis: tuple, angle: float, s0: tuple) -> None:
    tr = SlewTrajectory(axis, angle, 2.0, 10.0, s0)
    bound = tr.max_mrp_norm(20.0)
    dense = _dense_max_norm(tr, 20.0)
    if bound > 1e3:
        assert dense > 10.0
        return
    assert dense <= bound * (1 + 1e-9) + 1e-12
    assert dense >= bound * (1 - 1e-6) - 1e-12


def test_make_trajectory_names_params_and_bounds() -> None:
    assert isinstance(make_trajectory("paper", {}), PaperTrajectory)
    assert isinstance(make_trajectory("hold", {"sigma_hold": [0, 0, 0.2]}), HoldTrajectory)
    slew = make_trajectory("slew", {"axis": [0, 0, 1], "angle_rad": 1.0, "duration_s": 20.0})
    assert isinstance(slew, SlewTrajectory)
    with pytest.raises(ValueError, match="trajectory: unknown name 'wobble'"):
        make_trajectory("wobble", {})
    with pytest.raises(ValueError, match=r"slew\.speed: unknown parameter"):
        make_trajectory("slew", {"speed": 2.0})
    with pytest.raises(ValueError, match="duration_s"):
        make_trajectory("slew", {"duration_s": -1.0})
    with pytest.raises(ValueError, match="axis"):
        make_trajectory("spin", {"axis": [0, 0, 0]})
    # a spin at 0.1 rad/s passes 360° after 62.8 s: refused for an hour, fine for 50 s
    with pytest.raises(TrajectoryBoundError, match="max_mrp_norm"):
        make_trajectory("spin", {"rate_rad_s": 0.1}, duration_s=3600.0)
    ok = make_trajectory("spin", {"rate_rad_s": 0.1}, duration_s=50.0)
    assert ok.max_mrp_norm(50.0) == pytest.approx(math.tan(5.0 / 4.0))
    # the default bound 10 ↔ eigenangle 4·atan(10): just inside and just outside
    limit_s = 4.0 * math.atan(10.0) / 0.1
    make_trajectory("spin", {"rate_rad_s": 0.1}, duration_s=limit_s - 0.01)
    with pytest.raises(TrajectoryBoundError):
        make_trajectory("spin", {"rate_rad_s": 0.1}, duration_s=limit_s + 0.01)
    # the paper's |q_d| = tan(φ/4): φ = 5.9 rad gives 12.5 > 10
    with pytest.raises(TrajectoryBoundError):
        make_trajectory("paper", {"eigenangle_rad": 5.9})
    with pytest.raises(TrajectoryBoundError):
        make_trajectory("slew", {"angle_rad": 6.0})
    with pytest.raises(TrajectoryBoundError):
        make_trajectory("hold", {"sigma_hold": [0, 0, 11.0]})


def test_reference_sample_is_finite() -> None:
    z = np.zeros(3)
    assert ReferenceSample(z, z, z, z).is_finite()
    assert not ReferenceSample(z, z, np.array([0, math.inf, 0]), z).is_finite()
