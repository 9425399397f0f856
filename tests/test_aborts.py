"""What the companion does with the vehicle when a repetition is aborted or the run interrupted:
each test asserts, from the simulator's ground truth, where the vehicle ended up."""

from __future__ import annotations

import json
import re
import signal
from pathlib import Path

import pytest

from sitl_process import SitlProcess, free_udp_port
from flying import EXACT, NO_FAILSAFE_TRIP, REPO, fly, fly_until_row, mode_sequence, only_run, settled_end


pytestmark = pytest.mark.sitl  # every test here flies the bundled SITL

LEMNISCATE = (REPO / "missions" / "lemniscate.yaml").read_text()


def mission(tmp_path: Path, **safety) -> Path:
    """The seed's lemniscate with some safety settings replaced."""
    text = LEMNISCATE
    for key, value in safety.items():
        text = re.sub(rf"^  {key}:.*\n", "", text, flags=re.M)
        text = text.replace("safety:\n", f"safety:\n  {key}: {value}\n", 1)
    path = tmp_path / "mission.yaml"
    path.write_text(text)
    return path


def fly_until_it_aborts(tmp_path: Path, path: Path) -> tuple:
    """Fly `path` once on the lab's SITL: (fly's result, where the vehicle ended, its mode
    sequence, the run's summary)."""
    port = free_udp_port()
    with SitlProcess(api_port=port, wind="lab", truth_log=tmp_path / "truth.csv", params=NO_FAILSAFE_TRIP,
                     **EXACT) as sitl:
        result = fly("--connect", f"udpin:127.0.0.1:{port}", "--exact-lockstep", "--mission", str(path),
                     "--iterations", "0", "--out", str(tmp_path / "runs"), "--quiet", timeout=180)
        final = settled_end(sitl)
    summary = json.loads((only_run(tmp_path / "runs") / "summary.json").read_text())
    return result, final, mode_sequence(sitl.read_truth()), summary


@pytest.mark.parametrize("action", ["land", "return"])
def test_tracking_error_over_the_limit_aborts_then_lands_or_returns(tmp_path, action):
    # Before learning the lab's steady disturbance holds the vehicle ~0.25 m off the path: a
    # 0.15 m limit must abort the first repetition within its first rows.
    result, final, modes, summary = fly_until_it_aborts(tmp_path, mission(tmp_path, max_tracking_error=0.15,
                                                                          on_abort=action))
    assert result.returncode == 1
    assert "over the mission's safety.max_tracking_error 0.15 m" in result.stderr.strip().splitlines()[-1]
    # What the link saw, not what was planned: the mode sequence below tells land from return.
    assert summary["stop_reason"].startswith("aborted: tracking error")
    assert summary["stop_reason"].endswith("; the vehicle landed"), summary["stop_reason"]
    assert final["armed"] == 0 and abs(final["true_d"]) < 0.02  # on the ground, disarmed
    after_abort = modes[modes.index("offboard") + 1:]
    # Abort: the companion stops streaming and the vehicle holds; then its action.
    assert after_abort[:3] == (["hold", "offboard", "land"] if action == "return" else ["hold", "land"])


def test_a_vehicle_that_never_hovers_still_at_the_start_is_aborted_and_lands_beside_it(tmp_path):
    """A settle that never comes (here a spread of 0.1 mm asked in the lab's draught) aborts the
    repetition: the mission's on_abort brings the vehicle down, and a return, which would send it to
    settle at the start again, lands where it is. It used to be told to hold and left hovering."""
    path = mission(tmp_path, on_abort="return")
    path.write_text(path.read_text().replace("position_tolerance: 0.05", "position_tolerance: 0.0001")
                    .replace("timeout: 60}", "timeout: 6}"))
    result, final, modes, summary = fly_until_it_aborts(tmp_path, path)
    assert result.returncode == 1
    assert "did not hover still at the start within 6 s" in result.stderr.strip().splitlines()[-1], result.stderr
    assert summary["stop_reason"].startswith("aborted: the vehicle did not hover still"), summary["stop_reason"]
    assert summary["stop_reason"].endswith("; the vehicle landed"), summary["stop_reason"]
    assert final["armed"] == 0 and abs(final["true_d"]) < 0.02
    assert modes[modes.index("offboard") + 1:][:2] == ["hold", "land"]


def test_ctrl_c_holds_then_lands(tmp_path):
    port = free_udp_port()
    with SitlProcess(api_port=port, wind="lab", truth_log=tmp_path / "truth.csv", params=NO_FAILSAFE_TRIP,
                     **EXACT) as sitl:
        process = fly_until_row(port, tmp_path / "runs", 3, "--exact-lockstep")
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=60)
        final = settled_end(sitl)
    assert process.returncode == 130
    assert "interrupted; the vehicle was told to hold, then to land" in stderr and "Traceback" not in stderr
    summary = json.loads((only_run(tmp_path / "runs") / "summary.json").read_text())
    assert summary["stop_reason"] == ("stopped: interrupted (Ctrl-C or SIGTERM); the vehicle was told to hold, "
                                      "then to land")
    assert final["armed"] == 0 and abs(final["true_d"]) < 0.02
    modes = mode_sequence(sitl.read_truth())
    assert modes[modes.index("offboard") + 1:][:2] == ["hold", "land"]
