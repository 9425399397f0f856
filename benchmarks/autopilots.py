"""Fly the seed lemniscate against the real autopilots of ../shared/autopilots and print, for each
autopilot x sensors x law: the MSE per iteration, the noise floor, the reduction and the wall time.

    python benchmarks/autopilots.py [--configs px4-rtk,px4-stock,arducopter] [--laws p-type,norm-optimal]
                                    [--floor-flights 4] [--speed 5]

Each session is one `ilc-companion fly --connect` (6 flights: the autopilot alone, then 5 learning
iterations), against an autopilot started the moment the companion is, as a user would. The floor
is measured by flying the reference table --floor-flights times without learning (the spread
between those flights is what no law removes); the bracket the companion itself estimated
(summary.json `noise_floor`) is printed beside it. For PX4 it also prints the true height during
every stream, from the ground truth in PX4's ULog (vehicle_local_position_groundtruth).
PX4 with its stock (GPS-class) sensors flies `lemniscate-gps`; the others the seed's `lemniscate`.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from autopilots import ArduCopter, Px4Sih, ground_truth_heights, missing  # noqa: E402
from reproduce_seed import first_at, mission_text, noise_floor, run_session  # noqa: E402

from ilc_companion.progress import format_floor, format_mse  # noqa: E402

REPO_MISSIONS = Path(__file__).resolve().parents[1] / "missions"
CONFIGS = {
    # name: (autopilot factory, bundled mission, the laws flown)
    "px4-rtk": (lambda workdir, speed: Px4Sih(workdir, speed=speed, sensors="rtk"), "lemniscate",
                ("p-type", "norm-optimal")),
    "px4-stock": (lambda workdir, speed: Px4Sih(workdir, speed=speed, sensors="stock"), "lemniscate-gps",
                  ("mission", "p-type", "norm-optimal")),
    "arducopter": (lambda workdir, speed: ArduCopter(workdir, speed=speed), "lemniscate",
                   ("p-type", "norm-optimal")),
}
# "mission": the mission's own law; the others with their tuned defaults (p-type's is the seed's, Γ = 0.2).
LAWS = ("mission", "p-type", "norm-optimal")


def session(folder: Path, config: str, law: str, iterations: int, speed: float, gain: str | None = None):
    start_autopilot, base, _ = CONFIGS[config]
    if law == "mission":
        text = (REPO_MISSIONS / f"{base}.yaml").read_text().replace("iterations: 5", f"iterations: {iterations}")
    else:
        text = mission_text(1.0, law, iterations, base=base, gain=gain)
    workdir = folder / f"{config}-{time.monotonic_ns()}"
    with start_autopilot(workdir, speed) as autopilot:
        summary, run, wall = run_session(folder, text, "1", ("--connect", autopilot.connect), check=False)
    heights = None
    if isinstance(autopilot, Px4Sih) and autopilot.ulogs():
        t, h = map(np.array, ground_truth_heights(autopilot.ulogs()[-1]))
        rows = 43
        heights = [h[(t >= e["t0"]) & (t <= e["t0"] + rows / e["waypoint_rate"])] for e in summary["iterations"]]
    return summary, run, wall, heights


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", default=",".join(CONFIGS))
    parser.add_argument("--laws", default=",".join(LAWS), help="of mission, p-type, norm-optimal (each config "
                                                                  "flies those it lists)")
    parser.add_argument("--floor-flights", type=int, default=4)
    parser.add_argument("--speed", type=float, default=5.0, help="the autopilots' --speed (default 5)")
    args = parser.parse_args()
    if missing():
        print(f"benchmarks/autopilots.py: {missing()}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for config in args.configs.split(","):
            floor = None
            if args.floor_flights >= 2:
                summary, run, wall, _ = session(folder, config, "p-type", args.floor_flights - 1, args.speed,
                                                gain="[0.0, 0.0, 0.0, 0.0]")
                if len(summary["iterations"]) >= 2:
                    floor = noise_floor(run, summary)
                same = " ".join(format_mse(e["mse"]) for e in summary["iterations"])
                print(f"{config}: noise floor (spread of {len(summary['iterations'])} flights of the same table, "
                      f"MSE {same}) {format_mse(floor)} m^2; the companion's estimate "
                      f"{format_floor(summary['noise_floor'])}; {wall:.0f} s wall", flush=True)
            for law in [law for law in CONFIGS[config][2] if law in args.laws.split(",")]:
                summary, run, wall, heights = session(folder, config, law, 5, args.speed)
                mse = [e["mse"] for e in summary["iterations"]]
                if not mse:
                    print(f"{config:10s} {law:13s} no flight finished ({wall:.0f} s wall): {summary['stop_reason']}",
                          flush=True)
                    continue
                reduction = mse[0] / mse[-1]
                within = f"; 2x floor first at iteration {first_at(summary, 2 * floor)}" if floor else ""
                height = ""
                if heights:
                    height = ("; true height in the streams " + f"{min(h.min() for h in heights):.3f}.."
                              f"{max(h.max() for h in heights):.3f} m")
                print(f"{config:10s} {law:13s} MSE " + " ".join(format_mse(m) for m in mse)
                      + f"  (x{reduction:.1f} first to last; floor estimate {format_floor(summary['noise_floor'])}"
                      f"{within}{height}; {len(mse)} flights, {wall:.0f} s wall at {args.speed:g}x); "
                      f"stop: {summary['stop_reason']}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
