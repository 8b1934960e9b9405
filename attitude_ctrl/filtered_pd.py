"""``filtered_pd``: a velocity-free PD law on filtered differences of the attitude error.

The simplest law that needs no ω, and the worked example of a hosted law
(``docs/controllers.md``): a built-in baseline, so a report shows what the paper's filter and
adaptation add over it. With e = q_d − q (q: the continuous MRP set the host hands over),

    ė_f ← ė_f + g ((e_n − e_{n−1}) / h − ė_f),   g = h ω_c / (1 + h ω_c),   h = t_n − t_{n−1},
    τ_B = T(q)ᵀ (Kp e + Kd ė_f),                  T(q) = ¼ ((1 − qᵀq) I + 2 [q×] + 2 q qᵀ),

a first-order low-pass (cutoff ω_c) of the backward difference of e, started at ė_f = 0 on
the first sample. It is the law of the external example node
(``examples/external_controller/filtered_pd_node.py``), here in kernel form: the controller
node, the scalar loop and the compiled campaign engine all run ``pd_update``.

State: (started, stamp of the last sample [ns], e at it [-], ė_f [1/s]).
Parameters (``prm``): (Kp [N·m], Kd [N·m·s], ω_c [rad/s]).
"""

from __future__ import annotations

from attitude_common.kernel import kernel
from attitude_common.params import ParamSpec
from attitude_ctrl._vec3 import TT_mul
from attitude_ctrl.laws import KernelLaw

__all__ = ["FilteredPD", "pd_init", "pd_update"]

Vec3 = tuple[float, float, float]


@kernel
def pd_init(prm: tuple) -> tuple[bool, int, Vec3, Vec3]:
    """The state before any sample (module docstring)."""
    return (False, 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


@kernel
def pd_update(st: tuple, prm: tuple, stamp_ns: int, q: Vec3, r0: Vec3, r1: Vec3, r2: Vec3,
              r3: Vec3) -> tuple[tuple[bool, int, Vec3, Vec3], Vec3]:
    """One sample of the law (module docstring).

    Parameters
    ----------
    st : tuple
        The state.
    prm : tuple
        (Kp [N·m], Kd [N·m·s], ω_c [rad/s]).
    stamp_ns : int
        Stamp [ns], after the last one (the host refuses others).
    q : 3 floats
        σ_BN [-], the continuous set.
    r0, r1, r2, r3 : 3 floats each
        q_d [-] and its derivatives (only q_d is used).

    Returns
    -------
    (tuple, 3 floats)
        The new state and τ_B [N·m].
    """
    kp, kd, wc = prm
    e = (r0[0] - q[0], r0[1] - q[1], r0[2] - q[2])
    d = st[3]
    if st[0]:
        h = (stamp_ns - st[1]) * 1e-9
        g = h * wc / (1.0 + h * wc)
        last = st[2]
        d = (d[0] + g * ((e[0] - last[0]) / h - d[0]),
             d[1] + g * ((e[1] - last[1]) / h - d[1]),
             d[2] + g * ((e[2] - last[2]) / h - d[2]))
    u = (kp * e[0] + kd * d[0], kp * e[1] + kd * d[1], kp * e[2] + kd * d[2])
    return (True, stamp_ns, e, d), TT_mul(q, u)


class FilteredPD(KernelLaw):
    """The filtered-difference PD law (module docstring)."""

    name = "filtered_pd"
    adaptive = False
    PARAMS = (
        ParamSpec("Kp", 200.0, "proportional gain on e = q_d - q", "N*m", low=0.0),
        ParamSpec("Kd", 220.0, "derivative gain on the filtered difference of e", "N*m*s",
                  low=0.0),
        ParamSpec("cutoff_rad_s", 20.0, "cutoff of the first-order filter on the difference "
                  "of e", "rad/s", low=1e-6, high=1e6),
    )
    init = staticmethod(pd_init)
    update = staticmethod(pd_update)
