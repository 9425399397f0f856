"""The bundled SITL as a child process: the one way to start it, for `fly` without --connect and
for the tests and benchmarks (tests/sitl_process.py, benchmarks/*.py). It is always stopped: on
success, on error and on Ctrl-C, and it stops by itself when the program that started it is
killed outright. The companion does not import the SITL: it runs `python -m sitl`, which checks
its own arguments."""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import queue
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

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
LOCKSTEP_FLAGS = {"off": [], "bounded": ["--lockstep"], "exact": ["--exact-lockstep"]}


def _sitl_installed() -> bool:
    try:
        return importlib.util.find_spec("sitl") is not None
    except ImportError:
        return False


ARGUMENTS_ON_STDIN = "--arguments-on-stdin"  # the SITL's: start now, take the arguments on stdin later


class SitlStartedAhead:
    """`python -m sitl` started before its arguments are known: it loads and compiles everything
    (most of its start) while this program imports and reads its own, and a SitlChildProcess
    given it (`ahead=`) sends it its arguments instead of starting another. One not taken by
    the time it is closed (a fly that needs no SITL, or refused its arguments) stops at once."""

    def __init__(self):
        self._environment = dict(os.environ, PYTHONUNBUFFERED="1")
        self._stderr = tempfile.TemporaryFile(mode="a+", encoding="utf-8")
        try:
            self.process = subprocess.Popen([sys.executable, "-m", "sitl", ARGUMENTS_ON_STDIN],
                                            env=self._environment, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                            stderr=self._stderr, text=True, start_new_session=True)
        except BaseException:
            self._stderr.close()
            raise

    @classmethod
    def if_installed(cls) -> "SitlStartedAhead | None":
        """One started now if this copy has the bundled SITL and what it runs on, else None (a
        SitlChildProcess then says what is missing, as without it); None too if it cannot be
        started now (no memory, no processes left): a SitlChildProcess tries again, and says why."""
        if not (_sitl_installed() and extras.installed("sitl")):
            return None
        try:
            return cls()
        except OSError:
            return None

    def take(self, command: list[str], environment: dict[str, str]):
        """(process, stderr file) of this SITL given `command`'s arguments (what follows `python -m
        sitl`) and what `environment` has that its own had not (the signing key's variable), or
        None if it is gone (then the caller starts one as usual, which says why if it fails too)."""
        process = self.process
        if process is None:
            return None
        passed = {name: value for name, value in environment.items() if self._environment.get(name) != value}
        try:
            if process.poll() is not None:
                raise BrokenPipeError
            process.stdin.write(json.dumps({"argv": command[3:], "environment": passed}) + "\n")
            process.stdin.close()
        except OSError:  # it exited, or did on the way
            self.close()
            return None
        self.process = None
        return process, self._stderr

    def close(self) -> None:
        """Stop it, unless a SitlChildProcess took it: at once, since it holds nothing yet (no
        socket, no file) and would take its whole start to read that it is not needed."""
        process, self.process = self.process, None
        if process is None:
            return
        process.kill()
        process.wait()
        for pipe in (process.stdin, process.stdout):
            with contextlib.suppress(OSError):
                pipe.close()
        self._stderr.close()


