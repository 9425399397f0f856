"""Exact lockstep (ilc_companion/link/lockstep.py): the vehicle's time moves only as the companion
grants it, every row switch lands on its tick, and the same seed is the same run."""

import contextlib
import json
import os
import random
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from link_proxy import LinkProxy  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common  # noqa: E402
from sitl_process import SitlProcess, free_udp_port, ports_of_fly  # noqa: E402
from flying import fly_until_row  # noqa: E402

from ilc_companion.link import lockstep  # noqa: E402
from ilc_companion.link.connection import Connection  # noqa: E402
from ilc_companion.link.errors import LinkError  # noqa: E402
from ilc_companion.link.pymavlink_link import PymavlinkLink  # noqa: E402

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[1]


def fly(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ilc_companion.cli", "fly", "--quiet", "--no-report", *argv],
                          cwd=REPO, capture_output=True, text=True, timeout=240)


def run_of(out: Path) -> Path:
    return next(out.iterdir())


def test_the_vehicle_runs_to_the_granted_time_and_stands_there():
    port = free_udp_port()
    client = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    try:
        with SitlProcess(api_port=port, speed="max", extra_args=["--exact-lockstep"]):
            assert client.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None
            stamps = []
            for granted in (5, 1000, 1000, 1900):  # 1000 twice: an already reached grant is answered too
                client.mav.named_value_int_send(0, lockstep.NAME, granted)
                while True:
                    message = client.recv_match(blocking=True, timeout=5)
                    assert message is not None, f"no answer to the grant of {granted} ms"
                    if message.get_type() == "NAMED_VALUE_INT":
                        assert lockstep.is_lockstep(message)
                        break
                    if hasattr(message, "time_boot_ms"):
                        stamps.append(message.time_boot_ms)
                assert message.time_boot_ms == message.value == granted  # on the tick, 5 ms each
                assert max(stamps) <= granted
            time.sleep(0.5)  # half a second of the wall: the vehicle's time stands
            late = client.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.3)
            assert late is None or late.time_boot_ms <= 1900
    finally:
        client.close()


def _is_answer(message, granted: int) -> bool:
    """The vehicle's answer to a grant of `granted` ms (not the announce it sends every second of
    the wall until its first grant, at the tick it stands at: 0)."""
    return message.get_type() == "NAMED_VALUE_INT" and lockstep.is_lockstep(message) and message.value == granted


@contextlib.contextmanager
def _vehicle_waiting_for_grants():
    """A bundled SITL in exact lockstep whose first heartbeat came: (grant(ms), receive() -> (the
    datagram, its messages)) of a companion socket it sends to."""
    companion = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    companion.bind(("127.0.0.1", 0))
    companion.settimeout(5)
    parser, sender = common.MAVLink(None), common.MAVLink(None, 255, 190)

    def receive():
        data = companion.recv(65535)
        return data, parser.parse_buffer(data) or []

    try:
        with SitlProcess(api_port=companion.getsockname()[1], speed="max", extra_args=["--exact-lockstep"]) as sitl:
            vehicle = ("127.0.0.1", sitl.info["bound"]["api"])
            while "HEARTBEAT" not in [m.get_type() for m in receive()[1]]:
                pass
            yield (lambda ms: companion.sendto(sender.named_value_int_encode(0, lockstep.NAME, ms).pack(sender),
                                               vehicle)), receive
    finally:
        companion.close()


def test_what_the_vehicle_sends_while_it_steps_comes_where_it_stands_and_its_answer_last():
    """The telemetry of the ticks stepped for a grant arrives when the vehicle stands, in order and
    coalesced into datagrams of at most lockstep.DATAGRAM_BYTES, and the answer ends the last of
    them: the companion wakes once for a grant's whole answer."""
    with _vehicle_waiting_for_grants() as (grant, receive):
        grant(1000)
        datagrams = []
        while not datagrams or not any(_is_answer(m, 1000) for m in datagrams[-1][1]):
            data, received = receive()
            if not any(_is_answer(m, 0) for m in received):  # an announce from before the grant
                datagrams.append((len(data), received))
    messages = [m for _, received in datagrams for m in received]
    answers = [m for m in messages if _is_answer(m, 1000)]
    assert len(answers) == 1 and messages[-1] is answers[0]
    telemetry = messages[:-1]
    stamps = [m.time_boot_ms for m in telemetry if hasattr(m, "time_boot_ms")]
    assert len(stamps) > 100 and stamps == sorted(stamps) and stamps[-1] <= 1000  # a second of 50 Hz streams
    assert all(size <= lockstep.DATAGRAM_BYTES for size, _ in datagrams)
    assert len(datagrams) <= len(messages) / 10, [len(received) for _, received in datagrams]


