"""Frames a hostile or broken ground station sends: MAVLink 2 (and 1) packed by hand, sane or not."""

import math
import random
import struct

from sitl_process import TYPE_MASK_POSITION_YAW, mavlink

SPEED = 5
LOSS_T = float(SPEED)
HOVER = (0.2, 0.1, -1.0)
FAR = (3.0, -4.0, -2.5)  # where a hostile frame would take the vehicle if it were obeyed
NAN, INF = math.nan, math.inf
F32_MAX = 3.4028234e38
BAD_FLOATS = (NAN, INF, -INF, 1e30, -1e30, F32_MAX, -F32_MAX)
LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED
FORCE = 21196.0


class Forger:
    """Packs MAVLink 2 (and 1) frames from a made-up ground station, sane or otherwise."""

    def __init__(self, rng: random.Random, sysid=250, compid=190):
        self.rng = rng
        self.mav = mavlink.MAVLink(None, sysid, compid)

    def pack(self, msg) -> bytes:
        frame = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return frame

    def bad_crc(self, msg) -> bytes:
        frame = bytearray(self.pack(msg))
        crc = struct.unpack_from("<H", frame, len(frame) - 2)[0] ^ self.rng.randrange(1, 0x10000)
        struct.pack_into("<H", frame, len(frame) - 2, crc)
        return bytes(frame)

    def raw_v2(self, msgid: int, payload: bytes, crc_extra: int, incompat=0, good_crc=True, sysid=250) -> bytes:
        header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), incompat, 0, self.rng.randrange(256), sysid, 190,
                             msgid & 0xFFFF, msgid >> 16)
        crc = mavlink.x25crc(header[1:] + payload)
        crc.accumulate(bytes((crc_extra,)))
        value = crc.crc if good_crc else crc.crc ^ 0x5A5A
        return header + payload + struct.pack("<H", value)

    def raw_v1(self, msgid: int, payload: bytes, crc_extra: int, good_crc=True) -> bytes:
        header = struct.pack("<BBBBBB", 0xFE, len(payload), self.rng.randrange(256), 250, 190, msgid & 0xFF)
        crc = mavlink.x25crc(header[1:] + payload)
        crc.accumulate(bytes((crc_extra,)))
        value = crc.crc if good_crc else crc.crc ^ 0xA5A5
        return header + payload + struct.pack("<H", value)

    # -- message factories --------------------------------------------------------------------

    def setpoint(self, x, y, z, yaw=0.0, target=(1, 1), mask=TYPE_MASK_POSITION_YAW, frame=LOCAL_NED):
        return mavlink.MAVLink_set_position_target_local_ned_message(
            0, target[0], target[1], frame, mask, x, y, z, 0, 0, 0, 0, 0, 0, yaw, 0)

    def command(self, command, *params, target=(1, 1)):
        p = list(params) + [0.0] * (7 - len(params))
        return mavlink.MAVLink_command_long_message(target[0], target[1], command, 0, *p)

    def command_int(self, command, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0, target=(1, 1), frame=0):
        return mavlink.MAVLink_command_int_message(target[0], target[1], frame, command, 0, 0, p1, p2, p3, p4, x, y, z)

    def param_set(self, name: bytes, value, ptype=mavlink.MAV_PARAM_TYPE_REAL32, target=(1, 1)):
        return mavlink.MAVLink_param_set_message(target[0], target[1], name, value, ptype)

    def dangerous(self):
        """Frames that, if obeyed, would visibly change the flight (for corrupting, or misaddressing)."""
        return [
            self.setpoint(*FAR),
            self.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, NAN),
            self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE),
            self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 6),  # AUTO / LAND
            self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3),  # AUTO / LOITER (Hold)
            self.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH),
            self.command_int(mavlink.MAV_CMD_NAV_LAND),
            mavlink.MAVLink_set_mode_message(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 100925440),
            self.param_set(b"COM_OF_LOSS_T", 0.1),
            self.param_set(b"MPC_LAND_SPEED", 1.5),
        ]
