"""Malformed or hostile input never crashes the endpoint and never moves the vehicle.

The vehicle hovers in OFFBOARD on a setpoint that the test client keeps streaming at 10 Hz
(simulated). Meanwhile a second UDP socket sends a few thousand packets in categories: random
garbage, real frames with a wrong CRC, truncated frames, unknown message ids with a valid CRC,
invalid incompat flags, MAVLink 1 frames, oversize and concatenated datagrams, setpoints with
NaN/inf/1e30/out-of-range fields or unknown frames/masks, commands and setpoints addressed to
another system or component, commands to us with NaN/inf/absurd parameters, and absurd
PARAM_SET values. Every "dangerous" frame (land, disarm, far-away setpoint, mode change) is
either broken or addressed elsewhere, so a correct endpoint must ignore or refuse all of it.

Checked after each category and over the whole flood: the SITL process is alive, heartbeats
and LOCAL_POSITION_NED keep coming, the vehicle stays armed in OFFBOARD within 0.1 m of its
setpoint (LOCAL_POSITION_NED and the ground-truth log), no hostile command was ACCEPTED, the
parameters are unchanged, and no handler raised (no traceback on the SITL's stderr).
"""

import math
import random
import socket
import struct

import pytest

from forgery import BAD_FLOATS, FAR, FORCE, HOVER, INF, LOSS_T, NAN, SPEED, Forger
from sitl_process import PX4_AUTO_LOITER, PX4_OFFBOARD, mavlink


pytestmark = pytest.mark.sitl  # every test here flies the bundled SITL

