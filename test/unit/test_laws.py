"""Hosted control laws without ROS: finding them, the host's rules around them, the built-in
filtered_pd against an independent statement of its equations, and every campaign engine
flying the same law to the same numbers."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from attitude_campaign import campaign, trial
from attitude_campaign.batch import compiled_entry, run_batch
from attitude_common.params import NodeConfigError, ParamSpec
from attitude_ctrl.filtered_pd import FilteredPD
from attitude_ctrl.laws import (
    ControlLaw,
    HostedController,
    HostParams,
    KernelLaw,
    LawError,
    load_law,
)
from attitude_ctrl.node_params import controller_specs, make_core
from attitude_ctrl.reference import ReferenceSample, make_trajectory
from launch_scripts import scenario

ADAPTIVE_SOURCE = '''
from attitude_common.params import ParamSpec
from attitude_ctrl.laws import ControlLaw, KernelLaw


def init(prm):
    return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def update(st, prm, stamp_ns, q, r0, r1, r2, r3):
    k, g = prm
    e = (r0[0] - q[0], r0[1] - q[1], r0[2] - q[2])
    th = (st[0] + g * abs(e[0]), st[1] + g * abs(e[1]), st[2] + g * abs(e[2]), st[3], st[4],
          st[5])
    return th, (k * e[0], k * e[1], k * e[2])


def estimate(st):
    return st


class Grows(KernelLaw):
    """Not a real law: a P law whose 'estimate' integrates |e| (exercises estimate)."""
    name = "grows"
    adaptive = True
    PARAMS = (ParamSpec("k", 100.0, "gain", "N*m", low=0.0),
              ParamSpec("g", 0.5, "growth", "kg*m^2", low=0.0))
    init = staticmethod(init)
    update = staticmethod(update)
    estimate = staticmethod(estimate)


class Plain(ControlLaw):
    name = "plain"
    PARAMS = (ParamSpec("k", 100.0, "gain", "N*m", low=0.0),)

    def reset(self):
        self.n = 0

    def step(self, stamp_ns, sigma_BN, ref):
        self.n += 1
        return [self.params["k"] * (float(ref.q_d[i]) - sigma_BN[i]) for i in range(3)]


class Broken(KernelLaw):
    PARAMS = ()
    init = staticmethod(lambda prm: (0.0,))
    update = staticmethod(lambda st, prm, t, q, r0, r1, r2, r3: (st, sorted({1: 2})))


class NotALaw:
    pass
'''


@pytest.fixture(scope="module")
def law_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("laws") / "my_laws.py"
    path.write_text(ADAPTIVE_SOURCE, encoding="utf-8")
    return path


def _ref(q_d: tuple[float, float, float] = (0.1, 0.2, -0.1)) -> ReferenceSample:
    z = np.zeros(3)
    return ReferenceSample(np.array(q_d), z, z, z)


# -- finding a law --------------------------------------------------------------------------


def test_laws_are_found_by_builtin_name_module_and_file(law_file: Path) -> None:
    assert load_law("filtered_pd") is FilteredPD
    assert load_law("attitude_ctrl.filtered_pd:FilteredPD") is FilteredPD
    grows = load_law(f"{law_file}:Grows")
    assert grows.adaptive and grows.label() == "grows"
    assert load_law("my_laws.py:Grows", law_file.parent) is grows  # imported once per file


def test_an_entry_point_names_a_law(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                    law_file: Path) -> None:
    """An installed package's entry point of the group attitude_stack.controllers (a
    dist-info folder on sys.path is what pip installs)."""
    pkg = tmp_path / "site"
    (pkg / "userlaws").mkdir(parents=True)
    (pkg / "userlaws" / "__init__.py").write_text(ADAPTIVE_SOURCE, encoding="utf-8")
    info = pkg / "userlaws-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: userlaws\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(
        "[attitude_stack.controllers]\nuser_grows = userlaws:Grows\n")
    monkeypatch.syspath_prepend(str(pkg))
    cls = load_law("user_grows")
    assert cls.__name__ == "Grows" and cls.__module__ == "userlaws"
    sys.modules.pop("userlaws", None)


@pytest.mark.parametrize(("spec", "says"), [
    ("no_such_law", "neither a known law (paper, mrp_feedback, filtered_pd"),
    ("attitude_ctrl.no_module:X", "cannot import attitude_ctrl.no_module"),
    ("attitude_ctrl.laws:HostParams", "is not a ControlLaw subclass"),
    ("./missing.py:X", "no file"),
])
def test_a_bad_law_name_is_refused_saying_why(spec: str, says: str) -> None:
    with pytest.raises(LawError, match=None) as info:
        load_law(spec)
    assert says in str(info.value) and str(info.value).startswith("law: ")


def test_law_parameters_are_checked_and_named(law_file: Path) -> None:
    with pytest.raises(NodeConfigError, match=r"filtered_pd\.Kp: -1.0 is below 0.0"):
        FilteredPD({"Kp": -1})
    with pytest.raises(NodeConfigError, match=r"filtered_pd\.kp: unknown parameter"):
        FilteredPD({"kp": 1.0})
    assert FilteredPD({"Kp": "1e2"}).params["Kp"] == 100.0  # YAML 1.1's numeric strings
    specs = controller_specs("filtered_pd")
    names = [s.name for s in specs]
    assert names[:4] == ["law", "Kp", "Kd", "cutoff_rad_s"] and "k_s" not in names
    assert "max_attitude_norm" in names and "torque_limit_N_m" in names


def test_a_law_parameter_named_like_a_host_parameter_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "clash.py"
    path.write_text(ADAPTIVE_SOURCE.replace('ParamSpec("g", 0.5', 'ParamSpec("buffer_size", 0.5'),
                    encoding="utf-8")
    with pytest.raises(NodeConfigError, match="'buffer_size' has the name of a controller node"):
        controller_specs(f"{path}:Grows")


def test_a_scenario_names_its_law_relative_to_its_folder(law_file: Path) -> None:
    sc = scenario.resolve({"controller": {"law": "./my_laws.py:Grows", "k": 50}},
                               law_file.parent / "s.yaml")
    ctrl = sc.nodes["controller"]
    assert ctrl["law"] == f"{law_file}:Grows" and ctrl["k"] == 50.0 and "k_s" not in ctrl
    core = make_core(ctrl)
    assert isinstance(core, HostedController) and core.law.params == {"k": 50.0, "g": 0.5}
    with pytest.raises(scenario.ScenarioError, match=r"controller\.gamma: unknown parameter"):
        scenario.resolve({"controller": {"law": "filtered_pd", "gamma": [1.0] * 6}})
    with pytest.raises(scenario.ScenarioError, match=r"^controller\.law: 'nope'"):
        scenario.resolve({"controller": {"law": "nope"}})


# -- the host ------------------------------------------------------------------------------


def test_the_host_refuses_bad_samples_leaving_the_law_untouched() -> None:
    host = HostedController(FilteredPD(), HostParams(max_attitude_norm=2.0))
    tau0, tel = host.step(0, np.array([0.0, 0.1, 0.0]), _ref())
    assert tel.accepted and tel.status == "initialized"
    state = host.law.state  # type: ignore[attr-defined]
    for stamp, q, ref, status in (
            (10, [np.nan, 0.0, 0.0], _ref(), "rejected_nonfinite_measurement"),
            (10, [3.0, 0.0, 0.0], _ref(), "rejected_measurement_out_of_range"),
            (0, [0.0, 0.1, 0.0], _ref(), "rejected_stale_stamp"),
            (10, [0.0, 0.1, 0.0], _ref((np.inf, 0.0, 0.0)), "rejected_nonfinite_reference")):
        tau, tel = host.step(stamp, np.array(q), ref)
        assert not tel.accepted and tel.status == status
        np.testing.assert_array_equal(tau, tau0)
        assert host.law.state == state  # type: ignore[attr-defined]
    assert host.counters == (2, 1, 1, 0, 1) and host.n_rejected == 4


def test_the_host_hands_the_law_the_continuous_set_and_clips_the_torque() -> None:
    host = HostedController(FilteredPD({"Kd": 0.0}), HostParams(torque_limit_N_m=5.0))
    q = np.array([0.9, 0.0, 0.0])
    host.step(0, q, _ref((0.8, 0.0, 0.0)))
    shadow = -q / (q @ q)  # the same attitude, the other set
    tau, tel = host.step(10_000_000, shadow, _ref((0.8, 0.0, 0.0)))
    assert tel.shadowed and tel.n_input_switches == 1
    np.testing.assert_allclose(tel.e, [0.8 - 0.9, 0.0, 0.0], atol=1e-15)  # continuous q
    big = HostedController(FilteredPD({"Kp": 1e6}), HostParams(torque_limit_N_m=5.0))
    tau, tel = big.step(0, np.zeros(3), _ref())
    assert tel.saturated and np.max(np.abs(tau)) == 5.0


def test_a_non_finite_torque_is_refused_and_the_kernel_state_dropped(law_file: Path) -> None:
    grows = load_law(f"{law_file}:Grows")
    host = HostedController(grows({"k": 1.0}))
    host.step(0, np.zeros(3), _ref())
    before = host.law.state  # type: ignore[attr-defined]
    host.law.prm = (math.inf, 0.5)  # type: ignore[attr-defined]  # the law now gives inf·0
    _tau, tel = host.step(10, np.array([0.1, 0.2, -0.1]), _ref())
    assert tel.status == "rejected_nonfinite_output" and host.n_rejected_output == 1
    assert host.law.state == before  # type: ignore[attr-defined]


def test_reset_mid_run_clears_law_and_host(law_file: Path) -> None:
    grows = load_law(f"{law_file}:Grows")
    qs = [np.array([0.1 * i, 0.0, 0.05]) for i in range(6)]
    fresh = HostedController(grows())
    first = [fresh.step(i * 10, q, _ref())[1] for i, q in enumerate(qs[:3])]
    used = HostedController(grows())
    for i, q in enumerate(qs):
        used.step(i * 10, q, _ref())
    used.reset()
    again = [used.step(i * 10, q, _ref())[1] for i, q in enumerate(qs[:3])]
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a.tau_B, b.tau_B)
        np.testing.assert_array_equal(a.theta_hat, b.theta_hat)
        assert a.n_steps == b.n_steps and a.status == b.status


def test_filtered_pd_is_its_equations() -> None:
    """filtered_pd against the equations of its docstring, written here with numpy."""
    kp, kd, wc = 200.0, 220.0, 20.0
    rng = np.random.default_rng(3)
    law = FilteredPD({"Kp": kp, "Kd": kd, "cutoff_rad_s": wc})
    d = np.zeros(3)
    last = None
    for n in range(50):
        t_ns = n * 10_000_000 + int(rng.integers(0, 3_000_000))
        q = rng.normal(0.0, 0.3, 3)
        qd = rng.normal(0.0, 0.3, 3)
        e = qd - q
        if last is not None:
            h = (t_ns - last[0]) * 1e-9
            d = d + h * wc / (1 + h * wc) * ((e - last[1]) / h - d)
        last = (t_ns, e)
        T = 0.25 * ((1 - q @ q) * np.eye(3) + 2 * np.array(
            [[0, -q[2], q[1]], [q[2], 0, -q[0]], [-q[1], q[0], 0]]) + 2 * np.outer(q, q))
        tau = law.step(t_ns, tuple(q), _ref(tuple(qd)))
        np.testing.assert_allclose(tau, T.T @ (kp * e + kd * d), rtol=1e-12, atol=1e-12)


# -- campaign engines ----------------------------------------------------------------------


def _specs(n: int, duration_s: float = 4.0) -> tuple[campaign.Campaign, list[trial.TrialSpec]]:
    camp = campaign.from_mapping({
        "scenario": {"duration_s": duration_s}, "trials": n, "seed": 5,
        "controllers": ["paper"],
        "dispersions": {"plant.noise_std": {"uniform": [0.0, 1e-4]},
                        "rate_hz": {"choice": [50.0, 100.0]},
                        "transport_delay_samples": {"choice": [0, 1]},
                        "controller.torque_limit_N_m": {"choice": [0.0, 30.0]},
                        "plant.shadow_switch_norm": {"choice": [0.0, 1.0]}}})
    return camp, [trial.make_trial(camp.base, camp.parsed, camp.seed, i) for i in range(n)]


@pytest.mark.parametrize("name", ["filtered_pd", "grows"])
def test_the_compiled_engine_flies_a_kernel_law_as_the_scalar_loop(law_file: Path,
                                                                   name: str) -> None:
    """Every sample of e, τ, θ̂ and the true state equal to 1e-12 relative, the metrics
    equal, over trials with noise, delays, torque limits and short-set publication."""
    _camp, specs = _specs(4)
    options = campaign.engine_options(name, {} if name == "filtered_pd" else
                                      {"law": f"{law_file}:Grows"})
    stats: dict = {}
    compiled = run_batch(specs, name, options=options, record=True, stats=stats)
    assert stats["engine"] == "compiled" and stats["compiled"] == 4
    for c in compiled:
        s = trial.run_scalar(specs[c.index], name, options=options, record=True)
        assert c.status == s.status, (c.error, s.error)
        assert c.status == "ok" or name == "grows"  # a P law without damping may run away
        for key in ("e", "tau_B", "sigma_BN", "omega_BN_B", "theta_hat"):
            a, b = c.series[key], s.series[key]  # type: ignore[index]
            if name == "filtered_pd" and key == "theta_hat":
                assert np.isnan(a).all() and np.isnan(b).all()
                continue
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max())
        assert c.metrics == s.metrics
    assert ("theta_hat_final" in compiled[0].metrics) == (name == "grows")


def test_a_plain_law_flies_on_the_plain_engine(law_file: Path) -> None:
    _camp, specs = _specs(2, 2.0)
    options = campaign.engine_options("mine", {"law": f"{law_file}:Plain"})
    stats: dict = {}
    res = run_batch(specs, "mine", options=options, stats=stats)
    assert stats == {"engine": "plain", "compiled": 0, "scalar": 2}
    assert [r.status for r in res] == ["ok", "ok"]


def test_a_law_that_cannot_compile_fails_its_trials_saying_why(law_file: Path) -> None:
    _camp, specs = _specs(2, 1.0)
    res = run_batch(specs, "broken", options={"law": f"{law_file}:Broken"})
    assert [r.status for r in res] == ["failed", "failed"]
    assert "KernelError: law Broken: its kernels cannot be compiled" in str(res[0].error)
    with pytest.raises(Exception, match="cannot be compiled"):
        compiled_entry(load_law(f"{law_file}:Broken"))


EDGE_LAWS = '''
import numba

from attitude_common.params import ParamSpec
from attitude_ctrl.laws import KernelLaw


def init(prm):
    return (0.0,)


@numba.njit
def update(st, prm, stamp_ns, q, r0, r1, r2, r3):
    return st, (-prm[0] * q[0], -prm[0] * q[1], -prm[0] * q[2])


class Jitted(KernelLaw):
    """Its update is numba.njit'ed already."""
    PARAMS = (ParamSpec("g", 2.0, "gain", "N*m", low=0.0),)
    init = staticmethod(init)
    update = staticmethod(update)


