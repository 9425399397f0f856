"""Commander behaviours flown in-process: return to launch, auto-disarm, refusals."""

import math

import numpy as np
import pytest

from sitl.commander import (_FEED_FORWARD_LIMIT_ACCELERATION, _FEED_FORWARD_LIMIT_VELOCITY,
                            _FEED_FORWARD_LIMIT_YAW_RATE, FlightMode, LandedState, Result)
from simflight import hovering, run
from sitl.simulator import Simulator


def test_return_to_launch_climbs_flies_home_and_lands():
    sim = hovering(altitude=0.6)
    run(sim, 8.0, (1.5, -1.0, -0.6))  # away from home, below RTL_RETURN_ALT (1 m)
    assert np.linalg.norm(sim.physics.position[:2] - (1.5, -1.0)) < 0.1
    assert sim.commander.request_return().ok
    highest = [0.0]

    def watch(s):
        highest[0] = max(highest[0], -s.physics.position[2])

    run(sim, 30.0, record=watch)
    assert highest[0] > 0.9  # climbed to the return altitude before going home
    assert sim.commander.landed_state == LandedState.ON_GROUND and not sim.commander.armed
    assert np.linalg.norm(sim.physics.position[:2]) < 0.15  # landed at home


def test_armed_without_take_off_disarms_itself():
    sim = Simulator(profile="calm")
    run(sim, 1.5)
    assert sim.commander.request_arm(True).ok
    run(sim, sim.parameters["COM_DISARM_PRFLT"] - 1.0)
    assert sim.commander.armed
    run(sim, 2.0)
    assert not sim.commander.armed


def test_refusals_carry_the_right_result():
    sim = Simulator(profile="calm")
    # No position estimate in the first second: modes that need one are temporarily rejected.
    assert sim.commander.request_mode(FlightMode.POSITION).result == Result.TEMPORARILY_REJECTED
    run(sim, 1.5)
    assert sim.commander.request_takeoff(1.0).result == Result.DENIED  # not armed
    assert sim.commander.request_mode(FlightMode.OFFBOARD).result == Result.DENIED  # no setpoints yet
    assert sim.commander.request_mode(FlightMode.GUIDED).result == Result.UNSUPPORTED  # ArduPilot's mode
    assert sim.commander.request_return().result == Result.DENIED  # no home before arming
    assert sim.commander.request_takeoff(25.0).result == Result.DENIED  # out of range
    assert not sim.commander.armed and sim.physics.on_ground


# ---- feed-forward of the streamed setpoint ------------------------------------------------------

HOVER = (0.0, 0.0, -1.0)


def test_feed_forward_beyond_its_bounds_or_not_finite_is_refused():
    sim = Simulator(profile="calm")
    run(sim, 1.5)
    commander = sim.commander
    assert commander.offboard_setpoint(HOVER, 0.0, (1.0, -2.0, 0.5), (0.5, 0.0, -1.0), 0.3)
    accepted = commander.offboard

    v_limit, a_limit, r_limit = (_FEED_FORWARD_LIMIT_VELOCITY, _FEED_FORWARD_LIMIT_ACCELERATION,
                                 _FEED_FORWARD_LIMIT_YAW_RATE)
    diagonal = 1.01 / np.sqrt(3.0)  # each axis within the bound, the vector beyond it
    refused = [
        dict(velocity=(v_limit * diagonal,) * 3), dict(velocity=(math.nan, 0.0, 0.0)),
        dict(velocity=(0.0, math.inf, 0.0)), dict(velocity=(1.0, 2.0)),
        dict(acceleration=(0.0, 0.0, -1.01 * a_limit)), dict(acceleration=(a_limit * diagonal,) * 3),
        dict(acceleration=(-math.inf, 0.0, 0.0)),
        dict(yaw_rate=1.01 * r_limit), dict(yaw_rate=-1.01 * r_limit), dict(yaw_rate=math.nan),
    ]
    for feed_forward in refused:
        assert not commander.offboard_setpoint(HOVER, 0.0, **feed_forward), feed_forward
        assert commander.offboard is accepted, feed_forward  # the last good setpoint still stands
    at_the_bounds = dict(velocity=(0.0, -v_limit, 0.0), acceleration=(a_limit, 0.0, 0.0), yaw_rate=-r_limit)
    assert commander.offboard_setpoint(HOVER, 0.0, **at_the_bounds)
    assert commander.offboard.feed_forward() == {"velocity", "acceleration", "yaw_rate"}