def test_a_grant_s_whole_answer_is_one_datagram():
    """A grant of one setpoint period (50 ms) is answered with a single datagram: its telemetry and
    then the answer."""
    with _vehicle_waiting_for_grants() as (grant, receive):
        for granted in range(50, 550, 50):
            grant(granted)
            received = []
            while not received or any(_is_answer(m, 0) for m in received):  # skip an announce
                received = receive()[1]
            assert len(received) > 1 and _is_answer(received[-1], granted), [m.get_type() for m in received]


def reached_after(client, granted: int) -> int:
    """Grant `granted` ms and return the tick the vehicle says it stands at."""
    client.mav.named_value_int_send(0, lockstep.NAME, granted)
    while True:
        message = client.recv_match(type="NAMED_VALUE_INT", blocking=True, timeout=5)
        assert message is not None, f"no answer to the grant of {granted} ms"
        if lockstep.is_lockstep(message):
            return message.value


def test_a_released_vehicle_runs_on_its_own_until_it_is_granted_again():
    port = free_udp_port()
    client = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    try:
        with SitlProcess(api_port=port, speed=20, extra_args=["--exact-lockstep"]) as sitl:
            assert client.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None
            assert reached_after(client, 1000) == 1000
            client.mav.named_value_int_send(0, lockstep.NAME, lockstep.RELEASE)  # the companion leaves
            end, stamps = time.monotonic() + 0.5, []  # 10 s of vehicle time at 20x, waiting for nobody
            while time.monotonic() < end:  # read as it comes: a full socket would drop the answer below
                message = client.recv_match(blocking=True, timeout=0.1)
                if message is not None and hasattr(message, "time_boot_ms"):
                    stamps.append(message.time_boot_ms)
            assert max(stamps) > 5000, max(stamps)
            ran_to = reached_after(client, 0)  # a grant behind it: answered where it stands
            assert ran_to >= max(stamps), (ran_to, max(stamps))
            time.sleep(0.3)  # in lockstep again: it stands there
            assert reached_after(client, 0) == ran_to
            sitl.stop()
        # The free run is told apart from the stepping in lockstep.
        closing = sitl.stderr_text().strip().splitlines()[-1]
        free_run = re.search(r"s stepping, ([\d.]+) s running on its own once released", closing)
        assert free_run and 0.4 < float(free_run.group(1)) < 5, closing
    finally:
        client.close()


def no_answer_within(client, seconds: float) -> bool:
    """True if no LOCKSTEP answer reaches `client` in `seconds` of the wall."""
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        message = client.recv_match(type="NAMED_VALUE_INT", blocking=True, timeout=left)
        if message is not None and lockstep.is_lockstep(message):
            return False
    return True


@pytest.mark.parametrize("companion, refused", [((), 9), (("--lockstep-companion", "any"), 8)],
                         ids=["where-it-sends", "any"])
def test_only_its_companion_drives_a_standalone_vehicle(companion, refused):
    """A stranger's grants, releases and absurd grants are refused (not answered, no time passes),
    also one that claims the companion's ids from another address; so is a grant of the companion's
    own beyond the horizon (lockstep.MAX_GRANT_AHEAD_MS past where the vehicle stands). The
    companion is the peer where the API link sends, or with 'any' the first whose grant is taken:
    the stranger's first grant, refused for the horizon, pins nobody (and is not counted)."""
    port = free_udp_port()
    client = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    try:
        with SitlProcess(api_port=port, speed=20, extra_args=["--exact-lockstep", *companion]) as sitl:
            assert client.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None
            vehicle = f"udpout:127.0.0.1:{sitl.info['bound']['api']}"
            strangers = [mavutil.mavlink_connection(vehicle, source_system=system) for system in (254, 255)]
            try:
                strangers[0].mav.named_value_int_send(0, lockstep.NAME, 2_000_000_000)  # before anyone granted
                assert no_answer_within(strangers[0], 0.2), "a grant of 23 days was answered"
                assert reached_after(client, 1000) == 1000  # the first granter: the companion from now on
                for stranger in strangers:  # 255: the companion's system id, from another address
                    for granted in (2_000_000_000, 0, lockstep.RELEASE, 5000):
                        stranger.mav.named_value_int_send(0, lockstep.NAME, granted)
                        assert no_answer_within(stranger, 0.2), f"a stranger's grant of {granted} ms was answered"
                time.sleep(0.3)  # 6 s of vehicle time at 20x, if a stranger's release had let it run
                assert reached_after(client, 0) == 1000
            finally:
                for stranger in strangers:
                    stranger.close()
            beyond = 1000 + lockstep.MAX_GRANT_AHEAD_MS + 5
            client.mav.named_value_int_send(0, lockstep.NAME, beyond)
            assert no_answer_within(client, 0.3), "a grant beyond the horizon was answered"
            assert reached_after(client, 0) == 1000
            assert reached_after(client, 1000 + lockstep.MAX_GRANT_AHEAD_MS) == 1000 + lockstep.MAX_GRANT_AHEAD_MS
            sitl.stop()
        assert f"refused {refused} lockstep messages not from its companion" in sitl.stderr_text()
    finally:
        client.close()


