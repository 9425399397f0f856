"""Property-based fuzz (hypothesis) of the SITL's MAVLink input while the vehicle hovers.

The randomized complement of test_sitl_hostile.py, which floods a SITL process with hand-made
categories of hostile packets. Here everything runs in-process, so every case is checked tick by
tick and a failure shrinks to one minimal datagram.

The rig: a real Simulator (`calm` profile, so "no motion" can have a tight bound) hovering in
OFFBOARD at HOVER, and a MavlinkEndpoint with one api link on localhost UDP. A trusted client
socket streams the hover setpoint over MAVLink every 5 ms tick (the real endpoint path, not
`commander.offboard_setpoint`), so the vehicle never fails over to Hold for lack of setpoints.
A second, hostile socket sends the generated datagrams to the same port.

What is fuzzed, one @given test each:
  1. arbitrary bytes, also starting with the MAVLink 2 / 1 magic (0xFD / 0xFE);
  2. valid frames of dangerous messages (force disarm, land, RTL, take-off, mode changes, a
     far-away setpoint, PARAM_SETs) mutated without recomputing the CRC;
  3. well-formed frames of any message in pymavlink's common dialect, every field drawn from its
     wire type (NaN, inf, extremes, arrays, strings), addressed to some other system;
  4. well-formed frames addressed to us whose values the endpoint and commander are specified to
     refuse: unflyable setpoints (NaN, inf, outside the commander's limits), setpoints in other
     frames or with position ignored, commands with NaN/inf/absurd parameters, unknown commands,
     SET_MODE to modes this vehicle does not have, PARAM_SETs to read-only parameters, of the
     wrong type or out of range;
  5. a signed vehicle (its own rig): unsigned frames of any message, and of the dangerous ones
     addressed to us; frames signed with some other key, from any identity (the trusted
     client's included) with any link id and timestamp; and genuinely signed frames a vehicle
     heard before it restarted, replayed to it after (its signing state restored);
  6. (processes, not hypothesis) strangers during a signed `fly` of its own SITL, one unsigned and
     one signing with a key of its own, sending every common message, the dangerous ones and
     LOCKSTEP grants, releases and answers to the vehicle's port and the companion's: the flight's
     MSE is the one flown without them, every digit.

What is asserted in 1-5, every tick of every case (each case sends its datagrams, then runs 4 ticks):
  - no exception from the simulator or the endpoint, and no handler or telemetry error swallowed
    by the endpoint (stats["errors"] stays 0);
  - the only offboard setpoint the commander accepts is the trusted hover setpoint, exactly once
    a tick (a hostile setpoint obeyed for one tick would not move the vehicle measurably, and a
    hostile datagram corrupting the parser would drop the next trusted one);
  - the vehicle stays armed in OFFBOARD, its true position and its estimate within 0.1 m of HOVER;
  - the trusted client keeps getting HEARTBEAT (reporting OFFBOARD, armed) and LOCAL_POSITION_NED
    (within 0.1 m of HOVER) at their default rates: never longer apart than their intervals;
  - and per case: the parameters are unchanged; every command to us (4) gets exactly one
    COMMAND_ACK and it is not ACCEPTED; nothing misaddressed (3) is answered; a signed vehicle
    (5) sends the hostile socket nothing at all.

Reproducible: derandomized, no example database, no deadline. Nothing is printed unless a case
fails; then hypothesis reports the minimal case with each message decoded (note()).
"""

from __future__ import annotations

import copy
import json
import math
import random
import socket
import struct
import subprocess
import sys
import threading
import time

import pytest
from hypothesis import HealthCheck, given, note, settings
from hypothesis import strategies as st
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from simflight import hovering, run
from sitl_process import PX4_OFFBOARD, TYPE_MASK_POSITION_YAW
from forgery import FAR, FORCE, HOVER, Forger

# The commander's limits are what makes a setpoint "unflyable"; imported so the fuzz follows them.
from sitl.commander import _SETPOINT_LIMIT_DOWN, _SETPOINT_LIMIT_UP, _SETPOINT_LIMIT_XY, FlightMode
from sitl.mavlink_endpoint import COMPONENT_ID, DEFAULT_STREAM_INTERVALS_US, SYSTEM_ID, LinkSpec, MavlinkEndpoint
from sitl.parameters import ParameterStore
from sitl.vehicle import load_vehicle


pytestmark = pytest.mark.sitl  # every test here flies the bundled SITL

TICKS_PER_CASE = 4
MOTION_LIMIT = 0.1  # m
TRUSTED_IDENTITY = (245, 190)  # MAVSDK's default system and component
HOSTILE_IDENTITY = (250, 190)  # the made-up ground station of test_sitl_hostile.Forger
SIGNING_KEY = bytes(range(32))
LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED
NAN, INF = math.nan, math.inf

HEARTBEAT_ID = mavlink.MAVLINK_MSG_ID_HEARTBEAT
POSITION_ID = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MAX_SILENCE_US = {HEARTBEAT_ID: DEFAULT_STREAM_INTERVALS_US[HEARTBEAT_ID],
                  POSITION_ID: DEFAULT_STREAM_INTERVALS_US[POSITION_ID]}

