"""A PX4-offboard-style pymavlink client flies the SITL over UDP, as it would fly PX4.

The SITL runs at 5x real time (a faster clock leaves the 1 s offboard-loss timeout only
COM_OF_LOSS_T / speed of wall time to absorb any stall of the client). Every duration asserted
here is simulated time, read from the vehicle's own time_boot_ms; wall timeouts are safety nets.
"""

import math

import pytest

from sitl_process import (
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    PX4_AUTO_TAKEOFF,
    PX4_OFFBOARD,
    mavlink,
)


pytestmark = pytest.mark.sitl  # every test here flies the bundled SITL

SPEED = 5
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
TARGET = (1.0, 0.5, -1.0)
NAN = math.nan


def assert_ack(ack, result=ACCEPTED):
    assert ack.result == result, f"COMMAND_ACK {ack.command}: result {ack.result}, expected {result}"
    # Addressed to the sender (sysid 255, compid 190), as MAVSDK and pymavlink expect.
    assert (ack.target_system, ack.target_component) == (255, 190), ack


def test_px4_offboard_flight(mavlink_sitl):
    client, sitl = mavlink_sitl(speed=SPEED)

    hb = client.wait_heartbeat()
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not client.armed
    assert hb.custom_mode == PX4_AUTO_LOITER  # PX4 without RC boots into Hold
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1

    # The estimate is valid 1 s (simulated) after boot; no LOCAL_POSITION_NED before that.
    position = client.wait_position_estimate()
    assert client.sim_time >= 0.95
    assert max(abs(v) for v in position) < 0.05, position
    client.wait_msg("EXTENDED_SYS_STATE", timeout=10)
    assert client.landed_state == ON_GROUND
    client.wait_msg("SYS_STATUS", lambda m: m.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK,
                    timeout=10, what="SYS_STATUS armable (PREARM_CHECK healthy)")

    assert_ack(client.arm())
    client.wait_until(lambda: client.armed, timeout=10, sim_timeout=2, what="heartbeat armed")
    assert client.heartbeat.system_status == mavlink.MAV_STATE_ACTIVE

    # NAV_TAKEOFF with NaN altitude: climb to MIS_TAKEOFF_ALT (1.0 m), then Hold.
    heights, modes = [], set()
    client.listeners.append(lambda m: heights.append(-m.z) if m.get_type() == "LOCAL_POSITION_NED" else None)
    client.listeners.append(lambda m: modes.add(m.custom_mode) if m.get_type() == "HEARTBEAT" else None)
    assert_ack(client.command(mavlink.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN))
    client.wait_until(lambda: client.custom_mode == PX4_AUTO_LOITER and client.position[2] < -0.9,
                      timeout=20, sim_timeout=8, what="take-off complete and holding near 1 m")
    assert PX4_AUTO_TAKEOFF in modes, f"never saw AUTO_TAKEOFF in heartbeats: {modes}"
    client.sim_wait(1.0)
    assert client.landed_state == IN_AIR
    assert abs(-client.position[2] - 1.0) < 0.08, client.position
    assert max(heights) < 1.1, f"take-off overshoot: peak {max(heights):.3f} m"
    assert math.hypot(*client.position[:2]) < 0.05

    # Stream position + yaw setpoints (>= 10 Hz simulated), then switch to OFFBOARD.
    client.start_streaming(*TARGET, 0.0)
    client.sim_wait(0.3)
    assert client.setpoints_sent >= 5
    assert_ack(client.set_px4_mode(6, 0))
    client.wait_mode(PX4_OFFBOARD, timeout=10, sim_timeout=2)
    start = client.sim_time
    client.wait_until(lambda: client.distance_to(TARGET) < 0.15, timeout=20, sim_timeout=10,
                      what=f"within 0.15 m of {TARGET}")
    reached_after = client.sim_time - start
    assert 0.5 < reached_after < 10, reached_after  # 1.1 m at a 1.5 rad/s loop takes a second or more
    client.sim_wait(8.0)
    assert client.custom_mode == PX4_OFFBOARD, client.summary()
    assert client.distance_to(TARGET) < 0.06, client.position
    attitude = client.last["ATTITUDE"]
    assert abs(attitude.yaw) < 0.05 and abs(attitude.roll) < 0.05 and abs(attitude.pitch) < 0.05
    sent_rate = client.setpoints_sent / (client.sim_time - start + 0.3)
    assert sent_rate >= 10, f"client streamed at only {sent_rate:.1f} Hz simulated"

    # Land where we are; disarm follows about 2 s after touchdown.
    assert_ack(client.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, NAN))
    client.stop_streaming()
    client.wait_mode(PX4_AUTO_LAND, timeout=10, sim_timeout=2)
    client.wait_until(lambda: client.landed_state == ON_GROUND, timeout=20, sim_timeout=8, what="landed")
    touchdown = client.sim_time
    n, e, d = client.position
    assert math.hypot(n - TARGET[0], e - TARGET[1]) < 0.1, client.position
    assert abs(d) < 0.05, client.position
    client.wait_disarmed(timeout=20, sim_timeout=4)
    # COM_DISARM_LAND = 2 s; landed state and heartbeat both come at 1 Hz
    assert 0.95 <= client.sim_time - touchdown <= 3.05
    assert client.heartbeat.system_status == mavlink.MAV_STATE_STANDBY
    assert sitl.alive()


