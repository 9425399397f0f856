"""The flight core (ilc_companion/flight_core.py): the row schedule and the in-flight checks every
plant's stream is judged by. Pure, except the last tests, which fly the in-process plant into each
check that applies to it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ilc_companion.flight_core import Fence, RangefinderFloor, RowSchedule, StreamChecks, TrackingErrorLimit
from ilc_companion.missions import load_mission


def test_the_schedule_makes_row_j_active_from_t0_plus_j_periods_and_samples_it_as_it_ends():
    schedule = RowSchedule(t0=10.0, period=0.5, rows=4)
    assert schedule.end == 12.0
    assert [schedule.row_at(t) for t in (9.0, 10.0, 10.49, 10.5, 11.99, 12.0, 20.0)] == [0, 0, 0, 1, 3, 3, 3]
    assert schedule.ends(0) == 10.5 and schedule.ends(3) == 12.0
    np.testing.assert_allclose(schedule.sample_times(), [10.0, 10.5, 11.0, 11.5, 12.0])


def test_the_tracking_error_limit_breaks_only_beyond_it_and_names_row_and_limit():
    check = TrackingErrorLimit(0.8)
    assert check.broken(np.zeros(3), np.array([0.79, 0.0, 0.0, 1.0]), 3) is None  # yaw is not a distance
    said = check.broken(np.zeros(3), np.array([0.6, 0.6, 0.0]), 7)
    assert said == "tracking error 0.85 m at row 7 is over the mission's safety.max_tracking_error 0.8 m"


def test_a_position_that_is_not_finite_breaks_the_flight():
    """NaN passes every comparison: without this a failed estimate would fly on unjudged."""
    said = TrackingErrorLimit(1.0).broken(np.array([np.nan, 0.0, -1.0]), np.array([0.0, 0.0, -1.0, 0.0]), 3)
    assert said == ("the vehicle reported a position that is not finite at row 3 (NED [nan, 0.0, -1.0]): its "
                    "estimate failed")


def test_the_fence_breaks_outside_its_box_on_any_axis():
    fence = Fence(np.array([-1.0, -1.0, -2.0]), np.array([1.0, 1.0, -0.3]))
    assert fence.broken(np.array([0.9, -0.9, -1.0]), 2) is None
    assert fence.broken(np.array([0.0, 0.0, -0.2]), 4) == "the vehicle left the fence at row 4 (NED [0.0, 0.0, -0.2])"
    assert "left the fence" in fence.broken(np.array([1.01, 0.0, -1.0]), 0)


def test_the_rangefinder_floor_breaks_on_what_it_measures_not_on_the_estimate():
    floor = RangefinderFloor(floor=0.3, ground_z=0.0)
    high = np.array([0.0, 0.0, -1.0])  # the estimate says 1 m up
    assert floor.broken(None, high, 5) is None  # no rangefinder: not judged by one
    assert floor.broken(0.31, high, 5) is None
    assert floor.broken(0.12, high, 5) == ("the vehicle is 0.12 m above the ground by its rangefinder at row 5 (its "
                                           "estimate says 1.00 m), below the fence's floor 0.30 m")


def test_a_staircase_is_judged_against_its_row_and_a_moving_path_against_where_it_is_now():
    held = load_mission("lemniscate")
    schedule = RowSchedule(0.0, 1.0, len(held.rows))
    checks = StreamChecks(held, schedule)
    np.testing.assert_allclose(checks.expected(3.7, 3), held.rows_ned()[3, :3])
    fast = load_mission("lemniscate-fast")
    schedule = RowSchedule(0.0, 0.1, len(fast.rows))
    moving = StreamChecks(fast, schedule)
    # Row j's knot is at t0 + (j + 1) period: 0.45 s is between rows 3 and 4, on the path.
    between = moving.expected(0.45, 4)
    rows = fast.rows_ned()
    assert np.linalg.norm(between - 0.5 * (rows[3, :3] + rows[4, :3])) < 0.01
    assert not np.allclose(between, rows[4, :3])


def test_the_checks_come_in_order_tracking_fence_floor():
    mission = load_mission("lemniscate")
    checks = StreamChecks(mission, RowSchedule(0.0, 1.0, len(mission.rows)), ground_z=0.0)
    row = mission.rows_ned()[0, :3]
    assert checks.broken(row, row, 0, rangefinder=1.0) is None
    assert checks.broken(row, row, 0, rangefinder=0.1).startswith("the vehicle is 0.10 m above the ground")
    outside = row + np.array([0.0, 0.0, 5.0])  # 5 m below the row: far off it, under the fence too
    assert checks.broken(outside, row, 0, rangefinder=0.1).startswith("tracking error 5.00 m")


# ---- the in-process plant meets each check that applies to it -----------------------------------

FAST = Path(__file__).resolve().parents[1] / "missions" / "lemniscate-fast.yaml"


def flown_in_process(mission, during_stream=None, phase="stream"):
    """Fly the reference once on the in-process plant; `during_stream(plant)` runs after each of its
    control periods in `phase`."""
    from sitl.plant import InProcessPlant

    plant = InProcessPlant(mission)
    plant.prepare(None)
    phases, step, note = [], plant.sim.step, plant._phase
    plant._phase = lambda phase: (phases.append(phase), note(phase))

    def stepped():
        step()
        if during_stream and phases and phases[-1] == phase:
            during_stream(plant)

    plant.sim.step = stepped
    return plant.fly(0, np.vstack([mission.rows[:1], mission.rows]), None)


@pytest.mark.sitl
@pytest.mark.parametrize("old, new, said", [
    ("max_tracking_error: 1.0", "max_tracking_error: 0.1", "over the mission's safety.max_tracking_error 0.1 m"),
    ("fence: {min: [-2.0, -2.0, 0.3], max: [2.0, 2.0, 2.2]}", "fence: {min: [-1.01, -0.6, 0.3], max: [1.01, 0.6, 2.2]}",
     "the vehicle left the fence at row"),
])
def test_the_in_process_plant_aborts_on_the_tracking_error_and_the_fence(tmp_path, old, new, said):
    from ilc_companion.plant import FlightAborted

    text = FAST.read_text()
    assert old in text
    (tmp_path / "tight.yaml").write_text(text.replace(old, new))
    with pytest.raises(FlightAborted, match=said):
        flown_in_process(load_mission(str(tmp_path / "tight.yaml")))


@pytest.mark.sitl
@pytest.mark.parametrize("phase", ["go-to-start", "stream"])
def test_the_in_process_plant_stops_when_a_failsafe_takes_the_vehicle_out_of_offboard(phase):
    """Before, it went on commanding a vehicle its own failsafe held: in the stream it called the
    flight flown, before it it waited out the settle timeout and blamed the hover."""
    from sitl.commander import FlightMode

    from ilc_companion.plant import ControlTaken

    periods = []

    def failsafe_after_a_second(plant):
        periods.append(plant.sim.time)
        if len(periods) == 200 and plant.sim.commander.mode == FlightMode.OFFBOARD:
            plant.sim.commander._failsafe("a test's failsafe")

    with pytest.raises(ControlTaken, match=r"left offboard mode \(now hold, a test's failsafe\): a failsafe took"):
        flown_in_process(load_mission("lemniscate-fast"), failsafe_after_a_second, phase)
    assert len(periods) < 250  # stopped within the next report, not at the end of the table
