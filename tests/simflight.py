"""In-process flying of the simulator for tests that need no MAVLink."""

import numpy as np

from sitl.commander import FlightMode
from sitl.simulator import Simulator


def run(sim: Simulator, seconds: float, setpoint=None, yaw=0.0, record=None):
    """Step for `seconds`, streaming an offboard setpoint if given; record(sim) after each step."""
    for _ in range(int(round(seconds * sim.rate))):
        if setpoint is not None:
            sim.commander.offboard_setpoint(np.asarray(setpoint, dtype=float), yaw)
        sim.step()
        if record is not None:
            record(sim)


def hovering(profile="calm", altitude=1.0, seed=0) -> Simulator:
    """A simulator whose vehicle hovers in OFFBOARD at `altitude` above the origin, settled."""
    sim = Simulator(profile=profile, seed=seed)
    run(sim, 1.5)
    assert sim.commander.request_arm(True).ok
    assert sim.commander.request_takeoff(altitude).ok
    run(sim, 6.0)
    target = (0.0, 0.0, -altitude)
    run(sim, 0.1, target)
    assert sim.commander.request_mode(FlightMode.OFFBOARD).ok
    run(sim, 6.0, target)
    return sim


def response(sim: Simulator, seconds: float, setpoint, yaw=0.0, pick=lambda s: s.physics.position.copy()):
    """Times (from the step) and picked values while flying to `setpoint`."""
    start = sim.time
    times, values = [], []

    def record(s):
        times.append(s.time - start)
        values.append(pick(s))

    run(sim, seconds, setpoint, yaw, record)
    return np.array(times), np.array(values)
