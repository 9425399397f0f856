"""`ilc-companion report` on a run directory, whole or damaged."""

import json
from pathlib import Path

import numpy as np
import pytest

from ilc_companion.cli import main
from ilc_companion.missions import load_mission

from fakes import FakeFlight, new_session


@pytest.fixture
def run(tmp_path):
    mission = load_mission("lemniscate")
    session = new_session(tmp_path, mission, iterations=2)
    session.fly(FakeFlight(mission))
    return session.run_dir


def report(run, capsys) -> tuple[int, str, str]:
    code = main(["report", str(run)])
    out, err = capsys.readouterr()
    return code, out, err


def test_report_writes_the_figures_and_the_table(run, capsys):
    code, out, err = report(run, capsys)
    assert code == 0 and err == ""
    text = (run / "report" / "report.md").read_text()
    mse = [e["mse"] for e in json.loads((run / "summary.json").read_text())["iterations"]]
    assert len(mse) == 3 and text.count("| `tables/u_00") == 3
    assert all((run / "report" / name).stat().st_size > 1000 for name in ("mse.png", "top_view.png", "axes.png",
                                                                          "tracking_error.png"))


@pytest.mark.parametrize("damage, says", [
    (lambda run: (run / "flights" / "flight_002_rows.csv").write_text("# rows\nrow,x,y,z\nstart,1,2\n"),
     "flight_002_rows.csv:3: expected 4 finite numbers"),
    (lambda run: (run / "flights" / "flight_000_rows.csv").write_text("# rows\nrow,x,y,z\nstart,1,2,3\n0,1,2,3\n"),
     "flight_000_rows.csv has 1 rows, the mission 43"),
    (lambda run: (run / "summary.json").write_text(json.dumps({"iterations": [{"index": "x"}]})),
     "summary.json is not one fly wrote"),
    (lambda run: (run / "summary.json").write_text("{"), "is not a readable run directory"),
    (lambda run: (run / "summary.json").write_text("[" * 100_000 + "]" * 100_000), "RecursionError"),
])
def test_a_damaged_run_directory_is_one_line_naming_the_file(run, capsys, damage, says):
    damage(run)
    code, out, err = report(run, capsys)
    assert code == 2 and out == "" and says in err, err
    assert err.count("\n") == 1 and err.startswith("ilc-companion report: ")


def swap_in_another_mission_s_summary(tmp_path, run):
    """`run`'s summary.json replaced by one of lemniscate-slow: as many rows, another timing, other MSEs."""
    other = load_mission("lemniscate-slow")
    session = new_session(tmp_path / "other", other, iterations=1)
    session.fly(FakeFlight(other, offset=(0.3, 0.0, 0.0)))
    (run / "summary.json").write_bytes((session.run_dir / "summary.json").read_bytes())


@pytest.mark.parametrize("command", ["report", "fly --resume"])
def test_a_summary_from_another_mission_is_one_line_naming_the_file_and_the_fix(tmp_path, run, capsys, command):
    swap_in_another_mission_s_summary(tmp_path, run)
    swapped = (run / "summary.json").read_bytes()
    argv = ["report", str(run)] if command == "report" else ["fly", "--resume", str(run), "--plant", "in-process",
                                                                       "--iterations", "4", "--quiet"]
    code = main(argv)
    out, err = capsys.readouterr()
    name = argv[0]
    assert code == 2 and err.count("\n") == 1 and err.startswith(f"ilc-companion {name}: "), err
    assert f"{run / 'summary.json'}" in err and "mission.yaml" in err and "from a copy" in err, err
    assert not (run / "report").exists() and (run / "summary.json").read_bytes() == swapped  # nothing written


