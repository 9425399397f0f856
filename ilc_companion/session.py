"""The learning session: table u_k -> flight -> error e_k -> law -> u_{k+1} -> flight, until the
mission's MSE criterion or iteration limit. Everything it produces goes into one run directory:

    mission.yaml             copy of the mission flown
    tables/u_000.csv ...     every waypoint table, never overwritten (mission frame, yaw in degrees)
    flights/flight_000.mcap  one MCAP recording per flight
    flights/flight_000.tlog  one MAVLink log per flight
    summary.json             per-iteration MSE, stop reason, seeds, versions (rewritten atomically)
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__, laws
from .flight import Flight, FlightResult
from .missions import Mission, to_ned
from .recorder import FlightRecorder

TABLE_HEADER = "t,x,y,z,yaw_deg"


def atomic_write(path: Path, text: str) -> None:
    """Write, fsync, rename: a crash leaves the old file or the new one, never half of one."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def write_table(path: Path, times: np.ndarray, rows: np.ndarray, frame: str) -> None:
    lines = [f"# waypoint table, frame {frame}, yaw in degrees", TABLE_HEADER]
    for t, (x, y, z, yaw) in zip(times, rows):
        lines.append(f"{t:.6g},{x:.6f},{y:.6f},{z:.6f},{np.degrees(yaw):.4f}")
    if path.exists():
        raise FileExistsError(f"{path} exists: tables are never overwritten")
    atomic_write(path, "\n".join(lines) + "\n")


def read_table(path: Path) -> tuple[np.ndarray, np.ndarray]:
    data = np.loadtxt(path, delimiter=",", comments="#", skiprows=2, ndmin=2)
    rows = data[:, 1:5].copy()
    rows[:, 3] = np.radians(rows[:, 3])
    return data[:, 0], rows


def new_run_directory(out: Path, mission: Mission) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for suffix in [""] + [f"-{i}" for i in range(1, 100)]:
        run = out / f"{mission.name}-{stamp}{suffix}"
        try:
            run.mkdir(parents=True)
            break
        except FileExistsError:
            continue
    (run / "tables").mkdir()
    (run / "flights").mkdir()
    shutil.copyfile(mission.source, run / "mission.yaml")
    return run


@dataclass
class Session:
    mission: Mission
    run_dir: Path
    iterations: int
    seeds: dict = field(default_factory=dict)
    vehicle: dict = field(default_factory=dict)
    results: list[dict] = field(default_factory=list)
    stop_reason: str = ""

    def fly(self, flight: Flight, progress=lambda info: None) -> None:
        mission = self.mission
        u = mission.rows.copy()
        table_path = self.run_dir / "tables" / "u_000.csv"
        write_table(table_path, mission.times, u, mission.frame)
        self._write_summary()
        try:
            flight.prepare()
            for k in range(self.iterations):
                result = self._fly_once(flight, k, u)
                entry = {"index": k, "mse": result.mse, "rms_continuous": result.rms_continuous,
                         "t0": result.t0, "waypoint_rate": result.rate,
                         "table": str(table_path.relative_to(self.run_dir)),
                         "flight": f"flights/flight_{k:03d}.mcap", "tlog": f"flights/flight_{k:03d}.tlog"}
                self.results.append(entry)
                progress({"phase": "iteration", "index": k, "mse": result.mse,
                          "rms_continuous": result.rms_continuous})
                if result.mse <= mission.learning.stop_mse:
                    self.stop_reason = (f"criterion: MSE {result.mse:.5f} m^2 <= stop_mse "
                                        f"{mission.learning.stop_mse} after iteration {k}")
                    break
                if k == self.iterations - 1:
                    self.stop_reason = f"iteration limit: {self.iterations} flights flown"
                    break
                error = self._mission_frame_error(result)
                u = laws.update(mission.learning.law, u, error, mission.learning.gain, mission.learning.options)
                table_path = self.run_dir / "tables" / f"u_{k + 1:03d}.csv"
                write_table(table_path, mission.times, u, mission.frame)
                self._write_summary()
        except BaseException as problem:
            self.stop_reason = self.stop_reason or f"stopped: {problem or type(problem).__name__}"
            flight.abort()
            raise
        finally:
            self._write_summary()
        flight.finish()

    def _fly_once(self, flight: Flight, k: int, u_mission: np.ndarray) -> FlightResult:
        flights = self.run_dir / "flights"
        recorder = FlightRecorder(flights / f"flight_{k:03d}.mcap")
        flight.link.start_tlog(flights / f"flight_{k:03d}.tlog")
        try:
            return flight.repetition(k, to_ned(u_mission, self.mission.frame), recorder)
        finally:
            flight.link.stop_tlog()
            recorder.close(flight.link.clock.now())

    def _mission_frame_error(self, result: FlightResult) -> np.ndarray:
        """e_k in the mission's frame over (x, y, z, yaw); yaw error is not measured (0)."""
        error_ned = np.c_[result.errors, np.zeros(len(result.errors))]
        if self.mission.frame == "ned":
            return error_ned
        error = np.empty_like(error_ned)
        error[:, 0], error[:, 1], error[:, 2], error[:, 3] = error_ned[:, 1], error_ned[:, 0], -error_ned[:, 2], 0.0
        return error

    def _write_summary(self) -> None:
        best = min(self.results, key=lambda r: r["mse"]) if self.results else None
        summary = {
            "mission": self.mission.name,
            "mission_file": "mission.yaml",
            "law": self.mission.learning.law,
            "gain": list(self.mission.learning.gain),
            "stop_mse": self.mission.learning.stop_mse,
            "iterations": self.results,
            "stop_reason": self.stop_reason or "running",
            "best_iteration": best["index"] if best else None,
            "seeds": self.seeds,
            "vehicle": self.vehicle,
            "versions": {"ilc-companion": __version__, "python": platform.python_version(),
                         "numpy": np.__version__},
        }
        atomic_write(self.run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
