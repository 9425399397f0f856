"""The bundled SITL as a child process, for `fly` without --connect. It is always stopped: on
success, on error and on Ctrl-C, and it stops by itself when the companion is killed outright."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import threading

from . import extras
from .errors import BadInput, CompanionError


class SitlChildError(CompanionError):
    pass


class SitlChildUsageError(SitlChildError, BadInput):
    """The bundled SITL refused its arguments (--speed, --wind): bad input. The SITL checks its own
    arguments; the companion does not import it, so it installs and runs without it."""


def offboard_loss_timeout(speed: str) -> float:
    """COM_OF_LOSS_T for a SITL at `speed`: 1 s of the companion's own (wall) time, as on a real vehicle.

    The autopilot counts the timeout on its clock; at 10x that is 0.1 s of the companion's time, and a
    companion process paused that long by the operating system would trip the failsafe in the
    middle of a learning run. The failsafe itself is tested at the default (see tests)."""
    try:
        factor = 100.0 if speed.strip().lower() == "max" else max(1.0, float(speed))
    except ValueError:
        factor = 1.0  # not a speed: the SITL refuses it itself, before anything flies
    return min(60.0, factor)


KEY_VARIABLE = "ILC_COMPANION_SITL_SIGNING_KEY"  # hands the key to the child, never on its command line


def _sitl_installed() -> bool:
    try:
        return importlib.util.find_spec("sitl") is not None
    except ImportError:
        return False


class SitlChildProcess:
    """The bundled SITL (`python -m sitl`) started as this process's child for one `fly`: a context
    manager that waits for it to be ready and always stops it."""
    def __init__(self, api_port: int, speed: str, wind: str, seed: int, autopilot: str = "px4",
                 signing_key: bytes | None = None, lockstep: str = "off", on_stop=lambda line: None,
                 gcs_port: int = 0):
        # In exact lockstep the vehicle waits for the companion, which keeps the stream alive on the
        # vehicle's clock: the failsafe keeps a real vehicle's 1 s.
        self.offboard_loss_timeout = 1.0 if lockstep == "exact" else offboard_loss_timeout(speed)
        # Its ground-station link sends to `gcs_port` (0: none) from a port the kernel picks: every
        # SITL of a sweep or a test run sends there side by side, and one that nobody listens to
        # costs a send and no more. The link only sends and answers: in exact lockstep the vehicle
        # reads it where it stands, as it does the companion's.
        self.command = [sys.executable, "-m", "sitl", "--api-port", str(api_port), "--gcs-port", str(gcs_port),
                        "--speed", speed, "--wind", wind, "--seed", str(seed), "--autopilot", autopilot,
                        "--param", f"COM_OF_LOSS_T={self.offboard_loss_timeout:g}", "--ready-json",
                        "--exit-with-parent"]
        if lockstep != "off":
            self.command.append({"bounded": "--lockstep", "exact": "--exact-lockstep"}[lockstep])
        if lockstep == "exact":  # its time is this companion's alone, from the vehicle's first tick
            self.command += ["--lockstep-companion", f"127.0.0.1:{api_port}"]
        self.environment = dict(os.environ)
        if signing_key is not None:
            self.environment[KEY_VARIABLE] = signing_key.hex()
            self.command += ["--signing-key", f"env:{KEY_VARIABLE}"]
        self.process: subprocess.Popen | None = None
        self.info: dict = {}
        self._stderr: list[str] = []
        self._on_stop = on_stop  # given the SITL's closing line (time simulated, wall, the lockstep's split)
        self._collector: threading.Thread | None = None

    def __enter__(self) -> "SitlChildProcess":
        if not _sitl_installed():
            raise SitlChildError("the bundled SITL is not installed with this copy of ilc-companion: fly a "
                                    "vehicle with --connect, or install the package with its sitl/ folder")
        extras.require("sitl", " (fly without --connect starts it; with --connect a vehicle flies)")
        # A session of its own: a terminal's Ctrl-C goes to the companion's process group only, and
        # the companion brings its vehicle down in order before it stops the SITL.
        self.process = subprocess.Popen(self.command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True, env=self.environment,
                                        start_new_session=True)
        self._collector = collector = threading.Thread(target=self._collect_stderr, daemon=True)
        collector.start()
        line = self.process.stdout.readline()  # the first start compiles the kernels: allow it its time
        try:
            self.info = json.loads(line)
        except ValueError:
            self.stop()
            collector.join(timeout=5)
            said = [text.strip() for text in self._stderr if text.strip()]
            if self.process.returncode == 2 and said:  # its one-line refusal of an argument
                last = said[-1]
                raise SitlChildUsageError(last.split(": error: ", 1)[-1].removeprefix("ilc-companion sitl: "))
            raise SitlChildError("the bundled SITL did not start: " + (" / ".join(said[-5:])
                                                                          or line.strip() or "no output")) from None
        return self

    def _collect_stderr(self) -> None:
        for line in self.process.stderr:
            self._stderr.append(line)
            del self._stderr[:-50]

    def stop(self) -> None:
        if self.process and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()

    def __exit__(self, *exc) -> None:
        self.stop()
        if self._collector:
            self._collector.join(timeout=2)
        closing = [line.strip() for line in self._stderr if line.startswith("SITL stopped at")]
        if closing:
            self._on_stop(closing[-1])
