# Ray Tune over the gain and the low-pass of lemniscate-fast's law, ASHA stopping poor
# configurations after three flights (benchmarks/sweeps.py compares it with the mission's own).
mission: lemniscate-fast
plant: in-process
search: tune
samples: 24
grace: 3
rank_by: mse-sum  # how fast it learns: the sum of the session's MSE
axes:
  gain: {low: 0.2, high: 1.5}
  options.q_bandwidth: {low: 0.05, high: 0.5}
