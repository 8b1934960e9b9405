"""The control laws as kernels: the one source of every equation a controller computes.

Plain functions of floats, ints, bools and tuples (``attitude_common.kernel``): the
controller node and the scalar loop run them as Python through the one host
(``attitude_ctrl.laws.HostedController``: ``PaperLaw``, ``MrpFeedbackLaw``), and the compiled
campaign engine (``attitude_campaign.engine_kernel``) compiles this very source. Nothing here
imports numpy.

**The paper's law** (``paper_update``; equations and discretization in
``attitude_ctrl.controller``'s docstring and ``docs/algorithms.md``): the FOH or ZOH filter,
the trapezoid or rectangle integrals of eq. 30, the eq. 29 torque and the filter restart
after a gap. The input stage (either MRP set, the rejections) and the output stage (refusal,
the torque limit) are the host's, as for every law (``host_kernels``).

State (``PaperState``, a tuple; its fields are ``PAPER_STATE`` in order, read through the
``ST_*`` index constants made from that list): started, the stamp of the last accepted
sample [ns], e [-], p, e_f, W_dᵀ(e + e_f) and Ẇ_dᵀe at the last sample, I1 and I2 (the two
integrals of eq. 30), the constant c [kg·m²], θ̂ [kg·m²], the filter-coefficient cache
(interval [ns], Φ, β_prev, β_cur). The host keeps what every law shares (the last q and its
set, the torque after the limit: ``host_kernels``).

Parameters (``PaperParams``, fields ``PAPER_PARAMS``, constants ``P_*``): k, a = k + 1,
b = k² + 1, Γ diagonal, θ̂(0) [kg·m²], FOH (else ZOH), trapezoid (else rectangle),
max_step [ns], adaptation on. ``known_inertia`` and ``nominal_inertia`` are this law with
adaptation off (θ̂ held at θ̂(0): the true or the nominal inertia; ``attitude_ctrl.
registry``).

**mrp_feedback** (``reference_rates_N`` + ``att_tracking_error`` + ``mrp_feedback_law``):
Basilisk's
``attTrackingError`` (no R0R offset) and ``mrpFeedback`` (``controlLawType`` 0, no reaction
wheels), ``attitude_ctrl.mrp_feedback`` says from where and how it is checked against
Basilisk itself.
"""

from __future__ import annotations

import math

from attitude_common.kernel import kernel
from attitude_ctrl._vec3 import J_mul, PT_mul, TT_mul, WdotT_mul, WT_mul, cross, ref_rates

__all__ = [
    "CODE_BAD_MEAS",
    "CODE_BAD_OUT",
    "CODE_BAD_REF",
    "CODE_INITIALIZED",
    "CODE_OK",
    "CODE_OUT_OF_RANGE",
    "CODE_PASS",
    "CODE_RESTARTED",
    "CODE_SOURCE_STALE",
    "CODE_STALE",
    "PAPER_PARAMS",
    "PAPER_STATE",
    "att_tracking_error",
    "check_measurement",
    "eq29_torque",
    "foh_coefficients",
    "mrp_dcm_mul",
    "mrp_feedback_law",
    "mrp_feedback_state0",
    "nearer_set",
    "paper_estimate",
    "paper_gap_ns",
    "paper_signals",
    "paper_state0",
    "paper_update",
    "paper_update_rates",
    "reference_rates_N",
    "reference_rates_N_of",
    "sub_mrp",
    "zoh_coefficients",
]

# status codes: indices into attitude_ctrl.controller.STATUS_VALUES
CODE_PASS = -1  #: check_measurement: the sample may be stepped
CODE_INITIALIZED = 1
CODE_OK = 2
CODE_RESTARTED = 3
CODE_BAD_MEAS = 4
CODE_BAD_REF = 5
CODE_STALE = 6
CODE_BAD_OUT = 7
CODE_OUT_OF_RANGE = 8
CODE_SOURCE_STALE = 9

_ZERO3 = (0.0, 0.0, 0.0)
_ZERO6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
_INF = math.inf

#: the fields of the paper law's state tuple, in order (module docstring)
PAPER_STATE = ("started", "stamp_ns", "e", "p", "e_f", "g1", "g2", "I1", "I2", "c",
               "theta_hat", "coef")
