name: circle-twenty
description: Twenty AUVs gather from a wide box into a horizontal circle with 8 m spacing
seed: 20
duration_s: 60
rate_hz: 50
vehicles:
  count: 20
  initial: {box_m: [[-40, -40, 5], [40, 40, 25]], speed_mps: 0.5, attitude_deg: 15}
formation: {shape: circle, unit_m: 8}
control: {a: 1.0, b: 1.0, chi_x: 0.3, chi_v: 0.3}
limits: {max_speed_mps: 2.0, max_rate_dps: 30}
link: {range_m: 40}
expect: {converged_within_s: 50, formation_error_m: 0.05, min_separation_m: 0.5}
