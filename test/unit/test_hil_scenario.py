"""Scenario checks of the HIL option (plant_kind: hil), before any process starts."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from attitude_hil.protocol import load_key, write_key
from launch_scripts.config import expected_graph
from launch_scripts.processes import emulator_args, write_run_folder
from launch_scripts.scenario import SCENARIO_DIR, ScenarioError, load


def scenario(tmp_path: Path, base: str = "hil_udp", **top: Any) -> Path:
    raw = yaml.safe_load((SCENARIO_DIR / f"{base}.yaml").read_text())
    for k, v in top.items():
        if isinstance(v, dict) and isinstance(raw.get(k), dict):
            raw[k].update(v)
        else:
            raw[k] = v
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_shipped_hil_scenarios_resolve(tmp_path: Path) -> None:
    for name in ("hil_udp", "hil_serial", "hil_faults"):
        sc = load(name)
        assert sc.plant_kind == "hil" and sc.mode == "realtime"
        assert sc.nodes["controller"] == load("paper", {"mode": "realtime"}).nodes["controller"]
    assert load("paper").plant_kind == "sim"
    assert load("hil_faults").hil["emulator"]["loss"] == 0.1


def test_run_folder_of_a_hil_run(tmp_path: Path) -> None:
    sc = load("hil_serial", {"duration_s": 5.0})
    run = write_run_folder(sc, tmp_path / "run")
    b = yaml.safe_load((run / "params" / "hil_bridge.yaml").read_text())["hil_bridge"][
        "ros__parameters"]
    assert b["transport"] == "serial" and b["serial_device"] == str(run / "hil_pty")
    assert b["time_mode"] == "realtime" and b["duration_s"] == 5.0 and b["start_mode"] == "signal"
    assert len(load_key(b["key_file"])) == 32  # fresh per-run key, mode 600
    args = emulator_args(sc, run)
    assert args[args.index("--transport") + 1] == "pty"
    assert args[args.index("--pty-link") + 1] == b["serial_device"]
    g = expected_graph(sc)
    assert g["/attitude"][0] == {"hil_bridge"} and "/plant/truth" not in g
    assert g["/hil/link_health"] == ({"hil_bridge"}, {"recorder"})
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["plant_kind"] == "hil" and cfg["hil"]["bridge"]["key_file"] == b["key_file"]


def test_udp_ports_picked_and_given_key_used(tmp_path: Path) -> None:
    key = tmp_path / "k.key"
    write_key(key)
    sc = load(scenario(tmp_path, hil={"key_file": "k.key", "emulator": {"jitter_ms": 5.0}}))
    run = write_run_folder(sc, tmp_path / "run")
    b = sc.hil["bridge"]
    assert b["key_file"] == str(key.resolve()) and not (run / "hil.key").exists()
    assert 0 < b["udp_bind_port"] != b["device_port"] > 0
    args = emulator_args(sc, run)
    assert args[args.index("--peer") + 1] == f"127.0.0.1:{b['udp_bind_port']}"
    assert args[args.index("--jitter-ms") + 1] == "5.0"


@pytest.mark.parametrize(("top", "key"), [
    ({"transport_delay_samples": 1}, "transport_delay_samples"),
    ({"hil": {"emulator": {"mrp_set": "long"}}}, "hil.emulator.mrp_set"),
    ({"hil": {"emulator": {"resend_s": 0.0}}}, "hil.emulator.resend_s"),
    ({"hil": {"emulator": {"rtt_log": True}}}, "hil.emulator.rtt_log"),
    ({"hil": {"emulator": {"sched_priority": 100}}}, "hil.emulator.sched_priority"),
    ({"plant_kind": "hw"}, "plant_kind"),
    ({"hil": {"transprt": "udp"}}, "hil.transprt"),
    ({"hil": {"transport": "can"}}, "hil.transport"),
    ({"hil": {"emulator": {"loss": 2.0}}}, "hil.emulator.loss"),
    ({"hil": {"emulator": {"drop": 0.1}}}, "hil.emulator.drop"),
    ({"hil": {"start_emulator": False}}, "hil.key_file"),
    ({"hil": {"key_file": "/nonexistent"}}, "key_file"),
    ({"hil": {"udp_bind_port": 70000}}, "hil.udp_bind_port"),
])
def test_bad_hil_settings_name_the_key(tmp_path: Path, top: dict, key: str) -> None:
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        load(scenario(tmp_path, **top))


def test_lockstep_hil_run_folder(tmp_path: Path) -> None:
    """mode lockstep: the bridge owns /clock with the plant's pacing, the emulator steps."""
    sc = load(scenario(tmp_path, mode="lockstep", hil={"emulator": {"mrp_set": "short"}}),
              {"duration_s": 5.0})
    run = write_run_folder(sc, tmp_path / "run")
    b = yaml.safe_load((run / "params" / "hil_bridge.yaml").read_text())["hil_bridge"][
        "ros__parameters"]
    plant = sc.nodes["plant"]
    assert b["time_mode"] == "lockstep" and b["duration_s"] == 5.0
    assert b["clock_period_s"] == plant["clock_period_s"]
    assert b["lockstep_timeout_s"] == plant["lockstep_timeout_s"]
    args = emulator_args(sc, run)
    assert "--lockstep" in args and args[args.index("--mrp-set") + 1] == "short"
    assert args[args.index("--resend-s") + 1] == "0.1" and "--rtt-log" not in args
    logged = load(scenario(tmp_path, hil={"emulator": {"rtt_log": "on"}}))
    largs = emulator_args(logged, write_run_folder(logged, tmp_path / "logged"))
    assert largs[largs.index("--rtt-log") + 1] == str(tmp_path / "logged" /
                                                      "hw_emulator_rtt.json")
    g = expected_graph(sc)
    assert g["/clock"][0] == {"hil_bridge"} and g["/attitude"][0] == {"hil_bridge"}
    ref = yaml.safe_load((run / "params" / "reference.yaml").read_text())["reference"][
        "ros__parameters"]
    assert ref["use_sim_time"] is True
    realtime = emulator_args(load("hil_udp"), write_run_folder(load("hil_udp"),
                                                                tmp_path / "rt"))
    assert "--lockstep" not in realtime
    assert realtime[realtime.index("--mrp-set") + 1] == "continuous"


def test_hil_section_needs_plant_kind_hil(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump({"hil": {"transport": "udp"}}))
    with pytest.raises(ScenarioError, match="plant_kind"):
        load(path)
