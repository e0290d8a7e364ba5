name: radio-model
description: >
  The link `swarm-emu radio` applies to seven-radio.yaml's frames once they are on the air: 40 m
  range, 20 ms + normal jitter of 3 ms, 5% Bernoulli loss.  The air time (245 B at 57,600 baud:
  43 ms) and the wait for the shared channel come on top; `swarm-emu fit-link RUN` sees all of it.
seed: 13
duration_s: 40
rate_hz: 50
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
link:
  range_m: 40
  delay: {base_ms: 20, jitter_ms: 3, distribution: normal}
  loss: {model: bernoulli, p: 0.05}
