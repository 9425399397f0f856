"""ilc_companion/link/framing.py: a packet framed by hand is byte for byte what pymavlink's own
pack() gives, for every message without array fields of both dialects, signed and unsigned, and
both ends' sequence numbers and signing timestamps move as pymavlink's do."""

import random

import pytest
from pymavlink.dialects.v20 import common

from ilc_companion.link import framing
from ilc_companion.link.mavlink2 import mavlink as ardupilotmega

from mavlink_messages import random_message


def _senders(dialect, signed: bool):
    ours, theirs = dialect.MAVLink(None, 255, 191), dialect.MAVLink(None, 255, 191)
    for mav in (ours, theirs):
        mav.seq = 250  # the sequence number wraps on the way
        if signed:
            mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.link_id = bytes(range(32)), True, 3
            mav.signing.timestamp = 123_456_789
    return ours, theirs


def _as_bytes(value):
    return value.encode() if isinstance(value, str) else value  # pymavlink's message keeps a char field as given


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
@pytest.mark.parametrize("dialect", [common, ardupilotmega], ids=["common", "ardupilotmega"])
def test_a_packet_framed_by_hand_is_pymavlink_s_own(dialect, signed):
    rng = random.Random(11)
    ours, theirs = _senders(dialect, signed)
    for cls in dialect.mavlink_map.values():
        if sum(cls.lengths) != len(cls.lengths):
            continue  # arrays: pymavlink packs their elements apart; nothing framed here has any
        message = random_message(cls, rng)
        expected = message.pack(theirs)
        theirs.seq = (theirs.seq + 1) % 256  # what MAVLink.send does after pack()
        wire = [_as_bytes(getattr(message, name)) for name in cls.ordered_fieldnames]
        assert framing.frame(ours, cls.id, bytes((cls.crc_extra,)), cls.unpacker.pack(*wire)) == expected, cls.msgname
        assert (ours.seq, ours.signing.timestamp) == (theirs.seq, theirs.signing.timestamp)
