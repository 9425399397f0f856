"""The one clock that steps the vehicle: simulated time, paced against the wall at a speed factor
(1 = real time) or not at all (`max`). MAVLink only ever sees simulated time."""

from __future__ import annotations

import select
import time


def parse_speed(text: str) -> float | None:
    """'max' -> None (unpaced); otherwise a positive factor."""
    if text.strip().lower() == "max":
        return None
    try:
        speed = float(text)
    except ValueError:
        raise ValueError(f"--speed must be a number or 'max', not {text!r}") from None
    if not 0.01 <= speed <= 10000:
        raise ValueError(f"--speed {speed} is outside 0.01..10000 (or use 'max')")
    return speed


class Pacer:
    """Holds simulated time back to `speed` times the wall clock, waking early for input."""

    def __init__(self, speed: float | None, max_lag: float = 0.5):
        self.speed = speed
        # Wall s behind schedule after which simulated time slips instead of sprinting to catch up
        # (a debugger, a suspended laptop; with --lockstep, any pause of the machine).
        self.max_lag = max_lag
        self._wall_start = time.monotonic()
        self._sim_start = 0.0

    def restart(self, sim_time: float) -> None:
        self._wall_start = time.monotonic()
        self._sim_start = sim_time

    def vehicle_time(self, sim_time: float, tick: float) -> float:
        """The vehicle's clock now, within the tick that ends at `sim_time` (simulated ahead of the
        wall, then waited for): what a real autopilot stamps an arriving message with."""
        if self.speed is None:
            return sim_time
        paced = self._sim_start + (time.monotonic() - self._wall_start) * self.speed
        return min(sim_time, max(sim_time - tick, paced))

    def wait(self, sim_time: float, sockets, on_input) -> None:
        """Return once the wall clock has caught up with sim_time; call on_input() when a socket is readable."""
        if self.speed is None:
            return
        deadline = self._wall_start + (sim_time - self._sim_start) / self.speed
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                if remaining < -self.max_lag:
                    self.restart(sim_time)
                return
            readable, _, _ = select.select(sockets, [], [], remaining)
            if readable:
                on_input()
