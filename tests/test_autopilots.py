"""`fly --connect` against the real autopilots users fly: PX4 SITL (SIH) and ArduCopter SITL, from
../shared/autopilots, each started the moment the companion is (it must wait for the vehicle to
be ready, ask for its telemetry, and fly relative to where it stands). Run 5x faster than real
time: both keep their MAVLink timestamps on the simulated clock, which the companion follows.

Skipped, with the reason, where the autopilots are absent (a user's clone); CI has them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from autopilots import ArduCopter, Px4Sih, ground_truth_heights, missing  # noqa: E402
from flying import fly_until_row, only_run  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SPEED = 5
pytestmark = [pytest.mark.autopilot, pytest.mark.skipif(missing() is not None, reason=missing() or "")]


def fly(*args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ilc_companion.cli", "fly", *args, "--no-report"], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def stream_heights(ulog: Path, summary: dict, rows: int) -> list[np.ndarray]:
    """The true height above the take-off ground during each flight's stream, from PX4's ULog."""
    t, h = map(np.array, ground_truth_heights(ulog))
    streams = []
    for entry in summary["iterations"]:
        during = (t >= entry["t0"]) & (t <= entry["t0"] + rows / entry["waypoint_rate"])
        assert during.sum() > 100, "the ULog covers the stream"
        streams.append(h[during])
    return streams


@pytest.mark.timeout(900)  # several flights on one PX4: 60-95 s, three times that on a slow VM
def test_px4_rtk_flies_the_seed_lemniscate_at_its_height_above_the_take_off_point_and_its_ulog_is_fetched(tmp_path):
    """Learns on PX4, at the mission's height above the take-off point (from PX4's own ULog, which
    `--fetch-ulog` stores whole and `report` draws), and flies again on the same vehicle. One
    PX4 for all of it: the real autopilots run with the machine to themselves, so each boot costs
    the whole test run its time."""
    from pyulog import ULog

    with Px4Sih(tmp_path / "px4", speed=SPEED, sensors="rtk") as px4:
        result = fly("--connect", px4.connect, "--mission", "lemniscate", "--iterations", "1", "--fetch-ulog",
                     "--out", str(tmp_path / "runs"))
        assert result.returncode == 0, result.stderr
        written = px4.ulogs()
        # Flown again on the same vehicle: PX4 went back to offboard after landing and arms only
        # once told another mode.
        again = fly("--connect", px4.connect, "--resume", str(only_run(tmp_path / "runs")), "--iterations", "2",
                    "--quiet")
    assert again.returncode == 0, again.stderr
    assert "warning" not in result.stderr and "Traceback" not in result.stderr, result.stderr
    run = only_run(tmp_path / "runs")
    summary = json.loads((run / "summary.json").read_text())
    entries = summary["iterations"]
    mse = [e["mse"] for e in entries]
    assert len(mse) == 3 and mse[1] < 0.8 * mse[0], mse  # the seed's law learns on PX4 too
    assert summary["origin"]["mode"] == "takeoff" and len(summary["origin"]["local_ned"]) == 3
    assert summary["noise_floor"]["flights"] < mse[1]
    # The first fly's log: one arming, both of its flights; the resumed fly fetched none.
    assert [e.get("vehicle_log") for e in entries] == ["flights/flight_000-001.ulg"] * 2 + [None]
    fetched = run / entries[0]["vehicle_log"]
    assert fetched.read_bytes() == written[-1].read_bytes()  # whole: the very file PX4 wrote
    for heights in stream_heights(fetched, {"iterations": entries[:2]}, 43):
        assert np.abs(heights - 1.0).max() < 0.15, (heights.min(), heights.max())
    estimate = ULog(str(fetched), ["vehicle_local_position"]).get_dataset("vehicle_local_position")
    t = estimate.data["timestamp"] / 1e6
    for entry in entries[:2]:  # it covers every stream, densely
        during = (t >= entry["t0"]) & (t <= entry["t0"] + 43 / entry["waypoint_rate"])
        assert during.sum() > 10 * 43, during.sum()
    report = subprocess.run([sys.executable, "-m", "ilc_companion.cli", "report", str(run)], cwd=REPO,
                            capture_output=True, text=True, timeout=300)
    assert report.returncode == 0, report.stderr
    text = (run / "report" / "report.md").read_text()
    assert "Vehicle log of flights 0, 1: `flights/flight_000-001.ulg`. PX4's estimate and the ground truth" in text
    assert "(vehicle_log_0.png)" in text and (run / "report" / "vehicle_log_0.png").stat().st_size > 10_000


def test_px4_stock_sensors_the_default_mission_stops_and_explains_the_wander(tmp_path):
    with Px4Sih(tmp_path / "px4", speed=SPEED, sensors="stock") as px4:
        result = fly("--connect", px4.connect, "--mission", "lemniscate", "--iterations", "0",
                     "--out", str(tmp_path / "runs"))
    assert result.returncode == 1
    error = result.stderr.strip().splitlines()[-1]
    assert "did not hover still at the start" in error and "measured spread" in error, error
    assert "lemniscate-gps" in error and "Traceback" not in result.stderr
    assert "the vehicle landed" in error, error  # an abort: the mission's on_abort, not a hold


def test_px4_stock_sensors_fly_the_gps_mission_above_the_ground(tmp_path):
    # A PX4 of its own: flown again after the wander's abort, its GPS-class estimate once said 1 m
    # while the rangefinder read 0 m (CI; the rangefinder floor stopped it).
    with Px4Sih(tmp_path / "px4", speed=SPEED, sensors="stock") as px4:
        result = fly("--connect", px4.connect, "--mission", "lemniscate-gps", "--iterations", "1",
                     "--out", str(tmp_path / "runs"), "--quiet")
    assert result.returncode == 0, result.stderr
    summary = json.loads((only_run(tmp_path / "runs") / "summary.json").read_text())
    assert len(summary["iterations"]) == 2
    for heights in stream_heights(px4.ulogs()[-1], summary, 43):
        assert heights.min() > 0.3, heights.min()


def test_arducopter_with_stock_parameters_streams_when_asked_and_learns(tmp_path):
    with ArduCopter(tmp_path / "copter", speed=SPEED) as copter:
        result = fly("--connect", copter.connect, "--mission", "lemniscate", "--iterations", "1",
                     "--out", str(tmp_path / "runs"), "--quiet")
    assert result.returncode == 0, result.stderr
    summary = json.loads((only_run(tmp_path / "runs") / "summary.json").read_text())
    mse = [e["mse"] for e in summary["iterations"]]
    assert mse[1] < 0.8 * mse[0], mse


def change_mode(ground_station: str, set_mode) -> None:
    """A ground station (system 254) switches the vehicle's mode, as a pilot would from QGC."""
    gcs = mavutil.mavlink_connection(ground_station, source_system=254, source_component=190)
    try:
        # Say hello first: PX4's ground-station link answers whoever talks to it.
        gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert gcs.wait_heartbeat(timeout=5) is not None, "the autopilot's ground-station link is silent"
        set_mode(gcs)
        time.sleep(0.5)
    finally:
        gcs.close()


