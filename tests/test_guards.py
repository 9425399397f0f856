"""Table guards: what is refused, and what clipping leaves."""

import dataclasses

import numpy as np
import pytest

from ilc_companion import guards, laws
from ilc_companion.missions import load_mission

MISSION = load_mission("lemniscate")  # fence ±1.6 m, z 0.3..2 m; corrections 0.5 m; steps 0.5 m; 1.5 m/s
REFERENCE = laws.initial_table(MISSION.rows)  # index 0 is the start, index j + 1 is row j


def test_the_reference_itself_passes():
    assert guards.violations(REFERENCE, REFERENCE, MISSION.safety, 1.0) == []


def test_each_limit_is_named_with_its_row():
    table = REFERENCE.copy()
    table[1 + 5, :3] += (0.3, 0.0, 0.0)  # a 0.3 m correction, steps around it under 0.5 m: allowed
    table[1 + 30, 2] = 2.3  # above the fence's 2.0 m ceiling, and a 1.3 m correction
    found = guards.violations(table, REFERENCE, MISSION.safety, 1.0)
    kinds = {(v.row, v.limit) for v in found}
    assert (30, "fence") in kinds and (30, "max_correction") in kinds
    assert (30, "max_step") in kinds and (31, "max_step") in kinds
    assert not any(v.row in (5, 6) for v in found)
    fence = next(v for v in found if v.limit == "fence")
    assert fence.value == pytest.approx(0.3) and "row 30 is 0.300 m outside the fence" in fence.describe()


def test_the_start_is_guarded_as_a_row_of_its_own():
    table = REFERENCE.copy()
    table[0, 0] = 1.7  # the start 0.1 m past the fence's +1.6 m, 1.7 m from where row 0 begins
    found = guards.violations(table, REFERENCE, MISSION.safety, 1.0)
    kinds = {(v.row, v.limit) for v in found}
    assert kinds == {("start", "fence"), ("start", "max_correction"), (0, "max_step")}
    assert next(v for v in found if v.limit == "fence").describe() == "the start is 0.100 m outside the fence"
    clipped, _ = guards.clip(table, REFERENCE, MISSION.safety, 1.0)
    assert guards.violations(clipped, REFERENCE, MISSION.safety, 1.0) == []


def test_a_slower_speed_limit_tightens_the_step_limit_and_is_the_one_named():
    safety = dataclasses.replace(MISSION.safety, max_speed=0.1)  # 0.1 m/s at 1 row/s: 0.1 m steps
    found = guards.violations(REFERENCE, REFERENCE, safety, 1.0)
    assert found and all(v.limit == "max_speed" and v.allowed == pytest.approx(0.1) for v in found)
    assert found[0].describe().endswith("m/s over max_speed 0.100 m/s")
    assert all(v.value > 0.1 for v in found)  # m/s: the step over one row's hold
    assert guards.violations(REFERENCE, REFERENCE, safety, 0.5) != found  # 0.2 m steps at 0.5 row/s


def test_clipping_brings_every_row_inside_every_limit():
    rng = np.random.default_rng(0)
    table = REFERENCE + np.c_[rng.normal(0, 0.6, (len(REFERENCE), 3)), np.zeros(len(REFERENCE))]
    assert guards.violations(table, REFERENCE, MISSION.safety, 1.0)
    clipped, found = guards.clip(table, REFERENCE, MISSION.safety, 1.0)
    assert found and guards.violations(clipped, REFERENCE, MISSION.safety, 1.0) == []
    np.testing.assert_array_equal(clipped[:, 3], table[:, 3])  # yaw untouched


@pytest.mark.parametrize("column, value", [(0, np.nan), (2, np.inf), (3, np.nan)])
def test_a_table_that_is_not_finite_is_refused_and_never_clipped(column, value):
    table = REFERENCE.copy()
    table[1 + 12, column] = value  # a comparison with NaN is False: the fence alone would pass it
    found = guards.violations(table, REFERENCE, MISSION.safety, 1.0)
    assert [(v.row, v.limit) for v in found] == [(12, "finite")]
    assert found[0].describe() == "row 12 is not a finite number"
    with pytest.raises(ValueError, match="not finite"):
        guards.clip(table, REFERENCE, MISSION.safety, 1.0)


def test_a_row_far_out_is_described_in_a_readable_number():
    table = REFERENCE.copy()
    table[1 + 3, 0] = 1e150
    fence = next(v for v in guards.violations(table, REFERENCE, MISSION.safety, 1.0) if v.limit == "fence")
    assert fence.describe() == "row 3 is 1e+150 m outside the fence"


def test_a_learned_table_that_asks_too_much_acceleration_is_refused_or_clipped():
    """Flown as a spline at 10 rows/s, a 3 cm zig-zag in the correction is an acceleration of
    about 12 m/s^2 the path would ask of the vehicle: refused by max_acceleration, or, clipped,
    brought within it; as a staircase the same table asks nothing of the path itself."""
    mission = load_mission("lemniscate-fast")
    reference = laws.initial_table(mission.rows)
    table = reference.copy()
    table[40:60:2, 0] += 0.03
    rate, safety = mission.timing.waypoint_rate, mission.safety
    broken = guards.violations(table, reference, safety, rate, "spline")
    assert [v.limit for v in broken] == ["max_acceleration"]
    assert broken[0].value > safety.max_acceleration and 39 <= broken[0].row <= 60
    assert "m/s^2 over max_acceleration 5.000 m/s^2" in broken[0].describe()
    assert guards.violations(table, reference, safety, rate, "hold") == []
    clipped, found = guards.clip(table, reference, safety, rate, "spline")
    assert found == broken and guards.violations(clipped, reference, safety, rate, "spline") == []
    # Clipped towards the reference, not past it: the zig-zag is smaller, the reference rows untouched.
    assert 0 < np.abs(clipped - reference).max() < 0.03 and np.array_equal(clipped[:40], reference[:40])


def test_a_learned_table_whose_first_setpoint_leaps_ahead_by_the_lead_is_refused_even_when_clipping():
    """With timing.lead the first setpoint is the path's point lead s on: a learned table that
    moves its first rows away from the start makes that a jump the mission check of the reference
    never saw. It is refused, and clipping (which knows steps between rows) does not let it by."""
    import dataclasses

    from ilc_companion.learning import LearningLoop

    mission = load_mission("lemniscate-fast")
    for on_violation in ("refuse", "clip"):
        led = dataclasses.replace(mission, timing=dataclasses.replace(mission.timing, lead=0.5),
                                  safety=dataclasses.replace(mission.safety, max_step=0.2,
                                                             on_violation=on_violation))
        loop = LearningLoop(led, iteration_limit=2)
        table = loop.first_table()
        assert loop.violations(table) == []  # the reference, ramped from rest: 0.5 s on is near the start
        # Learned rows easing 0.4 m away from the start, each step and the acceleration within limits.
        table[1:, 0] += np.cumsum(0.025 * np.r_[1, 2, 3, 4, 3, 2, 1, np.zeros(len(table) - 8)])
        assert guards.violations(table, loop.first_table(), led.safety, 10.0, "spline") == []
        (broken,) = loop.violations(table)
        assert broken.limit == "lead" and broken.value > 0.2
        assert broken.describe().startswith("the first setpoint, timing.lead ahead, is 0.")
        assert "over max_step 0.200 m" in broken.describe()
    lagless = LearningLoop(mission, iteration_limit=2)
    assert lagless.violations(table) == []  # no lead: the same table flies