class NeedsGiven(KernelLaw):
    """Its default gain is refused by its own check: only the campaign's value is valid."""
    PARAMS = (ParamSpec("g", 0.0, "gain", "N*m", low=0.0),)
    init = staticmethod(init)
    update = staticmethod(update)

    def check(self, params):
        if params["g"] <= 0.0:
            raise ValueError("g: must be > 0")
'''


def test_a_law_that_cannot_be_built_fails_its_trials_and_never_the_campaign(
        tmp_path: Path) -> None:
    """A law whose defaults its own check refuses cannot be compiled (the compile trial flies
    the defaults): the engine line and every trial say so; an already-jitted update compiles."""
    from attitude_campaign.batch import engine_line

    path = tmp_path / "edge_laws.py"
    path.write_text(EDGE_LAWS, encoding="utf-8")
    _camp, specs = _specs(1, 1.0)
    stats: dict = {}
    opts = {"law": f"{path}:NeedsGiven", "law_params": {"g": 1.0}}
    res = run_batch(specs, "n", options=opts, stats=stats)
    assert res[0].status == "failed" and "default parameters" in str(res[0].error)
    assert stats["engine"] == "failed" and "g: must be > 0" in stats["error"]
    assert "its trials fail" in engine_line("n", opts)
    stats = {}
    (ok,) = run_batch(specs, "j", options={"law": f"{path}:Jitted"}, stats=stats)
    assert ok.status == "ok" and stats["engine"] == "compiled", (ok.error, stats)


def test_a_campaign_names_user_laws_and_refuses_unknown_controllers(law_file: Path) -> None:
    raw = {"scenario": {"duration_s": 2.0}, "trials": 2,
           "controllers": {"paper": {}, "filtered_pd": {"Kp": 100},
                           "g": {"law": "./my_laws.py:Grows", "k": 20}}}
    camp = campaign.from_mapping(raw, source=str(law_file.parent / "c.yaml"))
    assert camp.controllers["g"]["law"] == f"{law_file}:Grows"
    assert campaign.engine_options("g", camp.controllers["g"]) == {
        "law": f"{law_file}:Grows", "law_params": {"k": 20}}
    with pytest.raises(campaign.CampaignError, match=r"controllers\.mine: unknown controller"):
        campaign.from_mapping(dict(raw, controllers={"mine": {}}))
    with pytest.raises(campaign.CampaignError, match=r"controllers\.filtered_pd: .*Kp"):
        campaign.from_mapping(dict(raw, controllers={"filtered_pd": {"Kp": -3}}))


def test_a_law_that_raises_is_a_failed_trial_not_a_crash(tmp_path: Path) -> None:
    path = tmp_path / "raises.py"
    path.write_text('''
