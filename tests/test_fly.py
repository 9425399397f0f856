"""`ilc-companion fly` end to end: the bundled SITL, the MAVSDK backend, ArduPilot via --connect,
and the faults a user meets (no vehicle, a vehicle that goes silent mid-flight)."""

from __future__ import annotations

import collections
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from link_proxy import LinkProxy  # noqa: E402
from sitl_process import SitlProcess, free_udp_port  # noqa: E402
from mcap.reader import make_reader  # noqa: E402

from flying import (EXACT, EXACT_PACED, NO_FAILSAFE_TRIP, REPO, fly, fly_until_row, mcap_topics,  # noqa: E402
                    mode_sequence, only_run, settled_end, tlog_types)

pytestmark = pytest.mark.sitl  # every test here flies the bundled SITL


def check_flight_files(run: Path, min_rows=43, attitude_share=0.98):
    summary = json.loads((run / "summary.json").read_text())
    assert (run / "mission.yaml").is_file() and (run / "tables" / "u_000.csv").is_file()
    entry = summary["iterations"][0]
    assert entry["skipped_rows"] == []  # every row was sent on time
    topics = mcap_topics(run / entry["flight"])
    # Pose and velocity at full telemetry rate (50 Hz) over at least the 43 s of streaming.
    assert topics["/vehicle/pose"] >= 50 * 43 and topics["/vehicle/velocity"] == topics["/vehicle/pose"]
    assert topics["/waypoint"] == min_rows and topics["/reference/path"] == 1 and topics["/vehicle/path"] == 1
    assert topics["/setpoint"] >= 20 * 43 and topics["/phase"] >= 3 and topics["/error"] > 0
    types = tlog_types(run / entry["tlog"])
    assert types["HEARTBEAT"] > 40 and types["LOCAL_POSITION_NED"] >= 50 * 43
    assert types["SET_POSITION_TARGET_LOCAL_NED"] >= 20 * 43
    # Every ATTITUDE the vehicle sent while the flight was recorded, not one per batch of positions.
    assert topics["/vehicle/attitude"] >= attitude_share * types["ATTITUDE"]
    check_recording_format(run / entry["flight"], summary, entry)
    return summary


def check_recording_format(path: Path, summary: dict, entry: dict) -> None:
    """Chunked zstd with its index, the flight's Metadata, log times on today's epoch
    (docs/recordings.md)."""
    from ilc_companion.recorder import read_messages, read_metadata

    with open(path, "rb") as handle:
        chunks = make_reader(handle).get_summary().chunk_indexes
    assert chunks and all(c.compression == "zstd" and c.message_index_offsets for c in chunks)
    about = read_metadata(path)
    assert about["mission"] == summary["mission"] and about["iteration"] == str(entry["index"])
    assert about["law"] == entry["law"] and json.loads(about["gain"]) == entry["gain"]
    assert json.loads(about["origin"]) == summary["origin"] and json.loads(about["vehicle"]) == entry["vehicle"]
    boot = int(about["boot_epoch_ns"])
    assert abs(boot / 1e9 + entry["t0"] - time.time()) < 3600  # the stream began today, not in 1970
    stream = next(t for topic, t, data in read_messages(path, topics=["/phase"]) if data["message"] == "stream")
    assert abs(stream - entry["t0"]) < 0.1  # read back on the vehicle's clock, as t0


def test_fly_one_iteration_on_the_bundled_sitl(tmp_path):
    result = fly("--mission", "lemniscate", "--iterations", "0", "--out", str(tmp_path), "--quiet")
    assert result.returncode == 0, result.stderr
    summary = check_flight_files(only_run(tmp_path))
    entry = summary["iterations"][0]
    # The flown path follows the reference: the autopilot alone under 'lab' is where the seed's
    # Mambo started (0.005-0.05 m^2), and nowhere near lost.
    assert 0.005 <= entry["mse"] <= 0.05
    assert entry["rms_continuous"] < 0.35
    assert summary["stop_reason"].startswith("iteration limit")
    assert summary["seeds"] == {"sitl_noise": 0}


