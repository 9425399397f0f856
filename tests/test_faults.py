"""Link and vehicle faults met by `fly`, each checked on both sides: what the vehicle did (the
SITL's ground truth and setpoint logs) and what the run directory holds afterwards.

A relay between the SITL and the companion (tests/link_proxy.py) makes the faults: a command the
vehicle never hears, a setpoint stream it never gets (so it denies offboard), a link cut both ways.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

from pymavlink import mavutil

from link_proxy import LinkProxy
from sitl_process import SitlProcess, free_udp_port, read_setpoint_times
from flying import EXACT_PACED, REPO, fly, fly_until_row, mcap_topics, mode_sequence, only_run, settled_end, tlog_types
import pytest  # noqa: E402


pytestmark = pytest.mark.sitl  # every test here flies the bundled SITL

mavlink = mavutil.mavlink
SPEED = 5
# 1 s of wall time before the offboard-loss failsafe, as `fly` gives its own SITL; then
# COM_FAIL_ACT_T (5 s) of hold before landing.
FAILSAFE_AT_SPEED = {"COM_OF_LOSS_T": SPEED}


def last_line(stderr: str) -> str:
    assert "Traceback" not in stderr, stderr
    return stderr.strip().splitlines()[-1]


def arm_acks(tlog) -> int:
    log = mavutil.mavlink_connection(str(tlog))
    count = 0
    while (msg := log.recv_match(type="COMMAND_ACK")) is not None:
        count += msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    return count


def test_arming_never_acknowledged(tmp_path):
    companion_port = free_udp_port()
    with LinkProxy(companion_port) as proxy, \
            SitlProcess(api_port=proxy.vehicle_port, truth_log=tmp_path / "truth.csv", **EXACT_PACED) as sitl:
        proxy.dropped_commands = {mavlink.MAV_CMD_COMPONENT_ARM_DISARM}
        result = fly("--connect", f"udpin:127.0.0.1:{companion_port}", "--exact-lockstep", "--iterations", "0",
                     "--out", str(tmp_path / "runs"), "--quiet", timeout=120)
        truth = sitl.read_truth()
    assert result.returncode == 1
    assert "no answer to arming after 3 tries" in last_line(result.stderr)
    assert proxy.dropped == ["COMMAND_LONG 400"] * 3  # asked three times, then gave up
    assert truth and all(row["armed"] == 0 for row in truth)  # the vehicle never armed
    run = only_run(tmp_path / "runs")
    summary = json.loads((run / "summary.json").read_text())
    assert "no answer to arming" in summary["stop_reason"] and summary["iterations"] == []
    assert (run / "tables" / "u_000.csv").read_text().count("\n") == 45  # the header, the start, 43 rows
    # The whole-link log holds the vehicle's side and the three unanswered commands.
    log = tlog_types(run / "flights" / "link_from_000.tlog")
    assert log["HEARTBEAT"] > 2 and log["COMMAND_LONG"] >= 3
    assert arm_acks(run / "flights" / "link_from_000.tlog") == 0  # the telemetry requests were answered


def test_offboard_denied_leaves_the_vehicle_holding(tmp_path):
    """No setpoint reaches the vehicle, so it denies offboard: the companion stops, the vehicle
    holds where its take-off left it."""
    companion_port = free_udp_port()
    with LinkProxy(companion_port) as proxy, \
            SitlProcess(api_port=proxy.vehicle_port, truth_log=tmp_path / "truth.csv", **EXACT_PACED) as sitl:
        proxy.dropped_types = {"SET_POSITION_TARGET_LOCAL_NED"}
        result = fly("--connect", f"udpin:127.0.0.1:{companion_port}", "--exact-lockstep", "--iterations", "0",
                     "--out", str(tmp_path / "runs"), "--quiet", timeout=120)
        time.sleep(0.25)  # 5 s of vehicle time, released: nothing more happens
        truth = sitl.read_truth()
    assert result.returncode == 1
    error = last_line(result.stderr)
    assert "the vehicle refused mode offboard (denied)" in error and "the vehicle was told to hold: land it" in error
    final = truth[-1]
    assert final["armed"] == 1 and final["mode"] == "hold" and abs(final["true_d"] + 1.0) < 0.15
    assert "offboard" not in mode_sequence(truth)
    run = only_run(tmp_path / "runs")
    summary = json.loads((run / "summary.json").read_text())
    assert "refused mode offboard" in summary["stop_reason"]
    log = tlog_types(run / "flights" / "link_from_000.tlog")
    assert log["COMMAND_ACK"] >= 3 and log["SET_POSITION_TARGET_LOCAL_NED"] >= 3  # sent, never delivered


def test_link_cut_mid_flight_the_vehicle_fails_safe(tmp_path):
    companion_port = free_udp_port()
    with LinkProxy(companion_port) as proxy, \
            SitlProcess(api_port=proxy.vehicle_port, speed=SPEED, wind="lab", truth_log=tmp_path / "truth.csv",
                        params=FAILSAFE_AT_SPEED) as sitl:
        process = fly_until_row(companion_port, tmp_path / "runs", 4)
        try:
            proxy.cut.set()
            _, stderr = process.communicate(timeout=60)
        finally:
            if process.poll() is None:
                process.kill()
        final = settled_end(sitl)
        truth = sitl.read_truth()
    assert process.returncode == 1
    assert "stopped sending heartbeats" in last_line(stderr)
    # The vehicle, on its own: offboard lost -> hold -> land -> disarmed on the ground.
    modes = mode_sequence(truth)
    assert modes[modes.index("offboard"):] == ["offboard", "hold", "land"], modes
    assert final["armed"] == 0 and abs(final["true_d"]) < 0.02
    run = only_run(tmp_path / "runs")
    summary = json.loads((run / "summary.json").read_text())
    assert "heartbeats" in summary["stop_reason"] and summary["iterations"] == []
    assert mcap_topics(run / "flights" / "flight_000.mcap")["/waypoint"] >= 5
    assert tlog_types(run / "flights" / "flight_000.tlog")["LOCAL_POSITION_NED"] > 100
    assert tlog_types(run / "flights" / "link_from_000.tlog")["COMMAND_ACK"] >= 2  # arm, take-off, offboard


def fly_while_a_pilot_commands(tmp_path, command: int, *params: float):
    """Fly the reference on a SITL of the test's own (exact lockstep, paced to 20x, its setpoints
    logged) while a second ground station sends `command` at row 3; once `fly` has exited, 10 s more
    of vehicle time (released, it must not act later). (process, its stderr, the truth, the setpoint log)."""
    setpoint_log = tmp_path / "setpoints.csv"
    port = free_udp_port()
    with SitlProcess(api_port=port, speed=EXACT_PACED["speed"], wind="lab", truth_log=tmp_path / "truth.csv",
                     params=FAILSAFE_AT_SPEED,
                     extra_args=[*EXACT_PACED["extra_args"], "--setpoint-log", str(setpoint_log)]) as sitl:
        process = fly_until_row(port, tmp_path / "runs", 3, "--exact-lockstep")
        pilot = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sitl.info['bound']['api']}", source_system=240)
        try:
            values = list(params) + [0.0] * (7 - len(params))
            pilot.mav.command_long_send(1, 1, command, 0, *values)
            _, stderr = process.communicate(timeout=60)
        finally:
            pilot.close()
            if process.poll() is None:
                process.kill()
        time.sleep(0.5)
        sitl.stop()
        truth = sitl.read_truth()
    return process, stderr, truth, setpoint_log


def test_pilot_takes_over_and_the_companion_lets_go(tmp_path):
    """Someone switches to Position mode mid-table (an RC switch; here a second ground station):
    the companion stops streaming, commands nothing more, and says so."""
    process, stderr, truth, setpoint_log = fly_while_a_pilot_commands(
        tmp_path, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3)  # POSCTL
    assert process.returncode == 1
    assert "left offboard mode (now position" in last_line(stderr) and "does not fight it" in stderr
    modes = mode_sequence(truth)
    assert modes[modes.index("offboard"):] == ["offboard", "position"], modes  # no hold, no land
    assert truth[-1]["armed"] == 1
    took_over = next(row["time_s"] for row in truth if row["mode"] == "position")
    # The stream stopped within a heartbeat (1 s) of the switch and did not start again.
    assert read_setpoint_times(setpoint_log)[-1] - took_over < 1.2
    summary = json.loads((only_run(tmp_path / "runs") / "summary.json").read_text())
    assert "left offboard mode" in summary["stop_reason"]


def test_ctrl_c_right_after_the_vehicle_accepted_arm_holds_and_lands(tmp_path):
    """SIGINT the moment the vehicle's ACCEPTED answer to ARM reaches the companion, before any
    heartbeat says armed (they come once a second): the vehicle is armed, and it is told to hold
    and land like any other, not left armed with "nothing was commanded"."""
    companion_port = free_udp_port()
    with LinkProxy(companion_port) as proxy, \
            SitlProcess(api_port=proxy.vehicle_port, truth_log=tmp_path / "truth.csv", **EXACT_PACED) as sitl:
        process = subprocess.Popen(
            [sys.executable, "-m", "ilc_companion.cli", "fly", "--connect", f"udpin:127.0.0.1:{companion_port}",
             "--exact-lockstep", "--iterations", "0", "--out", str(tmp_path / "runs"), "--quiet"],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        accepted = threading.Event()

        def interrupt_on_arm_accepted(message):
            if (message.get_type() == "COMMAND_ACK" and message.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
                    and message.result == mavlink.MAV_RESULT_ACCEPTED and not accepted.is_set()):
                accepted.set()
                proxy.dropped_down = {"HEARTBEAT"}  # no armed heartbeat before the signal lands
                process.send_signal(signal.SIGINT)

        def heartbeats_again_once_it_commands(message):
            if accepted.is_set() and message.get_type() == "COMMAND_LONG":
                proxy.dropped_down = set()  # it must see the modes it asks for take hold

        proxy.on_down = interrupt_on_arm_accepted
        proxy.on_up = heartbeats_again_once_it_commands
        try:
            assert accepted.wait(60), "the vehicle never accepted arming"
            _, stderr = process.communicate(timeout=60)
        finally:
            if process.poll() is None:
                process.kill()
        time.sleep(0.5)  # the vehicle, released, goes on landing
        truth = sitl.read_truth()
    assert process.returncode == 130
    assert "interrupted; the vehicle was told to hold, then to land" in last_line(stderr), stderr
    assert "not armed" not in stderr
    modes = mode_sequence(truth)
    assert "land" in modes and "offboard" not in modes, modes


def test_a_vehicle_disarmed_in_the_air_is_its_own_stop_and_is_told_nothing_more(tmp_path):
    """A ground station force-disarms the vehicle mid-table (a pilot's kill switch does the same): the
    companion stops streaming, commands nothing more (no hold, no land to a falling vehicle)
    and says it disarmed, not that a fence or the tracking error stopped it."""
    process, stderr, truth, setpoint_log = fly_while_a_pilot_commands(
        tmp_path, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)  # forced, as a kill switch is
    commands = commands_after_disarm(only_run(tmp_path / "runs") / "flights" / "flight_000.tlog")
    assert process.returncode == 1
    error = last_line(stderr)
    assert "the vehicle disarmed in flight (it said 'Disarmed" in error and "nothing more was commanded" in error, error
    armed_at = next(i for i, row in enumerate(truth) if row["armed"] == 1)
    disarmed = next(row["time_s"] for row in truth[armed_at:] if row["armed"] == 0)
    # The stream stopped within a heartbeat (1 s) of the disarm: its word, not a text anyone can send.
    assert read_setpoint_times(setpoint_log)[-1] - disarmed < 1.2
    assert commands == [], commands  # no hold or land commanded after the disarm
    summary = json.loads((only_run(tmp_path / "runs") / "summary.json").read_text())
    assert summary["stop"] == "disarmed" and "disarmed in flight" in summary["stop_reason"]


def commands_after_disarm(tlog) -> list[int]:
    """The commands the companion sent after the vehicle said it disarmed (the tlog keeps the order)."""
    log = mavutil.mavlink_connection(str(tlog))
    commands, disarmed = [], False
    for msg in iter(lambda: log.recv_match(type=["COMMAND_LONG", "STATUSTEXT"]), None):
        if msg.get_type() == "STATUSTEXT":
            disarmed = disarmed or msg.text.startswith("Disarmed")
        elif disarmed and msg.get_srcSystem() == 255 and msg.command != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            commands.append(msg.command)
    assert disarmed, "the tlog has no disarm"
    return commands


def test_a_take_off_whose_answer_was_lost_is_not_refused_by_its_own_retry(tmp_path):
    """The vehicle took the take-off but its ACCEPTED was lost on the way (a flooded or lossy link):
    the companion asks again, the vehicle, already climbing, denies it, and that denial must not
    end the flight."""
    companion_port = free_udp_port()
    with LinkProxy(companion_port) as proxy, SitlProcess(api_port=proxy.vehicle_port, **EXACT_PACED):
        lost = []

        def lose_the_first_take_off_answer(message):
            if (message.get_type() == "COMMAND_ACK" and message.command == mavlink.MAV_CMD_NAV_TAKEOFF
                    and not lost):
                lost.append(message.result)
                return False
            return True

        proxy.on_down = lose_the_first_take_off_answer
        result = fly("--connect", f"udpin:127.0.0.1:{companion_port}", "--exact-lockstep", "--iterations", "0",
                     "--out", str(tmp_path / "runs"), "--quiet", "--no-report", timeout=120)
    assert lost == [mavlink.MAV_RESULT_ACCEPTED]
    assert result.returncode == 0, last_line(result.stderr)
