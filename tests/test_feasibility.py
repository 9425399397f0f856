"""The first flight's prediction (ilc_companion/feasibility.py): the model's own behaviour, its
vehicle classes against the loops they stand for, and what `check` and `fly` say with it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from ilc_companion import cli, feasibility
from ilc_companion.commands import fly_quietly
from ilc_companion.missions import bundled_missions, load_mission

REPO = Path(__file__).resolve().parents[1]
MAMBO = feasibility.VEHICLE_CLASSES["mambo"]

# The fast circle a user wrote: 1 m at 1.5 m/s, a staircase at 10 rows/s, off at full speed from a hover.
FAST_CIRCLE = """\
name: fastcircle
frame: enu
reference:
  generator: circle
  parameters: {radius: 1.0, omega: 1.5, z: 1.2}
  samples: {start: 0.0, stop: 4.2, step: 0.1}
timing: {waypoint_rate: 10.0}
learning: {law: p-type, gain: [0.5, 0.5, 0, 0], stop_mse: 0.001, iterations: 1}
safety:
  fence: {min: [-2, -2, 0.4], max: [2, 2, 2.2]}
  max_speed: 2.5
  max_tracking_error: 1.0
"""

LINE = """\
name: line
frame: enu
reference:
  generator: csv
  file: line.csv
timing: {{waypoint_rate: 10.0, interpolation: linear, feed_forward: {feed_forward}}}
learning: {{law: p-type, gain: [0.5, 0.5, 0, 0], stop_mse: 0.001, iterations: 1}}
safety:
  fence: {{min: [-1, -1, 0.4], max: [9, 1, 2]}}