class SitlChildProcess:
    """`python -m sitl` started as this process's child: a context manager (or `start()` and
    `stop()`) that waits for its ready line (`info`, what it announced) and always stops it.

    The API link sends to `api_port` on 127.0.0.1 (where the caller listens); the ground-station
    link to `gcs_port` (0, the default: none). `lockstep`: off, bounded (`--lockstep`) or exact
    (`--exact-lockstep`, with only the peer at `api_port` granting time). `params` set writable
    parameters (`--param NAME=VALUE`); `extra_args` are passed as they are. `cwd`, when given, is
    where it runs and is put first on its PYTHONPATH (a checkout's tests and benchmarks run its own
    `sitl`). `on_stop` is given the SITL's closing line (time simulated, wall, the lockstep's split)
    once it stopped."""

    def __init__(self, api_port: int, speed: str = "1", wind: str = "lab", seed: int = 0, autopilot: str = "px4", *,
                 signing_key: bytes | None = None, lockstep: str = "off", params: dict | None = None,
                 duration: float | None = None, truth_log: str | os.PathLike | None = None,
                 setpoint_log: str | os.PathLike | None = None, extra_args=(), cwd: str | os.PathLike | None = None,
                 ready_timeout: float = 300.0, on_stop=lambda line: None, gcs_port: int = 0,
                 ahead: SitlStartedAhead | None = None):
        self.api_port = int(api_port)
        # The ground-station link sends to `gcs_port` from a port the kernel picks: every SITL of a
        # sweep or a test run sends there side by side, and one that nobody listens to costs a send
        # and no more. It only sends and answers: in exact lockstep the vehicle reads it where it
        # stands, as it does the companion's.
        self.command = [sys.executable, "-m", "sitl", "--api-port", str(self.api_port), "--gcs-port", str(gcs_port),
                        "--speed", str(speed), "--wind", wind, "--seed", str(seed), "--autopilot", autopilot,
                        "--ready-json", "--exit-with-parent", *LOCKSTEP_FLAGS[lockstep]]
        if lockstep == "exact":  # its time is this companion's alone, from the vehicle's first tick
            self.command += ["--lockstep-companion", f"127.0.0.1:{self.api_port}"]
        for name, value in (params or {}).items():
            self.command += ["--param", f"{name}={value:g}" if isinstance(value, float) else f"{name}={value}"]
        if duration is not None:
            self.command += ["--duration", str(duration)]
        self.truth_log = Path(truth_log) if truth_log is not None else None
        for option, path in (("--truth-log", truth_log), ("--setpoint-log", setpoint_log)):
            if path is not None:
                self.command += [option, str(path)]
        self.command += [str(arg) for arg in extra_args]
        self.environment = dict(os.environ, PYTHONUNBUFFERED="1")  # its ready and closing lines at once
        self.cwd = None if cwd is None else str(cwd)
        if self.cwd is not None:
            self.environment["PYTHONPATH"] = os.pathsep.join(filter(None, (self.cwd, os.environ.get("PYTHONPATH"))))
        if signing_key is not None:
            self.environment[KEY_VARIABLE] = signing_key.hex()
            self.command += ["--signing-key", f"env:{KEY_VARIABLE}"]
        self.ready_timeout = ready_timeout  # the first start compiles the kernels: allow it its time
        self.process: subprocess.Popen | None = None
        self.info: dict = {}
        self.stdout_lines: list[str] = []
        self._lines: queue.Queue = queue.Queue()
        self._stderr = None
        self._on_stop = on_stop
        # Started ahead by `fly`: the installed SITL, given this one's arguments instead of starting
        # another (a caller running a checkout's SITL, with `cwd`, starts its own).
        self._ahead = ahead if self.cwd is None else None

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> "SitlChildProcess":
        if not _sitl_installed():
            raise SitlChildError("the bundled SITL is not installed with this copy of ilc-companion: fly a "
                                 "vehicle with --connect, or install the package with its sitl/ folder")
        extras.require("sitl", " (fly without --connect starts it; with --connect a vehicle flies)")
        taken = self._ahead.take(self.command, self.environment) if self._ahead is not None else None
        if taken is not None:
            self.process, self._stderr = taken
        else:
            # Appended to by the child wherever this process last read it (stderr_text).
            self._stderr = tempfile.TemporaryFile(mode="a+", encoding="utf-8")
            # A session of its own: a terminal's Ctrl-C goes to the companion's process group only,
            # and the companion brings its vehicle down in order before it stops the SITL.
            self.process = subprocess.Popen(self.command, cwd=self.cwd, env=self.environment,
                                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=self._stderr,
                                            text=True, start_new_session=True)
        threading.Thread(target=self._drain_stdout, daemon=True).start()
        try:
            self.info = self._wait_ready()
        except BaseException:
            self.stop()
            raise
        return self

    def _drain_stdout(self) -> None:
        for line in self.process.stdout:
            self.stdout_lines.append(line)
            self._lines.put(line)
        self._lines.put(None)

    def _wait_ready(self) -> dict:
        deadline = time.monotonic() + self.ready_timeout
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                line = self._lines.get(timeout=min(remaining, 0.5))
            except queue.Empty:
                continue
            if line is None:  # it exited before it was ready
                break
            if line.strip().startswith("{"):
                try:
                    return json.loads(line)
                except ValueError:
                    pass
        else:
            raise SitlChildError(f"the bundled SITL was not ready after {self.ready_timeout:.0f} s: "
                                 + (" / ".join(self._said()[-5:]) or "it said nothing"))
        try:
            self.process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass
        said = self._said()
        if self.process.returncode == 2 and said:  # its one-line refusal of an argument
            raise SitlChildUsageError(said[-1].split(": error: ", 1)[-1].removeprefix("ilc-companion sitl: "))
        raise SitlChildError("the bundled SITL did not start: " + (" / ".join(said[-5:]) or "no output"))

    def _said(self) -> list[str]:
        return [text.strip() for text in self.stderr_text().splitlines() if text.strip()]

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGTERM, then SIGKILL; its exit code."""
        process = self.process
        if process is None:
            return None
        if process.poll() is None:
            process.terminate()
            try:
                process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        return process.returncode

    def __enter__(self) -> "SitlChildProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
        closing = [line.strip() for line in self.stderr_text().splitlines() if line.startswith("SITL stopped at")]
        if closing:
            self._on_stop(closing[-1])

    # -- inspection -----------------------------------------------------------------------------
    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    @property
    def returncode(self) -> int | None:
        return None if self.process is None else self.process.poll()

    def stderr_text(self) -> str:
        """What it wrote to stderr so far."""
        if self._stderr is None:
            return ""
        self._stderr.flush()
        self._stderr.seek(0)
        text = self._stderr.read()
        self._stderr.seek(0, os.SEEK_END)
        return text

    def describe(self) -> str:
        return f"command: {' '.join(self.command)}\nstderr (tail):\n{self.stderr_text()[-3000:]}"
