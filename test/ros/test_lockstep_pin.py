"""The lockstep numbers a refactor must not change: what the shipped scenarios record.

Each shipped scenario (paper, slew, spin) runs 20 s of sim time at 100 Hz in lockstep, every
node its own process; the attitudes, torques, e, e_f and θ̂ it records must equal those in
``test/data/lockstep_pin_<scenario>.npz`` to 1e-12 (lockstep is deterministic: they are in
fact equal). The files were written from runs of 7111bb2, the code before the
loop-executive/codec redesign. Rewrite them only for an intended, explained change of the
numbers: ``ATTITUDE_UPDATE_PINS=1 make test PYTEST_ARGS="-k pinned"``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from stack_util import messages, run_stack, vec

from attitude_common import interfaces as itf

pytestmark = [pytest.mark.ros]

PIN_DIR = Path(__file__).resolve().parents[1] / "data"
DURATION_S = 20.0
UPDATE = os.environ.get("ATTITUDE_UPDATE_PINS") == "1"


def recorded_numbers(bag: Path) -> dict[str, np.ndarray]:
    """Per sample: stamps and q of /attitude; stamps, e, e_f, torque and θ̂ of
    /controller/state; torque of /torque_cmd (float64, stamps int64 [ns])."""
    att = messages(bag, itf.ATTITUDE.name)
    states = messages(bag, itf.CONTROLLER_STATE.name)
    torques = messages(bag, itf.TORQUE.name)

    def ns(h: object) -> int:
        return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec  # type: ignore[attr-defined]

    return {
        "attitude_stamp_ns": np.array([ns(m.header) for m in att], dtype=np.int64),
        "attitude_q": np.array([vec(m.q) for m in att]),
        "state_stamp_ns": np.array([ns(m.header) for m in states], dtype=np.int64),
        "e": np.array([vec(m.e) for m in states]),
        "e_f": np.array([vec(m.e_f) for m in states]),
        "theta_hat": np.array([list(m.theta_hat) for m in states]),
        "state_torque": np.array([vec(m.torque) for m in states]),
        "torque": np.array([vec(m.torque) for m in torques]),
    }


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["paper", "slew", "spin"])
def test_lockstep_numbers_are_pinned(scenario: str, ros_env: dict[str, str],
                                     tmp_path: Path) -> None:
    out = tmp_path / scenario
    run_stack(ros_env, out, scenario, "--mode", "lockstep", "--duration-s", str(DURATION_S),
              "--no-report")
    got = recorded_numbers(out / "bag")
    n = round(DURATION_S * 100) + 1
    assert len(got["attitude_q"]) == n and len(got["e"]) >= n - 1
    pin_file = PIN_DIR / f"lockstep_pin_{scenario}.npz"
    if UPDATE:
        PIN_DIR.mkdir(exist_ok=True)
        np.savez_compressed(pin_file, **got)
    pins = np.load(pin_file)
    assert sorted(pins.files) == sorted(got)
    for key, value in got.items():
        pinned = pins[key]
        assert value.shape == pinned.shape, (key, value.shape, pinned.shape)
        if value.dtype.kind == "i":
            np.testing.assert_array_equal(value, pinned, err_msg=key)
        else:
            np.testing.assert_allclose(value, pinned, rtol=0, atol=1e-12, err_msg=key)
