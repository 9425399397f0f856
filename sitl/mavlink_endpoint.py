"""The SITL's MAVLink 2 endpoint: what a MAVLink program sees of the simulated vehicle.

It speaks as sysid 1 / compid 1 in one of two personalities, PX4 (the default) or ArduCopter,
and is the only module that knows MAVLink numbers: custom modes, MAV_CMD ids, sensor bits.
What it answers and streams is listed in the README (The bundled SITL: Connecting to it,
What it models).

Each link is one UDP socket with its own pymavlink parser, sequence numbers, stream rates and
peers. Telemetry goes to every peer of a link; replies go to whoever asked. `service()` runs
once per simulated autopilot tick, often tens of thousands of times per wall second, so the
streamed messages are packed with precompiled structs and framed here rather than through
pymavlink's message objects (about 0.5 us instead of 4 us a message), and a call with nothing
due costs one select() and two comparisons.
"""

from __future__ import annotations

import hashlib
import logging
import math
import select
import socket
import struct
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from .commander import FlightMode, Result
from .parameters import ParameterError
from .personality import PERSONALITIES
from ilc_companion.link.dialects import whole_number
from ilc_companion.link.signing import verify_signature_before_timestamp

try:
    from fastcrc.crc16 import mcrf4xx as _crc16  # the backend pymavlink itself uses
except ImportError:  # older pymavlink releases did not depend on fastcrc

    def _crc16(data: bytes, crc: int) -> int:
        checksum = mavlink.x25crc()
        checksum.crc = crc
        checksum.accumulate(data)
        return checksum.crc


_log = logging.getLogger(__name__)

SYSTEM_ID = 1
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1

PEER_TIMEOUT_US = 10_000_000  # a peer silent this long (simulated) stops getting telemetry
_MAX_PEERS = 16  # per link: spoofed source addresses must not grow the fan-out without bound
_MAX_DATAGRAMS = 256  # per link and service() call, so a flood cannot stall the simulation
_HOUSEKEEPING_US = 1_000_000
_UNIX_EPOCH_AT_BOOT_US = 1_704_067_200_000_000  # 2024-01-01T00:00:00Z: SYSTEM_TIME is sim time
_MAX_STATUSTEXT = mavlink.MAVLink_statustext_message.array_lengths[1]  # 50 characters a chunk
_DISABLED = math.inf
_UID = 0x494C43  # "ILC": AUTOPILOT_VERSION.uid of every instance of this SITL

_CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
_FAILSAFE_MODES = (FlightMode.HOLD, FlightMode.LAND, FlightMode.RTL)

# Bytewise parameter encoding: an integer's bytes sit at the start of the float field.
_BYTEWISE_FORMATS = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B",
    mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H",
    mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink.MAV_PARAM_TYPE_INT32: "<i",
}
_FLOAT = struct.Struct("<f")

# ---- telemetry --------------------------------------------------------------------------------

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

_UINT16_MAX = 0xFFFF
_INT16_MAX = 0x7FFF
_HEADER = struct.Struct("<BBBBBBBHB")


# Message classes of the payloads packed here; their `unpacker` is the wire-order struct.
_HEARTBEAT = mavlink.MAVLink_heartbeat_message
_SYS_STATUS = mavlink.MAVLink_sys_status_message
_EXTENDED_SYS_STATE = mavlink.MAVLink_extended_sys_state_message
_ATTITUDE = mavlink.MAVLink_attitude_message
_ATTITUDE_QUATERNION = mavlink.MAVLink_attitude_quaternion_message
_LOCAL_POSITION_NED = mavlink.MAVLink_local_position_ned_message
_GLOBAL_POSITION_INT = mavlink.MAVLink_global_position_int_message
_GPS_RAW_INT = mavlink.MAVLink_gps_raw_int_message
_HOME_POSITION = mavlink.MAVLink_home_position_message
_BATTERY_STATUS = mavlink.MAVLink_battery_status_message
_SYSTEM_TIME = mavlink.MAVLink_system_time_message
_AUTOPILOT_VERSION = mavlink.MAVLink_autopilot_version_message

