"""The ``core`` engine: a batch of trials flown in one vectorized numpy loop.

Trials of one batch may differ in everything a dispersion sets; what must be common to
vectorize is grouped: trials with the same sample grid (period, number of samples), the same
reference trajectory, controller discretization/integration and plant substeps fly
together, one array column per trial (inertia, initial state, gains, noise, transport
delay and torque limits per column). Each group runs one loop over the samples:

* **Reference**: sampled once per stamp for the whole group; the regressor products the
  controller needs are linear maps of e, e_f and θ̂ whose matrices (W_dᵀ, Ẇ_dᵀ, the torque
  regressor) are computed for every stamp at once by ``attitude_ctrl._vec3``'s own
  functions on arrays over time, then applied to the columns as sums of column products
  in a fixed order (no BLAS: a trial's numbers never depend on the batch it is in).
* **Controller** (``paper`` / ``known_inertia``): ``AdaptiveController.step``'s update
  (input stage, ramp-invariant or ZOH filter with ``foh_coefficients``, trapezoid or
  rectangle integrals, eq. 29 torque, saturation) on columns. ``mrp_feedback``: the law of
  ``baselines`` on columns.
* **Loop rules**: one ``sim_plant.loop.LoopExecutive`` per distinct transport delay of the
  group, driven with *command tokens* (the sample index of each command) instead of
  torques: the executive decides which command acts over which piece of each period (its
  hold, delay and timeout rules, never copied here), and the batch gathers those commands'
  torques per column.
* **Plant**: ``sim_plant.plant``'s float RK4 (same operations in the same order, on
  columns, into preallocated buffers: results equal the scalar plant's bit for bit),
  short-set switching after each substep, the continuous set published, Gaussian noise
  from each trial's own generator (the same stream as ``RigidBodyPlant``'s).

A trial that leaves the vectorized path — a sample the controller or its node would reject
(non-finite or |q| > max_attitude_norm), a non-finite paper-controller output, a filter
restart (period > max_step_s), a disturbance, published-set switching or the DOP853
integrator — is flown again by the scalar reference engine (``trial.run_scalar``), whose
result it gets: the same numbers, only slower. Divergence (runaway or non-finite rate,
non-finite mrp_feedback torque) is handled in the batch: the trial stops there.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from attitude_campaign.baselines import MrpFeedbackParams, reference_frame_rates
from attitude_campaign.trial import (
    CONTROLLERS,
    TrialConfig,
    TrialResult,
    TrialSpec,
    failed,
    gyro_rng,
    omega_limit,
    run_scalar,
    theta_dict,
    trial_config,
)
from attitude_common.mrp import theta_from_inertia
from attitude_ctrl._vec3 import J_mul, PT_mul, WdotT_mul, WT_mul, cross, ref_rates
from attitude_ctrl.controller import foh_coefficients, zoh_coefficients
from attitude_ctrl.metrics import ErrorMetrics
from sim_plant.loop import ZERO_TORQUE_B, LoopExecutive, LoopParams

__all__ = ["run_batch"]

DEFAULT_BLOCK = 256  # samples per metrics / noise block


def _batchable(cfg: TrialConfig) -> bool:
    """True when the vectorized loop covers this trial's configuration."""
    p = cfg.plant
    return (p.integrator == "rk4" and p.disturbance.is_zero and p.shadow_switch_norm is None
            and cfg.period_ns <= round(cfg.controller.max_step_s * 1e9))


def _group_key(cfg: TrialConfig) -> str:
    c = cfg.controller
    return json.dumps([cfg.period_ns, cfg.n_last, cfg.reference_key, c.discretization,
                       c.integration, cfg.plant.substeps])