# MAVSDK's timers are wall-clock (no lockstep): at 8x a row lasts 125 ms of wall time, and beside three
# workers' SITLs the companion woke too late for two of them (rows 6 and 23 skipped, in CI).
@pytest.mark.alone
def test_fly_with_the_mavsdk_backend(tmp_path):
    # At the speed `fly` gives a MAVSDK flight its bundled SITL.
    result = fly("--mission", "lemniscate", "--iterations", "0", "--backend", "mavsdk", "--speed", "8",
                 "--out", str(tmp_path), "--quiet")
    assert result.returncode == 0, result.stderr
    # MAVSDK hands attitudes over as a subscription that skips some when the companion's loop is
    # late (97.7 % of the tlog's in a CI run on a slowed VM); one per batch of positions is far fewer.
    summary = check_flight_files(only_run(tmp_path), attitude_share=0.9)
    assert 0.005 <= summary["iterations"][0]["mse"] <= 0.05


def test_fly_an_ardupilot_vehicle_in_guided(tmp_path):
    port = free_udp_port()
    with SitlProcess(api_port=port, wind="lab", autopilot="ardupilot", **EXACT):
        result = fly("--mission", "lemniscate", "--iterations", "0", "--connect", f"udpin:127.0.0.1:{port}",
                     "--exact-lockstep", "--out", str(tmp_path), "--quiet")
    assert result.returncode == 0, result.stderr
    summary = check_flight_files(only_run(tmp_path))
    assert 0.005 <= summary["iterations"][0]["mse"] <= 0.05
    assert summary["vehicle"]["connect"] == f"udpin:127.0.0.1:{port}"


def test_ctrl_c_on_an_ardupilot_vehicle_holds_in_brake_then_lands(tmp_path):
    """ArduCopter holds in BRAKE and reports "brake": the hold is seen taken, not "not taken"."""
    port = free_udp_port()
    with SitlProcess(api_port=port, wind="lab", autopilot="ardupilot", params=NO_FAILSAFE_TRIP, **EXACT):
        process = fly_until_row(port, tmp_path, 3, "--exact-lockstep")
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130
    assert "interrupted; the vehicle was told to hold, then to land" in stderr, stderr


def test_unreachable_vehicle_is_a_one_line_error(tmp_path):
    port = free_udp_port()
    started = time.monotonic()
    result = fly("--connect", f"udpin:127.0.0.1:{port}", "--timeout", "2", "--out", str(tmp_path), timeout=60)
    assert result.returncode == 1
    assert time.monotonic() - started < 30
    error = result.stderr.strip().splitlines()[-1]
    assert error.startswith("ilc-companion fly: timed out after 2 s waiting for a heartbeat"), result.stderr
    assert "Traceback" not in result.stderr and "run kept" not in error
    assert list(tmp_path.iterdir()) == []  # nothing was flown: no run directory to clean up


def test_vehicle_that_goes_silent_mid_flight(tmp_path):
    """Freeze the vehicle while the table streams: the companion says so, exits non-zero, keeps the logs."""
    port = free_udp_port()
    with SitlProcess(api_port=port, speed=5, wind="lab", params=NO_FAILSAFE_TRIP) as sitl:
        process = fly_until_row(port, tmp_path, 5)
        try:
            sitl.process.send_signal(signal.SIGSTOP)
            _, stderr = process.communicate(timeout=60)
        finally:
            sitl.process.send_signal(signal.SIGCONT)
            if process.poll() is None:
                process.kill()
    assert process.returncode == 1
    assert "stopped sending heartbeats" in stderr and "Traceback" not in stderr, stderr
    run = only_run(tmp_path)
    summary = json.loads((run / "summary.json").read_text())
    assert "heartbeats" in summary["stop_reason"] and summary["iterations"] == []
    # The recording up to the freeze is on disk and readable.
    topics = mcap_topics(run / "flights" / "flight_000.mcap")
    assert topics["/waypoint"] >= 5 and topics["/vehicle/pose"] > 100
    assert tlog_types(run / "flights" / "flight_000.tlog")["LOCAL_POSITION_NED"] > 100


