# The paper's scenario (Wong, de Queiroz and Kapila, section 6: the cone trajectory, k = 50,
# Gamma = diag(5,5,5,10,10,10) x 1e4, theta_hat(0) = 0), 60 s, dispersed around it:
#  - inertia: principal moments around the paper's J (eigenvalues about 21.4, 17.0, 13.6
#    kg m^2) with the principal axes rotated uniformly; only physical tensors
#  - initial attitude uniform over SO(3), initial rate Gaussian per axis
#  - MRP measurement noise, sample rate and transport delay
# The same trials are flown by five controllers: the paper's velocity-free adaptive law, the
# same law with theta_hat held at the true inertia (an upper bound no one can fly) and at the
# scenario's nominal inertia (the paper's J, what a user believes) without adaptation,
# Basilisk's mrpFeedback with the true rate, and filtered_pd, a velocity-free PD on filtered
# differences of e (the simplest law without omega: what the paper's filter and adaptation
# add over it; a hosted law, docs/controllers.md).
name: paper_dispersed
description: paper scenario, dispersed inertia, initial state, MRP noise, rate and delay
scenario: paper
overrides:
  duration_s: 60.0
trials: 1000
seed: 20261216
controllers:
  paper: {}
  known_inertia: {}
  nominal_inertia: {}
  mrp_feedback: {K: 10.0, P: 20.0, Ki: 0.0, integral_limit: 0.1, gyro_noise_std_rad_s: 1.0e-4,
                 gyro_bias_rad_s: [0.0, 0.0, 0.0]}
  filtered_pd: {Kp: 200.0, Kd: 220.0, cutoff_rad_s: 20.0}
dispersions:
  plant.J_B:
    inertia:
      principal: [[19.0, 24.0], [15.0, 19.0], [12.0, 15.5]]
      rotation: uniform
  plant.sigma0: {so3_uniform: {}}
  plant.omega0: {normal: {mean: 0.0, std: 0.02, truncate: [-0.1, 0.1]}, size: 3}
  plant.noise_std: {uniform: [0.0, 1e-4]}
  rate_hz: {choice: [50.0, 100.0, 200.0]}
  transport_delay_samples: {choice: {values: [0, 1, 2], weights: [0.6, 0.3, 0.1]}}
