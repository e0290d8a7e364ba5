name: line-five
description: Five AUVs in a line abreast, 6 m apart, at the paper's gains (a line survey pattern)
seed: 5
duration_s: 30
rate_hz: 50
vehicles:
  count: 5
  initial: {box_m: [[-10, -10, 5], [10, 10, 15]], speed_mps: 0.5, attitude_deg: 10}
formation: {shape: line, unit_m: 6}
link: {range_m: 30}
expect: {converged_within_s: 25, formation_error_m: 0.05}
