# The paper scenario (section 6) with hardware in the loop, in lockstep: hil_bridge in the
# plant's place, linked over udp to hw_emulator --lockstep (the same rigid-body plant behind
# the device side of docs/hil_protocol.md, one period of virtual time per answered sample).
# Records the same numbers as `attitude-stack run paper` (tested). Controller and reference
# sections are those of paper.yaml. A real device must announce STEP in its HELLO frame.
name: hil_lockstep
description: paper scenario through the HIL bridge and a stepping hw_emulator over udp, lockstep
mode: lockstep
duration_s: 120.0
rate_hz: 100.0
record: true
report: true
plant_kind: hil
hil:
  transport: udp
  start_emulator: true
  stale_timeout_s: 0.1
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
