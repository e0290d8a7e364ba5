name: kill-restart
description: >
  Vehicle 4's process is killed (SIGKILL) at 26 s, once the swarm has formed, and a new process of it
  starts at 31 s from the last state the killed one reported; its neighbours take it back and the
  swarm forms again.  Vehicle 6 crashes and reboots at once at 42 s (restart: no down time).  A process
  fault: `swarm-emu up` only (lockstep: exactly on its steps, and two runs are identical).
seed: 7
duration_s: 55
rate_hz: 50
clock: lockstep
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
limits: {max_accel_mps2: 2.0}
link: {range_m: 30}
faults:
  - {name: kill-4, type: kill, at_s: 26, duration_s: 5, vehicles: [4],
     expect: {recovers_within_s: 15, others_max_formation_error_m: 1.0}}
  - {name: reboot-6, type: restart, at_s: 42, vehicles: [6], expect: {recovers_within_s: 10}}
expect: {formation_error_m: 0.05}
