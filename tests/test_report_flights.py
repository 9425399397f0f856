"""`ilc-companion report` on runs the bundled SITL flew in-process: an abort mid-path, the seed's
session, a mission that turns its nose."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from ilc_companion.cli import main
from ilc_companion.frames import angle_difference
from ilc_companion.report import read_run

pytestmark = pytest.mark.sitl


def fly(tmp_path, capsys, *args) -> tuple[int, Path, str]:
    code = main(["fly", "--plant", "in-process", "--out", str(tmp_path / "runs"), "--quiet", "--no-report", *args])
    _, err = capsys.readouterr()
    runs = list((tmp_path / "runs").iterdir())
    assert len(runs) == 1, (runs, err)
    return code, runs[0], err


def test_a_fast_circle_that_aborts_mid_path_is_reported_from_its_recording(tmp_path, capsys):
    # Without feed-forward the vehicle lags the 1.5 m/s circle; a 0.5 m limit breaks about a second in.
    code, run, err = fly(tmp_path, capsys, "--mission", "circle-fast", "--set", "timing.feed_forward=none",
                         "--set", "safety.max_tracking_error=0.5")
    assert code == 1 and "max_tracking_error 0.5 m" in err, err
    assert f"'ilc-companion report {run}' shows what flew" in err  # fly says how to see it
    summary = json.loads((run / "summary.json").read_text())
    assert summary["iterations"] == [] and (run / "flights" / "flight_000.mcap").is_file()
    row = int(re.search(r"at row (\d+)", summary["stop_reason"]).group(1))
    assert row > 3  # mid-path, not at its start
    assert main(["report", str(run)]) == 0, capsys.readouterr().err
    text = (run / "report" / "report.md").read_text()
    assert f"did not finish: {summary['stop_reason']}" in text
    assert f"reaching row {row} (of rows 0–67)" in text, text  # the row the abort names
    largest = float(re.search(r"([0-9.]+) m at most", text).group(1))
    assert 0.45 < largest < 0.6  # the error that broke the 0.5 m limit, measured again from the recording
    unfinished = read_run(run).unfinished
    assert len(unfinished.errors) in (row, row + 1)  # the rows it held to their end
    for name in ("top_view.png", "tracking_error.png", "axes.png", "correction.png"):
        assert (run / "report" / name).stat().st_size > 1000, name


def test_the_seed_s_in_process_report_draws_every_flight_with_terms_adding_up(tmp_path, capsys):
    code, run, err = fly(tmp_path, capsys, "--mission", "lemniscate", "--iterations", "2")
    assert code == 0, err
    assert main(["report", str(run)]) == 0
    view = read_run(run)
    summary = json.loads((run / "summary.json").read_text())
    assert [f.index for f in view.flights] == [0, 1, 2] and all(f.recording is not None for f in view.flights)
    assert view.terms.sum(axis=1) == pytest.approx([e["mse"] for e in summary["iterations"]], rel=1e-5)
    assert view.terms[:, 2].max() < 0.05 * view.terms[:, :2].min()  # the lab's wind pushes in x and y, not z
    text = (run / "report" / "report.md").read_text()
    assert "| plant | in-process SITL |" in text and "| bundled SITL's wind | lab |" in text and "{'" not in text


def test_the_yaw_figure_follows_a_nose_along_the_path(tmp_path, capsys):
    code, run, err = fly(tmp_path, capsys, "--mission", "circle", "--iterations", "0")
    assert code == 0, err
    assert main(["report", str(run)]) == 0
    assert (run / "report" / "yaw.png").stat().st_size > 1000
    view = read_run(run)
    flight = view.flights[0]
    recording = flight.recording
    times = recording.times - flight.t0
    inside = (times > 2.0) & (times < len(view.mission.rows) * flight.period)  # turning, past the first rows
    rows = np.clip((times[inside] / flight.period).astype(int), 0, len(view.mission.rows) - 1)
    heading_error = angle_difference(view.mission.rows[rows, 3], recording.yaw[inside])
    # The flown nose follows the reference's (a whole turn) within the lag of a held row, not 90° or 180° off.
    assert np.degrees(np.sqrt(np.mean(heading_error ** 2))) < 15
