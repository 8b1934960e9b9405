"""Numbers YAML 1.1 leaves as strings (``1e-4``) are numbers in scenario files.

``attitude_common.numeric.number_from_text`` on its own (its rules, and that it imports
without rclpy), then real scenario files written to tmp_path and loaded by
``scenario.load``: float keys, a vector key, run-level keys, trajectory and HIL emulator
settings take the numbers; an integer key takes only an integer literal; non-numeric and
non-finite values are refused with the key named.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from attitude_common.numeric import integral_hint, number_from_text
from launch_scripts import scenario
from launch_scripts.scenario import ScenarioError


@pytest.mark.parametrize(("text", "number"), [
    ("1e-4", 1e-4), ("-2E3", -2000.0), ("+1.5e+2", 150.0), ("1E0", 1.0), (".5", 0.5),
    ("3.", 3.0), ("42", 42.0), ("-0.25e-2", -0.0025), ("1e308", 1e308)])
def test_decimal_strings_become_floats(text: str, number: float) -> None:
    got = number_from_text(text)
    assert type(got) is float and got == number
    assert yaml.safe_load(f"v: {text}")["v"] in (text, number, int(number))  # what YAML gave


@pytest.mark.parametrize("text", ["abc", "nan", "NaN", "inf", "-inf", ".inf", "1e400", "",
                                  " 1e-4", "1e-4 ", "0x10", "1_000", "1e", "e3", "1e-4.0",
                                  "--1", "1,5", "½"])
def test_other_strings_stay_strings(text: str) -> None:
    assert number_from_text(text) == text
    assert number_from_text(text, integer=True) == text


def test_integer_keys_take_integer_literals_only() -> None:
    assert number_from_text("42", integer=True) == 42
    assert number_from_text("-7", integer=True) == -7
    assert type(number_from_text("+3", integer=True)) is int
    for text in ("1e3", "1.0", "2.5", "1E3"):
        assert number_from_text(text, integer=True) == text
    assert integral_hint("1e3") == " (write 1000)"
    assert integral_hint(1000.0) == " (write 1000)"
    assert integral_hint("2.5") == "" and integral_hint("abc") == "" and integral_hint(3) == ""


def test_non_strings_are_left_alone() -> None:
    for value in (True, None, 3, 2.5, [1, "2"], {"a": 1}, math.inf):
        assert number_from_text(value) is value


def test_imports_without_rclpy() -> None:
    """The campaign-file loader will import it where rclpy is not wanted."""
    code = ("import sys, attitude_common.numeric as n; "
            "assert n.number_from_text('1e-4') == 1e-4; "
            "assert 'rclpy' not in sys.modules, 'rclpy imported'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=False, cwd=Path(__file__).parents[2])
    assert proc.returncode == 0, proc.stderr


def test_every_shipped_scenario_loads_without_rclpy() -> None:
    """The parameter specs (``attitude_common.params``, the ``node_params`` modules) are
    rclpy-free, so a campaign worker can check scenarios without ROS. ~1.5 s (a subprocess)."""
    code = ("import sys; from launch_scripts import scenario; "
            "names = sorted(p.stem for p in scenario.SCENARIO_DIR.glob('*.yaml')); "
            "assert len(names) >= 7, names; "
            "[scenario.load(n) for n in names]; "
            "assert 'rclpy' not in sys.modules, 'rclpy imported'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=False, cwd=Path(__file__).parents[2])
    assert proc.returncode == 0, proc.stderr


# --------------------------------------------------------------------------- scenario files


def _load(tmp_path: Path, text: str) -> scenario.Scenario:
    path = tmp_path / "sc.yaml"
    path.write_text(text, encoding="utf-8")
    return scenario.load(path)


def test_exponents_without_a_dot_in_a_scenario(tmp_path: Path) -> None:
    sc = _load(tmp_path, """
duration_s: 1e1
rate_hz: 1E2
plant:
  noise_std: 1e-4
  sigma0: [1e-1, -2E-1, 0]
  noise_seed: 42
controller:
  k_s: 5e1
reference:
  trajectory: slew
  params: {angle_rad: 5e-1, axis: [1e0, 0, 0]}
