"""Campaign dispersions: samplers against their laws, errors naming the key, trials that are
the same whatever the number of trials, and dispersed values read back from the state the
trial flew (not from the sampler). Cost: about 4 s (mostly the two 5 s flights)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from scipy import stats

from attitude_campaign.batch import run_batch
from attitude_campaign.dispersions import (
    DispersionError,
    InertiaDispersion,
    So3Uniform,
    parse_dispersion,
    parse_dispersions,
    trial_rng,
)
from attitude_campaign.trial import make_trial
from attitude_common.mrp import inertia_from_theta, mrp_to_dcm
from launch_scripts.scenario import resolve_path

PRINCIPAL = [[18.0, 22.0], [15.0, 19.0], [13.0, 17.0]]


def paper_base(duration_s: float = 5.0) -> dict:
    base = yaml.safe_load(resolve_path("paper").read_text(encoding="utf-8"))
    base["duration_s"] = duration_s
    return base


def rotation_angle(sigma: np.ndarray) -> np.ndarray:
    """Eigenangle [rad] of MRPs (n, 3): φ = 4 atan|σ| (in [0, π] on the short set)."""
    return 4.0 * np.arctan(np.linalg.norm(sigma, axis=1))


def test_trial_rng_is_the_seed_sequence_spawn() -> None:
    a = trial_rng(42, 7).random(4)
    ref = np.random.Generator(np.random.PCG64(np.random.SeedSequence(42, spawn_key=(7,))))
    assert np.array_equal(a, ref.random(4))
    assert not np.array_equal(a, trial_rng(42, 8).random(4))
    assert not np.array_equal(a, trial_rng(43, 7).random(4))


def test_so3_uniform_rotation_angle_follows_its_density() -> None:
    """Uniform over SO(3): the eigenangle has density (1 − cos θ)/π, CDF (θ − sin θ)/π."""
    d = parse_dispersion("plant.sigma0", {"so3_uniform": {}})
    assert isinstance(d, So3Uniform)
    rng = np.random.default_rng(12345)
    sig = np.array([d.sample(rng) for _ in range(20000)])
    assert (np.linalg.norm(sig, axis=1) <= 1.0 + 1e-15).all()  # the short set
    theta = rotation_angle(sig)
    ks = stats.kstest(theta, lambda x: (x - np.sin(x)) / np.pi)
    assert ks.pvalue > 0.01, ks
    # the rotation axis is isotropic: each component of the unit axis ~ U(-1, 1)
    axis = sig / np.linalg.norm(sig, axis=1, keepdims=True)
    for i in range(3):
        assert stats.kstest(axis[:, i], stats.uniform(-1, 2).cdf).pvalue > 0.01
    # the check can fail: Euler angles drawn uniformly (Basilisk's way) are not uniform
    eul = np.random.default_rng(12345).uniform(-np.pi, np.pi, (20000, 3))
    from scipy.spatial.transform import Rotation

    q = Rotation.from_euler("zyx", eul).as_quat()  # scalar-last
    q[q[:, 3] < 0] *= -1
    bad = rotation_angle(q[:, :3] / (1.0 + q[:, 3:4]))
    assert stats.kstest(bad, lambda x: (x - np.sin(x)) / np.pi).pvalue < 1e-6


def test_inertia_samples_are_physical_and_rotated_uniformly() -> None:
    d = parse_dispersion("plant.J_B", {"inertia": {"principal": PRINCIPAL,
                                                   "rotation": "uniform"}})
    assert isinstance(d, InertiaDispersion)
    rng = np.random.default_rng(7)
    Js = np.array([d.sample(rng).reshape(3, 3) for _ in range(3000)])
    assert np.array_equal(Js, np.transpose(Js, (0, 2, 1)))  # exactly symmetric
    ev = np.linalg.eigvalsh(Js)  # ascending
    assert (ev > 0).all()
    assert (ev[:, 2] <= ev[:, 0] + ev[:, 1] + 1e-9).all()  # triangle inequality
    lo, hi = min(p[0] for p in PRINCIPAL), max(p[1] for p in PRINCIPAL)
    assert (ev >= lo - 1e-9).all() and (ev <= hi + 1e-9).all()
    # the principal axis of the largest moment is isotropic: |z| of a uniform axis ~ U(0, 1)
    _, vecs = np.linalg.eigh(Js)
    assert stats.kstest(np.abs(vecs[:, 2, 2]), stats.uniform(0, 1).cdf).pvalue > 0.01
    # without rotation the moments sit on the diagonal, each in its own bounds
    d0 = parse_dispersion("plant.J_B", {"inertia": {"principal": PRINCIPAL, "rotation": "none"}})
    J0 = np.array([d0.sample(rng).reshape(3, 3) for _ in range(500)])
    diag = np.einsum("nii->ni", J0)
    assert np.array_equal(J0, np.einsum("ni,ij->nij", diag, np.eye(3)))
    for i, (a, b) in enumerate(PRINCIPAL):
        assert (diag[:, i] >= a).all() and (diag[:, i] <= b).all()
    # a box that is only partly physical: the draws keep to the physical part
    dt = parse_dispersion("plant.J_B", {"inertia": {"principal": [[1, 3], [1, 3], [2, 6]],
                                                    "rotation": "none"}})
    m = np.array([np.diag(dt.sample(rng).reshape(3, 3)) for _ in range(2000)])
    assert (m[:, 2] <= m[:, 0] + m[:, 1]).all()
    assert m[:, 2].max() > 5.0  # and reach into it


@pytest.mark.parametrize(("spec", "words"), [
    ({"inertia": {"principal": [[1, 2], [1, 2], [10, 11]]}}, "admit no physical inertia"),
    ({"inertia": {"principal": [[0, 2], [1, 2], [1, 2]]}}, "must be > 0"),
    ({"inertia": {"principal": [[1, 2], [1, 2]]}}, "3 moments"),
    ({"inertia": {"principal": PRINCIPAL, "rotation": "euler"}}, "uniform or none"),
    ({"uniform": [2.0, 1.0]}, "lo 2 > hi 1"),
    ({"uniform": [0.0, "abc"]}, "finite number"),
    ({"normal": {"mean": 0, "std": 1, "truncate": [50, 60]}}, "mass"),
    ({"normal": {"mean": 0}}, "normal needs"),
    ({"choice": []}, "non-empty"),
    ({"choice": {"values": [1, 2], "weights": [1]}}, "weights"),
    ({"gauss": [0, 1]}, "exactly one of"),
    ({"uniform": [0, 1], "size": 0}, "size"),
    ("fixed", "expected a distribution"),
])
def test_bad_dispersions_name_the_key(spec: object, words: str) -> None:
    with pytest.raises(DispersionError, match=words) as info:
        parse_dispersion("plant.some_key", spec)  # type: ignore[arg-type]
    assert str(info.value).startswith("plant.some_key")


def test_scalar_and_vector_laws() -> None:
    rng = np.random.default_rng(3)
    u = parse_dispersion("plant.noise_std", {"uniform": [0.0, "1e-4"]})  # YAML 1.1 string
    x = np.array([u.sample(rng) for _ in range(4000)])
    assert x.min() >= 0.0 and x.max() <= 1e-4
    assert stats.kstest(x, stats.uniform(0, 1e-4).cdf).pvalue > 0.01
    n = parse_dispersion("controller.k_s", {"normal": {"mean": 49, "std": 5,
                                                       "truncate": [45, 70]}})
    y = np.array([n.sample(rng) for _ in range(4000)])
    assert y.min() >= 45 and y.max() <= 70
    tn = stats.truncnorm((45 - 49) / 5, (70 - 49) / 5, loc=49, scale=5)
    assert stats.kstest(y, tn.cdf).pvalue > 0.01
    c = parse_dispersion("rate_hz", {"choice": {"values": [50, 100, 200],
                                                "weights": [2, 1, 1]}})
    z = np.array([c.sample(rng) for _ in range(4000)])
    assert set(z.tolist()) == {50, 100, 200}
    assert abs(np.mean(z == 50) - 0.5) < 0.03
    v = parse_dispersion("plant.omega0", {"uniform": [-0.1, 0.1], "size": 3})
    w = v.sample(rng)
    assert w.shape == (3,) and (np.abs(w) <= 0.1).all()
    pc = parse_dispersion("plant.omega0", [{"uniform": [1, 2]}, 0.5,
                                           {"normal": {"mean": 0, "std": 0}}])
    assert np.array_equal(pc.sample(rng)[1:], [0.5, 0.0]) and 1 <= pc.sample(rng)[0] <= 2
    # the syntax round-trips through to_jsonable
    for d in (u, n, c, v, pc):
        again = parse_dispersion(d.key, d.to_jsonable())
        assert again.to_jsonable() == d.to_jsonable()


DISPERSIONS = {
    "plant.J_B": {"inertia": {"principal": PRINCIPAL, "rotation": "uniform"}},
    "plant.sigma0": {"so3_uniform": {}},
    "plant.omega0": {"uniform": [-0.05, 0.05], "size": 3},
    "plant.noise_std": {"uniform": ["1e-4", "2e-4"]},
    "rate_hz": {"choice": [50.0, 100.0]},
    "transport_delay_samples": {"choice": [0, 1, 2]},
}


def test_trial_i_is_the_same_whatever_the_number_of_trials() -> None:
    base = paper_base()
    ds = parse_dispersions(DISPERSIONS)
    few = [make_trial(base, ds, 99, i, validate=False) for i in range(3)]
    many = [make_trial(base, ds, 99, i, validate=False) for i in range(40)]
    for a, b in zip(few, many, strict=False):
        assert a.dispersed == b.dispersed and a.scenario == b.scenario
    assert len({str(s.dispersed["plant.sigma0"]) for s in many}) == 40
    assert many[5].dispersed["plant.noise_seed"] != many[6].dispersed["plant.noise_seed"]
    # the dispersed values are set in the scenario under their keys, which stays valid
    s = make_trial(base, ds, 99, 5)
    assert s.scenario["plant"]["J_B"] == s.dispersed["plant.J_B"]
    assert s.scenario["rate_hz"] == s.dispersed["rate_hz"]
    assert base["plant"]["J_B"] != s.scenario["plant"]["J_B"]  # the base is not touched


def test_a_bad_key_or_value_stops_before_any_trial() -> None:
    base = paper_base()
    for key, spec, words in (
            ("plant.no_such_param", {"uniform": [0, 1]}, "plant.no_such_param"),
            ("nowhere.x", {"uniform": [0, 1]}, "nowhere.x"),
            ("mode", {"choice": ["lockstep"]}, "mode"),
            ("rate_hz", {"choice": [0.5]}, "rate_hz"),
            ("transport_delay_samples", {"uniform": [0, 2]}, "transport_delay_samples")):
        with pytest.raises(DispersionError, match=words):
            make_trial(base, [parse_dispersion(key, spec)], 1, 0)


def _fit_inertia(series: dict, delay: int, period_s: float) -> np.ndarray:
    """J from the flown trajectory by least squares on the integrated Euler equation:
    J(ω_{n+1} − ω_n) + ∫ ω × Jω dt = τ_applied h, the integral by the trapezoid rule;
    τ_applied over [t_n, t_{n+1}] is the command of sample n − delay (zero before)."""
    w = series["omega_BN_B"]
    tau = series["tau_B"]
    h = period_s

    def lam(x: np.ndarray) -> np.ndarray:  # J x = Λ(x) θ, rows (n, 3, 6)
        z = np.zeros(len(x))
        return np.stack([np.stack([x[:, 0], z, z, x[:, 1], x[:, 2], z], 1),
                         np.stack([z, x[:, 1], z, x[:, 0], z, x[:, 2]], 1),
                         np.stack([z, z, x[:, 2], z, x[:, 0], x[:, 1]], 1)], 1)

    def cross_lam(x: np.ndarray) -> np.ndarray:  # x × Λ(x)θ as (n, 3, 6)
        L = lam(x)
        return np.cross(x[:, :, None], L, axis=1)

    n = len(w) - 1
    A = lam(w[1:] - w[:-1]) + 0.5 * h * (cross_lam(w[:-1]) + cross_lam(w[1:]))
    applied = np.zeros((n, 3))
    applied[delay:] = tau[: n - delay]
    theta, *_ = np.linalg.lstsq(A.reshape(-1, 6), (applied * h).reshape(-1), rcond=None)
    return inertia_from_theta(theta)


def test_the_flown_state_has_the_dispersed_values() -> None:
    """Read back from the simulated state of the core engine (not from the sampler): the
    inertia the plant integrated (fitted from ω and the applied torques), the initial
    attitude and rate, the sample rate, the transport delay, the measurement noise."""
    base = paper_base(5.0)
    ds = parse_dispersions(DISPERSIONS)
    specs = [make_trial(base, ds, 2026, i) for i in (0, 1)]
    stats_: dict = {}
    results = run_batch(specs, "paper", record=True, stats=stats_)
    assert stats_["compiled"] == 2
    J_base = np.array(base["plant"]["J_B"]).reshape(3, 3)
    for spec, res in zip(specs, results, strict=True):
        d = spec.dispersed
        ser = res.series
        assert res.status == "ok"
        period = 1.0 / d["rate_hz"]
        assert np.allclose(np.diff(ser["t_s"]), period, rtol=0, atol=1e-12)
        J = np.array(d["plant.J_B"]).reshape(3, 3)
        fit = {dl: _fit_inertia(ser, dl, period) for dl in (0, 1, 2)}
        err = {dl: float(np.abs(f - J).max()) for dl, f in fit.items()}
        assert err[d["transport_delay_samples"]] < 2e-3, err  # the flown J [kg m^2]
        assert float(np.abs(J - J_base).max()) > 0.1  # and not the base scenario's
        assert min(err, key=err.get) == d["transport_delay_samples"]  # the flown delay
        s0 = np.array(d["plant.sigma0"])
        assert np.array_equal(ser["sigma_BN"][0], s0)
        assert np.array_equal(ser["omega_BN_B"][0], d["plant.omega0"])
        # the controller saw q = q_true + noise: e_true − e_controller = noise
        qd = ser["e"] + 0.0  # e = q_d − q_meas  ->  q_meas − q_true = (e_true − e)
        from attitude_ctrl.reference import PaperTrajectory

        traj = PaperTrajectory()
        q_d = np.array([traj.sample(t).q_d for t in ser["t_s"]])
        noise = (q_d - ser["sigma_BN"]) - qd
        assert abs(float(noise.std()) / d["plant.noise_std"] - 1.0) < 0.1
        assert abs(float(noise.mean())) < 5 * d["plant.noise_std"] / math.sqrt(noise.size)
        # the attitude in the state is the rotation the sampler drew
        assert np.allclose(mrp_to_dcm(ser["sigma_BN"][0]), mrp_to_dcm(s0), atol=1e-15)