(ST_STARTED, ST_STAMP, ST_E, ST_P, ST_EF, ST_G1, ST_G2, ST_I1, ST_I2, ST_C, ST_THETA,
 ST_COEF) = range(len(PAPER_STATE))
#: the fields of the paper law's parameter tuple, in order (module docstring)
PAPER_PARAMS = ("k", "a", "b", "gamma", "theta_hat0", "foh", "trapezoid", "max_step_ns",
                "adapt")
(P_K, P_A, P_B, P_GAMMA, P_THETA0, P_FOH, P_TRAPEZOID, P_MAX_STEP_NS,
 P_ADAPT) = range(len(PAPER_PARAMS))


@kernel
def foh_coefficients(a: float, h_s: float) -> tuple[float, float, float]:
    """Ramp-invariant discretization of ẋ = −a x + u over h_s with u linear in time.

    Parameters
    ----------
    a : float
        Pole of the filter [1/s], > 0 (the controller's a = k + 1).
    h_s : float
        Sample interval [s], > 0.

    Returns
    -------
    tuple of float
        (Φ [-], β_prev [s], β_cur [s]) with x_n = Φ x_{n−1} + β_prev u_{n−1} + β_cur u_n.
    """
    x = a * h_s
    phi = math.exp(-x)
    if x < 1e-4:  # series: avoid cancellation in 1 − Φ(1 + x)
        g = x * (0.5 - x * (1.0 / 3.0 - x * (0.125 - x / 30.0)))  # (1 − Φ(1+x))/x
        c0 = h_s * (1.0 - x * (0.5 - x * (1.0 / 6.0 - x / 24.0)))  # (1 − Φ)/a
    else:
        g = (-math.expm1(-x) - x * phi) / x
        c0 = -math.expm1(-x) / a
    b_prev = g / a
    return phi, b_prev, c0 - b_prev


@kernel
def zoh_coefficients(a: float, h_s: float) -> tuple[float, float, float]:
    """Step-invariant (zero-order-hold on the previous input) version of foh_coefficients.

    Parameters
    ----------
    a : float
        Pole of the filter [1/s], > 0.
    h_s : float
        Sample interval [s], > 0.

    Returns
    -------
    tuple of float
        (Φ [-], β_prev [s], 0.0): x_n = Φ x_{n−1} + β_prev u_{n−1}.
    """
    x = a * h_s
    return math.exp(-x), -math.expm1(-x) / a, 0.0


@kernel
def nearer_set(q: tuple[float, float, float], r: tuple[float, float, float]
               ) -> tuple[tuple[float, float, float], bool]:
    """Of the MRP ``q`` and its shadow set −q/|q|², the one nearer ``r`` (the input stage).

    The plain statement of the rule is ``attitude_common.mrp.nearer_mrp_set``; this is its
    closed form: the shadow is nearer r iff 2 q·r < |q|² − 1 (q = 0 and a |q|² that
    overflows keep q).

    Parameters
    ----------
    q : tuple of 3 floats
        Measured MRP σ_BN [-], either set.
    r : tuple of 3 floats
        The reference point [-]: the last accepted q, or q_d.

    Returns
    -------
    (tuple of 3 floats, bool)
        The chosen set [-] and whether it is the shadow.
    """
    q0, q1, q2 = q
    ss = q0 * q0 + q1 * q1 + q2 * q2
    shadowed = 2.0 * (q0 * r[0] + q1 * r[1] + q2 * r[2]) < ss - 1.0 and ss < _INF
    if shadowed:
        return (-q0 / ss, -q1 / ss, -q2 / ss), True
    return (q0, q1, q2), False


