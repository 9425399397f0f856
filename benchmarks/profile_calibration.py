"""MSE of the seed's lemniscate flown by the closed autopilot alone in each disturbance profile,
in-process (no MAVLink, no companion): the calibration the README's profile table states.

    python benchmarks/profile_calibration.py [--seeds 3]

The vehicle takes off, hovers 6 s at the first row in OFFBOARD, then the 43 rows are streamed (the
reference in NED, nose north); e(j) is the reference minus the estimated position at the end of
row j's hold, as `fly` measures it.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from ilc_companion.frames import swap_positions
from sitl.commander import FlightMode
from sitl.profiles import PROFILES
from sitl.simulator import Simulator


def run(sim: Simulator, seconds: float, setpoint=None) -> None:
    for _ in range(int(round(seconds * sim.rate))):
        if setpoint is not None:
            sim.commander.offboard_setpoint(np.asarray(setpoint, dtype=float), 0.0)
        sim.step()


def lemniscate_mse(profile: str, rate: float, seed: int) -> float:
    t = np.arange(0.0, 21.0001, 0.5)
    enu = np.c_[np.sin(0.3 * t), np.sin(0.3 * t) * np.cos(0.3 * t), np.ones_like(t)]
    ned = swap_positions(enu)
    sim = Simulator(profile=profile, seed=seed)
    run(sim, 1.5)
    sim.commander.request_arm(True)
    sim.commander.request_takeoff(1.0)
    run(sim, 6.0)
    run(sim, 0.1, ned[0])
    sim.commander.request_mode(FlightMode.OFFBOARD)
    run(sim, 6.0, ned[0])
    sampled = []
    for row in ned:
        run(sim, 1.0 / rate, row)
        sampled.append(sim.estimate.position.copy())
    return float(np.mean((ned - np.array(sampled)) ** 2))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="noise seeds per case (default 3)")
    args = parser.parse_args()
    for profile in PROFILES:
        for rate in (1.0, 0.5):
            mse = [lemniscate_mse(profile, rate, seed) for seed in range(args.seeds)]
            print(f"{profile:6s} {rate:g} waypoint/s: MSE mean {np.mean(mse):.5f} m^2 "
                  f"(seeds {', '.join(f'{m:.5f}' for m in mse)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