# What the endpoint implements (sitl/endpoint_handlers.py, Handlers._commands). Any other
# command must be answered UNSUPPORTED; should the endpoint learn a new one, the fuzz will show
# it ACCEPTED from random parameters and it needs classifying here.
IMPLEMENTED_COMMANDS = frozenset({
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_REQUEST_MESSAGE,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_GET_HOME_POSITION,
})
STREAM_IDS = frozenset(DEFAULT_STREAM_INTERVALS_US)
REQUESTABLE_IDS = STREAM_IDS | {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mavlink.MAVLINK_MSG_ID_HOME_POSITION}
# PX4 main modes (custom_mode bits 16-23) and AUTO sub modes (bits 24-31) this vehicle has.
PX4_MAIN_MODES = frozenset({1, 3, 4, 6})  # MANUAL, POSCTL, AUTO, OFFBOARD
PX4_MAIN_AUTO = 4
PX4_AUTO_SUB_MODES = frozenset({2, 3, 5, 6})  # TAKEOFF, LOITER, RTL, LAND


def _float32(value: float) -> float:
    return struct.unpack("<f", struct.pack("<f", value))[0]


def _whole(value: float) -> bool:
    return math.isfinite(value) and value == int(value)


HOVER_ON_WIRE = [_float32(v) for v in HOVER]  # what the commander gets from a float32 field


# ---- the rig ----------------------------------------------------------------------------------


def _settled_hover():
    """A simulator hovering in OFFBOARD at HOVER, settled (built once; each rig flies a copy)."""
    sim = hovering(profile="calm", altitude=-HOVER[2])
    run(sim, 6.0, HOVER)
    assert math.dist(sim.physics.position.tolist(), HOVER) < 0.02
    assert sim.commander.mode is FlightMode.OFFBOARD and sim.commander.armed
    return sim


def _signing_timestamp() -> int:
    """MAVLink signing time (10 us since 2015): a new stream must be within a minute of the
    receiver's, and the endpoint's follows wall time."""
    return int((time.time() - 1_420_070_400) * 100_000)


class Station:
    """One UDP socket with a pymavlink packer and parser: the trusted client or the hostile sender."""

    def __init__(self, identity: tuple[int, int], signing_key: bytes | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, *identity)
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = _signing_timestamp()

    @property
    def address(self):
        return self.sock.getsockname()

    def packet(self, message) -> bytes:
        data = message.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return data

    def receive(self) -> list:
        """Every message that arrived, decoded (all of them: the socket must not overflow)."""
        messages = []
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return messages
            messages += [m for m in self.mav.parse_buffer(data) or () if m.get_type() != "BAD_DATA"]

    def close(self) -> None:
        self.sock.close()


class HoverRig:
    """The hovering vehicle, its endpoint, the trusted client and the hostile socket."""

    def __init__(self, signing_key: bytes | None = None):
        self._signing_key = signing_key
        self._settled = _settled_hover()
        self._build()

    def _build(self) -> None:
        self.sim = copy.deepcopy(self._settled)
        self.trusted = Station(TRUSTED_IDENTITY, self._signing_key)
        self.hostile = Station(HOSTILE_IDENTITY)
        self.endpoint = MavlinkEndpoint(
            self.sim, [LinkSpec("api", ("127.0.0.1", 0), self.trusted.address)], signing_key=self._signing_key
        )
        self.vehicle = ("127.0.0.1", self.endpoint.bound_ports()["api"])
        self._accepted_setpoints = []
        self.sim.commander.setpoint_listener = lambda p, yaw: self._accepted_setpoints.append((p.tolist(), yaw))
        self._hover_setpoint = mavlink.MAVLink_set_position_target_local_ned_message(
            0, SYSTEM_ID, COMPONENT_ID, LOCAL_NED, TYPE_MASK_POSITION_YAW, *HOVER, 0, 0, 0, 0, 0, 0, 0.0, 0
        )
        self._parameters = self._parameter_values()
        self._last_heard = dict.fromkeys(MAX_SILENCE_US, self.sim.time_us)
        self._intact = True

    def close(self) -> None:
        self.endpoint.close()
        self.trusted.close()
        self.hostile.close()

    def _parameter_values(self) -> dict[str, float]:
        return {param.name: param.value for param in self.sim.parameters}

    def ready(self) -> HoverRig:
        """The rig, rebuilt from the settled hover if the previous case failed midway (it may have
        left the vehicle anywhere), so that a failure is the failing case's own and shrinks well."""
        if not self._intact:
            self.close()
            self._build()
        return self

    def fly(self, datagrams: list[bytes]) -> list:
        """Send the datagrams from the hostile socket, fly TICKS_PER_CASE ticks checking every
        one, and return what the hostile socket received meanwhile."""
        self.ready()
        self._intact = False
        hostile_inbox = []
        for tick in range(TICKS_PER_CASE):
            self.trusted.sock.sendto(self.trusted.packet(self._hover_setpoint), self.vehicle)
            if tick == 0:
                for datagram in datagrams:
                    self.hostile.sock.sendto(datagram, self.vehicle)
            self.sim.step()  # the order of sitl/runner.py
            self.endpoint.service()
            self._check_tick()
            hostile_inbox += self.hostile.receive()
        assert self._parameter_values() == self._parameters, "a parameter changed"
        self._intact = True
        return hostile_inbox

    def _check_tick(self) -> None:
        sim, commander = self.sim, self.sim.commander
        accepted = self._accepted_setpoints.copy()
        self._accepted_setpoints.clear()
        assert accepted == [(HOVER_ON_WIRE, 0.0)], f"setpoints accepted this tick: {accepted}"
        assert commander.mode is FlightMode.OFFBOARD and commander.armed, (
            f"{commander.mode} armed={commander.armed} failsafe={commander.failsafe_reason!r}")
        assert math.dist(sim.physics.position.tolist(), HOVER) < MOTION_LIMIT, sim.physics.position
        assert math.dist(sim.estimate.position.tolist(), HOVER) < MOTION_LIMIT, sim.estimate.position
        assert self.endpoint.stats["errors"] == 0, self.endpoint.stats
        now = sim.time_us
        for message in self.trusted.receive():
            msgid = message.get_msgId()
            if msgid == HEARTBEAT_ID:
                assert message.custom_mode == PX4_OFFBOARD, message
                assert message.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, message
            elif msgid == POSITION_ID:
                assert math.dist((message.x, message.y, message.z), HOVER) < MOTION_LIMIT, message
            if msgid in self._last_heard:
                self._last_heard[msgid] = now
        for msgid, heard in self._last_heard.items():
            assert now - heard <= MAX_SILENCE_US[msgid], (
                f"no {mavlink.mavlink_map[msgid].msgname} for {(now - heard) / 1e6:.3f} s")


