"""Frame conversions: the one module every ENU/NED crossing goes through."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from ilc_companion.frames import (box_to_ned, enu_attitude_quaternion, enu_point, enu_to_frame, enu_yaw_quaternion,
                                  positions_from_ned, to_ned)

coordinate = st.floats(-100, 100)
point = st.tuples(coordinate, coordinate, coordinate)


@given(point, point, point)
def test_a_point_inside_a_box_stays_inside_it_in_ned(a, b, inside_share):
    low, high = np.minimum(a, b), np.maximum(a, b)
    inside = low + (high - low) * (np.array(inside_share) + 100) / 200
    for frame in ("enu", "ned"):
        lo, hi = box_to_ned(low, high, frame)
        p = positions_from_ned(inside[None, :], frame)[0]  # the swap is its own inverse
        assert np.all(lo <= p + 1e-9) and np.all(p <= hi + 1e-9)
        assert np.all(lo <= hi)


def test_enu_is_east_north_up():
    north_one_up_two = np.array([[1.0, 0.0, -2.0]])  # NED
    assert positions_from_ned(north_one_up_two, "enu").tolist() == [[0.0, 1.0, 2.0]]
    assert enu_point(north_one_up_two[0]) == {"x": 0.0, "y": 1.0, "z": 2.0}
    assert enu_to_frame((0.0, 1.0, 2.0), "ned") == (1.0, 0.0, -2.0)
    assert enu_to_frame((0.0, 1.0, 2.0), "enu") == (0.0, 1.0, 2.0)


def test_nose_north_is_a_quarter_turn_from_east_in_enu():
    q = enu_yaw_quaternion(0.0)  # NED yaw 0: nose north, ENU yaw +90 degrees
    assert np.isclose(2 * np.arctan2(q["z"], q["w"]), np.pi / 2)
    level = enu_attitude_quaternion(0.0, 0.0, 0.0)
    assert np.allclose([level[k] for k in "xyzw"], [q[k] for k in "xyzw"])


@given(st.floats(-1e6, 1e6))
def test_yaw_comes_back_wrapped(yaw):
    for frame in ("enu", "ned"):
        ned = to_ned(np.array([[0.0, 0.0, 1.0, yaw]]), frame)
        assert -np.pi <= ned[0, 3] < np.pi


def test_a_heading_interpolated_through_180_degrees_turns_the_short_way():
    from ilc_companion.frames import angle_difference, interpolate_angle

    # Reported 3.1 rad, then -3.1 rad (0.083 rad further round): halfway is +-pi, not 0.
    halfway = interpolate_angle([0.5], [0.0, 1.0], [3.1, -3.1])[0]
    assert abs(abs(halfway) - np.pi) < 1e-9
    assert angle_difference(np.pi, -np.pi) == 0.0 and abs(angle_difference(-3.1, 3.1) - (2 * np.pi - 6.2)) < 1e-12
    assert angle_difference(0.0, np.pi) == np.pi  # half a turn is +pi, in (-pi, pi]


@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-10, 10))
def test_a_recorded_attitude_gives_back_its_heading_in_either_frame(roll, pitch, yaw_ned):
    from ilc_companion.frames import angle_difference, yaw_from_enu_quaternion, yaw_from_ned

    q = enu_attitude_quaternion(roll, pitch, yaw_ned)  # what a recording keeps of a report
    for frame in ("enu", "ned"):
        heading = yaw_from_enu_quaternion(q, frame)
        assert abs(angle_difference(heading, yaw_from_ned(yaw_ned, frame))) < 1e-9
