"""`fly --plant in-process`: the one learning session on the bundled SITL stepped in this process."""

import json
from pathlib import Path

import pytest

from ilc_companion.cli import main

pytestmark = pytest.mark.sitl


def test_the_in_process_plant_flies_the_session_fly_flies(tmp_path, capsys):
    code = main(["fly", "--plant", "in-process", "--mission", "lemniscate", "--iterations", "2", "--out",
                 str(tmp_path), "--quiet"])
    out, err = capsys.readouterr()
    assert code == 0, err
    run = Path(out.strip().splitlines()[-1].split(": ", 1)[1])
    summary = json.loads((run / "summary.json").read_text())
    mse = [entry["mse"] for entry in summary["iterations"]]
    # The seed's P-type law on the `lab` room: the autopilot alone as over MAVLink, then less each flight.
    assert 0.010 < mse[0] < 0.025 and mse[2] < mse[1] < mse[0]
    assert summary["stop"] == "iteration limit" and summary["vehicle"]["plant"] == "in-process SITL"
    assert summary["noise_floor"]["hover"] > 0
    for entry in summary["iterations"]:  # the files fly writes, a recording the report can read included
        for key in ("table", "rows", "flight"):
            assert (run / entry[key]).is_file(), key
        assert entry["tlog"] is None  # no link, no link log: none listed
    assert (run / "report" / "report.md").is_file()
    again = main(["fly", "--plant", "in-process", "--resume", str(run), "--iterations", "3", "--quiet"])
    assert again == 0
    assert len(json.loads((run / "summary.json").read_text())["iterations"]) == 4


def test_a_bundled_sitl_run_resumed_in_process_says_which_plant_flew_each_flight(tmp_path, capsys):
    """tests/data/run-format-0.1 was flown over MAVLink by the bundled SITL's process."""
    import shutil

    run = tmp_path / "run"
    shutil.copytree(Path(__file__).parent / "data" / "run-format-0.1", run)
    before = json.loads((run / "summary.json").read_text())
    code = main(["fly", "--plant", "in-process", "--resume", str(run), "--iterations", "3", "--quiet", "--no-report",
                 "--seed", "4"])
    _, err = capsys.readouterr()
    assert code == 0, err
    summary = json.loads((run / "summary.json").read_text())
    entries = summary["iterations"]
    assert [(e["vehicle"], e["seeds"]) for e in entries[:3]] == [(before["vehicle"], before["seeds"])] * 3
    assert entries[3]["vehicle"]["plant"] == "in-process SITL" and entries[3]["seeds"] == {"sitl_noise": 4}
    assert (summary["vehicle"], summary["seeds"]) == (entries[3]["vehicle"], entries[3]["seeds"])  # the latest fly's
    assert main(["report", str(run)]) == 0
    text = (run / "report" / "report.md").read_text()
    assert "in-process SITL" in text and "bundled SITL" in text


def fly_circle_learning_yaw(tmp_path, yaw_gain: float) -> list[float]:
    """The bundled `circle` (nose along the path, a whole turn) in-process, 3 learning iterations with
    Γ = 0.5 on yaw or none: the yaw RMS (deg) of each flight."""
    text = (Path(__file__).resolve().parents[1] / "missions" / "circle.yaml").read_text()
    assert "gain: [0.2, 0.2, 0.0, 0.0]" in text and "face_along_path: true" in text
    text = text.replace("gain: [0.2, 0.2, 0.0, 0.0]", f"gain: [0.2, 0.2, 0.0, {yaw_gain}]\n  stop_on_criterion: false")
    mission = tmp_path / f"circle-yaw-{yaw_gain}.yaml"
    mission.write_text(text)
    out = tmp_path / f"runs-{yaw_gain}"
    assert main(["fly", "--plant", "in-process", "--mission", str(mission), "--iterations", "3", "--out", str(out),
                 "--quiet", "--no-report"]) == 0
    (run,) = out.iterdir()
    return [entry["yaw_rms_deg"] for entry in json.loads((run / "summary.json").read_text())["iterations"]]