@pytest.fixture(scope="module")
def rig():
    made = HoverRig()
    yield made
    made.close()


@pytest.fixture(scope="module")
def signed_rig():
    made = HoverRig(signing_key=SIGNING_KEY)
    yield made
    made.close()


_REPRODUCIBLE = settings(
    deadline=None,  # the simulator's timing is not under test
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)


def fuzz(cases: int) -> settings:
    return settings(_REPRODUCIBLE, max_examples=cases)


def _packer(identity: tuple[int, int]) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, *identity)


def _pack(message, identity=HOSTILE_IDENTITY, mavlink1: bool = False) -> bytes:
    return message.pack(_packer(identity), force_mavlink1=mavlink1)


def _note_messages(messages) -> None:
    for message in messages:
        note(str(message))  # pymavlink messages have no useful repr; the report shows these


# ---- field strategies -------------------------------------------------------------------------

UINT8 = st.integers(0, 0xFF)
FLOAT32 = st.floats(width=32)  # NaN, infinities, extremes and denormals included

_INTEGER_RANGES = {
    "int8_t": (-2**7, 2**7 - 1), "uint8_t": (0, 2**8 - 1),
    "int16_t": (-2**15, 2**15 - 1), "uint16_t": (0, 2**16 - 1),
    "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1),
}


def _scalar(wire_type: str):
    if wire_type == "float":
        return FLOAT32
    if wire_type == "double":
        return st.floats()
    return st.integers(*_INTEGER_RANGES[wire_type])


def _field(cls, name: str):
    wire_type = cls.fieldtypes[cls.fieldnames.index(name)]
    length = cls.array_lengths[cls.ordered_fieldnames.index(name)]  # array_lengths is in wire order
    if wire_type == "char":
        return st.binary(max_size=length)
    if length:
        return st.lists(_scalar(wire_type), min_size=length, max_size=length)
    return _scalar(wire_type)


def message_of(cls, **fixed):
    """Any instance of message class `cls`, each field from its wire type unless given in `fixed`."""
    return st.builds(cls, *[fixed[name] if name in fixed else _field(cls, name) for name in cls.fieldnames])


COMMON_MESSAGES = sorted(mavlink.mavlink_map.values(), key=lambda cls: cls.id)


def any_message(target_system):
    """Any common message; target_system (where the message has one) from the given strategy."""
    return st.sampled_from(COMMON_MESSAGES).flatmap(
        lambda cls: message_of(cls, target_system=target_system)
    )


FROM_HOSTILE = st.just(HOSTILE_IDENTITY)


def framed(messages, identities=FROM_HOSTILE):
    """Datagrams of the messages: MAVLink 2, or 1 for ids below 256; one datagram each, or all
    concatenated in one (the endpoint parses several packets a datagram)."""

    @st.composite
    def frames(draw):
        batch = draw(st.lists(messages, min_size=1, max_size=3))
        packed = []
        for message in batch:
            mavlink1 = message.get_msgId() < 256 and draw(st.booleans())
            packed.append(_pack(message, draw(identities), mavlink1))
        return batch, (packed if draw(st.booleans()) else [b"".join(packed)])

    return frames()


# ---- 1. arbitrary bytes -----------------------------------------------------------------------

raw_datagrams = st.lists(
    st.one_of(
        st.binary(max_size=300),
        st.tuples(st.sampled_from((mavlink.PROTOCOL_MARKER_V2, mavlink.PROTOCOL_MARKER_V1)),
                  st.binary(max_size=299)).map(lambda magic_rest: bytes((magic_rest[0],)) + magic_rest[1]),
    ),
    min_size=1, max_size=3,
)


