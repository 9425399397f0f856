# 36 short sessions: trials per minute with one worker against two (benchmarks/sweeps.py); enough
# that the minute Ray takes to settle (its agents start beside the first trials) is not what is measured.
mission: lemniscate
iterations: 2
plant: in-process
axes:
  seed: {from: 0, to: 35}
