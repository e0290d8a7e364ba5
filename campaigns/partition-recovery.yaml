name: partition-recovery
description: >
  How the swarm's recovery grows with a partition's length, at three loss rates: the seven of
  partition-heals.yaml split in two groups from 3 s on, for 2 to 14 s, over a Bernoulli link; five
  seeds a cell.  Recovery is the time from the partition's end until the formation error is back
  under tolerance.
scenario: ../scenarios/faults/partition-heals.yaml
set:
  link.loss.model: bernoulli
  faults[0].until_s: null
axes:
  faults[0].duration_s: {from: 2, to: 14, step: 4}
  link.loss.p: [0.0, 0.1, 0.3]
seeds: 5
expect:
  - {name: every-cell-recovers, metric: faults.split.recovery_s, stat: p95, at_most: 20, per: cell}
  - {name: passes, metric: passed, stat: share, at_least: 0.95}
