"""MAVLink 2 signing: keys from files or the environment, and a signed SITL that an unsigned client
can neither arm nor command."""

import hashlib
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from ilc_companion.link.signing import SigningKeyError, load_signing_key  # noqa: E402
from sitl_process import SitlProcess, free_udp_port  # noqa: E402


pytestmark = pytest.mark.sitl  # every test here flies the bundled SITL

REPO = Path(__file__).resolve().parents[1]
mavlink = mavutil.mavlink


def test_keys_come_from_a_file_or_the_environment(tmp_path, monkeypatch):
    key_file = tmp_path / "key"
    key_file.write_text("correct horse battery staple\n")
    assert load_signing_key(f"file:{key_file}") == hashlib.sha256(b"correct horse battery staple").digest()
    monkeypatch.setenv("TEST_KEY", "ab" * 32)
    assert load_signing_key("env:TEST_KEY") == bytes.fromhex("ab" * 32)
    for spec, why in [("ab" * 32, "file:PATH or env:NAME"), ("env:NOT_SET_ANYWHERE", "empty or unset"),
                      (f"file:{tmp_path / 'missing'}", "cannot read")]:
        with pytest.raises(SigningKeyError, match=why) as caught:
            load_signing_key(spec)
        assert "ab" * 32 not in str(caught.value)  # a key is never echoed back
    key_file.write_text("short")
    with pytest.raises(SigningKeyError, match="at least 8"):
        load_signing_key(f"file:{key_file}")


def _arm_attempt(client, seconds=2.0) -> tuple[bool, bool]:
    """Send ARM (and an offboard switch) every 0.25 s for `seconds`, reading everything that comes
    back in between; (ack seen, armed seen) in that time."""
    acked = armed = False
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        client.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        client.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x09F8, 0, 0, -1,
                                                      0, 0, 0, 0, 0, 0, 0, 0)
        client.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
        window = min(time.monotonic() + 0.25, end)
        while (left := window - time.monotonic()) > 0:
            msg = client.recv_match(type=["COMMAND_ACK", "HEARTBEAT"], blocking=True, timeout=left)
            if msg is None:
                continue
            if msg.get_type() == "COMMAND_ACK":
                acked = True
            elif msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                armed = True
    return acked, armed


def test_unsigned_client_can_neither_arm_nor_command_a_signed_vehicle(tmp_path):
    key_file = tmp_path / "key"
    key_file.write_text("correct horse battery staple\n")
    unsigned = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    port = unsigned.port.getsockname()[1]
    with SitlProcess(api_port=port, speed=2, extra_args=["--signing-key", f"file:{key_file}"]):
        assert unsigned.wait_heartbeat(timeout=20) is not None  # it can listen...
        unsigned.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=10)
        acked, armed = _arm_attempt(unsigned)
        assert not acked and not armed  # ...but nothing it says is heard
        heartbeat = unsigned.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        assert not heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and heartbeat.custom_mode != 393216
        assert heartbeat.get_header().incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED  # the vehicle signs its packets
        # The same commands, signed with the key, are obeyed.
        unsigned.setup_signing(load_signing_key(f"file:{key_file}"), sign_outgoing=True)
        acked, armed = _arm_attempt(unsigned)
        assert acked and armed
    unsigned.close()


def test_fly_with_the_wrong_key_hears_no_vehicle(tmp_path):
    right, wrong = tmp_path / "right", tmp_path / "wrong"
    right.write_text("the right passphrase")
    wrong.write_text("the wrong passphrase")
    port = free_udp_port()
    with SitlProcess(api_port=port, speed=5, extra_args=["--signing-key", f"file:{right}"]):
        result = subprocess.run(
            [sys.executable, "-m", "ilc_companion.cli", "fly", "--connect", f"udpin:127.0.0.1:{port}",
             "--signing-key", f"file:{wrong}", "--timeout", "3", "--out", str(tmp_path / "runs")],
            cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 1
    assert "waiting for a heartbeat" in result.stderr.strip().splitlines()[-1]
    assert "passphrase" not in result.stderr + result.stdout


def test_a_packet_signed_with_a_wrong_key_cannot_lock_the_real_sender_out():
    """pymavlink alone records the forged packet's timestamp before it checks the signature; with
    verify_signature_before_timestamp (the SITL's endpoint and the companion's link) it cannot."""
    from ilc_companion.link.signing import verify_signature_before_timestamp

    key, wrong = bytes(range(32)), bytes(32)

    def sender(secret, timestamp):
        mav = mavlink.MAVLink(None, 245, 190)
        mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = secret, True, timestamp
        return mav

    def receiver(fixed):
        mav = mavlink.MAVLink(None, 1, 1)
        mav.signing.secret_key, mav.signing.timestamp = key, 1
        if fixed:
            verify_signature_before_timestamp(mav)
        return mav

    forged = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(sender(wrong, 2 ** 48 - 2))
    genuine = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(sender(key, 1_000_000))
    for fixed, heard in ((False, []), (True, ["HEARTBEAT"])):
        vehicle = receiver(fixed)
        vehicle.robust_parsing = True
        assert [m.get_type() for m in vehicle.parse_buffer(forged) or []] == ["BAD_DATA"]
        assert [m.get_type() for m in vehicle.parse_buffer(genuine) or [] if m.get_type() != "BAD_DATA"] == heard


REPLAY_SPEED = 20  # the SITLs of the replay test; its waits count the vehicle's time, not the wall's


def _vehicle_time(client, until_ms: int | None = None) -> int:
    """The vehicle's time (ms) from its telemetry: the next stamp, or the first at `until_ms` or later."""
    while True:
        msg = client.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=10)
        assert msg is not None, "the vehicle's telemetry stopped"
        if until_ms is None or msg.time_boot_ms >= until_ms:
            return msg.time_boot_ms


