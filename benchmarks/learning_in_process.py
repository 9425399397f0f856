"""The seed's learning session flown in-process (`fly --plant in-process`: the bundled SITL stepped
inside this process, no MAVLink): a whole session in seconds, for tuning laws and for the figures
docs/learning.md gives on what limits them.

    python benchmarks/learning_in_process.py [--flights 6]

Every session is the one `fly` runs (ilc_companion/session.py: the same loop, guards, settle check
and stop rules), on the in-process plant, each law with its tuned defaults (ilc_companion/laws/)
and every flight flown (no stop on the criterion). It prints:
- the noise floor in-process (spread of 4 flights of the same table, as reproduce_seed measures it);
- MSE per iteration for each law, the share of iteration 3's MSE that sits in rows 0-2, and the
  session's wall time;
- the loop's Markov parameters measured directly in `calm` (a 5 cm change of one row).

The same sessions over nine noise seeds are a sweep: `ilc-companion sweep
benchmarks/sweeps/nine_seeds.yaml` (benchmarks/sweeps.py prints them over this floor).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from reproduce_seed import mission_text

from ilc_companion import laws
from ilc_companion.missions import load_mission
from ilc_companion.run_directory import RunDirectory
from ilc_companion.session import Session
from sitl.plant import InProcessPlant


def fly_session(text: str, flights: int, seed: int = 0, profile: str = "lab") -> Session:
    """One learning session of mission `text`, every flight flown, in a scratch run directory."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "mission.yaml"
        path.write_text(text.replace("stop_on_criterion: true", "stop_on_criterion: false"))
        mission = load_mission(str(path))
        session = Session(mission, RunDirectory.create(Path(folder) / "runs", mission), flights - 1)
        session.fly(InProcessPlant(mission, profile, seed))
    return session


def floor(rate: float, flights: int = 4) -> float:
    """Unbiased spread of the row positions over flights of one table (Γ = 0: nothing learned)."""
    session = fly_session(mission_text(rate, "p-type", flights - 1, gain="[0, 0, 0, 0]"), flights)
    rows = np.array([p[1:] for p in session.loop.positions])
    deviation = rows - rows.mean(axis=0)
    return float((deviation ** 2).sum(axis=0).mean() / (flights - 1))


def markov_parameters(mission, count: int = 8) -> np.ndarray:
    """The x loop's response at row ends to a 5 cm change of one row, in `calm`, per metre."""
    row = 10
    table = laws.initial_table(mission.rows)
    changed = table.copy()
    changed[1 + row, 0] += 0.05
    flown = []
    for u in (table, changed):
        plant = InProcessPlant(mission, "calm")
        plant.prepare(None)
        flown.append(plant.fly(0, u, None).positions)
    return (flown[1] - flown[0])[1 + row:1 + row + count, 0] / 0.05


def session_mse(rate: float, law: str, flights: int, seed: int = 0) -> tuple[list[float], np.ndarray, float]:
    """MSE of each flight, the per-row squared error of each flight (flights x rows), wall s."""
    started = time.monotonic()
    session = fly_session(mission_text(rate, law, flights - 1), flights, seed)
    per_row = np.array([np.sum(e[:, :3] ** 2, axis=1) for e in session.loop.errors])
    return session.loop.mse, per_row, time.monotonic() - started


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", type=int, default=6, help="flights per session (default 6)")
    args = parser.parse_args()
    for rate in (1.0, 0.5):
        mission = load_mission("lemniscate" if rate == 1.0 else "lemniscate-slow")
        noise = floor(rate)
        print(f"{rate:g} waypoint/s: noise floor in-process {noise:.2e} m^2; Markov parameters (calm) "
              + " ".join(f"{h:.2f}" for h in markov_parameters(mission)), flush=True)
        for law in laws.LAWS:
            mse, per_row, wall = session_mse(rate, law, args.flights)
            third = per_row[min(3, len(per_row) - 1)]
            print(f"{rate:g} waypoint/s {law:16s} MSE " + " ".join(f"{m:.1e}" for m in mse)
                  + f"; rows 0-2 hold {third[:3].sum() / third.sum():.0%} of iteration 3's; session {wall:.1f} s wall",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
