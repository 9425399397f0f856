"""Random MAVLink messages of any definition, for the tests of decoding and framing by hand."""

import random
import struct

_INTEGERS = {"int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i", "uint32_t": "I",
             "int64_t": "q", "uint64_t": "Q"}


def _value(kind: str, length: int, rng: random.Random):
    if kind == "char":
        return bytes(rng.choice(b"ABCXYZ_09") for _ in range(rng.randrange(0, length + 1)))
    if kind in ("float", "double"):
        return struct.unpack("<f", struct.pack("<f", rng.uniform(-1e3, 1e3)))[0] if rng.random() > 0.2 else 0.0
    bits = 8 * struct.calcsize(_INTEGERS[kind])
    signed = not kind.startswith("u")
    low, high = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    return rng.choice((0, 1, low, high, rng.randint(low, high)))


def random_message(cls, rng: random.Random):
    lengths = dict(zip(cls.fieldnames, cls.array_lengths or [0] * len(cls.fieldnames)))
    return cls(*(_value(kind, lengths.get(name) or 1, rng) for name, kind in zip(cls.fieldnames, cls.fieldtypes)))
