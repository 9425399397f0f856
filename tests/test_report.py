"""`ilc-companion report` on a run directory, whole or damaged."""

import json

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
