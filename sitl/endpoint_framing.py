"""MAVLink 2 framing and signing of the SITL's packets, by hand for the streamed telemetry.

The streams are packed with precompiled structs and framed by the companion's own framing
(ilc_companion/link/framing.py, one framing for both ends) rather than through pymavlink's message
objects (about 0.5 us instead of 4 us a message): `service()` runs once per simulated tick, often
tens of thousands of times per wall second. The rare replies use pymavlink's own.
"""

from __future__ import annotations

import time

from pymavlink.dialects.v20 import common as mavlink

from ilc_companion.link.framing import frame
from ilc_companion.link.signing import verify_signature_before_timestamp

__all__ = ["COMPONENT_ID", "SYSTEM_ID", "crc_extra", "frame", "pack", "sign"]

SYSTEM_ID = 1
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1


def crc_extra(msgid: int) -> bytes:
    """The byte a message's checksum ends with (its definition's CRC_EXTRA)."""
    return bytes((mavlink.mavlink_map[msgid].crc_extra,))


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
