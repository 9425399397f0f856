"""The vehicle link's pure parts: connection strings and the vehicle clock."""

import struct
import time

import pytest

from ilc_companion.link.clocks import VehicleClock
from ilc_companion.link.errors import LinkError
from ilc_companion.link.status import VehicleStatus
from ilc_companion.link.connection import ConnectionStringError, parse_connection


@pytest.mark.parametrize("text, kind, pymavlink, mavsdk", [
    ("udpin:0.0.0.0:14540", "udpin", "udpin:0.0.0.0:14540", "udpin://0.0.0.0:14540"),
    ("udpin://0.0.0.0:14540", "udpin", "udpin:0.0.0.0:14540", "udpin://0.0.0.0:14540"),
    ("udp://:14540", "udpin", "udpin:0.0.0.0:14540", "udpin://0.0.0.0:14540"),
    ("tcp:127.0.0.1:5760", "tcpout", "tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
    ("tcpout://127.0.0.1:5760", "tcpout", "tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
    ("udpout:10.0.0.2:14550", "udpout", "udpout:10.0.0.2:14550", "udpout://10.0.0.2:14550"),
    ("/dev/ttyACM0,57600", "serial", "/dev/ttyACM0", "serial:///dev/ttyACM0:57600"),
    ("/dev/ttyUSB1", "serial", "/dev/ttyUSB1", "serial:///dev/ttyUSB1:57600"),
    ("serial:///dev/ttyACM0:921600", "serial", "/dev/ttyACM0", "serial:///dev/ttyACM0:921600"),
])
def test_both_connection_string_forms(text, kind, pymavlink, mavsdk):
    connection = parse_connection(text)
    assert connection.kind == kind
    assert connection.pymavlink()[0] == pymavlink
    assert connection.mavsdk() == mavsdk


@pytest.mark.parametrize("text, why", [
    ("", "empty"), ("foo", "not understood"), ("http://x:80", "unknown scheme 'http'"),
    ("udpin:0.0.0.0:99999", "outside 1..65535"), ("tcp:host", "HOST:PORT"), ("udpout::14550", "vehicle's address"),
    ("serial:///dev/ttyACM0:fast", "baud rate"), ("/dev/ttyACM0,0", "baud rate"),
])
def test_bad_connection_strings_name_the_problem_and_the_fix(text, why):
    with pytest.raises(ConnectionStringError, match=why) as caught:
        parse_connection(text)
    assert "udpin:0.0.0.0:14540" in str(caught.value)  # the fix: what to write instead


def test_vehicle_clock_measures_speed_and_anchors_on_the_least_delayed_sample():
    clock = VehicleClock()
    with pytest.raises(LinkError):
        clock.now()
    # A vehicle at 10x: telemetry every 2 ms of wall, one sample in three delayed by 5 ms.
    for i in range(400):
        wall = 100.0 + 0.002 * i
        delay = 0.005 if i % 3 == 0 else 0.0
        clock.observe(10.0 + 0.02 * i - 10 * delay, wall)
    assert clock.speed == pytest.approx(10.0, rel=0.01)
    # A later pace (the SITL re-anchored at 5x) takes over within the measuring span.
    for i in range(1, 800):
        clock.observe(18.0 + 0.01 * i, 100.8 + 0.002 * i)
    assert clock.speed == pytest.approx(5.0, rel=0.01)


def test_vehicle_clock_speed_ignores_a_moment_the_vehicle_was_held():
    clock = VehicleClock()
    vehicle = 40.0
    for i in range(100):  # 1x, a report every 10 ms; 100 ms of it the simulator held its time
        wall = 3.0 + 0.01 * i
        if not 40 <= i < 50:
            vehicle += 0.01
        clock.observe(vehicle, wall)
    # Over the second, vehicle time ran 0.9 s: a slope over it would schedule 10 % late.
    assert clock.speed == pytest.approx(1.0, abs=1e-9)


def test_vehicle_clock_stops_just_past_the_next_report_after_the_vehicle_went_quiet():
    clock = VehicleClock()
    for i in range(50):  # 50 Hz telemetry at 2x: two streams sent together every 10 ms of wall
        for _ in range(2):
            clock.observe(20.0 + 0.02 * i, 5.0 + 0.01 * i)
    assert clock.interval == pytest.approx(0.02)  # the second stream's stamps tell nothing new
    newest = 20.0 + 0.02 * 49
    assert clock.now(wall=5.49 + 0.005) == pytest.approx(newest + 0.01, abs=1e-9)
    # The vehicle paused (a simulator held, a VM stalled): 0.5 s of wall later the clock reads
    # 1.5 report intervals (30 ms) past the newest report, not the 1 s of extrapolation.
    assert clock.now(wall=5.49 + 0.5) == pytest.approx(newest + 0.03, abs=1e-9)
    clock.lead_intervals = 1.0  # then one interval and 3 wall ms, 6 ms at 2x
    assert clock.now(wall=5.49 + 0.5) == pytest.approx(newest + 0.026, abs=1e-9)
    clock.lead_jitter = 0.1
    assert clock.now(wall=5.49 + 0.5) == pytest.approx(newest + 0.22, abs=1e-9)


def test_vehicle_clock_anchors_after_a_pause_on_reports_from_after_it():
    clock = VehicleClock()
    for i in range(50):  # 1x, a report every 10 ms
        clock.observe(30.0 + 0.01 * i, 2.0 + 0.01 * i)
    # The machine pauses 100 ms (the simulator with it: its time slips); just after, the reports
    # from before would put the clock 15 ms (the lead cap) ahead of a vehicle that barely moved.
    assert clock.now(wall=2.49 + 0.1) == pytest.approx(30.49 + 0.015, abs=1e-9)
    clock.paused(2.59)
    assert clock.stale()  # nothing from after the pause yet: worth waiting for a report
    clock.observe(30.50, 2.592)
    assert not clock.stale()
    assert clock.now(wall=2.593) == pytest.approx(30.501, abs=3e-4)  # 1 ms on from the fresh report


def test_vehicle_clock_follows_a_vehicle_whose_time_slipped_while_its_reports_stopped():
    clock = VehicleClock()
    for i in range(50):  # 1x, a report every 10 ms
        clock.observe(30.0 + 0.01 * i, 2.0 + 0.01 * i)
    # The simulator was descheduled for 40 ms and its time slipped: its next report is only 10 ms
    # on. The reports before the gap would put the clock 15 ms (the lead cap) ahead of it.
    clock.observe(30.50, 2.53)
    assert clock.now(wall=2.531) == pytest.approx(30.501, abs=3e-4)
    # Reports that keep coming on time do not reset anything.
    steady = VehicleClock()
    for i in range(50):
        steady.observe(30.0 + 0.01 * i, 2.0 + 0.01 * i + (0.004 if i % 5 == 0 else 0.0))
    assert steady.now(wall=2.495) == pytest.approx(30.495, abs=3e-4)


def test_vehicle_clock_starts_over_when_the_vehicle_reboots():
    clock = VehicleClock()
    for i in range(100):
        clock.observe(50.0 + 0.01 * i, 10.0 + 0.01 * i)
    clock.observe(0.5, 11.0)
    assert len(clock._samples) == 1


NAN = float("nan")


@pytest.mark.parametrize("position, yaw, motion", [
    ((NAN, 0.0, -1.0), 0.0, {}), ((0.0, 0.0, -1.0), float("inf"), {}), ((0.0, 1e39, -1.0), 0.0, {}),
    ((0.0, 0.0, -1.0), 0.0, {"velocity_ned": (0.0, NAN, 0.0)}),
    ((0.0, 0.0, -1.0), 0.0, {"velocity_ned": (1.0, 0.0, 0.0), "acceleration_ned": (0.0, 0.0, 1e39)}),
    ((0.0, 0.0, -1.0), 0.0, {"velocity_ned": (1.0, 0.0, 0.0), "yaw_rate": float("-inf")}),
])
def test_a_setpoint_that_is_not_finite_never_reaches_the_wire(position, yaw, motion):
    import socket

    from pymavlink.dialects.v20 import common as mavlink

    from ilc_companion.link.connection import Connection
    from ilc_companion.link.pymavlink_link import PymavlinkLink

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as vehicle:
        vehicle.bind(("127.0.0.1", 0))
        vehicle.settimeout(0.3)
        link = PymavlinkLink(Connection("udpout", "127.0.0.1", vehicle.getsockname()[1]))
        try:
            link.send_setpoint((0.0, 0.0, -1.0), 0.0)  # a finite one goes out: the socket hears it
            assert vehicle.recv(300)
            with pytest.raises(LinkError, match="not a finite float32"):
                link.send_setpoint(position, yaw, **motion)
            with pytest.raises(LinkError, match="positive finite height"):
                link.takeoff(float("nan"))
            # The keep-alive re-sends the last setpoint taken: the finite one, never the refused one.
            parser = mavlink.MAVLink(None)
            heard = []
            try:
                while len(heard) < 5:
                    heard += parser.parse_buffer(vehicle.recv(300)) or []
            except socket.timeout:
                pass
            setpoints = [m for m in heard if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
            assert setpoints and all((m.x, m.y, m.z, m.yaw) == (0.0, 0.0, -1.0, 0.0) for m in setpoints), heard
        finally:
            link.close()


@pytest.mark.slow  # a fresh interpreter
def test_the_links_speak_mavlink_2_whoever_imported_pymavlink_first():
    """A program (a benchmark, a user's script) that imported pymavlink before the companion, without
    MAVLINK20 set, still gets MAVLink 2 and ArduPilot's messages on every link."""
    import os
    import subprocess
    import sys

    script = ("from pymavlink import mavutil\n"
              "assert mavutil.mavlink.WIRE_PROTOCOL_VERSION == '1.0'\n"
              "from ilc_companion.link import pymavlink_link, mavsdk_link\n"
              "assert mavutil.mavlink.WIRE_PROTOCOL_VERSION == '2.0', mavutil.mavlink\n"
              "assert pymavlink_link.mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT\n")
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-2000:]


@pytest.mark.parametrize("text, armed", [
    ("Armed by external command", True), ("[cmd] Disarmed by RC", False),  # PX4
    ("Arming motors", True), ("Disarming motors", False), ("ARMING MOTORS", True),  # ArduCopter
    ("Armed", True), ("Disarmed: auto-disarmed after landing", False),  # the bundled SITL
])
def test_a_vehicle_that_says_it_armed_or_disarmed_is_believed_at_once(text, armed):
    status = VehicleStatus(now=lambda: 0.0)
    status.heard_heartbeat_armed(not armed)
    status.said(text)
    assert status.armed is armed and text in status.armed_by


@pytest.mark.parametrize("text", ["Arming denied: not landed", "PreArm: Throttle too high", "Arm: check GPS",
                                  "Disarming denied: vehicle is in the air", "Preflight Fail: armed state unknown"])
def test_texts_about_arming_that_change_nothing_are_not_arming(text):
    status = VehicleStatus(now=lambda: 0.0)
    status.said(text)
    assert not status.armed and status.armed_by == "heartbeat"


def test_an_accepted_arm_outlives_the_one_heartbeat_sent_before_it_but_not_two():
    status = VehicleStatus(now=lambda: 0.0)
    status.heard_heartbeat_armed(False)
    status.heard_armed(True, "it accepted arming")
    assert status.armed and not status.armed_confirmed
    status.heard_heartbeat_armed(False)  # composed before the vehicle published its new state
    assert status.armed
    status.heard_heartbeat_armed(False)  # the vehicle's word since: it did not arm after all
    assert not status.armed and status.armed_by == "heartbeat"
    status.heard_armed(True, "it accepted arming")
    status.heard_heartbeat_armed(True)
    assert status.armed_confirmed


def test_a_disarm_in_the_air_is_not_undone_by_the_land_detector_or_a_late_heartbeat():
    status = VehicleStatus(now=lambda: 0.0)
    status.heard_landed("on_ground")
    status.heard_landed("in_air")  # leaving the ground: armed, whatever the heartbeat has not said yet
    assert status.armed and status.armed_by == "it took off"
    status.heard_heartbeat_armed(True)
    status.said("Disarmed by external command")
    status.heard_heartbeat_armed(True)  # on its way before the disarm
    status.heard_landed("in_air")  # the land detector lags a falling vehicle
    assert not status.armed


def test_the_type_mask_says_which_motion_is_sent():
    import socket

    from pymavlink.dialects.v20 import common as mavlink

    from ilc_companion.link.connection import Connection
    from ilc_companion.link.pymavlink_link import PymavlinkLink

    sent = [({}, 0x09F8), ({"velocity_ned": (1.0, 2.0, 0.0), "yaw_rate": 0.5}, 0x01C0),
            ({"velocity_ned": (1.0, 2.0, 0.0), "acceleration_ned": (0.5, 0.0, -0.1), "yaw_rate": 0.5}, 0x0000)]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as vehicle:
        vehicle.bind(("127.0.0.1", 0))
        vehicle.settimeout(0.5)
        link = PymavlinkLink(Connection("udpout", "127.0.0.1", vehicle.getsockname()[1]))
        parser = mavlink.MAVLink(None)
        try:
            for motion, mask in sent:
                link.send_setpoint((1.0, 2.0, -1.0), 0.25, **motion)
                message = next(m for m in iter(lambda: (parser.parse_buffer(vehicle.recv(300)) or [None])[0], 0)
                               if m is not None and m.get_type() == "SET_POSITION_TARGET_LOCAL_NED")
                assert message.type_mask == mask
                assert (message.vx, message.vy, message.yaw_rate) == ((1.0, 2.0, 0.5) if motion else (0.0, 0.0, 0.0))
                assert message.afx == (0.5 if "acceleration_ned" in motion else 0.0)
        finally:
            link.close()


def test_what_the_vehicle_says_it_tracks_is_read_from_its_type_mask():
    from pymavlink.dialects.v20 import common as mavlink

    from ilc_companion.link.connection import Connection
    from ilc_companion.link.pymavlink_link import PymavlinkLink

    link = PymavlinkLink(Connection("udpout", "127.0.0.1", 9))
    try:
        for mask, velocity, acceleration in ((0x0000, True, True), (0x09F8, False, False), (0x01C0, True, False)):
            echo = mavlink.MAVLink_position_target_local_ned_message(
                12_500, mavlink.MAV_FRAME_LOCAL_NED, mask, 0, 0, -1, 1, 0, 0, 0, 0, 0, 0, 0)
            link._handle(echo, ("127.0.0.1", 14540))
            said = link.status.setpoint_echo
            assert (said.time, said.uses_velocity, said.uses_acceleration) == (12.5, velocity, acceleration)
    finally:
        link.close()


def test_a_vehicle_that_ignores_the_feed_forward_is_said_once():
    from types import SimpleNamespace

    from ilc_companion.flight import Flight
    from ilc_companion.link.status import SetpointEcho
    from ilc_companion.missions import load_mission

    said = []
    status = VehicleStatus(now=lambda: 0.0)
    flight = Flight(SimpleNamespace(status=status), load_mission("lemniscate-fast"), progress=said.append)
    flight._warn_if_feed_forward_ignored(10.0)  # nothing echoed: nothing judged
    status.setpoint_echo = SetpointEcho(9.0, False, False)
    flight._warn_if_feed_forward_ignored(10.0)  # an echo from before the stream: not of this path
    status.setpoint_echo = SetpointEcho(11.0, True, True)
    flight._warn_if_feed_forward_ignored(10.0)
    assert said == []
    status.setpoint_echo = SetpointEcho(12.0, True, False)
    flight._warn_if_feed_forward_ignored(10.0)
    flight._warn_if_feed_forward_ignored(10.0)
    assert len(said) == 1 and "ignores the acceleration sent with each setpoint" in said[0]["warning"]


def test_an_arm_answer_counts_only_as_the_answer_to_the_companion_s_own_arm():
    from pymavlink.dialects.v20 import common as mavlink

    from ilc_companion.link.connection import Connection
    from ilc_companion.link.pymavlink_link import COMPANION_COMPID, PymavlinkLink

    link = PymavlinkLink(Connection("udpout", "127.0.0.1", 9))
    accepted = mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 255, COMPANION_COMPID)
    try:
        link._handle(accepted)  # nobody asked: a ground station's disarm, or a stranger's
        assert not link.status.armed
        link._arm_unanswered = True
        link._handle(mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 255, 190))
        assert not link.status.armed  # QGroundControl's (system 255, component 190)
        link._handle(accepted)
        assert link.status.armed and link.status.armed_by == "it accepted arming"
        link.status.heard_heartbeat_armed(True)
        link._handle(accepted)  # a second answer, unasked: no event, so a later disarmed heartbeat counts
        link.status.heard_heartbeat_armed(False)
        assert not link.status.armed
    finally:
        link.close()


