"""PARAM_VALUE / PARAM_SET values on the wire: the float field as each autopilot fills it."""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink

# Bytewise parameter encoding (PX4): an integer's bytes sit at the start of the float field.
# Otherwise (ArduPilot) the float is the value, cast.
_BYTEWISE_FORMATS = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B",
    mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H",
    mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink.MAV_PARAM_TYPE_INT32: "<i",
}
_FLOAT = struct.Struct("<f")


def encode_param(value: float, param_type: int, bytewise: bool) -> float:
    fmt = _BYTEWISE_FORMATS.get(param_type)
    if fmt is None or not bytewise:
        return value
    return _FLOAT.unpack(struct.pack(fmt, int(value)).ljust(4, b"\0"))[0]


def decode_param(value: float, param_type: int, bytewise: bool) -> float:
    fmt = _BYTEWISE_FORMATS.get(param_type)
    if fmt is None or not bytewise:
        return value
    return float(struct.unpack_from(fmt, _FLOAT.pack(value))[0])


def param_name(raw) -> str:
    """A 16-character param_id as it may arrive: str or bytes, NUL-padded or not."""
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", "replace")
    return raw.split("\0", 1)[0]
