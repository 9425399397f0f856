"""MAVSDK 4.x backend (the native `mavsdk` binding), for PX4-style vehicles.

MAVSDK does the protocol: heartbeats, command retries, the offboard handshake and its own 20 Hz
setpoint re-send. Python owns the transport through a `raw://` connection: pymavlink's mavutil
moves the bytes (so every transport it knows works: UDP, TCP, serial), and every message in and
out is framed into the flight's .tlog on the way.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import threading
import time

import numpy as np
from pymavlink.dialects.v20 import common

from ..extras import missing_extra
from . import autopilots
from .base import VehicleLink
from .errors import LinkError
from .status import Sample
from .connection import Connection
from .mavlink2 import mavutil

try:
    from mavsdk import Autopilot, ComponentType, Configuration, LogLevel, Mavsdk, MavsdkError, log_subscribe
    from mavsdk.plugins.action import Action, ActionError
    from mavsdk.plugins.mavlink_direct import MavlinkDirect
    from mavsdk.plugins.offboard import AccelerationNed, Offboard, OffboardError, PositionNedYaw, VelocityNedYaw
    from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry
except ModuleNotFoundError as missing:
    raise missing_extra(missing) or missing from None

_MODES = {FlightMode.OFFBOARD: "offboard", FlightMode.HOLD: "hold", FlightMode.TAKEOFF: "takeoff",
          FlightMode.LAND: "land", FlightMode.RETURN_TO_LAUNCH: "rtl", FlightMode.POSCTL: "position",
          FlightMode.MANUAL: "manual", FlightMode.READY: "ready", FlightMode.MISSION: "mission"}
_log = logging.getLogger("ilc_companion.mavsdk")


def _route_mavsdk_log(level, message, file, line) -> bool:
    """MAVSDK's own log lines go to Python logging (warnings and errors show by default)."""
    _log.log({LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO, LogLevel.WARN: logging.WARNING}
             .get(level, logging.ERROR), "%s", message)
    return True


_LANDED = {LandedState.ON_GROUND: "on_ground", LandedState.IN_AIR: "in_air", LandedState.TAKING_OFF: "takeoff",
           LandedState.LANDING: "landing"}


class _Framer:
    """Splits a byte stream into MAVLink messages (for the .tlog)."""

    def __init__(self):
        self.parser = common.MAVLink(None)
        self.parser.robust_parsing = True

    def messages(self, data: bytes):
        for message in self.parser.parse_buffer(data) or ():
            if message.get_type() != "BAD_DATA":
                yield message.get_msgbuf()


