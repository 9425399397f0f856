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
    assert (run / "report" / "report.md").is_file()
    again = main(["fly", "--plant", "in-process", "--resume", str(run), "--iterations", "3", "--quiet"])
    assert again == 0
    assert len(json.loads((run / "summary.json").read_text())["iterations"]) == 4