def categories(forger: Forger, rng: random.Random):
    """(name, list of datagrams) in the order they are sent."""
    f = forger
    cats = []

    cats.append(("random garbage", [
        rng.randbytes(rng.randrange(0, 300)) for _ in range(300)
    ] + [bytes((rng.choice((0xFD, 0xFE)),)) + rng.randbytes(rng.randrange(0, 280))
         for _ in range(300)]))

    cats.append(("valid frames, wrong CRC", [f.bad_crc(rng.choice(f.dangerous())) for _ in range(400)]))

    def truncate(frame):
        return frame[:rng.randrange(1, len(frame) - 1)]

    cats.append(("truncated frames", [truncate(f.pack(rng.choice(f.dangerous()))) for _ in range(300)]
                 + [truncate(f.pack(rng.choice(f.dangerous())))
                    + f.pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)) for _ in range(50)]))

    known = set(mavlink.mavlink_map)
    unknown_ids = [i for i in (rng.randrange(300, 1 << 24) for _ in range(2000)) if i not in known][:300]
    cats.append(("unknown message ids, valid CRC", [
        f.raw_v2(msgid, rng.randbytes(rng.randrange(1, 256)), rng.randrange(256))
        for msgid in unknown_ids
    ]))

    def payload_of(msg):
        frame = f.pack(msg)
        return frame[10:-2], msg.crc_extra, msg.id

    odd = []
    for _ in range(60):
        payload, extra, msgid = payload_of(rng.choice(f.dangerous()))
        odd.append(f.raw_v2(msgid, payload, extra, incompat=rng.choice((0x02, 0x04, 0x80, 0xFE))))
        odd.append(f.raw_v2(msgid, payload, extra, incompat=0x01, good_crc=False)  # "signed", bad CRC
                   + rng.randbytes(13))
        odd.append(f.raw_v1(msgid & 0xFF, payload[:40], extra, good_crc=False))
    # Over-long payload with a valid CRC for a message whose contents are absurd anyway.
    for _ in range(40):
        payload, extra, msgid = payload_of(f.setpoint(NAN, NAN, NAN))
        odd.append(f.raw_v2(msgid, payload + rng.randbytes(200), extra))
    # Oversize datagrams and many frames in one datagram.
    odd += [rng.randbytes(rng.choice((1500, 9000, 65000))) for _ in range(6)]
    odd += [b"".join(f.bad_crc(rng.choice(f.dangerous())) for _ in range(100)) for _ in range(10)]
    odd += [b"", b"\xfd", b"\xfe", b"\xfd\xff", b"\xfd" * 300]
    cats.append(("flags, MAVLink 1, over-long and oversize", odd))

    bad_setpoints = []
    for _ in range(250):
        xyz = list(FAR)
        for i in rng.sample(range(3), rng.randrange(1, 4)):
            xyz[i] = rng.choice(BAD_FLOATS)
        target = rng.choice(((1, 1), (0, 0), (1, 0)))
        bad_setpoints.append(f.setpoint(*xyz, yaw=rng.choice((0.0, NAN)), target=target))
    bad_setpoints += [f.setpoint(*p) for p in ((2000.0, 0.0, -1.0), (0.0, -5000.0, -1.0), (0.0, 0.0, -500.0),
                                                (0.0, 0.0, 50.0))] * 5
    bad_setpoints += [f.setpoint(*FAR, frame=rng.choice((0, 8, 9, 21, 200, 255))) for _ in range(40)]
    bad_setpoints += [f.setpoint(*FAR, mask=rng.choice((0xFFFF, 0x0DC7, 0x0FFF, 0x0001, 0x0C07))) for _ in range(40)]
    # Our own point with a NaN or infinite yaw: the position may be taken, the yaw must not.
    bad_setpoints += [f.setpoint(*HOVER, yaw=rng.choice((NAN, INF, -INF))) for _ in range(40)]
    cats.append(("setpoints with NaN/inf/1e30, out-of-range, unknown frame or mask",
                 [f.pack(m) for m in bad_setpoints]))

    foreign = []
    for _ in range(300):
        msg = rng.choice(f.dangerous())
        target = rng.choice(((42, 1), (42, 0), (1, 42), (255, 1)))
        if hasattr(msg, "target_system"):
            msg.target_system = target[0]
        if hasattr(msg, "target_component"):
            msg.target_component = target[1]
        if msg.get_type() == "SET_MODE" and target[0] == 1:
            msg.target_system = 42  # SET_MODE has no component: only a foreign system misaddresses it
        foreign.append(f.pack(msg))
    cats.append(("commands and setpoints for system 42 or component 42", foreign))

    nasty = []
    for _ in range(60):
        nasty.append(f.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, rng.choice(BAD_FLOATS + (0.5, -1.0, 2.0)),
                               rng.choice((FORCE, NAN, 0.0))))
        nasty.append(f.command(mavlink.MAV_CMD_DO_SET_MODE, rng.choice((NAN, INF, 1e30, 1.5, 0.0)),
                               rng.choice((4.0, NAN, 1e30)), rng.choice((6.0, NAN))))
        nasty.append(f.command(mavlink.MAV_CMD_DO_SET_MODE, 1,
                               rng.choice((NAN, INF, 1e30, -6.0, 6.5, 99.0, 0.0, 2.0)), rng.choice((NAN, 0.0, 99.0))))
        nasty.append(f.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, rng.choice((NAN, INF, 1e30, 99.0, 2.5, -3.0))))
        nasty.append(f.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[rng.choice(BAD_FLOATS) for _ in range(7)]))
        nasty.append(f.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, rng.choice((NAN, INF, 1e30, -1.0, 1e9, 2.5)),
                               rng.choice((NAN, INF, -INF))))
        nasty.append(f.command(mavlink.MAV_CMD_REQUEST_MESSAGE, rng.choice((NAN, INF, 1e30, -5.0, 1e9, 2.5))))
        nasty.append(f.command(rng.randrange(40000, 65536), *[rng.choice(BAD_FLOATS) for _ in range(7)]))
        nasty.append(f.command_int(rng.choice((mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_DO_SET_MODE, 400, 511)),
                                   rng.choice(BAD_FLOATS), rng.choice(BAD_FLOATS), rng.choice(BAD_FLOATS),
                                   rng.choice(BAD_FLOATS), rng.randrange(-2**31, 2**31),
                                   rng.randrange(-2**31, 2**31), rng.choice(BAD_FLOATS), frame=rng.randrange(256)))
        invalid_custom_mode = rng.choice((0xFFFFFFFF, 2 << 16, 5 << 16, 200 << 16, 4 << 16 | 99 << 24))
        nasty.append(mavlink.MAVLink_set_mode_message(1, rng.choice((0, 0xFF)), invalid_custom_mode))
    cats.append(("commands to us with NaN/inf/absurd parameters", [f.pack(m) for m in nasty]))

    params = []
    names = (b"COM_OF_LOSS_T", b"COM_FAIL_ACT_T", b"COM_OBL_RC_ACT", b"MIS_TAKEOFF_ALT", b"MPC_LAND_SPEED",
             b"AP_POS_P", b"AP_ALT_P", b"SYS_AUTOSTART", b"\xff\xfe\x80garbage\x00", b"X" * 16, b"",
             b"\x00COM_OF_LOSS_T")
    types = (mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32, 0, 200, 255)
    for _ in range(250):
        params.append(f.param_set(rng.choice(names), rng.choice(BAD_FLOATS), rng.choice(types)))
    # Denormals and -0: below the range of these REAL32 parameters (COM_FAIL_ACT_T may be 0, so
    # not that one). With an integer param_type their bits would decode to 0 or 1, in range for
    # some: see test_param_set_with_a_mismatched_type_is_refused.
    for _ in range(50):
        params.append(f.param_set(rng.choice((b"COM_OF_LOSS_T", b"MIS_TAKEOFF_ALT", b"MPC_LAND_SPEED")),
                                  rng.choice((1e-45, -1e-45, -0.0))))
    params += [mavlink.MAVLink_param_request_read_message(1, 1, rng.choice(names), rng.choice((-2, -1, 32767, 500)))
               for _ in range(40)]
    params += [mavlink.MAVLink_mission_count_message(1, 1, rng.randrange(65536), rng.randrange(256)) for _ in range(20)]
    params += [mavlink.MAVLink_mission_request_list_message(1, 1, rng.randrange(256)) for _ in range(20)]
    params += [mavlink.MAVLink_timesync_message(0, rng.randrange(-2**63, 2**63)) for _ in range(20)]
    params += [mavlink.MAVLink_ping_message(rng.randrange(2**64), rng.randrange(2**32), 0, 0) for _ in range(20)]
    cats.append(("absurd PARAM_SET values and odd protocol requests", [f.pack(m) for m in params]))
    return cats