@kernel
def check_measurement(started: bool, last_stamp_ns: int, max_norm2: float, stamp_ns: int,
                      q: tuple[float, float, float], stale: bool) -> int:
    """The input rule: the rejection code of a measurement, or CODE_PASS.

    Order (it decides which counter a doubly bad sample lands in): non-finite, |q| above
    max_attitude_norm, stamp not after the last accepted one, marked stale by its source.

    Parameters
    ----------
    started : bool
        A sample was accepted since the reset.
    last_stamp_ns : int
        Stamp of the last accepted sample [ns].
    max_norm2 : float
        max_attitude_norm² [-] (inf: no bound).
    stamp_ns : int
        Stamp of this sample [ns].
    q : tuple of 3 floats
        Measured MRP [-].
    stale : bool
        The source marked the sample stale.

    Returns
    -------
    int
        CODE_BAD_MEAS, CODE_OUT_OF_RANGE, CODE_STALE, CODE_SOURCE_STALE or CODE_PASS.
    """
    if not math.isfinite(q[0] + q[1] + q[2]):
        return CODE_BAD_MEAS
    if q[0] * q[0] + q[1] * q[1] + q[2] * q[2] > max_norm2:
        return CODE_OUT_OF_RANGE
    if started and stamp_ns <= last_stamp_ns:
        return CODE_STALE
    if stale:
        return CODE_SOURCE_STALE
    return CODE_PASS


@kernel
def paper_state0(theta_hat0: tuple[float, float, float, float, float, float]) -> tuple:
    """The never-started state of the paper's law (``PAPER_STATE``; θ̂ = θ̂(0) [kg·m²])."""
    return (False, 0, _ZERO3, _ZERO3, _ZERO3, _ZERO6, _ZERO6, _ZERO6, _ZERO6, _ZERO6,
            theta_hat0, (-1, 0.0, 0.0, 0.0))


@kernel
def _axpy6(x: tuple, a: float, y: tuple, z: tuple) -> tuple:
    """x + a (y + z) for 6-tuples (one trapezoid / rectangle step of an integral)."""
    return (
        x[0] + a * (y[0] + z[0]),
        x[1] + a * (y[1] + z[1]),
        x[2] + a * (y[2] + z[2]),
        x[3] + a * (y[3] + z[3]),
        x[4] + a * (y[4] + z[4]),
        x[5] + a * (y[5] + z[5]),
    )


@kernel
def _theta6(g: tuple, i1: tuple, wte: tuple, i2: tuple, c: tuple) -> tuple:
    """θ̂ = Γ (I1 + W_dᵀe − I2) + c (eq. 30 with the initial-estimate constant)."""
    return (
        g[0] * (i1[0] + wte[0] - i2[0]) + c[0],
        g[1] * (i1[1] + wte[1] - i2[1]) + c[1],
        g[2] * (i1[2] + wte[2] - i2[2]) + c[2],
        g[3] * (i1[3] + wte[3] - i2[3]) + c[3],
        g[4] * (i1[4] + wte[4] - i2[4]) + c[4],
        g[5] * (i1[5] + wte[5] - i2[5]) + c[5],
    )


@kernel
def _anchor6(theta: tuple, gam: tuple, wte: tuple) -> tuple:
    """c = θ̂ − Γ W_dᵀe: the constant that makes eq. 30 start (or go on) at θ̂ [kg·m²]."""
    return (theta[0] - gam[0] * wte[0], theta[1] - gam[1] * wte[1],
            theta[2] - gam[2] * wte[2], theta[3] - gam[3] * wte[3],
            theta[4] - gam[4] * wte[4], theta[5] - gam[5] * wte[5])


@kernel
def eq29_torque(theta: tuple, k: float, qd: tuple, qv: tuple, w: tuple, wd: tuple, e: tuple,
                ef: tuple) -> tuple[float, float, float]:
    """Eq. 29, τ = Tᵀ(q)[W_d θ̂ − k e_f + e] with W_d θ̂ = Pᵀ(q_d)[Ĵω̇_d + ω_d×Ĵω_d] [N·m]
    (before the host's per-axis limit)."""
    jw = J_mul(theta, w)
    jwd = J_mul(theta, wd)
    wjw = cross(w, jw)
    wth = PT_mul(qd, (jwd[0] + wjw[0], jwd[1] + wjw[1], jwd[2] + wjw[2]))
    return TT_mul(qv, (wth[0] - k * ef[0] + e[0], wth[1] - k * ef[1] + e[1],
                       wth[2] - k * ef[2] + e[2]))


