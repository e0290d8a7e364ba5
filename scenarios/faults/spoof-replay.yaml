name: spoof-replay
description: >
  Three adversaries, each its own OS process sending to the vehicles' UDP ports, after the swarm has
  formed: at 20 s one forges vehicle 3's state for 8 s (vehicle 3 where it is, 10 m north), at 31 s one
  re-sends vehicle 5's captured frames for 4 s, at 37 s one babbles 2000 frames a second claiming
  sysid 200 for 3 s.  Unsigned, vehicles 1 and 2 believe the forged vehicle 3 and the whole swarm
  follows it north (it drifts some 7 m in the 8 s, together: the formation error barely shows it), and
  the run FAILS its expectations (exit 1): that is the vulnerability shown.  With `--signing-key KEY` (`swarm-emu keygen KEY` first) every
  forged, replayed and babbled frame is refused, counted in summary.json (frames_rejected), and the run
  passes.
seed: 7
duration_s: 45
rate_hz: 50
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
link: {range_m: 30}
transport: mavlink
clock: realtime
faults:
  - {name: spoof-3, type: spoof, at_s: 20, duration_s: 8, sysid: 3, offset_m: [10, 0, 0], to: [1, 2],
     expect: {max_drift_m_during: 1.0, max_formation_error_m_during: 0.5}}
  - {name: replay-5, type: replay, at_s: 31, duration_s: 4, sysid: 5, expect: {max_drift_m_during: 1.0}}
  - {name: babble-200, type: babble, at_s: 37, duration_s: 3, sysid: 200, rate_hz: 2000,
     expect: {max_formation_error_m_during: 0.5}}
expect: {formation_error_m: 0.05}