def _replay_arms(client, packet: bytes) -> bool:
    """Once the vehicle could arm (PX4's pre-arm checks take 5 simulated seconds), send the captured
    bytes; whether it then reports armed within 20 simulated seconds. (A second copy would be a
    replay to any vehicle.)"""
    assert client.wait_heartbeat(timeout=20) is not None
    _vehicle_time(client, until_ms=10_000)
    client.write(packet)
    until = _vehicle_time(client) + 20_000
    while True:
        msg = client.recv_match(type=["HEARTBEAT", "LOCAL_POSITION_NED"], blocking=True, timeout=10)
        assert msg is not None, "the vehicle's telemetry stopped"
        if msg.get_type() == "HEARTBEAT" and msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
            return True
        if msg.get_type() == "LOCAL_POSITION_NED" and msg.time_boot_ms >= until:
            return False


def test_a_signed_command_captured_before_a_restart_is_refused_after_it(tmp_path):
    """MAVLink takes a new stream within a minute of the receiver's time: a vehicle that forgot its
    senders' timestamps on restart would obey a replayed ARM. It keeps them beside its key."""
    key_file = tmp_path / "key"
    key_file.write_text("correct horse battery staple\n")
    # The listener checks no signatures: each restarted vehicle is a new stream to it.
    client = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    port = client.port.getsockname()[1]
    # The genuine ARM as an eavesdropper records it, stamped ten minutes ahead (a sender whose
    # clock runs fast): a stream over a minute old is refused by any vehicle, and the forgetful one
    # below must not depend on how fast this machine starts three SITLs (a loaded CI run took over
    # a minute once).
    sender = mavlink.MAVLink(None, 255, 190)
    sender.signing.secret_key = load_signing_key(f"file:{key_file}")
    sender.signing.sign_outgoing = True
    sender.signing.timestamp = int((time.time() - 1420070400 + 600) * 100_000)  # 10 us since 2015
    captured = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0,
                                                    0).pack(sender)
    signed = ["--signing-key", f"file:{key_file}"]
    try:
        with SitlProcess(api_port=port, speed=REPLAY_SPEED, extra_args=signed):
            assert _replay_arms(client, captured)  # the genuine packet, obeyed
        assert (tmp_path / "key.timestamps.json").is_file()
        with SitlProcess(api_port=port, speed=REPLAY_SPEED, extra_args=signed):  # restarted, same key
            assert not _replay_arms(client, captured)
        # A vehicle that forgot (a fresh state file) is what the replay fools: the test can fail.
        forgetful = signed + ["--signing-state", str(tmp_path / "fresh.json")]
        with SitlProcess(api_port=port, speed=REPLAY_SPEED, extra_args=forgetful):
            assert _replay_arms(client, captured)
    finally:
        client.close()


def test_the_bundled_sitl_keeps_its_signing_state_where_no_key_can_be_read_from_it(tmp_path, monkeypatch):
    from ilc_companion.sitl_child import SitlChildProcess

    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    key = bytes(range(32))
    with SitlChildProcess(free_udp_port(), "5", "calm", 0, signing_key=key):
        pass
    (state,) = (tmp_path / "state" / "ilc-companion").glob("signing-*.json")
    assert key.hex() not in state.read_text() and key.hex()[:16] not in state.name