def test_kill_9_mid_flight_the_vehicle_fails_safe_and_the_files_read_back(tmp_path):
    """SIGKILL the companion while it streams: the vehicle's own failsafe holds, then lands it
    (COM_OF_LOSS_T = 1 s of wall time, as `fly` sets for its own SITL), and whatever reached the
    disk reads back."""
    from ilc_companion.recorder import read_messages

    port = free_udp_port()
    with SitlProcess(api_port=port, speed=5, wind="lab", truth_log=tmp_path / "truth.csv",
                     params={"COM_OF_LOSS_T": 5}) as sitl:
        process = fly_until_row(port, tmp_path / "runs", 8)
        try:
            time.sleep(0.7)  # past at least one flush of the recording
            process.send_signal(signal.SIGKILL)
            process.wait(timeout=10)
        finally:
            if process.poll() is None:
                process.kill()
        final = settled_end(sitl)
        modes = mode_sequence(sitl.read_truth())
    assert modes[modes.index("offboard"):] == ["offboard", "hold", "land"], modes
    assert final["armed"] == 0 and abs(final["true_d"]) < 0.02
    run = only_run(tmp_path / "runs")
    json.loads((run / "summary.json").read_text())  # written atomically: never half a file
    assert (run / "tables" / "u_000.csv").read_text().count("\n") == 45  # the header, the start, 43 rows
    cut = run / "flights" / "flight_000.mcap"
    topics = collections.Counter(topic for topic, _, _ in read_messages(cut))
    assert topics["/waypoint"] >= 8 and topics["/vehicle/pose"] >= 50 * 8 and topics["/reference/path"] == 1
    assert tlog_types(run / "flights" / "flight_000.tlog")["LOCAL_POSITION_NED"] >= 50 * 8
    # `report` makes a complete, indexed copy that mcap's own reader opens; the original is kept. The
    # flight cut short is reported from its recording.
    original = cut.read_bytes()
    report = subprocess.run([sys.executable, "-m", "ilc_companion.cli", "report", str(run)], cwd=REPO,
                            capture_output=True, text=True, timeout=60)
    assert report.returncode == 0 and report.stderr == "", report.stderr
    text = (run / "report" / "report.md").read_text()
    assert "`flights/flight_000.recovered.mcap`" in text
    assert "Flight 0 (table `tables/u_000.csv`) did not finish" in text
    assert mcap_topics(run / "flights" / "flight_000.recovered.mcap") == topics and cut.read_bytes() == original


def turn_positions_off(sitl) -> None:
    """A second client turns the vehicle's LOCAL_POSITION_NED stream off."""
    other = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sitl.info['bound']['api']}", source_system=254)
    try:
        for _ in range(3):
            other.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                        mavutil.mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, -1, 0, 0, 0, 0, 0)
            time.sleep(0.05)
    finally:
        other.close()


def position_gaps(tlog: Path) -> list[float]:
    """Gaps over 0.3 s of vehicle time without a LOCAL_POSITION_NED report in a flight's tlog,
    up to the last ATTITUDE in it (a stream that never came back is a gap too)."""
    log = mavutil.mavlink_connection(str(tlog))
    stamps, end = [], 0.0
    while (msg := log.recv_match(type=["LOCAL_POSITION_NED", "ATTITUDE"])) is not None:
        if msg.get_type() == "LOCAL_POSITION_NED":
            stamps.append(msg.time_boot_ms / 1000)
        end = msg.time_boot_ms / 1000
    stamps.append(end)
    return [later - earlier for earlier, later in zip(stamps, stamps[1:]) if later - earlier > 0.3]


# The ground station's command races the paced SITL on the wall clock: on a loaded machine it may
# land after the companion's re-ask, which then comes 0.4 s later again (CI saw 0.8 s gaps).
@pytest.mark.alone
def test_a_position_stream_turned_off_is_asked_for_again(tmp_path):
    """A ground station switches LOCAL_POSITION_NED off once mid-flight: the companion asks for it
    again and flies on (it used to stop with 'telemetry stalled')."""
    port = free_udp_port()
    with SitlProcess(api_port=port, wind="lab", params=NO_FAILSAFE_TRIP, **EXACT_PACED) as sitl:
        process = fly_until_row(port, tmp_path / "runs", 3, "--exact-lockstep")
        try:
            turn_positions_off(sitl)
            _, stderr = process.communicate(timeout=120)
        finally:
            if process.poll() is None:
                process.kill()
    assert process.returncode == 0, stderr
    run = only_run(tmp_path / "runs")
    summary = json.loads((run / "summary.json").read_text())
    assert summary["iterations"][0]["skipped_rows"] == []
    # Off for a moment after each of the client's commands, and back: asked for again within 0.6 s.
    gaps = position_gaps(run / "flights" / "flight_000.tlog")
    assert 1 <= len(gaps) <= 3 and max(gaps) < 0.6, gaps


