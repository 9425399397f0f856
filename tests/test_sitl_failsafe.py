"""Offboard loss: the vehicle holds COM_OF_LOSS_T (1 s) after the last setpoint, lands after
COM_FAIL_ACT_T (5 s) more (COM_OBL_RC_ACT = 4), then touches down and disarms.

Observed twice: over MAVLink (heartbeat custom_mode, LOCAL_POSITION_NED, EXTENDED_SYS_STATE) and
in the simulator's ground-truth log, whose 50 Hz mode column times the transitions exactly.
All durations are simulated seconds.
"""

import math

from sitl_process import PX4_AUTO_LAND, PX4_AUTO_LOITER, PX4_OFFBOARD, mavlink, read_setpoint_times
import pytest  # noqa: E402


pytestmark = pytest.mark.sitl  # every test here flies the bundled SITL

SPEED = 5
NAN = math.nan
HOVER = (0.3, -0.2, -1.0)
LOSS_T = 1.0  # COM_OF_LOSS_T default
ACTION_T = 5.0  # COM_FAIL_ACT_T default


def first_time(samples, predicate, after=-math.inf):
    """Time of the first (t, value) sample after `after` whose value satisfies predicate."""
    for t, value in samples:
        if t > after and predicate(value):
            return t
    return None


def test_offboard_loss_holds_then_lands(mavlink_sitl, tmp_path):
    setpoint_log = tmp_path / "setpoints.csv"
    client, sitl = mavlink_sitl(speed=SPEED, truth_log=True, extra_args=["--setpoint-log", str(setpoint_log)])
    client.wait_heartbeat()
    client.wait_position_estimate()
    # Heartbeats at 10 Hz simulated time the mode changes better than the 1 Hz default.
    ack = client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HEARTBEAT, 100_000)
    hb_period = 0.1 if ack.result == mavlink.MAV_RESULT_ACCEPTED else 1.0
    ack = client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 100_000)
    ext_period = 0.1 if ack.result == mavlink.MAV_RESULT_ACCEPTED else 1.0

    assert client.arm().result == mavlink.MAV_RESULT_ACCEPTED
    assert client.command(mavlink.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN).result == 0
    client.wait_until(lambda: client.custom_mode == PX4_AUTO_LOITER and client.position[2] < -0.9,
                      timeout=20, sim_timeout=8, what="take-off complete")
    client.start_streaming(*HOVER, 0.0)
    client.sim_wait(0.3)
    assert client.set_px4_mode(6, 0).result == mavlink.MAV_RESULT_ACCEPTED
    client.wait_mode(PX4_OFFBOARD, timeout=10, sim_timeout=2)
    client.sim_wait(8.0)  # settle on the setpoint so that "hold" has nothing left to do
    assert client.custom_mode == PX4_OFFBOARD, client.summary()
    assert client.distance_to(HOVER) < 0.05, client.position

    positions, modes = [], []

    def record(m):
        if m.get_type() == "LOCAL_POSITION_NED":
            positions.append((m.time_boot_ms / 1000.0, (m.x, m.y, m.z)))
        elif m.get_type() == "HEARTBEAT":
            modes.append((client.sim_time, m.custom_mode))

    client.listeners.append(record)
    client.stop_streaming()

    client.wait_mode(PX4_AUTO_LOITER, timeout=10, sim_timeout=LOSS_T + hb_period + 1.0)
    t_hold = client.sim_time
    assert client.armed
    client.wait_mode(PX4_AUTO_LAND, timeout=15, sim_timeout=ACTION_T + hb_period + 1.0)
    t_land = client.sim_time
    client.wait_until(lambda: client.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND,
                      timeout=20, sim_timeout=8, what="landed")
    t_ground = client.sim_time
    client.wait_disarmed(timeout=20, sim_timeout=4)
    t_disarmed = client.sim_time
    assert sitl.alive()
    sitl.stop()
    # When the SITL got the last setpoint: the client's own clock can be stale when it falls
    # behind on a loaded machine.
    t_last = read_setpoint_times(setpoint_log)[-1]

    # Mode changes as the heartbeats saw them (each seen within one heartbeat period + a tick).
    assert LOSS_T - 0.05 <= t_hold - t_last <= LOSS_T + hb_period + 0.15, (t_last, t_hold, modes)
    assert ACTION_T - hb_period - 0.1 <= t_land - t_hold <= ACTION_T + hb_period + 0.1, (t_hold, t_land, modes)
    assert all(mode == PX4_AUTO_LOITER for t, mode in modes if t_hold <= t < t_land - 0.01), modes
    assert any("ailsafe" in text for text in client.statustext), client.statustext
    # COM_DISARM_LAND = 2 s after touchdown (each event seen up to one message period late)
    assert 2.0 - ext_period - 0.05 <= t_disarmed - t_ground <= 2.0 + hb_period + 0.05, (t_ground, t_disarmed)

    # Held position while in Hold (MAVLink view) ...
    at_hold = min(positions, key=lambda s: abs(s[0] - t_hold))[1]
    hold = [p for t, p in positions if t_hold <= t <= t_land - hb_period]
    assert len(hold) > 100, len(hold)
    drift = max(math.dist(p, at_hold) for p in hold)
    assert drift < 0.2, f"drifted {drift:.3f} m while holding"
    assert math.dist(at_hold, HOVER) < 0.05
    # ... then descended at about MPC_LAND_SPEED (0.4 m/s) straight down.
    start = min(positions, key=lambda s: abs(s[0] - (t_land + 0.5)))
    end = min(positions, key=lambda s: abs(s[0] - (t_land + 1.5)))
    rate = (end[1][2] - start[1][2]) / (end[0] - start[0])
    assert 0.25 <= rate <= 0.6, f"descent rate {rate:.2f} m/s"
    landing = [p for t, p in positions if t >= t_land]
    assert max(math.hypot(p[0] - HOVER[0], p[1] - HOVER[1]) for p in landing) < 0.1
    assert abs(landing[-1][2]) < 0.05

    # The ground truth tells the same story, timed exactly.
    rows = sitl.read_truth()
    assert rows, "empty truth log"
    ground_d = rows[0]["true_d"]
    samples = [(r["time_s"], r) for r in rows]
    t_hold_true = first_time(samples, lambda r: r["mode"] == "hold", after=t_last)
    t_land_true = first_time(samples, lambda r: r["mode"] == "land", after=t_last)
    t_disarm_true = first_time(samples, lambda r: r["armed"] == 0, after=t_last)
    assert t_hold_true is not None and t_land_true is not None and t_disarm_true is not None
    assert all(r["mode"] == "offboard" for t, r in samples if t_last - 5.0 <= t <= t_last)
    assert LOSS_T <= t_hold_true - t_last <= LOSS_T + 0.15, (t_last, t_hold_true)
    assert abs(t_land_true - t_hold_true - ACTION_T) <= 0.03, (t_hold_true, t_land_true)
    truth_at_hold = next(r for t, r in samples if t >= t_hold_true)
    hold_rows = [r for t, r in samples if t_hold_true <= t < t_land_true]
    true_drift = max(math.dist((r["true_n"], r["true_e"], r["true_d"]),
                               (truth_at_hold["true_n"], truth_at_hold["true_e"], truth_at_hold["true_d"]))
                     for r in hold_rows)
    assert true_drift < 0.2, f"true drift {true_drift:.3f} m while holding"
    assert all(r["armed"] == 1 for r in hold_rows)
    d_land = truth_at_hold["true_d"]
    d_later = next(r["true_d"] for t, r in samples if t >= t_land_true + 1.5)
    assert d_later - d_land > 0.25, (d_land, d_later)  # 1.5 s at 0.4 m/s, less the start
    final = rows[-1]
    assert final["armed"] == 0 and abs(final["true_d"] - ground_d) < 0.02, final
