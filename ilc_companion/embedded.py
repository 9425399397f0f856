"""The bundled SITL as a child process, for `fly` without --connect. It is always stopped: on
success, on error and on Ctrl-C, and it stops by itself when the companion is killed outright."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading


class EmbeddedSitlError(RuntimeError):
    pass


def offboard_loss_timeout(speed: str) -> float:
    """COM_OF_LOSS_T for a SITL at `speed`: 1 s of the companion's own (wall) time, as on a real vehicle.

    The autopilot counts the timeout on its clock; at 10x that is 0.1 s of the companion's time, and a
    companion process paused that long by the operating system would trip the failsafe in the
    middle of a learning run. The failsafe itself is tested at the default (see tests)."""
    factor = 100.0 if speed == "max" else max(1.0, float(speed))
    return min(60.0, factor)


KEY_VARIABLE = "ILC_COMPANION_SITL_SIGNING_KEY"  # hands the key to the child, never on its command line


class EmbeddedSitl:
    def __init__(self, api_port: int, speed: str, wind: str, seed: int, autopilot: str = "px4",
                 signing_key: bytes | None = None, lockstep: bool = False):
        self.offboard_loss_timeout = offboard_loss_timeout(speed)
        self.command = [sys.executable, "-m", "sitl", "--api-port", str(api_port), "--gcs-port", "0",
                        "--speed", speed, "--wind", wind, "--seed", str(seed), "--autopilot", autopilot,
                        "--param", f"COM_OF_LOSS_T={self.offboard_loss_timeout:g}", "--ready-json",
                        "--exit-with-parent"]
        if lockstep:
            self.command.append("--lockstep")
        self.environment = dict(os.environ)
        if signing_key is not None:
            self.environment[KEY_VARIABLE] = signing_key.hex()
            self.command += ["--signing-key", f"env:{KEY_VARIABLE}"]
        self.process: subprocess.Popen | None = None
        self.info: dict = {}
        self._stderr: list[str] = []

    def __enter__(self) -> "EmbeddedSitl":
        # A session of its own: a terminal's Ctrl-C goes to the companion's process group only, and
        # the companion brings its vehicle down in order before it stops the SITL.
        self.process = subprocess.Popen(self.command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True, env=self.environment,
                                        start_new_session=True)
        threading.Thread(target=self._collect_stderr, daemon=True).start()
        line = self.process.stdout.readline()  # the first start compiles the kernels: allow it its time
        try:
            self.info = json.loads(line)
        except ValueError:
            self.stop()
            raise EmbeddedSitlError("the bundled SITL did not start: " + ("".join(self._stderr[-5:]).strip()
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
