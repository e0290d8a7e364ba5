name: range-count
description: >
  The paper's law beyond its seven: convergence time against the link's range and the number of
  vehicles, each swarm gathering from the same 80 m box into a circle 8 m apart (circle-twenty.yaml),
  three seeds a cell, over an ideal link.  Five vehicles converge within 25 s at every range.  From ten
  on, a longer range (more neighbours, a harder pull) brings vehicles within centimetres of each other
  (the law has no collision avoidance: min_separation_m fails), twenty do not settle within the 60 s
  past a 40 m range, and forty fail everywhere: the campaign maps where the paper's seven stop
  generalising.
scenario: ../scenarios/circle-twenty.yaml
axes:
  vehicles.count: [5, 10, 20, 40]
  link.range_m: [40, 60, 120]
seeds: 3
metrics: [convergence_time_s, final_formation_error_m, min_separation_m, connectivity.mean_degree, passed]
expect:
  - {name: five-converge-at-every-range, metric: convergence_time_s, stat: max, at_most: 30, per: cell,
     where: {vehicles.count: 5}}
  - {name: five-pass, metric: passed, stat: share, at_least: 1.0, where: {vehicles.count: 5}}
  - {name: forty-fail-everywhere, metric: passed, stat: share, at_most: 0.0, where: {vehicles.count: 40}}
