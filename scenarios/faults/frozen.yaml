name: frozen
description: >
  Vehicle 3's process is stopped (SIGSTOP) at 26 s, once the swarm has formed, and continued (SIGCONT)
  at 30 s: for 4 s it is a silent, stale vehicle, the age of its state grows at its neighbours, and
  then it resumes where it stopped, at the current time.  A process fault in real time: `swarm-emu up`.
seed: 7
duration_s: 50
rate_hz: 50
clock: realtime
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
limits: {max_accel_mps2: 2.0}
link: {range_m: 30}
faults:
  - {name: freeze-3, type: freeze, at_s: 26, duration_s: 4, vehicles: [3],
     expect: {recovers_within_s: 15, others_max_formation_error_m: 1.0}}
expect: {formation_error_m: 0.05}