def test_telemetry_stall_stops_the_flight_and_keeps_the_logs(tmp_path):
    """Heartbeats go on but positions stop: the link loses every LOCAL_POSITION_NED, however often
    the companion asks for it again (a radio starved of bandwidth)."""
    port = free_udp_port()
    with LinkProxy(port) as proxy, SitlProcess(api_port=proxy.vehicle_port, wind="lab",
                                               truth_log=tmp_path / "truth.csv", params=NO_FAILSAFE_TRIP,
                                               **EXACT) as sitl:
        process = fly_until_row(port, tmp_path / "runs", 3, "--exact-lockstep")
        try:
            proxy.dropped_down = {"LOCAL_POSITION_NED"}
            _, stderr = process.communicate(timeout=60)
        finally:
            if process.poll() is None:
                process.kill()
        time.sleep(1.0)
        modes = [row["mode"] for row in sitl.read_truth()]
    assert process.returncode == 1
    assert "telemetry stalled" in stderr.strip().splitlines()[-1] and "Traceback" not in stderr
    assert "asked for it again" in stderr.strip().splitlines()[-1]
    summary = json.loads((only_run(tmp_path / "runs") / "summary.json").read_text())
    assert summary["stop_reason"].startswith("stopped: telemetry stalled")
    assert modes[-1] == "hold"  # the companion stopped streaming and handed over to the autopilot's Hold
    assert tlog_types(only_run(tmp_path / "runs") / "flights" / "flight_000.tlog")["LOCAL_POSITION_NED"] > 50


