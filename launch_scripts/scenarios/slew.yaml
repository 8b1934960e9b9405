# Rest-to-rest eigen-axis slew of 90 deg about a skewed axis in 30 s, then hold.
name: slew
description: 90 deg rest-to-rest eigen-axis slew with a smooth (septic) profile
mode: lockstep
duration_s: 60.0
rate_hz: 100.0
reference:
  trajectory: slew
  params:
    axis: [0.0, 0.6, 0.8]
    angle_rad: 1.5707963267948966
    start_s: 5.0
    duration_s: 30.0
controller:
  k_s: 49.0
plant:
  sigma0: [0.0, 0.0, 0.0]
