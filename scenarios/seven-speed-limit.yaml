name: seven-speed-limit
description: The paper's second case - seven AUVs with a maximum speed and turn rate; the V still forms, later
seed: 7
duration_s: 60
rate_hz: 50
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
control: {a: 1.0, b: 1.0, chi_x: 0.3, chi_v: 0.3}
limits: {max_speed_mps: 1.0, max_rate_dps: 10, max_accel_mps2: 0.5}
link:
  range_m: 30
  delay: {base_ms: 0, jitter_ms: 0, acoustic: false}
  loss: {model: none}
transport: zenoh
clock: realtime
faults: []
expect: {converged_within_s: 55, formation_error_m: 0.05}
