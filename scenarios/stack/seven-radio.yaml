name: seven-radio
description: >
  The seven of seven.yaml on serial telemetry radios at 57,600 baud, as SiK radios would carry them:
  each vehicle's swarm link is a serial port that `swarm-emu radio` makes (a pty named
  {radio}/<id>), one radio on the air at a time.  A 57,600-baud channel carries 5,760 B/s, so each
  vehicle sends 2 states a second (7 x 2 x 245 B = 3.4 kB/s, 60% of the air) and steers by them.
  `swarm-emu radio scenarios/stack/seven-radio.yaml --model scenarios/stack/radio-model.yaml`, then
  `swarm-emu up scenarios/stack/seven-radio.yaml`; `swarm-emu fit-link RUN` fits what the radios did.
seed: 7
duration_s: 40
rate_hz: 50
vehicles:
  count: 7
  initial: {box_m: [[-15, -15, 0], [15, 15, 30]], speed_mps: 1.0, attitude_deg: 20}
formation: {shape: yuan-v7, unit_m: 10}
link:
  range_m: 40          # the radios' to apply; swarm-emu only checks deliveries against it
  tx_rate_hz: 2
  external: {swarm_link: true}
transport: mavlink
mavlink:
  gcs: none
  swarm_link: {endpoint: "serial:{radio}/{id}:57600"}
clock: realtime
expect: {converged_within_s: 38, formation_error_m: 0.2}