def test_another_peer_s_release_leaves_the_companion_in_lockstep(tmp_path):
    """A second client that closes its link (a release) while fly streams: the vehicle keeps waiting
    for fly's grants. It used to run free: fly's pending grant went unanswered and the flight was lost."""
    port = free_udp_port()
    with SitlProcess(api_port=port, speed="max", wind="lab", extra_args=["--exact-lockstep"]) as sitl:
        process = fly_until_row(port, tmp_path / "runs", 5, "--exact-lockstep")
        other = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sitl.info['bound']['api']}", source_system=254)
        try:
            for _ in range(20):
                other.mav.named_value_int_send(0, lockstep.NAME, lockstep.RELEASE)
                time.sleep(0.05)
            _, stderr = process.communicate(timeout=120)
        finally:
            other.close()
            if process.poll() is None:
                process.kill()
    assert process.returncode == 0, stderr
    entry = json.loads((run_of(tmp_path / "runs") / "summary.json").read_text())["iterations"][0]
    assert entry["skipped_rows"] == []


def mse_of(out: Path) -> list[float]:
    return [entry["mse"] for entry in json.loads((run_of(out) / "summary.json").read_text())["iterations"]]


def lockstep_stranger(vehicle_ports: tuple[int, ...], companion_port: int, stop: threading.Event) -> None:
    """A stranger on the loopback: grants (absurd, behind, releases) to the vehicle, on each of its
    links (the API's and the ground station's), and answers that would move the companion's clock,
    under the vehicle's own ids, to the companion."""
    rng = random.Random(19)
    to_vehicle = [mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                             source_component=191) for port in vehicle_ports]  # the companion's ids
    as_vehicle = mavutil.mavlink_connection(f"udpout:127.0.0.1:{companion_port}", source_system=1,
                                            source_component=1)
    try:
        while not stop.wait(0.005):
            for link in to_vehicle:
                granted = rng.choice((2_000_000_000, 0, lockstep.RELEASE, rng.randrange(0, 200_000)))
                link.mav.named_value_int_send(0, lockstep.NAME, granted)
            reached = rng.choice((2_000_000_000, rng.randrange(0, 200_000)))
            as_vehicle.mav.named_value_int_send(reached, lockstep.NAME, reached)
    finally:
        for link in to_vehicle:
            link.close()
        as_vehicle.close()


def test_a_stranger_s_lockstep_messages_change_nothing_in_a_fly(tmp_path):
    """While `fly` flies its own SITL, a stranger sends LOCKSTEP grants and releases to the vehicle's
    port and LOCKSTEP answers to the companion's: the flight is the one flown without it, digit for
    digit, and the vehicle says it refused them. (It used to run off towards a grant of 23 days, and
    the companion's clock to jump: exit 1, the vehicle landing by failsafe.)"""
    returncode, stderr = fly_alone_and_beside(tmp_path, lockstep_stranger)
    assert returncode == 0, stderr
    assert mse_of(tmp_path / "beside") == mse_of(tmp_path / "alone")
    refused = re.search(r"refused (\d+) lockstep messages not from its companion", stderr)
    assert refused and int(refused.group(1)) > 10, stderr[-2000:]


