"""The report's section on the vehicle's own log (ilc_companion/ulog.py), from ULog files written
here byte by byte as PX4 writes them (the format of docs.px4.io's ULog page), read back by pyulog."""

from __future__ import annotations

import struct
from types import SimpleNamespace

import numpy as np
import pytest

from ilc_companion.run_directory import IterationRecord, RunDirectory, Summary
from ilc_companion.ulog import vehicle_log_section

pytest.importorskip("pyulog")
matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

FIELDS = "uint64_t timestamp;float x;float y;float z;"


def _message(kind: bytes, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), kind[0]) + payload


def write_ulog(path, topics: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    """A ULog of position topics: {name: (times s, (N, 3) NED m)}."""
    data = b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0)
    data += _message(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
    for name in topics:
        data += _message(b"F", f"{name}:{FIELDS}".encode())
    for msg_id, name in enumerate(topics):
        data += _message(b"A", struct.pack("<BH", 0, msg_id) + name.encode())
    rows = sorted((t, msg_id, p) for msg_id, (times, ned) in enumerate(topics.values()) for t, p in zip(times, ned))
    for t, msg_id, p in rows:
        data += _message(b"D", struct.pack("<HQ3f", msg_id, int(round(t * 1e6)), *p))
    path.write_bytes(data)


@pytest.fixture
def run(tmp_path):
    """A run of one flight whose stream starts at 10 s of the vehicle's clock, 40 rows at 1 row/s."""
    (tmp_path / "flights").mkdir()
    rows = np.zeros((40, 3))
    samples = np.c_[np.sin(np.arange(41) * 0.1), np.zeros(41), np.ones(41)]
    RunDirectory(tmp_path).write_rows(0, samples, "enu")
    entry = IterationRecord(index=0, mse=0.01, t0=10.0, waypoint_rate=1.0, table="tables/u_000.csv",
                            rows="flights/flight_000_rows.csv", vehicle_log="flights/flight_000.ulg")
    summary = Summary(iterations=[entry], origin={"mode": "takeoff", "local_ned": [0.0, 0.0, 0.0]})
    return tmp_path, summary, SimpleNamespace(name="lemniscate", rows=rows, frame="enu")


def flight(drift_x: float = 0.0):
    """(estimate, truth) over 0..60 s at 50 Hz: the truth in a frame 5 m lower, and `drift_x` m off
    the estimate in x from 5 s on (what the estimator got wrong)."""
    t = np.arange(0, 60, 0.02)
    estimate = np.c_[np.zeros_like(t), np.sin(0.1 * t), -np.ones_like(t)]
    truth = estimate + [0.0, 0.0, 5.0] + np.outer(t >= 5, [drift_x, 0.0, 0.0])
    return (t, estimate), (t, truth)


def test_the_estimate_is_drawn_beside_the_truth_and_its_error_is_measured_on_the_streams(run):
    run_dir, summary, mission = run
    estimate, truth = flight(drift_x=0.1)
    write_ulog(run_dir / "flights" / "flight_000.ulg", {"vehicle_local_position": estimate,
                                                        "vehicle_local_position_groundtruth": truth})
    out = run_dir / "report"
    out.mkdir()
    lines = vehicle_log_section(run_dir, summary, mission, out, plt)
    text = "\n".join(lines)
    assert "Vehicle log of flight 0: `flights/flight_000.ulg`. PX4's estimate and the ground truth" in text
    # The truth's other origin (5 m) is taken out where the log begins; the 0.1 m drift is what remains.
    assert "RMS distance to the truth during the streams: 0.100 m." in text, text
    assert "![The vehicle's own view, flight 0](vehicle_log_0.png)" in text
    assert (out / "vehicle_log_0.png").stat().st_size > 10_000


def test_a_log_without_truth_that_stops_before_the_stream_ends_says_so(run):
    run_dir, summary, mission = run
    (t, ned), _ = flight()
    short = t < 30  # the stream runs to 50 s
    write_ulog(run_dir / "flights" / "flight_000.ulg", {"vehicle_local_position": (t[short], ned[short])})
    text = "\n".join(vehicle_log_section(run_dir, summary, mission, run_dir, plt))
    assert "PX4's estimate from its ULog" in text and "ground truth" not in text
    assert "it does not cover every stream of these flights." in text


@pytest.mark.parametrize("content, says", [
    (None, "It is missing from the run directory."),
    (b"ULog\x01\x12\x35\x01" + bytes(5), "pyulog cannot read it"),
])
def test_a_log_missing_or_broken_is_said_and_the_report_goes_on(run, content, says):
    run_dir, summary, mission = run
    if content is not None:
        (run_dir / "flights" / "flight_000.ulg").write_bytes(content)
    text = "\n".join(vehicle_log_section(run_dir, summary, mission, run_dir, plt))
    assert says in text and ".png" not in text


def test_a_run_without_vehicle_logs_has_no_section(run):
    run_dir, summary, mission = run
    summary.iterations[0].vehicle_log = None
    assert vehicle_log_section(run_dir, summary, mission, run_dir, plt) == []
