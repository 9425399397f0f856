"""What the SITL's MAVLink endpoint does with each message and command it understands.

`Handlers` is a mixin of `MavlinkEndpoint`: the handlers read its `_commander`, `_parameters`,
`_personality`, `_autopilot_profile`, `stats` and `_now`, and answer through its `_reply`, `_send_now`,
`_statustext` and `_warn_once`. A message handler gets (link, message, sender's address); a
command handler (COMMAND_LONG or COMMAND_INT, their parameters as seven floats) returns the
COMMAND_ACK result.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from .commander import FlightMode, Result
from .endpoint_params import decode_param, encode_param, param_name
from .endpoint_streams import (AUTOPILOT_VERSION, DISABLED, TYPEMASK_ACCELERATION,
                               TYPEMASK_POSITION, TYPEMASK_VELOCITY)
from .parameters import ParameterError
from ilc_companion.link import lockstep
from ilc_companion.link.autopilots import CUSTOM_MODE, whole_number


def _flight_modes_by_name(autopilot_profile) -> dict:
    """The commander's mode for each of the autopilot profile's own mode names. Where several report one
    name (ArduCopter's OFFBOARD, TAKEOFF and GUIDED are all GUIDED), the mode of that name wins."""
    modes = {}
    for mode in FlightMode:
        reported = autopilot_profile.reported_mode(mode.value)
        if reported == mode.value or reported not in modes:
            modes[reported] = mode
    return modes


_UNFLOWN_MASK_WARNING = "Offboard: flies position [+vel] [+acc] only"


def _flown_fields(type_mask: int) -> frozenset | None:
    """Which fields of a SET_POSITION_TARGET_LOCAL_NED the autopilot flies ("velocity",
    "acceleration", "yaw", "yaw_rate"; the position always), or None if it cannot fly the message:
    position is required, velocity and acceleration are given whole or not at all, and accelerations
    are never forces (FORCE_SET)."""
    if type_mask & (TYPEMASK_POSITION | mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET):
        return None
    fields = set()
    for name, bits in (("velocity", TYPEMASK_VELOCITY), ("acceleration", TYPEMASK_ACCELERATION)):
        ignored = type_mask & bits
        if ignored == 0:
            fields.add(name)
        elif ignored != bits:
            return None  # some axes only: PX4 would fly them; this autopilot does not
    if not type_mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE:
        fields.add("yaw")
    if not type_mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE:
        fields.add("yaw_rate")
    return frozenset(fields)


class Handlers:
    def _setup_handlers(self) -> None:
        """The tables `_dispatch` and `_command` look handlers up in, and the autopilot profile's modes."""
        self._flight_modes = _flight_modes_by_name(self._autopilot_profile)
        self._handlers = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            mavlink.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command_long,
            mavlink.MAVLINK_MSG_ID_COMMAND_INT: self._on_command_int,
            mavlink.MAVLINK_MSG_ID_SET_MODE: self._on_set_mode,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._on_param_request_list,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._on_param_request_read,
            mavlink.MAVLINK_MSG_ID_PARAM_SET: self._on_param_set,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._on_mission_request_list,
            mavlink.MAVLINK_MSG_ID_MISSION_COUNT: self._on_mission_count,
            mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._on_mission_clear_all,
            mavlink.MAVLINK_MSG_ID_PING: self._on_ping,
            mavlink.MAVLINK_MSG_ID_TIMESYNC: self._on_timesync,
            mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: self._on_position_target_local,
            mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: self._on_position_target_global,
            mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT: self._on_named_value_int,
            # REQUEST_DATA_STREAM (ArduPilot's legacy stream groups) is left unhandled and counted
            # as ignored: every stream here is on by default and tuned with SET_MESSAGE_INTERVAL.
        }
        self._commands = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mavlink.MAV_CMD_NAV_LAND: self._cmd_land,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_return,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            mavlink.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home,
        }

    # ---- messages -----------------------------------------------------------------------------

    def _on_heartbeat(self, link, message, address) -> None:
        """A peer announcing itself; being heard is all it needs (see _dispatch)."""

    def _on_command_long(self, link, message, address) -> None:
        params = (message.param1, message.param2, message.param3, message.param4,
                  message.param5, message.param6, message.param7)
        self._command(link, message, address, message.command, params, None)

    def _on_command_int(self, link, message, address) -> None:
        params = (message.param1, message.param2, message.param3, message.param4,
                  float(message.x), float(message.y), message.z)
        self._command(link, message, address, message.command, params, message.frame)

    def _command(self, link, message, address, command: int, params, frame: int | None) -> None:
        handler = self._commands.get(command)
        result = Result.UNSUPPORTED if handler is None else handler(link, address, params, frame)
        ack = link.mav.command_ack_encode(
            command, int(result), 0, 0, message.get_srcSystem(), message.get_srcComponent()
        )
        self._reply(link, ack, address)

    def _on_set_mode(self, link, message, address) -> None:
        mode = self._mode_from_custom(message.base_mode, message.custom_mode)
        result = Result.DENIED if mode is None else self._commander.request_mode(mode).result
        if self._personality.acks_set_mode:
            # ArduPilot answers SET_MODE with a COMMAND_ACK whose command is the message id.
            ack = link.mav.command_ack_encode(
                mavlink.MAVLINK_MSG_ID_SET_MODE, int(result), 0, 0, message.get_srcSystem(), message.get_srcComponent()
            )
            self._reply(link, ack, address)

    def _on_param_request_list(self, link, message, address) -> None:
        for index, param in enumerate(self._parameters):
            self._reply(link, self._param_value(link, param, index), address)

    def _on_param_request_read(self, link, message, address) -> None:
        parameters = self._parameters
        try:
            if message.param_index >= 0:
                param = parameters.by_index(message.param_index)
            else:
                param = parameters.by_name(param_name(message.param_id))
        except ParameterError:
            self.stats["ignored"] += 1  # like PX4: an unknown parameter gets no answer
            return
        self._reply(link, self._param_value(link, param, parameters.index_of(param.name)), address)

    def _on_param_set(self, link, message, address) -> None:
        parameters = self._parameters
        name = param_name(message.param_id)
        try:
            param = parameters.by_name(name)
        except ParameterError:
            self.stats["ignored"] += 1
            return
        try:
            if self._personality.params_bytewise and message.param_type != param.param_type:
                # PX4 reads the value's bytes by the parameter's own type: a mismatch is refused.
                raise ParameterError(f"{name}: param types mismatch (sent {message.param_type}, "
                                     f"is {param.param_type})")
            parameters.set(name, decode_param(message.param_value, param.param_type, self._personality.params_bytewise))
        except ParameterError as refusal:
            self._statustext(mavlink.MAV_SEVERITY_WARNING, str(refusal))
        # Success or refusal, the echo tells the client the value now in force.
        self._reply(link, self._param_value(link, param, parameters.index_of(name)), address)

    def _param_value(self, link, param, index: int):
        return link.mav.param_value_encode(
            param.name.encode("ascii"), encode_param(param.value, param.param_type, self._personality.params_bytewise),
            param.param_type, len(self._parameters), index,
        )

    def _on_mission_request_list(self, link, message, address) -> None:
        reply = link.mav.mission_count_encode(
            message.get_srcSystem(), message.get_srcComponent(), 0, message.mission_type
        )
        self._reply(link, reply, address)

    def _on_mission_count(self, link, message, address) -> None:
        # This vehicle flies no missions: an empty upload is fine, anything else is refused.
        result = mavlink.MAV_MISSION_ACCEPTED if message.count == 0 else mavlink.MAV_MISSION_UNSUPPORTED
        self._mission_ack(link, message, address, result)

    def _on_mission_clear_all(self, link, message, address) -> None:
        self._mission_ack(link, message, address, mavlink.MAV_MISSION_ACCEPTED)

    def _mission_ack(self, link, message, address, result: int) -> None:
        reply = link.mav.mission_ack_encode(
            message.get_srcSystem(), message.get_srcComponent(), result, message.mission_type
        )
        self._reply(link, reply, address)

    def _on_ping(self, link, message, address) -> None:
        if message.target_system != 0 or message.target_component != 0:
            self.stats["ignored"] += 1  # a response to someone's ping; we never ping
            return
        reply = link.mav.ping_encode(
            message.time_usec, message.seq, message.get_srcSystem(), message.get_srcComponent()
        )
        self._reply(link, reply, address)

    def _on_timesync(self, link, message, address) -> None:
        if message.tc1 != 0:
            self.stats["ignored"] += 1  # a response to someone's request; we never ask
            return
        self._reply(link, link.mav.timesync_encode(self._now * 1000, message.ts1), address)

    def _on_position_target_local(self, link, message, address) -> None:
        if message.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            self.stats["ignored"] += 1
            self._warn_once("Offboard: only LOCAL_NED setpoints are flown")
            return
        fields = _flown_fields(message.type_mask)
        if fields is None:
            self.stats["ignored"] += 1
            self._warn_once(_UNFLOWN_MASK_WARNING)
            return
        velocity = (message.vx, message.vy, message.vz) if "velocity" in fields else None
        acceleration = (message.afx, message.afy, message.afz) if "acceleration" in fields else None
        yaw = message.yaw if "yaw" in fields else None
        yaw_rate = message.yaw_rate if "yaw_rate" in fields else None
        if not self._commander.offboard_setpoint((message.x, message.y, message.z), yaw, velocity, acceleration,
                                                 yaw_rate):
            self.stats["ignored"] += 1
        elif self.setpoint_stamp_listener is not None:
            self.setpoint_stamp_listener(message.time_boot_ms)

    def _on_named_value_int(self, link, message, address) -> None:
        # The parser already drops unsigned packets on a signed link; time is not left to that alone.
        if (self.lockstep_grant_listener is None or not lockstep.is_lockstep(message)
                or (link.signed and not message._signed)):
            self.stats["ignored"] += 1
            return
        self.lockstep_grant_listener(link, address, message)

    def _on_position_target_global(self, link, message, address) -> None:
        self.stats["ignored"] += 1
        self._warn_once("Offboard: global setpoints are not supported")

    # ---- commands (each returns the COMMAND_ACK result) ---------------------------------------

    def _cmd_arm(self, link, address, params, frame) -> Result:
        arm, force = params[0], params[1]
        if arm not in (0.0, 1.0):
            return Result.DENIED
        return self._commander.request_arm(arm == 1.0, force in self._personality.force_arm).result

    def _cmd_set_mode(self, link, address, params, frame) -> Result:
        mode = self._mode_from_command(params)
        return Result.DENIED if mode is None else self._commander.request_mode(mode).result

    def _cmd_takeoff(self, link, address, params, frame) -> Result:
        altitude = params[6]
        if math.isnan(altitude):
            return self._commander.request_takeoff(None).result  # unset: MIS_TAKEOFF_ALT
        if not math.isfinite(altitude):
            return Result.DENIED
        if frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            amsl = True
        elif frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            amsl = False
        else:
            amsl = self._autopilot_profile.takeoff_altitude_amsl
        if amsl:
            home = self._commander.home
            reference = home if home is not None else self._sim.estimate.position
            altitude -= self._sim.local_to_global(reference.tolist())[2]
        return self._commander.request_takeoff(altitude).result

    def _cmd_land(self, link, address, params, frame) -> Result:
        return self._commander.request_land().result

    def _cmd_return(self, link, address, params, frame) -> Result:
        return self._commander.request_return().result

    def _cmd_request_message(self, link, address, params, frame) -> Result:
        msgid = whole_number(params[0])
        if msgid == AUTOPILOT_VERSION.id:
            self._send_now(link, msgid, self._autopilot_version_payload, address)
            return Result.ACCEPTED
        if msgid == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            return self._send_home(link, address)
        build = self._builders.get(msgid)
        if build is None:
            return Result.DENIED
        payload = self._build(build)
        if payload is None:
            return Result.TEMPORARILY_REJECTED  # e.g. a position before the estimate is valid
        self._send_now(link, msgid, payload, address)
        return Result.ACCEPTED

    def _cmd_capabilities(self, link, address, params, frame) -> Result:
        self._send_now(link, AUTOPILOT_VERSION.id, self._autopilot_version_payload, address)
        return Result.ACCEPTED

    def _cmd_get_home(self, link, address, params, frame) -> Result:
        return self._send_home(link, address)

    def _send_home(self, link, address) -> Result:
        payload = self._build(self._home_position_on_request)
        if payload is None:
            return Result.TEMPORARILY_REJECTED
        self._send_now(link, mavlink.MAVLINK_MSG_ID_HOME_POSITION, payload, address)
        return Result.ACCEPTED

    def _cmd_set_interval(self, link, address, params, frame) -> Result:
        msgid, interval = whole_number(params[0]), params[1]
        stream = link.stream_by_id.get(msgid)
        if stream is None or not math.isfinite(interval):
            return Result.DENIED
        if interval == -1:
            stream.interval = stream.due = DISABLED
            return Result.ACCEPTED
        if interval == 0:
            interval = link.default_intervals[msgid]
            if interval == DISABLED:
                stream.interval = stream.due = DISABLED
                return Result.ACCEPTED
        elif interval < 1:
            return Result.DENIED
        # The new rate starts now, in the stream's own phase (two 50 Hz streams asked for at once
        # stay apart); faster than the tick means once a tick.
        stream.interval = int(interval)
        stream.due = self._now + stream.phase
        self._next_due = min(self._next_due, stream.due)
        return Result.ACCEPTED

    # ---- mode numbers -------------------------------------------------------------------------

    def _mode_from_command(self, params) -> FlightMode | None:
        """DO_SET_MODE param1..3, as the autopilot profile encodes them."""
        return self._flight_modes.get(self._autopilot_profile.mode_from_set_mode(params[:3]))

    def _mode_from_custom(self, base_mode: int, custom_mode: int) -> FlightMode | None:
        """SET_MODE: custom_mode as it appears in HEARTBEAT."""
        if not base_mode & CUSTOM_MODE:
            return None
        return self._flight_modes.get(self._autopilot_profile.mode_name(custom_mode))
