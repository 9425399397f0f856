"""The learning session: table u_k -> flight -> error e_k -> law -> u_{k+1} -> flight, until the
mission's MSE criterion or iteration limit. Everything it produces goes into one run directory:

    mission.yaml             copy of the mission flown
    tables/u_000.csv ...     every waypoint table, never overwritten (mission frame, yaw in degrees):
                             a `start` row (where the vehicle hovers still first), then the timed rows
    flights/flight_000.mcap  one MCAP recording per flight
    flights/flight_000.tlog  one MAVLink log per flight
    flights/link_from_000.tlog  the whole link of one `fly` (take-off, aborts, landing), from flight 000
    flights/*.unfinished.*   recordings of a flight that did not finish, set aside when it is flown again
    flights/*.recovered.mcap a complete, indexed copy of a recording cut short by a kill (--resume, report)
    summary.json             per-iteration MSE, stop reason, seeds, versions (rewritten atomically)
    .lock                    held (an OS lock) by the one `fly` that owns the folder, with its PID
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
import platform
import shutil
import stat
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__, guards, laws
from .flight import ControlTaken, Flight, FlightAborted, FlightResult
from .frames import positions_from_ned, to_ned
from .missions import ORIGINS, Mission
from .progress import format_mse
from .recorder import FlightRecorder, recover_unfinished, recovered_path

TABLE_HEADER = "t,x,y,z,yaw_deg"


def atomic_write(path: Path, text: str) -> None:
    """Write, fsync, rename: a crash leaves the old file or the new one, never half of one."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def write_table(path: Path, times: np.ndarray, table: np.ndarray, frame: str) -> None:
    """A table (the start, then one row per sample time) as CSV; the start's time reads `start`."""
    lines = [f"# waypoint table, frame {frame}, yaw in degrees", TABLE_HEADER]
    for t, (x, y, z, yaw) in zip(["start"] + [f"{t:.6g}" for t in times], table):
        lines.append(f"{t},{x:.6f},{y:.6f},{z:.6f},{np.degrees(yaw):.4f}")
    if path.exists():
        raise FileExistsError(f"{path} exists: tables are never overwritten")
    atomic_write(path, "\n".join(lines) + "\n")


DIVERGENCE_RISE = 1.1  # MSE over 1.1 x the previous flight's, twice in a row: the law diverges


def unused_path(path: Path) -> Path:
    """`path`, or the first of name.2.ext, name.3.ext, ... that does not exist yet."""
    candidate, n = path, 1
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.stem}.{n}{path.suffix}")
    return candidate


class SessionError(RuntimeError):
    pass


class RunFileError(SessionError):
    """A file of a run directory that cannot be read as one fly wrote: bad input."""


