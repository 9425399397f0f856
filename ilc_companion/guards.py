"""Guards on a waypoint table before it flies: pure numpy, no I/O.

A learned table u (its start, then the timed rows) must keep every row inside the fence, every row
within `max_correction` of its reference row (the start's is the first reference row), every
step between consecutive rows, the start to row 0 included, within `max_step` and within what
`max_speed` allows at the waypoint rate, and, flown as a moving path (linear, spline), ask no
more than `max_acceleration` of the vehicle. A table that breaks one is refused (the session stops and
names the row and the limit) or, if the mission says `on_violation: clip`, clipped back inside,
with every clip recorded.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .trajectory import TablePath


@dataclass(frozen=True)
class Violation:
    row: int | str  # the timed row, or "start"
    limit: str  # finite | fence | max_correction | max_step | max_speed | max_acceleration | lead
    value: float  # m: how far the row is out (fence), how long the correction/step is; m/s; m/s^2
    allowed: float  # in the value's unit

    def describe(self) -> str:
        if self.limit == "finite":
            return f"{self.where} is not a finite number"
        value = f"{self.value:.3f}" if self.value < 1e6 else f"{self.value:.3g}"  # not 150 digits of a 1e150
        if self.limit == "fence":
            return f"{self.where} is {value} m outside the fence"
        if self.limit == "lead":
            return (f"the first setpoint, timing.lead ahead, is {value} m from the start, over max_step "
                    f"{self.allowed:.3f} m")
        unit = {"max_acceleration": "m/s^2", "max_speed": "m/s"}.get(self.limit, "m")
        return (f"{self.where} has {self.limit.replace('max_', '')} {value} {unit} over {self.limit} "
                f"{self.allowed:.3f} {unit}")

    @property
    def where(self) -> str:
        return "the start" if self.row == "start" else f"row {self.row}"

    def as_dict(self) -> dict:
        return asdict(self)


def step_limit(safety, waypoint_rate: float) -> float:
    """The longest allowed step between rows: max_step, and max_speed over one row's hold."""
    return min(safety.max_step, safety.max_speed / waypoint_rate)


def _row(index: int) -> int | str:
    """A table index as the row it names: the start, or timed row index - 1."""
    return "start" if index == 0 else int(index) - 1


def acceleration_violation(table: np.ndarray, safety, waypoint_rate: float, interpolation: str) -> Violation | None:
    """The table flown as a path of `interpolation` asks more than max_acceleration (at its peak)."""
    if interpolation == "hold":
        return None  # a staircase asks nothing itself: the autopilot chooses how to get there
    peak, knot = TablePath(table, 0.0, 1.0 / waypoint_rate, interpolation).peak_acceleration()
    if peak > safety.max_acceleration + 1e-9:
        return Violation(_row(min(knot, len(table) - 1)), "max_acceleration", peak, safety.max_acceleration)
    return None


def lead_violation(table: np.ndarray, safety, waypoint_rate: float, interpolation: str,
                   lead: float) -> Violation | None:
    """With `timing.lead` the first setpoint is the path's point `lead` s on, not the start: that
    jump is a step like any other, within max_step."""
    if not lead or interpolation == "hold":
        return None
    path = TablePath(table, 0.0, 1.0 / waypoint_rate, interpolation)
    jump = float(np.linalg.norm(path.positions([lead])[0] - np.asarray(table, dtype=float)[0, :3]))
    return Violation("start", "lead", jump, safety.max_step) if jump > safety.max_step + 1e-9 else None


