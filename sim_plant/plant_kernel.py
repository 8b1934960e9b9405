"""The simulated spacecraft as kernels: the one source of the plant's equations.

Plain functions of floats, ints, bools and tuples (``attitude_common.kernel``): the plant
node, ``hw-emulator`` and the scalar loop run them as Python through
``sim_plant.plant.RigidBodyPlant``, the compiled campaign engine compiles this very source.
This module imports neither numpy nor the controller (the plant is written independently of
the controller's math).

    J ω̇ = −ω × Jω + τ,      σ̇ = T(σ) ω,   T(σ) = ½[½(1 − σᵀσ) I + S(σ) + σσᵀ]

* ``rigid_body_rhs_f``: the right-hand side (paper eqs. 1-2, 5), total torque τ [N·m].
* ``rk4_period``: fixed-step RK4 over one period with the control torque held and the
  disturbance (``disturbance_torque``: constant + sinusoid, continuous in time) added at
  each stage's time (evaluated once per distinct time: a substep's start that is its
  predecessor's end reuses that value); the state is switched to the shadow set after any
  substep that leaves |σ| > 1, and the switches are counted.
* ``plant_step``: one period as the plant does it: saturation (``saturate``), the
  integration, the bookkeeping of which set is the continuous one and which is published,
  the time in whole nanoseconds.
* ``plant_publish``: the published MRP before noise: the continuous set, or with
  ``shadow_switch_norm`` the set an attitude sensor reports (switched above that norm).
  Noise is added by the caller from its own generator (numpy's stream: the scalar plant
  draws it per sample, the compiled engine per trial in one block, the same numbers).

State (``PlantState``, fields ``PLANT_STATE``, read through the ``X_*`` constants made from
that list): x = (σ on the short set (3) [-], ω_BN_B (3) [rad/s]), the continuous-set flip,
the published-set flip, t [ns], t [s]; a flip means "the shadow of the internal σ".
Parameters (``PlantKParams``, fields ``PLANT_PARAMS``, constants ``K_*``): J's upper
triangle (J11, J12, J13, J22, J23, J33) [kg·m²] followed by J⁻¹'s, RK4 substeps, torque
limit [N·m] (inf: none), disturbance (c (3) [N·m], a (3) [N·m], f [rad/s], φ (3) [rad]),
whether there is one, the published-set switch norm² (0: the continuous set is published).
"""

from __future__ import annotations

import math

from attitude_common.kernel import kernel

#: the fields of the plant's state tuple, in order (module docstring)
PLANT_STATE = ("x", "continuous_flip", "published_flip", "t_ns", "t_s")
X_STATE, X_CONT_FLIP, X_PUB_FLIP, X_T_NS, X_T_S = range(len(PLANT_STATE))
#: the fields of the plant's parameter tuple, in order (module docstring)
PLANT_PARAMS = ("JK", "substeps", "torque_limit", "disturbance", "has_disturbance",
                "switch_norm2")
K_JK, K_SUBSTEPS, K_LIMIT, K_DIST, K_HAS_DIST, K_SWITCH2 = range(len(PLANT_PARAMS))

__all__ = [
    "PLANT_PARAMS",
    "PLANT_STATE",
    "disturbance_torque",
    "plant_publish",
    "plant_state0",
    "plant_step",
    "rigid_body_rhs_f",
    "rk4_period",
    "saturate",
    "shadow",
    "true_sigma",
]


@kernel
def rigid_body_rhs_f(s0: float, s1: float, s2: float, w0: float, w1: float, w2: float,
                     u0: float, u1: float, u2: float, JK: tuple) -> tuple:
    """dx/dt of the rigid body in MRPs (module docstring) on floats.

    Parameters
    ----------
    s0, s1, s2 : float
        σ_BN [-].
    w0, w1, w2 : float
        ω_BN_B [rad/s].
    u0, u1, u2 : float
        Total torque τ_B [N·m].
    JK : tuple of 12 floats
        J's upper triangle (J11, J12, J13, J22, J23, J33) [kg·m²], then J⁻¹'s [1/(kg·m²)].

    Returns
    -------
    tuple of 6 floats
        (σ̇ [1/s], ω̇ [rad/s²]).
    """
    J00, J01, J02, J11, J12, J22, K00, K01, K02, K11, K12, K22 = JK
    ss = s0 * s0 + s1 * s1 + s2 * s2
    a = 0.25 * (1.0 - ss)
    d = 0.5 * (s0 * w0 + s1 * w1 + s2 * w2)
    h0 = J00 * w0 + J01 * w1 + J02 * w2
    h1 = J01 * w0 + J11 * w1 + J12 * w2
    h2 = J02 * w0 + J12 * w1 + J22 * w2
    r0 = u0 - (w1 * h2 - w2 * h1)
    r1 = u1 - (w2 * h0 - w0 * h2)
    r2 = u2 - (w0 * h1 - w1 * h0)
    return (
        a * w0 + 0.5 * (s1 * w2 - s2 * w1) + d * s0,
        a * w1 + 0.5 * (s2 * w0 - s0 * w2) + d * s1,
        a * w2 + 0.5 * (s0 * w1 - s1 * w0) + d * s2,
        K00 * r0 + K01 * r1 + K02 * r2,
        K01 * r0 + K11 * r1 + K12 * r2,
        K02 * r0 + K12 * r1 + K22 * r2,
    )


