name: stuck-and-thruster
description: >
  Two vehicle faults after the swarm has formed: vehicle 5 keeps broadcasting the state it had at
  14 s for 4 s (a stuck navigation output), then vehicle 2's thrusters lose 80% of their authority
  from 22 s to 30 s.
seed: 7
duration_s: 45
rate_hz: 50
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
limits: {max_accel_mps2: 2.0}
link: {range_m: 30}
faults:
  - {name: stuck-5, type: stuck, at_s: 14, duration_s: 4, vehicles: [5], expect: {recovers_within_s: 15}}
  - {name: weak-2, type: thruster, at_s: 22, until_s: 30, vehicles: [2], fraction: 0.2, expect: {recovers_within_s: 12}}
expect: {formation_error_m: 0.05}