def run_batch(specs: Sequence[TrialSpec], controller: str, *,
              options: Mapping[str, Any] | None = None, record: bool = False,
              stats: dict[str, Any] | None = None) -> list[TrialResult]:
    """Fly a batch of trials with one controller, vectorized (module docstring).

    Parameters
    ----------
    specs : sequence of TrialSpec
        The trials (any mix of rates, delays, inertias...).
    controller : str
        One of ``trial.CONTROLLERS``.
    options : mapping, optional
        ``trial`` module docstring (``omega_limit_rad_s``, ``mrp_feedback``, ``block``).
    record : bool
        Keep per-sample series in each result (tests; memory grows with batch × samples).
    stats : dict, optional
        Filled with ``vectorized`` (trials the batch loop flew), ``scalar`` (trials the
        scalar engine flew instead) and ``group_errors`` (errors that sent a whole group
        to the scalar engine).

    Returns
    -------
    list of TrialResult
        In the order of ``specs``; a trial that raises is "failed", the others go on.
    """
    results: list[TrialResult | None] = [None] * len(specs)
    if controller not in CONTROLLERS:
        err = ValueError(f"controller: {controller!r} is not one of {', '.join(CONTROLLERS)}")
        return [failed(s, controller, err) for s in specs]
    try:
        lim = omega_limit(options)
        mfp = MrpFeedbackParams.from_mapping((options or {}).get("mrp_feedback")) \
            if controller == "mrp_feedback" else None
        block = int((options or {}).get("block", DEFAULT_BLOCK))
        if block < 1:
            raise ValueError("block: must be >= 1")
    except (TypeError, ValueError) as exc:
        return [failed(s, controller, exc) for s in specs]
    groups: dict[str, list[tuple[int, TrialConfig]]] = {}
    group_errors: list[str] = []
    scalar: list[int] = []
    for i, spec in enumerate(specs):
        try:
            cfg = trial_config(spec.scenario)
        except Exception as exc:
            results[i] = failed(spec, controller, exc)
            continue
        if _batchable(cfg):
            groups.setdefault(_group_key(cfg), []).append((i, cfg))
        else:
            scalar.append(i)
    for members in groups.values():
        idx = [i for i, _ in members]
        try:
            out = _Group([specs[i] for i in idx], [c for _, c in members], controller, lim,
                         mfp, block, record).run()
        except Exception as exc:  # a group-level error: fly its trials one by one
            out = [None] * len(idx)
            group_errors.append(f"{type(exc).__name__}: {exc}")
        for i, r in zip(idx, out, strict=True):
            if r is None:
                scalar.append(i)
            else:
                results[i] = r
    if stats is not None:
        stats.update(vectorized=len(specs) - len(scalar) - sum(
            1 for r in results if r is not None and r.status == "failed"),
            scalar=len(scalar), group_errors=group_errors)
    for i in scalar:
        results[i] = run_scalar(specs[i], controller, options=options, record=record)
    return [r for r in results if r is not None]


