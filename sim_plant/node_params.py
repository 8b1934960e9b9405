"""The declared parameters of the plant node, importable without rclpy.

The node declares these specs (``attitude_common.ros_util.declare_parameters``); the scenario
schema (``launch_scripts.scenario``) checks a scenario file against the same specs and builds
the core's frozen parameters (``plant_params``) without starting ROS.
"""

from __future__ import annotations

from attitude_common.params import SCHED_PRIORITY, NodeConfigError, ParamSpec, check_values
from sim_plant.dynamics import PAPER_INERTIA_B
from sim_plant.plant import DisturbanceParams, PlantParams

PLANT_PARAMS = (
    ParamSpec("J_B", [float(x) for row in PAPER_INERTIA_B for x in row],
              "inertia matrix, 9 values row-major, symmetric positive definite", "kg*m^2"),
    ParamSpec("sigma0", [0.0, 0.0, 0.0], "initial MRP sigma_BN(0)", "-"),
    ParamSpec("omega0", [0.0, 0.0, 0.0], "initial body rate omega_BN_B(0)", "rad/s"),
    ParamSpec("rate_hz", 100.0, "sample (control) rate", "Hz", low=1.0, high=10000.0),
    ParamSpec("substeps", 4, "RK4 substeps per sample period", "-", low=1, high=10000),
    ParamSpec("integrator", "rk4", "integrator", choices=("rk4", "dop853")),
    ParamSpec("torque_limit_N_m", 0.0, "per-axis actuator saturation; 0 disables it",
              "N*m", low=0.0),
    ParamSpec("disturbance_constant_N_m", [0.0, 0.0, 0.0], "constant disturbance torque, body "
              "frame", "N*m"),
    ParamSpec("disturbance_sin_amplitude_N_m", [0.0, 0.0, 0.0], "amplitude of the sinusoidal "
              "disturbance torque, body frame", "N*m"),
    ParamSpec("disturbance_sin_freq_rad_s", 0.0, "frequency of the sinusoidal disturbance",
              "rad/s", low=0.0),
    ParamSpec("noise_std", 0.0, "standard deviation of Gaussian noise on each published MRP "
              "component", "-", low=0.0),
    ParamSpec("noise_seed", 0, "seed of the measurement noise", "-"),
    ParamSpec("shadow_switch_norm", 0.0, "publish the MRP shadow set above this |q| "
              "(>= 1); 0 disables switching", "-", low=0.0),
    ParamSpec("time_mode", "lockstep", "lockstep: the plant owns /clock and waits for each "
              "answer; realtime: wall-clock timer", choices=("lockstep", "realtime")),
    ParamSpec("duration_s", 0.0, "simulated time to run; 0 runs until stopped", "s", low=0.0),
    ParamSpec("transport_delay_samples", 0, "lockstep: apply the torque that answered the "
              "sample this many samples earlier (computation latency)", "samples",
              low=0, high=1000),
    ParamSpec("clock_period_s", 0.05, "lockstep: sim time between /clock messages (one at the "
              "first and the last sample too; 0 = every sample). Every sim-time node takes "
              "each tick, so ticking every sample slows the loop; the reference node's "
              "lockstep_lead_s must be >= this", "s", low=0.0, high=60.0),
    ParamSpec("lockstep_timeout_s", 10.0, "lockstep: wall time to wait for a torque answer "
              "(or, with record_flow_control, for the recorder) before giving up", "s",
              low=0.01),
    ParamSpec("record_flow_control", False, "lockstep: hold the loop while the recorder's "
              "durable data (/recorder/status) falls behind, so that a SIGKILL of the "
              "recorder loses nothing published more than 1 s before it; the launcher turns "
              "it on when a lockstep run records"),
    ParamSpec("recorder_hold_s", 0.5, "lockstep with record_flow_control: hold the next "
              "sample while a sample published longer ago than this is not yet on the "
              "recorder's disk (wall time; keep it above the recorder's flush_period_s and "
              "well below 1 s)", "s", low=0.01, high=10.0),
    ParamSpec("torque_timeout_s", 0.1, "realtime: a torque acts from its arrival for at most "
              "this long, zero torque after that", "s", low=1e-4),
    ParamSpec("start_mode", "subscribers", "when to start: subscribers = once the attitude "
              "has min_attitude_subscribers matched and a torque publisher is matched; "
              "signal = also wait for the launcher's message on /stack/start",
              choices=("subscribers", "signal")),
    ParamSpec("min_attitude_subscribers", 1, "matched attitude subscribers needed to start",
              "-", low=0, high=100),
    ParamSpec("start_timeout_s", 60.0, "wall time to wait for the start condition", "s",
              low=0.1),
    ParamSpec("publish_truth", True, "publish PlantTruth (logs and evaluation only)"),
    ParamSpec("frame_id", "body", "frame_id of the published messages"),
    ParamSpec("progress_period_s", 5.0, "wall time between progress lines in the log", "s",
              low=0.1),
    ParamSpec("checkpoint_path", "", "file of the plant's checkpoint, written before every "
              "sample goes out; a plant that finds a valid one at start goes on from it (a "
              "restart: docs/supervision.md); empty: no checkpoint"),
    ParamSpec("await_run_writers", False, "after a restore from checkpoint_path: publish "
              "nothing until /stack/run_writers names this node's attitude writer (the "
              "launcher sets it when the run records)"),
    SCHED_PRIORITY,
)


def plant_params(v: dict) -> PlantParams:
    """The core's frozen parameters from the node's declared values."""
    try:
        return PlantParams(
            J_B=v["J_B"], sigma0=tuple(v["sigma0"]), omega0=tuple(v["omega0"]),
            substeps=v["substeps"], integrator=v["integrator"],
            torque_limit_N_m=v["torque_limit_N_m"] or None,
            disturbance=DisturbanceParams(
                constant_N_m=tuple(v["disturbance_constant_N_m"]),
                sin_amplitude_N_m=tuple(v["disturbance_sin_amplitude_N_m"]),
                sin_freq_rad_s=v["disturbance_sin_freq_rad_s"]),
            noise_std=v["noise_std"], noise_seed=v["noise_seed"],
            shadow_switch_norm=v["shadow_switch_norm"] or None)
    except ValueError as exc:
        raise NodeConfigError(str(exc)) from None


def plant_params_of(given: dict | None, section: str = "plant") -> PlantParams:
    """The core's frozen parameters from a plant section (plant_node parameter names; the
    rest default): the one reading of a plant section for the plant node's scenario and for
    ``hw-emulator --plant-yaml``. NodeConfigError naming ``section.key`` for an unknown key
    or a bad value."""
    return plant_params(check_values(PLANT_PARAMS, given or {}, section))