def int_from_bytewise(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]


def test_hostile_input_neither_crashes_nor_moves_the_vehicle(mavlink_sitl):
    # Forge everything first: building it mid-flight would pause the setpoint stream.
    rng = random.Random(20240601)
    flood = categories(Forger(rng), rng)
    # 1 s of wall time before the offboard-loss failsafe, as `fly` gives its own SITL: a pause of
    # this VM must not be what drops the vehicle out of OFFBOARD (the failsafe is tested elsewhere).
    client, sitl = mavlink_sitl(speed=SPEED, truth_log=True, params={"COM_OF_LOSS_T": LOSS_T})
    client.wait_heartbeat()
    client.wait_position_estimate()
    ack = client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HEARTBEAT, 200_000)
    hb_period = 0.2 if ack.result == mavlink.MAV_RESULT_ACCEPTED else 1.0

    assert client.arm().result == mavlink.MAV_RESULT_ACCEPTED
    assert client.command(mavlink.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN).result == 0
    client.wait_until(lambda: client.custom_mode == PX4_AUTO_LOITER and client.position[2] < -0.9,
                      timeout=30, sim_timeout=8, what="take-off complete")
    client.start_streaming(*HOVER, 0.0)
    client.sim_wait(0.3)
    assert client.set_px4_mode(6, 0).result == mavlink.MAV_RESULT_ACCEPTED
    client.wait_mode(PX4_OFFBOARD, timeout=10, sim_timeout=2)
    client.sim_wait(5.0)
    assert client.distance_to(HOVER) < 0.05, client.position
    client.wait_msg("SYS_STATUS", timeout=10)
    errors_before = client.last["SYS_STATUS"].errors_comm

    worst = [0.0, None]  # largest distance from the setpoint seen in LOCAL_POSITION_NED, and where
    # Largest tilt: a single obeyed far-away setpoint lasts only until our next one (50 ms), too
    # short to move the vehicle a centimetre, but the attitude loop answers it within that time.
    tilt = [0.0, None]

    def watch(m):
        if m.get_type() == "LOCAL_POSITION_NED":
            d = math.dist((m.x, m.y, m.z), HOVER)
            if d > worst[0]:
                worst[:] = [d, (m.time_boot_ms, m.x, m.y, m.z)]
        elif m.get_type() == "ATTITUDE":
            a = max(abs(m.roll), abs(m.pitch))
            if a > tilt[0]:
                tilt[:] = [a, (m.time_boot_ms, m.roll, m.pitch, m.yaw)]

    client.listeners.append(watch)
    # 10 Hz from here: an obeyed hostile setpoint then lasts long enough (up to 0.1 s) to show.
    client.setpoint_period_ms = 100.0

    hostile = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    hostile.bind(("127.0.0.1", 0))
    hostile.setblocking(False)
    vehicle = client.vehicle_address
    assert vehicle is not None
    replies = mavlink.MAVLink(None, 250, 190)
    replies.robust_parsing = True
    hostile_acks = []

    def drain_replies():
        while True:
            try:
                data = hostile.recv(65536)
            except BlockingIOError:
                return
            for m in replies.parse_buffer(data) or ():
                if m.get_type() == "COMMAND_ACK":
                    hostile_acks.append(m)
            replies.buf = bytearray()
            replies.buf_index = 0
            replies.expected_length = mavlink.HEADER_LEN_V1 + 2

    sent = 0
    windows = []
    try:
        for name, datagrams in flood:
            t0 = client.sim_time
            hb_before, pos_before = client.heartbeats, client.counts["LOCAL_POSITION_NED"]
            for i in range(0, len(datagrams), 15):
                for datagram in datagrams[i:i + 15]:
                    try:
                        hostile.sendto(datagram, vehicle)
                        sent += 1
                    except OSError:  # EMSGSIZE for the 65000-byte ones on some kernels
                        pass
                client.spin(0.008)
                drain_replies()
            client.sim_wait(2 * hb_period + 0.2)  # let the state settle and a couple of heartbeats come
            drain_replies()
            windows.append((name, t0, client.sim_time))
            where = f"after '{name}': {client.summary()}"
            assert sitl.alive(), f"SITL died {where}\n{sitl.describe()}"
            assert client.heartbeats > hb_before, f"no heartbeat {where}"
            assert client.counts["LOCAL_POSITION_NED"] > pos_before + 10, f"no positions {where}"
            assert client.armed and client.custom_mode == PX4_OFFBOARD, f"mode/arming changed {where}"
            assert client.distance_to(HOVER) < 0.1, f"vehicle moved {where}"
            assert worst[0] < 0.1, f"vehicle moved to {worst[1]} {where}"
            assert tilt[0] < 0.02, f"vehicle tilted (t, roll, pitch, yaw) {tilt[1]} {where}"
            assert abs(client.last["ATTITUDE"].yaw) < 0.02, f"yaw changed {where}"
    finally:
        hostile.close()

    assert sent >= 3000, sent
    client.sim_wait(1.0)
    assert client.armed and client.custom_mode == PX4_OFFBOARD
    status = client.wait_msg("SYS_STATUS", timeout=10)
    assert status.errors_comm > errors_before, "the endpoint counted no bad packets: did the flood arrive?"
    # The endpoint answered the hostile socket (so it was heard) and refused every command it was sent.
    assert len(hostile_acks) > 100, len(hostile_acks)
    accepted = [a for a in hostile_acks if a.result == mavlink.MAV_RESULT_ACCEPTED]
    assert not accepted, f"hostile commands accepted: {[(a.command, a.result) for a in accepted[:10]]}"

    # Parameters unchanged (COM_OBL_RC_ACT is an INT32: PX4 sends its bytes in the float).
    client.stop_streaming()  # (the reads below take a moment; offboard loss no longer matters)
    expected = {"COM_OF_LOSS_T": LOSS_T, "COM_FAIL_ACT_T": 5.0, "MIS_TAKEOFF_ALT": 1.0, "MPC_LAND_SPEED": 0.4,
                "AP_POS_P": 0.24, "AP_ALT_P": 0.8}
    for name, value in expected.items():
        assert client.param_read(name).param_value == pytest.approx(value, rel=1e-6), name
    assert int_from_bytewise(client.param_read("COM_OBL_RC_ACT").param_value) == 4
    assert int_from_bytewise(client.param_read("SYS_AUTOSTART").param_value) == 4901

    # Ground truth over the whole flood: never more than 0.1 m off, always armed in offboard.
    flood_start, flood_end = windows[0][1], windows[-1][2]
    sitl.stop()
    rows = [r for r in sitl.read_truth() if flood_start <= r["time_s"] <= flood_end]
    assert len(rows) > 40 * (flood_end - flood_start), (len(rows), flood_start, flood_end)
    for r in rows:
        true_error = math.dist((r["true_n"], r["true_e"], r["true_d"]), HOVER)
        est_error = math.dist((r["est_n"], r["est_e"], r["est_d"]), HOVER)
        window = next((name for name, a, b in windows if a <= r["time_s"] <= b), "?")
        assert true_error < 0.1 and est_error < 0.1, f"off by {true_error:.3f} m at {r['time_s']} s ({window})"
        assert r["armed"] == 1 and r["mode"] == "offboard", f"{r} ({window})"
    # No handler blew up on the way (the endpoint logs such exceptions with a traceback).
    stderr = sitl.stderr_text()
    assert "Traceback" not in stderr and "handler failed" not in stderr, stderr[-3000:]
    assert sitl.returncode == 0, sitl.describe()