def read_table(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(sample times, table with its start row) of a table file. Tables of earlier releases have
    no start row: their vehicle hovered at the first timed row, which becomes the start."""
    has_start, data = _read_rows_csv(path, columns=5)
    table = data[:, 1:5].copy()
    table[:, 3] = np.radians(table[:, 3])
    times = data[1:, 0] if has_start else data[:, 0]
    return times, table if has_start else laws.initial_table(table)


class UnsafeTableError(SessionError):
    """A table about to fly breaks the mission's guards."""


class RunDirectoryBusy(SessionError):
    pass


@contextlib.contextmanager
def run_directory_lock(run_dir: Path):
    """Own `run_dir` for as long as the block runs: a second `fly` on it is refused at once, naming
    the owner. An OS lock (flock), so the kernel lets go of it when its owner exits, even by kill -9."""
    try:
        # Never through a link: `.lock` pointing at some other file would have that file emptied.
        descriptor = os.open(run_dir / ".lock", os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        handle = os.fdopen(descriptor, "r+", encoding="utf-8")
        if not stat.S_ISREG(os.fstat(descriptor).st_mode):
            handle.close()
            raise OSError(0, "RUN/.lock is not a regular file")
    except OSError as problem:
        raise SessionError(f"{run_dir}: cannot take ownership ({problem.strerror or problem}); remove "
                           f"{run_dir / '.lock'} if it is not a file fly made") from None
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            owner = handle.read().strip() or "unknown"
            raise RunDirectoryBusy(f"{run_dir} is being flown by another ilc-companion (PID {owner}): one run "
                                   f"directory has one owner at a time; wait for it to finish or stop it") from None
        handle.truncate(0)
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        try:
            yield
        finally:
            handle.truncate(0)
            fcntl.flock(handle, fcntl.LOCK_UN)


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
    if mission.generator.startswith("csv:"):
        # The copy must fly (resume) and report on its own: bring the table it names along.
        table = Path(mission.generator[4:])
        if not table.is_absolute() and ".." not in table.parts:
            (run / table).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(mission.source.parent / table, run / table)
    return run


def _write_rows(path: Path, positions: np.ndarray, frame: str) -> None:
    """Positions sampled in a flight: at the end of the hover (`start`), then of each row's hold."""
    lines = [f"# reported position at the end of the hover and of each row's hold, frame {frame}", "row,x,y,z"]
    labels = ["start"] + [str(j) for j in range(len(positions) - 1)]
    lines += [f"{label},{x:.6f},{y:.6f},{z:.6f}" for label, (x, y, z) in zip(labels, positions)]
    atomic_write(path, "\n".join(lines) + "\n")


def read_rows(path: Path) -> np.ndarray:
    """The positions `_write_rows` wrote. Files of earlier releases have no start sample: their
    row 0 stands in for it (the vehicle had hovered at row 0)."""
    has_start, data = _read_rows_csv(path, columns=4)
    data = data[:, 1:4]
    return data if has_start else np.r_[data[:1], data]


# A run's file is a few thousand rows; anything far larger is not one (and must not fill the memory).
RUN_FILE_LIMIT = 16 * 1024 * 1024  # bytes


def _read_rows_csv(path: Path, columns: int) -> tuple[bool, np.ndarray]:
    """(whether the first row is labelled `start`, the numbers) of a table or rows file: two header
    lines, then one labelled row per line of `columns` finite numbers."""
    fix = "restore it from a copy (fly writes only whole rows of finite numbers)"
    try:
        with open(path, "rb") as handle:
            raw = handle.read(RUN_FILE_LIMIT + 1)
        if len(raw) > RUN_FILE_LIMIT:
            raise RunFileError(f"{path} is over {RUN_FILE_LIMIT // 2**20} MiB: not a file fly wrote; {fix}")
        text = raw.decode("utf-8")
    except OSError as problem:
        raise RunFileError(f"{path}: cannot read: {problem.strerror or problem}") from None
    except UnicodeDecodeError:
        raise RunFileError(f"{path} is not text: {fix}") from None
    rows, has_start = [], False
    for number, line in enumerate(text.splitlines(), start=1):
        if number <= 2 or not line or line.startswith("#"):
            continue
        cells = line.split(",")
        start = not rows and cells[0] == "start"  # the start row's label stands where its time would
        try:
            values = [math.nan if start else float(cells[0])] + [float(cell) for cell in cells[1:]]
        except ValueError:
            values = []
        if len(values) != columns or not all(math.isfinite(v) for v in values[1 if start else 0:]):
            raise RunFileError(f"{path}:{number}: expected {columns} finite numbers, got {line[:60]!r}: {fix}")
        has_start = has_start or start
        rows.append(values)
    if not rows:
        raise RunFileError(f"{path} holds no rows: {fix}")
    return has_start, np.array(rows)


def read_summary(run_dir: Path) -> dict:
    """A run's summary.json, read bounded: OSError, or ValueError if it is not a JSON object of sane size."""
    with open(run_dir / "summary.json", "rb") as handle:
        raw = handle.read(RUN_FILE_LIMIT + 1)
    if len(raw) > RUN_FILE_LIMIT:
        raise ValueError(f"summary.json is over {RUN_FILE_LIMIT // 2**20} MiB")
    summary = json.loads(raw)
    if not isinstance(summary, dict):
        raise ValueError("summary.json is not a JSON object")
    return summary


def _checked_origin(summary: dict) -> dict | None:
    """The take-off origin a run recorded: three finite numbers, or the summary is not one fly wrote."""
    origin = summary.get("origin")
    if origin is None:
        return None
    local = [float(v) for v in origin["local_ned"]]
    if len(local) != 3 or not all(math.isfinite(v) for v in local) or origin["mode"] not in ORIGINS:
        raise ValueError(f"origin {origin!r} is not a mode and three finite numbers")
    return {"mode": origin["mode"], "local_ned": local}


@dataclass
class Session:
    """Learning iterations over one run directory; `resume` rebuilds one from what it holds."""

    mission: Mission
    run_dir: Path
    iterations: int  # learning iterations after the baseline flight: iterations + 1 flights at most
    seeds: dict = field(default_factory=dict)
    vehicle: dict = field(default_factory=dict)
    results: list[dict] = field(default_factory=list)
    stop_reason: str = ""
    criterion_met_at: int | None = None
    # Every flight so far, in the mission frame: table flown, positions sampled (the hover's end,
    # then each row's end), errors.
    tables: list[np.ndarray] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)
    errors: list[np.ndarray] = field(default_factory=list)
    next_table_path: Path | None = None
    pending_table: np.ndarray | None = None  # next_table_path's table, read by `resume`
    model: dict = field(default_factory=dict)
    clips: list[dict] = field(default_factory=list)  # every row a guard clipped (on_violation: clip)
    # The mission frame's origin in the autopilot's local frame ({"mode", "local_ned"}), once known.
    origin: dict | None = None

    @classmethod
    def resume(cls, run_dir: Path, mission: Mission, iterations: int | None) -> "Session":
        """Continue a run: its flights so far become the history, and its last table is flown next."""
        try:
            summary = read_summary(run_dir)
        except (OSError, ValueError) as problem:
            raise RunFileError(f"{run_dir} is not a run directory ({problem}); give the folder 'fly' printed") from None
        try:
            if iterations is None:  # the limit the run was started with, unless told otherwise
                iterations = summary.get("iteration_limit", mission.learning.iterations)
            if not 0 <= int(iterations) <= 100:
                raise ValueError(f"iteration limit {iterations} is outside 0..100")
            session = cls(mission, run_dir, int(iterations), seeds=dict(summary.get("seeds", {})),
                          vehicle=dict(summary.get("vehicle", {})), results=list(summary.get("iterations", [])),
                          criterion_met_at=summary.get("criterion_met_at"), origin=_checked_origin(summary))
            flown = [(int(entry["index"]), run_dir / entry["table"]) for entry in session.results]
        except (AttributeError, KeyError, TypeError, ValueError, OverflowError) as problem:
            raise RunFileError(f"{run_dir / 'summary.json'} is not one fly wrote ({type(problem).__name__}: "
                               f"{problem}); restore it from a copy") from None
        if len(flown) > session.iterations:
            raise RunFileError(f"{run_dir} has flown all {len(flown)} flights of its limit ({session.iterations} "
                               f"learning iterations): give --iterations {len(flown)} or more to fly on")
        rows = len(mission.rows) + 1  # the start, then the timed rows
        for k, table_path in flown:
            _, table = read_table(table_path)
            positions_path = run_dir / "flights" / f"flight_{k:03d}_rows.csv"
            positions = read_rows(positions_path)
            for path, shape in ((table_path, table.shape[0]), (positions_path, positions.shape[0])):
                if shape != rows:
                    raise RunFileError(f"{path} has {shape} rows, the mission {rows} (the start and "
                                       f"{rows - 1} timed rows): restore it from a copy")
            session.tables.append(table)
            session.positions.append(positions)
            session.errors.append(np.c_[mission.rows[:, :3] - positions[1:], np.zeros(len(positions) - 1)])
        try:
            recover_unfinished(run_dir / "flights")
        except OSError as problem:
            raise RunFileError(f"{run_dir / 'flights'}: cannot recover its recordings ({problem})") from None
        tables = sorted((run_dir / "tables").glob("u_*.csv"))
        if len(tables) > len(session.results):  # written, not flown yet: checked now, before anything starts
            session.next_table_path = tables[-1]
            _, pending = read_table(session.next_table_path)
            if len(pending) != rows:
                raise RunFileError(f"{session.next_table_path} has {len(pending)} rows, the mission {rows}: "
                                   f"delete it to learn it again from the flights")
            session._check_before_flight(pending)  # it was written by whoever had the folder
            session.pending_table = pending
        return session

    def fly(self, flight: Flight, progress=lambda info: None) -> None:
        mission = self.mission
        if self.pending_table is not None:
            u, self.pending_table = self.pending_table, None
        elif not self.results:
            u = laws.initial_table(mission.rows)
            self.next_table_path = self.run_dir / "tables" / "u_000.csv"
            write_table(self.next_table_path, mission.times, u, mission.frame)
        else:
            u = self._learn()
            if u is None:  # a guard refused the next table: nothing to fly (the stop reason says why)
                self._write_summary()
                return
        self._write_summary()
        # Everything on the link from here to the landing, take-off and aborts included.
        link_log = unused_path(self.run_dir / "flights" / f"link_from_{len(self.results):03d}.tlog")
        flight.link.start_tlog(link_log)
        try:
            self._fly_and_land(flight, u, progress)
        finally:
            flight.link.stop_tlog(link_log)

    def _fly_and_land(self, flight: Flight, u: np.ndarray, progress) -> None:
        mission = self.mission
        try:
            if self.origin and self.origin.get("mode") == mission.origin:
                flight.origin = np.array(self.origin["local_ned"], dtype=float)  # if it is still flying
            flight.prepare()
            self.origin = {"mode": mission.origin, "local_ned": [round(float(v), 4) for v in flight.origin]}
            self._write_summary()
            for k in range(len(self.results), self.iterations + 1):
                result = self._fly_once(flight, k, u)
                if self._record(k, result, u, progress):
                    break
                u = self._learn()
                if u is None:
                    break
            flight.finish()  # inside: a Ctrl-C while it lands is handled like one in the air
        except FlightAborted as problem:
            self.stop_reason = f"aborted: {problem}"
            self._write_summary()
            flight.abort()
            flight.after_abort(mission.safety.on_abort)
            self._say_what_the_vehicle_did(flight)
            raise
        except ControlTaken as problem:
            self.stop_reason = f"stopped: {problem}"
            self._write_summary()
            flight.release()
            raise
        except BaseException as problem:
            interrupted = isinstance(problem, KeyboardInterrupt)
            reason = "interrupted (Ctrl-C or SIGTERM)" if interrupted else str(problem) or type(problem).__name__
            if interrupted and self.stop_reason:  # while it landed after the last flight
                self.stop_reason += f"; {reason} while landing"
            self.stop_reason = self.stop_reason or f"stopped: {reason}"
            self._write_summary()
            flight.abort()
            if interrupted and mission.safety.on_interrupt == "land":
                flight.land_now()
            self._say_what_the_vehicle_did(flight)
            raise
        finally:
            self._write_summary()

    def _say_what_the_vehicle_did(self, flight: Flight) -> None:
        """The stop reason ends with what the link saw the vehicle do, not with what was planned."""
        if flight.left_vehicle:
            self.stop_reason += f"; {flight.left_vehicle}"
        self._write_summary()

    def _record(self, k: int, result: FlightResult, table: np.ndarray, progress) -> bool:
        """Keep flight k; True when the session should stop after it."""
        mission = self.mission
        start = result.row_positions[:1] if result.start_position is None else result.start_position[None, :]
        positions = positions_from_ned(np.r_[start, result.row_positions], mission.frame)
        _write_rows(self.run_dir / "flights" / f"flight_{k:03d}_rows.csv", positions, mission.frame)
        self.tables.append(table)
        self.positions.append(positions)
        self.errors.append(np.c_[positions_from_ned(result.errors, mission.frame), np.zeros(len(positions) - 1)])
        self.results.append({
            "index": k, "mse": result.mse, "rms_continuous": result.rms_continuous, "t0": result.t0,
            "waypoint_rate": result.rate, "table": str(self.next_table_path.relative_to(self.run_dir)),
            "flight": f"flights/flight_{k:03d}.mcap", "tlog": f"flights/flight_{k:03d}.tlog",
            "rows": f"flights/flight_{k:03d}_rows.csv", "skipped_rows": result.skipped_rows,
            "hover_noise": result.hover_noise})
        self.next_table_path = None
        progress({"phase": "iteration", "index": k, "mse": result.mse, "rms_continuous": result.rms_continuous,
                  "noise_floor": self.noise_floor})
        learning = mission.learning
        if result.mse <= learning.stop_mse and self.criterion_met_at is None:
            self.criterion_met_at = k
            if learning.stop_on_criterion:
                self.stop_reason = (f"criterion: MSE {format_mse(result.mse)} m^2 <= stop_mse {learning.stop_mse} "
                                    f"at iteration {k}")
                return True
        mse = [r["mse"] for r in self.results]
        learning_something = any(g > 0 for g in learning.gain)  # with Γ = 0 the spread is only noise
        # A rise counts when it is more than one flight's noise could make it: at the noise floor
        # the MSE of 43 rows wanders by about 10 % from flight to flight.
        # On a noisy vehicle one flight's MSE moves by about its noise floor: a rise must exceed that too.
        floor = (self.noise_floor or {}).get("flights") or 0.0
        rose = [later - earlier > max((DIVERGENCE_RISE - 1) * earlier, floor)
                for earlier, later in zip(mse[-3:-1], mse[-2:])]
        if learning_something and len(mse) >= 3 and all(rose):
            self.stop_reason = (f"diverging: MSE rose two iterations in a row ({mse[-3]:.2e} -> {mse[-2]:.2e} -> "
                                f"{mse[-1]:.2e} m^2); best table is iteration {self._best()['index']}")
            return True
        if k >= self.iterations:
            met = "" if self.criterion_met_at is None else (
                f"; criterion {learning.stop_mse} met since iteration {self.criterion_met_at}")
            self.stop_reason = f"iteration limit: {self.iterations} learning iterations flown{met}"
            return True
        return False

    def _learn(self) -> np.ndarray | None:
        """Write u_{k+1} from every flight so far; None (and the reason) if a guard refuses it."""
        mission = self.mission
        u, self.model = laws.create(mission.learning.law, mission.learning.options).next_table(
            self.tables, self.positions, self.errors, mission.learning.gain, mission.rows)
        k = len(self.results)
        reference = laws.initial_table(mission.rows)  # the start's own reference is the first row
        broken = guards.violations(u, reference, mission.safety, mission.timing.waypoint_rate)
        if broken and mission.safety.on_violation == "clip":
            try:
                u, broken = guards.clip(u, reference, mission.safety, mission.timing.waypoint_rate)
                self.clips += [{"table": f"u_{k:03d}", **v.as_dict()} for v in broken]
                broken = []
            except ValueError:
                pass
        if broken:
            first = broken[0]
            self.stop_reason = (f"{first.limit}: table u_{k:03d} refused, {first.describe()}; "
                                f"best table is iteration {self._best()['index']}")
            return None
        self.next_table_path = self.run_dir / "tables" / f"u_{k:03d}.csv"
        write_table(self.next_table_path, mission.times, u, mission.frame)
        self._write_summary()
        return u

    @property
    def noise_floor(self) -> dict | None:
        """The MSE no table can remove on this vehicle, bracketed: from below by the hover before
        each flight (a hover is calmer than a flight), from above by the two most alike
        consecutive flights (laws.noise_floor_from_flights)."""
        hover = [r["hover_noise"] for r in self.results if r.get("hover_noise")]
        flights = laws.noise_floor_from_flights(self.tables, self.positions)
        if not hover and flights is None:
            return None
        return {"hover": float(np.mean(hover)) if hover else None, "flights": flights}

    def _best(self) -> dict:
        return min(self.results, key=lambda r: r["mse"])

    def _check_before_flight(self, u: np.ndarray) -> None:
        """Every table, wherever it came from (learned, resumed, edited by hand), meets the mission's
        guards right before it flies; a table that does not is refused, never clipped here."""
        mission = self.mission
        broken = guards.violations(u, laws.initial_table(mission.rows), mission.safety, mission.timing.waypoint_rate)
        if broken:
            name = self.next_table_path.relative_to(self.run_dir)
            self.stop_reason = (f"{broken[0].limit}: table {name} refused before it flew, {broken[0].describe()}"
                                + (f" (and {len(broken) - 1} more)" if len(broken) > 1 else ""))
            self._write_summary()
            raise UnsafeTableError(f"{self.stop_reason}: it breaks this mission's safety limits; delete it to learn it "
                               f"again from the flights, or fix it")

    def _fly_once(self, flight: Flight, k: int, u_mission: np.ndarray) -> FlightResult:
        self._check_before_flight(u_mission)
        mcap, tlog = (self.run_dir / "flights" / f"flight_{k:03d}{ext}" for ext in (".mcap", ".tlog"))
        for left in (mcap, tlog):  # by an attempt at flight k that never finished: kept, set aside
            if left.exists():
                aside = unused_path(left.with_name(f"{left.stem}.unfinished{left.suffix}"))
                left.rename(aside)
                if left == mcap and recovered_path(mcap).exists():
                    recovered_path(mcap).rename(recovered_path(aside))
        recover_unfinished(mcap.parent)
        recorder = FlightRecorder(mcap)
        flight.link.start_tlog(tlog)
        try:
            return flight.repetition(k, to_ned(u_mission, self.mission.frame), recorder)
        finally:
            flight.link.stop_tlog(tlog)
            recorder.close(flight.link.clock.now())

    def _write_summary(self) -> None:
        best = self._best() if self.results else None
        summary = {
            "mission": self.mission.name,
            "mission_file": "mission.yaml",
            "law": self.mission.learning.law,
            "gain": list(self.mission.learning.gain),
            "stop_mse": self.mission.learning.stop_mse,
            "iteration_limit": self.iterations,
            "iterations": self.results,
            "stop_reason": self.stop_reason or "running",
            "criterion_met_at": self.criterion_met_at,
            "best_iteration": best["index"] if best else None,
            "best_table": best["table"] if best else None,
            "noise_floor": self.noise_floor,
            "origin": self.origin,
            "model": self.model,
            "clips": self.clips,
            "seeds": self.seeds,
            "vehicle": self.vehicle,
            "versions": {"ilc-companion": __version__, "python": platform.python_version(),
                         "numpy": np.__version__},
        }
        atomic_write(self.run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
