"""Commander behaviours flown in-process: return to launch, auto-disarm, refusals."""

import numpy as np

from sitl.commander import FlightMode, LandedState, Result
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