""")
    plant = sc.nodes["plant"]
    assert plant["noise_std"] == 1e-4 and type(plant["noise_std"]) is float
    assert plant["sigma0"] == [0.1, -0.2, 0.0] and all(type(x) is float
                                                       for x in plant["sigma0"])
    assert plant["noise_seed"] == 42
    assert sc.nodes["controller"]["k_s"] == 50.0
    assert (sc.duration_s, sc.rate_hz) == (10.0, 100.0)
    assert plant["duration_s"] == 10.0 and plant["rate_hz"] == 100.0
    assert sc.nodes["reference"]["slew.angle_rad"] == 0.5
    assert sc.nodes["reference"]["slew.axis"] == [1.0, 0, 0]
    # what config.yaml and the node parameter files get: numbers, not strings
    dumped = yaml.safe_load(yaml.safe_dump(sc.as_dict()))
    assert dumped["plant"]["noise_std"] == 1e-4 and dumped["plant"]["sigma0"][0] == 0.1


def test_same_as_with_a_dot(tmp_path: Path) -> None:
    """``1e-4`` and ``1.0e-4`` (which YAML 1.1 already reads as a float) mean the same."""
    a = _load(tmp_path, "plant: {noise_std: 1e-4, sigma0: [1e-1, 0, 0]}\n")
    b = _load(tmp_path, "plant: {noise_std: 1.0e-4, sigma0: [1.0e-1, 0, 0]}\n")
    assert a.nodes == b.nodes


@pytest.mark.parametrize(("text", "message"), [
    ("plant: {noise_std: abc}", "plant.noise_std: expected a finite number [-], got 'abc'"),
    ("plant: {noise_std: nan}", "plant.noise_std: expected a finite number [-], got 'nan'"),
    ("plant: {noise_std: .nan}", "plant.noise_std: expected a finite number [-], got nan"),
    ("plant: {noise_std: .inf}", "plant.noise_std: expected a finite number [-], got inf"),
    ("plant: {noise_std: 1e400}", "plant.noise_std: expected a finite number [-], got "
                                  "'1e400'"),
    ("plant: {noise_std: -1e-4}", "plant.noise_std: -0.0001 is below 0.0 [-]"),
    ("plant: {sigma0: [1e-1, abc, 0]}", "plant.sigma0: expected a list of finite numbers"),
    ("plant: {sigma0: [1e-1, .nan, 0]}", "plant.sigma0: expected a list of finite numbers"),
    ("plant: {sigma0: [1e-1, 0]}", "plant.sigma0: expected 3 values, got 2"),
    ("plant: {noise_seed: 1e3}", "plant.noise_seed: expected an integer [-], got '1e3' "
                                 "(write 1000)"),
    ("plant: {noise_seed: 2.5}", "plant.noise_seed: expected an integer [-], got 2.5"),
    ("plant: {noise_seed: abc}", "plant.noise_seed: expected an integer [-], got 'abc'"),
    ("duration_s: abc", "duration_s: bad value 'abc'"),
    ("duration_s: .inf", "duration_s: must be finite and > 0, got inf"),
    ("transport_delay_samples: 1e0", "transport_delay_samples: bad value '1e0'"),
])
def test_refused_naming_the_key(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ScenarioError) as exc:
        _load(tmp_path, text + "\n")
    assert str(exc.value).startswith(message), str(exc.value)


def test_hil_emulator_settings(tmp_path: Path) -> None:
    sc = _load(tmp_path, "mode: realtime\nplant_kind: hil\n"
                         "hil: {emulator: {loss: 1e-2, jitter_ms: 5e-1, seed: 7}}\n")
    emu = sc.hil["emulator"]
    assert (emu["loss"], emu["jitter_ms"], emu["seed"]) == (0.01, 0.5, 7)
    with pytest.raises(ScenarioError, match=r"hil.emulator.seed: expected a number"):
        _load(tmp_path, "mode: realtime\nplant_kind: hil\nhil: {emulator: {seed: 1e3}}\n")
    with pytest.raises(ScenarioError, match=r"hil.emulator.loss: expected a number"):
        _load(tmp_path, "mode: realtime\nplant_kind: hil\nhil: {emulator: {loss: nan}}\n")