def test_the_vehicle_s_ids_from_another_address_are_not_the_vehicle():
    from pymavlink.dialects.v20 import common as mavlink

    from ilc_companion.link.connection import Connection
    from ilc_companion.link.pymavlink_link import PymavlinkLink

    link = PymavlinkLink(Connection("udpout", "127.0.0.1", 9))
    heartbeat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                  mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 0, 4, 3)
    heartbeat._header = mavlink.MAVLink_header(0, srcSystem=1, srcComponent=1)
    try:
        link._handle(heartbeat, ("127.0.0.1", 14580))
        assert link.status.armed
        disarmed = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4, 3)
        disarmed._header = mavlink.MAVLink_header(0, srcSystem=1, srcComponent=1)
        link._handle(disarmed, ("127.0.0.1", 50000))  # a stranger
        assert link.status.armed
        link._handle(disarmed, ("127.0.0.1", 14580))
        assert not link.status.armed
    finally:
        link.close()


def test_a_disarm_only_said_ends_a_flight_only_when_a_limit_breaks_or_the_heartbeat_agrees():
    from types import SimpleNamespace

    from ilc_companion.flight import Flight
    from ilc_companion.missions import load_mission
    from ilc_companion.plant import VehicleDisarmed

    status = VehicleStatus(now=lambda: 0.0)
    status.heard_heartbeat_armed(True)
    flight = Flight(SimpleNamespace(status=status), load_mission("lemniscate"))
    flight._armed_by_companion = True
    status.said("Disarmed by external command")
    flight._check_armed()  # said, perhaps by anyone: the flight goes on
    with pytest.raises(VehicleDisarmed, match="it said 'Disarmed by external command', and then the vehicle left"):
        flight._check_armed("the vehicle left the fence at row 3")
    status.heard_heartbeat_armed(False)
    status.heard_heartbeat_armed(False)
    with pytest.raises(VehicleDisarmed, match="disarmed in flight"):
        flight._check_armed()


