"""pymavlink backend: PX4 (offboard) and ArduPilot (GUIDED), and the bundled SITL."""

from __future__ import annotations

import contextlib
import logging
import math
import select
import socket
import threading
import time
from collections import deque
from typing import Callable

import numpy as np

from . import autopilots, framing, lockstep
from .base import VehicleLink
from .errors import LinkError
from .log_download import LogDownload, LogProtocol
from .status import Sample, SetpointEcho
from .connection import Connection
from .datagrams import DatagramDecoder
from .mavlink2 import mavlink, mavutil
from .signing import verify_signature_before_timestamp


def _pymavlink_says(*parts, **_) -> None:
    """pymavlink prints its connection chatter ("Connection refused sleeping") to stdout, where a
    script reading `fly --json` expects only JSON: it goes to a logger instead (off by default)."""
    logging.getLogger("pymavlink").info(" ".join(str(p) for p in parts))


mavutil.print = _pymavlink_says  # shadows the builtin in that one module only

PAUSE_DETECTED = 0.008  # s a select() may overshoot before this process counts as having been paused
COMPANION_SYSID = 255  # as a ground station; the autopilot is addressed by what its heartbeat says
COMPANION_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
# SET_POSITION_TARGET_LOCAL_NED type_mask bits of what is not sent.
IGNORE_VELOCITY = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
                   | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
IGNORE_ACCELERATION = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
                       | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
IGNORE_YAW_RATE = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
POSITION_AND_YAW = IGNORE_VELOCITY | IGNORE_ACCELERATION | IGNORE_YAW_RATE  # 0x09F8: the seed's setpoint

# The two messages sent at every grant, framed by hand (framing.py): fields in wire order.
_SETPOINT = mavlink.MAVLink_set_position_target_local_ned_message
_SETPOINT_EXTRA = bytes((_SETPOINT.crc_extra,))
_NAMED_VALUE_INT = mavlink.MAVLink_named_value_int_message
_NAMED_VALUE_INT_EXTRA = bytes((_NAMED_VALUE_INT.crc_extra,))

_LANDED = {1: "on_ground", 2: "in_air", 3: "takeoff", 4: "landing"}
# What the companion needs from the vehicle, asked for on connect (Hz of the vehicle's clock): a
# real autopilot streams what its configuration says; its autopilot profile may add messages of its own.
TELEMETRY_HZ = {
    "LOCAL_POSITION_NED": 50.0, "ATTITUDE": 50.0, "SYS_STATUS": 2.0, "EXTENDED_SYS_STATE": 5.0,
    "GLOBAL_POSITION_INT": 5.0, "HOME_POSITION": 0.5, "DISTANCE_SENSOR": 10.0,
}
# Under exact lockstep every message the SITL sends costs the companion's turn: the ones it streams
# unasked and the companion never reads are turned off there (a real vehicle's are left as they are).
UNREAD_IN_LOCKSTEP = ("ATTITUDE_QUATERNION", "GPS_RAW_INT", "BATTERY_STATUS", "SYSTEM_TIME")
# Wall s of telemetry whose stamps move, with no lockstep answer ever, after which the vehicle runs
# on its own clock: not a SITL in exact lockstep.
NOT_IN_LOCKSTEP_AFTER = 1.0
TELEMETRY_REASK = 0.4  # s (link clock) without a position report, while other messages come, before asking again
RETRYABLE = (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_FAILED)  # "not yet": ask again

_RESULTS = {0: "accepted", 1: "temporarily rejected", 2: "denied", 3: "unsupported", 4: "failed", 5: "in progress",
            6: "cancelled"}


# Bytes of socket buffer asked for while the vehicle's log downloads (the system may give less).
DOWNLOAD_BUFFER = 8 * 1024 * 1024


class _Outbox:
    """Where pymavlink writes the packets it packs, under exact lockstep: they are held and go out
    together, in the order written, when the link grants time or waits (`flush`). The vehicle reads
    its links only where it stands, so a setpoint sent just before the grant is handled at the
    same tick as before; one datagram instead of several costs both ends a system call and a
    wake-up less for each packet."""

    def __init__(self, connection):
        self._connection = connection
        self._packets: list[bytes] = []

    def write(self, packet) -> None:
        self._packets.append(bytes(packet))

    def flush(self) -> None:
        packets = self._packets
        if not packets:
            return
        self._packets = []
        for datagram in lockstep.datagrams(packets):
            self._connection.write(datagram)