@kernel
def disturbance_torque(dist: tuple, t_s: float) -> tuple[float, float, float]:
    """τ_dist(t) = c + a ⊙ sin(f t + φ) [N·m] for ``dist`` = (c (3), a (3), f, φ (3)), t [s]."""
    f = dist[6]
    return (dist[0] + dist[3] * math.sin(f * t_s + dist[7]),
            dist[1] + dist[4] * math.sin(f * t_s + dist[8]),
            dist[2] + dist[5] * math.sin(f * t_s + dist[9]))


@kernel
def rk4_period(x: tuple, tau: tuple, t0: float, h_period: float, n: int, JK: tuple,
               dist: tuple, has_dist: bool) -> tuple[tuple, int]:
    """``n`` RK4 steps over ``h_period`` [s] from t0 [s] with ``tau`` [N·m] held (+ dist).

    Parameters
    ----------
    x : 6 floats
        (σ short set [-], ω [rad/s]).
    tau : 3 floats
        Control torque after saturation [N·m].
    t0, h_period : float
        Start and length of the period [s].
    n : int
        Substeps.
    JK : 12 floats
        ``rigid_body_rhs_f``'s inertia argument.
    dist : 10 floats
        ``disturbance_torque``'s argument; used when ``has_dist``.
    has_dist : bool
        Whether a disturbance acts.

    Returns
    -------
    (6 floats, int)
        The state after the period and the number of shadow switches.
    """
    s0, s1, s2, w0, w1, w2 = x
    u0, u1, u2 = tau
    h = h_period / n
    hh = 0.5 * h
    h6 = h / 6.0
    switches = 0
    a0_, a1_, a2_ = u0, u1, u2
    b0_, b1_, b2_ = u0, u1, u2
    c0_, c1_, c2_ = u0, u1, u2
    dc = (0.0, 0.0, 0.0)
    t_end = math.nan  # the last substep's end time [s] (NaN: none yet)
    for i in range(n):
        if has_dist:
            t = t0 + i * h
            # a substep starts where the last one ended when the two times are the same
            # float: the disturbance there is the one already evaluated (same number)
            da = dc if t == t_end else disturbance_torque(dist, t)
            db = disturbance_torque(dist, t + hh)
            t_end = t + h
            dc = disturbance_torque(dist, t_end)
            a0_, a1_, a2_ = u0 + da[0], u1 + da[1], u2 + da[2]
            b0_, b1_, b2_ = u0 + db[0], u1 + db[1], u2 + db[2]
            c0_, c1_, c2_ = u0 + dc[0], u1 + dc[1], u2 + dc[2]
        a0, a1, a2, a3, a4, a5 = rigid_body_rhs_f(s0, s1, s2, w0, w1, w2, a0_, a1_, a2_, JK)
        b0, b1, b2, b3, b4, b5 = rigid_body_rhs_f(
            s0 + hh * a0, s1 + hh * a1, s2 + hh * a2,
            w0 + hh * a3, w1 + hh * a4, w2 + hh * a5, b0_, b1_, b2_, JK,
        )  # fmt: skip
        c0, c1, c2, c3, c4, c5 = rigid_body_rhs_f(
            s0 + hh * b0, s1 + hh * b1, s2 + hh * b2,
            w0 + hh * b3, w1 + hh * b4, w2 + hh * b5, b0_, b1_, b2_, JK,
        )  # fmt: skip
        d0, d1, d2, d3, d4, d5 = rigid_body_rhs_f(
            s0 + h * c0, s1 + h * c1, s2 + h * c2,
            w0 + h * c3, w1 + h * c4, w2 + h * c5, c0_, c1_, c2_, JK,
        )  # fmt: skip
        s0 += h6 * (a0 + 2.0 * (b0 + c0) + d0)
        s1 += h6 * (a1 + 2.0 * (b1 + c1) + d1)
        s2 += h6 * (a2 + 2.0 * (b2 + c2) + d2)
        w0 += h6 * (a3 + 2.0 * (b3 + c3) + d3)
        w1 += h6 * (a4 + 2.0 * (b4 + c4) + d4)
        w2 += h6 * (a5 + 2.0 * (b5 + c5) + d5)
        ss = s0 * s0 + s1 * s1 + s2 * s2
        if ss > 1.0:
            s0 = -s0 / ss
            s1 = -s1 / ss
            s2 = -s2 / ss
            switches += 1
    return (s0, s1, s2, w0, w1, w2), switches


