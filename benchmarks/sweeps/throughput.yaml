# Twelve short sessions: trials per minute with one worker against two (benchmarks/sweeps.py).
mission: lemniscate
iterations: 2
plant: in-process
axes:
  seed: {from: 0, to: 11}
