"""MAVLink 2 framing by hand: the same bytes pymavlink's `pack()` gives, without its message objects.

Under exact lockstep each end sends a few packets per grant (the companion its setpoint and grant,
the vehicle its telemetry), twenty grants a vehicle second, and each end's every microsecond is
the other's wait: packing a precompiled struct and framing it here costs a fifth of building
pymavlink's message object and packing it. Both ends frame with this one function; the rare
messages (commands, replies) go through pymavlink as usual.
"""

from __future__ import annotations

import hashlib
import struct

try:
    from fastcrc.crc16 import mcrf4xx as crc16  # what pymavlink checks and makes a packet's CRC with
except ImportError:  # an older pymavlink without it: its own, in Python
    def crc16(data: bytes, crc: int) -> int:
        from pymavlink.dialects.v20 import common

        checksum = common.x25crc()
        checksum.crc = crc
        checksum.accumulate(data)
        return checksum.crc

MARKER_V2 = 0xFD
INCOMPAT_SIGNED = 0x01
_HEADER = struct.Struct("<BBBBBBBHB")


def frame(mav, msgid: int, crc_extra: bytes, payload: bytes) -> bytes:
    """A MAVLink 2 packet of `payload` (the message's fields in wire order) from `mav`'s system and
    component, with its next sequence number, signed when `mav` signs what it sends; `crc_extra` is
    the byte its checksum ends with (the message definition's CRC_EXTRA)."""
    payload = payload.rstrip(b"\0") or b"\0"  # MAVLink 2 drops trailing zeros, keeps one byte
    signing = mav.signing
    packet = _HEADER.pack(MARKER_V2, len(payload), INCOMPAT_SIGNED if signing.sign_outgoing else 0, 0, mav.seq,
                          mav.srcSystem, mav.srcComponent, msgid & 0xFFFF, msgid >> 16) + payload
    mav.seq = (mav.seq + 1) & 0xFF
    packet += crc16(crc_extra, crc16(packet[1:], 0xFFFF)).to_bytes(2, "little")
    if signing.sign_outgoing:
        packet += bytes((signing.link_id,)) + signing.timestamp.to_bytes(8, "little")[:6]
        packet += hashlib.sha256(signing.secret_key + packet).digest()[:6]
        signing.timestamp += 1
    return packet
