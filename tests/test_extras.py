"""The core install flies a vehicle; each extra missing is one line naming the pip command.

The companion runs here in an interpreter where numba, matplotlib, MAVSDK and foxglove-sdk cannot be imported,
as after `pip install ilc-companion` on a companion computer (the README's own commands install
them all)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sitl_process import SitlProcess, free_udp_port

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[1]
WITHOUT_EXTRAS = """
import importlib.abc, sys
class NotInstalled(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("numba", "matplotlib", "mavsdk", "foxglove"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, NotInstalled())
from ilc_companion.cli import main
sys.exit(main(sys.argv[1:]))
"""


def core(*argv: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", WITHOUT_EXTRAS, *argv], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("argv, extra", [
    (("fly", "--iterations", "0"), "sitl"),
    (("fly", "--plant", "in-process", "--iterations", "0"), "sitl"),
    (("sitl", "--duration", "1"), "sitl"),
    (("fly", "--backend", "mavsdk", "--connect", "udpin://127.0.0.1:14999", "--timeout", "2"), "mavsdk"),
    (("fly", "--live", "--iterations", "0"), "live"),
])
def test_a_missing_extra_is_one_line_naming_its_pip_command(tmp_path, argv, extra):
    result = core(*argv, "--out", str(tmp_path / "runs")) if argv[0] == "fly" else core(*argv)
    assert result.returncode == 2, result.stderr
    assert f"pip install 'ilc-companion[{extra}]'" in result.stderr and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_the_core_alone_flies_a_vehicle_and_says_how_to_get_the_report(tmp_path):
    port = free_udp_port()
    with SitlProcess(api_port=port, speed="max", extra_args=["--exact-lockstep"]):  # from the full install
        result = core("fly", "--mission", "lemniscate", "--iterations", "1", "--connect", f"udpin:127.0.0.1:{port}",
                      "--exact-lockstep", "--out", str(tmp_path / "runs"), "--json")
    assert result.returncode == 0, result.stderr
    entries = json.loads(result.stdout.splitlines()[-1])["iterations"]
    assert len(entries) == 2 and entries[1]["mse"] < entries[0]["mse"]
    assert "no report: the report's plots need matplotlib" in result.stderr
    assert "pip install 'ilc-companion[report]'" in result.stderr
    run = next((tmp_path / "runs").iterdir())
    later = core("report", str(run))
    assert later.returncode == 2 and "ilc-companion[report]" in later.stderr
    assert not (run / "report.md").exists()


@pytest.mark.parametrize("argv", [("fly", "--plant", "in-process", "--iterations", "0"), ("sitl", "--duration", "1")])
def test_an_extra_installed_but_failing_to_import_is_one_line_too(tmp_path, argv):
    """numba often lags a new numpy: its import raises ImportError from inside numba itself."""
    fake = tmp_path / "site" / "numba"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text('raise ImportError("Numba needs NumPy 2.2 or less. Got NumPy 2.4.")\n')
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path / "site"), str(REPO)])}
    result = subprocess.run([sys.executable, "-m", "ilc_companion.cli", *argv,
                             *(("--out", str(tmp_path / "runs")) if argv[0] == "fly" else ())],
                            cwd=REPO, capture_output=True, text=True, timeout=120, env=env)
    assert result.returncode == 2, result.stderr
    assert "numba, which is installed but cannot be imported (Numba needs NumPy 2.2 or less" in result.stderr
    assert "pip install --upgrade 'ilc-companion[sitl]'" in result.stderr and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
