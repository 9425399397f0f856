"""pymavlink backend: PX4 (offboard) and ArduPilot (GUIDED), and the bundled SITL."""

from __future__ import annotations

import math
import os
import threading
import time

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink picks its dialect

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from .base import LinkError, Sample, VehicleLink  # noqa: E402
from .connection import Connection  # noqa: E402
from sitl.signing import verify_signature_before_timestamp  # noqa: E402  (shared with the SITL)

mavlink = mavutil.mavlink

PAUSE_DETECTED = 0.008  # s a select() may overshoot before this process counts as having been paused
COMPANION_SYSID = 255  # as a ground station; the autopilot is addressed by what its heartbeat says
COMPANION_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
POSITION_AND_YAW = 0x09F8  # type_mask: use x, y, z and yaw; ignore velocity, acceleration, yaw rate
FORCE_ARM = 21196

# PX4 custom_mode: main mode << 16 | sub mode << 24.
_PX4_MAIN = {1: "manual", 2: "altitude", 3: "position", 5: "acro", 6: "offboard", 7: "stabilized"}
_PX4_AUTO = {1: "ready", 2: "takeoff", 3: "hold", 4: "mission", 5: "rtl", 6: "land"}
_PX4_SET = {"offboard": (6, 0), "hold": (4, 3), "position": (3, 0), "land": (4, 6), "rtl": (4, 5),
            "takeoff": (4, 2)}
# ArduCopter mode numbers.
_COPTER = {0: "stabilize", 2: "altitude", 3: "auto", 4: "guided", 5: "loiter", 6: "rtl", 9: "land", 16: "poshold",
           17: "brake"}
_COPTER_SET = {"guided": 4, "hold": 17, "position": 5, "land": 9, "rtl": 6}
_LANDED = {1: "on_ground", 2: "in_air", 3: "takeoff", 4: "landing"}
_RESULTS = {0: "accepted", 1: "temporarily rejected", 2: "denied", 3: "unsupported", 4: "failed", 5: "in progress",
            6: "cancelled"}


def px4_mode_name(custom_mode: int) -> str:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if main == 4:
        return _PX4_AUTO.get(sub, f"auto-{sub}")
    return _PX4_MAIN.get(main, f"px4-{main}")


