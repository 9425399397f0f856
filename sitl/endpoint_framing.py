"""MAVLink 2 framing and signing of the SITL's packets, by hand for the streamed telemetry.

The streams are packed with precompiled structs and framed here rather than through pymavlink's
message objects (about 0.5 us instead of 4 us a message): `service()` runs once per simulated
tick, often tens of thousands of times per wall second. The rare replies use pymavlink's own.
"""

from __future__ import annotations

import hashlib
import struct
import time

from pymavlink.dialects.v20 import common as mavlink

from ilc_companion.link.signing import verify_signature_before_timestamp

try:
    from fastcrc.crc16 import mcrf4xx as _crc16  # the backend pymavlink itself uses
except ImportError:  # older pymavlink releases did not depend on fastcrc

    def _crc16(data: bytes, crc: int) -> int:
        checksum = mavlink.x25crc()
        checksum.crc = crc
        checksum.accumulate(data)
        return checksum.crc


SYSTEM_ID = 1
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1

_HEADER = struct.Struct("<BBBBBBBHB")


def crc_extra(msgid: int) -> bytes:
    """The byte a message's checksum ends with (its definition's CRC_EXTRA)."""
    return bytes((mavlink.mavlink_map[msgid].crc_extra,))


def frame(mav: mavlink.MAVLink, msgid: int, crc_extra: bytes, payload: bytes) -> bytes:
    """A MAVLink 2 packet from this vehicle on `mav`'s link; the same framing pymavlink's pack() produces."""
    payload = payload.rstrip(b"\0") or b"\0"  # MAVLink 2 drops trailing zeros, keeps one byte
    signing = mav.signing
    packet = _HEADER.pack(
        mavlink.PROTOCOL_MARKER_V2, len(payload), mavlink.MAVLINK_IFLAG_SIGNED if signing.sign_outgoing else 0,
        0, mav.seq, SYSTEM_ID, COMPONENT_ID, msgid & 0xFFFF, msgid >> 16,
    ) + payload
    mav.seq = (mav.seq + 1) & 0xFF
    packet += _crc16(crc_extra, _crc16(packet[1:], 0xFFFF)).to_bytes(2, "little")
    if signing.sign_outgoing:
        packet += bytes((signing.link_id,)) + signing.timestamp.to_bytes(8, "little")[:6]
        packet += hashlib.sha256(signing.secret_key + packet).digest()[:6]
        signing.timestamp += 1
    return packet


def pack(mav: mavlink.MAVLink, message) -> bytes:
    """Frame a pymavlink message object (the replies, which are rare enough for it)."""
    packet = message.pack(mav)
    mav.seq = (mav.seq + 1) & 0xFF
    return packet


def sign(mav: mavlink.MAVLink, key: bytes, link_id: int) -> None:
    """Sign everything `mav` sends with `key`, and accept only signed packets but a radio's."""
    signing = mav.signing
    signing.secret_key = bytes(key)
    signing.sign_outgoing = True
    signing.link_id = link_id
    signing.allow_unsigned_callback = _radio_status_only
    # Signing timestamps must be near wall time (10 us units since 2015) for receivers
    # to accept a new stream, so unlike telemetry they do not follow simulated time.
    signing.timestamp = int((time.time() - 1_420_070_400) * 100_000)
    verify_signature_before_timestamp(mav)


def _radio_status_only(mav, msgid: int) -> bool:
    """With signing on, the one unsigned message still accepted (a radio's link report)."""
    return msgid == mavlink.MAVLINK_MSG_ID_RADIO_STATUS
