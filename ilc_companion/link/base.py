"""The one interface between the companion and a vehicle. Above it nothing knows MAVLink; below
it two backends speak it (pymavlink, MAVSDK 4.x). Positions are NED metres, angles radians, times
the vehicle's clock in seconds. What the link knows of the vehicle is in status.py, its clocks in
clocks.py, its .tlog writer in tlog.py."""

from __future__ import annotations

import abc
import math
import time
from pathlib import Path
from typing import Callable

import numpy as np

from . import autopilots
from .clocks import Clock, LockstepClock, VehicleClock
from .autopilots import AutopilotProfile
from .errors import LinkError
from .status import Sample, VehicleStatus
from .tlog import TlogWriter

__all__ = ["FLOAT32_MAX", "LinkError", "VehicleLink"]


FLOAT32_MAX = 3.4028234e38  # what a MAVLink float field can carry


class VehicleLink(abc.ABC):
    """A connected vehicle. Methods raise LinkError with a one-line reason and fix.

    A backend implements the abstract methods and reports what it hears only through the
    `_heard_*` hooks below: they keep `last_sample`, the vehicle clock, the attitude queue the
    recorder drains and the heartbeat watchdog consistent whichever MAVLink library is underneath.
    It chooses the autopilot's autopilot profile once, with `_use_autopilot_profile`, from the first heartbeat."""

    backend = "abstract"
    heartbeat_timeout = 3.5  # s on the link's clock without a heartbeat before the vehicle counts as lost
    arm_retry = 1.0  # s (link clock) between arming attempts the vehicle turned down for now

    def __init__(self, lockstep: bool = False):
        self.status = VehicleStatus()
        # Chosen once, from the first autopilot heartbeat; until then the MAVLink common reading.
        self.autopilot_profile: AutopilotProfile = autopilots.UNKNOWN
        # Exact lockstep (the bundled SITL only): the vehicle's time moves when this link grants it,
        # and every wait and stamp of the link counts on that clock instead of the wall's.
        self.lockstep = lockstep
        self.clock: Clock = LockstepClock() if lockstep else VehicleClock()
        # In lockstep the .tlog is on the vehicle's clock, which the link knows exactly; a vehicle
        # that keeps its own time is logged on the wall's, as a ground station logs it.
        self._tlog = TlogWriter(self._lockstep_time if lockstep else None)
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
    prearm_report_wait = 2.0  # s on the link's clock

    def wait_ready(self, timeout: float, on_wait=lambda: None) -> None:
        """Wait until the vehicle says it could arm (its own pre-arm checks pass): PX4 refuses to arm
        for its first seconds while it already reports a position, ArduPilot until its EKF and GPS
        are happy. A vehicle that reports no verdict is taken as ready: arming tells. `on_wait()`
        is called once if it has to wait."""
        start, told = self.now(), []

        def ready() -> bool:
            verdict = self.status.prearm_ok
            if verdict is False and not told:
                on_wait()
                told.append(True)
            return bool(verdict) or (verdict is None and self.now() - start >= self.prearm_report_wait)
        if not self._pump_until(ready, start + timeout):
            said = self.status.last_words(10.0)
            raise LinkError(f"the vehicle's pre-arm checks did not pass within {timeout:.0f} s"
                            + (f" (it said '{said}')" if said else "")
                            + ": fix what it reports (a ground station lists the failing checks) or allow "
                              "it longer with --timeout")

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
        position, velocity, acceleration = (None if v is None else tuple(np.asarray(v, dtype=float).reshape(3).tolist())
                                            for v in (position_ned, velocity_ned, acceleration_ned))
        yaw, yaw_rate = float(yaw), None if yaw_rate is None else float(yaw_rate)
        values = position + (velocity or ()) + (acceleration or ()) + (yaw,) + (() if yaw_rate is None else (yaw_rate,))
        # Finite and within float32, which MAVLink carries (a NaN fails both comparisons). Checked at
        # every setpoint, the stream's rate: written for speed.
        if not all(-FLOAT32_MAX < v < FLOAT32_MAX for v in values):
            vectors = {"NED": position, "velocity": velocity, "acceleration": acceleration}
            shown = ", ".join(f"{name} {' '.join(f'{x:g}' for x in v)}" for name, v in vectors.items() if v)
            raise LinkError(f"refused to send a setpoint that is not a finite float32 ({shown}, yaw {yaw:g}"
                            + (f", yaw rate {yaw_rate:g}" if yaw_rate is not None else "")
                            + "): nothing was sent; the table it came from is corrupt")
        self._send_setpoint(position, yaw, velocity, acceleration, yaw_rate)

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
    def stop_commanding(self) -> None:
        """Stop streaming and command nothing: someone else (the pilot, a failsafe) flies now."""

    # -- the vehicle's own log -------------------------------------------------------------------
    def download_newest_log(self, path_for: Callable[[str], Path], stall: float):
        """The vehicle's newest flight log (the flight that just landed) downloaded over MAVLink into
        `path_for(suffix)` (the autopilot's: .ulg, .bin); a VehicleLog (log_download.py). NoVehicleLogs
        if it keeps none, LogDownloadFailed if it did not come whole."""
        raise LinkError(f"the {self.backend} backend cannot download the vehicle's logs: fly with --backend "
                        f"pymavlink")

    # -- recording ------------------------------------------------------------------------------
    def start_tlog(self, path) -> None:
        """Record every MAVLink message in and out to a .tlog file at `path`; several can be open."""
        self._tlog.start(path)

    def stop_tlog(self, path=None) -> None:
        """Close the .tlog at `path`, or every open one."""
        self._tlog.stop(path)

    def _lockstep_time(self) -> float | None:
        return self.clock.now() if self.clock.valid else None

    def _tlog_write(self, *messages: bytes) -> None:
        self._tlog.write(*messages)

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

    def _use_autopilot_profile(self, autopilot_profile: AutopilotProfile) -> None:
        self.autopilot_profile = autopilot_profile
        self.status.autopilot = autopilot_profile.name

    def position_control_mode(self) -> str:
        return self.autopilot_profile.companion_mode

    def pump_for(self, seconds: float) -> None:
        """Handle telemetry for `seconds` on the link's clock (a pause between attempts)."""
        self._pump_until(lambda: False, self.now() + seconds)

    def wait_for(self, condition, timeout: float, what: str, fix: str) -> None:
        """Pump until condition() is true, or raise LinkError naming `what` and `fix`."""
        if not self._pump_until(condition, self.now() + timeout):
            raise LinkError(f"timed out after {timeout:.0f} s waiting for {what}: {fix}")

    def _pump_until(self, done, deadline: float) -> bool:
        """The one wait loop: handle telemetry (and watch the heartbeat) until done() or the link's
        clock reaches `deadline`; whether done() came true."""
        while not done():
            remaining = deadline - self.now()
            if remaining <= 0:
                return False
            self.pump(min(remaining, 0.05))
            self.check_alive()
        return True
