name: seven-acoustic
description: >
  The paper's seven AUVs over an acoustic link - sound travels 1500 m/s, a 4800 bit/s half-duplex
  modem sends a 245-byte ODOMETRY in about 0.4 s, each vehicle sends one state a second, and frames
  are lost in Gilbert-Elliott bursts (about 9% on average). The V still forms; summary.json compares
  its convergence with the same swarm over a perfect link.
seed: 7
duration_s: 60
rate_hz: 50
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
control: {a: 1.0, b: 1.0, chi_x: 0.3, chi_v: 0.3}
link:
  range_m: 30
  delay: {base_ms: 50, jitter_ms: 10, distribution: normal, acoustic: true, sound_speed_mps: 1500}
  bit_rate_bps: 4800
  queue_frames: 4
  tx_rate_hz: 1
  stale_after_s: 3.0
  loss: {model: gilbert-elliott, p: 0.05, r: 0.5, loss_bad: 0.9, loss_good: 0.01}
clock: lockstep
expect: {converged_within_s: 55, formation_error_m: 0.5}
convergence: {position_tol_m: 0.5, velocity_tol_mps: 0.2, attitude_tol_deg: 2.0}
