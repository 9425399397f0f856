"""What the learning session flies its tables on: a plant. Three exist:

- `Flight` (ilc_companion/flight.py): a vehicle over MAVLink, the bundled SITL's process or a real
  PX4/ArduPilot, through a link;
- the bundled SITL stepped in this process (sitl/plant.py, `fly --plant in-process`): no MAVLink, no
  clock to wait on, a session in seconds, for tuning a law;
- `LinearPlant` below: y = a u + offset, for tests of everything above the plant.

A plant flies whole tables in the mission frame and returns what it sampled (learning.FlownTable).
Between the tables it hovers at the last one's start; `finish` lands it. When a session stops early
the session calls exactly one of `abort`, `hand_over` or `interrupted`, and then reads `left_vehicle`.
"""

from __future__ import annotations

import contextlib
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import CompanionError
from .frames import wrap_angle
from .learning import FlownTable


class FlightError(CompanionError):
    """A repetition could not be flown or was aborted; the message says why and what to do."""


class FlightAborted(FlightError):
    """A safety limit stopped the repetition in flight (fence left, tracking error over the limit)."""


class ControlTaken(FlightError):
    """The vehicle left the companion's mode: the pilot or a failsafe flies it now."""


class VehicleDisarmed(ControlTaken):
    """The vehicle disarmed while the companion flew it (a kill switch, a ground station, a failsafe):
    nothing it is sent can help now."""


@dataclass(frozen=True)
class FlightFiles:
    """Where a plant may record one flight (the run directory names them)."""

    recording: Path  # MCAP, Foxglove-readable
    link_log: Path  # the flight's MAVLink traffic (tlog); plants without a link write none
    # What the recording's Metadata says of the flight (mission, law, gain, iteration, origin, vehicle)
    about: dict = field(default_factory=dict)


class Plant(ABC):
    left_vehicle: str = ""  # what the plant saw of the vehicle when the session stopped early

    @abstractmethod
    def prepare(self, origin: np.ndarray | None) -> np.ndarray | None:
        """Get the vehicle hovering, ready for the first table. `origin` is the mission frame's
        origin a resumed run recorded (in the plant's own frame), for a vehicle still flying; the
        origin in use comes back (None for plants that have no frame of their own)."""

    @abstractmethod
    def fly(self, index: int, table: np.ndarray, files: FlightFiles | None, speed: float = 1.0) -> FlownTable:
        """Fly one table (mission frame, its start first) and come back to hover at its start; at
        `speed` (a factor of the path's: its rows at speed x the waypoint rate)."""

    @abstractmethod
    def finish(self) -> None:
        """Land and wait for it."""

    @abstractmethod
    def abort(self, action: str) -> None:
        """A safety limit stopped a flight: hold, then the mission's on_abort action (return, land, hold)."""

    @abstractmethod
    def hand_over(self) -> None:
        """Someone else took the vehicle (a pilot, a failsafe): stop commanding it, command nothing."""

    @abstractmethod
    def interrupted(self, land: bool) -> None:
        """The user stopped the session (or it failed): hold, and land without waiting if `land`."""

    def session_log(self, path: Path):
        """A context in which everything the plant exchanges is logged to `path` (a link's tlog)."""
        return contextlib.nullcontext()


@dataclass
class LinearPlant(Plant):
    """y = reference + a (u - reference) + offset (per flight: offset (1 + drift k)), the height
    flown as commanded, and the yaw too with `yaw_offset` (rad): a plant whose every answer is known,
    for tests and for trying a law."""

    reference: np.ndarray  # (N, 4) mission frame
    gain: float = 0.8
    offset: tuple = (0.1, -0.08, 0.0)
    drift: float = 0.0
    yaw_offset: float = 0.0

    def __post_init__(self):
        self.flown: list[np.ndarray] = []
        self.calls: list[str] = []

    def prepare(self, origin):
        self.calls.append("prepare")
        return None if origin is None else np.asarray(origin, dtype=float)

    def fly(self, index, table, files, speed=1.0):
        reference = np.asarray(self.reference, dtype=float)
        offset = np.asarray(self.offset, dtype=float) * (1 + self.drift * len(self.flown))
        table = np.asarray(table, dtype=float)
        flown = np.r_[reference[:1], reference]
        positions = flown[:, :3] + self.gain * (table[:, :3] - flown[:, :3]) + offset
        positions[:, 2] = table[:, 2]
        yaw = flown[:, 3] + self.gain * (table[:, 3] - flown[:, 3]) + self.yaw_offset
        self.flown.append(table.copy())
        return FlownTable(positions, yaw=wrap_angle(yaw), t0=10.0, rms_continuous=float(np.sqrt(np.mean(np.sum(
            (reference[:, :3] - positions[1:]) ** 2, axis=1)))))

    def finish(self):
        self.calls.append("finish")

    def abort(self, action):
        self.calls.append(f"abort {action}")

    def hand_over(self):
        self.calls.append("hand over")

    def interrupted(self, land):
        self.calls.append("interrupted, land" if land else "interrupted")