def test_param_set_with_a_mismatched_type_is_refused(mavlink_sitl):
    """A PARAM_SET whose param_type is not the parameter's own is malformed: PX4 refuses it
    ("param types mismatch") and keeps the value. Decoding the float's bits as the claimed
    integer type instead turns NaN (bits 0x7FC00000, low byte 0) into 0 and the denormal 1e-45
    (bits 0x00000001) into 1, both inside the range of these REAL32 parameters."""
    client, sitl = mavlink_sitl(speed=10)
    client.wait_heartbeat()
    for name, value, ptype, default in (
        ("COM_FAIL_ACT_T", NAN, mavlink.MAV_PARAM_TYPE_UINT8, 5.0),
        ("MPC_LAND_SPEED", 1e-45, mavlink.MAV_PARAM_TYPE_INT32, 0.4),
        ("MIS_TAKEOFF_ALT", struct.unpack("<f", struct.pack("<i", 3))[0], mavlink.MAV_PARAM_TYPE_INT32, 1.0),
    ):
        client.param_set(name, value, ptype)
        echo = client.wait_msg("PARAM_VALUE", lambda m: m.param_id == name, timeout=5, what=f"echo of {name}")
        assert echo.param_type == mavlink.MAV_PARAM_TYPE_REAL32
        assert echo.param_value == pytest.approx(default), f"{name} = {echo.param_value} after a type-{ptype} set"
        assert client.param_read(name).param_value == pytest.approx(default)
    assert sitl.alive()
