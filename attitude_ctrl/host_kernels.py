"""The host's rules around a hosted control law, as kernels (``attitude_common.kernel``).

A law the stack hosts (``attitude_ctrl.laws``) computes only its torque. What every
controller of the stack must do around it is written here once, for the controller node and
the scalar loop (``laws.HostedController``, plain Python) and the compiled campaign engine
(``attitude_campaign.engine_hosted``, which compiles this source):

* **the input stage** (``host_input``): a sample with a non-finite q, |q| above
  ``max_attitude_norm``, a stamp that does not advance or marked stale by its source is
  refused (``law_kernels.check_measurement``, the paper's own rule, in its order); a
  non-finite reference is refused; otherwise the MRP set nearer the last accepted q (q_d on
  the first sample) is handed to the law (``law_kernels.nearer_set``), so the law sees a
  continuous q whichever set the sensor sends;
* **the output stage** (``host_output``): a non-finite torque is refused (the law's new state
  is dropped, the last torque held); each axis is clipped to ``torque_limit_N_m``.

Host state (a tuple): 0 started, 1 stamp of the last accepted sample [ns], 2 the last
accepted q (after the input stage) [-], 3 whether it was the shadow set.
"""

from __future__ import annotations

import math

from attitude_common.kernel import kernel
from attitude_ctrl.law_kernels import (
    CODE_BAD_OUT,
    CODE_BAD_REF,
    CODE_INITIALIZED,
    CODE_OK,
    CODE_PASS,
    check_measurement,
    nearer_set,
)

__all__ = ["host_accept", "host_input", "host_output", "host_state0"]

Vec3 = tuple[float, float, float]


@kernel
def host_state0() -> tuple[bool, int, Vec3, bool]:
    """The host state before any sample (module docstring)."""
    return (False, 0, (0.0, 0.0, 0.0), False)


@kernel
def host_input(hst: tuple, max_norm2: float, stamp_ns: int, q: Vec3, r0: Vec3, r1: Vec3,
               r2: Vec3, r3: Vec3, stale: bool) -> tuple[int, Vec3, bool]:
    """The input stage: may this sample be stepped, and with which MRP set.

    Parameters
    ----------
    hst : tuple
        Host state (module docstring).
    max_norm2 : float
        max_attitude_norm² [-] (inf: no bound).
    stamp_ns : int
        Stamp of the sample [ns].
    q : 3 floats
        Measured σ_BN [-], either set.
    r0, r1, r2, r3 : 3 floats each
        q_d [-], q̇_d [1/s], q̈_d [1/s²], q⃛_d [1/s³] at the stamp.
    stale : bool
        The source marked the sample stale.

    Returns
    -------
    (int, 3 floats, bool)
        CODE_PASS or the rejection code (``law_kernels``); the set to step with [-]; whether
        it is the shadow set.
    """
    code = check_measurement(hst[0], hst[1], max_norm2, stamp_ns, q, stale)
    if code != CODE_PASS:
        return code, q, False
    if not math.isfinite(r0[0] + r0[1] + r0[2] + r1[0] + r1[1] + r1[2] + r2[0] + r2[1]
                         + r2[2] + r3[0] + r3[1] + r3[2]):
        return CODE_BAD_REF, q, False
    qv, shadowed = nearer_set(q, hst[2] if hst[0] else r0)
    return CODE_PASS, qv, shadowed


@kernel
def host_output(tau: Vec3, lim: float) -> tuple[int, Vec3, bool]:
    """The output stage: refuse a non-finite torque, clip each axis to ±``lim``.

    Parameters
    ----------
    tau : 3 floats
        The law's torque τ_B [N·m].
    lim : float
        Per-axis limit [N·m] (inf: none).

    Returns
    -------
    (int, 3 floats, bool)
        CODE_PASS or CODE_BAD_OUT; the torque to command [N·m]; whether an axis was clipped.
    """
    t0, t1, t2 = tau
    if not math.isfinite(t0 + t1 + t2):
        return CODE_BAD_OUT, tau, False
    c0 = min(max(t0, -lim), lim)
    c1 = min(max(t1, -lim), lim)
    c2 = min(max(t2, -lim), lim)
    return CODE_PASS, (c0, c1, c2), (c0 != t0 or c1 != t1 or c2 != t2)


@kernel
def host_accept(hst: tuple, stamp_ns: int, qv: Vec3, shadowed: bool
                ) -> tuple[tuple[bool, int, Vec3, bool], int]:
    """The host state after an accepted sample, and its status code.

    Returns
    -------
    (tuple, int)
        The new host state; CODE_INITIALIZED on the first accepted sample, else CODE_OK.
    """
    code = CODE_OK if hst[0] else CODE_INITIALIZED
    return (True, stamp_ns, qv, shadowed), code