# message id -> default interval (us) of the streams every link starts with
DEFAULT_STREAM_INTERVALS_US = {
    _HEARTBEAT.id: 1_000_000,
    _SYS_STATUS.id: 1_000_000,
    _EXTENDED_SYS_STATE.id: 1_000_000,
    _ATTITUDE.id: 20_000,
    _ATTITUDE_QUATERNION.id: 20_000,
    _LOCAL_POSITION_NED.id: 20_000,
    _GLOBAL_POSITION_INT.id: 100_000,
    _GPS_RAW_INT.id: 200_000,
    _HOME_POSITION.id: 2_000_000,
    _BATTERY_STATUS.id: 1_000_000,
    _SYSTEM_TIME.id: 1_000_000,
}
# message id -> us after the start of its interval that a stream is sent. A real autopilot
# schedules its streams apart; sent in the same tick, the two 50 Hz streams would tell a client
# the vehicle's time only every 20 ms (and every client's clock is blind between two stamps).
STREAM_PHASES_US = {_ATTITUDE.id: 10_000, _ATTITUDE_QUATERNION.id: 10_000}
# The streams a personality that streams when asked sends before anyone asks (ArduPilot).
UNASKED = {_HEARTBEAT.id, _SYSTEM_TIME.id}


def _centidegrees(angle: float) -> int:
    return int(round(math.degrees(angle) * 100.0)) % 36000


def _flight_modes_by_name(dialect) -> dict:
    """The commander's mode for each of the dialect's own mode names. Where several report one
    name (ArduCopter's OFFBOARD, TAKEOFF and GUIDED are all GUIDED), the mode of that name wins."""
    modes = {}
    for mode in FlightMode:
        reported = dialect.reported_mode(mode.value)
        if reported == mode.value or reported not in modes:
            modes[reported] = mode
    return modes


def _param_name(raw) -> str:
    """A 16-character param_id as it may arrive: str or bytes, NUL-padded or not."""
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", "replace")
    return raw.split("\0", 1)[0]


@dataclass
class LinkSpec:
    name: str  # "api" or "gcs"
    bind: tuple[str, int]  # local UDP address to bind (port 0 = ephemeral)
    default_peer: tuple[str, int] | None  # where to send before anyone talks to us


class _Stream:
    __slots__ = ("msgid", "crc_extra", "build", "interval", "due", "phase")

    def __init__(self, msgid: int, crc_extra: bytes, build, interval: float, phase: int = 0):
        self.msgid = msgid
        self.crc_extra = crc_extra
        self.build = build
        self.interval = interval
        self.phase = phase  # us after the start of a new rate that the stream is first sent
        self.due = _DISABLED if interval == _DISABLED else phase


class _Link:
    def __init__(self, spec: LinkSpec, sock: socket.socket, mav: mavlink.MAVLink, streams: list[_Stream]):
        self.name = spec.name
        self.sock = sock
        self.mav = mav
        self.default_peer = spec.default_peer
        self.peers: dict[tuple[str, int], int] = {}  # address -> last heard from, sim us
        if spec.default_peer is not None:
            self.peers[spec.default_peer] = 0
        self.streams = streams
        self.stream_by_id = {stream.msgid: stream for stream in streams}


