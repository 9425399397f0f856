"""The flight recording (recorder.py): chunked, zstd, indexed MCAP in one ENU frame, phases as
foxglove.Log, a Metadata record, log times on the epoch; cut files read and recover; recordings of
the format before it (tests/data/recording-format-10f1737, written by that release's recorder)
still read, as this format."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from ilc_companion.recorder import FlightRecorder, is_complete, read_messages, read_metadata, recover

OLD = Path(__file__).parent / "data" / "recording-format-10f1737" / "flight_000.mcap"
BOOT = 1_797_000_000.25  # an epoch second, on the millisecond
ABOUT = {"mission": "lemniscate", "law": "p-type", "gain": [0.2, 0.2, 0.0, 0.0], "iteration": 3,
         "origin": {"mode": "takeoff", "local_ned": [1.0, 2.0, 0.0]}, "vehicle": {"connect": "bundled SITL"}}


def short_flight(recorder: FlightRecorder, reports: int = 50, close: bool = True) -> None:
    """A few seconds of a flight (vehicle times from 10 s), in NED as the plant gives them."""
    rows = np.array([[0.0, 0.0, -1.0, 0.0], [1.0, 2.0, -1.5, math.pi / 2]])
    recorder.reference_path(10.0, rows)
    recorder.table(10.0, rows)
    recorder.phase(10.0, "stream")
    recorder.waypoint(10.0, 0, 2)
    for i in range(reports):
        t = 10.0 + i / 50
        recorder.vehicle(t, np.array([1.0, 2.0, -3.0]), np.array([0.5, -0.25, 1.0]), np.array([0.1, 0.2, 0.3]))
        recorder.attitude(t, np.array([0.1, 0.2, 0.3]))
        recorder.setpoint(t, np.array([1.0, 2.0, -3.0]), 0.0)
        recorder.error(t, np.array([0.3, 0.4, -1.2]))
    recorder.phase(10.0 + reports / 50, "return")
    if close:
        recorder.close(10.0 + reports / 50)


def test_a_recording_is_chunked_zstd_indexed_with_its_metadata_and_epoch_log_times(tmp_path):
    path = tmp_path / "flight_003.mcap"
    short_flight(FlightRecorder(path, boot_epoch=BOOT, about=ABOUT))
    with open(path, "rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        assert summary.chunk_indexes and {c.compression for c in summary.chunk_indexes} == {"zstd"}
        assert all(c.message_index_offsets for c in summary.chunk_indexes)  # a message index per chunk
        metadata = [m for m in reader.iter_metadata()]
        messages = list(reader.iter_messages())  # through the summary and the index
    assert [m.name for m in metadata] == ["ilc-companion.flight"]
    about = metadata[0].metadata
    assert about["mission"] == "lemniscate" and about["law"] == "p-type" and about["iteration"] == "3"
    assert about["gain"] == "[0.2, 0.2, 0.0, 0.0]" and '"local_ned": [1.0, 2.0, 0.0]' in about["origin"]
    assert int(about["boot_epoch_ns"]) == 1_797_000_000_250_000_000 and read_metadata(path) == about
    first = messages[0][2]
    assert first.log_time == 1_797_000_010_250_000_000  # the vehicle's 10 s on the epoch
    assert {channel.topic for _, channel, _ in messages} >= {"/vehicle/pose", "/vehicle/velocity", "/phase", "/error",
                                                              "/table", "/vehicle/path", "/reference/path"}


def test_one_frame_enu_throughout_and_phases_as_foxglove_log(tmp_path):
    path = tmp_path / "flight.mcap"
    short_flight(FlightRecorder(path, boot_epoch=BOOT, about=ABOUT), reports=3)
    messages = list(read_messages(path))
    by_topic = {}
    for topic, t, data in messages:
        by_topic.setdefault(topic, []).append((t, data))
    t, velocity = by_topic["/vehicle/velocity"][0]
    assert t == pytest.approx(10.0)  # read back on the vehicle's clock, as summary.json's t0
    assert (velocity["x"], velocity["y"], velocity["z"]) == (-0.25, 0.5, -1.0) and velocity["frame_id"] == "world"
    _, error = by_topic["/error"][0]
    assert (error["x"], error["y"], error["z"], error["norm"]) == (0.4, 0.3, 1.2, 1.3)
    _, pose = by_topic["/vehicle/pose"][0]
    assert pose["pose"]["position"] == {"x": 2.0, "y": 1.0, "z": 3.0} and pose["frame_id"] == "world"
    assert pose["timestamp"] == {"sec": 1_797_000_010, "nsec": 250_000_000}
    _, attitude = by_topic["/vehicle/attitude"][0]  # NED/FRD (0.1, 0.2, 0.3) rad as ENU/FLU degrees
    assert attitude["roll_deg"] == pytest.approx(math.degrees(0.1)) and attitude["pitch_deg"] == pytest.approx(
        -math.degrees(0.2)) and attitude["yaw_deg"] == pytest.approx(90 - math.degrees(0.3))
    _, table = by_topic["/table"][0]
    assert table["poses"][1]["position"] == {"x": 2.0, "y": 1.0, "z": 1.5}
    assert [(d["level"], d["message"]) for _, d in by_topic["/phase"]] == [(2, "stream"), (2, "return")]


def test_a_cut_recording_reads_up_to_its_last_flush_and_recovers_with_its_metadata(tmp_path):
    path = tmp_path / "flight_001.mcap"
    recorder = FlightRecorder(path, boot_epoch=BOOT, about=ABOUT)
    short_flight(recorder, reports=200, close=False)
    recorder.flush()  # what the flush interval does, twice a second
    flushed = list(read_messages(path))
    for i in range(100):  # not flushed when the kill comes: lost, and nothing else
        recorder.vehicle(20.0 + i / 50, np.zeros(3), np.zeros(3), np.zeros(3))
    cut = tmp_path / "cut.mcap"
    shutil.copyfile(path, cut)  # the file as a kill -9 leaves it
    assert not is_complete(cut)
    with pytest.raises(Exception):
        list(make_reader(open(cut, "rb")).iter_messages())
    assert list(read_messages(cut)) == flushed
    assert sum(topic == "/vehicle/pose" for topic, _, _ in flushed) == 200
    recovered = recover(cut)
    with open(recovered, "rb") as handle:
        assert len(list(make_reader(handle).iter_messages())) == len(flushed)
    assert list(read_messages(recovered)) == flushed and read_metadata(recovered) == read_metadata(path)
    recorder.close(25.0)


def test_a_deferred_recorder_writes_what_an_immediate_one_does(tmp_path):
    now, later = tmp_path / "now.mcap", tmp_path / "later.mcap"
    short_flight(FlightRecorder(now, boot_epoch=BOOT, about=ABOUT))
    deferred = FlightRecorder(later, deferred=True, boot_epoch=BOOT, about=ABOUT)
    short_flight(deferred, close=False)
    assert deferred.catch_up(5) and deferred.catch_up()
    deferred.close(11.0)
    assert list(read_messages(later)) == list(read_messages(now))


def test_a_recording_of_the_format_before_reads_as_this_one_on_the_vehicles_clock():
    messages = list(read_messages(OLD))
    assert read_metadata(OLD) == {}
    phases = [(t, d["message"]) for topic, t, d in messages if topic == "/phase"]
    assert phases == [(9.36, "go-to-start"), (pytest.approx(9.48), "stream"), (9.8, "return")]
    t, velocity = next((t, d) for topic, t, d in messages if topic == "/vehicle/velocity")
    # written as NED (0.5, -0.25, 0.1) at 9.38 s of the vehicle's clock
    assert t == 9.38 and (velocity["x"], velocity["y"], velocity["z"]) == (-0.25, 0.5, -0.1)
    _, error = next((t, d) for topic, t, d in messages if topic == "/error")
    assert (error["x"], error["y"], error["z"]) == (-0.2, 0.1, -0.05) and error["frame_id"] == "world"
    _, attitude = next((t, d) for topic, t, d in messages if topic == "/vehicle/attitude")
    assert attitude["yaw_deg"] == pytest.approx(90 - math.degrees(0.3))
    assert attitude["pitch_deg"] == pytest.approx(math.degrees(0.02))
    assert sum(topic == "/vehicle/pose" for topic, _, _ in messages) == 20


def test_a_cut_recording_of_the_format_before_reads_and_recovers(tmp_path):
    cut = tmp_path / "flight_000.mcap"
    whole = OLD.read_bytes()
    cut.write_bytes(whole[:len(whole) // 2])  # a kill, mid-record
    read = list(read_messages(cut))
    assert 0 < len(read) < len(list(read_messages(OLD)))
    whole_read = list(read_messages(OLD))
    assert all(message in whole_read for message in read)  # upgraded the same as the whole file's
    assert as_set(read_messages(recover(cut))) == as_set(read)


def as_set(messages) -> list[str]:
    """Messages in an order of their own: a complete file reads in log-time order, a cut one as written."""
    return sorted(json.dumps(message) for message in messages)


class FakeLive:
    def __init__(self, subscribed: bool):
        self.is_subscribed, self.sent = subscribed, []

    def subscribed(self):
        return self.is_subscribed

    def publish(self, topic, stamp, data):
        self.sent.append((topic, stamp, data))


def test_the_live_view_gets_what_is_recorded_and_between_flights_nothing_is_built_unwatched(tmp_path):
    live = FakeLive(subscribed=True)
    path = tmp_path / "flight.mcap"
    short_flight(FlightRecorder(path, boot_epoch=BOOT, about=ABOUT, live=live), reports=5)
    with open(path, "rb") as handle:
        recorded = [(channel.topic, message.log_time, message.data)
                    for _, channel, message in make_reader(handle).iter_messages(log_time_order=False)]
    assert live.sent == recorded
    unwatched = FakeLive(subscribed=False)
    between = FlightRecorder(None, boot_epoch=BOOT, live=unwatched)
    between.vehicle(1.0, np.zeros(3), np.zeros(3), np.zeros(3))
    between.phase(1.0, "takeoff")
    assert unwatched.sent == []
    unwatched.is_subscribed = True
    between.phase(2.0, "go-to-start")
    assert [topic for topic, _, _ in unwatched.sent] == ["/phase"]


@pytest.mark.sitl
def test_the_seed_flight_s_recording_is_a_third_of_the_unchunked_one_or_less(tmp_path):
    """Issue 22's measure: flight 0 of the seed's mission over MAVLink (exact lockstep), which the
    unchunked, uncompressed writer of 10f1737 recorded in 3,025,477 bytes."""
    from ilc_companion.cli import main

    assert main(["fly", "--mission", "lemniscate", "--iterations", "0", "--out", str(tmp_path), "--quiet",
                 "--no-report"]) == 0
    recording = next(tmp_path.glob("*/flights/flight_000.mcap"))
    assert recording.stat().st_size <= 3_025_477 / 3
    with recording.open("rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages(topics=["/vehicle/pose"])) > 1000
