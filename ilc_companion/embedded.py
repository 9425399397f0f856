"""The bundled SITL as a child process, for `fly` without --connect. It is always stopped: on
success, on error and on Ctrl-C."""

from __future__ import annotations

import json
import subprocess
import sys
import threading


class EmbeddedSitlError(RuntimeError):
    pass


class EmbeddedSitl:
    def __init__(self, api_port: int, speed: str, wind: str, seed: int, autopilot: str = "px4"):
        self.command = [sys.executable, "-m", "sitl", "--api-port", str(api_port), "--gcs-port", "0",
                        "--speed", speed, "--wind", wind, "--seed", str(seed), "--autopilot", autopilot,
                        "--ready-json"]
        self.process: subprocess.Popen | None = None
        self.info: dict = {}
        self._stderr: list[str] = []

    def __enter__(self) -> "EmbeddedSitl":
        self.process = subprocess.Popen(self.command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True)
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
