"""MAVLink 2 signing: keys from a file or an environment variable, never from the command line
(where `ps` shows it) and never printed, and the signature check both ends of a link use. The
companion owns it; the bundled SITL (`ilc-companion sitl`) uses it from here.

SPEC is `file:PATH` or `env:NAME`. The content is either 64 hexadecimal digits (the 32-byte key
itself) or a passphrase, whose SHA-256 is the key (as MAVProxy's `signing setup PASSPHRASE` does).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import re
from pathlib import Path

from ..errors import BadInput

KEY_FILE_LIMIT = 4096  # bytes: a passphrase or 64 hex digits, with room for a comment-free line ending
_HEX_KEY = re.compile(r"^[0-9a-fA-F]{64}$")


class SigningKeyError(BadInput):
    pass


def load_signing_key(spec: str) -> bytes:
    kind, _, where = spec.partition(":")
    if kind == "file" and where:
        try:
            if not Path(where).is_file():  # a folder, /dev/zero, a FIFO: no key, or a read that never ends
                raise FileNotFoundError
            with open(where, "rb") as handle:
                raw = handle.read(KEY_FILE_LIMIT + 1)
            if len(raw) > KEY_FILE_LIMIT:
                raise ValueError
            secret = raw.decode("utf-8").strip()
        except (OSError, ValueError) as problem:  # UnicodeDecodeError is a ValueError
            raise SigningKeyError(f"--signing-key: cannot read {where} as a key ({problem.__class__.__name__}); "
                                  f"give file:PATH of a readable key file (a passphrase or 64 hex digits)") from None
    elif kind == "env" and where:
        secret = os.environ.get(where, "").strip()
        if not secret:
            raise SigningKeyError(f"--signing-key: environment variable {where} is empty or unset")
    else:
        raise SigningKeyError("--signing-key takes file:PATH or env:NAME (the key itself never goes on the "
                              "command line)")
    if _HEX_KEY.match(secret):
        return bytes.fromhex(secret)
    if len(secret) < 8:
        raise SigningKeyError("--signing-key: a passphrase needs at least 8 characters (or give 64 hex digits)")
    return hashlib.sha256(secret.encode("utf-8")).digest()


def verify_signature_before_timestamp(mav) -> None:
    """Make a pymavlink MAVLink object check a packet's signature before its timestamp counts.

    pymavlink (2.4.x) records a stream's timestamp before it checks the signature, so one packet
    signed with a wrong key, claiming another sender's link, system and component ids (all in the
    clear in its header) and a far-future timestamp, makes every genuine packet of that sender look
    like a replay: a forger without the key locks the real ground station out. Found by
    tests/test_fuzz_sitl.py."""

    def check_signature(msgbuf, src_system: int, src_component: int) -> bool:
        signing = mav.signing
        expected = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            return False  # forged: it must not touch any stream's timestamp
        timestamp = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
        stream = (msgbuf[-13], src_system, src_component)
        last = signing.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            return False  # a replay
        if last is None and timestamp + 6_000_000 < signing.timestamp:
            return False  # a new stream over a minute old
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True

    mav.check_signature = check_signature
