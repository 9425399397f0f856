"""The .tlog writer: every MAVLink message in and out, as QGroundControl and MAVProxy record
them (mavlogdump and mavsummarize read it), to any number of files at once.

Each message is stamped with the time it was sent or handled, in microseconds since 1970. A
vehicle that keeps its own time (a real one, a free-running SITL) is logged on the wall clock. A
vehicle in exact lockstep runs at whatever pace the two processes go (a 50 s flight in 2 s of the
wall), so its log is stamped with the vehicle's clock instead, anchored on the epoch at the wall
time the link first knew it: the log starts when the session did and lasts as long as the flight
did, and a ground station's tools show the flight's own duration."""

from __future__ import annotations

import struct
import threading
import time
from typing import BinaryIO, Callable


class TlogWriter:
    def __init__(self, vehicle_time: Callable[[], float | None] | None = None):
        """`vehicle_time`: the vehicle's time now in s, exactly, or None while it is not known yet;
        not given: the log is on the wall clock."""
        self._files: dict[str, BinaryIO] = {}
        self._lock = threading.Lock()  # the link's receiving and sending threads both write
        self._vehicle_time = vehicle_time
        self._anchor: tuple[float, float] | None = None  # (epoch s, vehicle s) when the vehicle's time was first known
        self._last_us = 0  # a log's stamps never go back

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

    def stamp_us(self) -> int:
        """Now, in the log's microseconds since 1970."""
        vehicle = self._vehicle_time() if self._vehicle_time is not None else None
        if vehicle is None:
            return int(time.time() * 1e6)
        if self._anchor is None:
            self._anchor = (time.time(), vehicle)
        return int((self._anchor[0] + vehicle - self._anchor[1]) * 1e6)

    def write(self, *messages: bytes) -> None:
        """Messages sent or handled at one moment (a datagram's): one stamp, one write per file."""
        if not self._files:
            return
        with self._lock:
            # .tlog: each message preceded by its time, big-endian microseconds since 1970.
            self._last_us = max(self._last_us, self.stamp_us())
            stamp = struct.pack(">Q", self._last_us)
            record = b"".join(stamp + bytes(message) for message in messages)
            for handle in self._files.values():
                handle.write(record)
