"""The mrp_feedback baseline against Basilisk's own modules (``bsk`` from PyPI).

* ``law_kernels.mrp_feedback_law`` = Basilisk's ``mrpFeedback`` module, call for call, on
  random guidance messages with the integral term on (Ki > 0) and its limit reached, a
  known torque, and the module first called at t = 0 (Basilisk's ``priorTime == 0`` rule:
  its first two calls integrate nothing).
* ``law_kernels.att_tracking_error`` = Basilisk's ``attTrackingError`` module.
* A whole campaign trial of the ``mrp_feedback`` baseline (the compiled engine, gains with
  Ki > 0 and a gyro bias): its torque at every sample = Basilisk's ``attTrackingError`` →
  ``mrpFeedback`` chain fed the trial's measured attitude and rate and its reference.

Tolerance: 1e-12 of the largest torque (the same double arithmetic in C and here; only the
order of a few additions may differ). ``bsk`` is a test-only dependency: CI installs it
(``.ci/run``, without its dependencies, which would move pinned packages); elsewhere the
test skips, saying how to install it.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
import yaml

from attitude_campaign.batch import run_batch
from attitude_campaign.trial import make_trial
from attitude_ctrl.law_kernels import (
    att_tracking_error,
    mrp_feedback_law,
    mrp_feedback_state0,
    reference_rates_N,
)
from attitude_ctrl.reference import PaperTrajectory
from launch_scripts.scenario import resolve_path

if os.environ.get("CI") == "true":  # CI installs bsk: there the test must run
    import Basilisk  # noqa: F401
else:
    pytest.importorskip("Basilisk", reason="needs bsk: pip install --no-deps bsk==2.12.1")

from Basilisk.architecture import messaging
from Basilisk.fswAlgorithms import attTrackingError, mrpFeedback
from Basilisk.utilities import SimulationBaseClass

DT_NS = 10_000_000
REL = 1e-12


class _Chain:
    """Basilisk's attTrackingError and/or mrpFeedback in a 100 Hz task, stepped one call at
    a time with the input messages written before each call."""

    def __init__(self, K: float, P: float, Ki: float, limit: float, I9: list[float],
                 known: list[float]) -> None:
        self.sim = SimulationBaseClass.SimBaseClass()
        proc = self.sim.CreateNewProcess("p")
        proc.addTask(self.sim.CreateNewTask("t", DT_NS))
        self.att = attTrackingError.attTrackingError()
        self.att.ModelTag = "attTrackingError"
        self.fb = mrpFeedback.mrpFeedback()
        self.fb.ModelTag = "mrpFeedback"
        self.fb.K, self.fb.P, self.fb.Ki, self.fb.integralLimit = K, P, Ki, limit
        self.fb.knownTorquePntB_B = known
        self.sim.AddModelToTask("t", self.att, 10)
        self.sim.AddModelToTask("t", self.fb, 5)
        self.nav = messaging.NavAttMsg().write(messaging.NavAttMsgPayload())
        self.ref = messaging.AttRefMsg().write(messaging.AttRefMsgPayload())
        self.att.attNavInMsg.subscribeTo(self.nav)
        self.att.attRefInMsg.subscribeTo(self.ref)
        self.guid = messaging.AttGuidMsg().write(messaging.AttGuidMsgPayload())
        vc = messaging.VehicleConfigMsgPayload()
        vc.ISCPntB_B = I9
        self.veh = messaging.VehicleConfigMsg().write(vc)
        self.fb.vehConfigInMsg.subscribeTo(self.veh)
        self.n = 0

    def feed_guidance(self, chained: bool) -> None:
        self.fb.guidInMsg.subscribeTo(self.att.attGuidOutMsg if chained else self.guid)
        self.sim.InitializeSimulation()

    def call(self) -> np.ndarray:
        self.sim.ConfigureStopTime(self.n * DT_NS)
        self.sim.ExecuteSimulation()
        self.n += 1
        return np.array(self.fb.cmdTorqueOutMsg.read().torqueRequestBody)


def _spd(rng: np.random.Generator) -> np.ndarray:
    A = rng.normal(0, 1, (3, 3))
    return A @ A.T + np.diag(rng.uniform(10, 20, 3))


def test_mrp_feedback_law_is_basilisks_module() -> None:
    rng = np.random.default_rng(7)
    I = _spd(rng)
    K, P, Ki, limit = 8.0, 25.0, 0.5, 0.02
    known = [0.01, -0.02, 0.005]
    chain = _Chain(K, P, Ki, limit, [float(x) for x in I.reshape(9)], known)
    chain.feed_guidance(chained=False)
    prm = (K, P, Ki, limit, tuple(float(x) for x in I.reshape(9)), tuple(known))
    st = mrp_feedback_state0()
    taus, mine, ints = [], [], []
    for n in range(200):
        g = messaging.AttGuidMsgPayload()
        s_br = rng.normal(0, 0.3, 3)
        w_br, w_rn, dw_rn = rng.normal(0, 0.1, 3), rng.normal(0, 0.1, 3), rng.normal(0, 0.01, 3)
        g.sigma_BR, g.omega_BR_B = list(s_br), list(w_br)
        g.omega_RN_B, g.domega_RN_B = list(w_rn), list(dw_rn)
        chain.guid.write(g, n * DT_NS)
        taus.append(chain.call())
        ints.append(np.array(chain.fb.int_sigma))
        st, tau = mrp_feedback_law(st, prm, n * DT_NS, tuple(s_br), tuple(w_br), tuple(w_rn),
                                   tuple(dw_rn))
        mine.append(tau)
        assert np.array_equal(np.array(st[0]), ints[-1]) or np.abs(
            np.array(st[0]) - ints[-1]).max() <= REL * limit, n
    taus, mine, ints = np.array(taus), np.array(mine), np.array(ints)
    assert np.abs(mine - taus).max() <= REL * np.abs(taus).max()
    # what the test covers: no integral on Basilisk's first two calls, the limit reached
    assert (ints[:2] == 0).all() and (ints[2] != 0).all()
    assert np.isclose(np.abs(ints).max(), limit, rtol=0, atol=1e-15)


def test_att_tracking_error_is_basilisks_module() -> None:
    rng = np.random.default_rng(8)
    chain = _Chain(1.0, 1.0, 0.0, 0.1, [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0] * 3)
    chain.feed_guidance(chained=True)
    traj = PaperTrajectory()
    for n in range(100):
        s = traj.sample(n * 0.37)
        w_RN_N, dw_RN_N = reference_rates_N(*(tuple(v) for v in (
            s.q_d, s.q_d_dot, s.q_d_ddot, s.q_d_dddot)))
        sigma = rng.normal(0, 0.6, 3)
        if n % 3 == 0:
            sigma = -sigma / (sigma @ sigma)  # a long-set attitude now and then
        omega = rng.normal(0, 0.2, 3)
        nav = messaging.NavAttMsgPayload()
        nav.sigma_BN, nav.omega_BN_B = list(sigma), list(omega)
        ref = messaging.AttRefMsgPayload()
        ref.sigma_RN, ref.omega_RN_N, ref.domega_RN_N = list(s.q_d), list(w_RN_N), list(
            dw_RN_N)
        chain.nav.write(nav, n * DT_NS)
        chain.ref.write(ref, n * DT_NS)
        chain.call()
        out = chain.att.attGuidOutMsg.read()
        got = att_tracking_error(tuple(sigma), tuple(omega), tuple(s.q_d), w_RN_N, dw_RN_N)
        for mine, theirs in zip(got, (out.sigma_BR, out.omega_BR_B, out.omega_RN_B,
                                      out.domega_RN_B), strict=True):
            np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-14)


def test_a_campaign_trial_is_basilisks_chain() -> None:
    """The compiled engine's mrp_feedback trial, torque for torque, against Basilisk's
    attTrackingError → mrpFeedback fed the same measurements (noise-free MRP: the measured
    set is the recorded continuous one; the gyro bias is the measured rate's only error)."""
    base = yaml.safe_load(resolve_path("paper").read_text(encoding="utf-8"))
    base.update(duration_s=20.0, rate_hz=100.0)
    base["plant"].update(sigma0=[0.3, -0.5, 0.2], omega0=[0.02, -0.03, 0.01])
    spec = make_trial(base, [], 0, 0)
    gains = {"K": 8.0, "P": 25.0, "Ki": 0.02, "integral_limit": 0.05,
             "gyro_bias_rad_s": [1e-3, -2e-3, 5e-4], "known_torque_B": [0.0, 0.01, 0.0]}
    (r,) = run_batch([spec], "mrp_feedback", options={"mrp_feedback": gains}, record=True)
    assert r.status == "ok"
    I9 = [float(x) for row in base["plant"].get("J_B", [[20.0, 1.2, 0.9], [1.2, 17.0, 1.4],
                                                       [0.9, 1.4, 15.0]]) for x in
          (row if isinstance(row, list) else [row])]
    chain = _Chain(8.0, 25.0, 0.02, 0.05, I9, gains["known_torque_B"])
    chain.feed_guidance(chained=True)
    traj = PaperTrajectory()
    bias = np.array(gains["gyro_bias_rad_s"])
    theirs = []
    for n, t in enumerate(r.series["t_s"]):
        s = traj.sample(t)
        w_RN_N, dw_RN_N = reference_rates_N(*(tuple(v) for v in (
            s.q_d, s.q_d_dot, s.q_d_ddot, s.q_d_dddot)))
        nav = messaging.NavAttMsgPayload()
        nav.sigma_BN = list(r.series["sigma_BN"][n])
        nav.omega_BN_B = list(r.series["omega_BN_B"][n] + bias)
        ref = messaging.AttRefMsgPayload()
        ref.sigma_RN, ref.omega_RN_N, ref.domega_RN_N = list(s.q_d), list(w_RN_N), list(
            dw_RN_N)
        chain.nav.write(nav, n * DT_NS)
        chain.ref.write(ref, n * DT_NS)
        theirs.append(chain.call())
    theirs = np.array(theirs)
    tau = r.series["tau_B"]
    assert np.abs(tau - theirs).max() <= REL * np.abs(theirs).max()
    assert np.abs(np.array(chain.fb.int_sigma)).max() > 0  # the integral term was on
