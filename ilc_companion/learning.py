"""The learning loop itself, pure: the history of flights, the law, the guards and the stop rules.
No I/O: a table goes out, a flight's sampled positions come back, and the loop answers with the
next table or a typed reason to stop. `Session` drives it with a plant and a run directory;
docs/architecture.md draws the whole step.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from . import guards, laws
from .frames import angle_difference
from .missions import Mission
from .progress import format_mse

DIVERGENCE_RISE = 1.1  # MSE over 1.1 x the previous flight's, twice in a row: the law diverges


class Stop(enum.Enum):
    """Why a session ended; the StopReason's message says the details."""

    CRITERION = "criterion"
    DIVERGING = "diverging"
    ITERATION_LIMIT = "iteration limit"
    TABLE_REFUSED = "table refused"  # a guard refused the next table the law learned
    UNSAFE_TABLE = "unsafe table"  # a table about to fly (resumed, edited) breaks the guards
    ABORTED = "aborted"  # a safety limit stopped a flight
    CONTROL_TAKEN = "control taken"  # the pilot or a failsafe took the vehicle
    DISARMED = "disarmed"  # the vehicle disarmed in flight (a kill switch, a ground station, a failsafe)
    INTERRUPTED = "interrupted"  # Ctrl-C, SIGTERM, SIGHUP
    FAILED = "failed"  # the vehicle, the link or the disk failed


@dataclass(frozen=True)
class StopReason:
    kind: Stop
    message: str  # what summary.json and the user read: starts with what the kind is about

    def __str__(self) -> str:
        return self.message

    def then(self, what_followed: str) -> "StopReason":
        return StopReason(self.kind, f"{self.message}; {what_followed}")


