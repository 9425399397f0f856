"""The SITL's MAVLink 2 endpoint: what a MAVLink program sees of the simulated vehicle.

It speaks as sysid 1 / compid 1 in one of its personalities (sitl/personality.py), PX4 (the
default) or ArduCopter, and with the modules it is made of is the only part of the SITL that
knows MAVLink numbers: this one owns the sockets, peers, dispatch and sending;
`endpoint_streams` the telemetry streams and their payloads, `endpoint_handlers` what each
message and command does, `endpoint_params` the parameter encoding and `endpoint_framing` the
packets and their signing. What it answers and streams is listed in docs/sitl-model.md
(Connecting to it, What it models).

Each link is one UDP socket with its own pymavlink parser, sequence numbers, stream rates and
peers. Telemetry goes to every peer of a link; replies go to whoever asked. `service()` runs
once per simulated autopilot tick, often tens of thousands of times per wall second, so a call
with nothing due costs one select() and two comparisons.
"""

from __future__ import annotations

import logging
import select
import socket
import struct
from dataclasses import dataclass
from types import MethodType

from pymavlink.dialects.v20 import common as mavlink

from ilc_companion.link import lockstep
from ilc_companion.link.datagrams import DatagramDecoder

from .endpoint_framing import COMPONENT_ID, SYSTEM_ID, crc_extra, frame, pack, sign
from .endpoint_handlers import Handlers
from .endpoint_streams import AUTOPILOT_VERSION, DEFAULT_STREAM_INTERVALS_US, DISABLED, STREAMS, Telemetry
from .personality import PERSONALITIES

__all__ = ["COMPONENT_ID", "DEFAULT_STREAM_INTERVALS_US", "SYSTEM_ID", "LinkSpec", "MavlinkEndpoint"]

_log = logging.getLogger(__name__)

PEER_TIMEOUT_US = 10_000_000  # a peer silent this long (simulated) stops getting telemetry
MAX_PEERS = 16  # per link: spoofed source addresses must not grow the fan-out without bound
_MAX_DATAGRAMS = 256  # per link and service() call, so a flood cannot stall the simulation
_HOUSEKEEPING_US = 1_000_000
_MAX_STATUSTEXT = mavlink.MAVLink_statustext_message.array_lengths[1]  # 50 characters a chunk
_NAMED_VALUE_INT = mavlink.MAVLink_named_value_int_message  # its unpacker is the wire-order struct


@dataclass
class LinkSpec:
    name: str  # "api" or "gcs"
    bind: tuple[str, int]  # local UDP address to bind (port 0 = ephemeral)
    default_peer: tuple[str, int] | None  # where to send before anyone talks to us
    # message id -> the interval (us) this link starts with, where not the stream's default (DISABLED: off)
    intervals_us: dict[int, float] | None = None


class _Stream:
    __slots__ = ("msgid", "crc_extra", "build", "interval", "due", "phase")

    def __init__(self, msgid: int, crc_extra: bytes, build, interval: float, phase: int = 0):
        self.msgid = msgid
        self.crc_extra = crc_extra
        self.build = build
        self.interval = interval
        self.phase = phase  # us after the start of a new rate that the stream is first sent
        self.due = DISABLED if interval == DISABLED else phase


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
        self.signed = mav.signing.secret_key is not None  # only signed packets count, but a radio's
        # What SET_MESSAGE_INTERVAL's "default" (0) brings back on this link.
        self.default_intervals = {**DEFAULT_STREAM_INTERVALS_US, **(spec.intervals_us or {})}
        self.decoder = DatagramDecoder(mavlink, mav)


