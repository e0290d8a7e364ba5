name: loss-storm
description: >
  A burst-loss storm: from 5 s to 15 s every frame is lost with probability 0.8 on top of the link's
  own model; the swarm limps through it on stale states and re-forms after.
seed: 7
duration_s: 40
rate_hz: 50
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
link: {range_m: 30, stale_after_s: 0.5}
faults:
  - {name: storm, type: loss_burst, at_s: 5, duration_s: 10, loss: 0.8, expect: {recovers_within_s: 20}}
expect: {converged_within_s: 35, formation_error_m: 0.05}
