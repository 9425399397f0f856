"""The SITL's telemetry streams: one table entry per stream (message, default interval, builder).

A builder is a `Telemetry` method that packs the message's payload from the simulated vehicle as
it is now, with the message's precompiled wire-order struct (see sitl/endpoint_framing.py for
why), or returns None to send nothing this time (a position before the estimate is valid). A new
stream is a builder here and one entry in STREAMS; SET_MESSAGE_INTERVAL and REQUEST_MESSAGE then
serve it too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink

from .commander import FlightMode

DISABLED = math.inf  # the interval of a stream that is off
_UNIX_EPOCH_AT_BOOT_US = 1_704_067_200_000_000  # 2024-01-01T00:00:00Z: SYSTEM_TIME is sim time
_UID = 0x494C43  # "ILC": AUTOPILOT_VERSION.uid of every instance of this SITL
_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
_FAILSAFE_MODES = (FlightMode.HOLD, FlightMode.LAND, FlightMode.RTL)

_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
# Without a position estimate GPS is unhealthy (MAVSDK's "position ok" reads this bit).
_HEALTH_WITHOUT_POSITION = _SENSORS & ~mavlink.MAV_SYS_STATUS_SENSOR_GPS & ~mavlink.MAV_SYS_STATUS_PREARM_CHECK

# (SET_)POSITION_TARGET_LOCAL_NED type_mask: the bits saying a group of fields is not in use.
TYPEMASK_POSITION = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                     | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
TYPEMASK_VELOCITY = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
                     | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
TYPEMASK_ACCELERATION = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
                         | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
_FEED_FORWARD_IGNORE_BITS = {"velocity": TYPEMASK_VELOCITY, "acceleration": TYPEMASK_ACCELERATION,
                             "yaw_rate": mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE}
_NO_FEED_FORWARD_MASK = TYPEMASK_VELOCITY | TYPEMASK_ACCELERATION | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE

_UINT16_MAX = 0xFFFF
_INT16_MAX = 0x7FFF

# Message classes of the payloads packed here; their `unpacker` is the wire-order struct.
_HEARTBEAT = mavlink.MAVLink_heartbeat_message
_SYS_STATUS = mavlink.MAVLink_sys_status_message
_EXTENDED_SYS_STATE = mavlink.MAVLink_extended_sys_state_message
_ATTITUDE = mavlink.MAVLink_attitude_message
_ATTITUDE_QUATERNION = mavlink.MAVLink_attitude_quaternion_message
_LOCAL_POSITION_NED = mavlink.MAVLink_local_position_ned_message
_GLOBAL_POSITION_INT = mavlink.MAVLink_global_position_int_message
_GPS_RAW_INT = mavlink.MAVLink_gps_raw_int_message
_POSITION_TARGET_LOCAL_NED = mavlink.MAVLink_position_target_local_ned_message
_HOME_POSITION = mavlink.MAVLink_home_position_message
_BATTERY_STATUS = mavlink.MAVLink_battery_status_message
_SYSTEM_TIME = mavlink.MAVLink_system_time_message
AUTOPILOT_VERSION = mavlink.MAVLink_autopilot_version_message  # sent on request only


def _centidegrees(angle: float) -> int:
    return int(round(math.degrees(angle) * 100.0)) % 36000


class Telemetry:
    """The payload builders of `MavlinkEndpoint`, a mixin: they read its `_sim`, `_commander`,
    `_personality`, `_autopilot_profile`, `stats` and `_now` (simulated us)."""

    def _boot_ms(self) -> int:
        return (self._now // 1000) & 0xFFFFFFFF

    def _heartbeat(self) -> bytes:
        commander = self._commander
        mode = commander.mode
        base_mode = self._personality.heartbeat_base_mode(mode.value)
        if commander.armed:
            base_mode |= _ARMED
            if commander.failsafe_reason and mode in _FAILSAFE_MODES:
                status = mavlink.MAV_STATE_CRITICAL
            else:
                status = mavlink.MAV_STATE_ACTIVE
        else:
            status = mavlink.MAV_STATE_STANDBY
        return _HEARTBEAT.unpacker.pack(
            self._autopilot_profile.custom_mode(mode.value), mavlink.MAV_TYPE_QUADROTOR,
            self._autopilot_profile.autopilots[0], base_mode, status, 3
        )

    def _armable(self) -> bool:
        # PX4's pre-arm verdict is for the current mode (no RC: manual fails); ArduPilot's is not
        # (whether the mode can arm is checked when arming, so a client switches to GUIDED then).
        commander = self._commander
        return not (commander.arming_check() if self._personality.prearm_verdict_per_mode
                    else commander.preflight_check())

    def _sys_status(self) -> bytes:
        if not self._sim.estimate.position_valid:
            health = _HEALTH_WITHOUT_POSITION
        elif self._armable():
            health = _SENSORS
        else:
            health = _SENSORS & ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        battery = self._sim.battery
        return _SYS_STATUS.unpacker.pack(
            _SENSORS, _SENSORS, health, 0,
            min(_UINT16_MAX, max(0, int(battery.voltage * 1000.0))),
            min(_INT16_MAX, max(-1, int(battery.current * 100.0))),
            0, min(_UINT16_MAX, self.stats["bad"]), 0, 0, 0, 0,
            int(round(battery.remaining * 100.0)), 0, 0, 0,
        )

    def _extended_sys_state(self) -> bytes:
        return _EXTENDED_SYS_STATE.unpacker.pack(mavlink.MAV_VTOL_STATE_UNDEFINED, int(self._commander.landed_state))

    def _attitude(self) -> bytes:
        estimate = self._sim.estimate
        roll, pitch, yaw = estimate.euler
        p, q, r = estimate.body_rates.tolist()
        return _ATTITUDE.unpacker.pack(self._boot_ms(), roll, pitch, yaw, p, q, r)

    def _attitude_quaternion(self) -> bytes:
        estimate = self._sim.estimate
        w, x, y, z = estimate.quaternion.tolist()
        p, q, r = estimate.body_rates.tolist()
        return _ATTITUDE_QUATERNION.unpacker.pack(self._boot_ms(), w, x, y, z, p, q, r, 0.0, 0.0, 0.0, 0.0)

    def _local_position_ned(self) -> bytes | None:
        estimate = self._sim.estimate
        if not estimate.position_valid:
            return None
        x, y, z = estimate.position.tolist()
        vx, vy, vz = estimate.velocity.tolist()
        return _LOCAL_POSITION_NED.unpacker.pack(self._boot_ms(), x, y, z, vx, vy, vz)

    def _global_position_int(self) -> bytes | None:
        estimate = self._sim.estimate
        if not estimate.position_valid:
            return None
        position = estimate.position.tolist()
        lat, lon, alt = self._sim.local_to_global(position)
        home = self._commander.home
        reference_z = float(home[2]) if home is not None else 0.0
        vx, vy, vz = estimate.velocity.tolist()
        return _GLOBAL_POSITION_INT.unpacker.pack(
            self._boot_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
            int(round((reference_z - position[2]) * 1000.0)),
            int(round(vx * 100.0)), int(round(vy * 100.0)), int(round(vz * 100.0)),
            _centidegrees(estimate.euler[2]),
        )

    def _gps_raw_int(self) -> bytes:
        estimate = self._sim.estimate
        if not estimate.position_valid:
            return _GPS_RAW_INT.unpacker.pack(
                self._now, 0, 0, 0, _UINT16_MAX, _UINT16_MAX, _UINT16_MAX, _UINT16_MAX,
                mavlink.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 0, 0, 0, 0,
            )
        lat, lon, alt = self._sim.local_to_global(estimate.position.tolist())
        vx, vy, _ = estimate.velocity.tolist()
        return _GPS_RAW_INT.unpacker.pack(
            self._now, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
            70, 100, min(_UINT16_MAX, int(round(math.hypot(vx, vy) * 100.0))), _centidegrees(math.atan2(vy, vx)),
            mavlink.GPS_FIX_TYPE_3D_FIX, 12, int(round(alt * 1000.0)), 20, 30, 50, 0, 0,
        )

    def _position_target_local_ned(self) -> bytes | None:
        """What the autopilot tracks, as PX4 reports its setpoint: position and yaw, and the
        feed-forward the stream gives (the type_mask clears the bits of the fields in use); nothing
        while it flies nothing (disarmed)."""
        commander = self._commander
        setpoint = commander.last_setpoint
        if setpoint is None or not commander.armed:
            return None
        mask = _NO_FEED_FORWARD_MASK
        for name in setpoint.feed_forward:
            mask &= ~_FEED_FORWARD_IGNORE_BITS[name]
        x, y, z = setpoint.position.tolist()
        vx, vy, vz = setpoint.velocity.tolist()
        ax, ay, az = setpoint.acceleration.tolist()
        return _POSITION_TARGET_LOCAL_NED.unpacker.pack(
            self._boot_ms(), x, y, z, vx, vy, vz, ax, ay, az, setpoint.yaw, setpoint.yaw_rate, mask,
            mavlink.MAV_FRAME_LOCAL_NED,
        )

    def _home_position_stream(self) -> bytes | None:
        home = self._commander.home
        return None if home is None else self._home_position(home.tolist(), self._commander.home_yaw)

    def _home_position_on_request(self) -> bytes | None:
        """Before arming PX4 already reports a home (where it stands); so does this SITL."""
        home = self._commander.home
        if home is not None:
            return self._home_position(home.tolist(), self._commander.home_yaw)
        estimate = self._sim.estimate
        if not estimate.position_valid:
            return None
        return self._home_position(estimate.position.tolist(), estimate.euler[2])

    def _home_position(self, ned: list[float], yaw: float) -> bytes:
        lat, lon, alt = self._sim.local_to_global(ned)
        return _HOME_POSITION.unpacker.pack(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)), ned[0], ned[1], ned[2],
            math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0), 0.0, 0.0, 0.0, self._now,
        )

    def _battery_status(self) -> bytes:
        battery = self._sim.battery
        voltages = (min(_UINT16_MAX - 1, max(0, int(battery.voltage * 1000.0))),) + (_UINT16_MAX,) * 9
        return _BATTERY_STATUS.unpacker.pack(
            -1, -1, _INT16_MAX, *voltages, min(_INT16_MAX, max(-1, int(battery.current * 100.0))),
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
            int(round(battery.remaining * 100.0)), 0, mavlink.MAV_BATTERY_CHARGE_STATE_OK, 0, 0, 0, 0, 0, 0,
        )

    def _system_time(self) -> bytes:
        return _SYSTEM_TIME.unpacker.pack(_UNIX_EPOCH_AT_BOOT_US + self._now, self._boot_ms())

    def _autopilot_version(self) -> bytes:
        personality = self._personality
        no_version_hashes = (0,) * (8 + 8 + 8 + 18)
        return AUTOPILOT_VERSION.unpacker.pack(
            personality.capabilities, _UID, personality.flight_sw_version, 0, 0, 0, 0, 0, *no_version_hashes
        )


@dataclass(frozen=True)
class StreamSpec:
    message: type  # the pymavlink message class: its id, crc_extra and `unpacker` (wire-order struct)
    interval_us: int  # the default interval every link starts with
    build: Callable  # a Telemetry method: the payload now, or None
    # us after the start of its interval that it is sent. A real autopilot schedules its streams
    # apart; sent in the same tick, the two 50 Hz streams would tell a client the vehicle's time
    # only every 20 ms (and every client's clock is blind between two stamps).
    phase_us: int = 0
    unasked: bool = False  # sent before anyone asks even by a personality that streams when asked


# In the order they are sent within a tick.
STREAMS = (
    StreamSpec(_HEARTBEAT, 1_000_000, Telemetry._heartbeat, unasked=True),
    StreamSpec(_SYS_STATUS, 1_000_000, Telemetry._sys_status),
    StreamSpec(_EXTENDED_SYS_STATE, 1_000_000, Telemetry._extended_sys_state),
    StreamSpec(_ATTITUDE, 20_000, Telemetry._attitude, phase_us=10_000),
    StreamSpec(_ATTITUDE_QUATERNION, 20_000, Telemetry._attitude_quaternion, phase_us=10_000),
    StreamSpec(_LOCAL_POSITION_NED, 20_000, Telemetry._local_position_ned),
    StreamSpec(_GLOBAL_POSITION_INT, 100_000, Telemetry._global_position_int),
    StreamSpec(_GPS_RAW_INT, 200_000, Telemetry._gps_raw_int),
    StreamSpec(_HOME_POSITION, 2_000_000, Telemetry._home_position_stream),
    # PX4 sends it at 10 Hz to an onboard link and 1.5 Hz to a ground station; one table serves
    # both links here, so it is low and a client that wants more asks (SET_MESSAGE_INTERVAL).
    StreamSpec(_POSITION_TARGET_LOCAL_NED, 1_000_000, Telemetry._position_target_local_ned),
    StreamSpec(_BATTERY_STATUS, 1_000_000, Telemetry._battery_status),
    StreamSpec(_SYSTEM_TIME, 1_000_000, Telemetry._system_time, unasked=True),
)
# message id -> default interval (us)
DEFAULT_STREAM_INTERVALS_US = {spec.message.id: spec.interval_us for spec in STREAMS}
# A ground-station link starts slower, as PX4's does (its "normal" mode against the onboard link's):
# enough for a map, a HUD and a mode display, and every message it sends costs the vehicle's tick
# the same as the companion's, which in exact lockstep is the session's pace. A client that wants
# more asks (SET_MESSAGE_INTERVAL).
GCS_STREAM_INTERVALS_US = {
    _ATTITUDE.id: 100_000,  # 10 Hz
    _ATTITUDE_QUATERNION.id: DISABLED,
    _LOCAL_POSITION_NED.id: 100_000,
    _GLOBAL_POSITION_INT.id: 200_000,  # 5 Hz
    _GPS_RAW_INT.id: 1_000_000,
}
