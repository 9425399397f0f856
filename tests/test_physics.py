"""Rigid-body physics against first principles."""

import dataclasses
import math

import numpy as np
import pytest

from sitl.physics import Physics, quaternion_to_euler
from sitl.vehicle import load_vehicle

CALM = np.zeros(3)


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle()


def airborne(vehicle, altitude=5.0, rotor_speed=0.0):
    physics = Physics(vehicle)
    physics.reset(position=(0.0, 0.0, -altitude))
    physics.state[13:17] = rotor_speed
    return physics


def test_hover_equilibrium_at_computed_rotor_speed(vehicle):
    w_hover = vehicle.hover_rotor_speed
    assert 4 * vehicle.airframe.thrust_coefficient * w_hover ** 2 == pytest.approx(vehicle.weight, rel=1e-12)
    assert 4.72e-8 * w_hover ** 2 == pytest.approx(0.155, rel=0.02)  # a quarter of the Mambo's weight per rotor
    physics = airborne(vehicle, rotor_speed=w_hover)
    physics.step(np.full(4, w_hover), CALM, 3.0)
    assert np.abs(physics.position - (0, 0, -5.0)).max() < 1e-9
    assert np.abs(physics.velocity).max() < 1e-9
    assert np.abs(physics.body_rates).max() < 1e-9
    # 1 % less rotor speed is about 2 % less thrust: it must sink at about 0.02 g.
    physics.step(np.full(4, 0.99 * w_hover), CALM, 0.5)
    assert physics.velocity[2] > 0.0


def test_free_fall_at_g_with_rotors_off(vehicle):
    frictionless = dataclasses.replace(vehicle, airframe=dataclasses.replace(
        vehicle.airframe, drag_linear=0.0, drag_quadratic=0.0))
    physics = airborne(frictionless, altitude=10.0)
    physics.step(np.zeros(4), CALM, 1.0)
    assert physics.velocity[2] == pytest.approx(vehicle.gravity * 1.0, rel=1e-9)
    assert physics.position[2] == pytest.approx(-10.0 + 0.5 * vehicle.gravity, rel=1e-9)
    # With drag it falls slower and tends to the speed where drag equals weight.
    a = vehicle.airframe
    terminal = (-a.drag_linear + math.sqrt(a.drag_linear ** 2 + 4 * a.drag_quadratic * vehicle.weight)) / (
        2 * a.drag_quadratic)
    dragged = airborne(vehicle, altitude=500.0)
    dragged.step(np.zeros(4), CALM, 1.0)
    assert dragged.velocity[2] < vehicle.gravity * 1.0
    dragged.step(np.zeros(4), CALM, 14.0)
    assert dragged.velocity[2] == pytest.approx(terminal, rel=1e-3)


def _spin(vehicle, deltas, duration=0.2):
    """Rotor speeds around hover with zero net thrust change to first order; returns (roll, pitch, yaw) and rates."""
    w_hover = vehicle.hover_rotor_speed
    speeds = np.sqrt(w_hover ** 2 * (1.0 + 0.05 * np.asarray(deltas, dtype=float)))
    physics = airborne(vehicle, rotor_speed=speeds)
    physics.step(speeds, CALM, duration)
    return np.array(quaternion_to_euler(physics.quaternion)), physics.body_rates.copy()


def test_rotor_drag_torques_turn_the_expected_way(vehicle):
    # Rotors 2 and 4 spin anticlockwise seen from above; their drag torque turns the body clockwise
    # seen from above, which is positive yaw in NED.
    euler, rates = _spin(vehicle, [-1, 1, -1, 1])
    assert rates[2] > 0.05 and euler[2] > 0.0
    assert abs(rates[0]) < 1e-6 and abs(rates[1]) < 1e-6
    euler, rates = _spin(vehicle, [1, -1, 1, -1])
    assert rates[2] < -0.05


def test_differential_thrust_rolls_and_pitches_the_expected_way(vehicle):
    # More thrust on the left rotors (3, 4) rolls right side down: positive roll.
    euler, rates = _spin(vehicle, [-1, -1, 1, 1])
    assert rates[0] > 0.5 and abs(rates[1]) < 1e-6
    # More thrust on the front rotors (2, 3) pitches nose up: positive pitch.
    euler, rates = _spin(vehicle, [-1, 1, 1, -1])
    assert rates[1] > 0.5 and abs(rates[0]) < 1e-6


def test_motor_lag_is_first_order(vehicle):
    physics = airborne(vehicle)
    tau = vehicle.airframe.motor_time_constant
    physics.step(np.full(4, 1000.0), CALM, tau)
    assert physics.rotor_speeds[0] == pytest.approx(1000.0 * (1 - math.exp(-1)), rel=1e-4)


def test_rotor_speed_saturates(vehicle):
    physics = airborne(vehicle)
    physics.step(np.full(4, 10 * vehicle.airframe.max_rotor_speed), CALM, 0.5)
    assert physics.rotor_speeds.max() <= vehicle.airframe.max_rotor_speed + 1e-9
    assert physics.rotor_speeds.min() > 0.99 * vehicle.airframe.max_rotor_speed


def test_ground_holds_a_landed_vehicle_at_rest(vehicle):
    physics = Physics(vehicle)
    physics.reset(position=(0.3, -0.2, 0.0), yaw=0.7)
    idle = np.full(4, 0.3 * vehicle.hover_rotor_speed)
    physics.step(idle, np.array([1.0, 0.5, 0.0]), 5.0)
    assert physics.on_ground
    assert np.allclose(physics.position, (0.3, -0.2, 0.0), atol=1e-12)
    assert np.abs(physics.velocity).max() == 0.0
    assert quaternion_to_euler(physics.quaternion)[2] == pytest.approx(0.7)


def test_drop_lands_without_falling_through_then_takes_off(vehicle):
    physics = airborne(vehicle, altitude=0.5)
    lowest = -1.0
    for _ in range(200):
        physics.step(np.zeros(4), CALM, 0.005)
        lowest = max(lowest, physics.position[2])
    assert lowest <= 0.0 and physics.on_ground
    assert np.abs(physics.velocity).max() == 0.0
    # More thrust than weight lifts it off.
    physics.step(np.full(4, 1.2 * vehicle.hover_rotor_speed), CALM, 0.5)
    assert not physics.on_ground and physics.position[2] < -0.1
