"""Sweeps on Ray (`ilc-companion sweep`): docs/learning.md's nine-seed figures from one command,
trials per minute with one worker against two, and a Ray Tune search against a mission's own
tuned settings.

    python benchmarks/sweeps.py [--only seeds,throughput,tune]

1. `ilc-companion sweep benchmarks/sweeps/nine_seeds.yaml`: each law's iteration 3 over nine seeds
   at 1 and 0.5 wp/s, as a multiple of the in-process noise floor (4 flights of one table, as
   benchmarks/learning_in_process.py measures it); and one trial's MSE list against `fly --plant
   in-process` with the same seed and settings (every digit).
2. benchmarks/sweeps/throughput.yaml (36 sessions) with --workers 1, then --workers 2: the trials
   per minute of each (the trials' phase, from Ray's start to the last result) and their ratio;
   beside it the machine's own: the same sessions as plain `fly` processes, one stream of 8
   against two at once (what two cores give two independent processes here).
3. benchmarks/sweeps/tune_fast.yaml: Ray Tune (ASHA) over lemniscate-fast's gain and low-pass,
   ranked by how fast a configuration learns (the sum of its session's MSE); its best against the
   mission's own settings flown with the same seed, by that sum and by the last flight's MSE.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from learning_in_process import floor

REPO = Path(__file__).resolve().parents[1]
SPECS = Path(__file__).resolve().parent / "sweeps"
FLEW = re.compile(r"flew (\d+) trials in ([\d.]+) s")
# One stream of 8 sessions as throughput.yaml's, each its own `fly` process, one after the other.
PLAIN_STREAM = """
import subprocess, sys
for seed in range(8):
    subprocess.run([sys.executable, "-m", "ilc_companion.cli", "fly", "--plant", "in-process", "--iterations", "2",
                    "--seed", str(seed), "--out", sys.argv[1], "--quiet", "--no-report"], check=True,
                   stdout=subprocess.DEVNULL)
"""


def sweep(spec: str, out: Path, *extra: str) -> tuple[list[dict], str, float]:
    """(rows of results.csv, the sweep's stderr, wall s) of one `ilc-companion sweep`."""
    started = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "ilc_companion.cli", "sweep", str(SPECS / spec), "--out", str(out),
                           *extra], cwd=REPO, capture_output=True, text=True)
    wall = time.monotonic() - started
    if done.returncode:
        raise SystemExit(f"sweep {spec} failed ({done.returncode}): {done.stderr[-2000:]}")
    with open(out / "results.csv", newline="") as handle:
        return list(csv.DictReader(handle)), done.stderr, wall


def fly_in_process(folder: Path, *argv: str) -> list[float]:
    subprocess.run([sys.executable, "-m", "ilc_companion.cli", "fly", "--plant", "in-process", "--out", str(folder),
                    "--quiet", "--no-report", *argv], cwd=REPO, check=True, capture_output=True)
    (run,) = folder.iterdir()
    return [e["mse"] for e in json.loads((run / "summary.json").read_text())["iterations"]]


def nine_seeds(folder: Path) -> None:
    rows, _, wall = sweep("nine_seeds.yaml", folder / "nine")
    print(f"nine seeds: {len(rows)} trials in {wall:.0f} s wall (one command)", flush=True)
    for speed in ("1.0", "0.5"):
        noise = floor(float(speed))
        for law in ("p-type", "p-type-filtered", "norm-optimal"):
            ratios = [float(r["mse_3"]) / noise for r in rows if r["speed"] == speed and r["law"] == law]
            print(f"{float(speed):g} wp/s {law:16s} iteration 3 over {len(ratios)} seeds: mean {np.mean(ratios):.2f}x "
                  f"the floor ({noise:.2e} m^2), {min(ratios):.2f}x to {max(ratios):.2f}x", flush=True)
    chosen = next(r for r in rows if r["speed"] == "1.0" and r["law"] == "norm-optimal" and r["seed"] == "4")
    flown = fly_in_process(folder / "fly", "--law", "norm-optimal", "--seed", "4", "--iterations", "3", "--set",
                           "learning.stop_on_criterion=false")
    swept = [float(chosen[f"mse_{k}"]) for k in range(4)]
    print(f"trial norm-optimal seed 4 at 1 wp/s against fly --plant in-process: identical {swept == flown} "
          f"({' '.join(repr(m) for m in swept)})", flush=True)


def throughput(folder: Path) -> None:
    rates = {}
    for workers in (1, 2):
        _, said, wall = sweep("throughput.yaml", folder / f"workers-{workers}", "--workers", str(workers))
        count, seconds = FLEW.search(said).groups()
        rates[workers] = int(count) / float(seconds) * 60
        print(f"{workers} worker{'s' if workers > 1 else ''}: {count} trials in {float(seconds):.1f} s "
              f"({rates[workers]:.1f} trials per minute; {wall:.1f} s with Ray's start)", flush=True)
    print(f"2 workers against 1: {rates[2] / rates[1]:.2f}x the trials per minute", flush=True)
    plain = {}
    for streams in (1, 2):
        started = time.monotonic()
        flying = [subprocess.Popen([sys.executable, "-c", PLAIN_STREAM, str(folder / f"plain-{streams}-{i}")],
                                   cwd=REPO) for i in range(streams)]
        for process in flying:
            process.wait()
        plain[streams] = 8 * streams / (time.monotonic() - started) * 60
    print("without Ray, 2 streams of 8 plain fly processes against 1: "
          f"{plain[2] / plain[1]:.2f}x the sessions per "
          f"minute ({plain[1]:.1f} and {plain[2]:.1f})", flush=True)


def tune(folder: Path) -> None:
    rows, _, wall = sweep("tune_fast.yaml", folder / "tune")
    own = fly_in_process(folder / "own", "--mission", "lemniscate-fast")
    full = [r for r in rows if r.get(f"mse_{len(own) - 1}") and not r["error"]]  # flown to the end
    best = min(full, key=lambda r: float(r["figure"]))
    flights = sum(sum(1 for k in range(len(own)) if r.get(f"mse_{k}")) for r in rows)
    print(f"tune: {len(rows)} configurations, {flights} flights of the {len(rows) * len(own)} a full search flies "
          f"(ASHA stopped the rest), {wall:.0f} s wall; best gain {float(best['gain']):.3g}, q_bandwidth "
          f"{float(best['options.q_bandwidth']):.3g}: MSE summed over the session {float(best['figure']):.4g} m^2 "
          f"against the mission's own {sum(own):.4g} m^2 (as good or better: {float(best['figure']) <= sum(own)}); "
          f"last MSE {float(best['mse_last']):.3g} against {own[-1]:.3g} m^2", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default="seeds,throughput,tune", help="which parts (default all)")
    parts = set(parser.parse_args().only.split(","))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        if "seeds" in parts:
            nine_seeds(folder)
        if "throughput" in parts:
            throughput(folder)
        if "tune" in parts:
            tune(folder)
    return 0


if __name__ == "__main__":
    sys.exit(main())