class CommandUnanswered(LinkError):
    """A command the vehicle never acknowledged (it may not have heard it)."""


class PymavlinkLink(VehicleLink):
    backend = "pymavlink"
    command_timeout = 1.0  # s to wait for a COMMAND_ACK before sending again
    command_attempts = 3
    keepalive_period = 0.1  # vehicle s: the longest the setpoint stream may pause (PX4 wants >= 2 Hz)

    # Wall s without a lockstep answer after which the vehicle counts as gone. It steps a few ms of
    # its time per grant, but a loaded machine can deschedule it for seconds (CI saw 5 s); while it
    # stands its time stands too, so waiting long costs nothing but the wait.
    lockstep_patience = 30.0
    waits_for_grants = False  # a vehicle in exact lockstep said where it stands, to a link that grants nothing
    # Exact lockstep: called, when set, while the link waits for the vehicle to reach a grant and
    # nothing has come in, to do a little of what can wait for it (the flight's recording); True
    # if it did some (then the link looks at its socket and calls it again), False if none is left.
    while_waiting: Callable[[], bool] | None = None

    def __init__(self, connection: Connection, signing_key: bytes | None = None, exact_lockstep: bool = False):
        super().__init__(lockstep=exact_lockstep)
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
        self._decoder = DatagramDecoder(mavlink, self._conn.mav)
        self._outbox = None
        self._spinner = lockstep.Spinner()  # exact lockstep: the vehicle's answer, polled for before blocking
        if exact_lockstep:  # what is sent waits for the grant (or a wait) to go out with it
            self._outbox = self._conn.mav.file = _Outbox(self._conn)
        self._target = (1, 1)
        # (system, component, address) of the first autopilot heartbeat: the vehicle connected to,
        # the only sender whose lockstep answers move the clock.
        self._vehicle: tuple | None = None
        self._arm_unanswered = False  # the companion sent ARM and has heard no answer yet
        self._udp = isinstance(self._conn, mavutil.mavudp)
        self._inbox: deque = deque()  # (message, sender's address) of a UDP datagram not handled yet
        self._tail_from = None  # the address whose bytes the parser holds between two datagrams
        self._acks: dict[int, int] = {}
        self._log_listener: Callable | None = None  # a log download's: every LOG_ENTRY and LOG_DATA
        self._heard: dict[str, float] = {}  # message type -> when (link clock) it last came from the vehicle
        self.telemetry_refused: dict[str, bool] = {}
        self._telemetry_asked = 0.0
        self._last_heartbeat_sent = -math.inf
        self._setpoint: tuple[float, float, float, float] | None = None
        self._setpoint_sent = 0.0  # wall s (the keepalive thread's); vehicle ms under exact lockstep
        self._send_lock = threading.RLock()  # pymavlink's sequence numbers are not thread-safe
        self._stopping = threading.Event()
        self._sender = threading.Thread(target=self._keep_alive, name="mavlink-keepalive", daemon=True)
        if not self.lockstep:  # in lockstep the vehicle's time waits for this link: it keeps the stream itself
            self._sender.start()

    # -- connection -----------------------------------------------------------------------------
    def connect(self, timeout: float) -> None:
        if self.status.heartbeats:
            return
        self.wait_for(lambda: self.status.heartbeats > 0, timeout, f"a heartbeat on {self.connection}",
                      "is the vehicle powered and the connection string right? (see --connect)")
        self.request_telemetry()

    def request_telemetry(self, wait_for_answers: bool = True) -> None:
        """Ask for every message the companion needs at its rate (MAV_CMD_SET_MESSAGE_INTERVAL),
        and for the autopilot profile's stream groups that carry them too (REQUEST_DATA_STREAM, on ArduPilot),
        which firmware that ignores message intervals still honours. A refusal is noted, not
        fatal: whether the messages come is what counts, and `wait_position` checks that."""
        wanted = {**TELEMETRY_HZ, **self.autopilot_profile.extra_telemetry_hz}
        if self.lockstep:
            wanted.update(dict.fromkeys(UNREAD_IN_LOCKSTEP, 0.0))
        for name, hz in wanted.items():
            msgid = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
            params = (msgid, 1e6 / hz if hz else -1)  # an interval of -1 turns a message off
            if wait_for_answers:
                try:
                    result = self._command_result(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, *params,
                                                  what=f"the {name} rate", attempts=1)
                except CommandUnanswered:
                    result = None  # unanswered: REQUEST_DATA_STREAM below, and wait_position tells
                self.telemetry_refused[name] = result not in (mavlink.MAV_RESULT_ACCEPTED, None)
            else:
                self._send_command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, *params)
        with self._send_lock:
            for stream, hz in self.autopilot_profile.stream_groups.items():
                self._conn.mav.request_data_stream_send(self._target[0], self._target[1], stream, hz, 1)
        self._telemetry_asked = self.now()

    def wait_position(self, timeout: float) -> None:
        """Wait for the first position report, asking again every second; when none comes, say
        which of the vehicle's settings or states keeps it from sending one."""
        deadline = self.now() + timeout
        while self.last_sample is None:
            if self.waits_for_grants:
                raise LinkError(f"{self.connection} is a bundled SITL in exact lockstep: its time stands until it is "
                                f"granted some, so it sends no position; fly it with --exact-lockstep (or start it "
                                f"without --exact-lockstep)")
            if self.now() >= deadline:
                raise LinkError(f"timed out after {timeout:.0f} s waiting for a position estimate "
                                f"(LOCAL_POSITION_NED): "
                                + self.autopilot_profile.why_no_position(self._heard, self.status.ekf_flags,
                                                               self.telemetry_refused))
            if self.now() - self._telemetry_asked >= 1.0:
                self.request_telemetry(wait_for_answers=False)
            self.pump(0.05)
            self.check_alive()

    def local_port(self) -> int:
        """The UDP port this end listens on (for udpin connections)."""
        return self._conn.port.getsockname()[1]

    def close(self) -> None:
        self._stopping.set()
        if self._sender.is_alive():
            self._sender.join(timeout=1.0)
        if self.lockstep and self._heard:
            try:  # the vehicle goes on without this companion, as a real one would
                self._send_lockstep(round(self.clock.now() * 1000), lockstep.RELEASE)
            except OSError:
                pass
        try:
            self._flush()  # the lockstep RELEASE too
        except OSError:
            pass
        self.stop_tlog()
        try:
            self._conn.close()
        except OSError:
            pass

    def pump(self, timeout: float = 0.0) -> list[Sample]:
        if self.lockstep and self._heard:  # once the vehicle is heard it has an address to grant to
            return self.pump_until(self.clock.now() + timeout)
        self._flush()
        samples: list[Sample] = []
        deadline = time.monotonic() + timeout
        while True:
            msg, sender = self._receive()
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
            self._take(msg, sender, samples)

    def _receive(self) -> tuple:
        """(the next message, the address of the datagram it came in), or (None, None).

        pymavlink's UDP reader keeps bytes from one datagram to the next and does not say who sent
        them, so a stranger's datagram could end in a message that seems to come from the vehicle.
        Here each datagram is parsed whole; a message that began in another sender's datagram has
        no address (None, as every message off UDP)."""
        if not self._udp:
            msg = self._conn.recv_msg()
            if msg is not None and msg.get_type() != "BAD_DATA":
                self._tlog_write(msg.get_msgbuf())
            return msg, None
        if self._inbox:
            return self._inbox.popleft()
        conn = self._conn
        try:
            data, sender = conn.port.recvfrom(65535)
        except (BlockingIOError, ConnectionRefusedError):  # nothing pending; an ICMP error of a send
            return None, None
        if conn.udp_server:  # what pymavlink's own reader keeps: where to send
            conn.clients.add(sender)
            conn.clients_last_alive[sender] = time.time()
        elif conn.broadcast:
            conn.last_address = sender
        if conn.first_byte:
            conn.auto_mavlink_version(data)
        # pymavlink's bookkeeping of what it parsed (post_message: its per-system message table,
        # its packet-loss count) is not kept: the link keeps its own (_handle), and nothing reads
        # pymavlink's.
        messages = self._decoder.decode(data)  # whole packets, the common case: at once
        if messages is None:
            mav = conn.mav
            spliced = mav.buf_len() > 0 and self._tail_from != sender
            messages = [message for message in mav.parse_buffer(data) or () if message.get_type() != "BAD_DATA"]
            self._tail_from = sender if mav.buf_len() > 0 else None
            if spliced:  # they follow a packet begun in another sender's datagram
                sender = None
        if messages:
            if self._tlog.recording:  # when it came: a .tlog opened meanwhile misses what the inbox holds
                self._tlog_write(*(message.get_msgbuf() for message in messages))
            self._inbox.extend((message, sender) for message in messages)
        return self._inbox.popleft() if self._inbox else (None, None)

    def _take(self, msg, sender, samples: list[Sample]) -> None:
        """Handle one message: a position report joins `samples`; any other is the moment to notice
        that the position stream stopped."""
        sample = self._handle(msg, sender)
        if sample is not None:
            samples.append(sample)
        else:
            self._reask_if_positions_stopped()

    def _reask_if_positions_stopped(self) -> None:
        """The position stream stopped while the vehicle lives (a reboot of its MAVLink, a ground
        station that changed the rates): ask again before anyone calls it a stall."""
        if (self.last_sample is not None
                and self.now() - max(self._heard.get("LOCAL_POSITION_NED", 0.0), self._telemetry_asked)
                > TELEMETRY_REASK):
            self.request_telemetry(wait_for_answers=False)

    def pump_until(self, vehicle_time: float) -> list[Sample]:
        """Exact lockstep: let the vehicle run to `vehicle_time` (at least one tick) and handle
        everything it sent on the way; the stream's keepalive and the companion's heartbeat go out
        on the vehicle's clock, so the run does not depend on this machine's speed."""
        samples: list[Sample] = []
        target = max(math.ceil(vehicle_time * 1000 - 1e-6), round(self.clock.now() * 1000) + 1)
        while True:
            now_ms = round(self.clock.now() * 1000)
            if now_ms >= target:
                return samples
            grant = min(target, now_ms + lockstep.MAX_GRANT_AHEAD_MS)  # more the vehicle refuses
            with self._send_lock:
                if now_ms - self._last_heartbeat_sent >= 1000 or not self._last_heartbeat_sent:
                    self._last_heartbeat_sent = now_ms
                    self._send_heartbeat()
                if self._setpoint is not None:
                    keepalive = round(self.keepalive_period * 1000)
                    if now_ms - self._setpoint_sent >= keepalive:
                        self._transmit_setpoint()
                    grant = min(grant, self._setpoint_sent + keepalive)
                self._send_grant(now_ms, grant)
            samples += self._receive_until(now_ms, grant)

    def _send_grant(self, now_ms: int, grant_ms: int) -> None:
        self._send_lockstep(now_ms, grant_ms)
        self._flush()  # with what was sent since the last grant, before it

    def _send_lockstep(self, now_ms: int, value: int) -> None:
        self._send_framed(_NAMED_VALUE_INT.id, _NAMED_VALUE_INT_EXTRA,
                          _NAMED_VALUE_INT.unpacker.pack(now_ms & 0xFFFFFFFF, value, lockstep.NAME))

    def _send_framed(self, msgid: int, crc_extra: bytes, payload: bytes) -> None:
        """Send a packet framed here (what pymavlink's send does with a message object: the file it
        writes to, the next sequence number, signing, the .tlog)."""
        mav = self._conn.mav
        packet = framing.frame(mav, msgid, crc_extra, payload)
        mav.file.write(packet)
        self._tlog_write(packet)

    def _flush(self) -> None:
        """Send what the outbox holds (exact lockstep): before the link waits for anything."""
        if self._outbox is not None:
            self._outbox.flush()

    def _receive_until(self, now_ms: int, grant_ms: int) -> list[Sample]:
        """Handle what the vehicle sends until it says it stands at `grant_ms`, granting the same
        time again while no answer comes (a datagram lost either way: the vehicle answers every grant)."""
        samples: list[Sample] = []
        granted = waited_since = time.monotonic()
        while True:
            msg, sender = self._receive()
            if msg is not None:
                self._take(msg, sender, samples)
            if round(self.clock.now() * 1000) >= grant_ms:
                return samples
            wall = time.monotonic()
            if self.clock.reached is None and wall - waited_since > NOT_IN_LOCKSTEP_AFTER and self.clock.stamps_moved:
                raise LinkError(f"{self.connection} runs on its own clock (its telemetry goes on) and never answered a "
                                f"lockstep grant: it is not a bundled SITL started with --exact-lockstep; fly it "
                                f"without --exact-lockstep")
            if wall - waited_since > self.lockstep_patience:
                raise LinkError(f"the bundled SITL stopped answering the lockstep for "
                                f"{self.lockstep_patience:.0f} s at {self.clock.now():.3f} s of its time: "
                                f"it may have crashed or been stopped; check that it still runs")
            if wall - granted >= lockstep.RESEND_S:
                granted = wall
                with self._send_lock:
                    self._send_grant(now_ms, grant_ms)
            if msg is None and (self.while_waiting is None or not self.while_waiting()):
                if not (self._udp and self._spinner.poll(self._datagram_pending)):
                    self._conn.select(0.01)

    def _datagram_pending(self) -> bool:
        return bool(select.select((self._conn.port,), (), (), 0)[0])

    def _send_heartbeat(self) -> None:
        self._conn.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                      mavlink.MAV_STATE_ACTIVE)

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
                    self._send_heartbeat()
                if self._setpoint is not None and self.clock.valid:
                    # On the wall clock: the vehicle clock stops when telemetry does, the uplink may not.
                    period = self.keepalive_period / self.clock.speed
                    if now_wall - self._setpoint_sent >= period:
                        self._transmit_setpoint()
                    wait = self._setpoint_sent + period - now_wall
            self._stopping.wait(min(max(wait, 0.0005), 0.01))

    # -- commands -------------------------------------------------------------------------------
    def arm(self, timeout: float) -> None:
        before = self.autopilot_profile.mode_before_arming(self.status.mode)
        if before is not None:
            self.set_mode(before)
        deadline = self.now() + timeout
        while True:
            self._arm_unanswered = True
            result = self._command_result(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, what="arming")
            if result in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS):
                break
            if result not in RETRYABLE or self.now() + self.arm_retry >= deadline:
                said = self.status.last_words()
                raise LinkError(f"the vehicle refused arming ({_RESULTS.get(result, result)})"
                                + (f" for {timeout:.0f} s" if result in RETRYABLE else "")
                                + (f": it said '{said}'" if said else "")
                                + "; fix what it reports, or allow it longer with --timeout")
            self.pump_for(self.arm_retry)
        self.wait_for(lambda: self.status.armed_confirmed, 5.0, "the vehicle to report armed",
                      "check its pre-arm messages")

    def _takeoff(self, altitude: float) -> None:
        # Where the vehicle stands now: its home moves when it arms, and the HOME_POSITION saying so
        # may still be on its way.
        ground = self.status.altitude_amsl if self.status.altitude_amsl is not None else self.status.home_amsl
        try:
            self._command(mavlink.MAV_CMD_NAV_TAKEOFF, *self.autopilot_profile.takeoff_params(altitude, ground),
                          what="take-off")
        except LinkError:
            # A try whose answer was lost was taken: the vehicle climbs, and refuses the next one
            # ("already flying"). A take-off is not a command to give twice.
            if self.status.landed not in ("takeoff", "in_air"):
                raise

    def set_mode(self, wanted: str) -> None:
        """Enter the `wanted` mode and wait until the vehicle reports its own name for it."""
        self._command(mavlink.MAV_CMD_DO_SET_MODE, *self.autopilot_profile.set_mode_params(wanted),
                      what=f"mode {wanted}")
        reported = self.autopilot_profile.reported_mode(wanted)
        self.wait_for(lambda: self.status.mode == reported, 3.0, f"the vehicle to report mode {reported}",
                      "it accepted the mode but did not switch; check its messages")

    def start_position_control(self) -> None:
        self.set_mode(self.position_control_mode())

    def hold(self) -> None:
        self.stop_commanding()
        self.set_mode("hold")

    def land(self) -> None:
        self.stop_commanding()
        self.set_mode("land")

    def _send_setpoint(self, position, yaw, velocity, acceleration, yaw_rate) -> None:
        mask = ((IGNORE_VELOCITY if velocity is None else 0) | (IGNORE_ACCELERATION if acceleration is None else 0)
                | (IGNORE_YAW_RATE if yaw_rate is None else 0))
        with self._send_lock:
            self._setpoint = (mask, *position, *(velocity or (0.0,) * 3), *(acceleration or (0.0,) * 3), yaw,
                              yaw_rate or 0.0)
            self._transmit_setpoint()

    def stop_commanding(self) -> None:
        with self._send_lock:
            self._setpoint = None

    def _transmit_setpoint(self) -> None:
        mask, *fields = self._setpoint
        # When it went: on the wall for the keepalive thread, in vehicle ms under exact lockstep.
        self._setpoint_sent = round(self.clock.now() * 1000) if self.lockstep else time.monotonic()
        stamp = self.clock.now() if self.clock.valid else 0.0  # vehicle time: what --lockstep reads
        self._send_framed(_SETPOINT.id, _SETPOINT_EXTRA, _SETPOINT.unpacker.pack(
            int(stamp * 1000) & 0xFFFFFFFF, *fields, mask, self._target[0], self._target[1],
            mavlink.MAV_FRAME_LOCAL_NED))

    # -- the vehicle's own log -------------------------------------------------------------------
    def download_newest_log(self, path_for, stall: float):
        target = self._target

        def send(encode, *fields) -> None:
            with self._send_lock:
                self._conn.mav.send(encode(*target, *fields))

        mav = self._conn.mav
        download = LogDownload(LogProtocol(
            request_list=lambda first, last: send(mav.log_request_list_encode, first, last),
            request_data=lambda log_id, offset, count: send(mav.log_request_data_encode, log_id, offset, count),
            request_end=lambda: send(mav.log_request_end_encode),
            pump=self.pump_for, now=self.now))
        if self._udp:  # a bigger buffer loses fewer packets of a fast autopilot to this slower reader
            with contextlib.suppress(OSError):
                self._conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, DOWNLOAD_BUFFER)
        self._log_listener = download.heard
        try:
            newest = download.newest()
            return download.download(newest, path_for(self.autopilot_profile.log_suffix), stall)
        finally:
            self._log_listener = None

    # -- recording ------------------------------------------------------------------------------
    def _on_send(self, msg, *args) -> None:
        self._tlog_write(msg.get_msgbuf())

    # -- internals ------------------------------------------------------------------------------
    def _handle(self, msg, sender=None) -> Sample | None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return None
        if msg.get_srcSystem() != self._target[0] and self.status.heartbeats:
            return None
        if self._vehicle is not None and None not in (sender, self._vehicle[2]) and sender != self._vehicle[2]:
            # The vehicle's system id from another UDP address: anyone on the network can send that
            # (its armed state, its mode, its words), and only signing keeps them out altogether.
            return None
        self._heard[kind] = self.now()
        if kind == "HEARTBEAT":
            if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID or msg.type in (mavlink.MAV_TYPE_GCS,
                                                                               mavlink.MAV_TYPE_ONBOARD_CONTROLLER):
                return None
            self._target = (msg.get_srcSystem(), msg.get_srcComponent())
            s = self.status
            if not s.heartbeats:
                self._use_autopilot_profile(autopilots.for_autopilot(msg.autopilot))
                self._vehicle = (*self._target, sender)
            self._heard_heartbeat()
            s.heard_heartbeat_armed(bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED))
            s.mode = self.autopilot_profile.mode_name(msg.custom_mode)
        elif kind == "LOCAL_POSITION_NED":
            return self._heard_position(msg.time_boot_ms / 1000.0, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
        elif kind == "ATTITUDE":
            self._heard_attitude(msg.time_boot_ms / 1000.0, np.array([msg.roll, msg.pitch, msg.yaw]))
        elif kind == "NAMED_VALUE_INT" and lockstep.is_lockstep(msg):
            signed = msg._signed or self._conn.mav.signing.secret_key is None
            if signed and self._vehicle == (msg.get_srcSystem(), msg.get_srcComponent(), sender):
                if self.lockstep:
                    self.clock.reach(msg.value / 1000.0)
                else:
                    self.waits_for_grants = True
        elif kind == "COMMAND_ACK":
            if (getattr(msg, "target_system", 0) not in (0, COMPANION_SYSID)
                    or getattr(msg, "target_component", 0) not in (0, COMPANION_COMPID)):
                return None  # another ground station's answer (QGroundControl is system 255 too)
            self._acks[msg.command] = msg.result
            if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and self._arm_unanswered:
                self._arm_unanswered = False  # only the answer to the companion's own ARM says it armed
                if msg.result == mavlink.MAV_RESULT_ACCEPTED:
                    self.status.heard_armed(True, "it accepted arming")
        elif kind == "EXTENDED_SYS_STATE":
            self.status.heard_landed(_LANDED.get(msg.landed_state, "unknown"))
        elif kind == "HOME_POSITION":
            self.status.home_amsl = msg.altitude / 1000.0
        elif kind == "GLOBAL_POSITION_INT":
            self.status.altitude_amsl = msg.alt / 1000.0
            if self.status.home_amsl is None:
                self.status.home_amsl = (msg.alt - msg.relative_alt) / 1000.0
        elif kind == "SYS_STATUS":
            if msg.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_PREARM_CHECK:
                self.status.prearm_ok = bool(msg.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)
        elif kind == "EKF_STATUS_REPORT":
            self.status.ekf_flags = msg.flags
        elif kind == "DISTANCE_SENSOR" and msg.orientation == mavlink.MAV_SENSOR_ROTATION_PITCH_270:
            if msg.min_distance <= msg.current_distance <= msg.max_distance:  # out of range reads max + 1
                self.status.rangefinder = (self.now(), msg.current_distance / 100.0)
        elif kind == "STATUSTEXT":
            self.status.said(msg.text)
        elif kind in ("LOG_ENTRY", "LOG_DATA"):
            if self._log_listener is not None:
                self._log_listener(msg)
        elif kind == "POSITION_TARGET_LOCAL_NED" and msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED:
            self.status.setpoint_echo = SetpointEcho(msg.time_boot_ms / 1000.0,
                                                     uses_velocity=msg.type_mask & IGNORE_VELOCITY != IGNORE_VELOCITY,
                                                     uses_acceleration=msg.type_mask & IGNORE_ACCELERATION
                                                     != IGNORE_ACCELERATION)
        return None

    def _send_command(self, command: int, *params: float) -> None:
        values = list(params) + [0.0] * (7 - len(params))
        with self._send_lock:
            self._conn.mav.command_long_send(self._target[0], self._target[1], command, 0, *values)

    def _command_result(self, command: int, *params: float, what: str, attempts: int | None = None) -> int:
        """Send a COMMAND_LONG until it is answered (`command_attempts` tries); the MAV_RESULT."""
        for _ in range(attempts or self.command_attempts):
            self._acks.pop(command, None)
            self._send_command(command, *params)
            deadline = self.now() + self.command_timeout
            while command not in self._acks and self.now() < deadline:
                self.pump(0.02)
            if command in self._acks:
                return self._acks[command]
        raise CommandUnanswered(f"no answer to {what} after {attempts or self.command_attempts} tries: the link may be "
                                f"one-way (check the connection string and that the vehicle sends to this computer)")

    def _command(self, command: int, *params: float, what: str) -> None:
        result = self._command_result(command, *params, what=what)
        if result not in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS):
            said = self.status.last_words()
            raise LinkError(f"the vehicle refused {what} ({_RESULTS.get(result, result)})"
                            + (f": {said}" if said else ""))
