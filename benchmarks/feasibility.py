"""How near the first flight's prediction (`ilc-companion check`, ilc_companion/feasibility.py) is
to what a vehicle flies: for each mission, the predicted and the flown largest continuous error,
RMS and lag of flight 0, with the tracking-error limit raised so that every flight completes.

    python benchmarks/feasibility.py [--plants in-process,px4-rtk,arducopter] [--missions ...] [--speed 3]

The in-process SITL (calm air) is the vehicle the `mambo` class stands for; PX4 SIH and ArduCopter
SITL (../shared/autopilots, at --speed, skipped where absent) are checked against the `px4` and
`ardupilot` classes, which are their default gains and nothing fitted. Each line gives the ratio
predicted / flown, and the prediction's wall time beside the flight's.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from autopilots import ArduCopter, Px4Sih, missing  # noqa: E402
from reproduce_seed import run_session  # noqa: E402

from ilc_companion import feasibility  # noqa: E402
from ilc_companion.missions import load_mission  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CLASS_OF = {"in-process": "mambo", "px4-rtk": "px4", "arducopter": "ardupilot"}
# The bundled missions, and the fast ones flown as a staircase (what a position-only companion does).
MISSIONS = ("lemniscate", "circle", "rectangle", "figure-eight-3d", "lemniscate-fast", "circle-fast",
            "lemniscate-fast:hold", "circle-fast:hold")


def mission_text(name: str) -> str:
    base, _, variant = name.partition(":")
    text = (REPO / "missions" / f"{base}.yaml").read_text()
    if variant == "hold":
        text = re.sub(r"interpolation: \S+", "interpolation: hold", text)
        text = re.sub(r"feed_forward: \S+", "feed_forward: none", text)
    text = re.sub(r"max_tracking_error: \S+", "max_tracking_error: 20.0", text)
    text = re.sub(r"(\n  fence: \{min: )\[[^]]*\], max: \[[^]]*\]", r"\1[-30, -30, 0.3], max: [30, 30, 10]", text)
    return re.sub(r"iterations: \d+", "iterations: 0", text)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plants", default="in-process")
    parser.add_argument("--missions", default=",".join(MISSIONS))
    parser.add_argument("--speed", type=float, default=3.0, help="the real autopilots' --speed (default 3)")
    args = parser.parse_args()
    plants = args.plants.split(",")
    if missing() and any(p != "in-process" for p in plants):
        print(f"benchmarks/feasibility.py: skipping the real autopilots: {missing()}", file=sys.stderr)
        plants = [p for p in plants if p == "in-process"]
    print("plant       mission               largest error [m] pred/flown      RMS [m] pred/flown       "
          "lag [s] pred/flown   wall: prediction / flight")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for plant in plants:
            for name in args.missions.split(","):
                text = mission_text(name)
                path = folder / f"{name.replace(':', '-')}.yaml"
                path.write_text(text)
                started = time.monotonic()
                vehicle = feasibility.VEHICLE_CLASSES[CLASS_OF[plant]]
                p = feasibility.predict_first_flight(load_mission(str(path)), vehicle)
                predicted_in = time.monotonic() - started
                if plant == "in-process":
                    summary, _, wall = run_session(folder, text, None, ("--plant", "in-process", "--wind", "calm"),
                                                   check=False)
                else:
                    autopilot = (Px4Sih(folder / f"px4-{time.monotonic_ns()}", speed=args.speed, sensors="rtk")
                                 if plant == "px4-rtk" else ArduCopter(folder / f"ac-{time.monotonic_ns()}",
                                                                       speed=args.speed))
                    with autopilot:
                        summary, _, wall = run_session(folder, text, None, ("--connect", autopilot.connect),
                                                       check=False)
                if not summary["iterations"]:
                    print(f"{plant:11s} {name:21s} flight 0 did not finish: {summary['stop_reason']}", flush=True)
                    continue
                flown = summary["iterations"][0]
                lag = flown.get("lag_s")
                lags = (f"{p.lag:5.2f} / {lag:5.2f}" if p.lag is not None and lag is not None
                        else f"{p.lag} / {lag}")
                largest, rms = flown["max_error"], flown["rms_continuous"]
                print(f"{plant:11s} {name:21s} {p.continuous_largest:.3f} / {largest:.3f} "
                      f"({p.continuous_largest / largest:.2f}x)   {p.rms:.3f} / {rms:.3f} "
                      f"({p.rms / rms:.2f}x)   {lags}   {predicted_in:.2f} s / {wall:.1f} s "
                      f"({predicted_in / wall:.3f}x)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
