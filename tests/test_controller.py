"""The closed autopilot's feed-forward (sitl/controller.py) flown on the rigid body, with the true
state as the estimate and no drag or wind, so every lag left is the controller's own."""

import dataclasses
import math

import numpy as np
import pytest

from sitl.controller import CMD_PITCH, CMD_ROLL, CMD_THRUST, CONTROLLER_STATE_SIZE, Autopilot
from sitl.physics import Physics, quaternion_to_euler
from sitl.vehicle import load_vehicle

CALM = np.zeros(3)
ALTITUDE = 5.0


@pytest.fixture(scope="module")
def vehicle():
    """The Mambo without aerodynamic drag: holding a speed then needs no tilt."""
    mambo = load_vehicle()
    return dataclasses.replace(mambo, airframe=dataclasses.replace(mambo.airframe, drag_linear=0.0,
                                                                   drag_quadratic=0.0))


def fly(vehicle, seconds, setpoint_at, yaw=0.0):
    """Hover at ALTITUDE facing `yaw`, then fly setpoint_at(t) -> (position, yaw, velocity,
    acceleration, yaw rate) for `seconds`; returns times, positions, euler angles, setpoints."""
    physics = Physics(vehicle)
    physics.reset(position=(0.0, 0.0, -ALTITUDE), yaw=yaw)
    physics.state[13:17] = vehicle.hover_rotor_speed
    autopilot = Autopilot(vehicle)
    times, positions, eulers, setpoints = [], [], [], []
    for k in range(int(round(seconds / autopilot.dt))):
        t = k * autopilot.dt
        setpoint = setpoint_at(t)
        euler = np.array(quaternion_to_euler(physics.quaternion))
        command = autopilot.fly(physics.position, physics.velocity, euler, physics.body_rates, *setpoint)
        physics.step(command, CALM, autopilot.dt)
        times.append(t + autopilot.dt)
        positions.append(physics.position.copy())
        eulers.append(np.array(quaternion_to_euler(physics.quaternion)))
        setpoints.append(setpoint_at(t + autopilot.dt))
    return np.array(times), np.array(positions), np.array(eulers), setpoints


def ramp(speed_ned, yaw=0.0, feed_forward=True):
    """A setpoint moving at a constant velocity from the hover point."""
    speed_ned = np.asarray(speed_ned, dtype=float)
    start = np.array([0.0, 0.0, -ALTITUDE])
    return lambda t: (start + speed_ned * t, yaw, speed_ned if feed_forward else None, None, 0.0)


@pytest.mark.parametrize("yaw", [0.0, 0.7])
def test_velocity_feed_forward_removes_the_lag_of_a_ramp(vehicle, yaw):
    gains = vehicle.autopilot
    speed = 1.0
    direction = np.array([math.cos(0.3), math.sin(0.3), 0.0])  # not along the nose: both tilt axes
    lags = {}
    for feed_forward in (False, True):
        times, positions, _, setpoints = fly(vehicle, 16.0, ramp(speed * direction, yaw, feed_forward), yaw)
        late = times > 13.0
        offsets = np.array([sp[0] for sp in setpoints])[late] - positions[late]
        lags[feed_forward] = float(np.mean(offsets @ direction))
    # The seed's damping on the vehicle's velocity balances the position term Kd/Kp * v behind.
    assert lags[False] == pytest.approx(gains.position_d / gains.position_p * speed, rel=0.05)
    assert abs(lags[True]) < 0.03 * lags[False]


def test_vertical_velocity_feed_forward_removes_the_climb_lag(vehicle):
    lags = {}
    for feed_forward in (False, True):
        times, positions, _, setpoints = fly(vehicle, 3.0, ramp((0.0, 0.0, -0.5), feed_forward=feed_forward))
        late = times > 2.0
        lags[feed_forward] = float(np.mean(positions[late, 2] - np.array([sp[0][2] for sp in setpoints])[late]))
    assert lags[False] > 0.1  # below a climbing setpoint by the damping term
    assert abs(lags[True]) < 0.1 * lags[False]


