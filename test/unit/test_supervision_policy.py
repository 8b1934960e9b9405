"""The supervision policy (launch_scripts.supervision): the scenario section checked key by
key, the defaults, the restart budget's sliding window, and the record's words."""

from __future__ import annotations

import signal

import pytest

from launch_scripts.config import ScenarioError
from launch_scripts.scenario import SCENARIO_DIR, load, resolve
from launch_scripts.supervision import (
    RESTARTABLE,
    Restart,
    RestartBudget,
    RestartPolicy,
    cause_of,
    supervision_section,
)


def test_the_defaults_restart_the_nodes_that_come_back_with_their_state() -> None:
    policy = supervision_section(None)
    assert {n for n, p in policy.items() if p.restart} == set(RESTARTABLE) == \
        {"controller", "plant", "reference"}
    assert policy["controller"] == RestartPolicy(True, 5, 60.0, 0.0, 3.0, standby=True)
    assert not policy["plant"].standby
    assert not policy["recorder"].restart and not policy["hil_bridge"].restart


@pytest.mark.parametrize(("raw", "says"), [
    ([], "supervision: expected a mapping"),
    ({"planet": {}}, "supervision.planet: not a supervised node"),
    ({"controller": 3}, "supervision.controller: expected a mapping"),
    ({"controller": {"retsart": True}}, "supervision.controller.retsart: unknown setting"),
    ({"controller": {"restart": "yes"}}, "supervision.controller.restart: expected true/false"),
    ({"controller": {"max_restarts": -1}}, "supervision.controller.max_restarts: expected an "
                                            "integer"),
    ({"controller": {"max_restarts": 2.5}}, "max_restarts: expected an integer"),
    ({"controller": {"within_s": 0}}, "supervision.controller.within_s: expected a number of "
                                       "seconds in (0"),
    ({"plant": {"delay_s": -1}}, "supervision.plant.delay_s: expected a number of seconds"),
    ({"recorder": {"restart": True}}, "supervision.recorder.restart: the recorder cannot be "
                                       "restarted yet"),
    ({"hil_bridge": {"restart": True}}, "supervision.hil_bridge.restart: the hil_bridge "
                                         "cannot be restarted yet"),
    ({"plant": {"standby": True}}, "supervision.plant.standby: only the controller"),
    ({"controller": {"hang_s": -1}}, "supervision.controller.hang_s: expected a number"),
])
def test_a_bad_policy_is_refused_naming_the_key(raw: object, says: str) -> None:
    with pytest.raises(ScenarioError, match=says.replace("(", r"\(")):
        supervision_section(raw)


def test_a_scenario_carries_its_policy_into_config_yaml() -> None:
    import yaml

    raw = yaml.safe_load((SCENARIO_DIR / "paper.yaml").read_text())
    raw["supervision"] = {"controller": {"max_restarts": 2, "delay_s": 0.5},
                          "plant": {"restart": False}}
    sc = resolve(raw)
    assert sc.supervision["controller"] == RestartPolicy(True, 2, 60.0, 0.5, standby=True)
    assert not sc.supervision["plant"].restart
    assert sc.as_dict()["supervision"]["controller"]["max_restarts"] == 2
    assert load("paper").supervision["controller"].restart


def test_the_budget_is_a_sliding_window() -> None:
    b = RestartBudget(RestartPolicy(True, max_restarts=2, within_s=10.0))
    assert b.allow(0.0) and b.allow(1.0)
    assert not b.allow(5.0)          # a third within 10 s
    assert b.allow(10.5)             # the first left the window
    assert not b.allow(10.9)
    assert not RestartBudget(RestartPolicy(True, max_restarts=0)).allow(0.0)


def test_the_record_says_what_happened() -> None:
    assert cause_of(-signal.SIGKILL) == "killed by SIGKILL"
    assert cause_of(-signal.SIGSEGV) == "killed by SIGSEGV"
    assert cause_of(1) == "exit code 1"
    r = Restart("controller", cause_of(-9), -9, 6.7, 15.0, restored_seq=1502,
                restored_t_s=15.02)
    assert r.line(1, RestartPolicy(True)) == (
        "controller killed by SIGKILL (t 15.000 s, wall 6.7 s); restart (1 of at most 5 "
        "within 60 s); restored from seq 1502 (t = 15.020 s)")
    took = Restart("controller", "exit code 1", 1, 2.0, 1.0, extra={"taken_over_by": "sb_1"})
    assert "; its standby sb_1 took over (2 of at most 5 within 60 s)" in \
        took.line(2, RestartPolicy(True))
    fresh = Restart("plant", "exit code 1", 1, 0.5, None)
    assert fresh.line(2, RestartPolicy(True, 3, 30.0)).endswith(
        "restart (2 of at most 3 within 30 s); no checkpoint yet: from its initial state")
