"""The ArduCopter personality (`--autopilot ardupilot`) flown with pymavlink in GUIDED:
STABILIZE cannot arm, GUIDED (4) arms, NAV_TAKEOFF's param7 is the altitude above home, one
SET_POSITION_TARGET_LOCAL_NED is enough (position targets never time out), LAND (9) lands.
"""

import math

from sitl_process import APM_GUIDED, APM_LAND, APM_STABILIZE, mavlink
import pytest  # noqa: E402


pytestmark = pytest.mark.sitl  # every test here flies the bundled SITL

SPEED = 10
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TARGET = (0.8, -0.6, -1.0)


def test_ardupilot_guided_flight(mavlink_sitl):
    client, sitl = mavlink_sitl(speed=SPEED, autopilot="ardupilot")

    hb = client.wait_heartbeat()
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.custom_mode == APM_STABILIZE  # ArduCopter boots in STABILIZE
    assert not client.armed

    # ArduCopter's EKF takes longer: no position for 3 s (simulated).
    client.wait_position_estimate(timeout=30)
    assert client.sim_time >= 2.95
    # No RC pilot for STABILIZE: arming there is refused and nothing changes.
    ack = client.arm()
    assert ack.result == mavlink.MAV_RESULT_FAILED, ack  # as ArduPilot answers a failed arming check
    assert (ack.target_system, ack.target_component) == (255, 190)
    client.sim_wait(1.2)
    assert not client.armed and client.custom_mode == APM_STABILIZE
    # PX4's offboard mode does not exist here.
    assert client.set_px4_mode(6, 0).result != ACCEPTED

    # GUIDED the pymavlink way (DO_SET_MODE, custom mode 4).
    n_acks = len(client.acks)
    client.mav.set_mode(APM_GUIDED)
    client.wait_until(lambda: any(a.command == mavlink.MAV_CMD_DO_SET_MODE for a in client.acks[n_acks:]),
                      timeout=5, what="DO_SET_MODE ack")
    ack = next(a for a in client.acks[n_acks:] if a.command == mavlink.MAV_CMD_DO_SET_MODE)
    assert ack.result == ACCEPTED, ack
    client.wait_mode(APM_GUIDED, timeout=10, sim_timeout=2)

    assert client.arm().result == ACCEPTED
    client.wait_until(lambda: client.armed, timeout=10, sim_timeout=2, what="armed")
    # param7 is the altitude above home (1.0 m), not AMSL.
    ack = client.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0)
    assert ack.result == ACCEPTED, ack
    client.wait_until(lambda: client.position[2] < -0.95, timeout=20, sim_timeout=8, what="climbed to 1 m")
    client.sim_wait(1.0)
    assert client.custom_mode == APM_GUIDED  # ArduCopter takes off in GUIDED and stays there
    assert abs(-client.position[2] - 1.0) < 0.08, client.position
    assert client.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR

    # One position target, sent once: GUIDED flies there and stays without a stream.
    client.send_setpoint(*TARGET, 0.0)
    start = client.sim_time
    client.wait_until(lambda: client.distance_to(TARGET) < 0.15, timeout=20, sim_timeout=10,
                      what=f"within 0.15 m of {TARGET}")
    assert client.sim_time - start > 0.5
    client.sim_wait(8.0)  # far past PX4's 1 s offboard-loss timeout
    assert client.custom_mode == APM_GUIDED and client.armed, client.summary()
    assert client.distance_to(TARGET) < 0.06, client.position

    # LAND (9) through COMMAND_LONG DO_SET_MODE.
    ack = client.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, APM_LAND)
    assert ack.result == ACCEPTED, ack
    client.wait_mode(APM_LAND, timeout=10, sim_timeout=2)
    client.wait_until(lambda: client.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND,
                      timeout=20, sim_timeout=8, what="landed")
    n, e, d = client.position
    assert math.hypot(n - TARGET[0], e - TARGET[1]) < 0.1 and abs(d) < 0.05, client.position
    client.wait_disarmed(timeout=20, sim_timeout=4)
    assert client.heartbeat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert sitl.alive()