def test_a_lost_grant_or_answer_is_sent_again(tmp_path):
    """The link loses two grants in a row on the way up and an answer on the way down: the companion
    grants the same time again until the vehicle answers, and the flight is the one flown without
    losses, digit for digit. (It used to wait 5 s for the lost answer and abort.)"""
    mse = {}
    for name, lost_up, lost_down in (("intact", {}, {}),
                                     ("lossy", {"NAMED_VALUE_INT": {300, 301}}, {"NAMED_VALUE_INT": {600}})):
        companion_port = free_udp_port()
        with LinkProxy(companion_port) as proxy, \
                SitlProcess(api_port=proxy.vehicle_port, speed="max", extra_args=["--exact-lockstep"]):
            proxy.lost_up, proxy.lost_down = lost_up, lost_down
            done = fly("--iterations", "0", "--connect", f"udpin:127.0.0.1:{companion_port}", "--exact-lockstep",
                       "--out", str(tmp_path / name))
        assert done.returncode == 0, done.stderr
        mse[name] = mse_of(tmp_path / name)
    assert proxy.dropped == ["lost NAMED_VALUE_INT"] * 2 + ["lost NAMED_VALUE_INT down"]
    assert mse["lossy"] == mse["intact"]


def test_a_vehicle_that_stops_answering_grants_is_lost_after_the_patience_and_not_before():
    """A stopped SITL's time stands with it: the link waits out its patience (a loaded machine
    can deschedule the vehicle for seconds), then names the problem."""
    port = free_udp_port()
    with SitlProcess(api_port=port, speed="max", extra_args=["--exact-lockstep"]) as sitl:
        link = PymavlinkLink(Connection("udpin", "127.0.0.1", port), exact_lockstep=True)
        try:
            link.connect(timeout=10)
            link.pump_until(1.0)
            sitl.process.send_signal(signal.SIGSTOP)  # descheduled 6 s, as CI's load once did
            threading.Timer(6.0, sitl.process.send_signal, (signal.SIGCONT,)).start()
            link.pump_until(2.0)
            assert link.clock.now() >= 2.0
            link.lockstep_patience = 2.0
            sitl.process.send_signal(signal.SIGSTOP)
            try:
                started = time.monotonic()
                with pytest.raises(LinkError, match=r"stopped answering the lockstep for 2 s at 2\.0\d\d s"):
                    link.pump_until(3.0)
                assert time.monotonic() - started >= 2.0
            finally:
                sitl.process.send_signal(signal.SIGCONT)
        finally:
            link.close()


def test_the_same_seed_is_the_same_run_and_another_seed_is_not(tmp_path):
    runs = {}
    for name, seed in (("first", "0"), ("again", "0"), ("other", "1")):
        done = fly("--mission", "lemniscate", "--iterations", "1", "--seed", seed, "--out", str(tmp_path / name))
        assert done.returncode == 0, done.stderr
        run = run_of(tmp_path / name)
        runs[name] = (json.loads((run / "summary.json").read_text()),
                      {p.name: p.read_bytes() for p in (run / "tables").iterdir()})
    mse = {name: [entry["mse"] for entry in summary["iterations"]] for name, (summary, _) in runs.items()}
    assert mse["first"] == mse["again"] and runs["first"][1] == runs["again"][1]  # every digit, every table
    assert mse["other"] != mse["first"]
    assert runs["first"][0]["vehicle"]["sitl_lockstep"] == "exact"


def test_every_row_switch_lands_on_its_tick_and_the_stream_never_pauses(tmp_path):
    port, log = free_udp_port(), tmp_path / "setpoints.csv"
    with SitlProcess(api_port=port, speed="max", wind="lab", params={"COM_OF_LOSS_T": 1.0},
                     extra_args=["--exact-lockstep", "--setpoint-log", str(log)]):
        done = fly("--mission", "lemniscate", "--iterations", "0", "--connect", f"udpin:127.0.0.1:{port}",
                   "--exact-lockstep", "--out", str(tmp_path / "runs"))
    assert done.returncode == 0, done.stderr
    entry = json.loads((run_of(tmp_path / "runs") / "summary.json").read_text())["iterations"][0]
    arrivals = np.loadtxt(log, delimiter=",", skiprows=1, usecols=(0, 1, 2, 3), ndmin=2)
    t0, rate, rows = entry["t0"], entry["waypoint_rate"], 43
    streaming = arrivals[(arrivals[:, 0] >= t0 - 1e-9) & (arrivals[:, 0] <= t0 + rows / rate + 1e-9)]
    changed = np.r_[True, np.any(np.abs(np.diff(streaming[:, 1:], axis=0)) > 1e-6, axis=1)]
    switches = streaming[changed, 0][1:rows]  # rows 1..42 becoming active (row 0 follows the start)
    np.testing.assert_allclose(switches, t0 + np.arange(1, rows) / rate, atol=1e-9)
    assert np.diff(streaming[:, 0]).max() <= 2 / 20 + 1e-9  # 2 / setpoint_rate


