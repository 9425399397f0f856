"""ilc_companion/link/datagrams.py: a datagram of whole packets decodes to exactly what pymavlink's
parser gives, for every message it takes on (both dialects: the companion's and the SITL's), and
anything else is left to that parser."""

import random

import pytest
from pymavlink.dialects.v20 import common

from ilc_companion.link.datagrams import DatagramDecoder
from ilc_companion.link.mavlink2 import mavlink as ardupilotmega

from mavlink_messages import random_message

def _plain(message) -> tuple:
    """Everything a message holds: its type, every attribute and its header's."""
    attributes = {key: bytes(value) if isinstance(value, bytearray) else value for key, value in vars(message).items()
                  if key != "_header"}
    return type(message), attributes, vars(message._header)


def _decoders(dialect):
    receiver = dialect.MAVLink(None, 255, 190)
    receiver.robust_parsing = True
    reference = dialect.MAVLink(None, 255, 190)
    reference.robust_parsing = True
    return DatagramDecoder(dialect, receiver), reference


@pytest.mark.parametrize("dialect", [common, ardupilotmega], ids=["common", "ardupilotmega"])
def test_whole_packets_decode_as_pymavlink_parses_them(dialect):
    rng = random.Random(7)
    decoder, reference = _decoders(dialect)
    sender = dialect.MAVLink(None, 1, 1)
    taken = [cls for cls in dialect.mavlink_map.values() if sum(cls.lengths) == len(cls.lengths)]
    lockstep_traffic = {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "NAMED_VALUE_INT", "SYS_STATUS",
                        "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG", "COMMAND_ACK", "STATUSTEXT"}
    assert lockstep_traffic <= {cls.msgname for cls in taken}
    for cls in taken:
        for _ in range(3):
            packets = [random_message(cls, rng).pack(sender) for _ in range(rng.randrange(1, 4))]
            sender.seq = rng.randrange(256)
            datagram = b"".join(packets)
            decoded = decoder.decode(datagram)
            assert decoded is not None, cls.msgname
            assert [_plain(m) for m in decoded] == [_plain(m) for m in reference.parse_buffer(datagram)], cls.msgname


def test_what_it_does_not_take_on_is_left_to_pymavlink():
    decoder, _ = _decoders(common)
    sender = common.MAVLink(None, 1, 1)
    position = sender.local_position_ned_encode(1234, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3).pack(sender)
    assert decoder.decode(position) is not None
    bad_crc = position[:-1] + bytes((position[-1] ^ 1,))
    arrays = sender.param_value_encode(b"MPC_XY_VEL", 1.5, 9, 100, 3).pack(sender)  # param_id is char[16]: fine
    assert decoder.decode(arrays) is not None
    quaternion = sender.attitude_target_encode(0, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5).pack(sender)
    sender.signing.secret_key, sender.signing.sign_outgoing, sender.signing.link_id = bytes(32), True, 0
    signed = sender.local_position_ned_encode(1234, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3).pack(sender)
    version_1 = common.MAVLink(None, 1, 1).heartbeat_encode(6, 8, 0, 0, 4).pack(common.MAVLink(None, 1, 1),
                                                                               force_mavlink1=True)
    for name, datagram in (("a bad CRC", bad_crc), ("a truncated tail", position + position[:20]),
                           ("MAVLink 1", version_1),
                           ("an array field", quaternion), ("a signed packet", signed),
                           ("bytes before a packet", b"\x00" + position), ("an unknown message id",
                                                                            position[:7] + b"\xff\xff\x00"
                                                                            + position[10:])):
        assert decoder.decode(datagram) is None, name
    receiver = common.MAVLink(None, 255, 190)
    signing = DatagramDecoder(common, receiver)
    receiver.signing.secret_key = bytes(32)  # a link that signs checks every signature itself
    assert signing.decode(position) is None
    tail = common.MAVLink(None, 255, 190)
    tail.parse_buffer(position[:15])  # the start of a packet from an earlier datagram
    assert DatagramDecoder(common, tail).decode(position) is None
