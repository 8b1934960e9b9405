# Constant-rate spin about the body z axis at 0.05 rad/s. |q_d| grows towards the MRP
# singularity at 360 deg; the bound (max_mrp_norm 10) is checked over the run before start.
name: spin
description: constant-rate spin about a fixed axis
mode: lockstep
duration_s: 60.0
rate_hz: 100.0
reference:
  trajectory: spin
  params:
    axis: [0.0, 0.0, 1.0]
    rate_rad_s: 0.05
controller:
  k_s: 49.0
