"""MAVLink 2 signing keys from a file or an environment variable, never from the command line
(where `ps` shows it) and never printed. Shared by `ilc-companion sitl` and `ilc-companion fly`.

SPEC is `file:PATH` or `env:NAME`. The content is either 64 hexadecimal digits (the 32-byte key
itself) or a passphrase, whose SHA-256 is the key (as MAVProxy's `signing setup PASSPHRASE` does).
"""

from __future__ import annotations

import hashlib
import os
import re

_HEX_KEY = re.compile(r"^[0-9a-fA-F]{64}$")


class SigningKeyError(ValueError):
    pass


def load_signing_key(spec: str) -> bytes:
    kind, _, where = spec.partition(":")
    if kind == "file" and where:
        try:
            with open(where, encoding="utf-8") as handle:
                secret = handle.read().strip()
        except (OSError, UnicodeDecodeError) as problem:
            raise SigningKeyError(f"--signing-key: cannot read {where} ({problem.__class__.__name__}); "
                                  f"give file:PATH of a readable key file") from None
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
