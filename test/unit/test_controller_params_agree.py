"""Every controller of the registry gets the same law parameters from the core engine
(``trial.controller_law``) as from the stack engine (``stack_engine.trial_scenario``, read
by the scenario resolver as the controller node reads it): one rule, two places that apply
it. Options given under ``law:`` for a built-in, a renamed paper law and a user's law with
its own parameters included (a review found the two disagreeing on those). <2 s."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from attitude_campaign import stack_engine
from attitude_campaign.campaign import engine_options
from attitude_campaign.trial import controller_law, make_trial, trial_config
from launch_scripts import scenario
from launch_scripts.scenario import resolve_path

LAW_FILE = '''
from attitude_common.params import ParamSpec
from attitude_ctrl.laws import KernelLaw


def init(prm):
    return (0.0,)


def update(st, prm, stamp_ns, q, r0, r1, r2, r3):
    g = prm[0]
    return st, (-g * q[0], -g * q[1], -g * q[2])


class Mine(KernelLaw):
    PARAMS = (ParamSpec("gain", 3.0, "feedback gain", "N*m", low=0.0),)
    init = staticmethod(init)
    update = staticmethod(update)
'''


def _spec() -> Any:
    base = yaml.safe_load(resolve_path("paper").read_text(encoding="utf-8"))
    base["duration_s"] = 1.0
    base["controller"] = {"k_s": 30.0, "gamma": [1e4] * 6}  # not the defaults
    return make_trial(base, [], 0, 0)


CASES = [
    ("paper", {}),
    ("paper", {"law": "paper", "k_s": 10.0}),
    ("known_inertia", {}),
    ("nominal_inertia", {"inertia_B": [19.0, 1.0, 0.5, 1.0, 16.0, 1.0, 0.5, 1.0, 14.0]}),
    ("filtered_pd", {"Kp": 150.0}),
    ("p2", {"law": "paper", "k_s": 5.0}),
]


@pytest.mark.parametrize(("name", "given"), CASES, ids=[f"{n}-{i}" for i, (n, _g) in
                                                       enumerate(CASES)])
def test_core_and_stack_fly_the_same_law_parameters(name: str, given: dict[str, Any]) -> None:
    spec = _spec()
    options = engine_options(name, given)
    if name == "nominal_inertia":
        assert options is not None and "nominal_inertia_B" in options
    law = controller_law(name, trial_config(spec), options)
    raw = stack_engine.trial_scenario(spec, name, options)
    node = scenario.resolve(raw, "trial").params_for("controller")
    assert {k: node[k] for k in law.params} == law.params, (name, given)


def test_a_users_law_gets_its_options_in_both(tmp_path: Path) -> None:
    path = tmp_path / "mine.py"
    path.write_text(LAW_FILE, encoding="utf-8")
    spec = _spec()
    options = engine_options("mine", {"law": f"{path}:Mine", "gain": 7.0})
    law = controller_law("mine", trial_config(spec), options)
    assert law.params == {"gain": 7.0}
    node = scenario.resolve(stack_engine.trial_scenario(spec, "mine", options),
                            "trial").params_for("controller")
    assert node["gain"] == 7.0 and node["law"] == f"{path}:Mine"


def test_mrp_feedback_options_under_law_are_not_overwritten() -> None:
    options = engine_options("mrp_feedback", {"law": "mrp_feedback", "K": 5.0})
    law = controller_law("mrp_feedback", trial_config(_spec()), options)
    assert law.params["K"] == 5.0


def test_a_rate_law_under_law_gets_its_rate_sensor() -> None:
    """mrp_feedback named by ``law:`` (as a user's law that needs a rate is): its gyro options
    go to the rate sensor, its gains to the law."""
    from attitude_campaign.trial import rate_sensor

    options = engine_options("m2", {"law": "mrp_feedback", "K": 4.0,
                                    "gyro_noise_std_rad_s": 2e-4,
                                    "gyro_bias_rad_s": [1e-3, 0.0, 0.0]})
    assert options is not None
    assert options["law_params"] == {"K": 4.0}
    sensor = rate_sensor(options)
    assert sensor.gyro_noise_std_rad_s == 2e-4 and sensor.gyro_bias_rad_s == (1e-3, 0.0, 0.0)
    with pytest.raises(ValueError, match="gyro_noise_std_rad_s"):
        engine_options("m3", {"law": "mrp_feedback", "gyro_noise_std_rad_s": -1.0})
