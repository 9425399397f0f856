"""A loaded mission: its reference rows, timing, learning and safety settings, as frozen records."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .. import laws
from ..frames import to_ned


@dataclass(frozen=True)
class Timing:
    waypoint_rate: float  # rows per second: each row is held 1/waypoint_rate s
    setpoint_rate: float  # Hz at which the active row is re-sent
    settle_position: float  # m: a repetition starts once the hover stays within this spread ...
    settle_speed: float  # m/s: ... every report slower than this ...
    settle_drift: float  # m/s: ... its mean drift (first to last report of the window) under this ...
    settle_hold: float  # s: ... over a window this long ...
    settle_start: float  # m: ... with its mean this close to the start (0: half max_tracking_error, at least 0.3 m)
    settle_timeout: float  # s: give up settling after this long
    hover_after: float  # s hovering at the first row after the table ends
    interpolation: str = "hold"  # hold | linear | spline: the path between rows (trajectory.py)
    feed_forward: str = "none"  # none | velocity | velocity+acceleration: the path's motion, sent with it
    lead: float = 0.0  # s: each setpoint is the path's point this long ahead of the instant it is sent


@dataclass(frozen=True)
class Learning:
    law: str
    gain: tuple[float, float, float, float]  # Γ over (x, y, z, yaw)
    stop_mse: float  # m^2
    iterations: int  # learning iterations after the baseline flight
    options: dict[str, Any] = field(default_factory=dict)  # as written: the law's defaults fill in the rest
    stop_on_criterion: bool = True  # stop once the MSE is under stop_mse (false: fly all iterations)
    # The speed schedule: factors of the path's speed, slowest first, the last 1.0; each but the
    # last is flown `flights_per_speed` times, learning, before the next takes the correction on.
    speeds: tuple[float, ...] = (1.0,)
    flights_per_speed: int = 2

    def speed_of_flight(self, k: int) -> float:
        """The speed factor flight k (0 the reference) flies at."""
        return self.speeds[min(k // self.flights_per_speed, len(self.speeds) - 1)]


@dataclass(frozen=True)
class Safety:
    fence_min: tuple[float, float, float]  # mission frame, m
    fence_max: tuple[float, float, float]
    max_correction: float  # m, |u_k - reference| per row
    max_step: float  # m between consecutive rows
    max_speed: float  # m/s: row step times waypoint rate
    max_tracking_error: float  # m: abort the repetition beyond this
    on_violation: str  # refuse | clip
    on_abort: str  # return | land: after an aborted repetition (fence left, error over the limit)
    on_interrupt: str  # land | hold: after Ctrl-C or SIGTERM
    max_acceleration: float = 5.0  # m/s^2 a moving path (linear, spline) may ask of the vehicle


@dataclass(frozen=True)
class Mission:
    name: str
    description: str
    source: Path
    frame: str  # enu | ned
    generator: str
    times: np.ndarray  # sample times t_sigma of the rows
    rows: np.ndarray  # (N, 4): x, y, z, yaw (rad) in the mission frame
    timing: Timing
    learning: Learning
    safety: Safety
    # takeoff: positions are relative to where the vehicle stood when it armed (heights above that
    # ground); local: the autopilot's local frame as it is (a motion-capture room whose origin is
    # surveyed).
    origin: str = "takeoff"
    # Keys set from outside the file (--set, --gain, a sweep's axis) as KEY.PATH=VALUE; `text` is then
    # the mission as flown, the file with them applied, which the run directory keeps as mission.yaml
    # (for a CSV path given as the mission, always: the mission YAML written from it).
    overrides: tuple[str, ...] = ()
    text: str = ""

    @property
    def duration(self) -> float:
        """Seconds of streaming the table: every row held 1/waypoint_rate."""
        return len(self.rows) / self.timing.waypoint_rate

    def rows_ned(self) -> np.ndarray:
        """The reference as (N, 4) NED rows (x north, y east, z down, yaw from north clockwise)."""
        return to_ned(self.rows, self.frame)

    def with_law(self, name: str) -> "Mission":
        """The mission flown by the law `name` (fly --law): its options kept if they fit that law,
        else the law's tuned defaults; and the law's default gain, since the mission's Γ was chosen
        for its own law (the mission's, if the law has none). LawError for a law there is not."""
        if name == self.learning.law:
            return self
        law_class = type(laws.create(name))  # LawError names the laws there are
        try:
            law_class.from_options(self.learning.options)
            options = dict(self.learning.options)
        except laws.LawError:
            options = {}
        too_large = law_class.from_options(options).cost_problem(len(self.rows))
        if too_large:
            raise laws.LawError(f"{too_large}{other_laws(len(self.rows))}")
        gain = law_class.default_gain or self.learning.gain
        return replace(self, learning=replace(self.learning, law=name, gain=gain, options=options))

    def summary(self) -> dict[str, Any]:
        lo, hi = self.rows[:, :3].min(axis=0), self.rows[:, :3].max(axis=0)
        return {
            "name": self.name,
            "file": str(self.source),
            "frame": self.frame,
            "origin": self.origin,
            "reference": self.generator,
            "rows": len(self.rows),
            "waypoint_rate": self.timing.waypoint_rate,
            "setpoint_rate": self.timing.setpoint_rate,
            "duration_s": self.duration,
            "slowest_flight_s": self.duration / min(self.learning.speeds),  # the speed schedule's first stage
            "extent_min": [round(float(v), 4) for v in lo],
            "extent_max": [round(float(v), 4) for v in hi],
            "law": self.learning.law,
            "gain": list(self.learning.gain),
            "stop_mse": self.learning.stop_mse,
            "iterations": self.learning.iterations,
            "stop_on_criterion": self.learning.stop_on_criterion,
            "options": laws.create(self.learning.law, self.learning.options).as_options(),  # what flies
        }


def other_laws(rows: int) -> str:
    """' (fly fewer rows, or the law X or Y)': what learns a table of `rows` rows, for a message
    refusing one; ' (fly fewer rows)' when no law does."""
    fits = [name for name in laws.LAWS if laws.create(name).cost_problem(rows) is None]
    return f" (fly fewer rows, or the law {' or '.join(fits)})" if fits else " (fly fewer rows)"
