"""Exact lockstep of `fly` with its own SITL: how fast, how repeatable, and whether it flies like
real time.

    python benchmarks/lockstep.py [--realtime]

1. `ilc-companion fly --mission lemniscate` (6 flights, report included), timed, three times: seed 0,
   seed 0 again, and seed 0 with two busy loops running beside it on this machine's cores; then
   seed 1. For each it prints the wall time and its split, from the SITL's closing line: the SITL
   stepping, the SITL standing while the companion worked (its turn and the transport), and the
   rest (starting the SITL, connecting, the report).
2. Whether the three seed-0 runs are the same run: every MSE (every digit) and every table file
   identical; and seed 1 different.
3. What MAVLink costs: the seed's session without its report over MAVLink (the SITL's process in
   exact lockstep) and on the in-process plant (the same simulator stepped in this process, no
   link), each five times alternately; the best of each and their ratio, and the median ratio of the
   five pairs (a machine that slows for a while slows both of a pair).
4. With --realtime (about 10 minutes): the learning figures at 1 wp/s against a SITL that keeps
   real time whatever the companion does (as a vehicle does; `fly --connect` to `ilc-companion sitl
   --speed 1`): the first flight's MSE and the noise floor (4 flights of the reference table), next
   to the same at exact lockstep.
"""

from __future__ import annotations

import argparse
import json
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from reproduce_seed import mission_text, noise_floor

from ilc_companion.sitl_child import SitlChildProcess

REPO = Path(__file__).resolve().parents[1]
SESSIONS = 5  # of each plant, alternately
CLOSING = re.compile(r"stood (\d+) times, ([\d.]+) s wall waiting for the companion, ([\d.]+) s stepping")


def fly(out: Path, *extra: str) -> tuple[dict, Path, float, tuple[float, float] | None]:
    """One `fly` as a user types it: (summary, run directory, wall s, (SITL waiting, SITL stepping) s)."""
    out.mkdir(parents=True, exist_ok=True)
    before = set(out.iterdir())
    started = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "ilc_companion.cli", "fly", "--out", str(out), *extra], cwd=REPO,
                          capture_output=True, text=True, check=True)
    wall = time.monotonic() - started
    run = (set(out.iterdir()) - before).pop()
    split = CLOSING.search(done.stdout + done.stderr)
    return (json.loads((run / "summary.json").read_text()), run, wall,
            (float(split.group(2)), float(split.group(3))) if split else None)


def tables(run: Path) -> dict[str, bytes]:
    return {path.name: path.read_bytes() for path in sorted((run / "tables").glob("u_*.csv"))}


def busy_loops(count: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def real_time_figures(folder: Path, text: str, flights: int) -> dict:
    """A session of `text` flown on a SITL that keeps real time, over --connect (no lockstep)."""
    port = free_port()
    with SitlChildProcess(port, "1", cwd=REPO):
        path = folder / f"mission-{port}.yaml"
        path.write_text(text)
        summary, run, _, _ = fly(folder / "realtime", "--mission", str(path), "--connect", f"udpin:127.0.0.1:{port}",
                                 "--iterations", str(flights - 1), "--quiet", "--no-report")
        return {"summary": summary, "run": run}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--realtime", action="store_true", help="also fly at real time (about 10 minutes)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        runs = []
        for label, seed, load in (("seed 0", 0, 0), ("seed 0 again", 0, 0), ("seed 0, 2 busy loops", 0, 2),
                                  ("seed 1", 1, 0)):
            loops = busy_loops(load)
            try:
                summary, run, wall, split = fly(folder / "runs", "--mission", "lemniscate", "--seed", str(seed))
            finally:
                for loop in loops:
                    loop.kill()
            runs.append((summary, run))
            mse = [entry["mse"] for entry in summary["iterations"]]
            waiting, stepping = split or (float("nan"), float("nan"))
            print(f"{label}: {len(mse)} flights and the report in {wall:.1f} s wall: SITL stepping {stepping:.1f} s, "
                  f"SITL waiting for the companion {waiting:.1f} s, the rest {wall - stepping - waiting:.1f} s "
                  f"(start, connect, report); MSE " + " ".join(f"{m:.6g}" for m in mse), flush=True)
        first = runs[0]
        for (summary, run), label in zip(runs[1:3], ("again", "under load")):
            same_mse = [e["mse"] for e in summary["iterations"]] == [e["mse"] for e in first[0]["iterations"]]
            same_tables = tables(run) == tables(first[1])
            print(f"seed 0 {label}: MSE identical {same_mse}, every table identical {same_tables}", flush=True)
        other = [e["mse"] for e in runs[3][0]["iterations"]] != [e["mse"] for e in first[0]["iterations"]]
        print(f"seed 1 differs from seed 0: {other}", flush=True)
        walls = {"mavlink": [], "in-process": []}
        for _ in range(SESSIONS):
            for plant in walls:
                walls[plant].append(fly(folder / plant, "--mission", "lemniscate", "--plant", plant, "--quiet",
                                        "--no-report")[2])
        best = {plant: min(times) for plant, times in walls.items()}
        pairs = statistics.median(m / i for m, i in zip(walls["mavlink"], walls["in-process"]))
        print("seed session without the report: over MAVLink " + " ".join(f"{t:.1f}" for t in walls["mavlink"])
              + " s, in-process " + " ".join(f"{t:.1f}" for t in walls["in-process"]) + f" s; best of each "
              f"{best['mavlink']:.1f} s against {best['in-process']:.1f} s: MAVLink costs "
              f"{best['mavlink'] / best['in-process']:.2f}x the in-process session (the median of the "
              f"{SESSIONS} pairs {pairs:.2f}x)", flush=True)
        if args.realtime:
            floor_text = mission_text(1.0, "p-type", 3, gain="[0, 0, 0, 0]")
            path = folder / "floor.yaml"
            path.write_text(floor_text)
            exact_summary, exact_run, _, _ = fly(folder / "exact", "--mission", str(path), "--quiet", "--no-report")
            real = real_time_figures(folder, floor_text, 4)
            for name, summary, run in (("exact lockstep", exact_summary, exact_run),
                                       ("real time (1x, no lockstep)", real["summary"], real["run"])):
                print(f"1 wp/s, {name}: first flight MSE {summary['iterations'][0]['mse']:.5f} m^2, noise floor "
                      f"(4 flights of one table) {noise_floor(run, summary):.2e} m^2", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
