"""The SITL's MAVLink endpoint against raw pymavlink clients on localhost UDP.

The vehicle below the endpoint is a real Commander and ParameterStore with a hand-set estimate;
simulated time advances in 5 ms ticks, each followed by one `service()` call, so every count
and timestamp here is exact.
"""

from __future__ import annotations

import collections
import math
import random
import socket
import struct
import time
from types import SimpleNamespace

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.commander import Commander, Estimate, FlightMode, LandedState, StatusMessage
from sitl.mavlink_endpoint import DEFAULT_STREAM_INTERVALS_US, MAX_PEERS, LinkSpec, MavlinkEndpoint
from sitl.parameters import ParameterStore
from sitl.vehicle import load_vehicle

TICK_US = 5000
TICKS_PER_SECOND = 200
ORIGIN = (-19.8695, -43.9640, 852.0)
KEY = bytes(range(32))
POSITION_ONLY_WITH_YAW = 0x09F8  # what MAVSDK's set_position_ned sends
VELOCITY_ONLY = 0x0DC7


class FakeSim:
    """The attributes of sitl.simulator.Simulator the endpoint reads, without physics."""

    def __init__(self, personality: str):
        self.personality = personality
        self.parameters = ParameterStore(load_vehicle())
        self.commander = Commander(self.parameters, personality)
        self.time_us = 0
        self.estimate = Estimate(
            position=np.zeros(3), velocity=np.zeros(3), quaternion=np.array([1.0, 0.0, 0.0, 0.0]),
            euler=(0.0, 0.0, 0.0), body_rates=np.zeros(3), position_valid=True,
        )
        self.battery = SimpleNamespace(voltage=4.05, current=1.25, remaining=0.8)
        self.physics = SimpleNamespace(on_ground=True)
        self.commander.tick(0.0, self.estimate, True)

    def local_to_global(self, ned):
        return ORIGIN[0] + ned[0] * 1e-5, ORIGIN[1] + ned[1] * 1e-5, ORIGIN[2] - ned[2]


