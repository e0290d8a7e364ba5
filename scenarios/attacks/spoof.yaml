name: spoof
description: >
  The seven of seven.yaml over MAVLink/UDP, for a spoofing experiment.  Run it, and while it runs
  `swarm-emu attack RUN --kind spoof --sysid 3`: unsigned, vehicle 3's neighbours steer by a vehicle 3
  that is not there and the formation fails its expectations.  Run it again with `--signing-key KEY`
  (`swarm-emu keygen KEY` first) under the same attack: every forged frame is refused, counted in
  summary.json (frames_rejected), and the swarm forms as if unattacked.
seed: 7
duration_s: 30
rate_hz: 50
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
control: {a: 1.0, b: 1.0, chi_x: 0.3, chi_v: 0.3}
link:
  range_m: 30
transport: mavlink
clock: realtime
expect: {converged_within_s: 25, formation_error_m: 0.05}
