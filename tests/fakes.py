"""A fake flight for the session's bookkeeping: a linear plant that writes the files a plant writes."""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from ilc_companion.frames import positions_from_ned
from ilc_companion.plant import LinearPlant
from ilc_companion.recorder import FlightRecorder
from ilc_companion.run_directory import RunDirectory
from ilc_companion.session import Session


class FakeFlight(LinearPlant):
    """Flies a table through y = a u + offset (+ drift per flight), `offset` in NED, writing the files
    a plant writes (each .tlog says which file it is); counts calls."""

    def __init__(self, mission, gain=0.8, offset=(0.1, -0.08, 0.0), drift=0.0, yaw_offset=0.0):
        super().__init__(mission.rows, gain, tuple(positions_from_ned(np.array([offset]), mission.frame)[0]), drift,
                         yaw_offset)
        self.mission = mission
        self.fail_at = None  # (flight index, exception) to raise instead of flying it
        self.open_tlogs = set()
        self.speeds = []  # the speed factor each flight was flown at

    prepared = property(lambda self: self.calls.count("prepare"))
    finished = property(lambda self: self.calls.count("finish"))
    aborted = property(lambda self: sum(c.startswith("abort") for c in self.calls))
    handed_over = property(lambda self: self.calls.count("hand over"))
    interrupts = property(lambda self: sum(c.startswith("interrupted") for c in self.calls))

    @contextlib.contextmanager
    def session_log(self, path):
        Path(path).write_text(f"log {Path(path).name}")
        self.open_tlogs.add(str(path))
        try:
            yield
        finally:
            self.open_tlogs.discard(str(path))

    def fly(self, index, table, files, speed=1.0):
        self.speeds.append(speed)
        recorder = FlightRecorder(files.recording)
        files.link_log.write_text(f"log {files.link_log.name}")
        try:
            recorder.phase(0.0, "stream")
            if self.fail_at and self.fail_at[0] == index:
                raise self.fail_at[1]
            return super().fly(index, table, files, speed)
        finally:
            recorder.close(0.0)


def new_session(tmp_path, mission, iterations=None):
    run = RunDirectory.create(tmp_path, mission)
    return Session(mission, run, mission.learning.iterations if iterations is None else iterations)


def new_run_directory(tmp_path, mission):
    return RunDirectory.create(tmp_path, mission).path
