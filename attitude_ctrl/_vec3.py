"""Allocation-free 3-vector MRP math on plain Python floats, for the controller hot path.

Why: a numpy call on a (3,) array costs ~0.5-1 µs, while the same 3x3 product on floats
costs well under that; the controller step needs a few dozen of them. Vectors are tuples
``(x, y, z)`` of floats. Every function mirrors a matrix formula in ``attitude_common.mrp``
(tests check them against each other). They are kernels (``attitude_common.kernel``): the
controller node runs them as Python, the compiled campaign engine compiles the same source.
"""

from __future__ import annotations

from attitude_common.kernel import kernel

Vec3 = tuple[float, float, float]
Vec6 = tuple[float, float, float, float, float, float]


@kernel
def cross(a: Vec3, b: Vec3) -> Vec3:
    """a × b."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return (a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0)


@kernel
def P_mul(q: Vec3, v: Vec3) -> Vec3:
    """P(q) v = 4/(1+qᵀq)² [(1−qᵀq) v − 2 q×v + 2 q (qᵀv)]."""
    q0, q1, q2 = q
    v0, v1, v2 = v
    s = q0 * q0 + q1 * q1 + q2 * q2
    c = 4.0 / ((1.0 + s) * (1.0 + s))
    a = c * (1.0 - s)
    d = 2.0 * c * (q0 * v0 + q1 * v1 + q2 * v2)
    c2 = 2.0 * c
    return (
        a * v0 - c2 * (q1 * v2 - q2 * v1) + d * q0,
        a * v1 - c2 * (q2 * v0 - q0 * v2) + d * q1,
        a * v2 - c2 * (q0 * v1 - q1 * v0) + d * q2,
    )


@kernel
def PT_mul(q: Vec3, v: Vec3) -> Vec3:
    """P(q)ᵀ v = 4/(1+qᵀq)² [(1−qᵀq) v + 2 q×v + 2 q (qᵀv)] = P(−q) v: the q×v term is the
    only one odd in q. Bit for bit the same as writing it out, since IEEE negation is
    exact: (−a)·b = −(a·b), x − (−y) = x + y."""
    return P_mul((-q[0], -q[1], -q[2]), v)


@kernel
def TT_mul(q: Vec3, v: Vec3) -> Vec3:
    """T(q)ᵀ v = ½ [½(1−qᵀq) v − q×v + q (qᵀv)]."""
    q0, q1, q2 = q
    v0, v1, v2 = v
    s = q0 * q0 + q1 * q1 + q2 * q2
    a = 0.25 * (1.0 - s)
    d = 0.5 * (q0 * v0 + q1 * v1 + q2 * v2)
    return (
        a * v0 - 0.5 * (q1 * v2 - q2 * v1) + d * q0,
        a * v1 - 0.5 * (q2 * v0 - q0 * v2) + d * q1,
        a * v2 - 0.5 * (q0 * v1 - q1 * v0) + d * q2,
    )


@kernel
def Tdot_mul(q: Vec3, qd: Vec3, v: Vec3) -> Vec3:
    """Ṫ(q, q̇) v = ½ [−(qᵀq̇) v + q̇×v + q̇ (qᵀv) + q (q̇ᵀv)]."""
    q0, q1, q2 = q
    d0, d1, d2 = qd
    v0, v1, v2 = v
    a = -0.5 * (q0 * d0 + q1 * d1 + q2 * d2)
    b = 0.5 * (q0 * v0 + q1 * v1 + q2 * v2)
    c = 0.5 * (d0 * v0 + d1 * v1 + d2 * v2)
    return (
        a * v0 + 0.5 * (d1 * v2 - d2 * v1) + b * d0 + c * q0,
        a * v1 + 0.5 * (d2 * v0 - d0 * v2) + b * d1 + c * q1,
        a * v2 + 0.5 * (d0 * v1 - d1 * v0) + b * d2 + c * q2,
    )


@kernel
def LambdaT_mul(x: Vec3, y: Vec3) -> Vec6:
    """Λ(x)ᵀ y (6,), the transpose of eq. 13 applied to y."""
    x0, x1, x2 = x
    y0, y1, y2 = y
    return (
        x0 * y0,
        x1 * y1,
        x2 * y2,
        x1 * y0 + x0 * y1,
        x2 * y0 + x0 * y2,
        x2 * y1 + x1 * y2,
    )


@kernel
def J_mul(t: Vec6, v: Vec3) -> Vec3:
    """J v with J built from θ = [J11 J22 J33 J12 J13 J23] (= Λ(v) θ)."""
    v0, v1, v2 = v
    return (
        t[0] * v0 + t[3] * v1 + t[4] * v2,
        t[3] * v0 + t[1] * v1 + t[5] * v2,
        t[4] * v0 + t[5] * v1 + t[2] * v2,
    )


@kernel
def ref_rates(qd: Vec3, qd1: Vec3, qd2: Vec3, qd3: Vec3) -> tuple[Vec3, Vec3, Vec3]:
    """Desired ω_d, ω̇_d, ω̈_d [rad/s, rad/s², rad/s³] from q_d and three derivatives.

    ω = P q̇;  ω̇ = P (q̈ − Ṫω);  ω̈ = P (q⃛ − T̈ω − 2Ṫω̇) with
    T̈ω = Ṫ(q, q̈)ω + ½[−|q̇|² ω + 2 q̇ (q̇ᵀω)].
    """
    w = P_mul(qd, qd1)
    tw = Tdot_mul(qd, qd1, w)
    wd = P_mul(qd, (qd2[0] - tw[0], qd2[1] - tw[1], qd2[2] - tw[2]))
    t2w = Tdot_mul(qd, qd2, w)
    d0, d1, d2 = qd1
    n2 = d0 * d0 + d1 * d1 + d2 * d2
    dw = d0 * w[0] + d1 * w[1] + d2 * w[2]
    twd = Tdot_mul(qd, qd1, wd)
    r = (
        qd3[0] - (t2w[0] - 0.5 * n2 * w[0] + dw * d0) - 2.0 * twd[0],
        qd3[1] - (t2w[1] - 0.5 * n2 * w[1] + dw * d1) - 2.0 * twd[1],
        qd3[2] - (t2w[2] - 0.5 * n2 * w[2] + dw * d2) - 2.0 * twd[2],
    )
    return w, wd, P_mul(qd, r)


@kernel
def WT_mul(q: Vec3, w: Vec3, wd: Vec3, v: Vec3) -> Vec6:
    """W(q, q̇, q̈)ᵀ v given ω, ω̇: Wᵀv = Λ(ω̇)ᵀu − Λ(ω)ᵀ(ω×u), u = P v."""
    u = P_mul(q, v)
    a = LambdaT_mul(wd, u)
    b = LambdaT_mul(w, cross(w, u))
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2], a[3] - b[3], a[4] - b[4], a[5] - b[5])


@kernel
def WdotT_mul(q: Vec3, q1: Vec3, w: Vec3, wd: Vec3, wdd: Vec3, v: Vec3) -> Vec6:
    """Ẇᵀ v along the trajectory: Ẇᵀv = Mᵀ(Ṗv) + Ṁᵀ(Pv), with Ṗv = −P Ṫ P v.

    Mᵀy = Λ(ω̇)ᵀy − Λ(ω)ᵀ(ω×y);  Ṁᵀu = Λ(ω̈)ᵀu − Λ(ω)ᵀ(ω̇×u) − Λ(ω̇)ᵀ(ω×u).
    """
    u = P_mul(q, v)
    tu = Tdot_mul(q, q1, u)
    y = P_mul(q, tu)
    y = (-y[0], -y[1], -y[2])
    a = LambdaT_mul(wd, y)
    b = LambdaT_mul(w, cross(w, y))
    c = LambdaT_mul(wdd, u)
    d = LambdaT_mul(w, cross(wd, u))
    f = LambdaT_mul(wd, cross(w, u))
    return (
        a[0] - b[0] + c[0] - d[0] - f[0],
        a[1] - b[1] + c[1] - d[1] - f[1],
        a[2] - b[2] + c[2] - d[2] - f[2],
        a[3] - b[3] + c[3] - d[3] - f[3],
        a[4] - b[4] + c[4] - d[4] - f[4],
        a[5] - b[5] + c[5] - d[5] - f[5],
    )
