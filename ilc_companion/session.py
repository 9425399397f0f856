"""The learning session: table u_k -> plant -> positions y_k -> loop -> u_{k+1} -> plant, until the
loop says stop. It joins the three parts and owns none of their knowledge: the learning loop
(learning.py: law, guards, stop rules), the plant (plant.py: what flies a table) and the run
directory (run_directory.py: every file). `fly`, the benchmarks and the tests all drive this one.
"""

from __future__ import annotations

import platform
from dataclasses import replace
from pathlib import Path

import numpy as np

from . import __version__, laws
from .errors import BadInput, CompanionError
from .learning import FlownTable, LearningLoop, Stop, StopReason, yaw_rms
from .missions import Mission, load_mission
from .plant import ControlTaken, FlightAborted, FlightFiles, Plant, VehicleDisarmed
from .run_directory import IterationRecord, RunDirectory, RunFileError, Summary, read_table, read_table_file


class SessionError(CompanionError):
    pass


class UnsafeTableError(SessionError):
    """A table about to fly breaks the mission's guards."""


class GivenTableError(BadInput):
    """A table given to fly (`fly --table`) that does not fit the mission or breaks its guards."""


def given_table(path: Path, mission: Mission) -> np.ndarray:
    """The table in `path` (one a run wrote: tables/u_K.csv, of this release or an earlier one),
    checked against `mission` before anything starts: its frame, rows, sample times, finite
    values and every guard a learned table meets; GivenTableError naming the problem and the fix."""
    given = f"--table {path}"
    try:
        with open(path, "rb") as handle:
            first = handle.readline(200).decode("utf-8", errors="replace").strip().lstrip("\ufeff")
    except OSError as problem:
        raise GivenTableError(f"{given}: cannot read it ({problem.strerror or problem}); give a table a run "
                              f"wrote (RUN/tables/u_K.csv)") from None
    if first.replace(" ", "").startswith("t,x,y,z"):
        raise GivenTableError(f"{given} is a reference path (t,x,y,z), not a waypoint table a run wrote: fly it as "
                              f"the mission, --mission {path}")
    try:
        times, table, frame = read_table_file(path)
    except RunFileError as problem:
        raise GivenTableError(f"{given}: {str(problem).split(': restore it', 1)[0]}: give a table a run wrote, "
                              f"whole (RUN/tables/u_K.csv)") from None
    name = mission.name
    if frame != mission.frame:
        said = f"in the {frame} frame" if frame else "in no frame it names"
        raise GivenTableError(f"{given}: its rows are {said}, the mission {name}'s in {mission.frame}: fly it with "
                              f"the mission it was learned for, or convert it")
    rows = len(mission.rows) + 1
    if len(table) != rows:
        raise GivenTableError(f"{given} has {len(table)} rows (its start and {len(table) - 1} timed rows), the "
                              f"mission {name} {rows}: a table flies with the mission it was learned for")
    off = np.flatnonzero(np.abs(times - mission.times) > 1e-5 * np.maximum(1.0, np.abs(mission.times)))
    if off.size:
        j = int(off[0])
        raise GivenTableError(f"{given}: its row {j} is at t = {times[j]:g} s, the mission {name}'s at "
                              f"{mission.times[j]:g} s: a table flies with the mission it was learned for")
    broken = LearningLoop(mission, 0).violations(table)
    if broken:
        more = f" (and {len(broken) - 1} more)" if len(broken) > 1 else ""
        raise GivenTableError(f"{given}: {broken[0].limit}: {broken[0].describe()}{more}: it breaks the mission "
                              f"{name}'s safety limits, so it does not fly (a limit of the mission: --set safety.KEY)")
    return table


FLOWN_TO_ITS_END = (Stop.CRITERION, Stop.DIVERGING, Stop.ITERATION_LIMIT, Stop.TABLE_REFUSED)