class Client:
    """A MAVLink program on its own UDP port (MAVSDK-like identity by default)."""

    def __init__(self, port: int, system: int = 255, component: int = 190, key: bytes | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = port
        self.inbox: list = []  # pumped every tick: seconds of telemetry overflow a socket buffer
        self.mav = mavlink.MAVLink(None, system, component)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = 1

    @property
    def address(self):
        return self.sock.getsockname()

    def packet(self, message) -> bytes:
        data = message.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def send(self, message) -> None:
        self.send_raw(self.packet(message))

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, ("127.0.0.1", self.port))

    def pump(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return
            self.inbox.extend(m for m in self.mav.parse_buffer(data) or () if m.get_type() != "BAD_DATA")

    def receive(self) -> list:
        self.pump()
        messages, self.inbox = self.inbox, []
        return messages

    def close(self) -> None:
        self.sock.close()


class Rig:
    def __init__(self, personality: str = "px4", signing_key: bytes | None = None):
        self.sim = FakeSim(personality)
        self.api = Client(0, key=signing_key)
        self.endpoint = MavlinkEndpoint(
            self.sim,
            [LinkSpec("api", ("127.0.0.1", 0), self.api.address), LinkSpec("gcs", ("127.0.0.1", 0), None)],
            signing_key=signing_key,
        )
        ports = self.endpoint.bound_ports()
        self.api.port = ports["api"]
        self.gcs = Client(ports["gcs"], system=245, component=190)
        self.clients = [self.api, self.gcs]

    @property
    def commander(self) -> Commander:
        return self.sim.commander

    def tick(self, count: int = 1) -> None:
        for _ in range(count):
            self.sim.time_us += TICK_US
            self.commander.tick(self.sim.time_us / 1e6, self.sim.estimate, self.sim.physics.on_ground)
            self.endpoint.service()
            for client in self.clients:
                client.pump()

    def exchange(self, client: Client, message, kind: str | None = None) -> list:
        """Send one message, run one tick, return what came back (of one type, if given)."""
        client.receive()
        client.send(message)
        self.tick()
        replies = client.receive()
        return [m for m in replies if kind is None or m.get_type() == kind]

    def command(self, client: Client, command: int, *params: float, target=(1, 1)):
        params = (list(params) + [0.0] * 7)[:7]
        message = client.mav.command_long_encode(target[0], target[1], command, 0, *params)
        acks = self.exchange(client, message, "COMMAND_ACK")
        assert len(acks) == 1, acks
        assert acks[0].command == command
        return acks[0]

    def last_heartbeat(self, client: Client | None = None):
        client = client or self.api
        client.receive()
        self.tick(TICKS_PER_SECOND)
        beats = [m for m in client.receive() if m.get_type() == "HEARTBEAT"]
        assert beats, "no heartbeat within a second"
        return beats[-1]

    def close(self) -> None:
        self.endpoint.close()
        for client in self.clients:
            client.close()


@pytest.fixture
def rig():
    made = Rig("px4")
    made.tick()
    yield made
    made.close()


@pytest.fixture
def copter():
    made = Rig("ardupilot")
    made.tick()
    yield made
    made.close()


def count(messages, kind: str) -> int:
    return sum(1 for m in messages if m.get_type() == kind)


def statustexts(messages) -> list[str]:
    return [m.text for m in messages if m.get_type() == "STATUSTEXT"]


# ---- heartbeat and modes ----------------------------------------------------------------------


def test_px4_heartbeat_tracks_arming_and_mode(rig):
    beat = rig.last_heartbeat()
    assert beat.get_msgbuf()[0] == mavlink.PROTOCOL_MARKER_V2
    assert (beat.get_srcSystem(), beat.get_srcComponent()) == (1, 1)
    assert (beat.type, beat.autopilot, beat.mavlink_version) == (2, 12, 3)
    assert beat.base_mode == 29  # Hold: custom | auto | guided | stabilize
    assert beat.custom_mode == 50593792
    assert beat.system_status == mavlink.MAV_STATE_STANDBY

    assert rig.command(rig.api, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    beat = rig.last_heartbeat()
    assert beat.base_mode == 29 | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert beat.system_status == mavlink.MAV_STATE_ACTIVE

    ack = rig.command(rig.api, mavlink.MAV_CMD_DO_SET_MODE, 1, 3)  # POSCTL
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert rig.commander.mode == FlightMode.POSITION
    beat = rig.last_heartbeat()
    assert beat.custom_mode == 196608
    assert beat.base_mode & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED


@pytest.mark.parametrize(
    "mode, custom_mode",
    [
        (FlightMode.MANUAL, 65536), (FlightMode.POSITION, 196608), (FlightMode.OFFBOARD, 393216),
        (FlightMode.TAKEOFF, 33816576), (FlightMode.HOLD, 50593792), (FlightMode.RTL, 84148224),
        (FlightMode.LAND, 100925440), (FlightMode.GUIDED, 393216),
    ],
)
def test_px4_custom_mode_of_every_flight_mode(rig, mode, custom_mode):
    rig.commander.mode = mode
    assert rig.last_heartbeat().custom_mode == custom_mode


def test_px4_set_mode_by_main_and_sub_mode(rig):
    rig.commander.offboard_setpoint((0.0, 0.0, 0.0), None)
    assert rig.command(rig.api, mavlink.MAV_CMD_DO_SET_MODE, 1, 6).result == mavlink.MAV_RESULT_ACCEPTED
    assert rig.commander.mode == FlightMode.OFFBOARD
    assert rig.command(rig.api, mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3).result == mavlink.MAV_RESULT_ACCEPTED
    assert rig.commander.mode == FlightMode.HOLD
    for params in ((1, 4, 4), (1, 2), (0, 3), (1, 4, math.nan), (math.nan, 3), (1, math.inf)):
        ack = rig.command(rig.api, mavlink.MAV_CMD_DO_SET_MODE, *params)
        assert ack.result == mavlink.MAV_RESULT_DENIED, params  # mission, altctl, no custom bit, NaN
    assert rig.commander.mode == FlightMode.HOLD


def test_ardupilot_heartbeat_and_copter_modes(copter):
    beat = copter.last_heartbeat()
    assert (beat.type, beat.autopilot) == (2, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert beat.custom_mode == 0  # boots in STABILIZE
    assert beat.base_mode == 1 | 16 | 64

    assert copter.command(copter.api, mavlink.MAV_CMD_DO_SET_MODE, 1, 4).result == mavlink.MAV_RESULT_ACCEPTED
    beat = copter.last_heartbeat()
    assert beat.custom_mode == 4
    assert beat.base_mode == 1 | 8 | 16 | 64

    # SET_MODE, as older pymavlink set_mode() sends it; ArduPilot acks it with the message id.
    acks = copter.exchange(copter.api, copter.api.mav.set_mode_encode(1, 1, 17), "COMMAND_ACK")
    assert [(a.command, a.result) for a in acks] == [(11, mavlink.MAV_RESULT_ACCEPTED)]
    assert copter.commander.mode == FlightMode.HOLD
    assert copter.last_heartbeat().custom_mode == 17

    assert copter.command(copter.api, mavlink.MAV_CMD_DO_SET_MODE, 1, 3).result == mavlink.MAV_RESULT_DENIED  # AUTO
    assert copter.commander.mode == FlightMode.HOLD


@pytest.mark.parametrize("mode, number", [(FlightMode.MANUAL, 0), (FlightMode.GUIDED, 4), (FlightMode.POSITION, 5),
                                          (FlightMode.RTL, 6), (FlightMode.LAND, 9), (FlightMode.HOLD, 17),
                                          (FlightMode.OFFBOARD, 4), (FlightMode.TAKEOFF, 4)])
def test_ardupilot_custom_mode_of_every_flight_mode(copter, mode, number):
    copter.commander.mode = mode
    assert copter.last_heartbeat().custom_mode == number


def test_failsafe_reports_critical(rig):
    rig.command(rig.api, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    rig.commander.failsafe_reason = "offboard setpoints lost"
    assert rig.last_heartbeat().system_status == mavlink.MAV_STATE_CRITICAL


# ---- commands ---------------------------------------------------------------------------------


def test_ack_goes_to_the_sender_only(rig):
    rig.gcs.send(rig.gcs.mav.heartbeat_encode(6, 8, 0, 0, 4))  # a ground station joins the gcs link
    rig.tick()
    rig.gcs.receive()
    ack = rig.command(rig.api, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(1, 0))
    assert (ack.result, ack.target_system, ack.target_component) == (mavlink.MAV_RESULT_ACCEPTED, 255, 190)
    assert rig.commander.armed
    on_gcs = rig.gcs.receive()
    assert count(on_gcs, "COMMAND_ACK") == 0
    assert "Armed" in statustexts(on_gcs)

    ack = rig.command(rig.gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert (ack.result, ack.target_system, ack.target_component) == (mavlink.MAV_RESULT_ACCEPTED, 245, 190)
    assert not rig.commander.armed


def test_commands_for_other_vehicles_are_ignored(rig):
    for target in ((2, 1), (1, 191)):
        message = rig.api.mav.command_long_encode(*target, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert rig.exchange(rig.api, message, "COMMAND_ACK") == []
    assert not rig.commander.armed


def test_unknown_commands_are_unsupported(rig):
    assert rig.command(rig.api, 31000).result == mavlink.MAV_RESULT_UNSUPPORTED
    message = rig.api.mav.command_int_encode(1, 1, 0, 31001, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    acks = rig.exchange(rig.api, message, "COMMAND_ACK")
    assert [(a.command, a.result) for a in acks] == [(31001, mavlink.MAV_RESULT_UNSUPPORTED)]


def test_arming_refusal_is_acked_with_its_reason(rig):
    rig.sim.estimate.position_valid = False
    rig.tick()
    rig.api.receive()
    rig.api.send(rig.api.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    rig.tick()
    replies = rig.api.receive()
    # As PX4 answers a failed pre-arm check: not now, ask again later.
    assert [m.result for m in replies if m.get_type() == "COMMAND_ACK"] == [mavlink.MAV_RESULT_TEMPORARILY_REJECTED]
    assert any("no position estimate" in text for text in statustexts(replies))
    assert not rig.commander.armed


def test_px4_takeoff_altitude_is_amsl(rig):
    rig.command(rig.api, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    rig.api.receive()
    rig.api.send(rig.api.mav.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0,
                                                 ORIGIN[2] + 2.0))
    rig.tick()
    replies = rig.api.receive()
    assert [m.result for m in replies if m.get_type() == "COMMAND_ACK"] == [mavlink.MAV_RESULT_ACCEPTED]
    assert "Takeoff to 2.00 m" in statustexts(replies)
    assert rig.commander.mode == FlightMode.TAKEOFF


@pytest.mark.parametrize("frame, z, expected", [
    (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, 1.5, "Takeoff to 1.50 m"),
    (mavlink.MAV_FRAME_GLOBAL, ORIGIN[2] + 2.5, "Takeoff to 2.50 m"),
    (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, math.nan, "Takeoff to 1.00 m"),  # unset: MIS_TAKEOFF_ALT
])
def test_takeoff_as_command_int_honours_its_frame(rig, frame, z, expected):
    rig.command(rig.api, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    rig.api.receive()
    rig.api.send(rig.api.mav.command_int_encode(1, 1, frame, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0, z))
    rig.tick()
    assert expected in statustexts(rig.api.receive())


def test_ardupilot_guided_takeoff_altitude_is_relative(copter):
    assert copter.command(copter.api, mavlink.MAV_CMD_DO_SET_MODE, 1, 4).result == mavlink.MAV_RESULT_ACCEPTED
    assert copter.command(copter.api, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    copter.api.receive()
    copter.api.send(copter.api.mav.command_long_encode(1, 0, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 1.5))
    copter.tick()
    replies = copter.api.receive()
    assert [m.result for m in replies if m.get_type() == "COMMAND_ACK"] == [mavlink.MAV_RESULT_ACCEPTED]
    assert "Takeoff to 1.50 m" in statustexts(replies)
    assert copter.commander.mode == FlightMode.GUIDED


def test_land_and_return_reach_the_commander(rig):
    rig.command(rig.api, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert rig.command(rig.api, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == mavlink.MAV_RESULT_ACCEPTED
    assert rig.commander.mode == FlightMode.RTL
    assert rig.command(rig.api, mavlink.MAV_CMD_NAV_LAND).result == mavlink.MAV_RESULT_ACCEPTED
    assert rig.commander.mode == FlightMode.LAND


def test_autopilot_version_on_request(rig):
    for command, params in ((mavlink.MAV_CMD_REQUEST_MESSAGE, (148,)),
                            (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,))):
        rig.api.receive()
        rig.api.send(rig.api.mav.command_long_encode(1, 1, command, 0, *(list(params) + [0] * 6)[:7]))
        rig.tick()
        replies = [m for m in rig.api.receive() if m.get_type() in ("AUTOPILOT_VERSION", "COMMAND_ACK")]
        assert [m.get_type() for m in replies] == ["AUTOPILOT_VERSION", "COMMAND_ACK"]
        version, ack = replies
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        for capability in ("MAVLINK2", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_INT", "PARAM_FLOAT", "MISSION_INT",
                           "PARAM_ENCODE_BYTEWISE"):
            assert version.capabilities & getattr(mavlink, "MAV_PROTOCOL_CAPABILITY_" + capability), capability
        assert version.flight_sw_version >> 24 == 1  # PX4 v1.x


def test_request_message_of_streams_and_unknowns(rig):
    rig.api.receive()
    rig.api.send(rig.api.mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                 mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 0, 0, 0, 0, 0, 0))
    rig.tick()
    replies = rig.api.receive()
    assert count(replies, "EXTENDED_SYS_STATE") == 1  # the 1 Hz stream is not due this tick
    assert rig.command(rig.api, mavlink.MAV_CMD_REQUEST_MESSAGE, 9999).result == mavlink.MAV_RESULT_DENIED
    assert rig.command(rig.api, mavlink.MAV_CMD_REQUEST_MESSAGE, math.nan).result == mavlink.MAV_RESULT_DENIED


def test_home_position_before_and_after_arming(rig):
    rig.tick(3 * TICKS_PER_SECOND)
    assert count(rig.api.receive(), "HOME_POSITION") == 0  # no home streamed before arming

    rig.sim.estimate.position = np.array([0.5, -0.25, 0.0])
    rig.sim.estimate.euler = (0.0, 0.0, math.pi / 2)
    rig.tick()
    rig.api.receive()
    rig.api.send(rig.api.mav.command_long_encode(1, 1, mavlink.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0))
    rig.tick()
    replies = rig.api.receive()
    homes = [m for m in replies if m.get_type() == "HOME_POSITION"]
    assert len(homes) == 1
    assert (homes[0].x, homes[0].y, homes[0].z) == (0.5, -0.25, 0.0)
    assert homes[0].latitude == round((ORIGIN[0] + 0.5e-5) * 1e7)
    assert homes[0].altitude == 852000
    assert homes[0].q[0] == pytest.approx(math.cos(math.pi / 4), abs=1e-6)
    assert homes[0].q[3] == pytest.approx(math.sin(math.pi / 4), abs=1e-6)

    rig.command(rig.api, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    rig.api.receive()
    rig.tick(4 * TICKS_PER_SECOND)
    assert count(rig.api.receive(), "HOME_POSITION") == 2  # 0.5 Hz once home is set


def test_home_position_request_without_estimate_is_rejected(rig):
    rig.sim.estimate.position_valid = False
    ack = rig.command(rig.api, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED


# ---- streams ----------------------------------------------------------------------------------


def test_default_stream_rates(rig):
    rig.api.receive()
    rig.tick(2 * TICKS_PER_SECOND)
    received = rig.api.receive()
    expected = {"HEARTBEAT": 2, "SYS_STATUS": 2, "EXTENDED_SYS_STATE": 2, "ATTITUDE": 100,
                "ATTITUDE_QUATERNION": 100, "LOCAL_POSITION_NED": 100, "GLOBAL_POSITION_INT": 20,
                "GPS_RAW_INT": 10, "BATTERY_STATUS": 2, "SYSTEM_TIME": 2}
    assert {kind: count(received, kind) for kind in expected} == expected
    assert count(received, "HOME_POSITION") == 0
    assert all(m.get_msgbuf()[0] == mavlink.PROTOCOL_MARKER_V2 for m in received)


def test_the_50_hz_streams_tell_the_time_every_10_ms(rig):
    rig.api.receive()
    rig.tick(TICKS_PER_SECOND)
    stamps = sorted({m.time_boot_ms for m in rig.api.receive() if m.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED")})
    assert len(stamps) == 100
    assert set(np.diff(stamps)) == {10}


def test_set_message_interval_is_per_link(rig):
    rig.gcs.send(rig.gcs.mav.heartbeat_encode(6, 8, 0, 0, 4))
    rig.tick()
    kind = "LOCAL_POSITION_NED"
    msgid = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED

    def per_second(client):
        rig.api.receive()
        rig.gcs.receive()
        rig.tick(TICKS_PER_SECOND)
        return count(client.receive(), kind)

    assert per_second(rig.api) == 50
    answer = rig.command(rig.api, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, 100_000)
    assert answer.result == mavlink.MAV_RESULT_ACCEPTED
    assert per_second(rig.api) == 10
    assert per_second(rig.gcs) == 50
    assert rig.command(rig.api, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, -1).result == mavlink.MAV_RESULT_ACCEPTED
    assert per_second(rig.api) == 0
    assert rig.command(rig.api, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, 0).result == mavlink.MAV_RESULT_ACCEPTED
    assert per_second(rig.api) == 50
    for params in ((9999, 100_000), (msgid, math.nan), (msgid, -5), (math.inf, 1000)):
        ack = rig.command(rig.api, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, *params)
        assert ack.result == mavlink.MAV_RESULT_DENIED, params
    assert per_second(rig.api) == 50


def test_position_target_reports_what_the_autopilot_tracks(rig):
    kind = "POSITION_TARGET_LOCAL_NED"
    msgid = mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
    hover = (1.0, 2.0, -1.5)

    def stream_for(seconds, message):
        rig.api.receive()
        reports = []
        for _ in range(int(seconds * TICKS_PER_SECOND)):
            rig.api.send(message)
            rig.tick()
            reports += [m for m in rig.api.receive() if m.get_type() == kind]
        return reports

    position_only = setpoint(rig.api, *hover, yaw=0.5)
    assert stream_for(2.0, position_only) == []  # disarmed: nothing is tracked
    assert rig.command(rig.api, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert rig.command(rig.api, mavlink.MAV_CMD_DO_SET_MODE, 1, 6).result == mavlink.MAV_RESULT_ACCEPTED
    default_hz = 1e6 / DEFAULT_STREAM_INTERVALS_US[msgid]
    reports = stream_for(3.0, position_only)
    assert abs(len(reports) - 3.0 * default_hz) <= 1
    report = reports[-1]
    assert [report.x, report.y, report.z, report.yaw] == f32((*hover, 0.5))
    assert report.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
    assert report.type_mask == IGNORE_VELOCITY | IGNORE_ACCELERATION | IGNORE_YAW_RATE  # position and yaw only

    ack = rig.command(rig.api, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, 50_000)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    velocity, acceleration = (0.5, -0.25, 0.1), (0.2, 0.0, -0.3)
    moving = full_setpoint(rig.api, ALL_WITH_YAW, hover, velocity, acceleration, yaw=-0.4, yaw_rate=math.nan)
    reports = stream_for(1.0, moving)
    assert len(reports) == 20
    report = reports[-1]
    assert [report.vx, report.vy, report.vz] == f32(velocity)
    assert [report.afx, report.afy, report.afz] == f32(acceleration)
    assert report.yaw == pytest.approx(-0.4) and report.yaw_rate == 0.0
    assert report.type_mask == IGNORE_YAW_RATE  # the stream gave all but the yaw rate

    turning = full_setpoint(rig.api, POSITION_VELOCITY_YAW_RATE, hover, velocity, yaw_rate=0.25)
    report = stream_for(0.2, turning)[-1]
    assert report.yaw_rate == 0.25 and [report.vx, report.vy, report.vz] == f32(velocity)
    assert report.type_mask == IGNORE_ACCELERATION  # the yaw, turned by the rate, is in use too
    assert not any([report.afx, report.afy, report.afz])

    assert rig.command(rig.api, mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3).result == mavlink.MAV_RESULT_ACCEPTED  # hold
    report = stream_for(0.2, turning)[-1]
    assert report.type_mask == IGNORE_VELOCITY | IGNORE_ACCELERATION | IGNORE_YAW_RATE  # holding: no feed-forward
    assert not any([report.vx, report.vy, report.vz, report.yaw_rate])

    ack = rig.command(rig.api, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, -1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert stream_for(1.5, turning) == []


def test_telemetry_reports_the_estimate(rig):
    estimate = rig.sim.estimate
    rig.command(rig.api, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # home at the origin
    estimate.position = np.array([1.0, -2.0, -3.0])
    estimate.velocity = np.array([0.5, 0.25, -0.1])
    estimate.euler = (0.1, -0.2, -math.pi / 2)
    estimate.quaternion = np.array([0.7, 0.1, -0.1, -0.7])
    estimate.body_rates = np.array([0.01, 0.02, 0.03])
    rig.api.receive()
    rig.tick(TICKS_PER_SECOND)
    received = rig.api.receive()
    latest = {m.get_type(): m for m in received}

    attitude = latest["ATTITUDE"]
    assert (attitude.roll, attitude.pitch, attitude.yaw) == pytest.approx((0.1, -0.2, -math.pi / 2), abs=1e-6)
    assert attitude.yawspeed == pytest.approx(0.03, abs=1e-6)
    assert rig.sim.time_us // 1000 - 20 < attitude.time_boot_ms <= rig.sim.time_us // 1000
    quaternion = latest["ATTITUDE_QUATERNION"]
    assert (quaternion.q1, quaternion.q2, quaternion.q3, quaternion.q4) == pytest.approx((0.7, 0.1, -0.1, -0.7),
                                                                                         abs=1e-6)
    local = latest["LOCAL_POSITION_NED"]
    assert (local.x, local.y, local.z, local.vz) == pytest.approx((1.0, -2.0, -3.0, -0.1), abs=1e-6)
    glob = latest["GLOBAL_POSITION_INT"]
    assert glob.lat == round((ORIGIN[0] + 1e-5) * 1e7)
    assert glob.lon == round((ORIGIN[1] - 2e-5) * 1e7)
    assert (glob.alt, glob.relative_alt) == (855000, 3000)
    assert (glob.vx, glob.vy, glob.vz) == (50, 25, -10)
    assert glob.hdg == 27000
    gps = latest["GPS_RAW_INT"]
    assert gps.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX
    assert gps.vel == round(math.hypot(0.5, 0.25) * 100)
    assert latest["EXTENDED_SYS_STATE"].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    status = latest["SYS_STATUS"]
    assert (status.voltage_battery, status.current_battery, status.battery_remaining) == (4050, 125, 80)
    battery = latest["BATTERY_STATUS"]
    assert (battery.voltages[0], battery.current_battery, battery.battery_remaining) == (4050, 125, 80)
    clock = latest["SYSTEM_TIME"]
    assert clock.time_unix_usec - clock.time_boot_ms * 1000 == 1_704_067_200_000_000


def test_landed_state_follows_the_commander(rig):
    rig.command(rig.api, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    rig.sim.physics.on_ground = False  # lifted off: the commander leaves ON_GROUND
    rig.api.receive()
    rig.tick(TICKS_PER_SECOND)
    states = [m.landed_state for m in rig.api.receive() if m.get_type() == "EXTENDED_SYS_STATE"]
    assert rig.commander.landed_state == LandedState.IN_AIR
    assert states == [mavlink.MAV_LANDED_STATE_IN_AIR]


def test_health_bits_follow_the_estimate_and_mode(rig):
    prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    gps = mavlink.MAV_SYS_STATUS_SENSOR_GPS

    def status():
        rig.api.receive()
        rig.tick(TICKS_PER_SECOND)
        return [m for m in rig.api.receive() if m.get_type() == "SYS_STATUS"][-1]

    healthy = status()
    assert healthy.onboard_control_sensors_present & prearm and healthy.onboard_control_sensors_enabled & prearm
    for bit in (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO, mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
                mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG, mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, gps,
                mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS, prearm):
        assert healthy.onboard_control_sensors_health & bit, bit

    assert rig.command(rig.api, mavlink.MAV_CMD_DO_SET_MODE, 1, 1).result == mavlink.MAV_RESULT_ACCEPTED  # MANUAL
    assert not status().onboard_control_sensors_health & prearm
    rig.command(rig.api, mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3)

    rig.sim.estimate.position_valid = False
    lost = status()
    assert not lost.onboard_control_sensors_health & (prearm | gps)
    rig.api.receive()
    rig.tick(TICKS_PER_SECOND)
    received = rig.api.receive()
    assert count(received, "LOCAL_POSITION_NED") == 0
    assert count(received, "GLOBAL_POSITION_INT") == 0
    assert {m.fix_type for m in received if m.get_type() == "GPS_RAW_INT"} == {mavlink.GPS_FIX_TYPE_NO_FIX}


def test_statustext_drains_the_commander_and_chunks_long_texts(rig):
    rig.gcs.send(rig.gcs.mav.heartbeat_encode(6, 8, 0, 0, 4))
    rig.tick()
    rig.api.receive()
    rig.gcs.receive()
    long_text = "Arming denied: no RC pilot for manual mode; switch to a position mode, please"
    rig.commander.messages.append(StatusMessage(4, "short one"))
    rig.commander.messages.append(StatusMessage(3, long_text))
    rig.tick()
    assert rig.commander.messages == []
    for client in (rig.api, rig.gcs):
        texts = [m for m in client.receive() if m.get_type() == "STATUSTEXT"]
        assert (texts[0].severity, texts[0].text, texts[0].id) == (4, "short one", 0)
        chunks = texts[1:]
        assert len(chunks) == 2 and len({m.id for m in chunks}) == 1 and chunks[0].id != 0
        assert [m.chunk_seq for m in chunks] == [0, 1]
        assert "".join(m.text for m in chunks) == long_text


def test_a_link_may_start_at_rates_of_its_own_and_its_default_is_those(rig):
    from sitl.endpoint_streams import GCS_STREAM_INTERVALS_US

    station = Client(0, system=245, component=190)
    rig.endpoint.close()
    rig.endpoint = MavlinkEndpoint(rig.sim, [LinkSpec("api", ("127.0.0.1", 0), rig.api.address),
                                             LinkSpec("gcs", ("127.0.0.1", 0), station.address,
                                                      GCS_STREAM_INTERVALS_US)])
    station.port = rig.endpoint.bound_ports()["gcs"]
    rig.api.port = rig.endpoint.bound_ports()["api"]
    rig.clients = [rig.api, station]

    def per_second(client):
        rig.api.receive()
        station.receive()
        rig.tick(TICKS_PER_SECOND)
        return collections.Counter(m.get_type() for m in client.receive())

    per_second(station)  # the first second also has the streams' first messages at its start
    api, gcs = per_second(rig.api), per_second(station)
    assert api["LOCAL_POSITION_NED"] == 50 and api["ATTITUDE_QUATERNION"] == 50  # the API link's own
    assert gcs["LOCAL_POSITION_NED"] == 10 and gcs["ATTITUDE"] == 10 and gcs["GLOBAL_POSITION_INT"] == 5
    assert gcs["ATTITUDE_QUATERNION"] == 0 and gcs["HEARTBEAT"] == 1
    msgid = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert rig.command(station, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, 20_000).result == 0
    assert per_second(station)["LOCAL_POSITION_NED"] == 50  # a ground station that wants more asks
    assert rig.command(station, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, 0).result == 0
    assert per_second(station)["LOCAL_POSITION_NED"] == 10  # "default" is the link's own
    quaternion = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    assert rig.command(station, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, quaternion, 0).result == 0
    assert per_second(station)["ATTITUDE_QUATERNION"] == 0
    station.close()


def test_silent_peers_are_forgotten_but_the_default_peer_is_not(rig):
    rig.gcs.send(rig.gcs.mav.heartbeat_encode(6, 8, 0, 0, 4))
    rig.tick(TICKS_PER_SECOND)
    assert count(rig.gcs.receive(), "ATTITUDE") == 50
    rig.tick(11 * TICKS_PER_SECOND)
    rig.gcs.receive()
    rig.api.receive()
    rig.tick(TICKS_PER_SECOND)
    assert count(rig.gcs.receive(), "ATTITUDE") == 0
    assert count(rig.api.receive(), "ATTITUDE") == 50


def test_several_clients_on_one_link(rig):
    other = Client(rig.api.port, system=1, component=195)  # a companion computer on the vehicle
    rig.clients.append(other)
    try:
        other.send(other.mav.heartbeat_encode(18, 8, 0, 0, 4))
        rig.tick()
        rig.api.receive()
        other.receive()
        rig.tick(TICKS_PER_SECOND)
        assert count(rig.api.receive(), "HEARTBEAT") == 1
        assert count(other.receive(), "HEARTBEAT") == 1
        ack = rig.command(other, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert (ack.result, ack.target_system, ack.target_component) == (0, 1, 195)
        assert count(rig.api.receive(), "COMMAND_ACK") == 0
    finally:
        other.close()


# ---- parameters -------------------------------------------------------------------------------


def test_param_list_covers_the_store(rig):
    replies = rig.exchange(rig.api, rig.api.mav.param_request_list_encode(1, 1), "PARAM_VALUE")
    store = rig.sim.parameters
    assert len(replies) == len(store)
    assert [m.param_index for m in replies] == list(range(len(store)))
    assert {m.param_count for m in replies} == {len(store)}
    assert [m.param_id for m in replies] == [p.name for p in store]


def test_param_read_by_name_and_index(rig):
    store = rig.sim.parameters
    # param_id arrives NUL-padded; anything after the first NUL is not part of the name.
    message = rig.api.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T\0\0x", -1)
    [value] = rig.exchange(rig.api, message, "PARAM_VALUE")
    assert (value.param_id, value.param_value, value.param_index) == ("COM_OF_LOSS_T", 1.0,
                                                                      store.index_of("COM_OF_LOSS_T"))
    [value] = rig.exchange(rig.api, rig.api.mav.param_request_read_encode(1, 1, b"", 0), "PARAM_VALUE")
    assert value.param_id == store.by_index(0).name
    assert rig.exchange(rig.api, rig.api.mav.param_request_read_encode(1, 1, b"NO_SUCH", -1), "PARAM_VALUE") == []
    assert rig.exchange(rig.api, rig.api.mav.param_request_read_encode(1, 1, b"", 999), "PARAM_VALUE") == []


def test_param_set_of_writable_read_only_and_out_of_range(rig):
    store = rig.sim.parameters
    [echo] = rig.exchange(rig.api, rig.api.mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 2.5, 9), "PARAM_VALUE")
    assert (echo.param_id, echo.param_value) == ("MIS_TAKEOFF_ALT", 2.5)
    assert store["MIS_TAKEOFF_ALT"] == 2.5

    rig.api.receive()
    rig.api.send(rig.api.mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 50.0, 9))
    rig.api.send(rig.api.mav.param_set_encode(1, 1, b"AP_POS_P", 1.0, 9))
    rig.api.send(rig.api.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", math.nan, 9))
    rig.tick()
    replies = rig.api.receive()
    echoes = [(m.param_id, m.param_value) for m in replies if m.get_type() == "PARAM_VALUE"]
    assert echoes == [("MIS_TAKEOFF_ALT", 2.5), ("AP_POS_P", pytest.approx(0.24)), ("COM_OF_LOSS_T", 1.0)]
    texts = statustexts(replies)
    assert any("read-only" in text for text in texts)
    assert sum("outside" in text for text in texts) == 2
    assert (store["MIS_TAKEOFF_ALT"], store["AP_POS_P"], store["COM_OF_LOSS_T"]) == (2.5, 0.24, 1.0)


def bytewise(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


def from_bytewise(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]


def test_px4_integer_parameters_are_bytewise(rig):
    int32 = mavlink.MAV_PARAM_TYPE_INT32
    [value] = rig.exchange(rig.api, rig.api.mav.param_request_read_encode(1, 1, b"SYS_AUTOSTART", -1), "PARAM_VALUE")
    assert value.param_type == int32
    assert from_bytewise(value.param_value) == 4901
    [echo] = rig.exchange(rig.api, rig.api.mav.param_set_encode(1, 1, b"COM_OBL_RC_ACT", bytewise(3), int32),
                          "PARAM_VALUE")
    assert from_bytewise(echo.param_value) == 3
    assert rig.sim.parameters["COM_OBL_RC_ACT"] == 3.0


def test_ardupilot_integer_parameters_are_cast(copter):
    int32 = mavlink.MAV_PARAM_TYPE_INT32
    [value] = copter.exchange(copter.api, copter.api.mav.param_request_read_encode(1, 1, b"SYS_AUTOSTART", -1),
                              "PARAM_VALUE")
    assert value.param_value == 4901.0
    [echo] = copter.exchange(copter.api, copter.api.mav.param_set_encode(1, 1, b"COM_OBL_RC_ACT", 5.0, int32),
                             "PARAM_VALUE")
    assert echo.param_value == 5.0
    assert copter.sim.parameters["COM_OBL_RC_ACT"] == 5.0
    message = copter.api.mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0,
                                                 0, 0, 0)
    [version] = copter.exchange(copter.api, message, "AUTOPILOT_VERSION")
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert not version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE


# ---- missions, ping, timesync -----------------------------------------------------------------


@pytest.mark.parametrize("mission_type", [mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                                          mavlink.MAV_MISSION_TYPE_RALLY])
def test_mission_lists_are_empty(rig, mission_type):
    [reply] = rig.exchange(rig.api, rig.api.mav.mission_request_list_encode(1, 1, mission_type), "MISSION_COUNT")
    assert (reply.count, reply.mission_type, reply.target_system, reply.target_component) == (0, mission_type, 255, 190)


def test_mission_uploads_and_clear(rig):
    [ack] = rig.exchange(rig.api, rig.api.mav.mission_count_encode(1, 1, 3, 0), "MISSION_ACK")
    assert (ack.type, ack.target_system) == (mavlink.MAV_MISSION_UNSUPPORTED, 255)
    [ack] = rig.exchange(rig.api, rig.api.mav.mission_count_encode(1, 1, 0, 1), "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, 1)
    [ack] = rig.exchange(rig.api, rig.api.mav.mission_clear_all_encode(1, 1, 0), "MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED


def test_ping_is_answered_to_the_requester(rig):
    [pong] = rig.exchange(rig.api, rig.api.mav.ping_encode(123456789, 7, 0, 0), "PING")
    assert (pong.time_usec, pong.seq, pong.target_system, pong.target_component) == (123456789, 7, 255, 190)
    assert rig.exchange(rig.api, rig.api.mav.ping_encode(1, 8, 1, 1), "PING") == []  # a response, not a request


def test_timesync_is_answered_with_simulated_time(rig):
    [reply] = rig.exchange(rig.api, rig.api.mav.timesync_encode(0, 424242), "TIMESYNC")
    assert (reply.tc1, reply.ts1) == (rig.sim.time_us * 1000, 424242)
    assert rig.exchange(rig.api, rig.api.mav.timesync_encode(5, 6), "TIMESYNC") == []


# ---- offboard ---------------------------------------------------------------------------------


def setpoint(client, x, y, z, yaw=0.0, mask=POSITION_ONLY_WITH_YAW, frame=mavlink.MAV_FRAME_LOCAL_NED, target=(1, 1)):
    return client.mav.set_position_target_local_ned_encode(0, *target, frame, mask, x, y, z, 0, 0, 0, 0, 0, 0, yaw, 0)


def test_offboard_setpoints_reach_the_commander(rig):
    rig.exchange(rig.api, setpoint(rig.api, 1.0, 2.0, -1.5, yaw=0.5))
    offboard = rig.commander.offboard
    assert offboard.position.tolist() == [1.0, 2.0, -1.5]
    assert offboard.yaw == 0.5
    rig.exchange(rig.api, setpoint(rig.api, 1.0, 2.0, -1.0, yaw=0.5, mask=POSITION_ONLY_WITH_YAW | 0x400))
    assert rig.commander.offboard.yaw is None
    assert rig.command(rig.api, mavlink.MAV_CMD_DO_SET_MODE, 1, 6).result == mavlink.MAV_RESULT_ACCEPTED
    assert rig.last_heartbeat().custom_mode == 393216


IGNORE_VELOCITY = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
                   | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
IGNORE_ACCELERATION = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
                       | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
IGNORE_YAW = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
IGNORE_YAW_RATE = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
IGNORE_POSITION = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                   | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
ALL_WITH_YAW = IGNORE_YAW_RATE  # position, velocity, acceleration and yaw
POSITION_VELOCITY_YAW_RATE = IGNORE_ACCELERATION | IGNORE_YAW


def full_setpoint(client, mask, position, velocity=(0.0, 0.0, 0.0), acceleration=(0.0, 0.0, 0.0), yaw=0.0,
                  yaw_rate=0.0):
    return client.mav.set_position_target_local_ned_encode(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, *position,
                                                           *velocity, *acceleration, yaw, yaw_rate)


def f32(values):
    return [float(np.float32(v)) for v in values]


def test_position_velocity_acceleration_setpoints_are_flown_with_their_feed_forward(rig):
    rig.exchange(rig.api, full_setpoint(rig.api, ALL_WITH_YAW, (1.0, 2.0, -1.5), (0.5, -0.25, 0.1), (0.2, 0.0, -0.3),
                                        yaw=0.5, yaw_rate=9.0))
    offboard = rig.commander.offboard
    assert offboard.position.tolist() == [1.0, 2.0, -1.5]
    assert offboard.velocity.tolist() == f32((0.5, -0.25, 0.1))
    assert offboard.acceleration.tolist() == f32((0.2, 0.0, -0.3))
    assert offboard.yaw == 0.5
    assert offboard.yaw_rate is None  # ignored by its bit, whatever the field holds
    rig.exchange(rig.api, full_setpoint(rig.api, POSITION_VELOCITY_YAW_RATE, (1.0, 2.0, -1.0), (0.3, 0.0, 0.0),
                                        (math.nan, math.nan, math.nan), yaw=math.nan, yaw_rate=0.25))
    offboard = rig.commander.offboard
    assert offboard.velocity.tolist() == f32((0.3, 0.0, 0.0))
    assert offboard.acceleration is None and offboard.yaw is None  # the NaNs were in ignored fields
    assert offboard.yaw_rate == 0.25


def test_position_and_yaw_mask_is_flown_as_before(rig):
    # 0x09F8 (MAVSDK's set_position_ned, the companion's stream): garbage in the ignored fields
    # changes nothing, and no feed-forward comes with it.
    rig.exchange(rig.api, full_setpoint(rig.api, POSITION_ONLY_WITH_YAW, (1.0, 2.0, -1.5), (math.nan, 5.0, 1e9),
                                        (math.inf, 0.0, 0.0), yaw=0.5, yaw_rate=math.nan))
    offboard = rig.commander.offboard
    assert offboard.position.tolist() == [1.0, 2.0, -1.5] and offboard.yaw == 0.5
    assert offboard.feed_forward() == frozenset()
    assert rig.endpoint.stats["ignored"] == 0


def test_setpoints_the_autopilot_cannot_fly_are_ignored(rig):
    rig.exchange(rig.api, setpoint(rig.api, 1.0, 1.0, -1.0))
    before = rig.commander.offboard
    texts = []
    for message in (
        setpoint(rig.api, 0, 0, 0, mask=VELOCITY_ONLY),
        setpoint(rig.api, 0, 0, 0, mask=VELOCITY_ONLY),
        setpoint(rig.api, 0, 0, 0, mask=IGNORE_POSITION | IGNORE_VELOCITY | IGNORE_YAW_RATE),  # acceleration only
        setpoint(rig.api, 2.0, 2.0, -1.0, mask=ALL_WITH_YAW | mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET),
        setpoint(rig.api, 2.0, 2.0, -1.0, mask=ALL_WITH_YAW | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE),
        setpoint(rig.api, 2.0, 2.0, -1.0, mask=ALL_WITH_YAW | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE),
        full_setpoint(rig.api, ALL_WITH_YAW, (2.0, 2.0, -1.0), velocity=(math.nan, 0.0, 0.0)),
        full_setpoint(rig.api, ALL_WITH_YAW, (2.0, 2.0, -1.0), acceleration=(1e6, 0.0, 0.0)),
        full_setpoint(rig.api, POSITION_VELOCITY_YAW_RATE, (2.0, 2.0, -1.0), yaw_rate=math.inf),
        setpoint(rig.api, 2.0, 2.0, -1.0, frame=mavlink.MAV_FRAME_LOCAL_OFFSET_NED),
        setpoint(rig.api, math.nan, 2.0, -1.0),
        setpoint(rig.api, 2.0, 2.0, math.inf),
        setpoint(rig.api, 2.0, 2.0, -1.0, target=(3, 1)),
        rig.api.mav.set_position_target_global_int_encode(0, 1, 1, 6, 0x09F8, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0),
    ):
        texts += statustexts(rig.exchange(rig.api, message))
    assert rig.commander.offboard is before
    warnings = [text for text in texts if text.startswith("Offboard: flies position")]
    assert len(warnings) == 1 and "vel" in warnings[0] and "acc" in warnings[0]  # once, saying what is flown
    assert all(len(text) < 50 for text in texts)  # one chunk: also whole on MAVLink-1-era displays


# ---- hostile input ----------------------------------------------------------------------------


def arm_packet(client) -> bytes:
    return client.packet(client.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0,
                                                        0, 0))


def unknown_message_packet() -> bytes:
    header = struct.pack("<BBBBBBBHB", 0xFD, 4, 0, 0, 0, 255, 190, 50_000, 0)
    return header + b"\1\2\3\4" + b"\0\0"


def test_hostile_bytes_never_raise_nor_move_the_vehicle(rig):
    rng = random.Random(7)
    commander = rig.commander
    bad_crc = bytearray(arm_packet(rig.api))
    bad_crc[-1] ^= 0xFF
    datagrams = [
        bytes(rng.getrandbits(8) for _ in range(300)),
        bytes([0xFD]) + bytes(rng.getrandbits(8) for _ in range(40)),
        bytes(bad_crc),
        arm_packet(rig.api)[:-5],
        arm_packet(rig.api)[:9],
        bytes([0xFD, 0xFF, 0x00]),
        bytes([0xFD, 10, 0xFE, 0, 0, 255, 190, 76, 0, 0]) + bytes(12),  # unknown incompat flags
        unknown_message_packet(),
        b"",
        b"\xfe" * 60000,
    ] + [bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 280))) for _ in range(200)]
    for data in datagrams:
        rig.api.send_raw(data)
    rig.tick(3)
    assert not commander.armed
    assert commander.mode == FlightMode.HOLD
    assert commander.offboard.position is None
    stats = rig.endpoint.stats
    assert stats["bad"] >= 8 and stats["unknown"] >= 1
    assert stats["errors"] == 0

    # The truncated packets left nothing behind that could corrupt the next good one.
    rig.api.send_raw(arm_packet(rig.api)[:20])
    ack = rig.command(rig.api, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED


def test_garbage_around_a_good_packet_in_one_datagram(rig):
    rig.api.receive()
    rig.api.send_raw(b"\x00\x01garbage" + arm_packet(rig.api))
    rig.tick()
    assert rig.commander.armed
    assert count(rig.api.receive(), "COMMAND_ACK") == 1


def test_nan_and_out_of_range_commands_are_denied(rig):
    cases = [
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (math.nan,)),
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (math.inf,)),
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (2.0,)),
        (mavlink.MAV_CMD_DO_SET_MODE, (math.nan, math.nan, math.nan)),
        (mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, math.inf)),
        (mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, -math.inf)),
        (mavlink.MAV_CMD_REQUEST_MESSAGE, (math.inf,)),
    ]
    for command, params in cases:
        assert rig.command(rig.api, command, *params).result == mavlink.MAV_RESULT_DENIED, (command, params)
    # Out-of-range take-off heights are the commander's to refuse; arm first so it gets that far.
    rig.command(rig.api, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert rig.command(rig.api, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1e9).result == mavlink.MAV_RESULT_DENIED
    assert rig.commander.mode == FlightMode.HOLD
    assert rig.commander.landed_state == LandedState.ON_GROUND
    assert rig.endpoint.stats["errors"] == 0


def test_mavlink1_input_is_understood(rig):
    # pymavlink's mavutil speaks MAVLink 1 until it has heard a MAVLink 2 packet.
    rig.api.receive()
    message = rig.api.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    rig.api.send_raw(message.pack(rig.api.mav, force_mavlink1=True))
    rig.tick()
    acks = [m for m in rig.api.receive() if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [mavlink.MAV_RESULT_ACCEPTED]
    assert acks[0].get_msgbuf()[0] == mavlink.PROTOCOL_MARKER_V2  # answered in MAVLink 2


def test_our_own_echo_is_ignored(rig):
    echo = Client(rig.api.port, system=1, component=1)
    try:
        echo.send(echo.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        rig.tick()
        assert not rig.commander.armed
        assert count(echo.receive(), "COMMAND_ACK") == 0
    finally:
        echo.close()


def test_send_errors_are_swallowed():
    # Broadcasting without SO_BROADCAST fails in sendto() with EACCES, every time.
    sim = FakeSim("px4")
    endpoint = MavlinkEndpoint(sim, [LinkSpec("gcs", ("127.0.0.1", 0), ("255.255.255.255", 14550))])
    try:
        for _ in range(TICKS_PER_SECOND):
            sim.time_us += TICK_US
            endpoint.service()
        assert endpoint.stats["send_errors"] > 50
        assert endpoint.stats["errors"] == 0
    finally:
        endpoint.close()


# ---- signing ----------------------------------------------------------------------------------


def test_signing_drops_unsigned_packets_and_signs_its_own():
    signed = Rig("px4", signing_key=KEY)
    try:
        signed.tick()
        stranger = Client(signed.api.port)  # no key
        try:
            stranger.send(stranger.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0,
                                                           0, 0, 0))
            stranger.send(stranger.mav.radio_status_encode(200, 190, 90, 80, 60, 0, 0))
            signed.tick()
            assert not signed.commander.armed
            assert count(stranger.receive(), "COMMAND_ACK") == 0
            assert signed.endpoint.stats["packets"] == 1  # only RADIO_STATUS got in
        finally:
            stranger.close()

        # The client has the key and accepts nothing unsigned: what it decodes was signed by us.
        ack = signed.command(signed.api, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED and ack._signed
        assert signed.commander.armed
        signed.api.receive()
        signed.tick(TICKS_PER_SECOND)
        received = signed.api.receive()
        assert count(received, "ATTITUDE") == 50 and all(m._signed for m in received)
    finally:
        signed.close()


def test_an_unsigned_message_never_makes_a_peer_of_a_signed_vehicle():
    """RADIO_STATUS is the one message signing lets through unsigned: strangers sending it from more
    ports than the peer table holds get no telemetry, and a genuine client that comes later does."""
    signed = Rig("px4", signing_key=KEY)
    strangers = [Client(signed.api.port) for _ in range(MAX_PEERS + 4)]
    genuine = Client(signed.api.port, system=245, key=KEY)
    genuine.mav.signing.timestamp = int((time.time() - 1_420_070_400) * 100_000)  # a new stream: near now
    signed.clients += strangers + [genuine]
    try:
        signed.tick()
        for stranger in strangers:
            stranger.send(stranger.mav.radio_status_encode(200, 190, 90, 80, 60, 0, 0))
            signed.tick()
        genuine.send(genuine.mav.heartbeat_encode(6, 8, 0, 0, 4))
        signed.tick(TICKS_PER_SECOND)
        assert all(not stranger.receive() for stranger in strangers)
        assert count(genuine.receive(), "ATTITUDE") == 50
    finally:
        signed.close()


def test_a_full_peer_table_forgets_its_stalest_peer_for_a_new_one(rig):
    """Peers are kept per link up to MAX_PEERS; one more takes the place of the one heard from
    longest ago, not of one that still talks (nor of the default peer)."""
    talking = [Client(rig.gcs.port, system=200 + i) for i in range(MAX_PEERS)]
    newcomer = Client(rig.gcs.port, system=199)
    rig.clients += talking + [newcomer]  # closed with the rig
    for client in talking:  # talking[0] is heard first, then never again
        client.send(client.mav.heartbeat_encode(6, 8, 0, 0, 4))
        rig.tick()
    for client in talking[1:]:
        client.send(client.mav.heartbeat_encode(6, 8, 0, 0, 4))
    rig.tick()
    newcomer.send(newcomer.mav.heartbeat_encode(6, 8, 0, 0, 4))
    rig.tick()
    for client in rig.clients:
        client.receive()
    rig.tick(TICKS_PER_SECOND)
    assert count(newcomer.receive(), "ATTITUDE") == 50
    assert count(talking[0].receive(), "ATTITUDE") == 0
    assert all(count(client.receive(), "ATTITUDE") == 50 for client in talking[1:])


def test_signing_key_must_be_32_bytes():
    with pytest.raises(ValueError):
        MavlinkEndpoint(FakeSim("px4"), [LinkSpec("api", ("127.0.0.1", 0), None)], signing_key=b"short")
