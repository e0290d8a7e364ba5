name: seven-lossy-ramp
description: >
  Seven AUVs whose link fades with distance - no loss within 15 m, rising linearly to 80% at the
  30 m range edge - with 20 ms +- 5 ms delay; vehicle 1's transmitter is weaker (range 25 m, one way).
seed: 7
duration_s: 40
rate_hz: 50
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
link:
  range_m: 30
  delay: {base_ms: 20, jitter_ms: 5, distribution: uniform}
  loss: {model: range, loss_start_m: 15, loss_at_range: 0.8}
  pairs:
    - {src: 1, dst: "*", range_m: 25}
clock: lockstep
expect: {converged_within_s: 35, formation_error_m: 0.1}
convergence: {position_tol_m: 0.1, velocity_tol_mps: 0.15, attitude_tol_deg: 1.0}
