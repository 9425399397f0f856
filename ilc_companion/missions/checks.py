"""A mission's own checks, once its keys have loaded: what it asks of a flight (its duration, the
law's cost), where its path is (above the ground, inside the fence) and how it moves, judged by the
same guards as every learned table (ilc_companion/guards.py)."""

from __future__ import annotations

import math

import numpy as np

from .. import guards, laws
from .document import Document
from .records import Mission, other_laws
from .schema import MAX_DURATION


def _rounded_up(value: float) -> float:
    """`value` to 3 significant digits, never below it."""
    scale = 10.0 ** (math.floor(math.log10(value)) - 2)
    return math.ceil(value / scale * (1 - 1e-12)) * scale


def check_mission(doc: Document, m: Mission) -> None:
    if m.duration > MAX_DURATION * (1 + 1e-12):
        rate = _rounded_up(len(m.rows) / MAX_DURATION)
        raise doc.error(("timing", "waypoint_rate"), f"{len(m.rows)} rows at {m.timing.waypoint_rate:g} rows/s "
                                                     f"stream for {m.duration:.4g} s, over the {MAX_DURATION:g} s "
                                                     f"one flight may: write a waypoint_rate of at least {rate:g}, or "
                                                     f"fewer rows")
    slowest = min(m.learning.speeds)
    if m.duration / slowest > MAX_DURATION * (1 + 1e-12):
        raise doc.error(("learning", "speeds"), f"at {slowest:g} of its speed the path streams for "
                                                f"{m.duration / slowest:.4g} s, over the {MAX_DURATION:g} s one flight "
                                                f"may: start the schedule at "
                                                f"{_rounded_up(m.duration / MAX_DURATION):g} or faster")
    too_large = laws.create(m.learning.law, m.learning.options).cost_problem(len(m.rows))
    if too_large:
        raise doc.error(("learning", "law"), f"{too_large}{other_laws(len(m.rows))}")
    lo, hi = np.array(m.safety.fence_min), np.array(m.safety.fence_max)
    # The ground is z = 0 (the take-off point, or the local origin): up is +z in ENU, -z in NED.
    up = 1.0 if m.frame == "enu" else -1.0
    floor = lo[2] if m.frame == "enu" else -hi[2]
    if floor < 0:
        key = "min" if m.frame == "enu" else "max"
        axis, fix = ("up is +z", "0 or above") if up > 0 else ("NED: down is +z", "0 or below")
        raise doc.error(("safety", "fence", key), f"the fence's floor is {-floor:g} m below the ground (z = 0 is the "
                                                   f"ground; {axis}): put fence.{key} z at {fix}")
    height = up * m.rows[:, 2]
    below = np.flatnonzero(height <= 0)
    if below.size:
        j = int(below[0])
        where = "on" if height[j] == 0 else "below"
        axis = "up is +z" if up > 0 else "NED: down is +z, so heights are negative"
        raise doc.error(("reference",), f"reference row {j} is at z = {m.rows[j, 2]:g}, {where} the ground "
                                        f"(z = 0; {axis}): move the path above it")
    reference = np.vstack([m.rows[:1], m.rows])  # the first table: the start at the first row
    broken = guards.violations(reference, reference, m.safety, m.timing.waypoint_rate, m.timing.interpolation)
    for limit in ("fence", "max_speed", "max_step", "max_acceleration"):  # the most basic first
        first = next((v for v in broken if v.limit == limit), None)
        if first is not None:
            raise doc.error(*_path_problem(first, m))
    jump = guards.lead_violation(reference, m.safety, m.timing.waypoint_rate, m.timing.interpolation, m.timing.lead)
    if jump:
        raise doc.error(("timing", "lead"), f"{m.timing.lead} s: the first setpoint would be {jump.value:.3f} m ahead "
                                            f"of the start, over max_step {m.safety.max_step}: start the path at rest "
                                            f"(reference.samples.ramp) or shorten the lead")


def _path_problem(violation: guards.Violation, m: Mission) -> tuple[tuple, str]:
    """The key and the message of a limit the reference itself breaks (a guard's finding)."""
    j = 0 if violation.row == "start" else violation.row
    if violation.limit == "fence":
        where = [round(float(v), 3) for v in m.rows[j, :3]]
        return ("safety", "fence"), (f"reference row {j} at {where} is outside the fence; widen the fence or move "
                                     f"the path")
    if violation.limit == "max_speed":
        return ("safety", "max_speed"), (f"rows {j - 1}->{j} need {violation.value:.2f} m/s at "
                                         f"{m.timing.waypoint_rate} waypoints/s, over max_speed {m.safety.max_speed}")
    if violation.limit == "max_step":
        return ("safety", "max_step"), (f"rows {j - 1}->{j} are {violation.value:.3f} m apart, over max_step "
                                        f"{m.safety.max_step}")
    return ("safety", "max_acceleration"), (
        f"the reference flown as a {m.timing.interpolation} path asks {violation.value:.2f} m/s^2 at "
        f"{violation.where}, over max_acceleration {m.safety.max_acceleration:g}: slow the path or raise the limit "
        f"if the vehicle can")
