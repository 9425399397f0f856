"""The vehicle's side of MAVLink 2 signing: its timestamps kept across restarts. Keys and the
signature check are the companion's (ilc_companion.link.signing)."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from ilc_companion.link.signing import SigningKeyError


STATE_FILE_LIMIT = 4 * 1024 * 1024  # bytes: a few thousand streams at most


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
        try:
            if not self.path.exists():
                return 0, {}
            if not self.path.is_file():  # /dev/zero, a FIFO, a folder: no state, or a read that never ends
                raise ValueError("not a regular file")
            with open(self.path, "rb") as handle:
                raw = handle.read(STATE_FILE_LIMIT + 1)
            if len(raw) > STATE_FILE_LIMIT:
                raise ValueError(f"over {STATE_FILE_LIMIT} bytes")
            data = json.loads(raw)
            streams = {(int(link), int(system), int(component)): int(stamp)
                       for link, system, component, stamp in data["streams"]}
            return int(data["timestamp"]), streams
        except (OSError, ValueError, KeyError, TypeError, OverflowError) as problem:
            raise SigningKeyError(f"signing state {self.path} is unreadable ({problem.__class__.__name__}: "
                                  f"{problem}): delete it to start afresh (packets signed in the last minute could "
                                  f"then be replayed "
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
