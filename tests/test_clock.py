"""The SITL's pacing clock: what time the vehicle's clock reads between two simulated ticks."""

import pytest

from sitl import clock
from sitl.clock import Pacer


class FakeWall:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


@pytest.fixture
def wall(monkeypatch):
    fake = FakeWall()
    monkeypatch.setattr(clock.time, "monotonic", fake)
    return fake


def test_an_arrival_is_stamped_with_the_time_it_arrived_within_the_tick(wall):
    pacer = Pacer(2.0)  # 2x: a 5 ms tick lasts 2.5 ms of wall time
    pacer.restart(10.0)
    # The tick 10.000..10.005 is simulated already; the wall has paced 1 ms of it (0.5 ms at 2x).
    wall.now += 0.0005
    assert pacer.vehicle_time(10.005, 0.005) == pytest.approx(10.001)
    wall.now += 0.01  # late: the wall is past the tick, which has not been simulated yet
    assert pacer.vehicle_time(10.005, 0.005) == pytest.approx(10.005)


def test_unpaced_the_vehicle_clock_is_the_simulated_tick(wall):
    assert Pacer(None).vehicle_time(3.25, 0.005) == 3.25
