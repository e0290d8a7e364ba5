name: seven-external-zenoh
description: >
  seven-external.yaml's swarm with a comms stack on Zenoh: every vehicle puts its frames on
  swarm/<run>/<id>/tx and takes what the stack puts on swarm/<run>/<id>/rx; the truth feed is on
  swarm/<run>/*/truth.  The stack connects with the run's external credentials
  (RUN/private/zenoh-external.json5), which may put on */rx:
  `swarm-emu channel scenarios/stack/seven-external-zenoh.yaml --model scenarios/stack/channel-model.yaml --run RUN`.
seed: 7
duration_s: 30
rate_hz: 50
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
link:
  range_m: 30      # the stack's to apply; swarm-emu only checks deliveries against it
  external: {zenoh: true}
transport: zenoh
mavlink: {gcs: none}
clock: realtime
expect: {converged_within_s: 28, formation_error_m: 0.1}