from attitude_ctrl.laws import ControlLaw


class Raises(ControlLaw):
    def reset(self):
        pass

    def step(self, stamp_ns, sigma_BN, ref):
        raise ZeroDivisionError("my bug")
''', encoding="utf-8")
    _camp, specs = _specs(1, 1.0)
    (res,) = run_batch(specs, "r", options={"law": f"{path}:Raises"})
    assert res.status == "failed" and "ZeroDivisionError: my bug" in str(res.error)


def test_the_law_base_classes_are_abstract() -> None:
    with pytest.raises(NotImplementedError):
        ControlLaw()
    assert issubclass(FilteredPD, KernelLaw) and ParamSpec  # the public names


def test_filtered_pd_tracks_in_the_scalar_loop() -> None:
    traj = make_trajectory("paper", {})
    host = HostedController(FilteredPD())
    assert host.started is False
    _camp, specs = _specs(1, 20.0)
    (res,) = [trial.run_scalar(specs[0], "filtered_pd", record=True)]
    e = np.linalg.norm(res.series["e"], axis=1)  # type: ignore[index]
    assert res.status == "ok" and e[0] > 0.5 and e[-1] < 0.02, (e[0], e[-1])
    assert traj.sample(0.0).q_d.shape == (3,)


def test_the_truth_error_is_the_attitudes_whichever_set_it_is_in() -> None:
    """metrics.truth_error (every report's and engine's e): the true σ in its set nearer
    q_d, so a law that tracks q_d's shadow set has zero error, not |q_d − σ| ≈ 2."""
    from attitude_ctrl.metrics import truth_error

    q_d = np.array([0.3, -0.2, 0.1])
    shadow = -q_d / (q_d @ q_d)  # the same attitude
    np.testing.assert_allclose(truth_error(q_d, shadow), 0.0, atol=1e-15)
    near = q_d + np.array([1e-3, 0.0, 0.0])
    np.testing.assert_allclose(truth_error(q_d, near), [-1e-3, 0.0, 0.0], atol=1e-15)