def assert_let_go(process: subprocess.Popen, out: Path) -> None:
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 1, stderr
    assert "someone or a failsafe took over" in stderr and "Traceback" not in stderr, stderr
    run = only_run(out)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["stop_reason"].startswith("stopped: the vehicle left"), summary["stop_reason"]
    assert (run / "flights" / "flight_000.mcap").stat().st_size > 0
    assert (run / "flights" / "flight_000.tlog").stat().st_size > 0


def test_px4_mode_change_by_a_ground_station_makes_the_companion_let_go(tmp_path):
    with Px4Sih(tmp_path / "px4", speed=SPEED, sensors="rtk") as px4:
        process = fly_until_row(px4.connect, tmp_path / "runs", 5, "--no-report")
        # PX4's ground-station link: it listens on 18570 and answers whoever talks to it.
        change_mode(f"udpout:127.0.0.1:{px4.gcs_port}", lambda gcs: gcs.mav.command_long_send(
            1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            4, 3, 0, 0, 0, 0))  # AUTO / LOITER: PX4's Hold
        assert_let_go(process, tmp_path / "runs")


def test_arducopter_mode_change_by_a_ground_station_makes_the_companion_let_go(tmp_path):
    with ArduCopter(tmp_path / "copter", speed=SPEED) as copter:
        process = fly_until_row(copter.connect, tmp_path / "runs", 5, "--no-report")
        change_mode(copter.gcs_connect, lambda gcs: gcs.mav.command_long_send(
            1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            5, 0, 0, 0, 0, 0))  # LOITER
        assert_let_go(process, tmp_path / "runs")


