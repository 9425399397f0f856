"""Fast paths end to end on the bundled SITL over MAVLink: a spline with its motion sent as
feed-forward flies and learns where a staircase cannot."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[1]


def fly(out: Path, mission: Path | str, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ilc_companion.cli", "fly", "--mission", str(mission), "--out",
                           str(out), "--json", "--no-report", *extra], cwd=REPO, capture_output=True, text=True,
                          timeout=240)


def test_lemniscate_fast_flies_with_feed_forward_and_learns_where_a_staircase_aborts(tmp_path):
    result = fly(tmp_path / "runs", "lemniscate-fast", "--iterations", "1")
    assert result.returncode == 0, result.stderr[-500:]
    entries = json.loads(result.stdout.splitlines()[-1])["iterations"]
    assert entries[0]["rms_continuous"] < 0.5 and entries[0]["max_error"] < 1.0  # flight 0 completes
    assert entries[1]["rms_continuous"] < 0.5 * entries[0]["rms_continuous"]  # and one iteration halves it
    run = next((tmp_path / "runs").iterdir())
    # What went on the wire: the path's point with its velocity and acceleration (type_mask 0: all used).
    log = mavutil.mavlink_connection(str(run / "flights" / "flight_000.tlog"))
    moving = [m for m in iter(lambda: log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED"), None)
              if m.type_mask == 0 and abs(m.vx) + abs(m.vy) > 0.5]
    assert len(moving) > 100 and max(abs(m.afx) + abs(m.afy) for m in moving) > 0.5
    # The same rows as today's staircase: the autopilot lags by about v / Kp and the flight aborts.
    staircase = (REPO / "missions" / "lemniscate-fast.yaml").read_text().replace(
        "interpolation: spline", "interpolation: hold").replace("feed_forward: velocity+acceleration",
                                                                "feed_forward: none")
    (tmp_path / "staircase.yaml").write_text(staircase)
    held = fly(tmp_path / "held", tmp_path / "staircase.yaml", "--iterations", "0")
    assert held.returncode == 1 and "tracking error" in json.loads(held.stdout.splitlines()[-1])["error"]


@pytest.mark.parametrize("plant", ["mavlink", "in-process"])
def test_a_lead_sends_the_path_that_much_early_and_every_flight_reports_its_lag(tmp_path, plant):
    """timing.lead shifts the stream ahead of the path; the lag each flight reports (the shift that
    brings the flown path nearest the reference) moves by the same amount."""
    lags = {}
    for lead in (0.0, 0.3):
        text = (REPO / "missions" / "lemniscate-fast.yaml").read_text().replace(
            "feed_forward: velocity+acceleration", f"feed_forward: velocity+acceleration\n  lead: {lead}")
        (tmp_path / f"lead-{lead}.yaml").write_text(text)
        result = fly(tmp_path / f"runs-{lead}", tmp_path / f"lead-{lead}.yaml", "--iterations", "0", "--plant", plant)
        assert result.returncode == 0, result.stderr[-500:]
        lags[lead] = json.loads(result.stdout.splitlines()[-1])["iterations"][0]["lag_s"]
    assert lags[0.0] is not None and lags[0.3] is not None
    assert lags[0.0] - lags[0.3] == pytest.approx(0.3, abs=0.05)