def test_commands_and_parameters(mavlink_sitl):
    client, sitl = mavlink_sitl(speed=SPEED)
    client.wait_heartbeat()
    client.wait_position_estimate()

    # Anything outside the contract's command list is UNSUPPORTED, as COMMAND_LONG and COMMAND_INT.
    assert_ack(client.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500), mavlink.MAV_RESULT_UNSUPPORTED)
    assert_ack(client.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500, use_int=True), mavlink.MAV_RESULT_UNSUPPORTED)
    assert_ack(client.command(31000, 1, 2, 3), mavlink.MAV_RESULT_UNSUPPORTED)
    # target_component 0 (pymavlink's default) is accepted.
    assert_ack(client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                              target_component=0))
    client.wait_until(lambda: "AUTOPILOT_VERSION" in client.last, timeout=5, what="AUTOPILOT_VERSION")
    version = client.last["AUTOPILOT_VERSION"]
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    # Refusals come with a proper result: disarmed take-off and offboard without setpoints.
    ack = client.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
    assert ack.result not in (ACCEPTED, mavlink.MAV_RESULT_UNSUPPORTED), ack
    ack = client.set_px4_mode(6, 0)
    assert ack.result not in (ACCEPTED, mavlink.MAV_RESULT_UNSUPPORTED), ack
    assert client.custom_mode == PX4_AUTO_LOITER

    # PARAM_REQUEST_READ by name and by index.
    value = client.param_read("MIS_TAKEOFF_ALT")
    assert value.param_value == pytest.approx(1.0)
    assert value.param_type == mavlink.MAV_PARAM_TYPE_REAL32
    assert 0 <= value.param_index < value.param_count
    client.mav.mav.param_request_read_send(1, 1, b"", value.param_index)
    again = client.wait_msg("PARAM_VALUE", lambda m: m.param_index == value.param_index, timeout=5)
    assert again.param_id == "MIS_TAKEOFF_ALT" and again.param_value == pytest.approx(1.0)

    # The autopilot's gains are readable, not writable: the set is refused and the value stays.
    gain = client.param_read("AP_POS_P")
    assert gain.param_value == pytest.approx(0.24, rel=1e-6)
    client.param_set("AP_POS_P", 0.5)
    echo = client.wait_msg("PARAM_VALUE", lambda m: m.param_id == "AP_POS_P", timeout=5, what="echo of AP_POS_P")
    assert echo.param_value == pytest.approx(0.24, rel=1e-6)
    assert client.param_read("AP_POS_P").param_value == pytest.approx(0.24, rel=1e-6)

    # A writable parameter is set and echoed; an out-of-range value is refused.
    client.param_set("MPC_XY_CRUISE", 1.25)
    echo = client.wait_msg("PARAM_VALUE", lambda m: m.param_id == "MPC_XY_CRUISE", timeout=5)
    assert echo.param_value == pytest.approx(1.25)
    client.param_set("MIS_TAKEOFF_ALT", 50.0)
    echo = client.wait_msg("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT", timeout=5)
    assert echo.param_value == pytest.approx(1.0)
    assert client.param_read("MPC_XY_CRUISE").param_value == pytest.approx(1.25)
    assert sitl.alive()


def test_takeoff_to_an_amsl_altitude_and_no_disarm_in_the_air(mavlink_sitl):
    """PX4's NAV_TAKEOFF param7 is an AMSL altitude: home AMSL + 1.5 climbs 1.5 m."""
    client, sitl = mavlink_sitl(speed=SPEED)
    client.wait_heartbeat()
    client.wait_position_estimate()
    assert_ack(client.arm())
    home = client.wait_msg("HOME_POSITION", timeout=10)
    home_amsl = home.altitude / 1000.0
    assert home_amsl == pytest.approx(852.0, abs=0.5)
    assert_ack(client.command(mavlink.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, home_amsl + 1.5))
    client.wait_until(lambda: client.custom_mode == PX4_AUTO_LOITER and client.position[2] < -1.4,
                      timeout=20, sim_timeout=10, what="take-off to 1.5 m complete")
    client.sim_wait(1.5)
    assert -client.position[2] == pytest.approx(1.5, abs=0.1)  # the slow altitude integrator overshoots ~6 %
    assert client.last["GLOBAL_POSITION_INT"].relative_alt / 1000.0 == pytest.approx(1.5, abs=0.1)

    # Disarming in the air is denied (without force) and the vehicle stays armed.
    ack = client.arm(False)
    assert ack.result == mavlink.MAV_RESULT_DENIED, ack
    client.sim_wait(1.5)
    assert client.armed and -client.position[2] > 1.4

    # Land through DO_SET_MODE (AUTO / LAND) rather than NAV_LAND this time.
    assert_ack(client.set_px4_mode(4, 6))
    client.wait_mode(PX4_AUTO_LAND, timeout=10, sim_timeout=2)
    client.wait_disarmed(timeout=30, sim_timeout=10)
    assert client.landed_state == ON_GROUND
