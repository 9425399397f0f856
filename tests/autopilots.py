"""The real autopilots of `../shared/autopilots` (PX4 SITL with SIH, ArduCopter SITL) as child
processes, for the tests marked `autopilot` and for benchmarks/autopilots.py.

They are third-party builds that live beside the repository, not in it: where the folder is absent
(a user's clone) `missing()` says so and the tests skip with that reason. ILC_AUTOPILOTS points at
another copy.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import signal
import subprocess
import tempfile
import threading
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
AUTOPILOTS = Path(os.environ.get("ILC_AUTOPILOTS", REPO.parent / "shared" / "autopilots"))


def missing() -> str | None:
    """Why the real autopilots cannot run here, or None."""
    for tool in ("run-px4-sih", "run-arducopter"):
        if not (AUTOPILOTS / tool).is_file():
            return f"the real autopilots are not here ({AUTOPILOTS / tool} is missing; set ILC_AUTOPILOTS)"
    return None


def _px4_tree() -> Path:
    """A folder to start PX4 from. PX4's start-up script calls its modules as `px4-<module>`, which
    in a PX4 build are symbolic links to the `px4` binary; a copy that lost its links (each is a
    small text file naming `px4`) cannot start, so a tree of links is made beside it in /tmp."""
    bin_dir = AUTOPILOTS / "px4" / "bin"
    probe = bin_dir / "px4-param"
    if not probe.exists() or os.access(probe, os.X_OK):
        return AUTOPILOTS
    tree = Path(tempfile.gettempdir()) / f"ilc-px4-links-{os.getuid()}"
    if tree.exists():  # it came whole, by the rename below
        return tree
    # Made aside and renamed into place: the test workers of a fresh machine all make it at once
    # (each PX4 they will fly is built before it waits for the machine).
    made = Path(tempfile.mkdtemp(prefix=f"{tree.name}-", dir=tree.parent))
    (made / "px4" / "bin").mkdir(parents=True)
    (made / "px4" / "etc").symlink_to(AUTOPILOTS / "px4" / "etc")
    shutil.copy(AUTOPILOTS / "run-px4-sih", made / "run-px4-sih")
    for entry in bin_dir.iterdir():
        link = made / "px4" / "bin" / entry.name
        names_px4 = entry.name != "px4" and entry.stat().st_size < 8 and entry.read_text().strip() == "px4"
        link.symlink_to("px4" if names_px4 else entry)
    try:
        made.rename(tree)
    except OSError:  # another worker's came first: the same tree
        shutil.rmtree(made, ignore_errors=True)
    return tree


# A real autopilot flies with the machine to itself. Its ports are fixed (PX4's 14540 above all,
# where MAVSDK users connect), and PX4 SIH at 5x starved of CPU by the other test workers' SITLs
# loses its baro and compass and lands ("Failsafe: blind land", seen in CI). So each autopilot holds
# a lock exclusively while it runs, and every other test holds it shared (conftest.py). The
# turnstile lets a waiting autopilot in before tests that asked after it: Linux's flock would
# otherwise grant shared locks to the other workers forever.
_LOCK = Path(tempfile.gettempdir()) / f"ilc-autopilots-{os.getuid()}"


def _locked(name: str, mode: int):
    handle = open(f"{_LOCK}.{name}.lock", "w")
    fcntl.flock(handle, mode)
    return handle


def machine_alone():
    """Wait until no other test runs, and hold the machine: the open lock file (close it to release)."""
    release_kept_machine()  # this process's own hold would keep it waiting on itself
    turnstile = _locked("turnstile", fcntl.LOCK_EX)
    try:
        return _locked("machine", fcntl.LOCK_EX)
    finally:
        turnstile.close()


def machine_shared():
    """Wait until no real autopilot runs, and hold a share of the machine (close it to release)."""
    release_kept_machine()
    with _locked("turnstile", fcntl.LOCK_EX):
        return _locked("machine", fcntl.LOCK_SH)


# Taking the machine waits until every other worker's test has ended, while the workers that wait
# stand idle: held from one autopilot test to the next one of the same worker (conftest.py says
# when), the machine is drained once for a run of them, not once each.
keep_between_tests = False
_kept = None


def release_kept_machine() -> None:
    global _kept
    if _kept is not None:
        _kept.close()
        _kept = None


class Autopilot:
    """One autopilot process (its own process group), stopped with SIGTERM then SIGKILL."""

    name = ""
    connect = ""  # the --connect string the companion uses

    def __init__(self, command: list[str], ready_line: str | None = None):
        self.command = command
        self.ready_line = ready_line
        self.process: subprocess.Popen | None = None
        self.output: list[str] = []
        self._ready = threading.Event()
        self._turn = None  # the lock file held while this autopilot runs

    def start(self, timeout: float = 30.0) -> "Autopilot":
        self._take_turn()
        self.process = subprocess.Popen(self.command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                        stderr=subprocess.STDOUT, text=True, errors="replace",
                                        start_new_session=True)
        threading.Thread(target=self._collect, daemon=True).start()
        if self.ready_line and not self._ready.wait(timeout):
            self.stop()
            raise RuntimeError(f"{self.name} did not start within {timeout} s: {''.join(self.output[-10:])}")
        return self

    def _collect(self) -> None:
        for line in self.process.stdout:
            self.output.append(line)
            del self.output[:-500]
            if self.ready_line and self.ready_line in line:
                self._ready.set()

    def stop(self) -> None:
        try:
            if self.process is not None and self.process.poll() is None:
                self._terminate()
        finally:
            self._end_turn()

    def _terminate(self) -> None:
        try:
            os.killpg(self.process.pid, signal.SIGTERM)
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait()
        except ProcessLookupError:
            pass

    def _take_turn(self) -> None:
        global _kept
        if self._turn is None:
            self._turn, _kept = _kept or machine_alone(), None

    def _end_turn(self) -> None:
        global _kept
        if self._turn is not None:
            if keep_between_tests:
                release_kept_machine()
                _kept = self._turn
            else:
                self._turn.close()  # closing the file releases the lock
            self._turn = None

    def __enter__(self) -> "Autopilot":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class Px4Sih(Autopilot):
    """PX4 SITL with SIH. It is flown the moment it starts: waiting until it can arm is the
    companion's job, as on a vehicle just powered up."""

    name = "PX4 SIH"

    def __init__(self, workdir: Path, speed: float = 5, sensors: str = "rtk", instance: int = 0,
                 params: dict | None = None):
        command = [str(_px4_tree() / "run-px4-sih"), "--instance", str(instance), "--speed", f"{speed:g}",
                   "--sensors", sensors, "--workdir", str(workdir)]
        for name, value in (params or {}).items():
            command += ["--param", f"{name}={value}"]
        super().__init__(command)
        self.workdir = Path(workdir)
        self.connect = f"udpin:0.0.0.0:{14540 + instance}"
        self.gcs_port = 18570 + instance  # PX4's ground-station link listens here

    def ulogs(self) -> list[Path]:
        return sorted(self.workdir.glob("log/**/*.ulg"))


class ArduCopter(Autopilot):
    """ArduCopter SITL, stock parameters (ArduPilot's autotest defaults). It boots once a client
    connects to SERIAL0."""

    name = "ArduCopter SITL"

    def __init__(self, workdir: Path, speed: float = 5, instance: int = 0):
        super().__init__([str(AUTOPILOTS / "run-arducopter"), "--instance", str(instance), "--speed", f"{speed:g}",
                          "--workdir", str(workdir)], ready_line="Waiting for connection")
        self.connect = f"tcp:127.0.0.1:{5760 + 10 * instance}"
        self.gcs_connect = f"tcp:127.0.0.1:{5762 + 10 * instance}"  # SERIAL1, for a second client


def ground_truth_heights(ulog: Path):
    """(time s, true height above the take-off ground m) from PX4's ULog topic
    vehicle_local_position_groundtruth (SIH's truth): the ground is where the vehicle stood first."""
    from pyulog import ULog

    data = ULog(str(ulog), ["vehicle_local_position_groundtruth"]).get_dataset("vehicle_local_position_groundtruth")
    z = data.data["z"]
    return data.data["timestamp"] / 1e6, z[0] - z