def _inertia_columns(J: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(3, B) columns c0, c1, c2 of per-trial symmetric matrices J (B, 3, 3): J v = Σ c_i v_i
    with the rows of c_i = J[:, :, i]ᵀ, i.e. c_i[r] = J[r, i]."""
    return (np.ascontiguousarray(J[:, :, 0].T), np.ascontiguousarray(J[:, :, 1].T),
            np.ascontiguousarray(J[:, :, 2].T))


@dataclass
class _Reference:
    """Per-stamp reference quantities of a group (rows: samples 0..N)."""

    qd: np.ndarray  # (n, 3)
    MNc: np.ndarray  # (n, 3, 12, 1): columns of [W_dᵀ; Ẇ_dᵀ] (maps of e)
    Mc: np.ndarray  # (n, 3, 6, 1): columns of W_dᵀ
    Yc: np.ndarray  # (n, 6, 3, 1): columns of θ ↦ W_d θ (the eq. 29 regressor term)
    w_RN_N: np.ndarray | None  # (n, 3) mrp_feedback: ω_RN_N [rad/s]
    dw_RN_N: np.ndarray | None  # (n, 3) [rad/s²]


def _reference(cfg: TrialConfig, n_rows: int, mrp: bool) -> _Reference:
    traj = cfg.trajectory
    samples = [traj.sample(n * cfg.period_ns * 1e-9) for n in range(n_rows)]
    QD = np.array([s.q_d for s in samples])
    Q1 = np.array([s.q_d_dot for s in samples])
    Q2 = np.array([s.q_d_ddot for s in samples])
    Q3 = np.array([s.q_d_dddot for s in samples])
    qd, q1 = tuple(QD.T), tuple(Q1.T)
    w, wd, wdd = ref_rates(qd, q1, tuple(Q2.T), tuple(Q3.T))  # arrays over time
    basis3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    M = np.empty((n_rows, 6, 3))
    Nd = np.empty((n_rows, 6, 3))
    for j, b in enumerate(basis3):
        M[:, :, j] = np.array(WT_mul(qd, w, wd, b)).T
        Nd[:, :, j] = np.array(WdotT_mul(qd, q1, w, wd, wdd, b)).T
    Y = np.empty((n_rows, 3, 6))
    for j in range(6):
        th = tuple(1.0 if i == j else 0.0 for i in range(6))
        jw = J_mul(th, w)
        jwd = J_mul(th, wd)
        wjw = cross(w, jw)
        Y[:, :, j] = np.array(PT_mul(qd, (jwd[0] + wjw[0], jwd[1] + wjw[1],
                                          jwd[2] + wjw[2]))).T
    wr = dwr = None
    if mrp:
        pairs = [reference_frame_rates(s) for s in samples]
        wr = np.array([p[0] for p in pairs])
        dwr = np.array([p[1] for p in pairs])
    def columns(A: np.ndarray) -> np.ndarray:  # (n, r, c) -> (n, c, r, 1), contiguous
        return np.ascontiguousarray(A.transpose(0, 2, 1)[..., None])

    return _Reference(QD, columns(np.concatenate([M, Nd], axis=1)), columns(M), columns(Y),
                      wr, dwr)


def _matvec(cols: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Σ_j cols[j] v[j]: a per-stamp matrix (columns (c, r, 1)) times columns v (c, B),
    summed in a fixed order (no BLAS: a column's result never depends on the batch)."""
    out = cols[0] * v[0]
    for j in range(1, len(cols)):
        out += cols[j] * v[j]
    return out


class _Tokens:
    """One LoopExecutive per transport delay, fed command tokens (sample indices)."""

    def __init__(self, period_ns: int, delays: np.ndarray) -> None:
        self.values = sorted({int(d) for d in delays})
        self.col_group = np.searchsorted(np.array(self.values), delays)
        self.segments: list[list[tuple[Any, float]]] = [[] for _ in self.values]
        self.loops = []
        for g, d in enumerate(self.values):
            segs = self.segments[g]
            self.loops.append(LoopExecutive(LoopParams(period_ns=period_ns, delay_samples=d),
                                            self._recorder(segs)))

    @staticmethod
    def _recorder(segs: list[tuple[Any, float]]) -> Callable[[Any, float], None]:
        def step(tau_B: Any, dt_s: float) -> None:
            segs.append((tau_B, dt_s))
        return step

    def sample(self, n: int) -> list[tuple[list[Any], float]]:
        """Command n answers sample n: the pieces of [t_n, t_n+1] as (token per delay
        group, dt [s]); a token is a sample index, or None for the zero torque."""
        for segs in self.segments:
            segs.clear()
        for loop in self.loops:
            loop.sample(n)
        pieces = []
        first = self.segments[0]
        for j, (_tok, dt) in enumerate(first):
            toks = []
            for segs in self.segments:
                tok, dt_g = segs[j]
                if dt_g != dt:  # pragma: no cover - same times for every delay
                    raise RuntimeError("loop executives disagree on the pieces")
                toks.append(None if tok is ZERO_TORQUE_B else int(tok))
            pieces.append((toks, dt))
        return pieces


def _matvec_into(M_cols: Any, x: Any, out: np.ndarray, tmp: np.ndarray) -> None:
    """out = M x on columns (x: three (B,) rows), M given by its three columns: the float
    version's operations in its order, so the same numbers; ``tmp`` is (3, B) scratch."""
    m0, m1, m2 = M_cols
    x0, x1, x2 = x
    np.multiply(m0, x0, out=out)
    np.multiply(m1, x1, out=tmp)
    np.add(out, tmp, out=out)
    np.multiply(m2, x2, out=tmp)
    np.add(out, tmp, out=out)


def _cross_into(a: Any, b: Any, out: np.ndarray, tmp: np.ndarray) -> None:
    """out = a × b on columns (a, b, out: three (B,) rows), in the float version's order;
    ``tmp`` is (B,) scratch."""
    mul, sub = np.multiply, np.subtract
    a0, a1, a2 = a
    b0, b1, b2 = b
    o0, o1, o2 = out
    mul(a1, b2, out=o0)
    mul(a2, b1, out=tmp)
    sub(o0, tmp, out=o0)
    mul(a2, b0, out=o1)
    mul(a0, b2, out=tmp)
    sub(o1, tmp, out=o1)
    mul(a0, b1, out=o2)
    mul(a1, b0, out=tmp)
    sub(o2, tmp, out=o2)


class _Group:
    """One vectorized loop over a group of trials with a common sample grid."""

    def __init__(self, specs: list[TrialSpec], cfgs: list[TrialConfig], controller: str,
                 omega_limit_rad_s: float, mfp: MrpFeedbackParams | None, block: int,
                 record: bool) -> None:
        self.specs = specs
        self.cfgs = cfgs
        self.controller = controller
        self.w_lim2 = omega_limit_rad_s ** 2
        self.mfp = mfp
        self.block = block
        self.record = record

    # -- the plant --------------------------------------------------------------------
    def _rhs(self, Y: np.ndarray, U: np.ndarray, out: np.ndarray) -> None:
        """sim_plant.plant's float RK4 right-hand side on columns: the same operations in
        the same order (so the same numbers), written into preallocated buffers."""
        mul, add, sub = np.multiply, np.add, np.subtract
        S = Y[0:3]
        W = Y[3:6]
        ss, a, d, t1 = self.sc
        T3, C3, H3, R3 = self.t3
        mul(S, S, out=T3)
        add(T3[0], T3[1], out=ss)
        add(ss, T3[2], out=ss)  # ss = s0 s0 + s1 s1 + s2 s2
        sub(1.0, ss, out=a)
        mul(a, 0.25, out=a)  # a = 0.25 (1 − ss)
        mul(S, W, out=T3)
        add(T3[0], T3[1], out=d)
        add(d, T3[2], out=d)
        mul(d, 0.5, out=d)  # d = 0.5 (s·w)
        _matvec_into(self.Jc, W, H3, T3)  # h = J w
        _cross_into(W, H3, R3, t1)
        sub(U, R3, out=R3)  # r = u − w × h
        _cross_into(S, W, C3, t1)
        mul(C3, 0.5, out=C3)
        sd = out[0:3]
        mul(a, W, out=sd)
        add(sd, C3, out=sd)
        mul(d, S, out=T3)
        add(sd, T3, out=sd)  # σ̇ = a w + 0.5 σ × w + d σ
        _matvec_into(self.Kc, R3, out[3:6], T3)  # ω̇ = J⁻¹ r

    def _rk4(self, U: np.ndarray, dt_s: float) -> None:
        """One plant step over dt_s [s] with the torques U (3, B) held (RigidBodyPlant.step)."""
        X, K1, K2, K3, K4, Y = self.X, self.K1, self.K2, self.K3, self.K4, self.Yb
        n = self.substeps
        h = dt_s / n
        hh = 0.5 * h
        h6 = h / 6.0
        sw = self.switches
        sw[:] = 0
        S = X[0:3]
        for _ in range(n):
            self._rhs(X, U, K1)
            np.multiply(K1, hh, out=Y)
            Y += X
            self._rhs(Y, U, K2)
            np.multiply(K2, hh, out=Y)
            Y += X
            self._rhs(Y, U, K3)
            np.multiply(K3, h, out=Y)
            Y += X
            self._rhs(Y, U, K4)
            np.add(K2, K3, out=Y)
            Y *= 2.0
            np.add(K1, Y, out=Y)
            Y += K4
            Y *= h6
            X += Y
            s0, s1, s2 = S
            ss = s0 * s0 + s1 * s1 + s2 * s2
            m = ss > 1.0
            if m.any():
                S[:, m] = -S[:, m] / ss[m]
                sw += m
        odd = (sw & 1).astype(bool)
        if odd.any():
            self.cont_flip ^= odd

    def _publish(self, n: int) -> np.ndarray:
        """The measurement of sample n (3, B): continuous set plus noise."""
        S = self.X[0:3]
        pub = S.copy()
        if self.cont_flip.any():
            f = self.cont_flip
            ss = S[0, f] * S[0, f] + S[1, f] * S[1, f] + S[2, f] * S[2, f]
            with np.errstate(divide="ignore", invalid="ignore"):
                pub[:, f] = np.where(ss == 0.0, np.inf, -S[:, f] / ss)
        if self.noisy is not None:
            r = n % self.block
            if r == 0:
                self._fill_noise(self.noise_buf, self.noise_rngs, self.noise_std)
            pub += self.noise_buf[r]  # zero in the columns without noise
        return pub

    def _fill_noise(self, buf: np.ndarray, rngs: list[np.random.Generator | None],
                    std: np.ndarray) -> None:
        """The next block of draws: rng.normal(0, std, 3) per sample, per column (a column
        without a generator stays zero)."""
        for j, rng in enumerate(rngs):
            if rng is not None:
                buf[:, :, j] = rng.normal(0.0, std[j], (self.block, 3))

    def _true_sigma(self) -> np.ndarray:
        S = self.X[0:3]
        out = S.copy()
        f = self.cont_flip
        if f.any():
            ss = S[0, f] * S[0, f] + S[1, f] * S[1, f] + S[2, f] * S[2, f]
            out[:, f] = -S[:, f] / ss
        return out

    # -- the loop ---------------------------------------------------------------------
    def run(self) -> list[TrialResult | None]:
        specs, cfgs = self.specs, self.cfgs
        B = len(specs)
        c0 = cfgs[0]
        N = c0.n_last
        rows = N + 1
        period_ns = c0.period_ns
        h_s = period_ns * 1e-9
        self.substeps = c0.plant.substeps
        mrp = self.controller == "mrp_feedback"
        ref = _reference(c0, rows, mrp)
        # plant
        J = np.array([c.plant.body.J_B for c in cfgs])  # (B, 3, 3)
        Ji = np.array([c.plant.body.J_inv for c in cfgs])
        self.Jc = np.array(_inertia_columns(J))
        self.Kc = np.array(_inertia_columns(Ji))
        X = self.X = np.empty((6, B))
        self.K1, self.K2, self.K3, self.K4, self.Yb = (np.empty((6, B)) for _ in range(5))
        self.sc = np.empty((4, B))  # rhs scratch rows
        self.t3 = np.empty((4, 3, B))  # rhs scratch vectors
        self.switches = np.zeros(B, dtype=np.int64)
        s0 = np.array([c.plant.sigma0 for c in cfgs]).T
        ss0 = (s0 * s0).sum(axis=0)
        self.cont_flip = ss0 > 1.0
        with np.errstate(divide="ignore", invalid="ignore"):
            X[0:3] = np.where(self.cont_flip, -s0 / ss0, s0)
        X[3:6] = np.array([c.plant.omega0 for c in cfgs]).T
        plim = np.array([c.plant.torque_limit_N_m or np.inf for c in cfgs])
        plim = plim if np.isfinite(plim).any() else None
        std = np.array([c.plant.noise_std for c in cfgs])
        noisy = std > 0.0
        self.noisy = noisy if noisy.any() else None
        if self.noisy is not None:  # one generator per noisy column, as RigidBodyPlant's
            self.noise_std = std
            self.noise_rngs = [np.random.default_rng(int(c.plant.noise_seed)) if nz else None
                               for c, nz in zip(cfgs, noisy, strict=True)]
            self.noise_buf = np.zeros((self.block, 3, B))
        # controller
        cp = [c.controller for c in cfgs]
        k = np.array([p.k for p in cp])
        a_f = k + 1.0
        b_f = k * k + 1.0
        coeffs = foh_coefficients if c0.controller.discretization == "foh" else zoh_coefficients
        trap = c0.controller.integration == "trapezoid"
        phi = np.empty(B)
        bp = np.empty(B)
        bc = np.empty(B)
        for j in range(B):
            phi[j], bp[j], bc[j] = coeffs(float(a_f[j]), h_s)
        bp *= b_f
        bc *= b_f
        gam = np.array([p.gamma for p in cp]).T  # (6, B)
        if self.controller == "known_inertia":
            theta0 = np.array([theta_from_inertia(c.plant.body.J_B) for c in cfgs]).T
        else:
            theta0 = np.array([p.theta_hat0 for p in cp]).T
        clim = np.array([p.torque_limit_N_m or np.inf for p in cp])
        clim = clim if np.isfinite(clim).any() else None
        max2 = np.array([c.max_attitude_norm ** 2 for c in cfgs])
        if mrp:
            mf = self.mfp
            assert mf is not None
            if mf.inertia_B is not None:
                Ic = np.array(_inertia_columns(np.broadcast_to(
                    np.asarray(mf.inertia_B).reshape(3, 3), (B, 3, 3))))
                theta_mrp = np.repeat(theta_from_inertia(
                    np.asarray(mf.inertia_B).reshape(3, 3))[:, None], B, axis=1)
            else:
                Ic = self.Jc
                theta_mrp = np.array([theta_from_inertia(c.plant.body.J_B) for c in cfgs]).T
            int_sigma = np.zeros((3, B))
            bias = np.array(mf.gyro_bias_rad_s)[:, None]
            known = np.array(mf.known_torque_B)[:, None]
            gyro = mf.gyro_noise_std_rad_s > 0
            if gyro:
                gyro_rngs = [gyro_rng(s) for s in specs]
                gyro_buf = np.empty((self.block, 3, B))
                gstd = np.full(B, mf.gyro_noise_std_rad_s)
        # loop rules
        delays = np.array([c.delay_samples for c in cfgs])
        tokens = _Tokens(period_ns, delays)
        L = int(delays.max()) + 1
        hist = np.zeros((3, L + 1, B))  # command ring; slot L stays zero
        cols = np.arange(B)
        single = len(tokens.values) == 1
        # state
        e_prev = np.zeros((3, B))
        p = np.zeros((3, B))
        q_last = np.zeros((3, B))
        I1 = np.zeros((6, B))
        I2 = np.zeros((6, B))
        g1p = np.zeros((6, B))
        g2p = np.zeros((6, B))
        c_th = np.zeros((6, B))
        theta = theta0.copy()
        alive = np.ones(B, dtype=bool)
        theta_stop = np.zeros((6, B))
        fallback = np.zeros(B, dtype=bool)
        diverged = np.zeros(B, dtype=bool)
        stop = np.full(B, N, dtype=np.int64)  # the last sample each trial flies
        acc = ErrorMetrics(B)
        blk = self.block
        t_all = (np.arange(rows, dtype=np.int64) * period_ns) * 1e-9
        e_blk = np.zeros((blk, B))
        tau_blk = np.zeros((blk, B))
        stamps = np.arange(rows, dtype=np.int64) * period_ns
        marks = np.searchsorted(stamps, np.arange(int(stamps[-1] // 1_000_000_000) + 1,
                                                  dtype=np.int64) * 1_000_000_000)
        mark_of = {int(m): i for i, m in enumerate(marks) if m < rows}
        e_1hz = np.full((len(mark_of), B), np.nan)  # |e| at the first sample of each second
        rec: dict[str, np.ndarray] = {}
        if self.record:
            rec = {name: np.full((rows, m, B), np.nan) for name, m in
                   (("e", 3), ("tau_B", 3), ("theta_hat", 6), ("sigma_BN", 3),
                    ("omega_BN_B", 3))}
        q = self._publish(0)
        with np.errstate(all="ignore"):
            for n in range(rows):
                qd = ref.qd[n]
                # -- input stage (AdaptiveController.step) and the node's input rule -----
                ss = q[0] * q[0] + q[1] * q[1] + q[2] * q[2]
                bad = ~(ss <= max2) & alive
                if bad.any():
                    fallback |= bad
                    alive &= ~bad
                rq = qd[:, None] if (n == 0 or mrp) else q_last  # mrp: nearer q_d
                sh = 2.0 * (q[0] * rq[0] + q[1] * rq[1] + q[2] * rq[2]) < ss - 1.0
                if sh.any():
                    sh &= ss < np.inf
                    qv = np.where(sh, -q / ss, q)
                else:
                    qv = q
                e = qd[:, None] - qv
                if mrp:
                    tau = self._mrp_step(n, ref, q, qd, h_s, Ic, int_sigma, bias, known,
                                         gyro_buf if gyro else None,
                                         gyro_rngs if gyro else None,
                                         gstd if gyro else None)
                    th_now = theta_mrp
                else:
                    # -- filter (eqs. 18-19) ------------------------------------------
                    p = k * e if n == 0 else phi * p + bp * e_prev + bc * e
                    ef = p - k * e
                    if self.controller == "paper":
                        wte_g2 = _matvec(ref.MNc[n], e)
                        wte = wte_g2[:6]
                        g2 = wte_g2[6:]
                        g1 = _matvec(ref.Mc[n], e + ef)
                        if n == 0:
                            c_th = theta0 - gam * wte
                            theta = theta0.copy()
                        else:
                            if trap:
                                I1 += (0.5 * h_s) * (g1p + g1)
                                I2 += (0.5 * h_s) * (g2p + g2)
                            else:
                                I1 += h_s * g1p
                                I2 += h_s * g2p
                            theta = gam * (I1 + wte - I2) + c_th
                        g1p = g1
                        g2p = g2
                    wth = _matvec(ref.Yc[n], theta)
                    v = wth - k * ef + e
                    s_q = qv[0] * qv[0] + qv[1] * qv[1] + qv[2] * qv[2]
                    a_q = 0.25 * (1.0 - s_q)
                    d_q = 0.5 * (qv[0] * v[0] + qv[1] * v[1] + qv[2] * v[2])
                    tau = np.empty((3, B))
                    tau[0] = a_q * v[0] - 0.5 * (qv[1] * v[2] - qv[2] * v[1]) + d_q * qv[0]
                    tau[1] = a_q * v[1] - 0.5 * (qv[2] * v[0] - qv[0] * v[2]) + d_q * qv[1]
                    tau[2] = a_q * v[2] - 0.5 * (qv[0] * v[1] - qv[1] * v[0]) + d_q * qv[2]
                    if clim is not None:
                        np.clip(tau, -clim, clim, out=tau)
                    th_now = theta
                e_prev = e
                q_last = qv
                en = np.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
                tn = np.sqrt(tau[0] * tau[0] + tau[1] * tau[1] + tau[2] * tau[2])
                r = n % blk
                e_blk[r] = en
                tau_blk[r] = tn
                mi = mark_of.get(n)
                if mi is not None:
                    e_1hz[mi] = en
                if self.record:
                    rec["e"][n] = e
                    rec["tau_B"][n] = tau
                    rec["theta_hat"][n] = th_now
                    rec["sigma_BN"][n] = self._true_sigma()
                    rec["omega_BN_B"][n] = X[3:6]
                # -- outcome checks ---------------------------------------------------
                W = X[3:6]
                w2 = W[0] * W[0] + W[1] * W[1] + W[2] * W[2]
                fin = np.isfinite(tn)
                if mrp:
                    div = ~((w2 <= self.w_lim2) & fin) & alive
                else:
                    nf = ~fin & alive
                    if nf.any():  # the core would reject it: leave it to the scalar loop
                        fallback |= nf
                        alive &= ~nf
                    div = ~(w2 <= self.w_lim2) & alive
                if div.any():
                    diverged |= div
                    stop[div] = n
                    alive &= ~div
                    theta_stop[:, div] = th_now[:, div]  # θ̂ as the trial stopped
                dead = ~alive
                if dead.any():  # keep stopped columns finite and quiet
                    X[:, dead] = 0.0
                    tau[:, dead] = 0.0
                    p[:, dead] = 0.0
                    e_prev[:, dead] = 0.0
                    if not mrp and self.controller == "paper":
                        I1[:, dead] = 0.0
                        I2[:, dead] = 0.0
                        g1p[:, dead] = 0.0
                        g2p[:, dead] = 0.0
                        c_th[:, dead] = theta0[:, dead]
                    if mrp:
                        int_sigma[:, dead] = 0.0
                last = n == N or not alive.any()
                if r == blk - 1 or last:
                    b0 = n - r
                    rows_b = np.clip(stop - b0 + 1, 0, r + 1)
                    acc.update(t_all[b0:n + 1], e_blk[:r + 1], tau_blk[:r + 1], rows_b)
                if last:
                    break
                # -- loop rules and plant ---------------------------------------------
                hist[:, n % L, :] = tau
                for toks, dt in tokens.sample(n):
                    if single:
                        tk = toks[0]
                        U = hist[:, L, :] if tk is None else hist[:, tk % L, :]
                    else:
                        slot = np.array([L if tk is None else tk % L for tk in toks])
                        U = hist[:, slot[tokens.col_group], cols]
                    if plim is not None:
                        U = np.clip(U, -plim, plim)
                    self._rk4(np.ascontiguousarray(U), dt)
                q = self._publish(n + 1)
        # -- results -----------------------------------------------------------------
        res = acc.result()
        out: list[TrialResult | None] = []
        for j in range(B):
            if fallback[j]:
                out.append(None)
                continue
            n_run = int(stop[j]) + 1
            metrics: dict[str, Any] = {}
            for name, arr in res.items():
                x = float(arr[j])
                metrics[name] = None if (name.startswith("time_e_below") and np.isnan(x)) \
                    else x
            th = theta_stop[:, j] if diverged[j] else (theta_mrp[:, j] if mrp else theta[:, j])
            metrics.update(theta_hat_final=theta_dict(th), filter_restarts=0, rejections=0,
                           samples=n_run, t_end_s=float(t_all[n_run - 1]))
            r_j = TrialResult(specs[j].index, self.controller,
                              "diverged" if diverged[j] else "ok", metrics,
                              [float(x) for x in e_1hz[marks[:len(mark_of)] <= stop[j], j]])
            if self.record:
                r_j.series = {"t_s": t_all[:n_run].copy(),
                              **{name: a[:n_run, :, j].copy() for name, a in rec.items()}}
            out.append(r_j)
        return out

    def _mrp_step(self, n: int, ref: _Reference, sigma: np.ndarray, qd: np.ndarray,
                  h_s: float, Ic: np.ndarray, int_sigma: np.ndarray, bias: np.ndarray,
                  known: np.ndarray, gyro_buf: np.ndarray | None,
                  gyro_rngs: list[np.random.Generator] | None,
                  gstd: np.ndarray | None) -> np.ndarray:
        """baselines.MrpFeedback.step on columns; updates int_sigma in place."""
        mf = self.mfp
        assert mf is not None and ref.w_RN_N is not None and ref.dw_RN_N is not None
        omega = self.X[3:6] + bias
        if gyro_buf is not None:
            r = n % self.block
            if r == 0:
                self._fill_noise(gyro_buf, gyro_rngs, gstd)  # type: ignore[arg-type]
            omega = omega + gyro_buf[r]
        dt = 0.0 if n == 0 else h_s
        # subMRP(σ_BN, σ_RN)
        s1 = sigma
        q2 = qd[:, None]
        q2q2 = float(qd @ qd)
        s1s1 = s1[0] * s1[0] + s1[1] * s1[1] + s1[2] * s1[2]
        s1q2 = s1[0] * qd[0] + s1[1] * qd[1] + s1[2] * qd[2]
        det = 1.0 + s1s1 * q2q2 + 2.0 * s1q2
        m = np.abs(det) < 0.1
        if m.any():
            s1 = np.where(m, -s1 / s1s1, s1)
            s1s1 = s1[0] * s1[0] + s1[1] * s1[1] + s1[2] * s1[2]
            s1q2 = s1[0] * qd[0] + s1[1] * qd[1] + s1[2] * qd[2]
            det = 1.0 + s1s1 * q2q2 + 2.0 * s1q2
        sBR = 2.0 * _cross(s1, q2) + (1.0 - q2q2) * s1 - (1.0 - s1s1) * q2
        sBR = sBR / det
        mag = sBR[0] * sBR[0] + sBR[1] * sBR[1] + sBR[2] * sBR[2]
        big = mag > 1.0
        if big.any():
            sBR = np.where(big, -sBR / mag, sBR)
        # [BN] v for the reference rates (MRP DCM: v + (8 S²v − 4(1−s) S v)/(1+s)²)
        s = sigma[0] * sigma[0] + sigma[1] * sigma[1] + sigma[2] * sigma[2]
        den = (1.0 + s) * (1.0 + s)

        def bn(v: np.ndarray) -> np.ndarray:
            vv = v[:, None]
            sv = _cross(sigma, vv)
            s2v = _cross(sigma, sv)
            return vv + (8.0 * s2v - 4.0 * (1.0 - s) * sv) / den

        w_RN_B = bn(ref.w_RN_N[n])
        dw_RN_B = bn(ref.dw_RN_N[n])
        w_BR = omega - w_RN_B

        def Imul(v: np.ndarray) -> np.ndarray:
            return Ic[0] * v[0] + Ic[1] * v[1] + Ic[2] * v[2]

        K, P, Ki = mf.K, mf.P, mf.Ki
        z = np.zeros_like(sigma)
        if Ki > 0:
            int_sigma += (K * dt) * sBR
            np.clip(int_sigma, -mf.integral_limit, mf.integral_limit, out=int_sigma)
            z = int_sigma + Imul(w_BR)
        Lr = K * sBR + P * w_BR + P * (Ki * z)
        Lr = Lr - _cross(w_RN_B + Ki * z, Imul(omega))
        Lr = Lr + Imul(_cross(omega, w_RN_B) - dw_RN_B)
        Lr = Lr + known
        return -Lr


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Column-wise a × b of (3, B) arrays (either may broadcast from (3, 1))."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])
