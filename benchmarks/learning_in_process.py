"""The seed's learning session flown in-process (no MAVLink, no companion process): a whole
session in about a second, for tuning laws and for the figures the README gives on what limits
them.

    python benchmarks/learning_in_process.py [--flights 6] [--seeds 1]

Each flight hovers still at its table's start (as `fly` does), streams the rows (nose east, as the
ENU mission asks) and samples the estimated position at the end of each row's hold; the laws are
those of ilc_companion/laws/ with their tuned defaults, as benchmarks/reproduce_seed.py flies them. It prints:
- the noise floor in-process (spread of 4 flights of the same table, as reproduce_seed measures it);
- MSE per iteration for each law, and the share of iteration 3's MSE that sits in rows 0-2;
- the loop's Markov parameters measured directly in `calm` (a 5 cm change of one row);
- with --seeds K > 1, each law's iteration 3 over K noise seeds, as a multiple of the floor.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from profile_calibration import run

from ilc_companion import laws
from ilc_companion.frames import from_ned, to_ned
from ilc_companion.missions import load_mission
from sitl.commander import FlightMode
from sitl.simulator import Simulator

SETTLE_S = 8.0


class Vehicle:
    """One simulated vehicle in OFFBOARD, flying tables of a mission one after another."""

    def __init__(self, mission, profile: str, seed: int = 0):
        self.mission = mission
        self.sim = Simulator(profile=profile, seed=seed)
        run(self.sim, 1.5)
        self.sim.commander.request_arm(True)
        self.sim.commander.request_takeoff(1.0)
        run(self.sim, 6.0)
        self.offboard = False

    def fly(self, table: np.ndarray) -> np.ndarray:
        """Positions (mission frame) sampled at the end of the hover and of each row of `table`
        (mission frame, its start first)."""
        sim, frame = self.sim, self.mission.frame
        rows = to_ned(table, frame)
        if not self.offboard:
            sim.commander.offboard_setpoint(rows[0, :3], rows[0, 3])
            sim.commander.request_mode(FlightMode.OFFBOARD)
            self.offboard = True
        for _ in range(int(SETTLE_S * sim.rate)):
            sim.commander.offboard_setpoint(rows[0, :3], rows[0, 3])
            sim.step()
        sampled = [sim.estimate.position.copy()]
        for row in rows[1:]:
            for _ in range(int(round(sim.rate / self.mission.timing.waypoint_rate))):
                sim.commander.offboard_setpoint(row[:3], row[3])
                sim.step()
            sampled.append(sim.estimate.position.copy())
        return from_ned(np.c_[np.array(sampled), np.zeros(len(sampled))], frame)[:, :3]


def session(mission, law: str, flights: int, seed: int = 0) -> tuple[list[float], np.ndarray]:
    """MSE of each flight, and the per-row squared error of each flight (flights x rows)."""
    reference = mission.rows
    tuned = laws.create(law)
    vehicle = Vehicle(mission, "lab", seed)
    tables, positions, errors, mse, per_row = [laws.initial_table(reference)], [], [], [], []
    for k in range(flights):
        y = vehicle.fly(tables[-1])
        e = np.c_[reference[:, :3] - y[1:], np.zeros(len(reference))]
        positions.append(y)
        errors.append(e)
        mse.append(float(np.mean(e[:, :3] ** 2)))
        per_row.append(np.sum(e[:, :3] ** 2, axis=1))
        if k < flights - 1:
            tables.append(tuned.next_table(tables, positions, errors, tuned.default_gain, reference)[0])
    return mse, np.array(per_row)


def floor(mission, flights: int = 4) -> float:
    vehicle = Vehicle(mission, "lab")
    rows = np.array([vehicle.fly(laws.initial_table(mission.rows))[1:] for _ in range(flights)])
    deviation = rows - rows.mean(axis=0)
    return float((deviation ** 2).sum(axis=0).mean() / (flights - 1))


def markov_parameters(mission, count: int = 8) -> np.ndarray:
    """The x loop's response at row ends to a 5 cm change of one row, in `calm`, per metre."""
    row = 10
    table = laws.initial_table(mission.rows)
    changed = table.copy()
    changed[1 + row, 0] += 0.05
    base = Vehicle(mission, "calm").fly(table)
    moved = Vehicle(mission, "calm").fly(changed)
    return (moved - base)[1 + row:1 + row + count, 0] / 0.05


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", type=int, default=6, help="flights per session (default 6)")
    parser.add_argument("--seeds", type=int, default=1, help="noise seeds per law (default 1)")
    args = parser.parse_args()
    for name in ("lemniscate", "lemniscate-slow"):
        mission = load_mission(name)
        rate = mission.timing.waypoint_rate
        noise = floor(mission)
        print(f"{rate:g} waypoint/s: noise floor in-process {noise:.2e} m^2; Markov parameters (calm) "
              + " ".join(f"{h:.2f}" for h in markov_parameters(mission)), flush=True)
        for law in laws.LAWS:
            mse, per_row = session(mission, law, args.flights)
            third = per_row[min(3, len(per_row) - 1)]
            print(f"{rate:g} waypoint/s {law:16s} MSE " + " ".join(f"{m:.1e}" for m in mse)
                  + f"; rows 0-2 hold {third[:3].sum() / third.sum():.0%} of iteration 3's", flush=True)
            if args.seeds > 1:
                ratios = [session(mission, law, 4, seed)[0][3] / noise
                          for seed in range(args.seeds)]
                print(f"{rate:g} waypoint/s {law:16s} iteration 3 over {args.seeds} seeds: mean {np.mean(ratios):.2f}x "
                      f"the floor, {min(ratios):.2f}x to {max(ratios):.2f}x", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
