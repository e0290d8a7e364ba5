name: partition-heals
description: >
  The seven of seven.yaml, split into two groups that cannot hear each other from 3 s to 11 s: each
  group forms on its own virtual leader (the error peaks near 45 m), and when the partition heals the
  swarm re-forms as one, 10.4 s after.
seed: 7
duration_s: 40
rate_hz: 50
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
link: {range_m: 100}  # (at 30-80 m the halves, formed apart, drift out of each other's range for good)
faults:
  - name: split
    type: partition
    at_s: 3
    until_s: 11
    groups: [[1, 2, 3], [4, 5, 6, 7]]
    expect: {recovers_within_s: 20}
expect: {converged_within_s: 35, formation_error_m: 0.05}
