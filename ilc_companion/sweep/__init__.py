"""Sweeps: tune a law over many learning sessions, each flown as `fly` flies it, as Ray tasks on
this machine or a Ray cluster (`ilc-companion sweep SPEC.yaml`; docs/sweeps.md).

    spec.py     the spec: base mission, plant, axes; the trials it gives and each trial's fly command line
    trials.py   one trial: a session flown by fly's own code, and its row of results
    runner.py   the trials as Ray tasks; finished ones are not flown again
    results.py  results.csv (and .parquet), sweep.md with its plots
"""
