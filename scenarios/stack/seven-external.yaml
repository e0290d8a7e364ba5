name: seven-external
description: >
  The seven of seven.yaml with a comms stack under test in the loop: every vehicle hands its frames
  to the stack at 127.0.0.1:15500 and takes what it delivers at its port (14700 + id); its true state
  goes to 127.0.0.1:15510 every step (the truth feed).  Put any stack there, or swarm-emu's own:
  `swarm-emu channel scenarios/stack/seven-external.yaml --model scenarios/stack/channel-model.yaml`.
seed: 7
duration_s: 30
rate_hz: 50
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
link:
  range_m: 30      # the stack's to apply; swarm-emu only checks deliveries against it
  external: {send_to: "127.0.0.1:15500", truth_to: "127.0.0.1:15510"}
transport: mavlink
mavlink: {base_port: 14700, gcs: none}
clock: realtime
expect: {converged_within_s: 28, formation_error_m: 0.1}
