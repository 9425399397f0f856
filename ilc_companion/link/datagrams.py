"""Decoding a UDP datagram of whole MAVLink 2 packets at once, as pymavlink would, without its
parser's byte-at-a-time buffering.

pymavlink's `parse_buffer` goes through a buffer, a header unpack, a length check and a generic
field re-ordering for every packet: about three times the cost of what a packet needs. Over
exact lockstep every message the vehicle sends costs the companion's turn, and the vehicle's
every setpoint its own (ilc_companion/link/lockstep.py), so both ends decode the common case here:
a datagram that is nothing but whole, unsigned MAVLink 2 packets of known messages without array
fields. The message objects are pymavlink's own, with the same fields, header, buffer and CRC as
its decoder gives (tests/test_link.py compares them for every message the SITL streams). Anything
else (a signed packet, a MAVLink 1 one, a bad CRC, a truncated tail, an array field, an unknown
id) is not decoded here: `decode` answers None and the caller hands the datagram to pymavlink's
parser, which says BAD_DATA, checks signatures and keeps a tail for the next datagram as it does.
"""

from __future__ import annotations

from .framing import MARKER_V2, crc16

_HEADER_V2 = 10  # bytes before the payload
_CHECKSUM = 2


class DatagramDecoder:
    """Decodes whole-packet datagrams with `dialect` (a pymavlink dialect module) for a `mav`
    (its MAVLink object: only while it signs nothing and holds no bytes of a packet begun in an
    earlier datagram)."""

    def __init__(self, dialect, mav):
        self._mav = mav
        self._header = dialect.MAVLink_header
        # msgid -> (message class, its CRC_EXTRA as bytes, wire-order struct, its size, wire
        # position of each field in declaration order, the char fields' declaration positions)
        self._messages = {}
        for msgid, cls in dialect.mavlink_map.items():
            if sum(cls.lengths) != len(cls.lengths):
                continue  # arrays: pymavlink's decoder groups their elements
            strings = tuple(i for i, kind in enumerate(cls.fieldtypes) if kind == "char")
            self._messages[msgid] = (cls, bytes((cls.crc_extra,)), cls.unpacker, cls.unpacker.size,
                                     tuple(cls.orders), strings)

    def decode(self, data) -> list | None:
        """The messages of `data`, or None if it is not all whole packets this decodes (then
        pymavlink's parser decodes it)."""
        mav = self._mav
        if mav.signing.secret_key is not None or len(mav.buf) - mav.buf_index:
            return None
        data = bytes(data)
        messages, start, size, crc = [], 0, len(data), crc16
        while start < size:
            if size - start < _HEADER_V2 + _CHECKSUM or data[start] != MARKER_V2 or data[start + 2]:
                return None  # not MAVLink 2, signed or with unknown flags, or too short
            length = data[start + 1]
            end = start + _HEADER_V2 + length + _CHECKSUM
            msgid = data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16
            known = self._messages.get(msgid)
            if end > size or known is None:
                return None
            cls, extra, unpacker, wire_size, orders, strings = known
            checksum = data[end - 2] | data[end - 1] << 8
            if crc(extra, crc(data[start + 1:end - 2], 0xFFFF)) != checksum:
                return None
            payload = data[start + _HEADER_V2:end - 2]
            if length < wire_size:
                payload += bytes(wire_size - length)  # MAVLink 2 drops trailing zeros
            wire = unpacker.unpack(payload[:wire_size])
            fields = [wire[i] for i in orders]
            for i in strings:
                fields[i] = fields[i].rstrip(b"\x00")
            try:
                message = cls(*fields)
            except Exception:  # as pymavlink's decoder guards it: its parser then says BAD_DATA
                return None
            message._msgbuf = bytearray(data[start:end])
            message._payload = data[start + 6:end - 2]
            message._crc = checksum
            message._header = self._header(msgid, 0, data[start + 3], length, data[start + 4], data[start + 5],
                                           data[start + 6])
            messages.append(message)
            start = end
        return messages

