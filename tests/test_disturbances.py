"""The disturbance model keeps what repeats between flights apart from what does not."""

import numpy as np
import pytest

from sitl.disturbances import Disturbances
from sitl.profiles import PROFILES, get_profile

DT = 0.005


def sweep(seed, profile="lab", seconds=20.0):
    """Fly a fixed path through the room; return the repeatable and non-repeatable parts."""
    d = Disturbances(get_profile(profile), seed, DT)
    rows = []
    for k in range(int(seconds / DT)):
        t = k * DT
        p = np.array([np.sin(0.3 * t), np.sin(0.3 * t) * np.cos(0.3 * t), -1.0])
        d.update(p)
        rows.append(np.r_[d.steady_wind + d.gust, d.bias, d.turbulence, d.position_noise])
    rows = np.array(rows)
    return rows[:, :6], rows[:, 6:9], rows[:, 9:12]


def test_repeatable_part_is_identical_between_flights_and_the_rest_is_not():
    repeat_a, turb_a, noise_a = sweep(seed=1)
    repeat_b, turb_b, noise_b = sweep(seed=2)
    np.testing.assert_array_equal(repeat_a, repeat_b)
    assert np.corrcoef(turb_a[:, 0], turb_b[:, 0])[0, 1] < 0.5
    assert np.abs(noise_a - noise_b).mean() > 0.001
    # Same seed, same everything: runs are reproducible.
    again = sweep(seed=1)
    np.testing.assert_array_equal(turb_a, again[1])


def test_non_repeatable_statistics_match_the_profile():
    lab = PROFILES["lab"]
    _, turbulence, noise = sweep(seed=3, seconds=200.0)
    assert noise.std(axis=0) == pytest.approx(np.full(3, lab.position_noise_sigma), rel=0.15)
    assert turbulence.std(axis=0) == pytest.approx(np.full(3, lab.turbulence_sigma), rel=0.3)
    # "A few mm RMS": a small indoor lab's estimator noise.
    assert 0.001 <= lab.position_noise_sigma <= 0.005


def test_gust_field_depends_on_position_not_time():
    d = Disturbances(get_profile("lab"), 0, DT)
    here, there = np.array([0.0, 0.0, -1.0]), np.array([0.6, -0.4, -1.0])
    d.update(here)
    first = d.gust.copy()
    d.update(there)
    assert np.abs(d.gust - first).max() > 0.01
    for _ in range(1000):
        d.update(here)
    np.testing.assert_array_equal(d.gust, first)


def test_calm_has_nothing():
    repeatable, turbulence, noise = sweep(seed=0, profile="calm", seconds=1.0)
    assert not repeatable.any() and not turbulence.any() and not noise.any()


def test_unknown_profile_is_a_clear_error():
    with pytest.raises(ValueError, match="choose one of calm, lab, gusty"):
        get_profile("hurricane")
