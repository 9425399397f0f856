"""MAVLink 2 signing keys from a file or an environment variable, never from the command line
(where `ps` shows it) and never printed. Shared by `ilc-companion sitl` and `ilc-companion fly`.

SPEC is `file:PATH` or `env:NAME`. The content is either 64 hexadecimal digits (the 32-byte key
itself) or a passphrase, whose SHA-256 is the key (as MAVProxy's `signing setup PASSPHRASE` does).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import re
from pathlib import Path

KEY_FILE_LIMIT = 4096  # bytes: a passphrase or 64 hex digits, with room for a comment-free line ending
_HEX_KEY = re.compile(r"^[0-9a-fA-F]{64}$")


class SigningKeyError(ValueError):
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


class SigningState:
    """The vehicle's signing timestamps, kept across restarts as an autopilot keeps its own.

    MAVLink accepts a new stream whose timestamp is within a minute of the receiver's: a vehicle
    that forgot, on restart, the last timestamp of each sender would take a signed ARM captured
    seconds before the restart. It is saved while the vehicle runs (every SAVE_PERIOD) and when it
    stops; a kill loses at most the last period, so only packets from that short span before a
    kill could be replayed to the restarted vehicle."""

    SAVE_PERIOD = 0.5  # wall s

    def __init__(self, path: Path):
        self.path = Path(path)
        self._saved: tuple | None = None

    @staticmethod
    def beside(spec: str, key: bytes) -> "SigningState":
        """Next to a key file (KEY.timestamps.json); for a key from the environment, in the user's state
        folder, named by a digest that does not reveal the key."""
        kind, _, where = spec.partition(":")
        if kind == "file":
            return SigningState(Path(f"{where}.timestamps.json"))
        folder = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state") / "ilc-companion"
        digest = hashlib.sha256(b"ilc-companion signing state\0" + key).hexdigest()[:16]
        return SigningState(folder / f"signing-{digest}.json")

    def load(self) -> tuple[int, dict[tuple[int, int, int], int]]:
        """(the vehicle's last signing timestamp, the last timestamp of every stream it accepted)."""
        if not self.path.exists():
            return 0, {}
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
            streams = {(int(link), int(system), int(component)): int(stamp)
                       for link, system, component, stamp in data["streams"]}
            return int(data["timestamp"]), streams
        except (OSError, ValueError, KeyError, TypeError) as problem:
            raise SigningKeyError(f"signing state {self.path} is unreadable ({problem.__class__.__name__}): delete "
                                  f"it to start afresh (packets signed in the last minute could then be replayed "
                                  f"once)") from None

    def save(self, timestamp: int, streams: dict[tuple[int, int, int], int]) -> None:
        state = (timestamp, tuple(sorted(streams.items())))
        if state == self._saved:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        temporary = self.path.with_name(f".{self.path.name}.tmp")
        temporary.write_text(json.dumps({"timestamp": timestamp,
                                         "streams": [[*stream, stamp] for stream, stamp in state[1]]}),
                             encoding="utf-8")
        os.replace(temporary, self.path)
        self._saved = state
