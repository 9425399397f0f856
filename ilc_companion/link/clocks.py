"""The vehicle's clock, as the link knows it. Both clocks answer the same questions (`observe` a
stamp, `now`, `valid`, `stale`, `paused`), so the link and the flight never ask which one runs:

- VehicleClock estimates the time of a vehicle that keeps its own (a real one, a SITL at any
  speed) from the stamps of its telemetry and the wall clock;
- LockstepClock is the time a vehicle in exact lockstep said it reached (link/lockstep.py): it
  moves only when the companion grants time.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Protocol

import numpy as np

from .errors import LinkError


class Clock(Protocol):
    speed: float  # vehicle s per wall s (1 under lockstep: waits are counted on the vehicle's clock)
    interval: float  # vehicle s between distinct telemetry stamps (0: not measured)

    def observe(self, vehicle_time: float, wall: float | None = None) -> None: ...
    def paused(self, resumed: float) -> None: ...
    @property
    def valid(self) -> bool: ...
    def now(self, wall: float | None = None) -> float: ...
    def stale(self) -> bool: ...


class VehicleClock:
    """Estimates the vehicle's clock now from the timestamps of its telemetry.

    The vehicle may run at any speed relative to the wall (a SITL at 50x, a real vehicle at 1x),
    and that speed may change (a simulator that fell behind re-anchors its pace): the speed is
    the median of the rates over `slope_gap` steps of wall time within the last `span` seconds
    (a simulator that slipped or was held for a moment does not read slow for a second after),
    and the least-delayed recent sample anchors the offset (network delay only ever makes a
    timestamp look older); a gap in the reports ends the anchoring of those before it. Without
    telemetry the clock stops just past the time the next report was due: what the vehicle's time
    is then nobody knows, and the schedule waits rather than run blind.

    A report interval is the vehicle time between distinct stamps: streams sent in the same tick
    (the SITL's ATTITUDE and LOCAL_POSITION_NED) tell the time once.
    """

    span = 1.0  # s of wall time the speed is measured over
    slope_gap = 0.05  # wall s between the two reports of each rate the median is taken of
    # s of vehicle time whose samples may anchor the offset: long enough to find a report that came
    # without delay, short enough to follow a simulator whose time was held.
    anchor_window = 0.05
    # The estimate stays within `lead_intervals` report intervals of the newest stamp (a radio's
    # jitter), and at least one interval and `lead_jitter` wall s (a busy machine's).
    lead_intervals, lead_jitter = 1.5, 0.003
    gap_factor = 1.25  # report intervals (and 5 ms) of silence after which older reports stop anchoring

    def __init__(self):
        self._samples: deque[tuple[float, float]] = deque()  # (wall, vehicle)
        self.speed = 1.0
        self.interval = 0.0  # vehicle s between distinct stamps
        self._speed_measured = -float("inf")  # wall time of the last measurement
        self._resumed = -float("inf")  # wall time this process last came back from a pause

    def paused(self, resumed: float) -> None:
        """This process did not run until wall time `resumed` (the machine or the process was
        paused): reports from before it say nothing about the offset now, whether the vehicle
        went on meanwhile (a real one) or paused too (a simulator on the same machine)."""
        self._resumed = resumed

    def observe(self, vehicle_time: float, wall: float | None = None) -> None:
        wall = time.monotonic() if wall is None else wall
        samples = self._samples
        if samples and vehicle_time < samples[-1][1] - 1.0:
            samples.clear()  # the vehicle rebooted (or another one took its place): start over
        if len(samples) > 2 and wall - samples[-1][0] > self.gap_factor * self.interval / self.speed + 0.005:
            # Reports stopped for a while: the vehicle (a simulator descheduled, whose time then
            # slipped) or the link paused. The ones from before say nothing about the offset now.
            self._resumed = wall
        samples.append((wall, vehicle_time))
        while len(samples) > 2 and wall - samples[0][0] > self.span:
            samples.popleft()
        if wall - self._speed_measured >= self.slope_gap:  # they change slowly: not on every report
            self._measure(wall)

    def _measure(self, wall: float) -> None:
        """The speed and the report interval, from the reports of the last `span` of wall time."""
        walls, times = np.array(self._samples).T
        distinct = np.unique(times)
        if len(distinct) > 1:
            self.interval = float((distinct[-1] - distinct[0]) / (len(distinct) - 1))
        if walls[-1] - walls[0] <= self.slope_gap:
            return
        earlier = np.searchsorted(walls, walls - self.slope_gap, side="right") - 1
        later = np.flatnonzero(earlier >= 0)
        rates = (times[later] - times[earlier[later]]) / (walls[later] - walls[earlier[later]])
        speed = float(np.median(rates))
        if speed > 0:
            self.speed = speed
            self._speed_measured = wall

    @property
    def valid(self) -> bool:
        return bool(self._samples)

    def now(self, wall: float | None = None) -> float:
        samples = tuple(self._samples)  # one atomic copy: the link's sender thread reads this too
        if not samples:
            raise LinkError("no timestamped telemetry from the vehicle yet")
        wall = time.monotonic() if wall is None else wall
        newest_wall, newest = samples[-1]
        estimate = newest + (wall - newest_wall) * self.speed
        for w, v in reversed(samples):  # newest first: the window is a few reports, not the deque
            if newest - v > self.anchor_window or w < self._resumed:
                break
            estimate = max(estimate, v + (wall - w) * self.speed)
        # Never run far ahead of what the vehicle said: a simulator that paused (or was held for
        # a companion that fell behind) must not find its rows sent early once it goes on.
        lead = max(self.lead_intervals * self.interval, self.interval + self.lead_jitter * self.speed)
        return min(estimate, newest + lead)

    def stale(self) -> bool:
        """True after a pause of this process until a report from after it came: until then the
        clock can only guess, and a short wait for that report is worth it."""
        samples = tuple(self._samples)
        return bool(samples) and samples[-1][0] < self._resumed


class LockstepClock:
    """The vehicle's clock under exact lockstep (link/lockstep.py): the time it said it stands at,
    exactly; it moves only when the companion grants time and the vehicle reports reaching it."""

    speed = 1.0  # vehicle s per s of the companion's waiting: what its waits are counted in
    interval = 0.0

    def __init__(self):
        self.reached: float | None = None
        self._stamps: tuple[float, float] | None = None  # the first and the newest telemetry stamp

    def reach(self, vehicle_time: float) -> None:
        self.reached = vehicle_time if self.reached is None else max(self.reached, vehicle_time)

    def observe(self, vehicle_time: float, wall: float | None = None) -> None:
        # Telemetry stamps tell nothing the reached reports do not, but for one thing: a vehicle
        # whose stamps move while it never answered a grant runs on its own clock.
        self._stamps = (vehicle_time if self._stamps is None else self._stamps[0], vehicle_time)

    @property
    def stamps_moved(self) -> bool:
        return self._stamps is not None and self._stamps[1] > self._stamps[0]

    def paused(self, resumed: float) -> None:
        pass  # a pause of this process costs the vehicle no time

    @property
    def valid(self) -> bool:
        return self.reached is not None

    def now(self, wall: float | None = None) -> float:
        """The time reached; `wall` is not needed (the vehicle waits for the companion)."""
        return 0.0 if self.reached is None else self.reached

    def stale(self) -> bool:
        return False