@kernel
def paper_update(st: tuple, prm: tuple, stamp_ns: int, q: tuple, r0: tuple, r1: tuple,
                 r2: tuple, r3: tuple) -> tuple[tuple, tuple[float, float, float]]:
    """One accepted sample of the paper's law: ``paper_update_rates`` with the desired rates
    ω_d, ω̇_d, ω̈_d of ``ref_rates`` taken from this sample's reference (a pure function of
    it: an engine whose reference is a table computes them once per row and calls
    ``paper_update_rates``, with the same numbers). The law's ``update`` (``KernelLaw``)."""
    w, wd, wdd = ref_rates(r0, r1, r2, r3)
    return paper_update_rates(st, prm, stamp_ns, q, r0, r1, r2, r3, w, wd, wdd)


@kernel
# long-function: the paper's sampled law (eqs. 18-20, 30, 29) in the order its docstring and
# docs/algorithms.md number it, so the equations read top to bottom; its pieces that stand
# alone are kernels already (foh_coefficients, eq29_torque, _theta6)
def paper_update_rates(st: tuple, prm: tuple, stamp_ns: int, q: tuple, r0: tuple, r1: tuple,  # noqa: PLR0915  the paper's law in its equations' order
                       r2: tuple, r3: tuple, w: tuple, wd: tuple, wdd: tuple
                       ) -> tuple[tuple, tuple[float, float, float]]:
    """One accepted sample of the paper's sampled law (module docstring: ``st``, ``prm``),
    the desired rates given.

    The host (``attitude_ctrl.host_kernels``) has refused what its input stage refuses and
    chosen the MRP set ``q``; a gap longer than max_step (``prm[P_MAX_STEP_NS]``) restarts
    the filter here (p = k e, θ̂ kept) as the host's input stage restarts its set choice.

    Parameters
    ----------
    st : PaperState
        The state after the last accepted sample.
    prm : PaperParams
        Gains and options.
    stamp_ns : int
        Stamp of the sample [ns], after the last accepted one.
    q : 3 floats
        σ_BN [-], the set the host chose (continuous).
    r0, r1, r2, r3 : 3 floats each
        q_d [-], q̇_d [1/s], q̈_d [1/s²], q⃛_d [1/s³] at ``stamp_ns`` (finite).
    w, wd, wdd : 3 floats each
        ω_d [rad/s], ω̇_d [rad/s²], ω̈_d [rad/s³] of ``ref_rates(r0, r1, r2, r3)``.

    Returns
    -------
    (PaperState, 3 floats)
        The new state and τ_B [N·m]; a NaN torque when θ̂, p or τ is not finite (the host
        then refuses the sample and keeps the old state).
    """
    started = st[ST_STARTED]
    k = prm[P_K]
    gam = prm[P_GAMMA]
    qd = r0
    qd1 = r1
    dt_ns = stamp_ns - st[ST_STAMP]
    first = not started
    restart = started and dt_ns > prm[P_MAX_STEP_NS]
    qv = q
    e = (qd[0] - qv[0], qd[1] - qv[1], qd[2] - qv[2])
    # filter (eqs. 18-19); the coefficients are cached for a repeated interval
    hc = st[ST_COEF]
    if first or restart:
        p = (k * e[0], k * e[1], k * e[2])
        h = 0.0
    else:
        h = dt_ns * 1e-9
        if hc[0] != dt_ns:
            if prm[P_FOH]:
                phi, bp, bc = foh_coefficients(prm[P_A], h)
            else:
                phi, bp, bc = zoh_coefficients(prm[P_A], h)
            hc = (dt_ns, phi, bp, bc)
        b = prm[P_B]
        phi = hc[1]
        bp = hc[2] * b
        bc = hc[3] * b
        ep = st[ST_E]
        pp = st[ST_P]
        p = (phi * pp[0] + bp * ep[0] + bc * e[0], phi * pp[1] + bp * ep[1] + bc * e[1],
             phi * pp[2] + bp * ep[2] + bc * e[2])
    ef = (p[0] - k * e[0], p[1] - k * e[1], p[2] - k * e[2])
    if prm[P_ADAPT]:
        # regressor products (W_d, Ẇ_d from the reference only)
        g1 = WT_mul(qd, w, wd, (e[0] + ef[0], e[1] + ef[1], e[2] + ef[2]))
        wte = WT_mul(qd, w, wd, e)
        g2 = WdotT_mul(qd, qd1, w, wd, wdd, e)
        # eq. 30: the integrals over h, the constant and θ̂
        if first:
            I1 = _ZERO6
            I2 = _ZERO6
            c = _anchor6(prm[P_THETA0], gam, wte)
            theta = prm[P_THETA0]
        elif restart:  # keep θ̂ continuous: re-anchor the constant, integrals restart at 0
            I1 = _ZERO6
            I2 = _ZERO6
            c = _anchor6(st[ST_THETA], gam, wte)
            theta = _theta6(gam, I1, wte, I2, c)
        else:
            c = st[ST_C]
            if prm[P_TRAPEZOID]:
                I1 = _axpy6(st[ST_I1], 0.5 * h, st[ST_G1], g1)
                I2 = _axpy6(st[ST_I2], 0.5 * h, st[ST_G2], g2)
            else:
                I1 = _axpy6(st[ST_I1], h, st[ST_G1], _ZERO6)
                I2 = _axpy6(st[ST_I2], h, st[ST_G2], _ZERO6)
            theta = _theta6(gam, I1, wte, I2, c)
    else:  # adaptation off: θ̂ stays θ̂(0), eq. 30 is not computed
        g1 = _ZERO6
        g2 = _ZERO6
        I1 = _ZERO6
        I2 = _ZERO6
        c = _ZERO6
        theta = prm[P_THETA0]
    tau = eq29_torque(theta, k, qd, qv, w, wd, e, ef)
    if not (math.isfinite(theta[0] + theta[1] + theta[2] + theta[3] + theta[4] + theta[5])
            and math.isfinite(tau[0] + tau[1] + tau[2])
            and math.isfinite(p[0] + p[1] + p[2])):
        return st, (math.nan, math.nan, math.nan)
    return (True, stamp_ns, e, p, ef, g1, g2, I1, I2, c, theta, hc), tau