class MavsdkLink(VehicleLink):
    backend = "mavsdk"

    def __init__(self, connection: Connection):
        super().__init__()
        self.connection = connection
        device, baud = connection.pymavlink()
        try:
            self._transport = mavutil.mavlink_connection(device, baud=baud or 57600)
        except Exception as problem:
            raise LinkError(f"cannot open {connection}: {problem}; check the address/device") from None
        log_subscribe(_route_mavsdk_log)
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        self._mavsdk.add_any_connection("raw://")
        self._write_lock = threading.Lock()
        self._in_framer, self._out_framer = _Framer(), _Framer()
        self._mavsdk.subscribe_raw_bytes_to_be_sent(self._outgoing)
        self._stopping = threading.Event()
        self._reader = threading.Thread(target=self._read, name="mavsdk-transport", daemon=True)
        self._reader.start()
        self._events: queue.Queue = queue.Queue()
        self._system = None
        self._offboard_active = False

    # -- transport ------------------------------------------------------------------------------
    def local_port(self) -> int:
        return self._transport.port.getsockname()[1]

    def _read(self) -> None:
        while not self._stopping.is_set():
            try:
                self._transport.select(0.02)
                data = self._transport.recv()
            except OSError:
                continue
            if not data:
                continue
            if self._tlog.recording:
                for message in self._in_framer.messages(bytes(data)):
                    self._tlog_write(message)
            self._mavsdk.pass_received_raw_bytes(bytes(data))

    def _outgoing(self, data: bytes) -> None:
        with self._write_lock:
            if self._tlog.recording:
                for message in self._out_framer.messages(data):
                    self._tlog_write(message)
            try:
                self._transport.write(data)
            except OSError:
                pass  # no peer yet (udpin before the vehicle spoke); MAVSDK sends again

    # -- connection -----------------------------------------------------------------------------
    def connect(self, timeout: float) -> None:
        if self._system is not None:
            return
        system = self._mavsdk.first_autopilot(timeout)
        if system is None:
            raise LinkError(f"timed out after {timeout:.0f} s waiting for a heartbeat on {self.connection}: is the "
                            f"vehicle powered and the connection string right? (see --connect)")
        if system.autopilot_type() == Autopilot.ARDUPILOT:
            raise LinkError("the MAVSDK backend flies PX4-style vehicles; for ArduPilot use --backend pymavlink")
        self._system = system
        self._use_autopilot_profile(autopilots.named("px4"))  # MAVSDK itself speaks the PX4 autopilot profile
        self._heard_heartbeat()
        self._action = Action(system)
        self._offboard = Offboard(system)
        self._telemetry = Telemetry(system)
        self._direct = MavlinkDirect(system)
        put = self._events.put
        self._direct.subscribe_message("LOCAL_POSITION_NED", lambda m, _: put(("position", m.fields_json)))
        self._telemetry.subscribe_attitude_euler(lambda a, _: put(("attitude", a)))
        self._direct.subscribe_message("HEARTBEAT", lambda m, _: put(("heartbeat", m.system_id)))
        self._telemetry.subscribe_flight_mode(lambda mode, _: put(("mode", mode)))
        self._telemetry.subscribe_armed(lambda armed, _: put(("armed", armed)))
        self._telemetry.subscribe_landed_state(lambda state, _: put(("landed", state)))
        self._telemetry.subscribe_status_text(lambda text, _: put(("text", text.text)))
        self._telemetry.subscribe_health(lambda health, _: put(("armable", health.is_armable)))

    def pump(self, timeout: float = 0.0) -> list[Sample]:
        samples: list[Sample] = []
        deadline = time.monotonic() + timeout
        while True:
            try:
                kind, value = self._events.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                return samples
            sample = self._apply(kind, value)
            if sample is not None:
                samples.append(sample)
            if time.monotonic() >= deadline and self._events.empty():
                return samples

    def _apply(self, kind: str, value) -> Sample | None:
        s = self.status
        if kind == "position":
            f = json.loads(value)
            return self._heard_position(f["time_boot_ms"] / 1000.0, (f["x"], f["y"], f["z"]),
                                        (f["vx"], f["vy"], f["vz"]))
        if kind == "attitude":
            # MAVSDK stamps attitudes on its own clock: they tell nothing of the vehicle's time. The
            # newest position report's stamp is on it, within a report interval of this one.
            t = self.last_sample.time if self.last_sample is not None else value.timestamp_us / 1e6
            self._heard_attitude(t, np.radians([value.roll_deg, value.pitch_deg, value.yaw_deg]),
                                 on_vehicle_clock=False)
        elif kind == "heartbeat":
            self._heard_heartbeat()
        elif kind == "mode":
            s.mode = _MODES.get(value, value.name.lower())
        elif kind == "armed":
            s.heard_heartbeat_armed(bool(value))  # MAVSDK's armed is its heartbeat's flag
        elif kind == "landed":
            s.heard_landed(_LANDED.get(value, "unknown"))
        elif kind == "text":
            s.said(value)
        elif kind == "armable":
            s.prearm_ok = bool(value)
        return None

    def close(self) -> None:
        self._stopping.set()
        self._reader.join(timeout=1.0)
        self.stop_tlog()
        try:
            self._mavsdk.destroy()
        finally:
            self._transport.close()

    # -- commands -------------------------------------------------------------------------------
    def _call(self, what: str, function, *args) -> None:
        """Run a blocking MAVSDK call while the main thread keeps handling telemetry."""
        outcome: list = []
        worker = threading.Thread(target=lambda: outcome.append(self._attempt(function, *args)), daemon=True)
        worker.start()
        while worker.is_alive():
            self.pump(0.02)
            self.check_alive()
        if outcome and outcome[0] is not None:
            last = self.status.last_words()
            raise LinkError(f"the vehicle refused {what} ({outcome[0]})" + (f": {last}" if last else ""))

    @staticmethod
    def _attempt(function, *args):
        try:
            function(*args)
        except (ActionError, OffboardError) as problem:
            return problem._result.name.lower().replace("_", " ") if hasattr(problem, "_result") else str(problem)
        except MavsdkError as problem:
            return str(problem)
        return None

    def arm(self, timeout: float) -> None:
        if self.autopilot_profile.mode_before_arming(self.status.mode) == "hold":  # PX4 found in offboard: hold first
            self._call("hold", self._action.hold)
        deadline = time.monotonic() + timeout
        while True:
            try:
                self._call("arming", self._action.arm)
                self.status.heard_armed(True, "it accepted arming")
                break
            except LinkError as refusal:
                # MAVSDK reports PX4's "temporarily rejected" as denied: ask again until the deadline.
                if time.monotonic() + self.arm_retry >= deadline:
                    raise LinkError(f"{refusal} for {timeout:.0f} s; fix what it reports, or allow it longer with "
                                    f"--timeout") from None
            self.pump_for(self.arm_retry)
        self.wait_for(lambda: self.status.armed_confirmed, 5.0, "the vehicle to report armed",
                      "check its pre-arm messages")

    def _takeoff(self, altitude: float) -> None:
        self._call("setting the take-off altitude", self._action.set_takeoff_altitude, float(altitude))
        self._call("take-off", self._action.takeoff)

    def start_position_control(self) -> None:
        self._call("offboard mode", self._offboard.start)
        self._offboard_active = True
        self.wait_for(lambda: self.status.mode == self.autopilot_profile.companion_mode, 3.0,
                      "the vehicle to report offboard mode",
                      "it accepted offboard but did not switch; check its messages")

    def _send_setpoint(self, position, yaw, velocity, acceleration, yaw_rate) -> None:
        # MAVSDK's calls carry no yaw rate: the yaw alone steers the nose.
        target = PositionNedYaw(*position, math.degrees(yaw))
        if velocity is None:
            self._offboard.set_position_ned(target)
        elif acceleration is None:
            self._offboard.set_position_velocity_ned(target, VelocityNedYaw(*velocity, math.degrees(yaw)))
        else:
            self._offboard.set_position_velocity_acceleration_ned(target, VelocityNedYaw(*velocity, math.degrees(yaw)),
                                                                  AccelerationNed(*acceleration))

    def hold(self) -> None:
        self._call("hold" + self._stop_offboard(), self._action.hold)

    def land(self) -> None:
        self._call("landing" + self._stop_offboard(), self._action.land)

    def stop_commanding(self) -> None:
        # Not Offboard.stop(): that switches the vehicle to Hold, out of the pilot's hands. MAVSDK
        # stops its own setpoint re-sends once the vehicle reports it left offboard.
        self._offboard_active = False

    def _stop_offboard(self) -> str:
        """Stop MAVSDK's offboard; '' once stopped (or not on), else why it could not be, for the
        hold or landing that follows to say if it is refused too (either takes the vehicle out of
        offboard by itself)."""
        if not self._offboard_active:
            return ""
        self._offboard_active = False
        refused = self._attempt(self._offboard.stop)
        return f" after Offboard.stop() failed ({refused})" if refused else ""
