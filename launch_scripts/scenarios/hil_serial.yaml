# The paper scenario (section 6) with hardware in the loop: hil_bridge in the plant's place,
# linked over serial to hw_emulator (the same rigid-body plant behind the device side of the
# protocol, docs/hil_protocol.md), in real time (hil_lockstep.yaml: the same in lockstep).
# Controller and reference sections are those of paper.yaml. With start_emulator: true the
# launcher picks free loopback ports (udp), makes a pty pair (serial) and writes a fresh
# per-run key into the run folder. For a real device: start_emulator: false,
# key_file: <path, mode 600>, and the addresses.
name: hil_serial
description: paper scenario through the HIL bridge and hw_emulator over serial
mode: realtime
duration_s: 60.0
rate_hz: 100.0
record: true
report: true
plant_kind: hil
hil:
  transport: serial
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