def test_yaw_rate_feed_forward_removes_the_lag_of_a_turn(vehicle):
    gains = vehicle.autopilot
    rate = 0.5
    lags = {}
    for feed_forward in (False, True):
        def turning(t):
            return np.array([0.0, 0.0, -ALTITUDE]), rate * t, None, None, rate if feed_forward else 0.0
        times, _, eulers, setpoints = fly(vehicle, 3.0, turning)
        late = times > 2.0
        lags[feed_forward] = float(np.mean(np.array([sp[1] for sp in setpoints])[late] - eulers[late, 2]))
    assert lags[False] == pytest.approx(gains.yaw_d / gains.yaw_p * rate, rel=0.1)
    assert abs(lags[True]) < 0.05 * lags[False]


def one_period(vehicle, yaw, acceleration):
    """The commands of one control period in a still hover on the setpoint, facing `yaw`."""
    autopilot = Autopilot(vehicle)
    here = np.array([0.0, 0.0, -ALTITUDE])
    autopilot.fly(here, np.zeros(3), np.array([0.0, 0.0, yaw]), np.zeros(3), here, yaw, np.zeros(3),
                  np.asarray(acceleration, dtype=float), 0.0)
    assert autopilot.state.shape == (CONTROLLER_STATE_SIZE,)
    return autopilot.state[CMD_ROLL], autopilot.state[CMD_PITCH], autopilot.state[CMD_THRUST]


@pytest.mark.parametrize("yaw", [0.0, 1.2, -2.5])
def test_acceleration_feed_forward_is_a_tilt_of_a_over_g(vehicle, yaw):
    g = vehicle.gravity
    forward, right = 1.0, -0.5  # m/s^2 along the nose and to its right
    acceleration = (forward * math.cos(yaw) - right * math.sin(yaw),
                    forward * math.sin(yaw) + right * math.cos(yaw), 0.0)
    roll, pitch, thrust = one_period(vehicle, yaw, acceleration)
    assert pitch == pytest.approx(-forward / g, rel=1e-9)  # nose down to speed up forwards
    assert roll == pytest.approx(right / g, rel=1e-9)  # right side down to speed up to the right
    assert thrust == pytest.approx(vehicle.weight, rel=1e-9)  # level: hover thrust, as without


def test_acceleration_feed_forward_stays_within_the_tilt_limit(vehicle):
    limit = vehicle.autopilot.max_tilt
    roll, pitch, _ = one_period(vehicle, 0.0, (-3.0 * vehicle.gravity, 4.0 * vehicle.gravity, 0.0))
    assert math.hypot(roll, pitch) == pytest.approx(limit, rel=1e-9)
    assert math.atan2(roll, -pitch) == pytest.approx(math.atan2(4.0, -3.0), rel=1e-9)  # direction kept


def test_vertical_acceleration_feed_forward_adds_m_a_to_the_hover_thrust(vehicle):
    mass = vehicle.airframe.mass
    _, _, thrust = one_period(vehicle, 0.0, (0.0, 0.0, -2.0))  # NED: 2 m/s^2 upwards
    assert thrust == pytest.approx(vehicle.weight + mass * 2.0, rel=1e-9)


def test_a_constant_acceleration_is_flown_at_its_tilt(vehicle):
    a = 0.5  # m/s^2 north, from a hover
    start = np.array([0.0, 0.0, -ALTITUDE])
    errors, pitches = {}, None
    for feed_forward in (False, True):
        def accelerating(t):
            position = start + np.array([0.5 * a * t * t, 0.0, 0.0])
            if not feed_forward:
                return position, 0.0, None, None, 0.0
            return position, 0.0, np.array([a * t, 0.0, 0.0]), np.array([a, 0.0, 0.0]), 0.0
        times, positions, eulers, setpoints = fly(vehicle, 6.0, accelerating)
        wanted = np.array([sp[0] for sp in setpoints])
        errors[feed_forward] = float(np.max(np.linalg.norm(wanted - positions, axis=1)[times > 1.0]))
        if feed_forward:
            pitches = eulers[times > 3.0, 1]  # once the attitude loop's start transient has died
    assert errors[True] < 0.05 * errors[False]
    assert np.mean(pitches) == pytest.approx(-a / vehicle.gravity, rel=0.1)