def test_the_report_says_the_law_of_each_flight_where_they_differ(tmp_path, capsys):
    from ilc_companion.session import Session

    mission = load_mission("lemniscate")
    session = new_session(tmp_path, mission, iterations=1)
    session.fly(FakeFlight(mission))
    code, _, err = report(session.run_dir, capsys)
    alike = (session.run_dir / "report" / "report.md").read_text()
    assert code == 0 and "| law |" not in alike and "norm-optimal" not in alike, err
    other = mission.with_law("norm-optimal")
    Session.resume(session.run_dir, other, 3).fly(FakeFlight(other))
    code, _, err = report(session.run_dir, capsys)
    text = (session.run_dir / "report" / "report.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert code == 0 and len(rows) == 4, err
    assert [("norm-optimal" in row, "p-type" in row) for row in rows] == [(False, True)] * 2 + [(True, False)] * 2


# -- what a researcher reads: every iteration, per-axis MSE, corrections, aborts, comparisons ---------

def table_rows(text: str) -> list[list[str]]:
    """The cells of report.md's iteration table, one list per iteration."""
    return [[cell.strip() for cell in line.strip("|").split("|")] for line in text.splitlines()
            if line.startswith("| ") and line[2].isdigit()]


def test_the_per_axis_terms_add_up_to_the_summary_s_mse_and_are_each_axis_s_mean_square(tmp_path, capsys):
    from ilc_companion.run_directory import read_rows

    mission = load_mission("lemniscate")
    session = new_session(tmp_path, mission, iterations=2)
    session.fly(FakeFlight(mission))
    code, _, err = report(session.run_dir, capsys)
    assert code == 0, err
    summary = json.loads((session.run_dir / "summary.json").read_text())
    lines = (session.run_dir / "report" / "iterations.csv").read_text().splitlines()
    assert lines[0].startswith("iteration,speed,mse,mse_x,mse_y,mse_z")
    for entry, line in zip(summary["iterations"], lines[1:], strict=True):
        cells = line.split(",")
        mse, terms = float(cells[2]), [float(c) for c in cells[3:6]]
        samples = read_rows(session.run_dir / entry["rows"])
        by_axis = [float(((mission.rows[:, a] - samples[1:, a]) ** 2).mean()) / 3 for a in range(3)]
        assert int(cells[0]) == entry["index"] and mse == entry["mse"]
        # The rows file keeps 6 decimals of what the summary's MSE was computed from.
        assert terms == pytest.approx(by_axis, rel=1e-12) and sum(terms) == pytest.approx(entry["mse"], rel=1e-5)
        assert min(terms[:2]) > 0 and terms[2] == 0  # the fake plant flies the height as commanded
    text = (session.run_dir / "report" / "report.md").read_text()
    rows = table_rows(text)
    assert [row[0].split()[0] for row in rows] == ["0", "1", "2"] and rows[-1][0] == "2 (best)"
    assert sum(float(cell) for cell in rows[0][2:5]) == pytest.approx(float(rows[0][1]), rel=2e-3)  # 3 digits


def test_the_markdown_has_the_vehicle_as_a_table_not_a_raw_dict(run, capsys):
    summary = json.loads((run / "summary.json").read_text())
    summary["vehicle"] = {"connect": "udpin:0.0.0.0:14540", "backend": "pymavlink", "signed": True}
    summary["seeds"] = {"sitl_noise": 7}
    for entry in summary["iterations"]:
        entry["vehicle"], entry["seeds"] = summary["vehicle"], summary["seeds"]
        entry["options"] = {"lead": 2, "q_bandwidth": 0.2}
    (run / "summary.json").write_text(json.dumps(summary))
    code, _, err = report(run, capsys)
    text = (run / "report" / "report.md").read_text()
    assert code == 0, err
    assert "{'" not in text and "{\"" not in text  # no Python or JSON dict printed
    assert "| connection | udpin:0.0.0.0:14540 |" in text and "| signed link | yes |" in text
    assert "| bundled SITL's noise seed | 7 |" in text
    assert "options lead 2, q_bandwidth 0.2" in text  # a law's options as words too


def test_iterations_chooses_the_flights_drawn_and_names_the_ones_there_are(run, capsys):
    code = main(["report", str(run), "--iterations", "0,2"])
    _, err = capsys.readouterr()
    text = (run / "report" / "report.md").read_text()
    assert code == 0, err
    assert "Drawn: flights 0, 2" in text and len(table_rows(text)) == 3  # the table keeps every flight
    code = main(["report", str(run), "--iterations", "1-4"])
    _, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and "no flight 3, 4" in err and "flights are 0-2" in err, err
    code = main(["report", str(run), "--iterations", "0,x"])
    _, err = capsys.readouterr()
    assert code == 2 and "'x' is not an iteration or a range" in err and err.count("\n") == 1, err


def test_the_correction_is_the_table_flown_minus_the_reference(run, capsys):
    from ilc_companion.report import read_run

    view = read_run(run)
    mission = load_mission(str(run / "mission.yaml"))
    assert [f.index for f in view.flights] == [0, 1, 2] and view.unfinished is None
    first, last = view.flights[0], view.flights[-1]
    assert np.allclose(first.table[1:], mission.rows, atol=1e-6)  # u_0 is the reference (6 decimals)
    # The P-type law pushes each row against the fake plant's offset: a correction there is.
    assert np.abs(last.table[1:, :2] - mission.rows[:, :2]).max() > 0.01
    code, _, err = report(run, capsys)
    assert code == 0 and (run / "report" / "correction.png").stat().st_size > 1000, err


def test_a_missing_or_corrupt_recording_is_reported_without_its_path(run, capsys):
    (run / "flights" / "flight_001.mcap").unlink()
    (run / "flights" / "flight_002.mcap").write_bytes(b"\x89MCAP0\r\n" + b"not a recording" * 10 + b"\x89MCAP0\r\n")
    code, out, err = report(run, capsys)
    text = (run / "report" / "report.md").read_text()
    assert code == 0 and err == "", err
    assert "flights/flight_001.mcap is missing" in text and "flights/flight_002.mcap holds no pose" in text
    assert len(table_rows(text)) == 3


class AbortingFlight(FakeFlight):
    """FakeFlight whose flight `abort_at` streams for `seconds` along the reference, drifting off it in
    x, then is aborted; its recording holds what it flew."""

    def __init__(self, mission, abort_at, seconds=2.3, **kwargs):
        super().__init__(mission, **kwargs)
        self.abort_at, self.seconds = abort_at, seconds

    def fly(self, index, table, files, speed=1.0):
        if index != self.abort_at:
            return super().fly(index, table, files, speed)
        from ilc_companion.frames import to_ned
        from ilc_companion.plant import FlightAborted
        from ilc_companion.recorder import FlightRecorder
        from ilc_companion.trajectory import reference_path

        rows_ned = to_ned(self.mission.rows, self.mission.frame)
        recorder = FlightRecorder(files.recording)
        path = reference_path(rows_ned, 10.0, 1.0 / self.mission.timing.waypoint_rate)
        recorder.phase(10.0, "stream")
        active = -1
        for t in 10.0 + np.arange(round(self.seconds / 0.02)) * 0.02:
            row = int(round((t - 10.0) * 50)) // 50  # 1 row/s, a report every 0.02 s
            if row != active:
                recorder.waypoint(t, row, len(rows_ned))
                active = row
            point = path.positions([t])[0] + np.array([0.0, 0.2 * (t - 10.0), 0.0])  # east: x of ENU drifts
            recorder.vehicle(t, point, (0.0, 0.0, 0.0), (0.0, 0.0, np.pi / 2))
        recorder.close(10.0 + self.seconds)
        raise FlightAborted("tracking error 0.46 m at row 2 is over the mission's max_tracking_error 0.45 m")


def test_a_run_aborted_after_two_flights_is_reported_with_what_the_third_flew(tmp_path, capsys):
    from ilc_companion.plant import FlightAborted

    mission = load_mission("lemniscate")
    session = new_session(tmp_path, mission, iterations=4)
    with pytest.raises(FlightAborted):
        session.fly(AbortingFlight(mission, abort_at=2))
    code, _, err = report(session.run_dir, capsys)
    text = (session.run_dir / "report" / "report.md").read_text()
    assert code == 0, err
    assert [row[0] for row in table_rows(text)] == ["0", "1 (best)"]
    assert "## The flight that did not finish" in text
    assert "Flight 2 (table `tables/u_002.csv`) did not finish: aborted: tracking error 0.46 m at row 2" in text
    assert "reaching row 2 (of rows 0–42)" in text and "the 2 rows it held to their end" in text, text
    from ilc_companion.report import read_run

    unfinished = read_run(session.run_dir).unfinished
    # Drifting 0.2 m/s in x off the reference: at the end of rows 0 and 1 (1 s, 2 s) 0.2 and 0.4 m behind.
    assert unfinished.errors[:, 0] == pytest.approx([-0.2, -0.4], abs=0.021)
    assert unfinished.errors[:, 1:3] == pytest.approx(np.zeros((2, 2)), abs=1e-6)
    for name in ("mse.png", "top_view.png", "tracking_error.png", "axes.png", "correction.png"):
        assert (session.run_dir / "report" / name).stat().st_size > 1000, name


def test_a_run_aborted_in_its_first_flight_is_reported_not_refused(tmp_path, capsys):
    from ilc_companion.plant import FlightAborted

    mission = load_mission("lemniscate")
    session = new_session(tmp_path, mission, iterations=4)
    with pytest.raises(FlightAborted):
        session.fly(AbortingFlight(mission, abort_at=0, seconds=0.5))
    code, _, err = report(session.run_dir, capsys)
    text = (session.run_dir / "report" / "report.md").read_text()
    assert code == 0, err
    assert "No flight finished" in text and "Flight 0 (table `tables/u_000.csv`) did not finish" in text
    assert not (session.run_dir / "report" / "mse.png").exists()  # no MSE to draw
    assert (session.run_dir / "report" / "top_view.png").is_file()


def two_runs(tmp_path, second_mission="lemniscate"):
    """The seed's mission flown by p-type, and `second_mission` (norm-optimal where it is the seed's)."""
    mission = load_mission("lemniscate")
    a = new_session(tmp_path / "a", mission, iterations=3)
    a.fly(FakeFlight(mission))
    other = load_mission(second_mission)
    other = other.with_law("norm-optimal") if second_mission == "lemniscate" else other
    b = new_session(tmp_path / "b", other, iterations=2)
    b.fly(FakeFlight(other))
    return a.run_dir, b.run_dir


def test_report_of_two_runs_writes_the_comparison_where_asked(tmp_path, capsys):
    a, b = two_runs(tmp_path)
    out = tmp_path / "side-by-side"
    code = main(["report", str(a), str(b), "--out", str(out)])
    printed, err = capsys.readouterr()
    assert code == 0 and printed.strip() == str(out / "comparison.md"), err
    text = (out / "comparison.md").read_text()
    assert (out / "mse.png").stat().st_size > 1000
    assert "the same path" in text and "different missions" not in text
    runs = [line for line in text.splitlines() if line.startswith("| `")]
    assert len(runs) == 4  # each run in the facts table and in the MSE table
    assert "p-type" in runs[0] and "norm-optimal" in runs[1] and "{'" not in text  # options as words
    for run, line in zip((a, b), runs[2:]):
        mse = [e["mse"] for e in json.loads((run / "summary.json").read_text())["iterations"]]
        cells = [c.strip().strip("*") for c in line.strip("|").split("|")][1:]
        assert [float(c) for c in cells if c != "–"] == pytest.approx(mse, rel=5e-3)
        assert len([c for c in cells if c != "–"]) == len(mse)
    assert not (a / "report").exists() and not (b / "report").exists()  # nothing written into the runs


def test_report_of_runs_of_different_missions_compares_them_and_says_so(tmp_path, capsys):
    a, b = two_runs(tmp_path, second_mission="lemniscate-slow")
    code = main(["report", str(a), str(b)])
    printed, err = capsys.readouterr()
    assert code == 0, err
    written = Path(printed.strip())
    assert written.name == "comparison.md" and written.parent.parent == a.parent.resolve()  # beside the first run
    assert written.parent.name == f"comparison-{a.name}-vs-{b.name}"
    text = written.read_text()
    assert "**These runs flew different missions** (lemniscate, lemniscate-slow" in text


def test_a_comparison_of_a_damaged_run_is_one_line_naming_its_file(tmp_path, capsys):
    a, b = two_runs(tmp_path)
    (b / "flights" / "flight_001_rows.csv").write_text("# rows\nrow,x,y,z\nstart,1,2\n")
    code = main(["report", str(a), str(b), "--out", str(tmp_path / "cmp")])
    _, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and "flight_001_rows.csv:3" in err, err
    code = main(["report", str(a), str(a)])
    _, err = capsys.readouterr()
    assert code == 2 and "given twice" in err, err
    code = main(["report", str(a), str(b), "--iterations", "0"])
    _, err = capsys.readouterr()
    assert code == 2 and "--iterations chooses the figures of one run" in err, err
