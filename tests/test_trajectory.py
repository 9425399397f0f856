"""The path a table makes in time (ilc_companion/trajectory.py): pure."""

import numpy as np
import pytest

from ilc_companion.trajectory import TablePath, tracking_figures, wrap_angle


def circle_table(omega=1.0, radius=1.0, period=0.1, n=200):
    t = period * np.arange(n + 1)
    table = np.column_stack([radius * np.cos(omega * t), radius * np.sin(omega * t), np.full_like(t, -1.0),
                             wrap_angle(omega * t + np.pi / 2)])
    return t, table


def test_every_interpolation_passes_through_the_knots_at_their_sample_instants():
    _, table = circle_table(n=50)
    for interpolation in ("hold", "linear", "spline"):
        path = TablePath(table, t0=3.0, period=0.1, interpolation=interpolation)
        knot_times = 3.0 + 0.1 * np.arange(1, 51)
        assert np.allclose(path.positions(knot_times - (1e-9 if interpolation == "hold" else 0)), table[1:, :3],
                           atol=1e-9), interpolation


def test_the_staircase_holds_row_j_from_its_switch_and_sends_no_motion():
    _, table = circle_table(n=5)
    path = TablePath(table, t0=0.0, period=0.5, interpolation="hold")
    point = path.at(1.26)  # row 2 became active at 1.0
    assert np.array_equal(point.position, table[3, :3]) and point.yaw == pytest.approx(table[3, 3])
    assert not point.velocity.any() and not point.acceleration.any() and point.yaw_rate == 0.0


def test_the_spline_s_motion_is_the_path_s_own_derivatives():
    omega, radius = 1.0, 1.0
    t, table = circle_table(omega, radius, period=0.1, n=300)
    path = TablePath(table, t0=0.0, period=0.1, interpolation="spline")
    mid = np.linspace(5.0, 25.0, 97)  # away from the ends, which start and end at rest
    values, velocity, acceleration = path.evaluate(mid)
    assert np.allclose(velocity[:, 0], -radius * omega * np.sin(omega * mid), atol=2e-4)
    assert np.allclose(acceleration[:, 1], -radius * omega ** 2 * np.sin(omega * mid), atol=2e-3)
    assert np.allclose(velocity[:, 3], omega, atol=1e-3)  # the yaw rate, through the ±pi wrap
    # Consistent: the velocity is the position's numerical derivative.
    dt = 1e-5
    numerical = (path.positions(mid + dt) - path.positions(mid - dt)) / (2 * dt)
    assert np.allclose(numerical, velocity[:, :3], atol=1e-6)


def test_the_spline_has_no_curvature_at_its_ends_and_rests_outside():
    _, table = circle_table(n=40)
    path = TablePath(table, t0=1.0, period=0.1, interpolation="spline")
    for t in (1.0, path.end):
        assert np.allclose(path.at(t).acceleration, 0.0, atol=1e-9), t
    for t in (0.5, path.end + 1.0):
        assert np.allclose(path.at(t).velocity, 0.0) and np.allclose(path.at(t).acceleration, 0.0), t
    assert np.allclose(path.at(0.5).position, table[0, :3]) and np.allclose(path.at(99.0).position, table[-1, :3])


def test_a_table_that_starts_and_ends_at_rest_is_a_path_at_rest_there():
    """A ramped reference repeats its first and last points: the path leaves and reaches them still."""
    t = np.linspace(0, 1, 41)
    ease = 3 * t ** 2 - 2 * t ** 3
    table = np.column_stack([ease, np.zeros_like(t), -np.ones_like(t), np.zeros_like(t)])
    table = np.vstack([table[:1]] * 3 + [table] + [table[-1:]] * 3)
    path = TablePath(table, t0=0.0, period=0.1, interpolation="spline")
    assert np.linalg.norm(path.at(0.0).velocity) < 0.02 and np.linalg.norm(path.at(path.end).velocity) < 0.02


def test_one_learned_row_off_at_the_end_asks_no_jolt():
    """A correction of 1 cm on the last row costs about 6 cm / h^2 of acceleration at a clamped end;
    a natural end spreads it: a few m/s^2 at 10 rows/s, not tens."""
    table = np.zeros((40, 4))
    table[:, 2] = -1.0
    table[-1, 0] = 0.01
    peak, _ = TablePath(table, 0.0, 0.1, "spline").peak_acceleration()
    assert peak < 5.0


def test_linear_moves_at_constant_speed_and_its_implied_acceleration_is_the_jump_per_row():
    table = np.array([[0, 0, -1, 0], [0.1, 0, -1, 0], [0.2, 0, -1, 0], [0.2, 0.1, -1, 0]], dtype=float)
    path = TablePath(table, t0=0.0, period=0.1, interpolation="linear")
    assert np.allclose(path.at(0.15).velocity, [1.0, 0.0, 0.0])
    peak, knot = path.peak_acceleration()
    assert peak == pytest.approx(np.sqrt(2) / 0.1) and knot == 2  # the turn: 1 m/s east to 1 m/s north


def test_the_spline_s_peak_acceleration_is_the_largest_anywhere():
    _, table = circle_table(omega=1.5, radius=1.0, period=0.1, n=100)
    path = TablePath(table, t0=0.0, period=0.1, interpolation="spline")
    peak, _ = path.peak_acceleration()
    dense = np.linalg.norm(path.evaluate(np.linspace(0, path.end, 20001))[2][:, :3], axis=1)
    assert peak == pytest.approx(dense.max(), rel=1e-6)


def test_the_lag_of_a_flown_path_is_the_shift_that_brings_it_nearest_the_reference():
    _, table = circle_table()
    path = TablePath(table, 0.0, 0.1, "spline")
    times = np.arange(1.0, 18.0, 0.02)
    late = path.positions(times - 0.237) + np.array([0.05, -0.02, 0.0])  # late, and off by a constant
    figures = tracking_figures(path, times, late)
    assert figures.lag == pytest.approx(0.237, abs=0.003)
    assert figures.rms == pytest.approx(np.sqrt(np.mean(np.sum((late - path.positions(times)) ** 2, axis=1))))
    early = tracking_figures(path, times, path.positions(times + 0.1))
    assert early.lag == pytest.approx(-0.1, abs=0.003)


def test_no_lag_is_claimed_for_a_hover_or_beyond_the_search():
    hover = TablePath(np.tile([0.0, 0.0, -1.0, 0.0], (20, 1)), 0.0, 0.1, "spline")
    times = np.arange(0.0, 1.9, 0.02)
    assert tracking_figures(hover, times, hover.positions(times)).lag is None
    _, table = circle_table()
    path = TablePath(table, 0.0, 0.1, "spline")
    times = np.arange(3.0, 18.0, 0.02)
    assert tracking_figures(path, times, path.positions(times - 2.5)).lag is None  # past LAG_SEARCH
    assert tracking_figures(path, [], np.empty((0, 3))).lag is None


def test_a_long_flight_s_lag_is_found_in_bounded_time_and_memory():
    _, table = circle_table(n=18000)  # 30 min at 10 rows/s, reported at 50 Hz: 90,000 reports
    path = TablePath(table, 0.0, 0.1, "spline")
    times = np.arange(1.0, 1799.0, 0.02)
    figures = tracking_figures(path, times, path.positions(times - 0.3))
    assert figures.lag == pytest.approx(0.3, abs=0.01)
