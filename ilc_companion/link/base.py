"""The one interface between the companion and a vehicle. Above it nothing knows MAVLink; below
it two backends speak it (pymavlink, MAVSDK 4.x). Positions are NED metres, angles radians, times
the vehicle's clock in seconds."""

from __future__ import annotations

import abc
import math
import re
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import BinaryIO, Callable

import numpy as np

from . import dialects
from ..errors import CompanionError
from .dialects import Dialect


class LinkError(CompanionError):
    """The vehicle cannot be reached, refused something, or stopped answering. One line, with a fix."""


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
    autopilot: str = "unknown"  # the name of the link's dialect: px4 | ardupilot | unknown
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
    # A downward rangefinder's reading (DISTANCE_SENSOR): (wall s, m above the ground), if it has one.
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


class VehicleClock:
    """Estimates the vehicle's clock now from the timestamps of its telemetry.

    The vehicle may run at any speed relative to the wall (a SITL at 50x, a real vehicle at 1x),
    and that speed may change (a simulator that fell behind re-anchors its pace): the speed is
    the median of the rates over `slope_gap` steps of wall time within the last `span` seconds
    (a simulator that slipped or was held for a moment does not read slow for a second after),
    and the least-delayed recent sample anchors the offset (network delay only ever makes a
    timestamp look older); a gap in the reports ends the anchoring of those before it. Without
    telemetry the clock stops just past the time the next report was due: what the vehicle's time
    is then nobody knows, and the schedule waits rather than run blind.

    A report interval is the vehicle time between distinct stamps: streams sent in the same tick
    (the SITL's ATTITUDE and LOCAL_POSITION_NED) tell the time once.
    """

    span = 1.0  # s of wall time the speed is measured over
    slope_gap = 0.05  # wall s between the two reports of each rate the median is taken of
    # s of vehicle time whose samples may anchor the offset: long enough to find a report that came
    # without delay, short enough to follow a simulator whose time was held.
    anchor_window = 0.05
    # The estimate stays within `lead_intervals` report intervals of the newest stamp (a radio's
    # jitter), and at least one interval and `lead_jitter` wall s (a busy machine's).
    lead_intervals, lead_jitter = 1.5, 0.003
    gap_factor = 1.25  # report intervals (and 5 ms) of silence after which older reports stop anchoring

    def __init__(self):
        self._samples: deque[tuple[float, float]] = deque()  # (wall, vehicle)
        self.speed = 1.0
        self.interval = 0.0  # vehicle s between distinct stamps
        self._speed_measured = -float("inf")  # wall time of the last measurement
        self._resumed = -float("inf")  # wall time this process last came back from a pause

    def paused(self, resumed: float) -> None:
        """This process did not run until wall time `resumed` (the machine or the process was
        paused): reports from before it say nothing about the offset now, whether the vehicle
        went on meanwhile (a real one) or paused too (a simulator on the same machine)."""
        self._resumed = resumed

    def observe(self, vehicle_time: float, wall: float | None = None) -> None:
        wall = time.monotonic() if wall is None else wall
        samples = self._samples
        if samples and vehicle_time < samples[-1][1] - 1.0:
            samples.clear()  # the vehicle rebooted (or another one took its place): start over
        if len(samples) > 2 and wall - samples[-1][0] > self.gap_factor * self.interval / self.speed + 0.005:
            # Reports stopped for a while: the vehicle (a simulator descheduled, whose time then
            # slipped) or the link paused. The ones from before say nothing about the offset now.
            self._resumed = wall
        samples.append((wall, vehicle_time))
        while len(samples) > 2 and wall - samples[0][0] > self.span:
            samples.popleft()
        if wall - self._speed_measured >= self.slope_gap:  # they change slowly: not on every report
            self._measure(wall)

    def _measure(self, wall: float) -> None:
        """The speed and the report interval, from the reports of the last `span` of wall time."""
        walls, times = np.array(self._samples).T
        distinct = np.unique(times)
        if len(distinct) > 1:
            self.interval = float((distinct[-1] - distinct[0]) / (len(distinct) - 1))
        if walls[-1] - walls[0] <= self.slope_gap:
            return
        earlier = np.searchsorted(walls, walls - self.slope_gap, side="right") - 1
        later = np.flatnonzero(earlier >= 0)
        rates = (times[later] - times[earlier[later]]) / (walls[later] - walls[earlier[later]])
        speed = float(np.median(rates))
        if speed > 0:
            self.speed = speed
            self._speed_measured = wall

    @property
    def valid(self) -> bool:
        return bool(self._samples)

    def now(self, wall: float | None = None) -> float:
        samples = tuple(self._samples)  # one atomic copy: the link's sender thread reads this too
        if not samples:
            raise LinkError("no timestamped telemetry from the vehicle yet")
        wall = time.monotonic() if wall is None else wall
        newest_wall, newest = samples[-1]
        estimate = newest + (wall - newest_wall) * self.speed
        for w, v in reversed(samples):  # newest first: the window is a few reports, not the deque
            if newest - v > self.anchor_window or w < self._resumed:
                break
            estimate = max(estimate, v + (wall - w) * self.speed)
        # Never run far ahead of what the vehicle said: a simulator that paused (or was held for
        # a companion that fell behind) must not find its rows sent early once it goes on.
        lead = max(self.lead_intervals * self.interval, self.interval + self.lead_jitter * self.speed)
        return min(estimate, newest + lead)

    def stale(self) -> bool:
        """True after a pause of this process until a report from after it came: until then the
        clock can only guess, and a short wait for that report is worth it."""
        samples = tuple(self._samples)
        return bool(samples) and samples[-1][0] < self._resumed