"""


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def straight_line(tmp_path: Path, feed_forward: str) -> Path:
    """8 s along x at 0.5 m/s after a 2 s hover, at 10 rows/s."""
    t = np.arange(0, 10.0, 0.1)
    x = np.clip(t - 2.0, 0.0, None) * 0.5
    rows = "\n".join(f"{ti:.1f},{xi:.4f},0,1" for ti, xi in zip(t, x))
    write(tmp_path, "line.csv", "t,x,y,z\n" + rows + "\n")
    return write(tmp_path, "line.yaml", LINE.format(feed_forward=feed_forward))


def test_a_position_loop_runs_one_over_its_gain_behind_a_straight_line_and_feed_forward_removes_it(tmp_path):
    chased = feasibility.predict_first_flight(load_mission(straight_line(tmp_path, "none")), MAMBO)
    # The best shift over the whole line counts the start too, where the vehicle has yet to catch up.
    assert 1.0 / MAMBO.horizontal.position_gain < chased.lag < 1.0 / MAMBO.horizontal.position_gain + 0.1
    assert chased.largest > 0.5 / MAMBO.horizontal.position_gain  # v / Kp, and the seed's loops overshoot it
    carried = feasibility.predict_first_flight(load_mission(straight_line(tmp_path, "velocity")), MAMBO)
    assert carried.lag < 0.25 * chased.lag and carried.rms < 0.5 * chased.rms


def test_a_hover_is_predicted_still():
    mission = load_mission("lemniscate")
    still = type(mission)(**{**mission.__dict__, "rows": np.repeat(mission.rows[:1], len(mission.rows), axis=0)})
    assert feasibility.predict_first_flight(still, MAMBO).largest < 1e-9


def test_the_mambo_class_is_the_bundled_sitl_loops():
    autopilot = yaml.safe_load((REPO / "sitl" / "mambo.yaml").read_text())["autopilot"]
    mass = yaml.safe_load((REPO / "sitl" / "mambo.yaml").read_text())["airframe"]["mass"]
    inertia = yaml.safe_load((REPO / "sitl" / "mambo.yaml").read_text())["airframe"]["inertia"]
    horizontal, vertical = MAMBO.horizontal, MAMBO.vertical
    assert horizontal.position_gain == pytest.approx(autopilot["position_p"] / autopilot["position_d"])
    assert horizontal.velocity_time_constant == pytest.approx(1.0 / (9.81 * autopilot["position_d"]))
    assert vertical.position_gain == pytest.approx(autopilot["altitude_p"] / autopilot["altitude_d"])
    assert vertical.velocity_time_constant == pytest.approx(mass / autopilot["altitude_d"])
    # The attitude loops (I s^2 + Kd s + Kp): the slow pole of each, roll and pitch; the model's
    # one time constant lies between them.
    slow = []
    for axis, (p, d) in enumerate(((autopilot["roll_p"], autopilot["roll_d"]),
                                   (autopilot["pitch_p"], autopilot["pitch_d"]))):
        poles = np.roots([inertia[axis], d, p])
        slow.append(1.0 / min(-poles.real))
    assert min(slow) <= horizontal.acceleration_time_constant <= max(slow)


def test_no_bundled_mission_is_predicted_to_abort():
    for name in bundled_missions():
        mission = load_mission(name)
        for vehicle in feasibility.VEHICLE_CLASSES.values():
            assert not feasibility.predict_first_flight(mission, vehicle).breaks, (name, vehicle.name)


def test_check_warns_of_the_fast_circle_with_the_lag_it_predicts_and_what_to_change(tmp_path, capsys):
    assert cli.main(["check", str(write(tmp_path, "fastcircle.yaml", FAST_CIRCLE)), "--vehicle", "mambo"]) == 0
    out, err = capsys.readouterr()
    assert "first_flight   mambo: 0.8" in out or "first_flight   mambo: 0.9" in out  # s behind the path
    assert err.count("\n") == 1 and "predicted to break safety.max_tracking_error 1 m at row" in err
    assert "start the speed schedule at 0.5" in err and "timing.feed_forward: velocity+acceleration" in err
    assert cli.main(["check", str(tmp_path / "fastcircle.yaml"), "--json"]) == 0
    out, err = capsys.readouterr()
    predictions = json.loads(out)["first_flight"]
    assert [p["vehicle"] for p in predictions] == list(feasibility.VEHICLE_CLASSES)
    assert all(p["breaks"] and p["largest_error_m"] > 1.0 for p in predictions)
    assert err.count("predicted to break") == 3


@pytest.mark.sitl
def test_the_fast_circle_aborts_where_predicted_and_flies_at_the_speed_advised(tmp_path):
    mission_file = write(tmp_path, "fastcircle.yaml", FAST_CIRCLE)
    prediction = feasibility.predict_first_flight(load_mission(str(mission_file)), MAMBO)
    messages = []
    outcome = fly_quietly(["--mission", str(mission_file), "--plant", "in-process", "--wind", "calm",
                           "--iterations", "0", "--out", str(tmp_path / "runs"), "--no-report"])
    assert outcome.code == 1 and "tracking error" in outcome.message
    aborted_at = int(outcome.message.split(" at row ")[1].split()[0])
    assert abs(aborted_at - prediction.row) <= 1
    advice = feasibility.advice(load_mission(str(mission_file)), prediction)
    first = float(advice.split("start the speed schedule at ")[1].split()[0])
    assert 0.3 <= first < 1.0
    outcome = fly_quietly(["--mission", str(mission_file), "--plant", "in-process", "--wind", "calm",
                           "--iterations", "0", "--out", str(tmp_path / "slower"), "--no-report",
                           "--set", f"learning.speeds=[{first}, 1]"], on_iteration=messages.append)
    assert outcome.code == 0, outcome.message
    assert messages[0]["speed"] == first


@pytest.mark.sitl
@pytest.mark.parametrize("name", ["lemniscate-fast", "circle-fast", "circle", "rectangle"])
def test_the_prediction_is_near_what_the_bundled_sitl_flies_in_calm_air(tmp_path, name):
    """The model is a few linear loops: on the SITL it stands for, the first flight's continuous
    tracking error is predicted within a third, and its lag within 0.15 s."""
    prediction = feasibility.predict_first_flight(load_mission(name), MAMBO)
    flights = []
    outcome = fly_quietly(["--mission", name, "--plant", "in-process", "--wind", "calm", "--iterations", "0",
                           "--out", str(tmp_path), "--no-report"], on_iteration=flights.append)
    assert outcome.code == 0, outcome.message
    flown = flights[0]
    assert prediction.continuous_largest == pytest.approx(flown["max_error"], rel=0.33)
    assert prediction.rms == pytest.approx(flown["rms_continuous"], rel=0.4)
    assert abs(prediction.lag - flown["lag_s"]) < 0.15


@pytest.mark.sitl
def test_fly_warns_before_take_off_when_the_first_flight_is_predicted_to_abort(tmp_path, capsys):
    mission_file = write(tmp_path, "fastcircle.yaml", FAST_CIRCLE)
    code = cli.main(["fly", "--mission", str(mission_file), "--plant", "in-process", "--wind", "calm",
                     "--iterations", "0", "--out", str(tmp_path / "runs"), "--no-report"])
    captured = capsys.readouterr()
    assert code == 1
    assert captured.err.count("warning: the first flight is predicted to break") == 1
    assert "tracking error" in captured.err  # and then it flew, and the limit stopped it
    code = cli.main(["fly", "--mission", "circle-fast", "--plant", "in-process", "--iterations", "0",
                     "--out", str(tmp_path / "runs"), "--no-report"])
    assert code == 0 and "warning" not in capsys.readouterr().err
