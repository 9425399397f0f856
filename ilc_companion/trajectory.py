"""The path a table makes in time: what each streamed setpoint is, and what the vehicle is judged
against at every instant. Pure numpy.

A table's knots are its start at t0 and its row j at t0 + (j + 1) / waypoint_rate: the instant
the flown position is sampled for row j (flight.py), so a row's sample meets the setpoint that
asked for it. Between knots the table is interpolated (`timing.interpolation`):

- hold: the staircase. Row j is held from t0 + j / rate until the next one comes; no motion is
  sent with it. How the seed paper flies, and the default.
- linear: straight from knot to knot at constant speed; the velocity jumps at each knot.
- spline: a cubic spline through every knot, continuous in velocity and acceleration, with no
  curvature at its first and last knot (a natural spline): a table that starts and ends at rest
  (a reference whose clock is ramped, missions/loading.py) starts and ends the path at rest, and a learned
  row near an end asks no jolt of the vehicle to stop there.

Yaw is interpolated the same way after unwrapping, so a path that turns through ±180° turns the
short way at each step. Velocity, acceleration and yaw rate are the path's own derivatives:
whatever a table's rows are (the reference, a learned table), what it streams is kinematically
consistent, as PX4 asks of a trajectory setpoint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

INTERPOLATIONS = ("hold", "linear", "spline")
FEED_FORWARDS = ("none", "velocity", "velocity+acceleration")


@dataclass(frozen=True)
class PathPoint:
    position: np.ndarray  # (3,), the table's frame, m
    yaw: float  # rad, in (-pi, pi]
    velocity: np.ndarray  # (3,) m/s
    acceleration: np.ndarray  # (3,) m/s^2
    yaw_rate: float  # rad/s

    def motion(self, feed_forward: str) -> tuple:
        """(velocity, acceleration, yaw rate) as much of them as `feed_forward` sends; None: not sent."""
        moving, accelerating = feed_forward != "none", feed_forward == "velocity+acceleration"
        return (self.velocity if moving else None, self.acceleration if accelerating else None,
                self.yaw_rate if moving else None)


def wrap_angle(angle):
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


class TablePath:
    """A table (start, then N rows; x, y, z, yaw) as a function of time."""

    def __init__(self, table: np.ndarray, t0: float, period: float, interpolation: str):
        if interpolation not in INTERPOLATIONS:
            raise ValueError(f"unknown interpolation {interpolation!r}; choose one of {', '.join(INTERPOLATIONS)}")
        knots = np.array(table, dtype=float)
        if knots.ndim != 2 or knots.shape[1] != 4 or len(knots) < 2:
            raise ValueError("a table path needs a start and at least one row of x, y, z, yaw")
        knots[:, 3] = np.unwrap(knots[:, 3])
        self.knots = knots
        self.t0, self.period, self.interpolation = float(t0), float(period), interpolation
        self.end = self.t0 + (len(knots) - 1) * self.period
        if interpolation == "spline":
            self._curvature = _natural_spline_curvature(knots, self.period)

    def evaluate(self, times) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(values, velocities, accelerations) at `times`, each (len(times), 4): x, y, z, yaw (yaw
        unwrapped; `at` wraps it). Before t0 and after the last knot the path rests at its ends."""
        times = np.atleast_1d(np.asarray(times, dtype=float))
        knots, h = self.knots, self.period
        n = len(knots) - 1
        if self.interpolation == "hold":
            row = np.clip(np.floor((times - self.t0) / h).astype(int), 0, n - 1) + 1
            zeros = np.zeros((len(times), 4))
            return knots[row], zeros, zeros.copy()
        s = np.clip(times - self.t0, 0.0, n * h)
        k = np.clip(np.floor(s / h).astype(int), 0, n - 1)
        u = (s - k * h)[:, None]
        resting = ((times < self.t0) | (times > self.end))[:, None]
        y0, y1 = knots[k], knots[k + 1]
        if self.interpolation == "linear":
            slope = (y1 - y0) / h
            return y0 + slope * u, np.where(resting, 0.0, slope), np.zeros((len(times), 4))
        m0, m1 = self._curvature[k], self._curvature[k + 1]
        b = (y1 - y0) / h - h * (2.0 * m0 + m1) / 6.0
        jerk = (m1 - m0) / h
        values = y0 + u * (b + u * (m0 / 2.0 + u * jerk / 6.0))
        velocities = b + u * (m0 + u * jerk / 2.0)
        accelerations = m0 + u * jerk
        return values, np.where(resting, 0.0, velocities), np.where(resting, 0.0, accelerations)

    def at(self, t: float) -> PathPoint:
        values, velocities, accelerations = (a[0] for a in self.evaluate([t]))
        return PathPoint(values[:3], float(wrap_angle(values[3])), velocities[:3], accelerations[:3],
                         float(velocities[3]))

    def positions(self, times) -> np.ndarray:
        """(len(times), 3) positions."""
        return self.evaluate(times)[0][:, :3]

    def peak_acceleration(self) -> tuple[float, int]:
        """The largest acceleration (m/s^2) the path asks for, and the knot where it is: a spline's is
        linear between knots, so its largest is at one; a linear path's velocity jumps at each
        knot, by (change of velocity) / period over one row; a staircase asks nothing itself."""
        if self.interpolation == "hold":
            return 0.0, 0
        if self.interpolation == "spline":
            norms = np.linalg.norm(self._curvature[:, :3], axis=1)
        else:
            velocity = np.diff(self.knots[:, :3], axis=0) / self.period
            jumps = np.diff(np.vstack([np.zeros(3), velocity, np.zeros(3)]), axis=0)
            norms = np.linalg.norm(jumps, axis=1) / self.period
        k = int(np.argmax(norms))
        return float(norms[k]), k


