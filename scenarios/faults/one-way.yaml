name: one-way
description: >
  A one-way link: from 2 s to 12 s vehicles 2 and 3 no longer hear vehicle 1 (vehicle 1 still hears
  them). The consensus graph is directed for those ten seconds; the swarm re-forms after.
seed: 7
duration_s: 40
rate_hz: 50
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
link: {range_m: 30}
faults:
  - {name: deaf-to-1, type: one_way, at_s: 2, until_s: 12, src: [1], dst: [2, 3], expect: {recovers_within_s: 25}}
expect: {converged_within_s: 35, formation_error_m: 0.05}