class Session:
    """Learning iterations over one run directory; `resume` rebuilds one from what it holds."""

    def __init__(self, mission: Mission, run: RunDirectory, iterations: int, seeds: dict | None = None,
                 vehicle: dict | None = None, first_table: np.ndarray | None = None, table_from: str | None = None):
        """`first_table`: flown first instead of the reference (fly --table, checked by given_table),
        `table_from` the file it came from, recorded with its flight."""
        self.mission = mission
        self.run = run
        self.loop = LearningLoop(mission, iterations)  # iterations: learning iterations after the baseline
        self.seeds = dict(seeds or {})
        self.vehicle = dict(vehicle or {})
        self.records: list[IterationRecord] = []
        self.stop: StopReason | None = None
        self.next_table_path = None  # the table about to fly, once written
        self.pending_table: np.ndarray | None = None  # next_table_path's table, read by `resume`
        # The mission frame's origin in the autopilot's local frame ({"mode", "local_ned"}), once known.
        self.origin: dict | None = None
        self.next_table_learned_by: dict | None = None  # next_table_path's law, gain and options
        try:
            self.mission_digest = run.mission_digest(mission)
        except OSError as problem:
            raise RunFileError(f"{run.path / 'mission.yaml'}: cannot read it ({problem.strerror or problem}); "
                               f"restore it from a copy of this run") from None
        self.kept: dict = {}  # keys of a resumed run's summary this release does not write: kept
        self.first_table = first_table
        self.table_from = table_from

    @property
    def learned_by(self) -> dict:
        """The law, gain and options this session learns tables by (a flight's entry says its own):
        every option the law flies with, its defaults included, as a release may change those."""
        learning = self.mission.learning
        return {"law": learning.law, "gain": list(learning.gain), "options": self.loop.law.as_options()}

    @property
    def iterations(self) -> int:
        return self.loop.iteration_limit

    @property
    def run_dir(self):
        return self.run.path

    @property
    def stop_reason(self) -> str:
        return str(self.stop) if self.stop else ""

    @property
    def flown_to_its_end(self) -> bool:
        """The loop stopped on its own (criterion, limit, divergence, a refused table): no flight
        is left to resume, whatever happened while the vehicle landed after it."""
        return self.stop is not None and self.stop.kind in FLOWN_TO_ITS_END

    @property
    def results(self) -> list[dict]:
        return [record.to_json() for record in self.records]

    @property
    def noise_floor(self) -> dict | None:
        return self.loop.noise_floor

    @classmethod
    def resume(cls, run: RunDirectory | Path, mission: Mission, iterations: int | None) -> "Session":
        """Continue a run: its flights so far become the history, and its last table is flown next."""
        run = run if isinstance(run, RunDirectory) else RunDirectory(run)
        on_disk = run.read_flights(mission)
        summary = on_disk.summary
        if iterations is None:  # the limit the run was started with, unless told otherwise
            iterations = summary.iteration_limit if summary.iteration_limit is not None else \
                mission.learning.iterations
            if not 0 <= iterations <= 100:
                raise RunFileError(f"{run.path / 'summary.json'} is not one fly wrote (iteration limit {iterations} "
                                   f"is outside 0..100); restore it from a copy")
        session = cls(mission, run, int(iterations), seeds=dict(summary.seeds), vehicle=dict(summary.vehicle))
        session.loop.criterion_met_at = summary.criterion_met_at
        session.origin = on_disk.origin
        session.kept = summary.others
        if len(on_disk.records) > session.iterations:
            raise RunFileError(f"{run.path} has flown all {len(on_disk.records)} flights of its limit "
                               f"({session.iterations} learning iterations): give --iterations "
                               f"{len(on_disk.records)} or more to fly on")
        for record, (table, positions) in zip(on_disk.records, on_disk.flights):
            session.loop.add_flight(table, positions, record.hover_noise)
        # What an earlier release said of the whole run is what it knew of each flight: written into
        # each entry now, before this session's law and plant take the run's own keys.
        recorded = _learned_by_as_recorded(summary, run)
        for record in on_disk.records:
            if record.law is None:
                record.law, record.gain, record.options = recorded["law"], recorded["gain"], recorded["options"]
            if record.vehicle is None:
                record.vehicle, record.seeds = summary.vehicle or None, summary.seeds or None
        session.records = on_disk.records
        try:
            run.recover()
        except OSError as problem:
            raise RunFileError(f"{run.path / 'flights'}: cannot recover its recordings ({problem})") from None
        if on_disk.pending:  # written, not flown yet: checked now, before anything starts
            session.next_table_path = on_disk.pending
            _, pending = read_table(on_disk.pending)
            if len(pending) != len(mission.rows) + 1:
                raise RunFileError(f"{on_disk.pending} has {len(pending)} rows, the mission {len(mission.rows) + 1}: "
                                   f"delete it to learn it again from the flights")
            session._check_before_flight(pending)  # it was written by whoever had the folder
            session.pending_table = pending
            written = summary.next_table
            learned = written if isinstance(written, dict) and written.get("table") == run.relative(on_disk.pending) \
                else recorded  # an earlier release: the law the run had when it wrote the table
            session.next_table_learned_by = {key: learned.get(key) for key in ("law", "gain", "options")}
            if isinstance(learned.get("table_from"), str):  # fly --table's, interrupted before it flew
                session.next_table_learned_by["table_from"] = learned["table_from"]
        return session

    # -- flying --------------------------------------------------------------------------------
    def fly(self, plant: Plant, progress=lambda info: None) -> None:
        """Fly until the loop says stop; the summary says why at every step, also when it fails."""
        if self.pending_table is not None:
            u, self.pending_table = self.pending_table, None
        elif not self.records:  # the reference, or the table given instead (copied: the run holds what flew)
            u = self.loop.first_table() if self.first_table is None else np.asarray(self.first_table, dtype=float)
            self.next_table_path = self.run.write_table(0, self.mission, u)
            self.next_table_learned_by = {**self.learned_by, **({"table_from": self.table_from} if self.table_from
                                                                  else {})}
        else:
            u = self._learn()
            if u is None:  # a guard refused the next table: nothing to fly (the stop reason says why)
                self._write_summary()
                return
        self._write_summary()
        # Everything the plant exchanges from here to the landing, take-off and aborts included.
        with plant.session_log(self.run.session_log(len(self.records))):
            self._fly_and_land(plant, u, progress)

    def _fly_and_land(self, plant: Plant, u: np.ndarray, progress) -> None:
        mission = self.mission
        try:
            recorded = None
            if self.origin and self.origin.get("mode") == mission.origin:
                recorded = np.array(self.origin["local_ned"], dtype=float)  # if it is still flying
            origin = plant.prepare(recorded)
            if origin is not None:
                self.origin = {"mode": mission.origin, "local_ned": [round(float(v), 4) for v in origin]}
            self._write_summary()
            while True:
                k = len(self.records)
                self._check_before_flight(u)
                files = replace(self.run.new_flight_files(k), about=self._about_flight(k))
                flown = plant.fly(k, u, files, speed=self.loop.speed(k))
                if self._record(k, u, flown, files, progress):
                    break
                u = self._learn()
                if u is None:
                    break
            plant.finish()  # inside: a Ctrl-C while it lands is handled like one in the air
        except FlightAborted as problem:
            self._stopped(StopReason(Stop.ABORTED, f"aborted: {problem}"))
            plant.abort(mission.safety.on_abort)
            self._say_what_the_vehicle_did(plant)
            raise
        except ControlTaken as problem:
            kind = Stop.DISARMED if isinstance(problem, VehicleDisarmed) else Stop.CONTROL_TAKEN
            self._stopped(StopReason(kind, f"stopped: {problem}"))
            plant.hand_over()
            raise
        except BaseException as problem:
            interrupted = isinstance(problem, KeyboardInterrupt)
            reason = "interrupted (Ctrl-C or SIGTERM)" if interrupted else str(problem) or type(problem).__name__
            if interrupted and self.stop:  # while it landed after the last flight
                self.stop = self.stop.then(f"{reason} while landing")
            elif not self.stop:
                self.stop = StopReason(Stop.INTERRUPTED if interrupted else Stop.FAILED, f"stopped: {reason}")
            self._write_summary()
            plant.interrupted(land=interrupted and mission.safety.on_interrupt == "land")
            self._say_what_the_vehicle_did(plant)
            raise
        finally:
            self._write_summary()

    def attach_vehicle_log(self, path: str, first: int) -> None:
        """The vehicle's own log (`path`, relative to the run) covers the flights from record `first` on."""
        for record in self.records[first:]:
            record.vehicle_log = path
        self._write_summary()

    def _stopped(self, reason: StopReason) -> None:
        self.stop = reason
        self._write_summary()

    def _say_what_the_vehicle_did(self, plant: Plant) -> None:
        """The stop reason ends with what the plant saw the vehicle do, not with what was planned."""
        if plant.left_vehicle:
            self.stop = self.stop.then(plant.left_vehicle)
        self._write_summary()

    def _about_flight(self, k: int) -> dict:
        """What flight k's recording says of itself (its Metadata record)."""
        learned_by = self.next_table_learned_by or self.learned_by
        return {"mission": self.mission.name, "mission_digest": self.mission_digest, "iteration": k,
                "table": self.run.relative(self.next_table_path) if self.next_table_path else None,
                "law": learned_by["law"], "gain": learned_by["gain"], "options": learned_by["options"],
                "speed": self.loop.speed(k), "origin": self.origin, "vehicle": self.vehicle, "seeds": self.seeds}

    def _record(self, k: int, table: np.ndarray, flown: FlownTable, files: FlightFiles, progress) -> bool:
        """Keep flight k; True when the session should stop after it."""
        loop = self.loop
        mse = loop.add_flight(table, flown.samples, flown.hover_noise)
        rows = self.run.write_rows(k, flown.samples, self.mission.frame)
        heading = yaw_rms(self.mission.rows, flown.samples)  # rad, None if the plant measured no yaw
        # Files left by an earlier attempt were set aside before it flew: what exists, it wrote.
        written = {path: self.run.relative(path) if path.exists() else None
                   for path in (files.recording, files.link_log)}
        learned_by = self.next_table_learned_by or self.learned_by
        self.records.append(IterationRecord(
            index=k, mse=mse, rms_continuous=flown.rms_continuous, max_error=flown.max_error, lag_s=flown.lag,
            t0=flown.t0,
            waypoint_rate=self.mission.timing.waypoint_rate * loop.speed(k), speed=loop.speed(k),
            table=self.run.relative(self.next_table_path),
            flight=written[files.recording], tlog=written[files.link_log],
            rows=self.run.relative(rows), skipped_rows=flown.skipped_rows, hover_noise=flown.hover_noise,
            yaw_rms_deg=None if heading is None else float(np.degrees(heading)),
            **learned_by, vehicle=dict(self.vehicle), seeds=dict(self.seeds)))
        self.next_table_path = self.next_table_learned_by = None
        progress({"phase": "iteration", "index": k, "mse": mse, "rms_continuous": flown.rms_continuous,
                  "max_error": flown.max_error, "lag_s": flown.lag, "yaw_rms_deg": self.records[-1].yaw_rms_deg,
                  "speed": loop.speed(k), "noise_floor": loop.noise_floor})
        self.stop = loop.stop_after_flight()
        return self.stop is not None

    def _learn(self) -> np.ndarray | None:
        """Write u_{k+1} from every flight so far; None (and the reason) if a guard refuses it."""
        u = self.loop.next_table()
        if isinstance(u, StopReason):
            self.stop = u
            return None
        self.next_table_path = self.run.write_table(self.loop.flights, self.mission, u)
        self.next_table_learned_by = self.learned_by
        self._write_summary()
        return u

    def _check_before_flight(self, u: np.ndarray) -> None:
        """Every table, wherever it came from (learned, resumed, edited by hand), meets the mission's
        guards right before it flies; a table that does not is refused, never clipped here."""
        broken = self.loop.violations(u)
        if broken:
            name = self.run.relative(self.next_table_path)
            self.stop = StopReason(Stop.UNSAFE_TABLE, f"{broken[0].limit}: table {name} refused before it flew, "
                                   f"{broken[0].describe()}" + (f" (and {len(broken) - 1} more)" if len(broken) > 1
                                                                else ""))
            self._write_summary()
            raise UnsafeTableError(f"{self.stop}: it breaks this mission's safety limits; delete it to learn it "
                                   f"again from the flights, or fix it")

    def _write_summary(self) -> None:
        loop, best = self.loop, self.loop.best_iteration
        next_table = None
        if self.next_table_path is not None:  # written, not flown yet: what learned it, for a resume
            next_table = {"table": self.run.relative(self.next_table_path), **(self.next_table_learned_by or {})}
        summary = Summary(
            mission=self.mission.name,
            mission_digest=self.mission_digest,
            **self.learned_by,
            stop_mse=self.mission.learning.stop_mse,
            iteration_limit=self.iterations,
            iterations=self.records,
            stop_reason=self.stop_reason or "running",
            stop=self.stop.kind.value if self.stop else None,
            criterion_met_at=loop.criterion_met_at,
            best_iteration=self.records[best].index if best is not None else None,
            best_table=self.records[best].table if best is not None else None,
            noise_floor=loop.noise_floor,
            origin=self.origin,
            model=loop.model,
            clips=loop.clips,
            next_table=next_table,
            seeds=self.seeds,
            vehicle=self.vehicle,
            versions={"ilc-companion": __version__, "python": platform.python_version(), "numpy": np.__version__},
            others=self.kept,
        )
        self.run.write_summary(summary)


def _learned_by_as_recorded(summary: Summary, run: RunDirectory) -> dict:
    """The law, gain and options a run's own keys say its latest tables were learned by. Releases
    that recorded no options flew the law with those its mission.yaml gives it (`fly --law`)."""
    law, gain, options = summary.law, summary.gain, summary.options
    if options is None and law is not None:
        try:
            learning = load_mission(str(run.path / "mission.yaml")).with_law(law).learning
            options = laws.create(learning.law, learning.options).as_options()
        except (CompanionError, OSError, ValueError):  # unknown then: the entries say so (None)
            options = None
    return {"law": law, "gain": gain, "options": options}
