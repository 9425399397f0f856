# docs/learning.md's nine-seed figures: the seed's session in-process, each law with its tuned
# defaults, every flight flown, over nine noise seeds, at 1 and 0.5 waypoints per second.
#   ilc-companion sweep benchmarks/sweeps/nine_seeds.yaml
mission: lemniscate
iterations: 3
plant: in-process
rank_by: mse-at-3
axes:
  speed: [1.0, 0.5]
  law: [p-type, p-type-filtered, norm-optimal]
  seed: {from: 0, to: 8}
  set.learning.stop_on_criterion: [false]