def test_position_only_setpoints_carry_no_feed_forward():
    sim = hovering()
    run(sim, 0.5, HOVER)
    assert sim.setpoint.feed_forward == frozenset()
    assert not sim.setpoint.velocity.any() and not sim.setpoint.acceleration.any() and sim.setpoint.yaw_rate == 0.0


def stream(sim, seconds, velocity=None, acceleration=None, yaw_rate=None, yaw=0.0, position=HOVER):
    for _ in range(int(round(seconds * sim.rate))):
        sim.commander.offboard_setpoint(position, yaw, velocity, acceleration, yaw_rate)
        sim.step()


def test_offboard_feed_forward_reaches_the_autopilot_until_the_stream_is_lost():
    sim = hovering()
    velocity, acceleration = np.array([0.2, -0.1, 0.05]), np.array([0.0, 0.3, 0.0])
    stream(sim, 0.5, velocity, acceleration, 0.1)
    setpoint = sim.setpoint
    assert setpoint.velocity.tolist() == velocity.tolist()
    assert setpoint.acceleration.tolist() == acceleration.tolist()
    assert setpoint.yaw_rate == 0.1
    assert setpoint.feed_forward == {"velocity", "acceleration", "yaw_rate"}
    # Silence: the last setpoint is flown as it came until COM_OF_LOSS_T, then the failsafe holds
    # without any feed-forward.
    loss = sim.parameters["COM_OF_LOSS_T"]
    run(sim, 0.8 * loss)
    assert sim.commander.mode == FlightMode.OFFBOARD and sim.setpoint.velocity.tolist() == velocity.tolist()
    run(sim, 0.4 * loss)
    assert sim.commander.mode == FlightMode.HOLD
    assert sim.setpoint.feed_forward == frozenset() and not sim.setpoint.velocity.any()


def test_other_modes_fly_no_feed_forward_although_a_stream_arrives():
    sim = hovering()
    assert sim.commander.request_mode(FlightMode.HOLD).ok
    stream(sim, 0.5, velocity=(0.3, 0.0, 0.0), yaw_rate=0.2)
    assert sim.commander.mode == FlightMode.HOLD
    assert sim.setpoint.feed_forward == frozenset() and not sim.setpoint.velocity.any()
    assert sim.setpoint.yaw_rate == 0.0


def test_a_yaw_rate_without_a_yaw_turns_the_vehicle():
    sim = hovering()
    start_yaw, rate = sim.setpoint.yaw, 0.5
    stream(sim, 2.0, yaw_rate=rate, yaw=None)
    assert sim.setpoint.yaw == pytest.approx(start_yaw + rate * 2.0, abs=0.02)
    assert sim.estimate.euler[2] == pytest.approx(sim.setpoint.yaw, abs=0.05)  # followed, not lagging
    stream(sim, 0.5, yaw_rate=None, yaw=None)
    assert sim.setpoint.yaw == pytest.approx(start_yaw + rate * 2.0, abs=0.02)  # no rate: the yaw stays


def guided_hover(altitude=1.0) -> Simulator:
    sim = Simulator(profile="calm", personality="ardupilot")
    run(sim, 1.5)
    assert sim.commander.request_mode(FlightMode.GUIDED).ok
    assert sim.commander.request_arm(True).ok
    assert sim.commander.request_takeoff(altitude).ok
    return sim


def test_guided_feed_forward_only_after_the_take_off_and_while_streamed():
    sim = guided_hover()
    stream(sim, 0.5, velocity=(0.0, 0.0, -0.2))  # during the take-off climb: not the stream's
    assert sim.commander.landed_state != LandedState.IN_AIR
    assert sim.setpoint.feed_forward == frozenset() and not sim.setpoint.velocity.any()
    run(sim, 5.0)  # the climb completes and GUIDED holds there
    assert sim.commander.landed_state == LandedState.IN_AIR
    stream(sim, 0.5, velocity=(0.1, 0.0, 0.0), acceleration=(0.0, 0.2, 0.0))
    assert sim.setpoint.feed_forward == {"velocity", "acceleration"}
    assert sim.setpoint.velocity.tolist() == [0.1, 0.0, 0.0]
    assert sim.setpoint.position.tolist() == list(HOVER)
    # GUIDED keeps its last target when the stream stops, but not the stream's motion.
    run(sim, 1.2 * sim.parameters["COM_OF_LOSS_T"])
    assert sim.commander.mode == FlightMode.GUIDED
    assert sim.setpoint.position.tolist() == list(HOVER)
    assert sim.setpoint.feed_forward == frozenset() and not sim.setpoint.velocity.any()
