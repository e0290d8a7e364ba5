name: seven
description: Seven AUVs form the V of Yuan et al. (fig. 1.2) under eq. (1.2), a = b = 1, chi = 0.3, range 30 m
seed: 7
duration_s: 30
rate_hz: 50
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
control: {a: 1.0, b: 1.0, chi_x: 0.3, chi_v: 0.3}
link:
  range_m: 30
  delay: {base_ms: 0, jitter_ms: 0, acoustic: false}
  loss: {model: none}
transport: zenoh
clock: realtime
faults: []
expect: {converged_within_s: 25, formation_error_m: 0.05}
