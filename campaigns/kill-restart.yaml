name: kill-restart
description: >
  A process fault, in lockstep (each point exactly on its steps, and reproducible): vehicle 4's
  process is killed once the swarm has formed and a new one started from its last reported state
  after 2 or 5 s; vehicle 6 reboots at 42 s.  The swarm must take vehicle 4 back every time.
scenario: ../scenarios/faults/kill-restart.yaml
mode: lockstep
axes:
  faults[0].at_s: [26, 34]
  faults[0].duration_s: [2, 5]
seeds: 2
expect:
  - {name: rejoins, metric: faults.kill-4.recovery_s, stat: max, at_most: 15, per: cell}
  - {name: passes, metric: passed, stat: share, at_least: 1.0}