class LockstepClock:
    """The vehicle's clock under exact lockstep (link/lockstep.py): the time it said it stands at,
    exactly; it moves only when the companion grants time and the vehicle reports reaching it."""

    speed = 1.0  # vehicle s per s of the companion's waiting: what its waits are counted in
    interval = 0.0

    def __init__(self):
        self.reached: float | None = None
        self._stamps: tuple[float, float] | None = None  # the first and the newest telemetry stamp

    def reach(self, vehicle_time: float) -> None:
        self.reached = vehicle_time if self.reached is None else max(self.reached, vehicle_time)

    def observe(self, vehicle_time: float, wall: float | None = None) -> None:
        # Telemetry stamps tell nothing the reached reports do not, but for one thing: a vehicle
        # whose stamps move while it never answered a grant runs on its own clock.
        self._stamps = (vehicle_time if self._stamps is None else self._stamps[0], vehicle_time)

    @property
    def stamps_moved(self) -> bool:
        return self._stamps is not None and self._stamps[1] > self._stamps[0]

    def paused(self, resumed: float) -> None:
        pass  # a pause of this process costs the vehicle no time

    @property
    def valid(self) -> bool:
        return self.reached is not None

    def now(self) -> float:
        return 0.0 if self.reached is None else self.reached

    def stale(self) -> bool:
        return False


FLOAT32_MAX = 3.4028234e38  # what a MAVLink float field can carry