@pytest.mark.parametrize("signum, status", [(signal.SIGTERM, 143), (signal.SIGINT, 130), (signal.SIGHUP, 129)])
def test_interrupted_before_the_vehicle_answered_says_nothing_was_commanded(tmp_path, signum, status):
    port = free_udp_port()
    process = subprocess.Popen([sys.executable, "-m", "ilc_companion.cli", "fly", "--connect",
                                f"udpin:127.0.0.1:{port}", "--out", str(tmp_path)], cwd=REPO,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # Signalled once it says it waits for the vehicle's heartbeat (its handlers are in place by
    # then), not after a fixed time: on a loaded machine its start alone can take seconds.
    said = []
    deadline = time.monotonic() + 120
    while not any("waiting for the vehicle" in line for line in said) and time.monotonic() < deadline:
        line = process.stderr.readline()
        if not line:
            break
        said.append(line)
    process.send_signal(signum)
    _, rest = process.communicate(timeout=30)
    stderr = "".join(said) + rest
    assert process.returncode == status, stderr  # 128 + the signal, as a shell reports it
    assert "interrupted; the vehicle was not armed, so nothing was commanded" in stderr, stderr
    assert list(tmp_path.iterdir()) == []  # no vehicle ever answered: no run directory


def test_a_gps_class_vehicle_is_flown_at_its_height_above_the_take_off_point(tmp_path):
    """The bundled SITL's `gps` profile: the estimate wanders 0.15 m (tau 3 s) and the ground reads
    0.7 m above the local frame's z = 0. The path is flown relative to where the vehicle armed:
    1.5 m above that point in the autopilot's frame (it used to be 0.8 m: absolute heights), and so
    1.5 m above the real ground give or take the estimate's wander."""
    port = free_udp_port()
    with SitlProcess(api_port=port, wind="gps", truth_log=tmp_path / "truth.csv", params=NO_FAILSAFE_TRIP,
                     **EXACT) as sitl:
        result = fly("--mission", "lemniscate-gps", "--iterations", "0", "--connect", f"udpin:127.0.0.1:{port}",
                     "--exact-lockstep", "--out", str(tmp_path / "runs"), "--quiet")
        truth = sitl.read_truth()
    assert result.returncode == 0, result.stderr
    summary = json.loads((only_run(tmp_path / "runs") / "summary.json").read_text())
    origin_d = summary["origin"]["local_ned"][2]
    assert origin_d < -0.4  # the ground, as the autopilot's local frame has it
    ground = truth[0]["true_d"]
    t0 = summary["iterations"][0]["t0"]
    stream = [row for row in truth if t0 <= row["time_s"] <= t0 + 43]
    assert len(stream) > 40 * 43
    estimated = [origin_d - row["est_d"] for row in stream]
    true = [ground - row["true_d"] for row in stream]
    assert abs(sum(estimated) / len(estimated) - 1.5) < 0.05, sum(estimated) / len(estimated)
    # The mean of a 0.15 m, 3 s wander over the stream, plus its value when the origin was taken:
    # about 0.16 m of spread, so three of it.
    assert abs(sum(true) / len(true) - 1.5) < 0.45 and min(true) > 0.8, (min(true), max(true))


def test_a_serial_link_that_is_not_there_names_the_device(tmp_path):
    # pyserial is a dependency: the error is about the device, not a module pymavlink lacks.
    result = fly("--connect", "/dev/ttyILC_NOT_THERE,57600", "--timeout", "1", "--out", str(tmp_path), timeout=60)
    assert result.returncode == 1
    error = result.stderr.strip().splitlines()[-1]
    assert "/dev/ttyILC_NOT_THERE" in error and "No module named" not in error, error


def children(pid: int) -> list[int]:
    return [int(c) for task in Path(f"/proc/{pid}/task").iterdir()
            for c in (task / "children").read_text().split()]


@pytest.mark.parametrize("presses", [1, 2])
def test_a_terminal_ctrl_c_lands_the_bundled_sitl_before_it_stops(tmp_path, presses):
    """A terminal sends SIGINT to the whole foreground process group: the bundled SITL must not die
    of it before the companion has told its vehicle to hold and land; nor may an impatient second
    Ctrl-C cut that short."""
    process = fly_until_row(None, tmp_path, 3, "--speed", "20", start_new_session=True)
    try:
        for press in range(presses):
            os.killpg(process.pid, signal.SIGINT)
            time.sleep(0.02)
        _, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, stderr
    assert "interrupted; the vehicle was told to hold, then to land" in stderr, stderr
    summary = json.loads((only_run(tmp_path) / "summary.json").read_text())
    assert summary["stop_reason"].endswith("; the vehicle was told to hold, then to land"), summary["stop_reason"]


def test_kill_9_of_fly_takes_its_bundled_sitl_with_it(tmp_path):
    process = fly_until_row(None, tmp_path, 2, "--speed", "20")
    (sitl,) = children(process.pid)
    process.kill()
    process.wait(timeout=10)
    deadline = time.monotonic() + 10
    while Path(f"/proc/{sitl}").exists() and time.monotonic() < deadline:
        if Path(f"/proc/{sitl}/stat").read_text().split()[2] == "Z":
            break  # exited, not yet reaped
        time.sleep(0.1)
    alive = Path(f"/proc/{sitl}").exists() and Path(f"/proc/{sitl}/stat").read_text().split()[2] != "Z"
    if alive:
        os.kill(sitl, signal.SIGKILL)
    assert not alive, "the bundled SITL outlived its companion"


def test_resume_of_a_run_another_fly_is_flying_is_refused_at_once(tmp_path):
    # Paced to 5x: the first fly is still streaming (9 s of wall) when the second has started.
    first = fly_until_row(None, tmp_path, 2, "--speed", "5")
    try:
        run = only_run(tmp_path)
        started = time.monotonic()
        second = fly("--resume", str(run), "--iterations", "1", "--quiet", timeout=60)
        assert time.monotonic() - started < 10
        assert second.returncode == 1
        assert second.stderr.strip() == (f"ilc-companion fly: {run} is being flown by another ilc-companion "
                                         f"(PID {first.pid}): one run directory has one owner at a time; wait for "
                                         f"it to finish or stop it"), second.stderr
        assert sorted(p.name for p in (run / "flights").iterdir()) == ["flight_000.mcap", "flight_000.tlog",
                                                                       "link_from_000.tlog"]
    finally:
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=60)


SHORT_MISSION = """name: short
description: a quarter circle in 4 s, for tests of what happens around a flight
frame: enu
reference:
  generator: circle
  parameters: {radius: 0.5, omega: 0.4, z: 1.0}
  samples: {start: 0.0, stop: 4.0, step: 0.5}
timing: {waypoint_rate: 2.0, setpoint_rate: 20}
learning: {law: p-type, gain: [0.2, 0.2, 0.0, 0.0], stop_mse: 0.0001, iterations: 0}
safety:
  fence: {min: [-1.5, -1.5, 0.4], max: [1.5, 1.5, 2.0]}
"""


