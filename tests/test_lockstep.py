"""SITL --lockstep: simulated time waits for a streaming companion that fell behind, boundedly."""

from __future__ import annotations

import json
import signal
import socket
import threading
import time

import numpy as np

from sitl.lockstep import Lockstep
from sitl_process import SitlProcess, free_udp_port
from flying import fly_until_row, mode_sequence, only_run
import pytest  # noqa: E402


pytestmark = pytest.mark.sitl  # every test here flies the bundled SITL


def test_time_waits_for_a_late_setpoint_and_goes_on_when_it_comes():
    lockstep = Lockstep(first_lead=0.06, patience=2.0)
    lockstep.setpoint(10_000, sim_time=10.0)
    receiver, sender = socket.socketpair()
    with receiver, sender:
        assert not lockstep.wait(10.05, True, [receiver], lambda: None)  # within the lead: no wait

        def on_input():
            stamp_ms = int(receiver.recv(16))
            lockstep.setpoint(stamp_ms, sim_time=10.07)

        threading.Timer(0.05, lambda: sender.send(b"10070")).start()
        started = time.monotonic()
        assert lockstep.wait(10.07, True, [receiver], on_input)
        assert 0.04 <= time.monotonic() - started < 1.0  # released by the setpoint, not the patience
        assert lockstep.holds == 1


def test_a_regular_stream_is_never_waited_for_and_a_late_one_costs_at_most_the_margin():
    lockstep = Lockstep(speed=1.0, margin=0.008)
    for k in range(20):  # a 20 Hz stream, stamps on the vehicle clock
        lockstep.setpoint(10_000 + 50 * k, sim_time=10.0 + 0.05 * k)
    newest = 10.0 + 0.05 * 19
    assert abs(lockstep.lead - 0.058) < 1e-9
    assert not lockstep.wait(newest + 0.058, True, [], lambda: None)  # the next one is just due
    lockstep.patience = 0.05
    started = time.monotonic()
    assert lockstep.wait(newest + 0.0585, True, [], lambda: None)  # past the margin: held
    assert time.monotonic() - started >= 0.04
    assert abs(Lockstep(speed=7.0, margin=0.008, wall_margin=0.003).margin - 0.021) < 1e-12  # 3 wall ms at 7x


def test_a_companion_that_is_gone_lets_time_run_on():
    lockstep = Lockstep(first_lead=0.06, patience=0.1)
    lockstep.setpoint(5_000, sim_time=5.0)
    receiver, sender = socket.socketpair()
    with receiver, sender:
        started = time.monotonic()
        assert lockstep.wait(5.2, True, [receiver], lambda: None)
        assert 0.09 <= time.monotonic() - started < 0.5
        # Patience spent: later steps do not wait again until a setpoint comes.
        assert not lockstep.wait(5.3, True, [receiver], lambda: None)
        # Not streaming (hold, land, a pilot's mode): never waits.
        lockstep.setpoint(5_300, sim_time=5.3)
        assert not lockstep.wait(5.5, False, [receiver], lambda: None)


def test_stamps_off_the_vehicle_clock_never_engage_it():
    lockstep = Lockstep(first_lead=0.06, patience=5.0)
    lockstep.setpoint(123_456, sim_time=20.0)  # a sender stamping its own uptime (MAVSDK does)
    lockstep.setpoint(0, sim_time=20.0)
    assert not lockstep.wait(20.5, True, [], lambda: None)


# Starved of CPU beside three other workers' SITLs, the SITL at 7x stopped its unrequested streams,
# the heartbeat among them, for 3.5 s during the take-off (seen in CI, and on c961c0f beside three
# busy loops): the test measures a free-running pace, so it takes the machine to itself.
@pytest.mark.alone
def test_a_stopped_companion_costs_the_vehicle_no_time(tmp_path):
    """SIGSTOP `fly` for 0.4 s of wall time mid-table with the SITL at 7x: free-running, that is
    2.8 s of vehicle time on one row (and the failsafe); in lockstep the stream shows no gap over
    the lead, and the flight goes on to the end."""
    setpoints = tmp_path / "setpoints.csv"
    port = free_udp_port()
    with SitlProcess(api_port=port, speed=7, wind="lab", truth_log=tmp_path / "truth.csv",
                     extra_args=["--lockstep", "--setpoint-log", str(setpoints)]) as sitl:
        process = fly_until_row(port, tmp_path / "runs", 10)
        try:
            process.send_signal(signal.SIGSTOP)
            time.sleep(0.4)
            process.send_signal(signal.SIGCONT)
            _, stderr = process.communicate(timeout=120)
        finally:
            if process.poll() is None:
                process.kill()
        modes = mode_sequence(sitl.read_truth())
    assert process.returncode == 0, stderr
    assert modes[modes.index("offboard"):] == ["offboard", "land"], modes  # no failsafe hold: COM_OF_LOSS_T kept
    entry = json.loads((only_run(tmp_path / "runs") / "summary.json").read_text())["iterations"][0]
    assert entry["skipped_rows"] == []
    arrivals = np.loadtxt(setpoints, delimiter=",", skiprows=1, usecols=0)
    streaming = arrivals[(arrivals >= entry["t0"]) & (arrivals <= entry["t0"] + 43)]
    assert np.diff(streaming).max() <= 0.1  # the 75 ms lead, a control period, the stamp behind the arrival