def test_exact_lockstep_is_refused_where_it_cannot_be(capsys):
    bounded_too = subprocess.run([sys.executable, "-m", "sitl", "--lockstep", "--exact-lockstep"], cwd=REPO,
                                 capture_output=True, text=True, timeout=60)
    assert bounded_too.returncode == 2 and "choose one" in bounded_too.stderr
    mavsdk = fly("--exact-lockstep", "--backend", "mavsdk", "--connect", "udpin://0.0.0.0:14999")
    assert mavsdk.returncode == 2 and "--exact-lockstep needs --backend pymavlink" in mavsdk.stderr


@pytest.mark.parametrize("sitl_lockstep, fly_lockstep, says", [
    (False, True, "runs on its own clock (its telemetry goes on) and never answered a lockstep grant"),
    (True, False, "is a bundled SITL in exact lockstep: its time stands until it is granted some"),
])
def test_a_clock_mode_that_does_not_match_the_vehicle_s_names_the_flag_and_leaves_no_run(
        tmp_path, sitl_lockstep, fly_lockstep, says):
    port = free_udp_port()
    with SitlProcess(api_port=port, speed=5, extra_args=["--exact-lockstep"] if sitl_lockstep else []):
        started = time.monotonic()
        result = fly("--connect", f"udpin:127.0.0.1:{port}", *(["--exact-lockstep"] if fly_lockstep else []),
                     "--iterations", "0", "--out", str(tmp_path / "runs"), "--timeout", "30")
        took = time.monotonic() - started
    error = result.stderr.strip().splitlines()[-1]
    assert result.returncode == 1 and says in error, error
    assert ("without --exact-lockstep" if fly_lockstep else "fly it with --exact-lockstep") in error
    assert "may have crashed" not in error and "MAV_" not in error
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())
    assert took < 20  # said at once, not after the position timeout


def arming_stranger(companion_port: int, stop: threading.Event) -> None:
    """Pretends to be the vehicle (system 1, component 1) from its own address: 'Disarmed' texts,
    disarmed heartbeats and accepted ARM answers, at 20 Hz."""
    stranger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{companion_port}", source_system=1, source_component=1)
    try:
        while not stop.is_set():
            stranger.mav.statustext_send(6, b"Disarmed by stranger")
            stranger.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3)
            stranger.mav.command_ack_send(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 255, 191)
            stop.wait(0.05)
    finally:
        stranger.close()


def test_a_stranger_s_disarm_texts_and_heartbeats_change_nothing_in_a_fly(tmp_path):
    """Someone on the network sends the companion 'Disarmed' texts and disarmed heartbeats under the
    vehicle's ids: the flight goes on as flown without them (it used to stop at once, 'disarmed in
    flight', leaving an armed vehicle uncommanded in the air)."""
    returncode, stderr = fly_alone_and_beside(tmp_path, lambda vehicle_ports, companion_port, stop:
                                              arming_stranger(companion_port, stop))
    assert returncode == 0, stderr
    assert mse_of(tmp_path / "beside") == mse_of(tmp_path / "alone")


def fly_alone_and_beside(tmp_path, stranger_at):
    """Fly the reference once alone (tmp_path/alone) and once with `stranger_at(vehicle_ports,
    companion_port, stop)` running in a thread from row 3 on (tmp_path/beside): the second fly's
    (exit status, stderr)."""
    alone = fly("--iterations", "0", "--out", str(tmp_path / "alone"))
    assert alone.returncode == 0, alone.stderr
    process = fly_until_row(None, tmp_path / "beside", 3, "--no-report")
    stop = threading.Event()
    try:
        companion_port, vehicle_ports = ports_of_fly(process)
        assert len(vehicle_ports) == 2, vehicle_ports  # its API link and its ground-station link
        stranger = threading.Thread(target=stranger_at, args=(vehicle_ports, companion_port, stop))
        stranger.start()
        _, stderr = process.communicate(timeout=120)
    finally:
        stop.set()
        if process.poll() is None:
            process.kill()
    stranger.join(timeout=5)
    return process.returncode, stderr
