# The paper's simulation (section 6): J = [[20,1.2,0.9],[1.2,17,1.4],[0.9,1.4,15]] kg m^2,
# q(0) = 0, omega(0) = 0, k = 50, Gamma = diag(5,5,5,10,10,10) x 1e4, theta_hat(0) = 0.
name: paper
description: Wong, de Queiroz and Kapila, section 6 - cone trajectory, |q_d| = 1
mode: lockstep
duration_s: 120.0
rate_hz: 100.0
transport_delay_samples: 0
record: true
report: true
reference:
  trajectory: paper
controller:
  k_s: 49.0
  gamma: [50000.0, 50000.0, 50000.0, 100000.0, 100000.0, 100000.0]
  theta_hat0: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
plant:
  J_B: [20.0, 1.2, 0.9, 1.2, 17.0, 1.4, 0.9, 1.4, 15.0]
  sigma0: [0.0, 0.0, 0.0]
  omega0: [0.0, 0.0, 0.0]
  substeps: 4
