"""Has the vehicle hovered still at the start? The check every plant runs before a table streams."""

from __future__ import annotations

import math
from collections import deque
from typing import Callable

import numpy as np

from .link.status import Sample
from .missions import Mission
from .plant import FlightAborted

MIN_START_TOLERANCE = 0.3  # m: the default distance from the start a settled hover may be


class SettleDetector:
    """True once the vehicle has hovered still at the start (within the mission's settle
    tolerances) for the hold time; measures how still it got, for the message when it never does.

    Still at the start, not on it: before learning, a steady disturbance holds the vehicle off the
    start by a few cm, and every repetition must still start from that same hover state; but a
    vehicle that is still far from it (a GPS-class estimate that wandered off) would begin the
    stream with its error. The drift test waits out the autopilot's slow integrators (the altitude
    one takes ~8 s after a take-off), which a spread test alone lets through."""

    def __init__(self, mission: Mission, target: np.ndarray, latest: Callable[[], Sample]):
        self.timing = timing = mission.timing
        # By default half the abort limit (the stream must not begin with most of it used up), and
        # never less than what a steady draught holds a hovering vehicle off by before learning.
        self.start_tolerance = timing.settle_start or max(MIN_START_TOLERANCE, 0.5 * mission.safety.max_tracking_error)
        self.target = np.asarray(target, dtype=float)
        self.latest = latest
        self.window: deque[Sample] = deque()
        self.best: dict | None = None  # the window nearest to passing, as measured
        self._best_ratio = math.inf
        self.hover_noise: float | None = None  # of the window that passed

    def limits(self) -> dict:
        t = self.timing
        return {"spread": t.settle_position, "speed": t.settle_speed, "drift": t.settle_drift,
                "distance": self.start_tolerance}

    def __call__(self) -> bool:
        s = self.latest()
        window, hold = self.window, self.timing.settle_hold
        if window and s.time <= window[-1].time:
            return False
        window.append(s)
        while s.time - window[0].time > hold:
            window.popleft()
        span = s.time - window[0].time
        if span < 0.95 * hold:
            return False
        positions = np.array([w.position for w in window])
        mean = positions.mean(axis=0)
        # Mean of the first and of the last quarter of the window: the estimator's noise averages out.
        quarter = max(1, len(positions) // 4)
        measured = {
            "spread": float(np.linalg.norm(positions - mean, axis=1).max()),
            "speed": float(max(np.linalg.norm(w.velocity) for w in window)),
            "drift": float(np.linalg.norm(positions[-quarter:].mean(axis=0) - positions[:quarter].mean(axis=0))
                           / max(0.75 * span, 1e-9)),
            "distance": float(np.linalg.norm(mean - self.target)),
        }
        limits = self.limits()
        ratio = max(measured[k] / limits[k] for k in limits)
        if ratio < self._best_ratio:
            self._best_ratio, self.best = ratio, measured
        if ratio > 1.0:
            return False
        self.hover_noise = float(np.mean(positions.var(axis=0)))
        return True

    def timed_out(self) -> FlightAborted:
        """What ends a repetition that never settled: an abort, so the mission's on_abort brings the
        vehicle down (or back) rather than leaving it hovering for someone to land."""
        return FlightAborted(f"the vehicle did not hover still at the start within {self.timing.settle_timeout:.0f} s: "
                             f"{self.explain()}")

    def explain(self) -> str:
        limits = self.limits()
        asked = (f"asked for a spread within {limits['spread']:g} m, speed under {limits['speed']:g} m/s, drift under "
                 f"{limits['drift']:g} m/s and {limits['distance']:g} m of the start over "
                 f"{self.timing.settle_hold:g} s")
        if self.best is None:
            return f"{asked}; no {self.timing.settle_hold:g} s of position reports came to measure"
        b = self.best
        over = [k for k in limits if b[k] > limits[k]]
        return (f"{asked}; the stillest window measured spread {b['spread']:.3f} m, speed {b['speed']:.3f} m/s, "
                f"drift {b['drift']:.3f} m/s, {b['distance']:.2f} m from the start ({', '.join(over)} over the "
                f"limit): this vehicle's hover wanders more than the mission allows; fly a mission made for "
                f"GPS-class positioning (lemniscate-gps) or loosen timing.settle")
