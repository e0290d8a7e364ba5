name: acoustic-rate-loss
description: >
  The acoustic link of seven-acoustic.yaml (sound at 1500 m/s, a 4800 bit/s modem, Gilbert-Elliott
  bursts): how convergence depends on how often each vehicle sends its state and on how often the
  channel falls into its bad state; three seeds a cell.
scenario: ../scenarios/seven-acoustic.yaml
axes:
  link.tx_rate_hz: [0.5, 1.0, 2.0]
  link.loss.p: [0.02, 0.05, 0.1]
seeds: 3
expect:
  - {name: converges-at-1-hz-and-up, metric: passed, stat: share, at_least: 1.0, per: cell,
     where: {link.tx_rate_hz: [1.0, 2.0]}}
  - {name: delivered, metric: delivered_share, stat: min, at_least: 0.5}