def test_a_tlog_on_the_vehicle_s_clock_is_anchored_on_the_epoch_and_never_goes_back(tmp_path):
    from ilc_companion.link.tlog import TlogWriter

    vehicle = [None]
    writer = TlogWriter(lambda: vehicle[0])
    writer.start(tmp_path / "a.tlog")
    before = time.time()
    writer.write(b"\xfd")  # the vehicle's time not known yet: the wall's
    vehicle[0] = 100.0
    writer.write(b"\xfd")  # known: the epoch now, at vehicle time 100 s
    vehicle[0] = 150.0
    writer.write(b"\xfd")  # 50 s of the vehicle's later, however little wall time passed
    vehicle[0] = 149.0
    writer.write(b"\xfd")  # a clock that stepped back: the log does not
    after = time.time()
    writer.stop()
    data = (tmp_path / "a.tlog").read_bytes()
    stamps = [struct.unpack(">Q", data[i:i + 8])[0] / 1e6 for i in range(0, len(data), 9)]
    assert before <= stamps[0] <= stamps[1] <= after
    assert stamps[2] - stamps[1] == pytest.approx(50.0, abs=1e-5) and stamps[3] == stamps[2]
    wall = TlogWriter()  # a vehicle that keeps its own time: the wall clock
    wall.start(tmp_path / "b.tlog")
    wall.write(b"\xfd")
    wall.stop()
    assert before <= struct.unpack(">Q", (tmp_path / "b.tlog").read_bytes()[:8])[0] / 1e6 <= time.time()