def test_mavsdk_backend_flies_px4_sih(tmp_path):
    # MAVSDK re-sends offboard setpoints on its own wall-clock timer: 3x keeps its stream above PX4's 2 Hz.
    with Px4Sih(tmp_path / "px4", speed=3, sensors="rtk") as px4:
        result = fly("--connect", "udpin://0.0.0.0:14540", "--backend", "mavsdk", "--mission", "lemniscate",
                     "--iterations", "0", "--out", str(tmp_path / "runs"), "--quiet")
        assert px4.connect.endswith(":14540")
        assert result.returncode == 0, result.stderr
        run = only_run(tmp_path / "runs")
        # Again on the same vehicle, which went back to offboard after landing.
        again = fly("--connect", "udpin://0.0.0.0:14540", "--backend", "mavsdk", "--resume", str(run),
                    "--iterations", "1", "--quiet")
    assert again.returncode == 0, again.stderr
    summary = json.loads((run / "summary.json").read_text())
    assert summary["vehicle"]["backend"] == "mavsdk" and 0.0005 < summary["iterations"][0]["mse"] < 0.05


def test_mavsdk_backend_refuses_arducopter_and_leaves_nothing_behind(tmp_path):
    with ArduCopter(tmp_path / "copter", speed=SPEED) as copter:
        result = fly("--connect", copter.connect, "--backend", "mavsdk", "--out", str(tmp_path / "runs"),
                     "--timeout", "20", timeout=60)
    assert result.returncode == 1
    assert "for ArduPilot use --backend pymavlink" in result.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "runs").exists() or list((tmp_path / "runs").iterdir()) == []


@pytest.mark.parametrize("autopilot", ["px4", "arducopter"])
def test_a_fast_path_flies_with_its_motion_and_the_vehicle_says_it_tracks_it(tmp_path, autopilot):
    """lemniscate-fast streams position, velocity and acceleration; each autopilot's echo of what it
    tracks (PX4 sends it unasked, ArduCopter when asked) shows it uses them, so no warning."""
    vehicle = (Px4Sih(tmp_path / "px4", speed=SPEED, sensors="rtk") if autopilot == "px4"
               else ArduCopter(tmp_path / "copter", speed=SPEED))
    with vehicle:
        result = fly("--connect", vehicle.connect, "--mission", "lemniscate-fast", "--iterations", "0",
                     "--out", str(tmp_path / "runs"), "--json")
    assert result.returncode == 0, result.stderr
    assert "ignores the" not in result.stdout
    entry = json.loads(result.stdout.splitlines()[-1])["iterations"][0]
    assert entry["rms_continuous"] < 0.3 and entry["lag_s"] is not None, entry  # a staircase aborts at 1 m
    log = mavutil.mavlink_connection(str(only_run(tmp_path / "runs") / entry["tlog"]))
    stream = (entry["t0"] + 1.0, entry["t0"] + 9.0)
    echoes = [m for m in iter(lambda: log.recv_match(type="POSITION_TARGET_LOCAL_NED"), None)
              if stream[0] <= m.time_boot_ms / 1000.0 <= stream[1]]
    velocity_and_acceleration = 0x1F8  # their IGNORE bits
    assert len(echoes) >= 5 and all(m.type_mask & velocity_and_acceleration == 0 for m in echoes), \
        sorted({hex(m.type_mask) for m in echoes})
