name: range-count
description: >
  The paper's law beyond its seven: convergence time against the link's range and the number of
  vehicles, each swarm gathering from the same 80 m box into a circle 8 m apart (circle-twenty.yaml),
  three seeds a cell, over an ideal link.  Up to 20 vehicles the circle forms within 50 s and no two
  come closer than 0.5 m; 40 in the same box converge slowly, or not in 60 s, and pass within 0.2-0.4 m
  of each other (the law has no collision avoidance): the campaign shows where that begins.
scenario: ../scenarios/circle-twenty.yaml
axes:
  vehicles.count: [5, 10, 20, 40]
  link.range_m: [40, 60, 120]
seeds: 3
metrics: [convergence_time_s, final_formation_error_m, min_separation_m, connectivity.mean_degree, passed]
expect:
  - {name: up-to-20-converge, metric: convergence_time_s, stat: max, at_most: 50, per: cell,
     where: {vehicles.count: [5, 10, 20]}}
  - {name: up-to-20-pass, metric: passed, stat: share, at_least: 1.0, where: {vehicles.count: [5, 10, 20]}}