class VehicleLink(abc.ABC):
    """A connected vehicle. Methods raise LinkError with a one-line reason and fix.

    A backend implements the abstract methods and reports what it hears only through the
    `_heard_*` hooks below: they keep `last_sample`, the vehicle clock, the attitude queue the
    recorder drains and the heartbeat watchdog consistent whichever MAVLink library is underneath.
    It chooses the autopilot's dialect once, with `_use_dialect`, from the first heartbeat."""

    backend = "abstract"
    heartbeat_timeout = 3.5  # s on the link's clock without a heartbeat before the vehicle counts as lost
    arm_retry = 1.0  # s (link clock) between arming attempts the vehicle turned down for now

    def __init__(self, lockstep: bool = False):
        self._tlogs: dict[str, BinaryIO] = {}
        self._tlog_lock = threading.Lock()  # the receiving and the sending threads both write
        self.status = VehicleStatus()
        # Chosen once, from the first autopilot heartbeat; until then the MAVLink common reading.
        self.dialect: Dialect = dialects.UNKNOWN
        # Exact lockstep (the bundled SITL only): the vehicle's time moves when this link grants it,
        # and every wait and stamp of the link counts on that clock instead of the wall's.
        self.lockstep = lockstep
        self.clock = LockstepClock() if lockstep else VehicleClock()
        self.now: Callable[[], float] = self.clock.now if lockstep else time.monotonic
        self.status.now = self.now
        self.last_sample: Sample | None = None

    # -- connection -----------------------------------------------------------------------------
    @abc.abstractmethod
    def connect(self, timeout: float) -> None:
        """Wait for the vehicle's heartbeat and identify its autopilot."""

    def wait_position(self, timeout: float) -> None:
        """Wait for the first position report of the vehicle's estimator."""
        self.wait_for(lambda: self.last_sample is not None, timeout, "a position estimate (LOCAL_POSITION_NED)",
                      "the vehicle's estimator has no position yet (GPS/optical flow/motion capture?)")

    # A vehicle that reports its pre-arm verdict does so within a few of its SYS_STATUS periods.
    prearm_report_wait = 2.0  # wall s

    def wait_ready(self, timeout: float, on_wait=lambda: None) -> None:
        """Wait until the vehicle says it could arm (its own pre-arm checks pass): PX4 refuses to arm
        for its first seconds while it already reports a position, ArduPilot until its EKF and GPS
        are happy. A vehicle that reports no verdict is taken as ready: arming tells. `on_wait()`
        is called once if it has to wait."""
        start = self.now()
        told = False
        while not self.status.prearm_ok:
            now = self.now()
            if self.status.prearm_ok is None and now - start >= self.prearm_report_wait:
                return
            if now - start >= timeout:
                said = self.status.last_words(10.0)
                raise LinkError(f"the vehicle's pre-arm checks did not pass within {timeout:.0f} s"
                                + (f" (it said '{said}')" if said else "")
                                + ": fix what it reports (a ground station lists the failing checks) or allow "
                                  "it longer with --timeout")
            if self.status.prearm_ok is False and not told:
                on_wait()
                told = True
            self.pump(0.05)
            self.check_alive()

    @abc.abstractmethod
    def pump(self, timeout: float = 0.0) -> list[Sample]:
        """Handle incoming telemetry for up to `timeout` s; return the new position samples."""

    def pump_until(self, vehicle_time: float) -> list[Sample]:
        """Exact lockstep only: let the vehicle run to `vehicle_time`; the new position samples."""
        raise LinkError(f"the {self.backend} backend has no exact lockstep: it waits on the wall clock")

    @abc.abstractmethod
    def close(self) -> None:
        ...

    # -- commands -------------------------------------------------------------------------------
    @abc.abstractmethod
    def arm(self, timeout: float) -> None:
        """Arm, asking again while the vehicle says 'not yet' (temporarily rejected) until `timeout`."""

    def takeoff(self, altitude: float) -> None:
        """Climb to `altitude` metres above home (the autopilot's own take-off)."""
        if not (math.isfinite(altitude) and 0 < altitude < FLOAT32_MAX):
            raise LinkError(f"refused to command a take-off to {altitude} m: not a positive finite height "
                            f"(nothing was sent; check the mission's first row)")
        self._takeoff(float(altitude))

    @abc.abstractmethod
    def _takeoff(self, altitude: float) -> None:
        ...

    @abc.abstractmethod
    def start_position_control(self) -> None:
        """Hand control to the setpoint stream: PX4 offboard, ArduPilot GUIDED. Stream first."""

    def send_setpoint(self, position_ned: np.ndarray, yaw: float, velocity_ned: np.ndarray | None = None,
                      acceleration_ned: np.ndarray | None = None, yaw_rate: float | None = None) -> None:
        """Stream one setpoint (local NED, m; yaw rad), with the path's motion where given (m/s,
        m/s^2, rad/s) as feed-forward. The last line of defence: a value that is not finite never
        reaches the wire, whatever table it came from."""
        parts = {"NED": position_ned, "velocity": velocity_ned, "acceleration": acceleration_ned}
        vectors = {name: None if v is None else tuple(float(x) for x in np.asarray(v, dtype=float).reshape(3))
                   for name, v in parts.items()}
        scalars = {"yaw": float(yaw), "yaw rate": None if yaw_rate is None else float(yaw_rate)}
        values = [x for v in vectors.values() if v for x in v] + [x for x in scalars.values() if x is not None]
        if not all(math.isfinite(v) and abs(v) < FLOAT32_MAX for v in values):  # MAVLink carries float32
            shown = ", ".join(f"{name} {' '.join(f'{x:g}' for x in v)}" for name, v in vectors.items() if v)
            raise LinkError(f"refused to send a setpoint that is not a finite float32 ({shown}, yaw {yaw:g}"
                            + (f", yaw rate {yaw_rate:g}" if yaw_rate is not None else "")
                            + "): nothing was sent; the table it came from is corrupt")
        self._send_setpoint(vectors["NED"], scalars["yaw"], vectors["velocity"], vectors["acceleration"],
                            scalars["yaw rate"])

    @abc.abstractmethod
    def _send_setpoint(self, position: tuple, yaw: float, velocity: tuple | None, acceleration: tuple | None,
                       yaw_rate: float | None) -> None:
        """Stream the checked setpoint; a motion part that is None is not sent (ignored by the vehicle)."""

    @abc.abstractmethod
    def hold(self) -> None:
        """Hold position with the autopilot's own mode (PX4 Hold, ArduPilot BRAKE/LOITER)."""

    @abc.abstractmethod
    def land(self) -> None:
        ...

    @abc.abstractmethod
    def release(self) -> None:
        """Stop streaming and command nothing: someone else (the pilot, a failsafe) flies now."""

    # -- recording ------------------------------------------------------------------------------
    def start_tlog(self, path) -> None:
        """Record every MAVLink message in and out to a .tlog file at `path`; several can be open."""
        handle = open(path, "wb")
        with self._tlog_lock:
            self._tlogs[str(path)] = handle

    def stop_tlog(self, path=None) -> None:
        """Close the .tlog at `path`, or every open one."""
        with self._tlog_lock:
            for key in list(self._tlogs) if path is None else [str(path)]:
                handle = self._tlogs.pop(key, None)
                if handle is not None:
                    handle.close()

    def _tlog_write(self, message: bytes) -> None:
        if not self._tlogs:
            return
        # .tlog: each message preceded by its wall time, big-endian microseconds since 1970.
        record = struct.pack(">Q", int(time.time() * 1e6)) + bytes(message)
        with self._tlog_lock:
            for handle in self._tlogs.values():
                handle.write(record)

    # -- what a backend reports ------------------------------------------------------------------
    def _heard_position(self, t: float, position, velocity) -> Sample:
        """A position report of the estimator, stamped `t` on the vehicle's clock."""
        self.clock.observe(t)
        self.last_sample = Sample(t, np.asarray(position, dtype=float), np.asarray(velocity, dtype=float))
        return self.last_sample

    def _heard_attitude(self, t: float, attitude: np.ndarray, on_vehicle_clock: bool = True) -> None:
        """An attitude report (roll, pitch, yaw); its stamp tells the vehicle's time if it is on its clock."""
        if on_vehicle_clock:
            self.clock.observe(t)
        self.status.attitude = attitude
        self.status.attitudes.append((t, attitude))

    def _heard_heartbeat(self) -> None:
        self.status.last_heartbeat = self.now()
        self.status.heartbeats += 1

    # -- shared helpers -------------------------------------------------------------------------

    def check_alive(self) -> None:
        silent = self.now() - self.status.last_heartbeat
        if self.status.heartbeats and silent > self.heartbeat_timeout:
            raise LinkError(f"the vehicle stopped sending heartbeats {silent:.1f} s ago: check the radio/"
                            f"network link and that the autopilot is running")

    def _use_dialect(self, dialect: Dialect) -> None:
        self.dialect = dialect
        self.status.autopilot = dialect.name

    def position_control_mode(self) -> str:
        return self.dialect.companion_mode

    def pump_for(self, seconds: float) -> None:
        """Handle telemetry for `seconds` on the link's clock (a pause between attempts)."""
        end = self.now() + seconds
        while self.now() < end:
            self.pump(min(0.05, end - self.now()))
            self.check_alive()

    def wait_for(self, condition, timeout: float, what: str, fix: str) -> None:
        """Pump until condition() is true, or raise LinkError naming `what` and `fix`."""
        deadline = self.now() + timeout
        while not condition():
            remaining = deadline - self.now()
            if remaining <= 0:
                raise LinkError(f"timed out after {timeout:.0f} s waiting for {what}: {fix}")
            self.pump(min(remaining, 0.05))
            self.check_alive()
