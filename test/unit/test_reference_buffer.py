"""Pairing samples with references: exact stamps (lockstep) and extrapolation (realtime)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from attitude_ctrl.reference import PaperTrajectory, ReferenceSample
from attitude_ctrl.reference_buffer import ReferenceBuffer, ReferenceBufferError, extrapolate

TRAJ = PaperTrajectory()


@settings(max_examples=50, deadline=None)
@given(t=st.floats(0.0, 100.0), dt=st.floats(-0.05, 0.05))
def test_extrapolation_error_is_fourth_order(t: float, dt: float) -> None:
    got = extrapolate(TRAJ.sample(t), dt)
    want = TRAJ.sample(t + dt)
    # |q_d''''| of the paper trajectory is well below 1: error <= dt^4/24 (+ rounding)
    assert np.max(np.abs(got.q_d - want.q_d)) <= abs(dt) ** 4 / 24 + 1e-14
    assert np.max(np.abs(got.q_d_dot - want.q_d_dot)) <= abs(dt) ** 3 / 6 + 1e-14


def test_exact_policy_pairs_by_stamp_only() -> None:
    buf = ReferenceBuffer("exact")
    assert buf.lookup(10) is None
    buf.add(20, TRAJ.sample(0.2))
    buf.add(10, TRAJ.sample(0.1))  # arrival order does not matter
    np.testing.assert_array_equal(buf.lookup(10).q_d, TRAJ.sample(0.1).q_d)
    assert buf.lookup(15) is None
    buf.discard_before(20)
    assert buf.lookup(10) is None and buf.lookup(20) is not None


def test_extrapolate_policy_bounds_age_and_capacity() -> None:
    buf = ReferenceBuffer("extrapolate", capacity=2, max_age_s=0.1)
    buf.add(0, TRAJ.sample(0.0))
    assert buf.lookup(int(0.05e9)) is not None
    assert buf.lookup(int(0.2e9)) is None  # too old to bridge
    for k in range(1, 5):
        buf.add(k, TRAJ.sample(k * 1e-9))
    assert len(buf) == 2


def test_non_finite_reference_is_not_stored() -> None:
    buf = ReferenceBuffer("exact")
    bad = ReferenceSample(np.array([np.nan, 0, 0]), np.zeros(3), np.zeros(3), np.zeros(3))
    assert buf.add(5, bad) is False and buf.lookup(5) is None and len(buf) == 0


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"policy": "nearest"}, "policy"), ({"capacity": 0}, "capacity"),
    ({"max_age_s": float("nan")}, "max_age_s"), ({"max_age_s": 0.0}, "max_age_s")])
def test_bad_configuration_named(kwargs: dict, name: str) -> None:
    with pytest.raises(ReferenceBufferError, match=name):
        ReferenceBuffer(**kwargs)
