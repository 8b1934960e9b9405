"""The declared parameters of the reference and controller nodes, importable without rclpy.

The nodes declare these specs (``attitude_common.ros_util.declare_parameters``); the scenario
schema (``launch_scripts.scenario``) checks a scenario file against the same specs and builds
the core's frozen parameters (``controller_params``) without starting ROS.
"""

from __future__ import annotations

from attitude_common.params import SCHED_PRIORITY, NodeConfigError, ParamSpec
from attitude_ctrl.controller import ControllerParams
from attitude_ctrl.laws import (
    PAPER,
    ControlLaw,
    HostedController,
    HostParams,
    LawError,
    load_law,
    make_law,
)
from attitude_ctrl.paper_law import PAPER_PARAMS
from attitude_ctrl.reference import TRAJECTORY_NAMES

REFERENCE_PARAMS = (
    ParamSpec("trajectory", "paper", "desired-attitude trajectory", choices=TRAJECTORY_NAMES),
    ParamSpec("max_mrp_norm", 10.0, "refuse a trajectory whose |q_d| exceeds this (10 = an "
              "eigenangle within ~23 deg of the 360 deg MRP singularity)", "-", low=1e-6),
    ParamSpec("duration_s", 3600.0, "time span over which the bound is checked", "s",
              low=0.0),
    ParamSpec("time_mode", "lockstep", "lockstep: one reference per sample stamp, paced by "
              "/clock; realtime: a timer at rate_hz", choices=("lockstep", "realtime")),
    ParamSpec("rate_hz", 100.0, "realtime: publication rate; lockstep: the sample grid "
              "(stamps k / rate_hz), which must be the plant's rate_hz", "Hz", low=0.1,
              high=10000.0),
    ParamSpec("lockstep_lead_s", 0.1, "lockstep: at a /clock tick t, publish the references "
              "of every sample up to t + this; must be >= the plant's clock_period_s, or the "
              "loop waits for references that come only at the next tick", "s", low=0.0,
              high=60.0),
    ParamSpec("epoch_ns", 0, "ROS time at which the trajectory's t = 0 (realtime: 0 means "
              "the node's start, or the stamp of the launcher's start signal)", "ns", low=0),
    ParamSpec("wait_for_start", False, "realtime: publish nothing until the launcher's start "
              "signal, whose stamp becomes epoch_ns"),
    ParamSpec("frame_id", "inertial", "frame_id of the published references"),
    ParamSpec("checkpoint_path", "", "lockstep: file of the node's checkpoint (which "
              "references went out), written before each tick's references go out; a node "
              "that finds a valid one at start goes on from it (a restart: "
              "docs/supervision.md); empty: no checkpoint"),
    ParamSpec("await_run_writers", False, "after a restore from checkpoint_path: publish "
              "nothing until /stack/run_writers names this node's writer (the launcher sets "
              "it when the run records)"),
    SCHED_PRIORITY,
)

LAW_PARAM = ParamSpec("law", "paper", "the control law: paper (the paper's adaptive law), "
                      "a built-in hosted law (filtered_pd), an entry point of the group "
                      "attitude_stack.controllers, package.module:Class or /path/file.py:Class "
                      "(docs/controllers.md)")

#: every law: the host's rules and the node's pairing, start gate and status
HOST_PARAMS = (
    ParamSpec("torque_limit_N_m", 0.0, "per-axis saturation of the commanded torque; "
              "0 disables it", "N*m", low=0.0),
    ParamSpec("time_mode", "lockstep", "how samples pair with references: lockstep = the "
              "reference at exactly the sample's stamp; realtime = the newest reference "
              "extrapolated to it", choices=("lockstep", "realtime")),
    ParamSpec("reference_max_age_s", 0.5, "realtime: the largest |sample stamp - reference "
              "stamp| bridged by extrapolation", "s", low=1e-6),
    ParamSpec("max_attitude_norm", 100.0, "attitude samples with |q| above this are "
              "rejected as implausible (|q| = 100 is an eigenangle of 357.7 deg)", "-",
              low=1e-6),
    ParamSpec("status_period_s", 0.5, "stamp time between two copies of the state on "
              "/controller/status (progress displays, ground stations); 0 = every sample",
              "s", low=0.0, high=3600.0),
    ParamSpec("buffer_size", 1000, "samples and references kept while waiting for their "
              "partner", "messages", low=1, high=1_000_000),
    ParamSpec("max_sample_age_s", 0.0, "realtime: an attitude sample older than this when it "
              "arrives (this node's clock minus the sample's stamp, so the clock offset to "
              "the plant's host counts) is dropped unanswered and counted as stale: after a "
              "network outage the middleware's backlog is not replayed, and the gap restarts "
              "the filter; 0 disables the rule", "s", low=0.0, high=3600.0),
    ParamSpec("min_torque_subscribers", 0, "before answering any sample, wait until the "
              "torque publisher has this many matched subscribers (the plant, and the "
              "recorder when recording) and every publisher of this node has matched every "
              "subscriber the graph shows; across hosts a late match loses the first answers "
              "(seen); 0 does not wait", "subscribers", low=0, high=1000),
    ParamSpec("match_timeout_s", 60.0, "wall time to wait for min_torque_subscribers before "
              "exiting with code 4", "s", low=0.1, high=3600.0),
    ParamSpec("checkpoint_path", "", "file of the node's checkpoint, written after every "
              "answer; a node that finds a valid one at start goes on from it (a restart: "
              "docs/supervision.md); empty: no checkpoint"),
    ParamSpec("standby_for_pid", 0, "realtime: run as the warm standby of the controller "
              "process with this pid: matched and idle, it takes over from checkpoint_path "
              "the moment that process ends (docs/supervision.md); 0: an ordinary controller",
              "-", low=0, high=2**22),
    ParamSpec("await_run_writers", False, "after a restore from checkpoint_path: answer "
              "nothing until /stack/run_writers names this node's torque writer (the "
              "launcher sets it when the run records: its recorder writes only the listed "
              "writers); exit code 4 after match_timeout_s"),
    SCHED_PRIORITY,
)