class MavlinkEndpoint(Telemetry, Handlers):
    """MAVLink 2 on UDP for one simulated vehicle; call `service()` once per simulated tick."""

    def __init__(self, sim, links: list[LinkSpec], signing_key: bytes | None = None):
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("a MAVLink 2 signing key is 32 bytes")
        self._sim = sim
        self._commander = sim.commander
        self.setpoint_stamp_listener = None  # called with time_boot_ms of every accepted local setpoint
        self.lockstep_grant_listener = None  # called with (link, address, message) of every LOCKSTEP grant
        self._parameters = sim.parameters
        self._personality = PERSONALITIES[sim.personality]
        self._autopilot_profile = self._personality.autopilot_profile
        self._now = sim.time_us
        self.stats = {"packets": 0, "bad": 0, "unknown": 0, "ignored": 0, "errors": 0, "send_errors": 0}
        self._warned: set[str] = set()
        self._failed_handlers: set[int] = set()
        self._statustext_id = 0
        self._rx = bytearray(65536)
        self._rx_view = memoryview(self._rx)
        self._builders = {spec.message.id: MethodType(spec.build, self) for spec in STREAMS}
        self._crc_extras = {msgid: crc_extra(msgid) for msgid in (*self._builders, AUTOPILOT_VERSION.id,
                                                                  _NAMED_VALUE_INT.id)}
        self._autopilot_version_payload = self._autopilot_version()
        self._setup_handlers()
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
        # Exact lockstep: what is sent while the vehicle steps towards a grant, held per peer until
        # it stands (ilc_companion/link/lockstep.py); None while everything goes out at once.
        self._held: dict[tuple[_Link, tuple], list[bytes]] | None = None

    # ---- public -------------------------------------------------------------------------------

    def service(self) -> None:
        """Handle every pending datagram, then send whatever is due at the simulated time."""
        self.receive()
        self.transmit()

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

    def transmit(self) -> None:
        """Send whatever is due at the simulated time, reading nothing (exact lockstep reads only
        where the vehicle stands still, so every message is handled at a known tick)."""
        self._now = self._sim.time_us
        if self._commander.messages:
            self._drain_status_messages()
        if self._now >= self._next_due:
            self._send_due(self._now)

    def wait_for_input(self, timeout: float, spinner: lockstep.Spinner | None = None) -> None:
        """Wait up to `timeout` wall s for a datagram (polling first, as `spinner` says, then
        blocking), then handle every pending one."""
        polled = spinner is not None and spinner.poll(self._input_pending)
        if polled or select.select(self._sockets, (), (), timeout)[0]:
            self.receive()

    def _input_pending(self) -> bool:
        return bool(select.select(self._sockets, (), (), 0)[0])

    def announce(self) -> None:
        """The heartbeat again, to every peer, at the time the vehicle stands at: how a vehicle that
        waits for its companion's first grant is found by one that started after it."""
        payload = self._build(self._builders[mavlink.MAVLINK_MSG_ID_HEARTBEAT])
        if payload is not None:
            for link in self._links:
                self._broadcast(link, frame(link.mav, mavlink.MAVLINK_MSG_ID_HEARTBEAT,
                                            self._crc_extras[mavlink.MAVLINK_MSG_ID_HEARTBEAT], payload))
        # And where it stands, as a lockstep answer: a companion that does not grant time learns why
        # nothing moves (the vehicle waits for grants) instead of waiting for positions that never come.
        ms = self._sim.time_us // 1000
        for link in self._links:
            self._broadcast(link, pack(link.mav, link.mav.named_value_int_encode(ms & 0xFFFFFFFF, lockstep.NAME, ms)))

    def warn_once(self, text: str) -> None:
        """A warning to every peer, the first time it is given."""
        self._warn_once(text)

    def lockstep_reached(self, link: _Link, address) -> None:
        """Tell the companion that granted time the tick the vehicle stands at: after its telemetry,
        at the end of that telemetry's last datagram, before anything is sent to anyone else (a
        ground station's share goes while the companion takes its turn)."""
        ms = self._sim.time_us // 1000
        payload = _NAMED_VALUE_INT.unpacker.pack(ms & 0xFFFFFFFF, ms, lockstep.NAME)  # framed by hand: once a grant
        held = self._held.pop((link, address), []) if self._held is not None else []
        held.append(frame(link.mav, _NAMED_VALUE_INT.id, self._crc_extras[_NAMED_VALUE_INT.id], payload))
        for datagram in lockstep.datagrams(held):
            self._send_to(link, datagram, address, hold=False)
        self.send_held()

    def hold_outgoing(self, hold: bool) -> None:
        """Exact lockstep: from now on hold what is sent (telemetry, replies) until `send_held`, or
        send what is held and hold nothing more."""
        if not hold:
            self.send_held()
        self._held = {} if hold else None

    def send_held(self) -> None:
        """Send what is held, to each peer in the order it was sent, coalesced into datagrams."""
        held = self._held
        if held:
            self._held = {}
            for (link, address), packets in held.items():
                for datagram in lockstep.datagrams(packets):
                    self._send_to(link, datagram, address, hold=False)

    def sockets(self) -> list[socket.socket]:
        return list(self._sockets)

    def bound_ports(self) -> dict[str, int]:
        return {link.name: link.sock.getsockname()[1] for link in self._links}

    def close(self) -> None:
        self.send_held()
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
            spec = LinkSpec(spec.name, spec.bind, (socket.gethostbyname(host), port), spec.intervals_us)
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
            sign(mav, signing_key, link_id)
        # ArduPilot streams nothing but its heartbeat until a client asks (its SRn_/MAVn_ rates
        # are 0 on a port no ground station configured).
        when_asked = self._personality.streams_when_asked
        streams = []
        starting = spec.intervals_us or {}
        for stream in STREAMS:
            msgid = stream.message.id
            interval = starting.get(msgid, stream.interval_us) if stream.unasked or not when_asked else DISABLED
            streams.append(_Stream(msgid, self._crc_extras[msgid], self._builders[msgid], interval, stream.phase_us))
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
        messages = link.decoder.decode(data)  # whole packets, the common case: at once
        if messages is not None:
            for message in messages:
                self._dispatch(link, message, address, now)
            return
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
        if message._signed or not link.signed:
            # Signing lets a radio's RADIO_STATUS through unsigned: anyone can send one, so on a
            # signed link it neither makes its sender a peer nor keeps one alive.
            self._heard_peer(link, address, now)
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

    def _heard_peer(self, link: _Link, address, now: int) -> None:
        """`address` is a peer, heard at `now`. A full table forgets the peer heard from longest ago
        (never the default peer): a newcomer is not shut out by ones that went quiet."""
        peers = link.peers
        if address not in peers and len(peers) >= MAX_PEERS:
            stalest = min((heard, peer) for peer, heard in peers.items() if peer != link.default_peer)[1]
            del peers[stalest]
        peers[address] = now

    # ---- sending ------------------------------------------------------------------------------

    def _send_to(self, link: _Link, packet: bytes, address, hold: bool = True) -> None:
        if hold and self._held is not None:
            self._held.setdefault((link, address), []).append(packet)
            return
        try:
            link.sock.sendto(packet, address)
        except OSError:  # nobody listening, buffer full, network down: telemetry is best effort
            self.stats["send_errors"] += 1

    def _broadcast(self, link: _Link, packet: bytes) -> None:
        for address in link.peers:
            self._send_to(link, packet, address)

    def _reply(self, link: _Link, message, address) -> None:
        self._send_to(link, pack(link.mav, message), address)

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
                            self._broadcast(link, frame(link.mav, msgid, stream.crc_extra, payload))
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
                    self._broadcast(link, pack(link.mav, message))

    def _warn_once(self, text: str) -> None:
        if text not in self._warned:
            self._warned.add(text)
            self._statustext(mavlink.MAV_SEVERITY_WARNING, text)

    def _send_now(self, link: _Link, msgid: int, payload: bytes, address) -> None:
        self._send_to(link, frame(link.mav, msgid, self._crc_extras[msgid], payload), address)
