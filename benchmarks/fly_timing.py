"""Setpoint timing of `ilc-companion fly` on the bundled SITL: how close each row switch is to its
schedule t0 + j / waypoint_rate on the vehicle's clock, and the longest gap in the setpoint stream.

    python benchmarks/fly_timing.py [--speeds 1,10] [--mission lemniscate]

Method: the flight's tlog stamps every message with the companion's wall clock. The vehicle clock
is mapped onto that wall clock from the telemetry in the same tlog (each message's time_boot_ms
against its arrival; the least-delayed arrival anchors the offset, the speed is the SITL's). A row
switch is the first SET_POSITION_TARGET_LOCAL_NED carrying the new row; its error is its send time
on the vehicle clock minus the schedule.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402


def analyse(run: Path, speed: float) -> dict:
    summary = json.loads((run / "summary.json").read_text())
    entry = summary["iterations"][0]
    t0, rate = entry["t0"], entry["waypoint_rate"]
    log = mavutil.mavlink_connection(str(run / entry["tlog"]))
    offsets, sends = [], []
    while True:
        msg = log.recv_match()
        if msg is None:
            break
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            sends.append((msg._timestamp, msg.x, msg.y, msg.z))
        elif msg.get_type() in ("LOCAL_POSITION_NED", "ATTITUDE"):
            offsets.append(msg._timestamp - msg.time_boot_ms / 1000.0 / speed)
    wall_of_vehicle_zero = min(offsets)  # least-delayed telemetry
    sends = np.array(sends)
    vehicle = (sends[:, 0] - wall_of_vehicle_zero) * speed
    streaming = (vehicle >= t0 - 0.5 / rate) & (vehicle <= t0 + 1e9)
    vehicle, positions = vehicle[streaming], sends[streaming, 1:]
    changes = np.flatnonzero(np.any(np.abs(np.diff(positions, axis=0)) > 1e-6, axis=1)) + 1
    switch_times = vehicle[changes]
    n = len(switch_times)
    schedule = t0 + np.arange(1, n + 1) / rate
    errors_ms = (switch_times - schedule) * 1000.0
    stream_window = (vehicle >= t0) & (vehicle <= schedule[-1] if n else vehicle >= t0)
    gaps = np.diff(vehicle[stream_window])
    return {"speed": speed, "switches": n, "p50_ms": float(np.percentile(np.abs(errors_ms), 50)),
            "p99_ms": float(np.percentile(np.abs(errors_ms), 99)), "max_ms": float(np.abs(errors_ms).max()),
            "max_gap_s": float(gaps.max()), "mse": entry["mse"]}


def wakeup_latency(seconds: float = 10.0) -> tuple[float, float]:
    """p99 and max lateness (ms) of a 1 ms sleep on this machine, with nothing else of ours running:
    the floor under any scheduling figure (a VM that is paused by its host shows it here)."""
    late = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        start = time.monotonic()
        time.sleep(0.001)
        late.append((time.monotonic() - start - 0.001) * 1000.0)
    return float(np.percentile(late, 99)), float(max(late))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speeds", default="1,10", help="SITL speeds to measure (default 1,10)")
    parser.add_argument("--mission", default="lemniscate")
    args = parser.parse_args()
    p99, worst = wakeup_latency()
    print(f"this machine: a 1 ms sleep wakes late by p99 {p99:.1f} ms, max {worst:.1f} ms (10 s probe)")
    with tempfile.TemporaryDirectory() as out:
        for speed in [float(s) for s in args.speeds.split(",")]:
            before = set(Path(out).iterdir())
            subprocess.run([sys.executable, "-m", "ilc_companion.cli", "fly", "--mission", args.mission,
                            "--iterations", "0", "--speed", f"{speed:g}", "--out", out, "--quiet"], check=True)
            run = (set(Path(out).iterdir()) - before).pop()
            r = analyse(run, speed)
            print(f"speed {r['speed']:g}x: {r['switches']} row switches, error |p50| {r['p50_ms']:.1f} ms, "
                  f"p99 {r['p99_ms']:.1f} ms, max {r['max_ms']:.1f} ms (vehicle clock); longest setpoint gap "
                  f"{r['max_gap_s'] * 1000:.0f} ms; MSE {r['mse']:.5f} m^2")
    return 0


if __name__ == "__main__":
    sys.exit(main())