def fly_until_phase(out: Path, phase: str, *extra: str) -> tuple[subprocess.Popen, list[str]]:
    """Start `fly --json` on its bundled SITL; return once it reports `phase`, with the stdout lines so far."""
    mission = out / "short.yaml"
    out.mkdir(parents=True, exist_ok=True)
    mission.write_text(SHORT_MISSION)
    process = subprocess.Popen([sys.executable, "-m", "ilc_companion.cli", "fly", "--mission", str(mission),
                                "--out", str(out / "runs"), "--json", *extra],
                               cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in process.stderr:
        try:
            event = json.loads(line)
        except ValueError:
            continue
        if event.get("phase") == phase:
            return process
    raise AssertionError(f"fly ended before the {phase} phase: exit {process.wait()}")


def test_ctrl_c_while_the_last_landing_is_under_way_leaves_it_landing(tmp_path):
    """The session is over and the vehicle lands as told: Ctrl-C must not switch it to hold in the
    air and land it again, and the message must not suggest a --resume that would be refused."""
    process = fly_until_phase(tmp_path, "land", "--speed", "2")
    time.sleep(0.5)  # the vehicle is in its land mode now (about 1 s of its time)
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr
    error = stderr.strip().splitlines()[-1]
    assert "interrupted after the last flight; the vehicle was left landing" in error, error
    assert "--resume" not in error and "ilc-companion report" in error, error
    assert [json.loads(line)["exit_code"] for line in stdout.splitlines()] == [130]  # one result line
    run = only_run(tmp_path / "runs")
    modes = list(iter_modes(run / "flights" / "link_from_000.tlog"))
    assert modes[-1] == "land" and "hold" not in modes[modes.index("land"):], modes
    summary = json.loads((run / "summary.json").read_text())
    assert summary["stop"] == "iteration limit" and "while landing" in summary["stop_reason"]


def iter_modes(tlog: Path):
    """The modes the companion commanded of the bundled SITL (as PX4), in order."""
    from ilc_companion.link import autopilots

    log = mavutil.mavlink_connection(str(tlog))
    for msg in iter(lambda: log.recv_match(type="COMMAND_LONG"), None):
        if msg.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE and msg.get_srcSystem() == 255:
            yield autopilots.named("px4").mode_from_set_mode((msg.param1, msg.param2, msg.param3))


@pytest.mark.parametrize("signum, status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_as_the_vehicle_lands_gives_one_result_line_and_the_sitl_s_closing_line(tmp_path, signum, status):
    process = fly_until_phase(tmp_path, "landed")
    process.send_signal(signum)
    stdout, stderr = process.communicate(timeout=60)
    assert process.returncode == status, stderr
    assert "Traceback" not in stderr
    assert [json.loads(line)["exit_code"] for line in stdout.splitlines()] == [status]
    error = stderr.strip().splitlines()[-1]
    assert error.startswith("ilc-companion fly: interrupted after the last flight") and "ilc-companion report" in error
    assert "SITL stopped at" in stderr  # it shut down in order, not cut short


def test_a_signal_while_the_report_is_written_says_so_and_how_to_write_it_again(tmp_path):
    process = fly_until_phase(tmp_path, "landed")
    for line in process.stderr:  # the report starts once the SITL has stopped
        if "SITL stopped at" in line:
            break
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr
    assert [json.loads(line)["exit_code"] for line in stdout.splitlines()] == [130]
    error = stderr.strip().splitlines()[-1]
    assert "interrupted while writing the report" in error or "interrupted after the last flight" in error, error
    run = only_run(tmp_path / "runs")
    assert f"ilc-companion report {run}" in error
    report = subprocess.run([sys.executable, "-m", "ilc_companion.cli", "report", str(run)], cwd=REPO,
                            capture_output=True, text=True, timeout=120)
    assert report.returncode == 0 and (run / "report" / "report.md").is_file()


def test_a_ground_station_on_the_gcs_port_sees_the_mode_and_the_position_of_a_plain_fly(tmp_path):
    # A ground station listens where `fly --gcs-port` points the bundled SITL's ground-station link
    # (a free port: another SITL's on 14550 must not count), and only listens, as MAVProxy does.
    station = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=254)
    port = station.port.getsockname()[1]
    modes, heights, spans, mode = collections.Counter(), [], [], None
    process = subprocess.Popen([sys.executable, "-m", "ilc_companion.cli", "fly", "--mission", "lemniscate",
                                "--iterations", "0", "--gcs-port", str(port), "--out", str(tmp_path), "--quiet",
                                "--no-report"], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        while process.poll() is None:
            msg = station.recv_match(type=["HEARTBEAT", "LOCAL_POSITION_NED"], blocking=True, timeout=0.5)
            if msg is None:
                continue
            if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1:
                mode = mavutil.mode_string_v10(msg)
                modes[mode] += 1
            elif msg.get_type() == "LOCAL_POSITION_NED" and mode == "OFFBOARD":
                heights.append(-msg.z)
                spans.append((msg.x, msg.y))
        _, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
        station.close()
    assert process.returncode == 0, stderr
    assert {"OFFBOARD", "LAND"} <= set(modes), modes  # the mode as PX4 names it, as it changes
    # Positions while it flew the lemniscate: at its 1 m, and moving about (not one hover point).
    assert len(heights) > 100 and 0.8 < np.median(heights) < 1.2, (len(heights), np.median(heights))
    xy = np.array(spans)
    assert np.ptp(xy[:, 0]) > 1.0 and np.ptp(xy[:, 1]) > 0.5, np.ptp(xy, axis=0)


def test_a_lockstep_flight_s_tlog_lasts_its_simulated_time_on_the_epoch(tmp_path):
    started = time.time()
    result = fly("--mission", "lemniscate", "--iterations", "0", "--out", str(tmp_path), "--quiet", "--no-report")
    ended = time.time()
    assert result.returncode == 0, result.stderr
    tlog = only_run(tmp_path) / "flights" / "flight_000.tlog"
    log = mavutil.mavlink_connection(str(tlog))
    stamps, boot = [], []
    while (msg := log.recv_match()) is not None:
        stamps.append(msg._timestamp)
        if msg.get_srcSystem() == 1 and hasattr(msg, "time_boot_ms"):
            boot.append(msg.time_boot_ms / 1000.0)
    flown = boot[-1] - boot[0]  # the flight's duration on the vehicle's own clock
    assert flown > 50 and ended - started < flown  # faster than real time: the wall's would be shorter
    summary = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavsummarize", str(tlog)], capture_output=True,
                             text=True, timeout=120)
    said = [line for line in summary.stdout.splitlines() if line.startswith("Total time (mm:ss):")]
    minutes, seconds = said[-1].removeprefix("Total time (mm:ss):").split(":")
    assert abs(int(minutes) * 60 + int(seconds) - flown) <= 0.05 * flown, (said, flown)
    assert abs(stamps[-1] - stamps[0] - flown) <= 0.05 * flown
    # On the epoch: from the wall time the session began, advanced by the vehicle's time when the
    # flight began (its take-off came first); and it never goes back.
    assert started + boot[0] - 1 <= stamps[0] <= ended + boot[0], (started, stamps[0], boot[0], ended)
    assert all(b >= a for a, b in zip(stamps, stamps[1:]))


def test_fetch_ulog_on_a_vehicle_without_logs_says_so_once_and_keeps_the_run(tmp_path):
    result = fly("--mission", "lemniscate", "--iterations", "0", "--fetch-ulog", "--out", str(tmp_path), "--quiet",
                 "--no-report")
    assert result.returncode == 0, result.stderr
    warnings = [line for line in result.stderr.splitlines() if "warning" in line]
    assert warnings == ["ilc-companion fly: warning: --fetch-ulog: the vehicle did not answer LOG_REQUEST_LIST (3 "
                        "tries): it keeps no logs it can send over MAVLink (the bundled SITL has none); the run is "
                        "complete without it"], result.stderr
    run = only_run(tmp_path)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["iterations"][0]["vehicle_log"] is None and summary["stop"] == "iteration limit"
    assert sorted(p.suffix for p in (run / "flights").iterdir()) == [".csv", ".mcap", ".tlog", ".tlog"]
