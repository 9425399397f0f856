"""Downloading the vehicle's own flight log over MAVLink, as QGroundControl does: LOG_REQUEST_LIST
answered by a LOG_ENTRY per log, LOG_REQUEST_DATA answered by LOG_DATA packets of 90 bytes each,
LOG_REQUEST_END when done. PX4 lists its ULogs (.ulg), ArduPilot its dataflash logs (.bin), the
same way; an autopilot that keeps no logs (the bundled SITL) answers nothing.

The newest log, the highest id (both number their logs in the order written, PX4 from 0 and
ArduPilot from 1, so last_log_num is not an id on both), is the one of the flight that just
landed: PX4 and ArduPilot log from arming to disarming by default. It is taken once its size
stands still between two listings (the autopilot closes it a moment after it disarms). It comes
in windows of bytes asked for one at a time; packets lost on the way (UDP drops what a slow reader
does not take in time) are asked for again until the file is whole, or nothing new came for the
time allowed. Nothing is written unless the whole log came."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .errors import LinkError

LOG_DATA_BYTES = 90  # what one LOG_DATA carries
ALL = 0xFFFF  # LOG_REQUEST_LIST's last id: every log


class NoVehicleLogs(LinkError):
    """The vehicle keeps no log it can send (it did not answer the list, or listed none)."""


class LogDownloadFailed(LinkError):
    """The log did not come whole within the time allowed."""


@dataclass
class VehicleLog:
    id: int
    size: int  # bytes
    time_utc: int  # s since 1970 the autopilot gives the log (0: it does not know)
    path: Path | None = None  # where it was written
    requests: int = 0  # LOG_REQUEST_DATA sent: 1 when nothing was lost
    seconds: float = 0.0  # wall s the download took


@dataclass
class LogProtocol:
    """What the download needs from a link: the three requests, a way to handle the vehicle's
    messages for a while (which calls `heard` with every LOG_ENTRY and LOG_DATA), and its clock."""

    request_list: Callable[[int, int], None]  # (first id, last id)
    request_data: Callable[[int, int, int], None]  # (log id, offset, bytes)
    request_end: Callable[[], None]
    pump: Callable[[float], None]  # handle the vehicle's messages for up to s
    now: Callable[[], float]  # the link's clock, s


class LogDownload:
    list_wait = 1.0  # s (link clock) for the list's answers before asking again
    list_attempts = 3
    settle = 0.5  # s (link clock) between the two listings whose sizes must agree
    settle_attempts = 5
    quiet = 0.2  # s (link clock) without a packet of the range asked for before it is asked for again
    # Bytes asked for at once: a window that came whole doubles, one that lost packets halves. A
    # reader slower than the autopilot's link (Python is) loses what overflows its socket's buffer,
    # and an autopilot serves one request at a time (a new one replaces the one under way).
    first_window, min_window, max_window = 512 * LOG_DATA_BYTES, 16 * LOG_DATA_BYTES, 2048 * LOG_DATA_BYTES
    pump_step = 0.005  # s (link clock) of messages handled between looks at the window

    def __init__(self, protocol: LogProtocol):
        self.protocol = protocol
        self._entries: dict[int, object] = {}
        self._count: int | None = None  # num_logs the vehicle said
        self._log_id: int | None = None
        self._data: bytearray = bytearray()
        self._have: bytearray = bytearray()  # 1 for every byte received
        self._missing = 0  # bytes not received yet
        self._first_missing = 0  # no byte before it is missing
        self._heard_data = 0.0

    def heard(self, message) -> None:
        """Every LOG_ENTRY and LOG_DATA from the vehicle."""
        kind = message.get_type()
        if kind == "LOG_ENTRY":
            self._count = message.num_logs
            if message.num_logs:
                self._entries[message.id] = message
        elif kind == "LOG_DATA" and message.id == self._log_id and message.count:
            start = message.ofs
            end = min(start + min(message.count, LOG_DATA_BYTES), len(self._data))
            if start < end:
                self._missing -= self._have.count(0, start, end)
                self._data[start:end] = bytes(message.data[:end - start])
                self._have[start:end] = b"\x01" * (end - start)
                self._heard_data = self.protocol.now()

    # -- the list ---------------------------------------------------------------------------------
    def newest(self) -> VehicleLog:
        """The newest log, once its size stands still (PX4 closes it a moment after disarming), or
        as far as it had come after `settle_attempts` listings (ArduPilot logs on for a while after
        disarming, and stops once a download begins); NoVehicleLogs if there is none."""
        entry = self._list()
        for _ in range(self.settle_attempts):
            self.protocol.pump(self.settle)
            again = self._list()
            if (again.id, again.size) == (entry.id, entry.size):
                break
            entry = again
        return VehicleLog(entry.id, entry.size, entry.time_utc)

    def _list(self):
        """The newest entry of a complete listing (every one of num_logs came; the ones lost are asked for
        again with the whole list)."""
        self._entries, self._count = {}, None
        for _ in range(self.list_attempts):
            self.protocol.request_list(0, ALL)
            deadline = self.protocol.now() + self.list_wait
            while self.protocol.now() < deadline:
                self.protocol.pump(0.02)
                if self._count == 0:
                    raise NoVehicleLogs("the vehicle lists no logs (is its logging off? PX4: SDLOG_MODE; "
                                        "ArduPilot: LOG_BACKEND_TYPE)")
                if self._count is not None and len(self._entries) >= self._count:
                    return self._entries[max(self._entries)]
        if self._count is None:
            raise NoVehicleLogs(f"the vehicle did not answer LOG_REQUEST_LIST ({self.list_attempts} tries): it keeps "
                                f"no logs it can send over MAVLink (the bundled SITL has none)")
        raise LogDownloadFailed(f"the vehicle listed {len(self._entries)} of its {self._count} logs in "
                                f"{self.list_attempts} tries")

    # -- the data ---------------------------------------------------------------------------------
    def download(self, log: VehicleLog, path: Path, stall: float) -> VehicleLog:
        """The whole log into `path` (written only when whole); LogDownloadFailed when no new byte came
        for `stall` s of the link's clock (a log of any size comes over a slow radio as well)."""
        if log.size <= 0:
            raise LogDownloadFailed(f"the vehicle's newest log (id {log.id}) is empty")
        wall = time.monotonic()
        self._log_id = log.id
        self._data, self._have = bytearray(log.size), bytearray(log.size)
        self._missing, self._first_missing = log.size, 0
        missing, progressed, window = log.size, self.protocol.now(), self.first_window
        try:
            while (gap := self._first_gap()) is not None:
                start, end = gap
                count = min(end - start, window)
                self.protocol.request_data(log.id, start, count)
                log.requests += 1
                self._heard_data = asked = self.protocol.now()
                while self._have.find(0, start, start + count) >= 0:  # that range is not whole yet
                    self.protocol.pump(self.pump_step)
                    if self.protocol.now() - max(self._heard_data, asked) > self.quiet:
                        break  # the rest of it was lost: ask again
                whole = self._have.find(0, start, start + count) < 0
                window = min(2 * window, self.max_window) if whole else max(window // 2, self.min_window)
                now = self.protocol.now()
                if self._missing < missing:
                    missing, progressed = self._missing, now
                elif now - progressed > stall:
                    raise LogDownloadFailed(f"the vehicle's log {log.id} stopped coming after {log.size - missing} of "
                                            f"{log.size} bytes ({stall:g} s without one, {log.requests} requests); "
                                            f"fetch it with a ground station, or allow it longer with --timeout")
        finally:
            self._log_id = None
            self.protocol.request_end()
        partial = path.with_name(path.name + ".partial")
        try:
            with open(partial, "wb") as handle:
                handle.write(self._data)
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(partial, path)
        finally:
            partial.unlink(missing_ok=True)
        log.path, log.seconds = path, time.monotonic() - wall
        return log

    def _first_gap(self) -> tuple[int, int] | None:
        start = self._have.find(0, self._first_missing)
        if start < 0:
            return None
        self._first_missing = start
        end = self._have.find(1, start)
        return start, len(self._have) if end < 0 else end