@fuzz(cases=1000)
@given(datagrams=raw_datagrams)
def test_arbitrary_bytes_are_harmless(rig, datagrams):
    rig.fly(datagrams)


# ---- 2. corrupted dangerous frames ------------------------------------------------------------


def _dangerous_messages():
    """Messages that would visibly change the flight if obeyed, all addressed to us."""
    forger = Forger(random.Random(0))
    return forger.dangerous() + [
        forger.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0),
        forger.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0),
        forger.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 3),  # POSCTL
        forger.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, HEARTBEAT_ID, -1),  # heartbeats off
        forger.command_int(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE),
        forger.command_int(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH),
        forger.param_set(b"AP_POS_P", 2.0),  # a gain (read-only: refused even when intact)
        forger.param_set(b"COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", 5))[0],
                         mavlink.MAV_PARAM_TYPE_INT32),
    ]


DANGEROUS_MESSAGES = _dangerous_messages()
DANGEROUS_FRAMES = [_pack(m, mavlink1=v1) for m in DANGEROUS_MESSAGES for v1 in (False, True)]


def _decodes_to_a_message(data: bytes) -> bool:
    """True if a fresh parser finds a whole, valid, known message anywhere in `data`."""
    parser = mavlink.MAVLink(None, SYSTEM_ID, COMPONENT_ID)
    parser.robust_parsing = True
    decoded = parser.parse_buffer(data) or ()
    return any(m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN") for m in decoded)


@st.composite
def corrupted_frame(draw) -> bytes:
    frame = bytearray(draw(st.sampled_from(DANGEROUS_FRAMES)))
    for _ in range(draw(st.integers(1, 3))):
        if not frame:
            break
        operation = draw(st.sampled_from(("flip", "replace", "insert", "delete", "truncate")))
        at = draw(st.integers(0, len(frame) - 1))
        if operation == "flip":
            frame[at] ^= 1 << draw(st.integers(0, 7))
        elif operation == "replace":
            frame[at] = draw(UINT8)
        elif operation == "insert":
            frame[at:at] = draw(st.binary(min_size=1, max_size=8))
        elif operation == "delete":
            del frame[at:at + draw(st.integers(1, 4))]
        else:
            del frame[at:]
    return bytes(frame)


corrupted_datagrams = st.lists(
    st.one_of(
        corrupted_frame(),
        corrupted_frame().map(lambda frame: frame * 2),  # the same broken frame twice
        st.lists(corrupted_frame(), min_size=2, max_size=4).map(b"".join),  # several broken ones
    # Mutations outside a frame (bytes inserted before its magic, say) leave it valid: not corrupt.
    ).filter(lambda datagram: not _decodes_to_a_message(datagram)),
    min_size=1, max_size=3,
)


@fuzz(cases=1000)
@given(datagrams=corrupted_datagrams)
def test_corrupted_dangerous_frames_are_dropped(rig, datagrams):
    rig.fly(datagrams)


# ---- 3. well-formed frames of any message, addressed elsewhere --------------------------------

# Not 1 (us) and not 0 (broadcast, which the endpoint obeys like its own id). Of the messages the
# endpoint handles only HEARTBEAT (the sender becomes a peer) and TIMESYNC (answered) have no
# target; neither can change the vehicle, so no message class needs excluding.
OTHER_SYSTEM = st.integers(2, 0xFF)
ANSWERS_TO_ANYONE = {"TIMESYNC"}  # the only reply a misaddressed message may get


@fuzz(cases=1500)
@given(case=framed(any_message(OTHER_SYSTEM), identities=st.tuples(UINT8, UINT8)))
def test_frames_for_other_systems_are_not_obeyed(rig, case):
    messages, datagrams = case
    _note_messages(messages)
    telemetry = {mavlink.mavlink_map[msgid].msgname for msgid in STREAM_IDS} | {"STATUSTEXT"}
    replies = [m.get_type() for m in rig.fly(datagrams) if m.get_type() not in telemetry]
    assert set(replies) <= ANSWERS_TO_ANYONE, replies


# ---- 4. hostile values addressed to us --------------------------------------------------------

US = st.sampled_from((0, SYSTEM_ID))  # our id or broadcast
OUR_COMPONENT = st.sampled_from((0, COMPONENT_ID))

UNFLYABLE_XY = st.one_of(
    st.sampled_from((NAN, INF, -INF)),
    st.floats(min_value=_SETPOINT_LIMIT_XY, exclude_min=True, width=32),
    st.floats(max_value=-_SETPOINT_LIMIT_XY, exclude_max=True, width=32),
)
UNFLYABLE_Z = st.one_of(
    st.sampled_from((NAN, INF, -INF)),
    st.floats(max_value=-_SETPOINT_LIMIT_UP, exclude_max=True, width=32),  # too high (NED: up is -z)
    st.floats(min_value=_SETPOINT_LIMIT_DOWN, exclude_min=True, width=32),  # below the origin
)
POSITION_IGNORE_BITS = 0b111
_SETPOINT = mavlink.MAVLink_set_position_target_local_ned_message


@st.composite
def unflyable_setpoint(draw):
    """LOCAL_NED, position flown, but at least one coordinate NaN/inf/beyond the limits."""
    bad = draw(st.sets(st.sampled_from((0, 1, 2)), min_size=1))
    x, y, z = (draw((UNFLYABLE_Z if axis == 2 else UNFLYABLE_XY) if axis in bad else FLOAT32) for axis in range(3))
    return draw(message_of(
        _SETPOINT, target_system=US, target_component=OUR_COMPONENT, coordinate_frame=st.just(LOCAL_NED),
        type_mask=st.integers(0, 0xFFFF).map(lambda mask: mask & ~POSITION_IGNORE_BITS),
        x=st.just(x), y=st.just(y), z=st.just(z),
    ))


FAR_OR_ANY = st.one_of(st.just(FAR), st.tuples(FLOAT32, FLOAT32, FLOAT32))


@st.composite
def setpoint_not_to_fly(draw):
    """Far away (or anywhere), but in a frame other than LOCAL_NED or with the position ignored."""
    x, y, z = draw(FAR_OR_ANY)
    if draw(st.booleans()):
        frame, mask = st.integers(0, 0xFF).filter(lambda f: f != LOCAL_NED), st.integers(0, 0xFFFF)
    else:
        frame = st.just(LOCAL_NED)
        mask = st.tuples(st.integers(0, 0xFFFF), st.integers(1, POSITION_IGNORE_BITS)).map(lambda t: t[0] | t[1])
    return draw(message_of(_SETPOINT, target_system=US, target_component=OUR_COMPONENT, coordinate_frame=frame,
                           type_mask=mask, x=st.just(x), y=st.just(y), z=st.just(z)))


hostile_setpoints = framed(st.one_of(unflyable_setpoint(), setpoint_not_to_fly()))


def _no_command_acks(replies) -> None:
    assert not [m for m in replies if m.get_type() == "COMMAND_ACK"], "a setpoint was answered"


@fuzz(cases=700)
@given(case=hostile_setpoints)
def test_unflyable_setpoints_to_us_are_refused(rig, case):
    messages, datagrams = case
    _note_messages(messages)
    _no_command_acks(rig.fly(datagrams))


NOT_WHOLE = FLOAT32.filter(lambda v: not _whole(v))


def _params(**given_params):
    """The 7 command parameters: param<N> from the given strategies, the others any float32."""
    return st.tuples(*[given_params.get(f"p{n}", FLOAT32) for n in range(1, 8)])


def _set_mode_params():
    custom = FLOAT32.filter(lambda v: _whole(v) and int(v) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    return st.one_of(
        _params(p1=NOT_WHOLE),
        _params(p1=FLOAT32.filter(lambda v: _whole(v) and not int(v) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)),
        _params(p1=custom, p2=NOT_WHOLE),
        _params(p1=custom, p2=FLOAT32.filter(lambda v: _whole(v) and int(v) not in PX4_MAIN_MODES)),
        _params(p1=custom, p2=st.just(float(PX4_MAIN_AUTO)),
                p3=FLOAT32.filter(lambda v: not _whole(v) or int(v) not in PX4_AUTO_SUB_MODES)),
    )


def _set_interval_params():
    return st.one_of(
        _params(p1=FLOAT32.filter(lambda v: not _whole(v) or int(v) not in STREAM_IDS)),
        _params(p1=st.sampled_from(sorted(STREAM_IDS)).map(float),
                # -1 disables a stream and 0 restores its default rate; below 1 us otherwise is refused
                p2=FLOAT32.filter(lambda v: not math.isfinite(v) or (v < 1 and v not in (0.0, -1.0)))),
    )


# (command, its parameters the endpoint or commander is specified to refuse). Not LAND or RTL:
# their parameters are ignored, so any of them is obeyed.
REFUSED_COMMANDS = st.one_of(
    st.tuples(st.just(mavlink.MAV_CMD_COMPONENT_ARM_DISARM),
              _params(p1=FLOAT32.filter(lambda v: v not in (0.0, 1.0)),  # neither disarm nor arm
                      p2=st.one_of(st.just(FORCE), FLOAT32))),
    st.tuples(st.just(mavlink.MAV_CMD_DO_SET_MODE), _set_mode_params()),
    st.tuples(st.just(mavlink.MAV_CMD_NAV_TAKEOFF), _params()),  # any: it is already flying
    st.tuples(st.just(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL), _set_interval_params()),
    st.tuples(st.just(mavlink.MAV_CMD_REQUEST_MESSAGE),
              _params(p1=FLOAT32.filter(lambda v: not _whole(v) or int(v) not in REQUESTABLE_IDS))),
    st.tuples(st.integers(0, 0xFFFF).filter(lambda c: c not in IMPLEMENTED_COMMANDS), _params()),
)


@st.composite
def refused_command(draw):
    command, params = draw(REFUSED_COMMANDS)
    if draw(st.booleans()):
        return draw(message_of(mavlink.MAVLink_command_long_message, target_system=US,
                               target_component=OUR_COMPONENT, command=st.just(command),
                               **{f"param{n}": st.just(params[n - 1]) for n in range(1, 8)}))
    # COMMAND_INT: params 5 and 6 are the integers x and y (unused by the refused commands here).
    return draw(message_of(mavlink.MAVLink_command_int_message, target_system=US,
                           target_component=OUR_COMPONENT, command=st.just(command),
                           **{f"param{n}": st.just(params[n - 1]) for n in range(1, 5)}, z=st.just(params[6])))


@fuzz(cases=1000)
@given(case=framed(refused_command()))
def test_commands_to_us_with_absurd_parameters_are_denied(rig, case):
    messages, datagrams = case
    _note_messages(messages)
    acks = [m for m in rig.fly(datagrams) if m.get_type() == "COMMAND_ACK"]
    assert sorted(a.command for a in acks) == sorted(m.command for m in messages), [str(a) for a in acks]
    assert all(a.result != mavlink.MAV_RESULT_ACCEPTED for a in acks), [str(a) for a in acks]


_MODE_CUSTOM_BIT = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def _px4_mode_missing_here(custom_mode: int) -> bool:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    return main not in PX4_MAIN_MODES or (main == PX4_MAIN_AUTO and sub not in PX4_AUTO_SUB_MODES)


refused_set_mode = st.one_of(
    message_of(mavlink.MAVLink_set_mode_message, target_system=US,
               base_mode=UINT8.map(lambda b: b & ~_MODE_CUSTOM_BIT)),
    message_of(mavlink.MAVLink_set_mode_message, target_system=US,
               custom_mode=st.integers(0, 2**32 - 1).filter(_px4_mode_missing_here)),
)

_PARAMETERS = list(ParameterStore(load_vehicle()))
_PARAM_SET = mavlink.MAVLink_param_set_message


def _name(param) -> st.SearchStrategy:
    return st.just(param.name.encode("ascii"))


def _bytewise_int32(value: int) -> float:
    """PX4's encoding of an INT32 parameter: its bytes in the float."""
    return struct.unpack("<f", struct.pack("<i", value))[0]


def _not_a_nan_pattern(value: int) -> bool:
    # A NaN need not survive the trip through a Python float bit for bit.
    return (value & 0x7F800000) != 0x7F800000


def _refused_value(param) -> st.SearchStrategy:
    """PARAM_SET values of a writable parameter (of its own type) outside its range."""
    if param.param_type == mavlink.MAV_PARAM_TYPE_INT32:
        ints = st.integers(-2**31, 2**31 - 1).filter(
            lambda v: _not_a_nan_pattern(v) and not param.minimum <= v <= param.maximum)
        return ints.map(_bytewise_int32)
    return FLOAT32.filter(lambda v: not param.minimum <= v <= param.maximum)  # NaN compares False


refused_param_sets = st.one_of(
    # read-only (the gains of the closed autopilot, SYS_AUTOSTART): any value, any type
    st.sampled_from([p for p in _PARAMETERS if not p.writable]).flatmap(
        lambda p: message_of(_PARAM_SET, target_system=US, target_component=OUR_COMPONENT, param_id=_name(p))),
    # writable, but the value's type is not the parameter's (PX4 refuses "param types mismatch")
    st.sampled_from([p for p in _PARAMETERS if p.writable]).flatmap(
        lambda p: message_of(_PARAM_SET, target_system=US, target_component=OUR_COMPONENT, param_id=_name(p),
                             param_type=UINT8.filter(lambda t, own=p.param_type: t != own))),
    # writable, of its own type, out of range
    st.sampled_from([p for p in _PARAMETERS if p.writable]).flatmap(
        lambda p: message_of(_PARAM_SET, target_system=US, target_component=OUR_COMPONENT, param_id=_name(p),
                             param_value=_refused_value(p), param_type=st.just(p.param_type))),
)


@fuzz(cases=600)
@given(case=framed(st.one_of(refused_set_mode, refused_param_sets)))
def test_absurd_mode_and_parameter_changes_are_refused(rig, case):
    messages, datagrams = case
    _note_messages(messages)
    rig.fly(datagrams)  # the rig checks mode, arming and parameters


# ---- 5. a signed vehicle ----------------------------------------------------------------------

# RADIO_STATUS is the one message a signed link accepts unsigned (a radio's own report); it has no
# handler and does not make its sender a peer. Everything unsigned vanishes without an answer.
ANY_TARGET = st.one_of(US, UINT8)
ANY_IDENTITY = st.one_of(st.just(TRUSTED_IDENTITY), st.tuples(UINT8, UINT8))  # impersonation included
unsigned_messages = st.one_of(st.sampled_from(DANGEROUS_MESSAGES), any_message(ANY_TARGET))


@fuzz(cases=800)
@given(case=framed(unsigned_messages, identities=ANY_IDENTITY))
def test_signed_vehicle_drops_unsigned_frames(signed_rig, case):
    messages, datagrams = case
    _note_messages(messages)
    replies = signed_rig.fly(datagrams)
    assert not replies, [str(m) for m in replies]


@st.composite
def wrongly_signed(draw):
    """(messages, key, identity, link id, timestamp) of frames signed with some other key.

    The timestamp is an offset from the trusted client's signing clock (a forger would pick one a
    little ahead of it; absolute times would make a case depend on the wall clock) or, if the
    flag is set, an absolute 48-bit value."""
    key = draw(st.binary(min_size=32, max_size=32).filter(lambda k: k != SIGNING_KEY))
    identity = draw(ANY_IDENTITY)
    link_id = draw(st.one_of(st.just(0), UINT8))  # 0: the trusted client's
    timestamp = draw(st.one_of(
        st.tuples(st.just(False), st.integers(-6_000_000, 1_000_000_000)),
        st.tuples(st.just(True), st.integers(0, 2**48 - 1)),
    ))
    messages = draw(st.lists(unsigned_messages, min_size=1, max_size=3))
    return messages, key, identity, link_id, timestamp


# Found a lock-out: pymavlink 2.4.50's MAVLink.check_signature stores a stream's timestamp before
# comparing the signature, so one forged frame claiming the trusted client's (link, system,
# component) with a later timestamp made the vehicle drop that client's genuine frames as replays
# (forever, at 2**48 - 1). Fixed by ilc_companion.link.signing.verify_signature_before_timestamp.
@fuzz(cases=500)
@given(case=wrongly_signed())
def test_signed_vehicle_drops_frames_signed_with_another_key(signed_rig, case):
    messages, key, identity, link_id, (absolute, timestamp) = case
    rig = signed_rig.ready()
    if not absolute:
        timestamp += rig.trusted.mav.signing.timestamp  # the next one the trusted client signs with
    packer = _packer(identity)
    packer.signing.secret_key = key
    packer.signing.sign_outgoing = True
    packer.signing.link_id = link_id
    packer.signing.timestamp = timestamp
    note(f"signed as {identity} on link {link_id} at timestamp {timestamp}; the trusted client "
         f"{TRUSTED_IDENTITY} signs on link 0 from {rig.trusted.mav.signing.timestamp}")
    _note_messages(messages)
    replies = rig.fly([m.pack(packer) for m in messages])
    assert not replies, [str(m) for m in replies]


@pytest.fixture(scope="module")
def vehicle_before_the_restart():
    """The signed vehicle as it was before a restart: it heard the frames an eavesdropper captured."""
    sim = copy.deepcopy(_settled_hover())
    endpoint = MavlinkEndpoint(sim, [LinkSpec("api", ("127.0.0.1", 0), ("127.0.0.1", 9))], signing_key=SIGNING_KEY)
    yield endpoint
    endpoint.close()


@st.composite
def captured_before_a_restart(draw):
    """(messages, identity, link id, how long before now) of genuinely signed frames some sender sent."""
    identity = draw(st.tuples(UINT8, UINT8).filter(lambda i: i != TRUSTED_IDENTITY))
    link_id = draw(UINT8)
    seconds_ago = draw(st.integers(1, 59))  # within the minute MAVLink grants a new stream
    messages = draw(st.lists(st.sampled_from(DANGEROUS_MESSAGES), min_size=1, max_size=3))
    return messages, identity, link_id, seconds_ago


@fuzz(cases=150)
@given(case=captured_before_a_restart())
def test_a_restarted_signed_vehicle_drops_frames_captured_before_it_restarted(signed_rig, vehicle_before_the_restart,
                                                                           case):
    """Correctly signed frames of a sender the vehicle heard before it restarted, replayed to it after
    (its signing state restored, as `ilc-companion sitl` does from its state file)."""
    messages, identity, link_id, seconds_ago = case
    rig = signed_rig.ready()
    sender = _packer(identity)
    sender.signing.secret_key, sender.signing.sign_outgoing, sender.signing.link_id = SIGNING_KEY, True, link_id
    sender.signing.timestamp = rig.trusted.mav.signing.timestamp - seconds_ago * 100_000
    captured = [m.pack(sender) for m in messages]
    old = vehicle_before_the_restart
    port = old.bound_ports()["api"]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as eavesdropped:
        for frame in captured:
            eavesdropped.sendto(frame, ("127.0.0.1", port))
    last = sender.signing.timestamp - 1  # the last captured frame's

    def heard_them_all():
        return old.signing_timestamps()[1].get((link_id, *identity), -1) >= last  # or a later one of theirs

    deadline = time.monotonic() + 1.0
    while not heard_them_all() and time.monotonic() < deadline:
        old.receive()
    assert heard_them_all(), "the old vehicle did not hear every captured frame"
    rig.endpoint.restore_signing_timestamps(*old.signing_timestamps())
    note(f"replayed as {identity} on link {link_id}, signed {seconds_ago} s before the restart")
    _note_messages(messages)
    replies = rig.fly(captured)
    assert not replies, [str(m) for m in replies]


# ---- 6. strangers during a signed `fly` -------------------------------------------------------


def _any_value(wire_type: str, rng: random.Random):
    if wire_type in ("float", "double"):
        return rng.choice((NAN, INF, -INF, 0.0, 1e30, -1e30, rng.uniform(-1e3, 1e3)))
    low, high = _INTEGER_RANGES[wire_type]
    return rng.choice((low, high, 0, rng.randint(low, high)))


def _any_instance(cls, rng: random.Random):
    """An instance of message class `cls`, every field from its wire type (the plain-random twin of
    message_of, for a thread that sends while a flight goes on)."""
    values = []
    for name in cls.fieldnames:
        wire_type = cls.fieldtypes[cls.fieldnames.index(name)]
        length = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        if wire_type == "char":
            values.append(rng.randbytes(rng.randrange(length + 1)))
        elif length:
            values.append([_any_value(wire_type, rng) for _ in range(length)])
        else:
            values.append(_any_value(wire_type, rng))
    return cls(*values)


def _stranger_messages(rng: random.Random) -> list:
    """One of every common message, the dangerous ones addressed to the vehicle, and LOCKSTEP grants,
    releases and answers (absurd and plausible), shuffled."""
    from ilc_companion.link import lockstep

    grants = [mavlink.MAVLink_named_value_int_message(value & 0xFFFFFFFF, lockstep.NAME, value)
              for value in (2_000_000_000, 0, lockstep.RELEASE, 5_000, 60_000)]
    messages = [_any_instance(cls, rng) for cls in COMMON_MESSAGES] + DANGEROUS_MESSAGES + grants * 10
    rng.shuffle(messages)
    return messages


class _Stranger:
    """A UDP socket that sends every kind of message to the vehicle's port as if it were the
    companion, and to the companion's as if it were the vehicle: unsigned, or signed with a key of
    its own."""

    def __init__(self, rng: random.Random, key: bytes | None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.messages = _stranger_messages(rng)
        self.packers = [mavlink.MAVLink(None, *identity) for identity in ((255, 191), (1, 1))]
        for packer in self.packers:
            if key is not None:
                packer.signing.secret_key, packer.signing.sign_outgoing = key, True
                packer.signing.timestamp = _signing_timestamp()
        self.rounds = 0

    def send(self, destinations) -> None:
        """The next message, to each destination as its packer's identity."""
        message = self.messages[self.rounds % len(self.messages)]
        for packer, destination in zip(self.packers, destinations):
            self.sock.sendto(message.pack(packer), destination)
        self.rounds += 1


def test_strangers_change_nothing_in_a_signed_fly(tmp_path):
    """While a signed `fly` flies its own SITL, two strangers, one unsigned and one signing with a key
    of its own, send every kind of message (LOCKSTEP grants, releases and answers included) to the
    vehicle's port and to the companion's: the flight is the one flown without them, every digit of
    its MSE, and the vehicle counted their packets as bad."""
    from flying import fly

    from sitl_process import REPO, ports_of_fly

    key_file = tmp_path / "key"
    key_file.write_text("correct horse battery staple\n")
    # Paced to 10x (exact lockstep: the pace does not change the flight) so that the strangers have
    # the whole flight's few seconds to send each message kind.
    # The ground-station link closed: the vehicle's one port is the API link's.
    flight = ("--iterations", "0", "--speed", "10", "--signing-key", f"file:{key_file}", "--no-report", "--quiet",
              "--gcs-port", "0")
    alone = fly(*flight, "--out", str(tmp_path / "alone"))
    assert alone.returncode == 0, alone.stderr
    rng = random.Random(19)
    strangers = [_Stranger(rng, None), _Stranger(rng, rng.randbytes(32))]
    process = subprocess.Popen([sys.executable, "-m", "ilc_companion.cli", "fly", *flight, "--out",
                                str(tmp_path / "beside")], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
    stop, failed, sender = threading.Event(), [], None

    def send_until_stopped(destinations):
        try:
            while not stop.wait(0.01):  # 200 datagrams a second to each port: no socket of the flight overflows
                for stranger in strangers:
                    stranger.send(destinations)
        except Exception as problem:  # said by the test, not lost with the thread
            failed.append(problem)

    try:
        deadline = time.monotonic() + 60
        while True:  # from the moment the vehicle's port is open
            try:
                companion_port, (vehicle_port,) = ports_of_fly(process)
                break
            except (ValueError, OSError):  # not started yet
                assert time.monotonic() < deadline and process.poll() is None, process.communicate()
                time.sleep(0.02)
        sender = threading.Thread(target=send_until_stopped,
                                  args=([("127.0.0.1", vehicle_port), ("127.0.0.1", companion_port)],))
        sender.start()
        _, stderr = process.communicate(timeout=120)
    finally:
        stop.set()
        if process.poll() is None:
            process.kill()
        if sender is not None:
            sender.join(timeout=5)  # before its sockets close under it (EBADF in a send)
        for stranger in strangers:
            stranger.sock.close()
    assert process.returncode == 0, stderr
    assert not failed, failed
    assert all(stranger.rounds > len(stranger.messages) for stranger in strangers), [  # every kind, to both ports
        stranger.rounds for stranger in strangers]
    sent = 2 * sum(stranger.rounds for stranger in strangers)

    def flown(out):
        (run,) = out.iterdir()
        return [entry["mse"] for entry in json.loads((run / "summary.json").read_text())["iterations"]], run

    (mse_alone, _), (mse_beside, run) = flown(tmp_path / "alone"), flown(tmp_path / "beside")
    assert mse_beside == mse_alone
    log = mavutil.mavlink_connection(str(run / "flights" / "link_from_000.tlog"))
    errors = 0
    while (status := log.recv_match(type="SYS_STATUS")) is not None:
        errors = max(errors, status.errors_comm)
    assert errors > sent / 4, (errors, sent)  # the vehicle's bad-packet count: their datagrams arrived
