"""What tests that fly share: `fly` as a user runs it, SITLs of a test's own in exact lockstep,
and reading back what a flight left (its run directory, recording, link log, the SITL's truth)."""

from __future__ import annotations

import collections
import json
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from mcap.reader import make_reader  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from sitl_process import SitlProcess  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
# SITLs these tests start themselves get what `fly` gives its own: 1 s of wall time before the
# offboard-loss failsafe, whatever the speed (the failsafe itself: tests/test_sitl_failsafe.py).
NO_FAILSAFE_TRIP = {"COM_OF_LOSS_T": 10}


def fly(*args, timeout=240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ilc_companion.cli", "fly", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


# A SITL of the test's own in exact lockstep with the fly the test starts (`fly --exact-lockstep`): as
# fast as the two processes go, and the same run on any machine. Tests of what a vehicle does while
# its companion is frozen, killed or cut off keep a free-running SITL: a real vehicle waits for nobody.
EXACT = {"speed": "max", "extra_args": ["--exact-lockstep"]}
# Paced to 20x real time: a command from the test's own client lands mid-stream. When `fly` exits
# it releases the vehicle, whose time then runs on its own (at 20x, or as fast as it goes for EXACT).
EXACT_PACED = {"speed": 20, "extra_args": ["--exact-lockstep"]}


def only_run(out: Path) -> Path:
    runs = list(out.iterdir())
    assert len(runs) == 1, runs
    return runs[0]


def mcap_topics(path: Path) -> collections.Counter:
    counts = collections.Counter()
    with open(path, "rb") as handle:
        for _, channel, _ in make_reader(handle).iter_messages():
            counts[channel.topic] += 1
    return counts


def tlog_types(path: Path) -> collections.Counter:
    log = mavutil.mavlink_connection(str(path))
    counts = collections.Counter()
    while (msg := log.recv_match()) is not None:
        counts[msg.get_type()] += 1
    return counts


def fly_until_row(vehicle: int | str | None, out: Path, row: int, *extra: str, **popen) -> subprocess.Popen:
    """Start `fly --connect` against the SITL on UDP port `vehicle` (or a connection string; None:
    `fly` starts its bundled SITL); return once it streams `row`."""
    address = f"udpin:127.0.0.1:{vehicle}" if isinstance(vehicle, int) else vehicle
    connect = [] if vehicle is None else ["--connect", address]
    process = subprocess.Popen(
        [sys.executable, "-m", "ilc_companion.cli", "fly", *connect,
         "--iterations", "0", "--out", str(out), "--json", *extra],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)
    said = []
    for line in process.stderr:
        try:
            event = json.loads(line)
        except ValueError:
            said.append(line.strip())  # an error line: the flight ended early
            continue
        if event.get("phase") == "stream" and event.get("row", 0) >= row:
            return process
    raise AssertionError(f"fly ended before row {row}: exit {process.wait()}: {' / '.join(said)}")


def mode_sequence(rows: list[dict]) -> list[str]:
    """The vehicle's modes in order, each run of the same mode once (armed rows only)."""
    modes = []
    for row in rows:
        if row["armed"] == 1 and (not modes or modes[-1] != row["mode"]):
            modes.append(row["mode"])
    return modes


def settled_end(sitl: SitlProcess, seconds: float = 60.0) -> dict:
    """The last truth row once the vehicle has disarmed (or after `seconds` of wall time)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rows = sitl.read_truth()
        if rows and rows[-1]["armed"] == 0 and len(rows) > 100 and any(r["armed"] == 1 for r in rows):
            return rows[-1]
        time.sleep(0.5)
    return sitl.read_truth()[-1]
