"""The log download's protocol (ilc_companion/link/log_download.py) against a fake autopilot that
serves one request at a time and whose packets overflow a small socket buffer, as PX4's do a
Python reader's; its clock is the fake's own, so nothing here waits."""

from __future__ import annotations

import random

import pytest

from ilc_companion.link.log_download import LogDownload, LogDownloadFailed, LogProtocol, NoVehicleLogs
from ilc_companion.link.mavlink2 import mavlink


class FakeAutopilot:
    """Logs by id; LOG_DATA for the request under way, `per_step` packets each time the reader
    pumps, of which the socket keeps `buffer` (the rest are lost); `lose` drops packets at random."""

    def __init__(self, logs: dict[int, bytes], buffer: int = 10_000, per_step: int = 400, lose: float = 0.0,
                 answers: bool = True, stops_after: int | None = None):
        self.logs = logs
        self.buffer, self.per_step, self.lose = buffer, per_step, lose
        self.answers = answers
        self.stops_after = stops_after  # packets sent before it goes silent
        self.sizes = {i: len(data) for i, data in logs.items()}  # what it lists
        self.time = 0.0
        self.sent = 0
        self.requests: list[tuple[int, int, int]] = []
        self.ended = 0
        self._pending: list = []  # LOG_ENTRY answers not delivered yet
        self._serving: tuple[int, int, int] | None = None  # (id, next offset, end)
        self._random = random.Random(7)
        self.download: LogDownload | None = None

    def protocol(self) -> LogProtocol:
        return LogProtocol(self._request_list, self._request_data, self._request_end, self._pump, lambda: self.time)

    def _request_list(self, first: int, last: int) -> None:
        if not self.answers:
            return
        ids = sorted(self.logs)
        if not ids:
            self._pending.append(mavlink.MAVLink_log_entry_message(0, 0, 0, 0, 0))
        for i in ids:
            self._pending.append(mavlink.MAVLink_log_entry_message(i, len(ids), len(ids), 0, self.sizes[i]))

    def _request_data(self, log_id: int, offset: int, count: int) -> None:
        self.requests.append((log_id, offset, count))
        end = min(offset + count, len(self.logs[log_id]))
        self._serving = (log_id, offset, end)  # a new request replaces the one under way

    def _request_end(self) -> None:
        self.ended += 1
        self._serving = None

    def _pump(self, seconds: float) -> None:
        self.time += seconds
        for message in self._pending:
            self.download.heard(message)
        self._pending = []
        if self._serving is None:
            return
        log_id, offset, end = self._serving
        kept = 0
        for _ in range(self.per_step):
            if offset >= end or (self.stops_after is not None and self.sent >= self.stops_after):
                break
            chunk = self.logs[log_id][offset:offset + 90]
            message = mavlink.MAVLink_log_data_message(log_id, offset, len(chunk), chunk.ljust(90, b"\0"))
            self.sent += 1
            offset += len(chunk)
            if kept < self.buffer and self._random.random() >= self.lose:
                kept += 1
                self.download.heard(message)
        self._serving = (log_id, offset, end) if offset < end else None


def downloading(autopilot: FakeAutopilot) -> LogDownload:
    autopilot.download = LogDownload(autopilot.protocol())
    return autopilot.download


def log_bytes(size: int, seed: int = 1) -> bytes:
    return random.Random(seed).randbytes(size)


def test_a_log_whose_packets_overflow_the_reader_comes_whole_by_asking_again(tmp_path):
    data = log_bytes(300_007)  # not a multiple of 90: the last packet is short
    # The socket keeps 200 of the 400 packets each step: a window of 512 packets loses some.
    autopilot = FakeAutopilot({0: b"old", 1: b"older", 2: data}, buffer=200, per_step=400, lose=0.01)
    download = downloading(autopilot)
    newest = download.newest()
    assert newest.id == 2 and newest.size == len(data)  # the highest id, not last_log_num (3 here)
    log = download.download(newest, tmp_path / "flight_000.ulg", stall=10)
    assert (tmp_path / "flight_000.ulg").read_bytes() == data
    assert log.path == tmp_path / "flight_000.ulg" and log.requests > 2 and autopilot.ended == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flight_000.ulg"]
    assert all(count <= LogDownload.max_window for _, _, count in autopilot.requests)


def test_a_reader_that_keeps_up_needs_few_requests(tmp_path):
    data = log_bytes(200_000)
    autopilot = FakeAutopilot({0: data}, buffer=10_000, per_step=10_000)
    download = downloading(autopilot)
    log = download.download(download.newest(), tmp_path / "a.ulg", stall=10)
    assert (tmp_path / "a.ulg").read_bytes() == data
    assert log.requests <= 7  # windows doubling from 512 packets to the whole file


def test_a_vehicle_that_does_not_answer_the_list_keeps_no_logs():
    download = downloading(FakeAutopilot({0: b"x"}, answers=False))
    with pytest.raises(NoVehicleLogs, match="did not answer LOG_REQUEST_LIST .3 tries.: it keeps no logs"):
        download.newest()


def test_a_vehicle_that_lists_no_logs_says_where_its_logging_is_turned_on():
    download = downloading(FakeAutopilot({}))
    with pytest.raises(NoVehicleLogs, match="lists no logs .*SDLOG_MODE"):
        download.newest()


def test_a_log_still_growing_is_taken_once_its_size_stands_still():
    autopilot = FakeAutopilot({0: log_bytes(1000)})
    listed = []
    original = autopilot._request_list

    def growing(first, last):
        listed.append(autopilot.time)
        if len(listed) == 2:
            autopilot.sizes[0] = 1000  # it was closed between the first and second listing
        original(first, last)
    autopilot.sizes[0] = 600
    autopilot.protocol = lambda: LogProtocol(growing, autopilot._request_data, autopilot._request_end,
                                            autopilot._pump, lambda: autopilot.time)
    download = downloading(autopilot)
    assert download.newest().size == 1000 and len(listed) == 3


def test_a_log_that_grows_on_after_disarming_is_taken_as_far_as_it_came():
    autopilot = FakeAutopilot({0: log_bytes(100_000)})
    original = autopilot._request_list

    def growing(first, last):  # ArduPilot logs on for a while after disarming
        autopilot.sizes[0] += 100
        original(first, last)
    autopilot.sizes[0] = 50_000
    autopilot.protocol = lambda: LogProtocol(growing, autopilot._request_data, autopilot._request_end,
                                            autopilot._pump, lambda: autopilot.time)
    assert downloading(autopilot).newest().size == 50_000 + 100 * (1 + LogDownload.settle_attempts)


def test_a_log_that_stops_coming_fails_after_the_stall_and_writes_nothing(tmp_path):
    (tmp_path / "flight_000.mcap").write_bytes(b"kept")
    autopilot = FakeAutopilot({0: log_bytes(100_000)}, stops_after=300)
    download = downloading(autopilot)
    with pytest.raises(LogDownloadFailed, match=r"stopped coming after 27000 of 100000 bytes \(5 s without one"):
        download.download(download.newest(), tmp_path / "flight_000.ulg", stall=5)
    assert autopilot.ended == 1  # the vehicle is told the download is over
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flight_000.mcap"]  # no partial file, the rest kept
    assert autopilot.time < 5 + 2  # it gave up soon after the stall, on the vehicle's clock


def test_an_empty_newest_log_is_a_failure_not_an_empty_file(tmp_path):
    download = downloading(FakeAutopilot({0: b""}))
    with pytest.raises(LogDownloadFailed, match="is empty"):
        download.download(download.newest(), tmp_path / "a.ulg", stall=5)
    assert not list(tmp_path.iterdir())