class PymavlinkLink(VehicleLink):
    backend = "pymavlink"
    command_timeout = 1.0  # s to wait for a COMMAND_ACK before sending again
    command_attempts = 3
    keepalive_period = 0.1  # vehicle s: the longest the setpoint stream may pause (PX4 wants >= 2 Hz)

    def __init__(self, connection: Connection, signing_key: bytes | None = None):
        super().__init__()
        self.connection = connection
        device, baud = connection.pymavlink()
        try:
            self._conn = mavutil.mavlink_connection(device, baud=baud or 57600, source_system=COMPANION_SYSID,
                                                    source_component=COMPANION_COMPID, autoreconnect=True)
        except Exception as problem:  # pymavlink raises OSError, SerialException or plain Exception
            raise LinkError(f"cannot open {connection}: {problem}; check the address/device and that "
                            f"nothing else holds it") from None
        if signing_key is not None:
            # Sign everything sent; accept only signed packets (pymavlink drops the rest).
            self._conn.setup_signing(signing_key, sign_outgoing=True)
            verify_signature_before_timestamp(self._conn.mav)
        self._conn.mav.set_send_callback(self._on_send)
        self._target = (1, 1)
        self._acks: dict[int, int] = {}
        self._last_heartbeat_sent = 0.0
        self._setpoint: tuple[float, float, float, float] | None = None
        self._setpoint_sent = 0.0  # wall s
        self._send_lock = threading.RLock()  # pymavlink's sequence numbers are not thread-safe
        self._stopping = threading.Event()
        self._sender = threading.Thread(target=self._keep_alive, name="mavlink-keepalive", daemon=True)
        self._sender.start()

    # -- connection -----------------------------------------------------------------------------
    def connect(self, timeout: float) -> None:
        self.wait_for(lambda: self.status.last_heartbeat > 0, timeout, f"a heartbeat on {self.connection}",
                      "is the vehicle powered and the connection string right? (see --connect)")

    def local_port(self) -> int:
        """The UDP port this end listens on (for udpin connections)."""
        return self._conn.port.getsockname()[1]

    def close(self) -> None:
        self._stopping.set()
        self._sender.join(timeout=1.0)
        self.stop_tlog()
        try:
            self._conn.close()
        except OSError:
            pass

    def pump(self, timeout: float = 0.0) -> list[Sample]:
        samples: list[Sample] = []
        deadline = time.monotonic() + timeout
        while True:
            msg = self._conn.recv_msg()
            if msg is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return samples
                wait = min(remaining, 0.01)
                before = time.monotonic()
                self._conn.select(wait)
                after = time.monotonic()
                if after - before > wait + PAUSE_DETECTED:
                    self.clock.paused(after)
                continue
            sample = self._handle(msg)
            if sample is not None:
                samples.append(sample)

    def _keep_alive(self) -> None:
        """Sender thread: the companion's heartbeat at 1 Hz, and the last setpoint re-sent whenever
        the stream would pause longer than keepalive_period of vehicle time.

        It runs apart from the main thread so that nothing there (waiting for an ACK, a mode change,
        an fsync, a slow disk) starves the offboard stream: PX4, and the bundled SITL, fail safe
        after COM_OF_LOSS_T without setpoints."""
        while not self._stopping.is_set():
            wait = 0.05
            with self._send_lock:
                now_wall = time.monotonic()
                if now_wall - self._last_heartbeat_sent >= 1.0:
                    self._last_heartbeat_sent = now_wall
                    self._conn.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                  mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
                if self._setpoint is not None and self.clock.valid:
                    # On the wall clock: the vehicle clock stops when telemetry does, the uplink may not.
                    period = self.keepalive_period / self.clock.speed
                    if now_wall - self._setpoint_sent >= period:
                        self._transmit_setpoint()
                    wait = self._setpoint_sent + period - now_wall
            self._stopping.wait(min(max(wait, 0.0005), 0.01))

    # -- commands -------------------------------------------------------------------------------
    def arm(self) -> None:
        if self.status.autopilot == "ardupilot" and self.status.mode != "guided":
            self.set_mode("guided")  # ArduCopter arms for a GUIDED take-off in GUIDED
        self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, what="arming")
        self.wait_for(lambda: self.status.armed, 5.0, "the vehicle to report armed", "check its pre-arm messages")

    def takeoff(self, altitude: float) -> None:
        if self.status.autopilot == "ardupilot":
            self._command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude, what="take-off")
            return
        # PX4 reads param7 as altitude above mean sea level.
        amsl = self.status.home_amsl + altitude if self.status.home_amsl is not None else math.nan
        self._command(mavlink.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan, amsl, what="take-off")

    def set_mode(self, mode: str) -> None:
        if self.status.autopilot == "ardupilot":
            if mode == "offboard":
                mode = "guided"
            self._command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                          _COPTER_SET[mode], what=f"mode {mode}")
        else:
            main, sub = _PX4_SET[mode]
            self._command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub,
                          what=f"mode {mode}")
        wanted = "guided" if mode == "offboard" and self.status.autopilot == "ardupilot" else mode
        self.wait_for(lambda: self.status.mode == wanted, 3.0, f"the vehicle to report mode {wanted}",
                      "it accepted the mode but did not switch; check its messages")

    def start_position_control(self) -> None:
        self.set_mode(self.position_control_mode())

    def hold(self) -> None:
        self.release()
        self.set_mode("hold")

    def land(self) -> None:
        self.release()
        self.set_mode("land")

    def send_setpoint(self, position_ned: np.ndarray, yaw: float) -> None:
        n, e, d = (float(v) for v in position_ned)
        with self._send_lock:
            self._setpoint = (n, e, d, float(yaw))
            self._transmit_setpoint()

    def release(self) -> None:
        with self._send_lock:
            self._setpoint = None

    def _transmit_setpoint(self) -> None:
        n, e, d, yaw = self._setpoint
        self._setpoint_sent = time.monotonic()
        stamp = self.clock.now() if self.clock.valid else 0.0  # vehicle time: what --lockstep reads
        self._conn.mav.set_position_target_local_ned_send(
            int(stamp * 1000) & 0xFFFFFFFF, self._target[0], self._target[1], mavlink.MAV_FRAME_LOCAL_NED,
            POSITION_AND_YAW, n, e, d, 0, 0, 0, 0, 0, 0, yaw, 0)

    # -- recording ------------------------------------------------------------------------------
    def _on_send(self, msg, *args) -> None:
        self._tlog_write(msg.get_msgbuf())

    # -- internals ------------------------------------------------------------------------------
    def _handle(self, msg) -> Sample | None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return None
        self._tlog_write(msg.get_msgbuf())
        if msg.get_srcSystem() != self._target[0] and self.status.last_heartbeat:
            return None
        if kind == "HEARTBEAT":
            if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID or msg.type in (mavlink.MAV_TYPE_GCS,
                                                                               mavlink.MAV_TYPE_ONBOARD_CONTROLLER):
                return None
            self._target = (msg.get_srcSystem(), msg.get_srcComponent())
            s = self.status
            s.last_heartbeat = time.monotonic()
            s.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if msg.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
                s.autopilot = "ardupilot"
                s.mode = _COPTER.get(msg.custom_mode, f"copter-{msg.custom_mode}")
            elif msg.autopilot == mavlink.MAV_AUTOPILOT_PX4:
                s.autopilot = "px4"
                s.mode = px4_mode_name(msg.custom_mode)
            else:
                s.autopilot = "unknown"
                s.mode = f"custom-{msg.custom_mode}"
        elif kind == "LOCAL_POSITION_NED":
            t = msg.time_boot_ms / 1000.0
            self.clock.observe(t)
            self.last_sample = Sample(t, np.array([msg.x, msg.y, msg.z]), np.array([msg.vx, msg.vy, msg.vz]))
            return self.last_sample
        elif kind == "ATTITUDE":
            self.clock.observe(msg.time_boot_ms / 1000.0)
            self._attitude_report(msg.time_boot_ms / 1000.0, np.array([msg.roll, msg.pitch, msg.yaw]))
        elif kind == "COMMAND_ACK":
            self._acks[msg.command] = msg.result
        elif kind == "EXTENDED_SYS_STATE":
            self.status.landed = _LANDED.get(msg.landed_state, "unknown")
        elif kind == "HOME_POSITION":
            self.status.home_amsl = msg.altitude / 1000.0
        elif kind == "GLOBAL_POSITION_INT" and self.status.home_amsl is None:
            self.status.home_amsl = (msg.alt - msg.relative_alt) / 1000.0
        elif kind == "STATUSTEXT":
            self.status.messages.append(msg.text)
        return None

    def _command(self, command: int, *params: float, what: str) -> None:
        values = list(params) + [0.0] * (7 - len(params))
        for _ in range(self.command_attempts):
            self._acks.pop(command, None)
            with self._send_lock:
                self._conn.mav.command_long_send(self._target[0], self._target[1], command, 0, *values)
            deadline = time.monotonic() + self.command_timeout
            while command not in self._acks and time.monotonic() < deadline:
                self.pump(0.02)
            result = self._acks.get(command)
            if result is None:
                continue
            if result in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS):
                return
            last = self.status.messages[-1] if self.status.messages else ""
            raise LinkError(f"the vehicle refused {what} ({_RESULTS.get(result, result)})"
                            + (f": {last}" if last else ""))
        raise LinkError(f"no answer to {what} after {self.command_attempts} tries: the link may be one-way "
                        f"(check the connection string and that the vehicle sends to this computer)")
