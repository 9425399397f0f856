"""The README's "Extending" examples, applied as written to a copy of the package: each is one new
file and one registration line, and each works (the law learns, the shape flies, the autopilot profile is
chosen), so the front page cannot drift from the code."""

import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.sitl  # the shape and the law fly the in-process SITL


def _extending_section() -> str:
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    return readme.split("\n## Extending\n", 1)[1].split("\n## ", 1)[0]


def apply_readme_examples(root: Path) -> list[str]:
    """Write each example file and its registration line into the copy at `root`; their paths."""
    section = _extending_section()
    written = []
    example = r"`(ilc_companion/[\w/]+\.py)`(?:(?!```).)*?```python\n(.*?)```\n\n(.*?)\n\n"
    for match in re.finditer(example, section, re.S):
        path, code, registration = match.group(1), match.group(2), " ".join(match.group(3).split())
        (root / path).write_text(code)
        written.append(path)
        at_end = re.match(r"and at the end of `([\w/.]+)`: `([^`]+)`", registration)
        replaced = re.match(r"and in `([\w/.]+)`: `((\w+) = [^`]+)`", registration)
        assert at_end or replaced, f"no registration line after {path}: {registration[:80]!r}"
        if at_end:
            target = root / at_end.group(1)
            target.write_text(target.read_text() + at_end.group(2) + "\n")
        else:
            target = root / replaced.group(1)
            text, count = re.subn(rf"^{replaced.group(3)} = .*$", replaced.group(2), target.read_text(), flags=re.M)
            assert count == 1, f"{replaced.group(3)} is not one line of {target}"
            target.write_text(text)
    return written


def test_the_readme_s_law_shape_and_autopilot_profile_work_as_written(tmp_path):
    root = tmp_path / "copy"
    for package in ("ilc_companion", "sitl", "missions", "tests"):
        shutil.copytree(REPO / package, root / package, ignore=shutil.ignore_patterns("__pycache__"))
    assert apply_readme_examples(root) == ["ilc_companion/laws/p_type_damped.py", "ilc_companion/shapes/spiral.py",
                                           "ilc_companion/link/autopilots/px4_generic.py"]
    mission = (REPO / "missions" / "lemniscate.yaml").read_text()
    mission = mission.replace("generator: lemniscate\n", "generator: spiral\n")
    mission = re.sub(r"^  parameters: .*$", "  parameters: {radius: 1.0, omega: 0.3, turns: 1.0, z: 1.0}", mission,
                     flags=re.M)
    mission = re.sub(r"^  law: p-type$", "  law: p-type-damped", mission, flags=re.M)
    mission = re.sub(r"^  gain: .*\n", "", mission, flags=re.M)  # the law's own tuned gain
    (tmp_path / "spiral.yaml").write_text(mission)
    script = textwrap.dedent(f"""
        import json, sys
        from pathlib import Path
        from ilc_companion import laws
        from ilc_companion.cli import main
        from ilc_companion.link import autopilots
        from ilc_companion.link.mavlink2 import mavlink

        assert laws.create("p-type-damped").forgetting == 0.05
        assert autopilots.for_autopilot(mavlink.MAV_AUTOPILOT_GENERIC).name == "px4-generic"
        assert main(["fly", "--plant", "in-process", "--mission", {str(tmp_path / 'spiral.yaml')!r}, "--iterations",
                     "2", "--out", {str(tmp_path / 'runs')!r}, "--quiet", "--no-report"]) == 0
        run = next(Path({str(tmp_path / 'runs')!r}).iterdir())
        summary = json.loads((run / "summary.json").read_text())
        mse = [entry["mse"] for entry in summary["iterations"]]
        print(summary["law"], summary["gain"], mse)
        assert summary["law"] == "p-type-damped" and mse[2] < mse[0]
    """)
    env = {**os.environ, "PYTHONPATH": str(root)}
    flown = subprocess.run([sys.executable, "-c", script], cwd=root, env=env, capture_output=True, text=True,
                           timeout=300)
    assert flown.returncode == 0, flown.stderr[-3000:]
    assert flown.stdout.splitlines()[-1].startswith("p-type-damped [0.2, 0.2, 0.0, 0.0]")
    profile_tests = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider",
                                    "tests/test_autopilot_profiles.py"], cwd=root, env=env, capture_output=True,
                                   text=True, timeout=300)
    assert profile_tests.returncode == 0, profile_tests.stdout[-3000:]
    assert "px4-generic" in subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "0", "--collect-only",
                                             "tests/test_autopilot_profiles.py"], cwd=root, env=env,
                                            capture_output=True, text=True, timeout=300).stdout
