"""The .tlog writer: every MAVLink message in and out, as QGroundControl and MAVProxy record
them (mavlogdump reads it), to any number of files at once."""

from __future__ import annotations

import struct
import threading
import time
from typing import BinaryIO


class TlogWriter:
    def __init__(self):
        self._files: dict[str, BinaryIO] = {}
        self._lock = threading.Lock()  # the link's receiving and sending threads both write

    def start(self, path) -> None:
        handle = open(path, "wb")
        with self._lock:
            self._files[str(path)] = handle

    def stop(self, path=None) -> None:
        """Close the .tlog at `path`, or every open one."""
        with self._lock:
            for key in list(self._files) if path is None else [str(path)]:
                handle = self._files.pop(key, None)
                if handle is not None:
                    handle.close()

    @property
    def recording(self) -> bool:
        """Whether any .tlog is open: a backend then frames its raw bytes into messages for it."""
        return bool(self._files)

    def write(self, message: bytes) -> None:
        if not self._files:
            return
        # .tlog: each message preceded by its wall time, big-endian microseconds since 1970.
        record = struct.pack(">Q", int(time.time() * 1e6)) + bytes(message)
        with self._lock:
            for handle in self._files.values():
                handle.write(record)