@kernel
def shadow(s: tuple) -> tuple[float, float, float]:
    """The shadow set −σ/|σ|² of σ = ``s`` [-] (σ = 0: infinite)."""
    ss = s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
    if ss == 0.0:
        return (math.inf, math.inf, math.inf)
    return (-s[0] / ss, -s[1] / ss, -s[2] / ss)


@kernel
def saturate(tau: tuple, lim: float) -> tuple[float, float, float]:
    """``tau`` [N·m] clipped per axis to ±``lim`` (inf: unchanged)."""
    return (min(lim, max(-lim, tau[0])), min(lim, max(-lim, tau[1])),
            min(lim, max(-lim, tau[2])))


@kernel
def plant_state0(sigma0: tuple, omega0: tuple) -> tuple:
    """The state at t = 0 from σ_BN(0) [-] (either set; the continuous branch starts there)
    and ω_BN_B(0) [rad/s]."""
    ss = sigma0[0] * sigma0[0] + sigma0[1] * sigma0[1] + sigma0[2] * sigma0[2]
    long_branch = ss > 1.0
    s = shadow(sigma0) if long_branch else (sigma0[0], sigma0[1], sigma0[2])
    return ((s[0], s[1], s[2], omega0[0], omega0[1], omega0[2]), long_branch, long_branch,
            0, 0.0)


@kernel
def true_sigma(st: tuple) -> tuple[float, float, float]:
    """The true MRP on the continuous branch [-] (starts at σ(0), never switched)."""
    x = st[X_STATE]
    s = (x[0], x[1], x[2])
    return shadow(s) if st[X_CONT_FLIP] else s


@kernel
def plant_publish(st: tuple, prm: tuple) -> tuple[tuple, tuple[float, float, float]]:
    """The published MRP before noise [-], and the state with the published-set choice
    updated (hysteresis: the set switches when its norm exceeds ``shadow_switch_norm``)."""
    x = st[X_STATE]
    s = (x[0], x[1], x[2])
    lim2 = prm[K_SWITCH2]
    if lim2 > 0.0:
        flip = st[X_PUB_FLIP]
        pub = shadow(s) if flip else s
        if pub[0] * pub[0] + pub[1] * pub[1] + pub[2] * pub[2] > lim2:
            flip = not flip
        pub = shadow(s) if flip else s
        return (st[X_STATE], st[X_CONT_FLIP], flip, st[X_T_NS], st[X_T_S]), pub
    return st, (shadow(s) if st[X_CONT_FLIP] else s)


@kernel
def plant_step(st: tuple, prm: tuple, tau: tuple, h_s: float, dt_ns: int
               ) -> tuple[tuple, tuple[float, float, float]]:
    """One control period of h_s [s] (= dt_ns [ns]) with the commanded ``tau`` [N·m] held.

    Returns
    -------
    (PlantState, 3 floats)
        The state at the end of the period (before ``plant_publish``) and the control torque
        actually applied (after saturation) [N·m].
    """
    u = saturate(tau, prm[K_LIMIT])
    x, switches = rk4_period(st[X_STATE], u, st[X_T_S], h_s, prm[K_SUBSTEPS], prm[K_JK],
                             prm[K_DIST], prm[K_HAS_DIST])
    cont, pub = st[X_CONT_FLIP], st[X_PUB_FLIP]
    if switches % 2:
        cont = not cont
        pub = not pub
    t_ns = st[X_T_NS] + dt_ns
    return (x, cont, pub, t_ns, t_ns * 1e-9), u