@kernel
def paper_estimate(st: tuple) -> tuple:
    """θ̂ of the paper's state [kg·m²] (J11 J22 J33 J12 J13 J23)."""
    return st[ST_THETA]


@kernel
def paper_signals(st: tuple) -> tuple:
    """(e_f, p) of the paper's state: the synthesized velocity error and the filter state."""
    return st[ST_EF], st[ST_P]


@kernel
def paper_gap_ns(prm: tuple) -> int:
    """The paper law's restart gap, max_step [ns]."""
    return prm[P_MAX_STEP_NS]


# -- mrp_feedback: Basilisk's attTrackingError + mrpFeedback ----------------------------------


@kernel
def mrp_dcm_mul(s: tuple, v: tuple) -> tuple[float, float, float]:
    """[BN(σ)] v for the MRP σ = ``s``: v + (8 S(σ)²v − 4(1 − σᵀσ) S(σ)v)/(1 + σᵀσ)².

    Parameters
    ----------
    s : 3 floats
        MRP σ_BN [-] (either set: the same matrix).
    v : 3 floats
        A vector in N components.

    Returns
    -------
    3 floats
        The vector in B components.
    """
    ss = s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
    sv = cross(s, v)
    s2v = cross(s, sv)
    den = (1.0 + ss) * (1.0 + ss)
    a = 4.0 * (1.0 - ss)
    return (v[0] + (8.0 * s2v[0] - a * sv[0]) / den, v[1] + (8.0 * s2v[1] - a * sv[1]) / den,
            v[2] + (8.0 * s2v[2] - a * sv[2]) / den)


