"""What every plant's stream of a table shares, pure: which row is active when, what the vehicle is
judged against at each instant, and the in-flight limits, each a small check with one method. The
MAVLink plant (flight.py) and the in-process plant (sitl/plant.py) do the I/O around it; each check
either applies to a plant or not (the bundled SITL has no rangefinder; a plant without telemetry
has no stall), and where it applies, both use this one.

Positions here are NED about the mission's origin, as the plants use them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .frames import box_to_ned
from .missions import Mission
from .trajectory import reference_path


@dataclass(frozen=True)
class RowSchedule:
    """Row j of `rows` is active from t0 + j * period; the stream ends at t0 + rows * period, and
    row j's flown position is sampled as it ends (the hover's at t0)."""

    t0: float
    period: float
    rows: int

    @property
    def end(self) -> float:
        return self.t0 + self.rows * self.period

    def row_at(self, t: float) -> int:
        """The active row at t (0 before t0, the last after the end)."""
        return min(max(int((t - self.t0) / self.period), 0), self.rows - 1)

    def ends(self, row: int) -> float:
        return self.t0 + (row + 1) * self.period

    def sample_times(self) -> np.ndarray:
        return self.t0 + self.period * np.arange(self.rows + 1)


@dataclass(frozen=True)
class TrackingErrorLimit:
    limit: float  # m: safety.max_tracking_error

    def broken(self, position: np.ndarray, expected: np.ndarray, row: int) -> str | None:
        error = math.hypot(*(np.asarray(expected, dtype=float)[:3] - position))  # hypot: per report, cheap
        if not math.isfinite(error):  # NaN passes every comparison: a report nothing can be judged by
            where = [round(float(v), 2) for v in position]
            return f"the vehicle reported a position that is not finite at row {row} (NED {where}): its estimate failed"
        if error > self.limit:
            return (f"tracking error {error:.2f} m at row {row} is over the mission's safety.max_tracking_error "
                    f"{self.limit} m")
        return None


@dataclass(frozen=True)
class Fence:
    low: np.ndarray  # NED
    high: np.ndarray

    def broken(self, position: np.ndarray, row: int) -> str | None:
        if np.any(position < self.low) or np.any(position > self.high):
            return f"the vehicle left the fence at row {row} (NED {[round(float(v), 2) for v in position]})"
        return None


@dataclass(frozen=True)
class RangefinderFloor:
    """The fence's floor as the rangefinder sees it: an estimate can drift while the ground does not."""

    floor: float  # m above the take-off ground: the fence's lowest point
    ground_z: float  # NED z of the take-off ground in the origin's frame

    def broken(self, measured: float | None, position: np.ndarray, row: int) -> str | None:
        if measured is None or measured >= self.floor:
            return None
        return (f"the vehicle is {measured:.2f} m above the ground by its rangefinder at row {row} (its estimate "
                f"says {self.ground_z - position[2]:.2f} m), below the fence's floor {self.floor:.2f} m")


class StreamChecks:
    """One table's stream as judged: the reference at each instant and every in-flight limit."""

    def __init__(self, mission: Mission, schedule: RowSchedule, ground_z: float = 0.0):
        self.reference = mission.rows_ned()
        # A staircase is judged against its active row; a moving path against where it is now.
        self.moving = mission.timing.interpolation != "hold"
        self.reference_path = reference_path(self.reference, schedule.t0, schedule.period)
        safety = mission.safety
        self.tracking = TrackingErrorLimit(safety.max_tracking_error)
        low, high = box_to_ned(safety.fence_min, safety.fence_max, mission.frame)
        self.fence = Fence(low, high)
        self.floor = RangefinderFloor(ground_z - high[2], ground_z)

    def expected(self, t: float, row: int) -> np.ndarray:
        return self.reference_path.positions([t])[0] if self.moving else self.reference[row, :3]

    def broken(self, position: np.ndarray, expected: np.ndarray, row: int,
               rangefinder: float | None = None) -> str | None:
        """Why the vehicle at `position`, where it should be `expected` (self.expected) while `row` is
        active, must be stopped, or None; `rangefinder` is the height it measures, None without one."""
        return (self.tracking.broken(position, expected, row) or self.fence.broken(position, row)
                or self.floor.broken(rangefinder, position, row))
