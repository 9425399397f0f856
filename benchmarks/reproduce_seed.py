"""Reproduce the seed paper's experiment on the bundled SITL (`lab` profile) and compare laws.

    python benchmarks/reproduce_seed.py [--laws p-type,p-type-filtered,norm-optimal] [--rates 1,0.5]
                                        [--floor-flights 4] [--speed F]

For each waypoint rate and law it runs a whole `ilc-companion fly` session (the seed's lemniscate,
5 learning iterations, all of them flown) and prints the MSE of the autopilot alone (iteration 0)
and after each iteration. It also measures the non-repeatable noise floor, by flying the reference
table several times without learning: the spread between those flights is what no law can remove.
And it prints the wall time of the seed's whole session at the default speed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ilc_companion.run_directory import read_rows

REPO = Path(__file__).resolve().parents[1]
LAWS = ("p-type", "p-type-filtered", "norm-optimal")  # the seed's law exactly as published, then the better ones


def mission_text(rate: float, law: str, iterations: int, base: str | None = None, gain: str | None = None) -> str:
    """A bundled lemniscate mission (`base`, or the seed's at this rate) flying `law` with its tuned
    options and gain (ilc_companion/laws: the defaults), or with `gain` if given."""
    base = (REPO / "missions" / (f"{base}.yaml" if base else "lemniscate.yaml" if rate == 1.0
                                 else "lemniscate-slow.yaml")).read_text()
    lines = []
    for line in base.splitlines():
        stripped = line.strip()
        if stripped.startswith(("options:", "gain:")):
            continue  # the mission's were for its own law
        if stripped.startswith("law:"):
            line = f"  law: {law}" + (f"\n  gain: {gain}" if gain else "")
        elif stripped.startswith("iterations:"):
            line = f"  iterations: {iterations}"
        elif stripped.startswith("waypoint_rate:"):
            line = f"  waypoint_rate: {rate:g}"
        lines.append(line)
    return "\n".join(lines) + "\n"


def run_session(folder: Path, text: str, speed: str | None, extra: tuple = (),
                check: bool = True) -> tuple[dict, Path, float]:
    """One `fly` session of mission `text`: (summary, run directory, wall s). With check=False a
    session that stopped early (exit 1) is returned too: its summary says why."""
    path = folder / f"mission-{time.monotonic_ns()}.yaml"
    path.write_text(text)
    out = folder / "runs"
    out.mkdir(exist_ok=True)
    before = set(out.iterdir())
    started = time.monotonic()
    subprocess.run([sys.executable, "-m", "ilc_companion.cli", "fly", "--mission", str(path), "--out", str(out),
                    *(("--speed", speed) if speed else ()), "--quiet", "--no-report", *extra], check=check, cwd=REPO,
                   stdout=subprocess.DEVNULL)
    wall = time.monotonic() - started
    run = (set(out.iterdir()) - before).pop()
    return json.loads((run / "summary.json").read_text()), run, wall


TARGET_MSE = 1e-4  # m^2: the best law's target, within 5 iterations


def first_at(summary: dict, level: float):
    """The first iteration whose MSE is at or below `level` (None if none is)."""
    return next((e["index"] for e in summary["iterations"] if e["mse"] <= level), None)


def noise_floor(run: Path, summary: dict) -> float:
    """Unbiased mean square deviation of each flight's row positions from their mean (same table)."""
    rows = np.array([read_rows(run / e["rows"])[1:] for e in summary["iterations"]])
    deviation = rows - rows.mean(axis=0)
    return float((deviation ** 2).sum(axis=0).mean() / (len(rows) - 1))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--laws", default=",".join(LAWS))
    parser.add_argument("--rates", default="1,0.5")
    parser.add_argument("--floor-flights", type=int, default=4)
    parser.add_argument("--speed", default=None,
                        help="pace of the bundled SITL (default fly's: exact lockstep, as fast as it goes)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for rate in [float(r) for r in args.rates.split(",")]:
            floor = None
            if args.floor_flights >= 2:
                text = mission_text(rate, "p-type", args.floor_flights - 1, gain="[0.0, 0.0, 0.0, 0.0]")
                summary, run, _ = run_session(folder, text, args.speed)
                if len(summary["iterations"]) >= 2:
                    floor = noise_floor(run, summary)
                print(f"{rate:g} waypoint/s: noise floor (spread of {len(summary['iterations'])} flights of the "
                      f"same table) MSE {floor:.2e} m^2" if floor is not None else f"{rate:g} wp/s: floor n/a",
                      flush=True)
            for law in args.laws.split(","):
                summary, run, wall = run_session(folder, mission_text(rate, law, 5), args.speed)
                mse = [e["mse"] for e in summary["iterations"]]
                target = first_at(summary, TARGET_MSE)
                within = f"; 2x floor first at iteration {first_at(summary, 2 * floor)}" if floor else ""
                print(f"{rate:g} waypoint/s {law:16s} MSE " + " ".join(f"{m:.2e}" for m in mse)
                      + f"  (last {mse[-1]:.2e} m^2; {TARGET_MSE:g} first at iteration {target}{within}; "
                        f"session {wall:.0f} s wall at {f'{args.speed}x' if args.speed else 'exact lockstep'}); stop: "
                        f"{summary['stop_reason']}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