@kernel
def sub_mrp(q1: tuple, q2: tuple) -> tuple[float, float, float]:
    """Basilisk's ``subMRP(q1, q2)``: the MRP of the rotation from q2 to q1, short set [-]."""
    s0, s1, s2 = q1[0], q1[1], q1[2]
    q2q2 = q2[0] * q2[0] + q2[1] * q2[1] + q2[2] * q2[2]
    s1s1 = s0 * s0 + s1 * s1 + s2 * s2
    det = 1.0 + s1s1 * q2q2 + 2.0 * (s0 * q2[0] + s1 * q2[1] + s2 * q2[2])
    if abs(det) < 0.1:
        s0, s1, s2 = -s0 / s1s1, -s1 / s1s1, -s2 / s1s1
        s1s1 = s0 * s0 + s1 * s1 + s2 * s2
        det = 1.0 + s1s1 * q2q2 + 2.0 * (s0 * q2[0] + s1 * q2[1] + s2 * q2[2])
    c = cross((s0, s1, s2), q2)
    a = 1.0 - q2q2
    b = 1.0 - s1s1
    r0 = (2.0 * c[0] + a * s0 - b * q2[0]) / det
    r1 = (2.0 * c[1] + a * s1 - b * q2[1]) / det
    r2 = (2.0 * c[2] + a * s2 - b * q2[2]) / det
    mag = r0 * r0 + r1 * r1 + r2 * r2
    if mag > 1.0:
        return -r0 / mag, -r1 / mag, -r2 / mag
    return r0, r1, r2


@kernel
def reference_rates_N(r0: tuple, r1: tuple, r2: tuple, r3: tuple) -> tuple:
    """The desired frame R = D as Basilisk's attitude reference message carries it.

    σ_RN = q_d; ω_RN_N = [RN]ᵀ ω_d, ω̇_RN_N = [RN]ᵀ ω̇_d with ω_d, ω̇_d of ``ref_rates`` in R
    components (the derivative of ω_RN is the same seen from N or R).

    Parameters
    ----------
    r0, r1, r2, r3 : 3 floats each
        q_d [-] and its three derivatives [1/s, 1/s², 1/s³].

    Returns
    -------
    (ω_RN_N [rad/s], ω̇_RN_N [rad/s²])
    """
    w, wd, _wdd = ref_rates(r0, r1, r2, r3)
    return reference_rates_N_of(r0, w, wd)


@kernel
def reference_rates_N_of(r0: tuple, w: tuple, wd: tuple) -> tuple:
    """``reference_rates_N`` from ω_d [rad/s] and ω̇_d [rad/s²] already computed
    (``ref_rates``) at q_d = ``r0`` [-]: (ω_RN_N [rad/s], ω̇_RN_N [rad/s²])."""
    nqd = (-r0[0], -r0[1], -r0[2])  # [RN]ᵀ = [NR] = [BN] of −σ_RN
    return mrp_dcm_mul(nqd, w), mrp_dcm_mul(nqd, wd)


@kernel
def att_tracking_error(sigma_BN: tuple, omega_BN_B: tuple, sigma_RN: tuple,
                       omega_RN_N: tuple, domega_RN_N: tuple) -> tuple:
    """Basilisk's ``attTrackingError`` (``computeAttitudeError``, no R0R offset).

    Parameters
    ----------
    sigma_BN : 3 floats
        Measured MRP [-].
    omega_BN_B : 3 floats
        Measured body rate [rad/s].
    sigma_RN : 3 floats
        Reference MRP [-].
    omega_RN_N, domega_RN_N : 3 floats each
        Reference rate [rad/s] and its derivative [rad/s²], N components.

    Returns
    -------
    (σ_BR [-], ω_BR_B [rad/s], ω_RN_B [rad/s], ω̇_RN_B [rad/s²])
    """
    sigma_BR = sub_mrp(sigma_BN, sigma_RN)
    w_RN_B = mrp_dcm_mul(sigma_BN, omega_RN_N)
    dw_RN_B = mrp_dcm_mul(sigma_BN, domega_RN_N)
    w_BR = (omega_BN_B[0] - w_RN_B[0], omega_BN_B[1] - w_RN_B[1], omega_BN_B[2] - w_RN_B[2])
    return sigma_BR, w_BR, w_RN_B, dw_RN_B


@kernel
def mrp_feedback_state0() -> tuple:
    """The never-called state of ``mrp_feedback_law``: (∫σ [s·N·m], priorTime [ns])."""
    return (_ZERO3, 0)