class MavlinkEndpoint:
    """MAVLink 2 on UDP for one simulated vehicle; call `service()` once per simulated tick."""

    def __init__(self, sim, links: list[LinkSpec], signing_key: bytes | None = None):
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("a MAVLink 2 signing key is 32 bytes")
        self._sim = sim
        self._commander = sim.commander
        self.setpoint_stamp_listener = None  # called with time_boot_ms of every accepted local setpoint
        self._parameters = sim.parameters
        self._personality = PERSONALITIES[sim.personality]
        self._dialect = self._personality.dialect
        self._flight_modes = _flight_modes_by_name(self._dialect)
        self._now = sim.time_us
        self.stats = {"packets": 0, "bad": 0, "unknown": 0, "ignored": 0, "errors": 0, "send_errors": 0}
        self._warned: set[str] = set()
        self._failed_handlers: set[int] = set()
        self._statustext_id = 0
        self._rx = bytearray(65536)
        self._rx_view = memoryview(self._rx)
        self._builders = {
            _HEARTBEAT.id: self._heartbeat,
            _SYS_STATUS.id: self._sys_status,
            _EXTENDED_SYS_STATE.id: self._extended_sys_state,
            _ATTITUDE.id: self._attitude,
            _ATTITUDE_QUATERNION.id: self._attitude_quaternion,
            _LOCAL_POSITION_NED.id: self._local_position_ned,
            _GLOBAL_POSITION_INT.id: self._global_position_int,
            _GPS_RAW_INT.id: self._gps_raw_int,
            _HOME_POSITION.id: self._home_position_stream,
            _BATTERY_STATUS.id: self._battery_status,
            _SYSTEM_TIME.id: self._system_time,
        }
        self._crc_extras = {
            msgid: bytes((mavlink.mavlink_map[msgid].crc_extra,)) for msgid in (*self._builders, _AUTOPILOT_VERSION.id)
        }
        self._autopilot_version_payload = self._autopilot_version()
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
        self._links: list[_Link] = []
        try:
            for link_id, spec in enumerate(links):
                self._links.append(self._open(spec, link_id, signing_key))
        except BaseException:
            self.close()
            raise
        self._sockets = [link.sock for link in self._links]
        self._link_of = {link.sock: link for link in self._links}
        self._housekeeping_due = self._now + _HOUSEKEEPING_US
        self._next_due = self._now

    # ---- public -------------------------------------------------------------------------------

    def service(self) -> None:
        """Handle every pending datagram, then send whatever is due at the simulated time."""
        self.receive()
        if self._now >= self._next_due:
            self._send_due(self._now)

    def receive(self) -> None:
        """Handle every pending datagram (and answer it), sending no telemetry: while the runner
        waits for the wall clock to reach a tick already simulated, telemetry stamped with that
        tick would leave before its time."""
        now = self._now = self._sim.time_us
        readable = select.select(self._sockets, (), (), 0)[0]
        if readable:
            self._receive(readable, now)
        if self._commander.messages:
            self._drain_status_messages()

    def sockets(self) -> list[socket.socket]:
        return list(self._sockets)

    def bound_ports(self) -> dict[str, int]:
        return {link.name: link.sock.getsockname()[1] for link in self._links}

    def close(self) -> None:
        for link in self._links:
            link.sock.close()

    def signing_timestamps(self) -> tuple[int, dict[tuple[int, int, int], int]]:
        """(this vehicle's signing timestamp, every accepted stream's last), over all links: what a
        restart must remember so that nothing signed before it is accepted again."""
        timestamp, streams = 0, {}
        for link in self._links:
            signing = link.mav.signing
            timestamp = max(timestamp, signing.timestamp)
            for stream, stamp in signing.stream_timestamps.items():
                streams[stream] = max(stamp, streams.get(stream, 0))
        return timestamp, streams

    def restore_signing_timestamps(self, timestamp: int, streams: dict[tuple[int, int, int], int]) -> None:
        """Continue from what the vehicle knew before it restarted: its own timestamp never goes back,
        and a stream's packets from before the restart are replays, on every link."""
        for link in self._links:
            signing = link.mav.signing
            signing.timestamp = max(signing.timestamp, timestamp + 1)
            for stream, stamp in streams.items():
                signing.stream_timestamps[stream] = max(stamp, signing.stream_timestamps.get(stream, 0))

    # ---- link setup ---------------------------------------------------------------------------

    def _open(self, spec: LinkSpec, link_id: int, signing_key: bytes | None) -> _Link:
        if spec.default_peer is not None:
            # Peers are compared with recvfrom() addresses, which are numeric.
            host, port = spec.default_peer
            spec = LinkSpec(spec.name, spec.bind, (socket.gethostbyname(host), port))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.bind(spec.bind)
        except BaseException:
            sock.close()
            raise
        mav = mavlink.MAVLink(None, SYSTEM_ID, COMPONENT_ID)
        mav.robust_parsing = True
        if signing_key is not None:
            signing = mav.signing
            signing.secret_key = bytes(signing_key)
            signing.sign_outgoing = True
            signing.link_id = link_id
            signing.allow_unsigned_callback = _radio_status_only
            # Signing timestamps must be near wall time (10 us units since 2015) for receivers
            # to accept a new stream, so unlike telemetry they do not follow simulated time.
            signing.timestamp = int((time.time() - 1_420_070_400) * 100_000)
            verify_signature_before_timestamp(mav)
        # ArduPilot streams nothing but its heartbeat until a client asks (its SRn_/MAVn_ rates
        # are 0 on a port no ground station configured).
        unasked = UNASKED if self._personality.streams_when_asked else DEFAULT_STREAM_INTERVALS_US
        streams = [
            _Stream(msgid, self._crc_extras[msgid], self._builders[msgid],
                    interval if msgid in unasked else _DISABLED, STREAM_PHASES_US.get(msgid, 0))
            for msgid, interval in DEFAULT_STREAM_INTERVALS_US.items()
        ]
        return _Link(spec, sock, mav, streams)

    # ---- receiving ----------------------------------------------------------------------------

    def _receive(self, readable, now: int) -> None:
        rx, view = self._rx, self._rx_view
        for sock in readable:
            link = self._link_of[sock]
            for _ in range(_MAX_DATAGRAMS):
                try:
                    size, address = sock.recvfrom_into(rx)
                except BlockingIOError:
                    break
                except OSError:  # an ICMP error from an earlier send surfaces here; it is consumed
                    continue
                self._datagram(link, view[:size], address, now)

    def _datagram(self, link: _Link, data, address, now: int) -> None:
        mav = link.mav
        try:
            messages = mav.parse_buffer(data) or ()
            leftover = mav.buf_len() > 0
        except Exception:  # robust parsing turns what it knows into BAD_DATA; be sure of the rest
            messages, leftover = (), True
        if leftover:
            # A datagram holds whole packets; a truncated tail must not swallow the next one.
            self.stats["bad"] += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        for message in messages:
            self._dispatch(link, message, address, now)

    def _dispatch(self, link: _Link, message, address, now: int) -> None:
        msgid = message.get_msgId()
        if msgid == mavlink.MAVLINK_MSG_ID_BAD_DATA:
            self.stats["bad"] += 1
            return
        if msgid == mavlink.MAVLINK_MSG_ID_UNKNOWN:
            self.stats["unknown"] += 1
            return
        if message.get_srcSystem() == SYSTEM_ID and message.get_srcComponent() == COMPONENT_ID:
            self.stats["ignored"] += 1  # our own packet, echoed back by a bridge or broadcast
            return
        self.stats["packets"] += 1
        peers = link.peers
        if address in peers or len(peers) < _MAX_PEERS:
            peers[address] = now
        target_system = getattr(message, "target_system", 0)
        target_component = getattr(message, "target_component", 0)
        handler = self._handlers.get(msgid)
        if handler is None or target_system not in (0, SYSTEM_ID) or target_component not in (0, COMPONENT_ID):
            self.stats["ignored"] += 1
            return
        try:
            handler(link, message, address)
        except Exception:  # a well-formed packet with hostile contents must not stop the vehicle
            self.stats["errors"] += 1
            if msgid not in self._failed_handlers:
                self._failed_handlers.add(msgid)
                _log.exception("MAVLink %s handler failed on %s", message.get_type(), message)

    # ---- sending ------------------------------------------------------------------------------

    def _frame(self, link: _Link, msgid: int, crc_extra: bytes, payload: bytes) -> bytes:
        """A MAVLink 2 packet from this vehicle; the same framing pymavlink's pack() produces."""
        payload = payload.rstrip(b"\0") or b"\0"  # MAVLink 2 drops trailing zeros, keeps one byte
        mav = link.mav
        signing = mav.signing
        packet = _HEADER.pack(
            mavlink.PROTOCOL_MARKER_V2, len(payload), mavlink.MAVLINK_IFLAG_SIGNED if signing.sign_outgoing else 0,
            0, mav.seq, SYSTEM_ID, COMPONENT_ID, msgid & 0xFFFF, msgid >> 16,
        ) + payload
        mav.seq = (mav.seq + 1) & 0xFF
        packet += _crc16(crc_extra, _crc16(packet[1:], 0xFFFF)).to_bytes(2, "little")
        if signing.sign_outgoing:
            packet += bytes((signing.link_id,)) + signing.timestamp.to_bytes(8, "little")[:6]
            packet += hashlib.sha256(signing.secret_key + packet).digest()[:6]
            signing.timestamp += 1
        return packet

    def _pack(self, link: _Link, message) -> bytes:
        """Frame a pymavlink message object (the replies, which are rare enough for it)."""
        packet = message.pack(link.mav)
        link.mav.seq = (link.mav.seq + 1) & 0xFF
        return packet

    def _send_to(self, link: _Link, packet: bytes, address) -> None:
        try:
            link.sock.sendto(packet, address)
        except OSError:  # nobody listening, buffer full, network down: telemetry is best effort
            self.stats["send_errors"] += 1

    def _broadcast(self, link: _Link, packet: bytes) -> None:
        for address in link.peers:
            self._send_to(link, packet, address)

    def _reply(self, link: _Link, message, address) -> None:
        self._send_to(link, self._pack(link, message), address)

    def _send_due(self, now: int) -> None:
        if now >= self._housekeeping_due:
            self._forget_silent_peers(now)
            self._housekeeping_due = now + _HOUSEKEEPING_US
        next_due = self._housekeeping_due
        payloads = {}  # built once per tick, framed per link
        for link in self._links:
            for stream in link.streams:
                if stream.due <= now:
                    stream.due += stream.interval
                    if stream.due <= now:
                        stream.due = now + stream.interval
                    if link.peers:
                        msgid = stream.msgid
                        if msgid in payloads:
                            payload = payloads[msgid]
                        else:
                            payload = payloads[msgid] = self._build(stream.build)
                        if payload is not None:
                            self._broadcast(link, self._frame(link, msgid, stream.crc_extra, payload))
                if stream.due < next_due:
                    next_due = stream.due
        self._next_due = next_due

    def _build(self, build) -> bytes | None:
        try:
            return build()
        except (ValueError, OverflowError, struct.error):  # a NaN or runaway state must not kill the link
            self.stats["errors"] += 1
            return None

    def _forget_silent_peers(self, now: int) -> None:
        for link in self._links:
            silent = [
                address for address, heard in link.peers.items()
                if address != link.default_peer and now - heard > PEER_TIMEOUT_US
            ]
            for address in silent:
                del link.peers[address]

    def _drain_status_messages(self) -> None:
        messages = self._commander.messages
        pending = messages[:]
        messages.clear()
        for status in pending:
            self._statustext(status.severity, status.text)

    def _statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT to every peer of every link; long texts go in MAVLink 2 chunks."""
        data = text.encode("ascii", "replace")
        if len(data) <= _MAX_STATUSTEXT:
            chunks, chunk_id = [data], 0
        else:
            self._statustext_id = self._statustext_id % 0xFFFF + 1
            chunk_id = self._statustext_id
            chunks = [data[i:i + _MAX_STATUSTEXT] for i in range(0, len(data), _MAX_STATUSTEXT)]
            if len(chunks[-1]) == _MAX_STATUSTEXT:
                chunks.append(b"")  # a receiver knows the text is complete when a chunk has a NUL
        for link in self._links:
            if link.peers:
                for sequence, chunk in enumerate(chunks):
                    message = link.mav.statustext_encode(severity, chunk, chunk_id, sequence)
                    self._broadcast(link, self._pack(link, message))

    def _warn_once(self, text: str) -> None:
        if text not in self._warned:
            self._warned.add(text)
            self._statustext(mavlink.MAV_SEVERITY_WARNING, text)

    def _send_now(self, link: _Link, msgid: int, payload: bytes, address) -> None:
        self._send_to(link, self._frame(link, msgid, self._crc_extras[msgid], payload), address)

    # ---- telemetry payloads -------------------------------------------------------------------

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
            self._dialect.custom_mode(mode.value), mavlink.MAV_TYPE_QUADROTOR, self._dialect.autopilots[0], base_mode,
            status, 3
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
        return _AUTOPILOT_VERSION.unpacker.pack(
            personality.capabilities, _UID, personality.flight_sw_version, 0, 0, 0, 0, 0, *no_version_hashes
        )

    # ---- message handlers ---------------------------------------------------------------------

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
                param = parameters.by_name(_param_name(message.param_id))
        except ParameterError:
            self.stats["ignored"] += 1  # like PX4: an unknown parameter gets no answer
            return
        self._reply(link, self._param_value(link, param, parameters.index_of(param.name)), address)

    def _on_param_set(self, link, message, address) -> None:
        parameters = self._parameters
        name = _param_name(message.param_id)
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
            parameters.set(name, self._decode_param(message.param_value, param.param_type))
        except ParameterError as refusal:
            self._statustext(mavlink.MAV_SEVERITY_WARNING, str(refusal))
        # Success or refusal, the echo tells the client the value now in force.
        self._reply(link, self._param_value(link, param, parameters.index_of(name)), address)

    def _param_value(self, link, param, index: int):
        return link.mav.param_value_encode(
            param.name.encode("ascii"), self._encode_param(param.value, param.param_type),
            param.param_type, len(self._parameters), index,
        )

    def _encode_param(self, value: float, param_type: int) -> float:
        fmt = _BYTEWISE_FORMATS.get(param_type)
        if fmt is None or not self._personality.params_bytewise:
            return value
        return _FLOAT.unpack(struct.pack(fmt, int(value)).ljust(4, b"\0"))[0]

    def _decode_param(self, value: float, param_type: int) -> float:
        fmt = _BYTEWISE_FORMATS.get(param_type)
        if fmt is None or not self._personality.params_bytewise:
            return value
        return float(struct.unpack_from(fmt, _FLOAT.pack(value))[0])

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
        mask = message.type_mask
        if mask & 0b111:
            self.stats["ignored"] += 1
            self._warn_once("Offboard: position setpoints only; ignored")
            return
        yaw = None if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE else message.yaw
        if not self._commander.offboard_setpoint((message.x, message.y, message.z), yaw):
            self.stats["ignored"] += 1
        elif self.setpoint_stamp_listener is not None:
            self.setpoint_stamp_listener(message.time_boot_ms)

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
            amsl = self._dialect.takeoff_altitude_amsl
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
        if msgid == _AUTOPILOT_VERSION.id:
            self._send_now(link, msgid, self._autopilot_version_payload, address)
            return Result.ACCEPTED
        if msgid == _HOME_POSITION.id:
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
        self._send_now(link, _AUTOPILOT_VERSION.id, self._autopilot_version_payload, address)
        return Result.ACCEPTED

    def _cmd_get_home(self, link, address, params, frame) -> Result:
        return self._send_home(link, address)

    def _send_home(self, link, address) -> Result:
        payload = self._build(self._home_position_on_request)
        if payload is None:
            return Result.TEMPORARILY_REJECTED
        self._send_now(link, _HOME_POSITION.id, payload, address)
        return Result.ACCEPTED

    def _cmd_set_interval(self, link, address, params, frame) -> Result:
        msgid, interval = whole_number(params[0]), params[1]
        stream = link.stream_by_id.get(msgid)
        if stream is None or not math.isfinite(interval):
            return Result.DENIED
        if interval == -1:
            stream.interval = stream.due = _DISABLED
            return Result.ACCEPTED
        if interval == 0:
            interval = DEFAULT_STREAM_INTERVALS_US[msgid]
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
        """DO_SET_MODE param1..3, as the dialect encodes them."""
        return self._flight_modes.get(self._dialect.mode_from_set_mode(params[:3]))

    def _mode_from_custom(self, base_mode: int, custom_mode: int) -> FlightMode | None:
        """SET_MODE: custom_mode as it appears in HEARTBEAT."""
        if not base_mode & _CUSTOM:
            return None
        return self._flight_modes.get(self._dialect.mode_name(custom_mode))


def _radio_status_only(mav, msgid: int) -> bool:
    """With signing on, the one unsigned message still accepted (a radio's link report)."""
    return msgid == mavlink.MAVLINK_MSG_ID_RADIO_STATUS
