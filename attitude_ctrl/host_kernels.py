"""The host's rules around a hosted control law, as kernels (``attitude_common.kernel``).

A law the stack hosts (``attitude_ctrl.laws``) computes only its torque. What every
controller of the stack must do around it is written here once, for the controller node and
the scalar loop (``laws.HostedController``, plain Python) and the compiled campaign engine
(``attitude_campaign.engine_kernel.fly``, which compiles this source):

* **the input stage** (``host_input``): a sample with a non-finite q, |q| above
  ``max_attitude_norm``, a stamp that does not advance or marked stale by its source is
  refused (``law_kernels.check_measurement``, the paper's own rule, in its order); a
  non-finite reference is refused; otherwise the MRP set nearer the last accepted q (q_d on
  the first sample) is handed to the law (``law_kernels.nearer_set``), so the law sees a
  continuous q whichever set the sensor sends;
* **the output stage** (``host_output``): a non-finite torque is refused (the law's new state
  is dropped, the last torque held); each axis is clipped to ``torque_limit_N_m``.

* **a gap** (``host_input``'s ``restart``): a sample interval longer than the law's restart
  gap (``ControlLaw.gap_ns``; the paper's max_step_s) is a restart: the set choice starts
  again from q_d, as on the first sample, the restart is counted, and the law (which sees
  the gap in its stamps) restarts its own state as it documents;
* **the counters** (``tally``): one rule that files every status code under its counter,
  for the controller node, the scalar loop and the compiled loop alike.

Host state (``HOST_STATE``, a tuple, read through the ``H_*`` constants): started, the stamp
of the last accepted sample [ns], the last accepted q (after the input stage) [-], whether it
was the shadow set.
"""

from __future__ import annotations

import math

from attitude_common.kernel import kernel
from attitude_ctrl.law_kernels import (
    CODE_BAD_MEAS,
    CODE_BAD_OUT,
    CODE_BAD_REF,
    CODE_INITIALIZED,
    CODE_OK,
    CODE_OUT_OF_RANGE,
    CODE_PASS,
    CODE_RESTARTED,
    CODE_SOURCE_STALE,
    CODE_STALE,
    check_measurement,
    nearer_set,
)

__all__ = [
    "COUNTERS",
    "HOST_STATE",
    "H_SHADOWED",
    "H_STAMP",
    "H_STARTED",
    "host_accept",
    "host_input",
    "host_output",
    "host_state0",
    "tally",
]

Vec3 = tuple[float, float, float]
_INF = math.inf

#: the fields of the host state, in order (module docstring)
HOST_STATE = ("started", "stamp_ns", "q", "shadowed")
H_STARTED, H_STAMP, H_Q, H_SHADOWED = range(len(HOST_STATE))
#: the counters ``tally`` keeps, in order (ControllerState's names)
COUNTERS = ("n_rejected_measurement", "n_rejected_reference", "n_rejected_stamp",
            "n_rejected_output", "n_stale", "n_restarts")


@kernel
def host_state0() -> tuple[bool, int, Vec3, bool]:
    """The host state before any sample (module docstring)."""
    return (False, 0, (0.0, 0.0, 0.0), False)


@kernel
def host_input(hst: tuple, max_norm2: float, gap_ns: int, stamp_ns: int, q: Vec3, r0: Vec3,
               r1: Vec3, r2: Vec3, r3: Vec3, stale: bool) -> tuple[int, Vec3, bool, bool]:
    """The input stage: may this sample be stepped, and with which MRP set.

    Parameters
    ----------
    hst : tuple
        Host state (module docstring).
    max_norm2 : float
        max_attitude_norm² [-] (inf: no bound).
    gap_ns : int
        The law's restart gap [ns] (0: none).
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
    (int, 3 floats, bool, bool)
        CODE_PASS or the rejection code (``law_kernels``); the set to step with [-]; whether
        it is the shadow set; whether the sample restarts after a gap.
    """
    started = hst[H_STARTED]
    code = check_measurement(started, hst[H_STAMP], max_norm2, stamp_ns, q, stale)
    if code != CODE_PASS:
        return code, q, False, False
    if not (math.isfinite(r0[0] + r0[1] + r0[2]) and math.isfinite(r1[0] + r1[1] + r1[2])
            and math.isfinite(r2[0] + r2[1] + r2[2])
            and math.isfinite(r3[0] + r3[1] + r3[2])):
        return CODE_BAD_REF, q, False, False
    restart = started and gap_ns > 0 and stamp_ns - hst[H_STAMP] > gap_ns
    qv, shadowed = nearer_set(q, hst[H_Q] if started and not restart else r0)
    return CODE_PASS, qv, shadowed, restart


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
    if lim == _INF:  # no limit: the clip below would return tau itself
        return CODE_PASS, tau, False
    c0 = min(max(t0, -lim), lim)
    c1 = min(max(t1, -lim), lim)
    c2 = min(max(t2, -lim), lim)
    return CODE_PASS, (c0, c1, c2), (c0 != t0 or c1 != t1 or c2 != t2)


@kernel
def host_accept(hst: tuple, stamp_ns: int, qv: Vec3, shadowed: bool, restart: bool
                ) -> tuple[tuple[bool, int, Vec3, bool], int]:
    """The host state after an accepted sample, and its status code.

    Returns
    -------
    (tuple, int)
        The new host state; CODE_INITIALIZED on the first accepted sample, CODE_RESTARTED
        after a gap, else CODE_OK.
    """
    if restart:
        code = CODE_RESTARTED
    elif hst[H_STARTED]:
        code = CODE_OK
    else:
        code = CODE_INITIALIZED
    return (True, stamp_ns, qv, shadowed), code


@kernel
def tally(code: int, counts: tuple) -> tuple:
    """``counts`` (``COUNTERS``) with the status ``code`` (``law_kernels.CODE_*``) filed
    under its counter: a measurement that is not finite or out of range, a reference, a
    stamp, an output refusal, a sample its source marked stale, a restart after a gap;
    CODE_PASS, CODE_INITIALIZED and CODE_OK count nothing."""
    n_meas, n_ref, n_stamp, n_out, n_stale, n_restart = counts
    if code == CODE_BAD_MEAS or code == CODE_OUT_OF_RANGE:  # noqa: PLR1714, SIM109  numba: no tuple membership
        n_meas += 1
    elif code == CODE_BAD_REF:
        n_ref += 1
    elif code == CODE_STALE:
        n_stamp += 1
    elif code == CODE_BAD_OUT:
        n_out += 1
    elif code == CODE_SOURCE_STALE:
        n_stale += 1
    elif code == CODE_RESTARTED:
        n_restart += 1
    return (n_meas, n_ref, n_stamp, n_out, n_stale, n_restart)
