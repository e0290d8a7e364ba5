name: field-cells
description: >-
  Twelve AUVs spread over a 120 m field, range 25 m, a lossy link, and range-limited delivery: each
  frame goes only to the vehicles whose cells can be in range (link.cells; docs/link-model.md)
seed: 3
duration_s: 20
rate_hz: 20
vehicles:
  count: 12
  initial: {box_m: [[-60, -60, 5], [60, 60, 15]], speed_mps: 0.5, attitude_deg: 10}
formation: {shape: circle, unit_m: 20}
control: {a: 1.0, b: 1.0, chi_x: 0.3, chi_v: 0.3}
limits: {max_speed_mps: 2.0}
link:
  range_m: 25
  delay: {base_ms: 20, jitter_ms: 2, distribution: normal}
  loss: {model: bernoulli, p: 0.05}
  cells: {margin_m: 2.0}
