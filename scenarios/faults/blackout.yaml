name: blackout
description: >
  Vehicle 4's modem goes silent from 4 s to 10 s (it hears nothing and is heard by no one): it coasts
  on its last command while the others form without it, and it is taken back when it speaks again.
seed: 7
duration_s: 40
rate_hz: 50
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
link: {range_m: 30}
faults:
  - name: silent-4
    type: blackout
    at_s: 4
    duration_s: 6
    vehicles: [4]
    expect: {recovers_within_s: 25}
expect: {converged_within_s: 35, formation_error_m: 0.05}
