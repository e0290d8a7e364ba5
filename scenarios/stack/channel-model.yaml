name: channel-model
description: >
  The link `swarm-emu channel` applies to seven-external.yaml's frames: 30 m range, 40 ms + normal
  jitter of 5 ms, Gilbert loss (good -> bad 0.03, bad -> good 0.3: bursts of 3.3 frames on average,
  9% lost overall).  `swarm-emu fit-link RUN` should find these again.
seed: 11
duration_s: 30
rate_hz: 50
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
link:
  range_m: 30
  delay: {base_ms: 40, jitter_ms: 5, distribution: normal}
  loss: {model: gilbert-elliott, p: 0.03, r: 0.3, loss_bad: 1.0, loss_good: 0.0}