def row_errors(reference: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """e(j) = r(j) - y(j + 1) over (x, y, z, yaw): the one definition of a flight's error.
    `positions` are the hover's end, then each row's end: x, y, z and, if measured, the flown yaw
    (rad). The yaw's error is the shorter turn, in (-pi, pi]; a yaw not measured (no fourth column,
    or NaN: a rows file of an earlier release) has error 0, so it is not learned."""
    reference, positions = np.asarray(reference, dtype=float), np.asarray(positions, dtype=float)
    yaw_error = np.zeros(len(reference))
    if positions.shape[1] > 3:
        yaw_error = np.nan_to_num(angle_difference(reference[:, 3], positions[1:, 3]), nan=0.0)
    return np.c_[reference[:, :3] - positions[1:, :3], yaw_error]


def mean_square_error(errors: np.ndarray) -> float:
    """The seed's MSE: the mean over rows and the three position axes of the squared row error."""
    return float(np.mean(np.asarray(errors, dtype=float)[:, :3] ** 2))


def mean_square_terms(errors: np.ndarray) -> np.ndarray:
    """The MSE's x, y and z terms: each axis's squared row error, meaned over the rows and divided
    by three, so that the three add up to `mean_square_error` (what the report draws per axis)."""
    return np.mean(np.asarray(errors, dtype=float)[:, :3] ** 2, axis=0) / 3.0


def yaw_rms(reference: np.ndarray, positions: np.ndarray) -> float | None:
    """rad: the root mean square over the rows of the heading's error, or None if not measured."""
    positions = np.asarray(positions, dtype=float)
    if positions.shape[1] < 4 or not np.all(np.isfinite(positions[1:, 3])):
        return None
    return float(np.sqrt(np.mean(row_errors(reference, positions)[:, 3] ** 2)))


@dataclass
class FlownTable:
    """What a plant returns for one table: the positions sampled (mission frame) at the end of the
    hover and of each row's hold, and what it measured on the way."""

    positions: np.ndarray  # (N + 1, 3)
    # rad, mission frame: the flown heading at the same instants as `positions`; None: not measured
    yaw: np.ndarray | None = None
    t0: float = 0.0  # plant time the first timed row became active
    rms_continuous: float | None = None  # m to the reference at the same instant, over every report of the stream
    max_error: float | None = None  # m: the largest of those distances
    lag: float | None = None  # s the flown path ran behind the reference (trajectory.Tracking)
    skipped_rows: list = field(default_factory=list)  # rows never sent: the companion woke too late
    hover_noise: float | None = None  # m^2: the hover's spread, a lower bound of the noise floor

    @property
    def samples(self) -> np.ndarray:
        """(N + 1, 4): the positions and the flown yaw (NaN where not measured)."""
        yaw = np.full(len(self.positions), np.nan) if self.yaw is None else self.yaw
        return np.c_[np.asarray(self.positions, dtype=float)[:, :3], yaw]


@dataclass
class LearningLoop:
    """Flights so far (mission frame) and what the mission's learning section says to do next."""

    mission: Mission
    iteration_limit: int  # learning iterations after the baseline flight
    tables: list[np.ndarray] = field(default_factory=list)  # every table flown, its start first
    positions: list[np.ndarray] = field(default_factory=list)  # (N + 1, 4) each: x, y, z, yaw (NaN: not measured)
    errors: list[np.ndarray] = field(default_factory=list)  # (N, 4) each
    mse: list[float] = field(default_factory=list)
    hover_noise: list[float | None] = field(default_factory=list)
    criterion_met_at: int | None = None
    model: dict = field(default_factory=dict)  # what the law identified (norm-optimal's Markov parameters)
    clips: list[dict] = field(default_factory=list)  # every row a guard clipped (on_violation: clip)

    @property
    def law(self) -> laws.Law:
        return laws.create(self.mission.learning.law, self.mission.learning.options)

    @property
    def reference(self) -> np.ndarray:
        return self.mission.rows

    @property
    def flights(self) -> int:
        return len(self.tables)

    def first_table(self) -> np.ndarray:
        """u_0: the reference itself, its start at the first row."""
        return laws.initial_table(self.reference)

    def add_flight(self, table: np.ndarray, positions: np.ndarray, hover_noise: float | None = None) -> float:
        """Keep one flight (also one read back from a run directory); its MSE. `positions` are
        (N + 1, 3), or (N + 1, 4) with the flown yaw."""
        error = row_errors(self.reference, positions)
        self.tables.append(np.asarray(table, dtype=float))
        self.positions.append(self._with_yaw_near_reference(positions))
        self.errors.append(error)
        self.mse.append(mean_square_error(error))
        self.hover_noise.append(hover_noise)
        return self.mse[-1]

    def _with_yaw_near_reference(self, positions: np.ndarray) -> np.ndarray:
        """The flown yaw unwrapped to within half a turn of the reference, so the laws see
        y = r - e on yaw too, and two flights' yaws differ by what they flew differently."""
        positions = np.asarray(positions, dtype=float)
        flown = np.c_[positions[:, :3], positions[:, 3] if positions.shape[1] > 3 else np.full(len(positions), np.nan)]
        reference_yaw = self.first_table()[:, 3]
        flown[:, 3] = reference_yaw - angle_difference(reference_yaw, flown[:, 3])
        return flown

    def stop_after_flight(self) -> StopReason | None:
        """The stop rules, after the latest flight: the criterion, divergence, the iteration limit."""
        learning, k, mse = self.mission.learning, self.flights - 1, self.mse
        at_full_speed = self.speed(k) == 1.0  # a slower stage's MSE says nothing of the path's
        mse = mse[self.stage_start(k):]  # a faster stage's first flight is no divergence
        if at_full_speed and mse[-1] <= learning.stop_mse and self.criterion_met_at is None:
            self.criterion_met_at = k
            if learning.stop_on_criterion:
                return StopReason(Stop.CRITERION, f"criterion: MSE {format_mse(mse[-1])} m^2 <= stop_mse "
                                                  f"{learning.stop_mse} at iteration {k}")
        # With Γ = 0 on x, y and z the MSE's spread is only noise (a yaw gain does not move it).
        learning_something = any(g > 0 for g in learning.gain[:3])
        # A rise counts when it is more than one flight's noise could make it: at the noise floor
        # the MSE of 43 rows wanders by about 10 % from flight to flight, and on a noisy vehicle
        # one flight's MSE moves by about its noise floor.
        floor = (self.noise_floor or {}).get("flights") or 0.0
        rose = [later - earlier > max((DIVERGENCE_RISE - 1) * earlier, floor)
                for earlier, later in zip(mse[-3:-1], mse[-2:])]
        if learning_something and len(mse) >= 3 and all(rose):
            return StopReason(Stop.DIVERGING, f"diverging: MSE rose two iterations in a row ({mse[-3]:.2e} -> "
                                              f"{mse[-2]:.2e} -> {mse[-1]:.2e} m^2); best table is iteration "
                                              f"{self.best_iteration}")
        if k >= self.iteration_limit:
            met = "" if self.criterion_met_at is None else (
                f"; criterion {learning.stop_mse} met since iteration {self.criterion_met_at}")
            return StopReason(Stop.ITERATION_LIMIT,
                              f"iteration limit: {self.iteration_limit} learning iterations flown{met}")
        return None

    def next_table(self) -> np.ndarray | StopReason:
        """u_{k+1} from every flight so far, through the guards (clipped if the mission says so), or
        the reason it cannot fly."""
        mission, k = self.mission, self.flights
        # A law learns from the flights at the latest one's speed: a slower stage's vehicle answered
        # another path. Its last table carries the correction on to the next speed.
        stage = self.stage_start(k - 1)
        u, self.model = self.law.next_table(self.tables[stage:], self.positions[stage:], self.errors[stage:],
                                            mission.learning.gain, self.reference)
        broken = self.violations(u)
        if broken and mission.safety.on_violation == "clip":
            try:
                u, clipped = guards.clip(u, self.first_table(), mission.safety, mission.timing.waypoint_rate,
                                         mission.timing.interpolation)
                self.clips += [{"table": f"u_{k:03d}", **v.as_dict()} for v in clipped]
                broken = self.violations(u)  # what clipping cannot mend (the lead's first jump) still refuses
            except ValueError:
                pass
        if broken:
            first = broken[0]
            return StopReason(Stop.TABLE_REFUSED, f"{first.limit}: table u_{k:03d} refused, {first.describe()}; "
                                                  f"best table is iteration {self.best_iteration}")
        return u

    def violations(self, table: np.ndarray) -> list:
        """What in `table` breaks the mission's guards (the start's own reference is the first row)."""
        timing = self.mission.timing
        found = guards.violations(table, self.first_table(), self.mission.safety, timing.waypoint_rate,
                                  timing.interpolation)
        if not found:  # a table inside every other limit (finite among them) can be flown as a path
            found += filter(None, [guards.lead_violation(table, self.mission.safety, timing.waypoint_rate,
                                                         timing.interpolation, timing.lead)])
        return found

    def speed(self, k: int) -> float:
        return self.mission.learning.speed_of_flight(k)

    def stage_start(self, k: int) -> int:
        """The first flight at flight k's speed."""
        start = k
        while start > 0 and self.speed(start - 1) == self.speed(k):
            start -= 1
        return start

    @property
    def full_speed_flights(self) -> list[int]:
        return [k for k in range(self.flights) if self.speed(k) == 1.0]

    @property
    def best_iteration(self) -> int | None:
        """The flight with the least MSE at full speed (at any speed while none has flown at it)."""
        candidates = self.full_speed_flights or list(range(self.flights))
        return min(candidates, key=lambda k: self.mse[k]) if candidates else None

    @property
    def noise_floor(self) -> dict | None:
        """The MSE no table can remove on this vehicle, bracketed: from below by the hover before
        each flight (a hover is calmer than a flight), from above by the two most alike
        consecutive flights (laws.noise_floor_from_flights)."""
        hover = [h for h in self.hover_noise if h]
        stage = self.stage_start(self.flights - 1) if self.flights else 0  # the same path: the same speed
        flights = laws.noise_floor_from_flights(self.tables[stage:], self.positions[stage:])
        if not hover and flights is None:
            return None
        return {"hover": float(np.mean(hover)) if hover else None, "flights": flights}