#: the parameters that wire a node into one run's supervision (docs/supervision.md): the
#: launcher gives them on the command line, and a node started from a run's parameters
#: (``attitude-log resim``, a user) never takes them over
RUN_WIRING = frozenset({"checkpoint_path", "await_run_writers", "standby_for_pid"})

#: the node's parameters with the paper's law (the default)
CONTROLLER_PARAMS = (LAW_PARAM, *PAPER_PARAMS, *HOST_PARAMS)


def controller_params(values: dict) -> ControllerParams:
    """The core's frozen parameters from the node's declared values."""
    try:
        return ControllerParams(
            k_s=values["k_s"], gamma=tuple(values["gamma"]),
            theta_hat0=tuple(values["theta_hat0"]),
            torque_limit_N_m=values["torque_limit_N_m"] or None,
            discretization=values["discretization"], integration=values["integration"],
            max_step_s=values["max_step_s"], max_attitude_norm=values["max_attitude_norm"],
            adaptation=values.get("adaptation", True))
    except ValueError as exc:
        raise NodeConfigError(str(exc)) from None


def controller_specs(law: str | None = None) -> tuple[ParamSpec, ...]:
    """The controller node's parameters with the law ``law`` (``laws.load_law`` names;
    None or ``paper``: the paper's): ``law``, the law's own, then the host's. NodeConfigError
    naming ``law`` for a law that cannot be loaded or whose parameters take a host's name.

    Parameters
    ----------
    law : str, optional
        The ``law`` parameter's value (a file path already absolute: ``resolve_law_spec``).

    Returns
    -------
    tuple of ParamSpec
    """
    if law is None or law == PAPER:
        return CONTROLLER_PARAMS
    cls = hosted_law(law)
    if cls.PARAMS is PAPER_PARAMS:  # the paper's law under another name (an entry point...)
        return CONTROLLER_PARAMS
    taken = {s.name for s in (LAW_PARAM, *HOST_PARAMS)}
    clash = sorted(taken & {s.name for s in cls.PARAMS})
    if clash:
        raise NodeConfigError(f"law: {law!r}: its parameter {clash[0]!r} has the name of a "
                              f"controller node parameter; rename it")
    return (LAW_PARAM, *cls.PARAMS, *HOST_PARAMS)


def hosted_law(law: str) -> type[ControlLaw]:
    """The class of the hosted law ``law``; NodeConfigError naming ``law``."""
    try:
        return load_law(law)
    except LawError as exc:
        raise NodeConfigError(str(exc)) from None


def make_core(values: dict) -> HostedController:
    """The controller core of the node's declared values (``controller_specs(values['law'])``):
    the law (the paper's by default) in the one host. NodeConfigError naming the parameter.

    Parameters
    ----------
    values : dict
        Parameter name -> value.

    Returns
    -------
    HostedController
    """
    cls = hosted_law(values.get("law", PAPER))
    if "rate" in cls.NEEDS:
        raise NodeConfigError(f"law: {values.get('law')!r} needs a measured body rate, which "
                              f"the stack has no sensor for (campaigns fly it)")
    try:
        instance = make_law(cls, {s.name: values[s.name] for s in cls.PARAMS if s.name in values})
        host = HostParams(max_attitude_norm=values["max_attitude_norm"],
                          torque_limit_N_m=values["torque_limit_N_m"] or None)
    except LawError as exc:
        raise NodeConfigError(str(exc)) from None
    return HostedController(instance, host)
