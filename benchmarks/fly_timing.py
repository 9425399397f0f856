"""Setpoint timing of `ilc-companion fly`, measured where it matters: on the vehicle.

    python benchmarks/fly_timing.py [--speeds 1,8] [--clocks free,lockstep,exact] [--mission lemniscate] [--live]

For each speed and clock (free-running like a real vehicle; --lockstep, the bounded hold; or
--exact-lockstep, as `fly` runs its own SITL, where `max` is its default speed) it runs the bundled
SITL with `--setpoint-log` (every setpoint the vehicle accepts, stamped with the simulated time it
arrived) and flies the mission through it with `--connect`, `--flights` times (learning between
them).
A row switch is the first arrival of the next row's setpoint; its error is that arrival time minus
the schedule t0 + j / waypoint_rate (t0 from the run's summary). The stream gap is the longest
interval between arrivals while the table streams. The SITL stamps each arrival with its clock at
that moment (between two 5 ms control ticks, as a real autopilot stamps what it receives); its
controller acts on the setpoint at the next tick.

With --live each case is flown twice, without and then with `fly --live` and a Foxglove WebSocket
client attached (tests/foxglove_client.py, subscribed to every channel and reading them all), and
both rows are printed one under the other, with the messages the client received.

It first prints how late a bare 1 ms sleep wakes up on this machine: the floor under any
wall-clock figure (a VM paused by its host shows it here), and for what share of the probe it
was paused more than 5 ms at a stretch.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ilc_companion.missions import load_mission
from ilc_companion.sitl_child import SitlChildProcess, offboard_loss_timeout

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))


def wakeup_latency(seconds: float = 10.0) -> tuple[float, float, float]:
    """How late a bare 1 ms sleep wakes: p99 and worst in ms, and the share of the probe's wall
    time this process was not running beyond 5 ms at a stretch (the host pausing the machine)."""
    late = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        start = time.monotonic()
        time.sleep(0.001)
        late.append((time.monotonic() - start - 0.001) * 1000.0)
    late = np.array(late)
    frozen = late[late > 5.0].sum() / (seconds * 1000.0)
    return float(np.percentile(late, 99)), float(late.max()), float(frozen)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


LOCKSTEP = {"free": "off", "lockstep": "bounded", "exact": "exact"}  # --clocks: the SITL's lockstep


def fly(speed: str, clock: str, mission: str, flights: int, folder: Path,
        live: bool = False) -> tuple[list[dict], np.ndarray, int | None]:
    port = free_port()
    name = f"{speed}-{clock}" + ("-live" if live else "")
    log = folder / f"setpoints-{name}.csv"
    # As `fly` sets for its own SITL: 1 s of the companion's time (exact lockstep: of the vehicle's).
    loss = 1.0 if clock == "exact" else offboard_loss_timeout(speed)
    out = folder / f"runs-{name}"
    watch, client = [], None
    if live:
        from foxglove_client import FoxgloveClient, free_tcp_port

        from ilc_companion.live import LIVE_CHANNELS

        live_port = free_tcp_port()
        watch = ["--live", str(live_port)]
        client = FoxgloveClient(live_port, list(LIVE_CHANNELS))
        client.start()
    try:
        with SitlChildProcess(port, speed, lockstep=LOCKSTEP[clock], setpoint_log=log,
                              params={"COM_OF_LOSS_T": loss}, cwd=REPO):
            subprocess.run([sys.executable, "-m", "ilc_companion.cli", "fly", "--mission", mission,
                            "--iterations", str(flights - 1), "--connect", f"udpin:127.0.0.1:{port}", "--out",
                            str(out), "--quiet", "--no-report", *watch]
                           + (["--exact-lockstep"] if clock == "exact" else []),
                           check=True, cwd=REPO, stdout=subprocess.DEVNULL)
    finally:
        if client is not None:
            client.stop.set()
            client.join(10)
    run = next(out.iterdir())
    summary = json.loads((run / "summary.json").read_text())
    arrivals = np.loadtxt(log, delimiter=",", skiprows=1, usecols=(0, 1, 2, 3), ndmin=2)
    if client is not None and (client.problem or not client.subscribed.is_set()):
        raise SystemExit(f"the live client did not subscribe: {client.problem}")
    return summary["iterations"], arrivals, None if client is None else len(client.received)


def analyse(entries: list[dict], arrivals: np.ndarray, received: int | None, rows: int) -> dict:
    """Per flight: row switches 1..rows-1 of the table against their schedule, the return to the
    first row at the end time, and the longest gap between arrivals from t0 to the end; pooled."""
    switch_errors, return_errors, gaps = [], [], []
    for entry in entries:
        t0, rate = entry["t0"], entry["waypoint_rate"]
        end = t0 + rows / rate
        # Switches are position changes after row 0 became active (the start, hovered at before,
        # may differ from row 0): each arrival against the one before it.
        mine = np.flatnonzero((arrivals[:, 0] > t0 + 0.5 / rate) & (arrivals[:, 0] <= end + 0.5 / rate))
        t = arrivals[mine, 0]
        moved = np.any(np.abs(arrivals[mine, 1:] - arrivals[mine - 1, 1:]) > 1e-6, axis=1)
        changes = t[moved]
        if len(changes) < rows:
            raise SystemExit(f"flight {entry['index']}: only {len(changes)} of {rows} row changes "
                             f"reached the vehicle")
        signed_ms = (changes[:rows] - (t0 + np.arange(1, rows + 1) / rate)) * 1000.0
        switch_errors.extend(signed_ms[:-1])  # rows-1 switches, then the return at `end`
        return_errors.append(abs(signed_ms[-1]))
        streaming = (t >= t0) & (t <= end)
        gaps.append(np.diff(t[streaming]).max())
    signed = np.array(switch_errors)
    errors = np.abs(signed)
    return {"flights": len(entries), "switches": len(errors), "within10": int(np.sum(errors <= 10.0)),
            "median": float(np.median(signed)), "early": int(np.sum(signed < -10.0)),
            "p50": float(np.percentile(errors, 50)), "p99": float(np.percentile(errors, 99)),
            "max": float(errors.max()), "return": float(max(return_errors)), "gap": float(max(gaps)),
            "mse": entries[0]["mse"], "skipped": [e["skipped_rows"] for e in entries if e["skipped_rows"]],
            "received": received}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speeds", default="1,8",
                        help="SITL speeds to measure (default 1,8; `max` with the exact clock is how fly flies "
                             "its own)")
    parser.add_argument("--clocks", default="free,lockstep",
                        help="free: the SITL keeps its pace whatever the companion does (a real vehicle); "
                             "lockstep: --lockstep, the bounded hold; exact: --exact-lockstep, as `fly` runs its "
                             "own SITL (default free,lockstep)")
    parser.add_argument("--mission", default="lemniscate")
    parser.add_argument("--flights", type=int, default=3, help="flights per speed and clock (default 3)")
    parser.add_argument("--live", action="store_true",
                        help="fly each case again with `fly --live` and a Foxglove client reading every channel "
                             "(needs the [live] extra and websockets)")
    args = parser.parse_args()
    mission = load_mission(args.mission)
    p99, worst, frozen = wakeup_latency()
    print(f"this machine: a bare 1 ms sleep wakes late by p99 {p99:.1f} ms, max {worst:.1f} ms; "
          f"paused over 5 ms at a stretch for {frozen:.1%} of the 10 s probe")
    with tempfile.TemporaryDirectory() as tmp:
        for speed in args.speeds.split(","):
            for clock, live in ((c, live) for c in args.clocks.split(",") for live in (False, True)[:1 + args.live]):
                r = analyse(*fly(speed, clock, args.mission, args.flights, Path(tmp), live),
                            rows=len(mission.rows_ned()))
                watched = f", a live client attached ({r['received']} messages to it)" if live else ""
                print(f"speed {speed}{'' if speed == 'max' else 'x'} {clock}{watched}: {r['switches']} row switches in "
                      f"{r['flights']} flights, "
                      f"{r['within10']} within 10 ms of schedule ({r['early']} of the rest early); median "
                      f"{r['median']:+.1f} ms (+ late); |error| p50 {r['p50']:.1f} ms, "
                      f"p99 {r['p99']:.1f} ms, max {r['max']:.1f} ms; return to row 0 at most {r['return']:.1f} ms "
                      f"late; longest setpoint gap {r['gap'] * 1000:.0f} ms; rows skipped {r['skipped'] or 'none'}; "
                      f"MSE of the first flight {r['mse']:.5f} m^2", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
