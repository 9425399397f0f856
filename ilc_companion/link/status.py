"""What the link knows of the vehicle: its position reports (Sample), and its state as it last
said it (VehicleStatus: mode, armed, landed, attitude, pre-arm verdict, rangefinder, texts). Every
stamp is on the link's clock (`VehicleStatus.now`) unless it says the vehicle's."""

from __future__ import annotations

import re
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class Sample:
    """One position report of the vehicle's estimator."""

    time: float  # vehicle clock, s
    position: np.ndarray  # NED, m
    velocity: np.ndarray  # NED, m/s


# What autopilots say when they arm or disarm (PX4 "Armed by external command", "[cmd] Disarmed by
# RC"; ArduCopter "Arming motors", "Disarming motors"; the bundled SITL "Armed", "Disarmed: why").
# "Arming denied", "PreArm: ..." and "Disarming denied" say nothing changed.
ARMING_TEXT = re.compile(r"^(?:\[\w+\]\s*)?"
                         r"(?:(?P<armed>armed\b|arming motors\b)|(?P<disarmed>disarmed\b|disarming motors\b))",
                         re.IGNORECASE)


@dataclass(frozen=True)
class SetpointEcho:
    time: float  # vehicle clock, s
    uses_velocity: bool
    uses_acceleration: bool


@dataclass
class VehicleStatus:
    # The link's clock for every stamp below: the wall's, or the vehicle's under exact lockstep.
    now: Callable[[], float] = time.monotonic
    autopilot: str = "unknown"  # the name of the link's autopilot profile: px4 | ardupilot | unknown
    mode: str = "unknown"  # offboard, guided, hold, position, takeoff, land, rtl, manual, other names
    # Whether it is armed, by the newest word of it from any source (heard_armed); `armed_by` says
    # which. The heartbeat alone is a second late: a vehicle that accepted ARM is armed now.
    armed: bool = False
    armed_by: str = "heartbeat"
    landed: str = "unknown"  # on_ground | in_air | takeoff | landing | unknown
    attitude: np.ndarray = field(default_factory=lambda: np.zeros(3))  # roll, pitch, yaw, rad
    # Attitude reports (time, roll/pitch/yaw) not yet taken by a recorder: every one of them.
    attitudes: deque = field(default_factory=lambda: deque(maxlen=1000))
    home_amsl: float | None = None  # m
    altitude_amsl: float | None = None  # m, the vehicle's own now
    last_heartbeat: float = 0.0  # s on `now`, of the newest heartbeat
    heartbeats: int = 0  # heard so far: whether the vehicle has answered at all
    # The vehicle's own pre-arm verdict (SYS_STATUS MAV_SYS_STATUS_PREARM_CHECK): None while it has
    # not reported one (old firmware, or no SYS_STATUS yet), then whether its checks pass.
    prearm_ok: bool | None = None
    # ArduPilot's EKF_STATUS_REPORT flags (None until one came): what its estimator can do now.
    ekf_flags: int | None = None
    # A downward rangefinder's reading (DISTANCE_SENSOR): (s on `now`, m above the ground), if it has one.
    # It is the one height a GPS/baro estimate cannot fool (PX4 SIH's estimate climbs 1 m while
    # the vehicle still stands on the ground).
    rangefinder: tuple[float, float] | None = None
    # What the vehicle says it tracks (POSITION_TARGET_LOCAL_NED, where it sends one): whether it
    # uses the velocity and acceleration it was sent, and when it said so (vehicle clock, s).
    setpoint_echo: "SetpointEcho | None" = None

    def height_above_ground(self, max_age: float = 1.0) -> float | None:
        """The rangefinder's height, if it reported in the last `max_age` s (on `now`)."""
        if self.rangefinder is None or self.now() - self.rangefinder[0] > max_age:
            return None
        return self.rangefinder[1]
    messages: deque = field(default_factory=lambda: deque(maxlen=50))  # (s on `now`, STATUSTEXT) from the vehicle

    # Heartbeats still to come that may have left the vehicle before the event heard_armed was told
    # of (PX4 acknowledges ARM before it publishes its new state): one, as they come at 1 Hz.
    _heartbeats_behind: int = 0
    heartbeat_armed: bool = False  # what the newest heartbeat said

    def heard_armed(self, armed: bool, source: str) -> None:
        """An event that says the vehicle (dis)armed just now: its acknowledgement of our ARM, its
        own text, its take-off."""
        self.armed, self.armed_by, self._heartbeats_behind = armed, source, 1

    def heard_heartbeat_armed(self, armed: bool) -> None:
        """A heartbeat's armed flag: the vehicle's steady word, believed unless it contradicts an
        event heard since the heartbeat before it (then the next one decides)."""
        self.heartbeat_armed = armed
        if armed != self.armed and self._heartbeats_behind:
            self._heartbeats_behind -= 1
            return
        if armed != self.armed:
            self.armed, self.armed_by = armed, "heartbeat"
        self._heartbeats_behind = 0

    @property
    def armed_confirmed(self) -> bool:
        """Armed, and its heartbeat says so too (the state an autopilot checks a take-off against)."""
        return self.armed and self.heartbeat_armed

    def heard_landed(self, landed: str) -> None:
        """EXTENDED_SYS_STATE's landed state; leaving the ground says it is armed."""
        if self.landed == "on_ground" and landed in ("takeoff", "in_air") and not self.armed:
            self.heard_armed(True, "it took off")
        self.landed = landed

    def said(self, text: str) -> None:
        self.messages.append((self.now(), text))
        arming = ARMING_TEXT.match(text.strip())
        if arming:
            self.heard_armed(bool(arming["armed"]), f"it said '{text.strip()}'")

    def recent_messages(self, seconds: float = 5.0) -> list[str]:
        """What the vehicle said in the last `seconds` (on `now`), oldest first: only these explain
        what it just did (a text from half a minute ago is about something else)."""
        since = self.now() - seconds
        return [text for at, text in self.messages if at >= since]

    def last_words(self, seconds: float = 5.0) -> str:
        """The vehicle's most recent explanation, for an error message: '' if it said nothing lately."""
        recent = self.recent_messages(seconds)
        return recent[-1] if recent else ""