def test_a_circle_nose_along_the_path_learns_its_heading_lag_with_a_yaw_gain_and_only_with_one(tmp_path):
    learned, unlearned = fly_circle_learning_yaw(tmp_path, 0.5), fly_circle_learning_yaw(tmp_path, 0.0)
    assert learned[0] == unlearned[0] > 0.3  # the autopilot alone lags the turning nose (deg)
    assert learned[-1] < 0.4 * learned[0] and learned[-1] < learned[1] < learned[0], learned
    assert min(unlearned) > 0.8 * unlearned[0], unlearned


def test_a_csv_path_flies_as_a_mission_at_the_rate_of_its_t_column(tmp_path, capsys):
    """Issue 23: `fly --mission path.csv` (rows 0.1 s apart) flies them at 10 rows/s, and resumes."""
    import math

    path = tmp_path / "slow circle.csv"
    path.write_text("t,x,y,z\n" + "".join(f"{0.1 * i:.1f},{0.3 * math.cos(0.05 * i) - 0.3:.4f},"
                                          f"{0.3 * math.sin(0.05 * i):.4f},1.0\n" for i in range(60)))
    code = main(["fly", "--mission", str(path), "--plant", "in-process", "--iterations", "0", "--json", "--no-report",
                 "--out", str(tmp_path / "runs")])
    out, err = capsys.readouterr()
    assert code == 0, err
    result = json.loads(out.splitlines()[-1])
    run = Path(result["run_dir"])
    entry = result["iterations"][0]
    assert entry["waypoint_rate"] == 10.0 and entry["speed"] == 1.0
    assert 0 < entry["mse"] < 0.05 and entry["lag_s"] is not None
    assert run.name.startswith("slow circle-")
    assert (run / "slow circle.csv").read_text() == path.read_text()  # the run flies and reports on its own
    kept = (run / "mission.yaml").read_text()
    assert "waypoint_rate: 10.0" in kept and "file: slow circle.csv" in kept
    assert main(["fly", "--plant", "in-process", "--resume", str(run), "--iterations", "1", "--quiet",
                 "--no-report"]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert [e["waypoint_rate"] for e in summary["iterations"]] == [10.0, 10.0]


def test_fly_table_flies_a_learned_table_once_and_learning_may_start_from_it(tmp_path, capsys):
    """Issue 23: `fly --table RUN/tables/u_K.csv --iterations 0` flies that table, once, in a new
    run; with --iterations 1 the law learns on from it."""
    import numpy as np

    from ilc_companion.missions import load_mission
    from ilc_companion.run_directory import read_rows, read_table

    out = tmp_path / "runs"
    base = ["fly", "--plant", "in-process", "--no-report", "--json", "--out", str(out)]
    assert main([*base, "--iterations", "1"]) == 0
    first = json.loads(capsys.readouterr().out.splitlines()[-1])
    learned = Path(first["run_dir"]) / "tables" / "u_001.csv"
    assert main([*base, "--iterations", "0", "--table", str(learned)]) == 0
    once = json.loads(capsys.readouterr().out.splitlines()[-1])
    run = Path(once["run_dir"])
    assert run.name.startswith("lemniscate-p-type-table-u_001-")
    assert len(once["iterations"]) == 1 and once["stop"] == "iteration limit"
    entry = once["iterations"][0]
    assert entry["table_from"] == str(learned.resolve()) and entry["table"] == "tables/u_000.csv"
    np.testing.assert_allclose(read_table(run / "tables" / "u_000.csv")[1], read_table(learned)[1])  # what flew
    # the learned table flies better than the reference did (P-type leaves 0.84^2 of the MSE per flight)
    assert entry["mse"] < 0.85 * first["iterations"][0]["mse"]
    assert main([*base, "--iterations", "1", "--table", str(learned)]) == 0
    onwards = Path(json.loads(capsys.readouterr().out.splitlines()[-1])["run_dir"])
    mission = load_mission("lemniscate")
    given, then = read_table(onwards / "tables" / "u_000.csv")[1], read_table(onwards / "tables" / "u_001.csv")[1]
    errors = mission.rows[:, :3] - read_rows(onwards / "flights" / "flight_000_rows.csv")[1:, :3]
    np.testing.assert_allclose(then[1:, :2], given[1:, :2] + 0.2 * errors[:, :2], atol=2e-6)  # u_1 = u_0 + Γ e_0