@kernel
def mrp_feedback_law(st: tuple, prm: tuple, call_ns: int, sigma_BR: tuple, omega_BR_B: tuple,
                     omega_RN_B: tuple, domega_RN_B: tuple) -> tuple:
    """Basilisk's ``mrpFeedback`` update (``controlLawType`` 0, no reaction wheels).

    dt is 0 while ``priorTime`` is 0, Basilisk's "never called" flag: a module first called
    at t = 0 also gets dt = 0 on its second call (its priorTime was set to 0), so that
    integral increment is skipped, as in Basilisk. The integral's components are limited
    as Basilisk does (x · limit/|x|)::

        ω_BN_B = ω_BR_B + ω_RN_B
        Ki > 0:  ∫σ += K dt σ_BR (limited);  z = ∫σ + [I] ω_BR_B   (else z = 0)
        L_r = K σ_BR + P ω_BR_B + P Ki z − (ω_RN_B + Ki z) × [I] ω_BN_B
              + [I](ω_BN_B × ω_RN_B − ω̇_RN_B) + L_known;   τ = −L_r

    Parameters
    ----------
    st : (∫σ, priorTime [ns])
        ``mrp_feedback_state0()`` or the last call's.
    prm : tuple
        (K [N·m], P [N·m·s], Ki [1/s], integral limit, [I] as 9 floats row-major [kg·m²],
        L_known [N·m]).
    call_ns : int
        The call time [ns] (Basilisk's callTime).
    sigma_BR, omega_BR_B, omega_RN_B, domega_RN_B : 3 floats each
        The guidance message (``att_tracking_error``).

    Returns
    -------
    (state, τ_B [N·m])
    """
    K = prm[0]
    P = prm[1]
    Ki = prm[2]
    lim = prm[3]
    I = prm[4]
    known = prm[5]
    int_sigma, prior = st
    dt = 0.0 if prior == 0 else (call_ns - prior) * 1e-9
    w = (omega_BR_B[0] + omega_RN_B[0], omega_BR_B[1] + omega_RN_B[1],
         omega_BR_B[2] + omega_RN_B[2])
    z = _ZERO3
    if Ki > 0:
        kd = K * dt
        a0 = kd * sigma_BR[0] + int_sigma[0]
        a1 = kd * sigma_BR[1] + int_sigma[1]
        a2 = kd * sigma_BR[2] + int_sigma[2]
        if abs(a0) > lim:
            a0 *= lim / abs(a0)
        if abs(a1) > lim:
            a1 *= lim / abs(a1)
        if abs(a2) > lim:
            a2 *= lim / abs(a2)
        int_sigma = (a0, a1, a2)
        iw = (I[0] * omega_BR_B[0] + I[1] * omega_BR_B[1] + I[2] * omega_BR_B[2],
              I[3] * omega_BR_B[0] + I[4] * omega_BR_B[1] + I[5] * omega_BR_B[2],
              I[6] * omega_BR_B[0] + I[7] * omega_BR_B[1] + I[8] * omega_BR_B[2])
        z = (a0 + iw[0], a1 + iw[1], a2 + iw[2])
    pk = P * Ki
    h = (I[0] * w[0] + I[1] * w[1] + I[2] * w[2], I[3] * w[0] + I[4] * w[1] + I[5] * w[2],
         I[6] * w[0] + I[7] * w[1] + I[8] * w[2])
    g = cross((omega_RN_B[0] + Ki * z[0], omega_RN_B[1] + Ki * z[1],
               omega_RN_B[2] + Ki * z[2]), h)
    x = cross(w, omega_RN_B)
    y = (x[0] - domega_RN_B[0], x[1] - domega_RN_B[1], x[2] - domega_RN_B[2])
    iy = (I[0] * y[0] + I[1] * y[1] + I[2] * y[2], I[3] * y[0] + I[4] * y[1] + I[5] * y[2],
          I[6] * y[0] + I[7] * y[1] + I[8] * y[2])
    # Basilisk's order of operations: Lr = Kσ + Pω + PKi z; Lr −= g; Lr += [I]y + L_known
    tau = (-(K * sigma_BR[0] + P * omega_BR_B[0] + pk * z[0] - g[0] + (iy[0] + known[0])),
           -(K * sigma_BR[1] + P * omega_BR_B[1] + pk * z[1] - g[1] + (iy[1] + known[1])),
           -(K * sigma_BR[2] + P * omega_BR_B[2] + pk * z[2] - g[2] + (iy[2] + known[2])))
    return (int_sigma, call_ns), tau
