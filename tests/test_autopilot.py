"""The closed autopilot against the figures of its linearised loops (damping, bandwidth, settling)."""

import math

import numpy as np
import pytest

from sitl.physics import quaternion_to_euler
from sitl.vehicle import load_vehicle
from simflight import hovering, response

VEHICLE = load_vehicle()
GAINS = VEHICLE.autopilot
MASS = VEHICLE.airframe.mass


def linear_altitude_overshoot(step=1.0, dt=1e-4, seconds=10.0):
    """Overshoot of m x'' = Kp e + Ki int(e) - Kd x' for a step, by direct integration."""
    x = v = integral = 0.0
    peak = 0.0
    for _ in range(int(seconds / dt)):
        e = step - x
        integral += e * dt
        a = (GAINS.altitude_p * e + GAINS.altitude_i * integral - GAINS.altitude_d * v) / MASS
        v += a * dt
        x += v * dt
        peak = max(peak, x)
    return peak - step


def test_linearised_figures_match_the_loop_design():
    wn_alt = math.sqrt(GAINS.altitude_p / MASS)
    zeta_alt = GAINS.altitude_d / MASS / (2 * wn_alt)
    wn_xy = math.sqrt(VEHICLE.gravity * GAINS.position_p)
    zeta_xy = VEHICLE.gravity * GAINS.position_d / (2 * wn_xy)
    assert wn_alt == pytest.approx(3.6, abs=0.1) and zeta_alt == pytest.approx(1.1, abs=0.05)
    assert wn_xy == pytest.approx(1.5, abs=0.1) and zeta_xy == pytest.approx(0.3, abs=0.05)


def test_altitude_step_settles_without_overshoot_beyond_the_linear_bound():
    sim = hovering(altitude=1.0)
    t, p = response(sim, 30.0, (0.0, 0.0, -2.0))
    height = -p[:, 2]
    # The PID's integrator adds overshoot to the over-damped PD (about 6 % linear); thrust
    # saturation and motor lag may add a little more: allow 2 cm over the linear figure.
    bound = linear_altitude_overshoot() + 0.02
    peak = height.argmax()
    assert 0.0 < height[peak] - 2.0 <= bound
    # Then the slow integrator pole (Ki/Kp = 0.125 /s) pulls it back without oscillating.
    assert np.all(np.diff(height[peak:]) <= 1e-4)
    assert abs(height[t >= 15.0] - 2.0).max() < 0.02
    assert abs(height[-1] - 2.0) < 0.005
    # Horizontal position is undisturbed by a vertical step.
    assert np.abs(p[:, :2]).max() < 0.01


def test_horizontal_step_is_under_damped_with_a_peak_near_two_seconds():
    sim = hovering(altitude=1.0)
    t, p = response(sim, 12.0, (1.0, 0.0, -1.0))
    north = p[:, 0]
    wn = math.sqrt(VEHICLE.gravity * GAINS.position_p)
    zeta = VEHICLE.gravity * GAINS.position_d / (2 * wn)
    peak_time_linear = math.pi / (wn * math.sqrt(1 - zeta ** 2))
    overshoot_linear = math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2))
    i = north.argmax()
    assert 1.7 < t[i] < 2.4 and t[i] == pytest.approx(peak_time_linear, abs=0.25)
    assert north[i] - 1.0 == pytest.approx(overshoot_linear, abs=0.08)
    assert abs(north[-1] - 1.0) < 0.03
    assert np.abs(p[:, 2] + 1.0).max() < 0.05  # altitude held through the manoeuvre


def test_yaw_step_settles():
    sim = hovering(altitude=1.0)
    t, values = response(sim, 6.0, (0.0, 0.0, -1.0), yaw=1.0,
                         pick=lambda s: np.r_[quaternion_to_euler(s.physics.quaternion)[2], s.physics.position])
    yaw, p = values[:, 0], values[:, 1:]
    assert yaw.max() < 1.0 + 0.1
    assert abs(yaw[t >= 3.0] - 1.0).max() < 0.02
    assert np.abs(p[:, :2]).max() < 0.05