def violations(table: np.ndarray, reference: np.ndarray, safety, waypoint_rate: float,
               interpolation: str = "hold") -> list[Violation]:
    """Every broken limit, row by row, in row order (positions x, y, z; mission frame); `table` and
    `reference` both with their start row. A row that is not finite (NaN, inf, in any column, yaw
    too) breaks every comparison silently, so it is a violation of its own, and never clipped."""
    table = np.asarray(table, dtype=float)
    found = [Violation(_row(j), "finite", float("nan"), 0.0)
             for j in np.flatnonzero(~np.all(np.isfinite(table), axis=1))]
    if found:
        return found
    p = table[:, :3]
    r = np.asarray(reference, dtype=float)[:, :3]
    lo, hi = np.array(safety.fence_min), np.array(safety.fence_max)
    with np.errstate(over="ignore"):  # a row 1e308 out overflows to inf: still over every limit
        outside = np.linalg.norm(np.maximum(lo - p, 0) + np.maximum(p - hi, 0), axis=1)
        correction = np.linalg.norm(p - r, axis=1)
        steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    found += [Violation(_row(j), "fence", float(outside[j]), 0.0) for j in np.flatnonzero(outside > 1e-9)]
    found += [Violation(_row(j), "max_correction", float(correction[j]), safety.max_correction)
              for j in np.flatnonzero(correction > safety.max_correction + 1e-9)]
    limit = step_limit(safety, waypoint_rate)
    too_long = np.flatnonzero(steps > limit + 1e-9)
    if limit < safety.max_step:  # the speed limit binds: say so, in its unit
        found += [Violation(_row(j + 1), "max_speed", float(steps[j]) * waypoint_rate, safety.max_speed)
                  for j in too_long]
    else:
        found += [Violation(_row(j + 1), "max_step", float(steps[j]), limit) for j in too_long]
    if np.all(np.isfinite(p)):
        found += filter(None, [acceleration_violation(table, safety, waypoint_rate, interpolation)])
    return sorted(found, key=lambda v: (-1 if v.row == "start" else v.row, v.limit))


def clip(table: np.ndarray, reference: np.ndarray, safety, waypoint_rate: float,
         interpolation: str = "hold") -> tuple[np.ndarray, list[Violation]]:
    """The table brought back inside every limit, and what was clipped (the violations found first).

    Corrections are shortened to max_correction, rows pulled into the fence, and each step longer
    than the step limit shortened towards the previous row; shortening a step can lengthen that
    row's correction, so the passes repeat until nothing is out (the reference itself is inside
    every limit, so they converge). A path that still asks too much acceleration has its whole
    correction scaled down until it does not (the reference asks little enough: the mission check
    says so). If the passes do not converge within 20, or the table is not finite (there is
    nothing to clip a NaN towards), the clip fails: ValueError."""
    clipped = np.array(table, dtype=float)
    found = violations(clipped, reference, safety, waypoint_rate, interpolation)
    if any(v.limit == "finite" for v in found):
        raise ValueError(f"the table is not finite ({found[0].where})")
    r = np.asarray(reference, dtype=float)[:, :3]
    limit = step_limit(safety, waypoint_rate)
    for _ in range(20):
        correction = clipped[:, :3] - r
        length = np.linalg.norm(correction, axis=1)
        too_long = length > safety.max_correction
        clipped[too_long, :3] = r[too_long] + correction[too_long] * (safety.max_correction / length[too_long])[:, None]
        clipped[:, :3] = np.clip(clipped[:, :3], safety.fence_min, safety.fence_max)
        for j in range(1, len(clipped)):
            step = clipped[j, :3] - clipped[j - 1, :3]
            distance = float(np.linalg.norm(step))
            if distance > limit:
                clipped[j, :3] = clipped[j - 1, :3] + step * (limit / distance)
        if acceleration_violation(clipped, safety, waypoint_rate, interpolation):
            clipped[:, :3] = r + _within_acceleration(clipped[:, :3] - r, clipped, safety, waypoint_rate,
                                                      interpolation)
        if not violations(clipped, reference, safety, waypoint_rate, interpolation):
            return clipped, found
    raise ValueError("the table could not be clipped inside its limits")


def _within_acceleration(correction: np.ndarray, table: np.ndarray, safety, waypoint_rate: float,
                         interpolation: str) -> np.ndarray:
    """The largest share of `correction` (bisected to 1 part in 2^20) whose table is within
    max_acceleration."""
    reference = table[:, :3] - correction
    trial = np.array(table, dtype=float)
    low, high = 0.0, 1.0
    for _ in range(20):
        share = (low + high) / 2
        trial[:, :3] = reference + share * correction
        if acceleration_violation(trial, safety, waypoint_rate, interpolation):
            high = share
        else:
            low = share
    return low * correction