def reference_path(rows: np.ndarray, t0: float, period: float) -> TablePath:
    """What a flight is judged against at each instant: the smooth path the reference `rows` (no
    start row) sample, starting from the first of them at t0, as their first table does."""
    rows = np.asarray(rows, dtype=float)
    return TablePath(np.vstack([rows[:1], rows]), t0, period, "spline")


def _natural_spline_curvature(knots: np.ndarray, h: float) -> np.ndarray:
    """Second derivatives at the knots of the natural cubic spline through `knots` (uniform spacing
    h): zero at both ends, M[k-1] + 4 M[k] + M[k+1] = 6 / h^2 (y[k-1] - 2 y[k] + y[k+1]) between,
    solved by the Thomas algorithm, O(N)."""
    y = knots
    n = len(y) - 1
    curvature = np.zeros_like(y)
    if n < 2:
        return curvature  # two knots: a straight line
    rhs = 6.0 / h ** 2 * (y[:-2] - 2.0 * y[1:-1] + y[2:])  # the n - 1 interior knots
    c = np.empty(n - 1)
    d = np.empty_like(rhs)
    c[0], d[0] = 0.25, rhs[0] / 4.0
    for i in range(1, n - 1):  # forward sweep: sub- and super-diagonals are 1, the diagonal 4
        pivot = 4.0 - c[i - 1]
        c[i] = 1.0 / pivot
        d[i] = (rhs[i] - d[i - 1]) / pivot
    interior = np.empty_like(rhs)
    interior[-1] = d[-1]
    for i in range(n - 3, -1, -1):
        interior[i] = d[i] - c[i] * interior[i + 1]
    curvature[1:-1] = interior
    return curvature


# The flown path's lag is looked for within these (s); a lag at either end is not one found.
LAG_SEARCH = (-1.0, 2.0)
LAG_COARSE = 0.05  # s: first over the whole search with a few reports, ...
LAG_STEP = 0.01  # s: ... then finely around the best with more
LAG_SAMPLES = (400, 2000)  # reports at most in each
MOVING = 0.05  # m/s: a reference slower than this (RMS over the stream) shows no lag


@dataclass(frozen=True)
class Tracking:
    """How a flight followed its reference path, over every report of the stream."""

    rms: float  # m: distance to the reference at the same instant (NaN if no report)
    largest: float  # m
    # s: the time shift that brings the flown path nearest the reference (flown(t) against
    # reference(t - lag)): how far the vehicle's loops run behind a moving setpoint, what
    # `timing.lead` can give back on the next session. None: the reference does not move enough
    # to show one, or none was found within LAG_SEARCH.
    lag: float | None = None


def tracking_figures(reference_path: TablePath, times, positions) -> Tracking:
    """What a staircase's lag or a smooth path's tracking costs between the rows, not only at them."""
    times = np.asarray(times, dtype=float)
    positions = np.asarray(positions, dtype=float)
    if not len(times):
        return Tracking(float("nan"), float("nan"))
    distance = np.linalg.norm(reference_path.positions(times) - positions, axis=1)
    return Tracking(float(np.sqrt(np.mean(distance ** 2))), float(distance.max()),
                    _lag(reference_path, times, positions))


def _lag(reference_path: TablePath, times: np.ndarray, positions: np.ndarray) -> float | None:
    speeds = np.linalg.norm(reference_path.evaluate(times)[1][:, :3], axis=1)
    if len(times) < 3 or np.sqrt(np.mean(speeds ** 2)) < MOVING:
        return None
    coarse = np.arange(LAG_SEARCH[0], LAG_SEARCH[1] + LAG_COARSE / 2, LAG_COARSE)
    best = coarse[int(np.argmin(_shift_costs(reference_path, times, positions, coarse, LAG_SAMPLES[0])))]
    if best in (coarse[0], coarse[-1]):
        return None
    fine = best + LAG_STEP * np.arange(-2 * round(LAG_COARSE / LAG_STEP), 2 * round(LAG_COARSE / LAG_STEP) + 1)
    cost = _shift_costs(reference_path, times, positions, fine, LAG_SAMPLES[1])
    k = int(np.argmin(cost))
    if k in (0, len(fine) - 1):
        return None
    # The parabola through the least cost and its neighbours puts the lag between grid points.
    below, at, above = cost[k - 1], cost[k], cost[k + 1]
    curvature = below - 2.0 * at + above
    offset = 0.5 * (below - above) / curvature if curvature > 0 else 0.0
    return float(fine[k] + offset * LAG_STEP)


def _shift_costs(reference_path: TablePath, times: np.ndarray, positions: np.ndarray, shifts: np.ndarray,
                 most: int) -> np.ndarray:
    """Mean square distance of the flown positions to the reference shifted by each of `shifts`,
    over at most `most` reports spread over the flight: a lag shows as well in fewer, in a few MB."""
    if len(times) > most:
        every = np.linspace(0, len(times) - 1, most).astype(int)
        times, positions = times[every], positions[every]
    shifted = reference_path.positions((times[None, :] - shifts[:, None]).ravel()).reshape(len(shifts), -1, 3)
    return np.mean(np.sum((shifted - positions[None]) ** 2, axis=2), axis=1)
