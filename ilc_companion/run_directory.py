"""A run directory: every path and file format of one learning run, written as it goes and read
back by `fly --resume` and `report`. Nothing here knows how a table was learned or flown.

    mission.yaml             copy of the mission flown
    tables/u_000.csv ...     every waypoint table, never overwritten: a plain CSV (pandas.read_csv reads
                             it as is), header row,t,x,y,z,yaw_deg,frame; row 0 is the start (its `row`
                             reads `start`, its t is empty: where the vehicle hovers still first), then
                             one row per sample time (`row` 0, 1, ...), in the mission frame the `frame`
                             column names, yaw in degrees. Earlier releases wrote a comment line first
                             and the start's label in the t column: those still read.
    flights/flight_000.mcap  one MCAP recording per flight
    flights/flight_000.tlog  one MAVLink log per flight
    flights/flight_000_rows.csv  the positions and the yaw (degrees; earlier releases: none) sampled at
                             the end of the hover (row `start`), then of each row: plain CSV too,
                             header row,x,y,z[,yaw_deg],frame (earlier releases: a comment line first)
    flights/link_from_000.tlog  the whole link of one `fly` (take-off, aborts, landing), from flight 000
    flights/flight_000-005.ulg  the vehicle's own log of the flights one `fly` flew (fly --fetch-ulog; .bin
                             from ArduPilot), downloaded after it landed
    flights/*.unfinished.*   recordings of a flight that did not finish, set aside when it is flown again
    flights/*.recovered.mcap a complete, indexed copy of a recording cut short by a kill (--resume, report)
    summary.json             per flight: MSE, the files it wrote, the law that learned its table and the
                             plant that flew it; the stop reason, seeds, versions, and the digest of the
                             mission it belongs to (rewritten atomically; `Summary` is its record)
    .lock                    held (an OS lock) by the one `fly` that owns the folder, with its PID
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import math
import os
import re
import shutil
import stat
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import CompanionError
from .missions import Mission
from .plant import FlightFiles
from .recorder import recover_unfinished, recovered_path


class RunDirectoryError(CompanionError):
    pass


class RunFileError(RunDirectoryError):
    """A file of a run directory that cannot be read as one fly wrote: bad input."""


class RunDirectoryBusy(RunDirectoryError):
    pass


TABLE_COLUMNS = ("row", "t", "x", "y", "z", "yaw_deg", "frame")
ROWS_COLUMNS = ("row", "x", "y", "z")  # then yaw_deg when the flown yaw was measured, then frame
START = "start"  # the `row` of a table's (and a rows file's) first line: the hover before the stream


def atomic_write(path: Path, text: str) -> None:
    """Write, fsync, rename: a crash leaves the old file or the new one, never half of one."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def write_table(path: Path, times: np.ndarray, table: np.ndarray, frame: str) -> None:
    """A table (the start, then one row per sample time) as plain CSV: row 0 is the start (`row`
    start, no t), then rows 0, 1, ... with their sample times; yaw in degrees; the frame in each line."""
    lines = [",".join(TABLE_COLUMNS)]
    labels = [START] + [str(j) for j in range(len(times))]
    for label, t, (x, y, z, yaw) in zip(labels, [""] + [f"{t:.6g}" for t in times], table):
        lines.append(f"{label},{t},{x:.6f},{y:.6f},{z:.6f},{np.degrees(yaw):.4f},{frame}")
    if path.exists():
        raise FileExistsError(f"{path} exists: tables are never overwritten")
    atomic_write(path, "\n".join(lines) + "\n")


def unused_path(path: Path) -> Path:
    """`path`, or the first of name.2.ext, name.3.ext, ... that does not exist yet."""
    candidate, n = path, 1
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.stem}.{n}{path.suffix}")
    return candidate


def read_table(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(sample times, table with its start row) of a table file. Tables of earlier releases have
    no start row: their vehicle hovered at the first timed row, which becomes the start."""
    times, table, _ = read_table_file(path)
    return times, table


def read_table_file(path: Path) -> tuple[np.ndarray, np.ndarray, str | None]:
    """(sample times, table with its start row, its frame) of a table file, of this release or
    an earlier one; the frame is None where a file of an early release did not say it."""
    text = _run_file_text(path)
    if text.startswith("#"):  # earlier releases: a comment line naming the frame, the start's label as its t
        has_start, data = _read_commented_csv(path, text, columns=5)
        match = re.match(r"#[^\n]*\bframe (\w+)", text)
        frame = match.group(1) if match else None
        data[:, 4] = np.radians(data[:, 4])
        times = data[1:, 0] if has_start else data[:, 0]
        table = data[:, 1:5]
        return times, table if has_start else np.r_[table[:1], table], frame
    frame, data = _read_plain_csv(path, text, (TABLE_COLUMNS,))
    table = data[:, 2:6]
    table[:, 3] = np.radians(table[:, 3])
    return data[1:, 1], table, frame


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
        raise RunDirectoryError(f"{run_dir}: cannot take ownership ({problem.strerror or problem}); remove "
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


# A run directory's name: MISSION-LAW[-TAGS]-YYYYmmdd-HHMMSS[-n], TAGS what the command line changed
# (fly's run_tags), cut to fit a file name's 255 bytes with room to spare.
NAME_BYTES = 240
TAGS_BYTES = 64  # at most, of the tags: a name stays readable in a listing; longer ones end in a digest


def tag_text(text: str) -> str:
    """`text` as a piece of a file name: letters, digits and . + - kept; the rest one _ each run."""
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", text).strip("_")


def run_name(mission: str, law: str, tags: tuple[str, ...], stamp: str) -> str:
    """MISSION-LAW[-TAGS]-STAMP, at most NAME_BYTES bytes: tags that do not fit are cut, ending in
    ~ and 8 hex digits of their digest, so two runs that differ in a long tag still differ by name."""
    joined = "-".join(tag for tag in (tag_text(t) for t in tags) if tag)
    room = min(TAGS_BYTES, NAME_BYTES - len(f"{mission}-{law}--{stamp}-99".encode("utf-8")))
    if len(joined) > room:
        digest = hashlib.sha256(joined.encode("utf-8")).hexdigest()[:8]
        joined = joined[:max(0, room - 9)].rstrip("-_") + "~" + digest if room >= 9 else ""
    return "-".join(part for part in (mission, law, joined, stamp) if part)


def _new_run_directory(out: Path, mission: Mission, tags: tuple[str, ...] = ()) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    name = run_name(mission.name, mission.learning.law, tags, stamp)
    for suffix in [""] + [f"-{i}" for i in range(1, 100)]:
        run = out / f"{name}{suffix}"
        try:
            run.mkdir(parents=True)
            break
        except FileExistsError:
            continue
    (run / "tables").mkdir()
    (run / "flights").mkdir()
    if mission.text:  # the mission as flown: keys set on the command line (or by a sweep) applied, or a CSV's
        atomic_write(run / "mission.yaml", mission.text)
    else:
        shutil.copyfile(mission.source, run / "mission.yaml")
    table = _table_brought_along(mission)
    if table:  # the copy must fly (resume) and report on its own
        (run / table).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(mission.source.parent / table, run / table)
    return run


def _table_brought_along(mission: Mission) -> Path | None:
    """The CSV table a mission names that its run directory holds a copy of (one beside the mission)."""
    if not mission.generator.startswith("csv:"):
        return None
    table = Path(mission.generator[4:])
    return None if table.is_absolute() or ".." in table.parts else table


def _write_rows(path: Path, samples: np.ndarray, frame: str) -> None:
    """Samples of a flight (x, y, z and, if measured, yaw in radians) as plain CSV: at the end of
    the hover (`row` start), then of each row's hold. A yaw not measured (NaN) is left out: the
    file then has no yaw_deg column, as in earlier releases."""
    samples = np.asarray(samples, dtype=float)
    with_yaw = samples.shape[1] > 3 and bool(np.all(np.isfinite(samples[:, 3])))
    lines = [",".join(ROWS_COLUMNS + (("yaw_deg",) if with_yaw else ()) + ("frame",))]
    labels = [START] + [str(j) for j in range(len(samples) - 1)]
    for label, sample in zip(labels, samples):
        x, y, z = sample[:3]
        lines.append(f"{label},{x:.6f},{y:.6f},{z:.6f}" + (f",{np.degrees(sample[3]):.4f}" if with_yaw else "")
                     + f",{frame}")
    atomic_write(path, "\n".join(lines) + "\n")


def read_rows(path: Path) -> np.ndarray:
    """The samples `_write_rows` wrote, (N + 1, 4): x, y, z and yaw in radians, NaN where the file
    has no yaw (earlier releases: their yaw error counts as not measured). Files of still earlier
    releases have no start sample: their row 0 stands in for it (the vehicle had hovered at row 0)."""
    text = _run_file_text(path)
    if text.startswith("#"):  # earlier releases: a comment line first
        has_start, data = _read_commented_csv(path, text, columns=(4, 5))
        samples = np.c_[data[:, 1:4], np.radians(data[:, 4]) if data.shape[1] > 4 else np.full(len(data), np.nan)]
        return samples if has_start else np.r_[samples[:1], samples]
    _, data = _read_plain_csv(path, text, (ROWS_COLUMNS + ("frame",), ROWS_COLUMNS + ("yaw_deg", "frame")))
    return np.c_[data[:, 1:4], np.radians(data[:, 4]) if data.shape[1] > 4 else np.full(len(data), np.nan)]


# A run's file is a few thousand rows; anything far larger is not one (and must not fill the memory).
RUN_FILE_LIMIT = 16 * 1024 * 1024  # bytes


_FIX = "restore it from a copy (fly writes only whole rows of finite numbers)"


def _run_file_text(path: Path) -> str:
    """A run's CSV file as text, read bounded; RunFileError naming the fix."""
    try:
        with open(path, "rb") as handle:
            raw = handle.read(RUN_FILE_LIMIT + 1)
        if len(raw) > RUN_FILE_LIMIT:
            raise RunFileError(f"{path} is over {RUN_FILE_LIMIT // 2**20} MiB: not a file fly wrote; {_FIX}")
        return raw.decode("utf-8")
    except OSError as problem:
        raise RunFileError(f"{path}: cannot read: {problem.strerror or problem}") from None
    except UnicodeDecodeError:
        raise RunFileError(f"{path} is not text: {_FIX}") from None


def _read_plain_csv(path: Path, text: str, headers: tuple[tuple[str, ...], ...]) -> tuple[str, np.ndarray]:
    """(the frame, the numbers) of a table or rows file of this release: one of `headers`, then the
    start (`row` start, its t empty: NaN), then rows 0, 1, ... of finite numbers, all in one frame.
    The `row` column reads as its number (the start's as NaN); the frame column is left out."""
    from .frames import FRAMES

    lines = text.splitlines()
    header = tuple(lines[0].split(",")) if lines else ()
    if header not in headers:
        raise RunFileError(f"{path}:1: the header is not {' or '.join(','.join(h) for h in headers)}, got "
                           f"{lines[0][:60] if lines else ''!r}: not a table fly wrote; {_FIX}")
    rows, frame = [], None
    for number, line in enumerate(lines[1:], start=2):
        if not line:
            continue
        cells = line.split(",")
        label = START if not rows else str(len(rows) - 1)
        values = []
        if len(cells) == len(header) and cells[0] == label and (frame is None or cells[-1] == frame):
            try:
                values = [math.nan if not rows else float(len(rows) - 1)] + [
                    math.nan if not rows and cell == "" and name == "t" else float(cell)
                    for name, cell in zip(header[1:-1], cells[1:-1])]
            except ValueError:
                values = []
        if not values or not all(math.isfinite(v) for v in values[1 if rows else 2 if "t" in header else 1:]):
            raise RunFileError(f"{path}:{number}: expected row {label}: {len(header) - 2} finite numbers and the "
                               f"frame{' ' + frame if frame else ''}, got {line[:60]!r}: {_FIX}")
        if frame is None:
            frame = cells[-1]
            if frame not in FRAMES:
                raise RunFileError(f"{path}:{number}: the frame {frame[:20]!r} is not one of {', '.join(FRAMES)}: "
                                   f"{_FIX}")
        rows.append(values)
    if len(rows) < 2:
        raise RunFileError(f"{path} holds no timed rows: {_FIX}")
    return frame, np.array(rows)


def _read_commented_csv(path: Path, text: str, columns: int | tuple[int, ...]) -> tuple[bool, np.ndarray]:
    """(whether the first row is labelled `start`, the numbers) of a table or rows file of an
    earlier release: a comment line and a header, then one labelled row per line of `columns`
    finite numbers (one of them, the same on every line, where several are allowed)."""
    allowed = (columns,) if isinstance(columns, int) else tuple(columns)
    rows, has_start = [], False
    for number, line in enumerate(text.splitlines(), start=1):
        if number <= 2 or not line or line.startswith("#"):
            continue
        cells = line.split(",")
        start = not rows and cells[0] == START  # the start row's label stands where its time would
        try:
            values = [math.nan if start else float(cells[0])] + [float(cell) for cell in cells[1:]]
        except ValueError:
            values = []
        expected = allowed if not rows else (len(rows[0]),)
        if len(values) not in expected or not all(math.isfinite(v) for v in values[1 if start else 0:]):
            also = f" (or {', '.join(map(str, expected[1:]))})" if len(expected) > 1 else ""
            raise RunFileError(f"{path}:{number}: expected {expected[0]} finite numbers{also}, got {line[:60]!r}: "
                               f"{_FIX}")
        has_start = has_start or start
        rows.append(values)
    if not rows:
        raise RunFileError(f"{path} holds no rows: {_FIX}")
    return has_start, np.array(rows)


def _read_summary_json(run_dir: Path) -> dict:
    """A run's summary.json as JSON, read bounded: OSError, or RunFileError if it is not a JSON
    object of sane size."""
    with open(run_dir / "summary.json", "rb") as handle:
        raw = handle.read(RUN_FILE_LIMIT + 1)
    if len(raw) > RUN_FILE_LIMIT:
        raise RunFileError(f"summary.json is over {RUN_FILE_LIMIT // 2**20} MiB")
    try:
        summary = json.loads(raw)
    except (ValueError, RecursionError) as problem:  # not JSON, not UTF-8, nested past Python's stack
        raise RunFileError(f"summary.json is not JSON as fly writes it ({type(problem).__name__}: "
                           f"{str(problem)[:100]})") from None
    if not isinstance(summary, dict):
        raise RunFileError("summary.json is not a JSON object")
    return summary


@dataclass
class IterationRecord:
    """One flight's entry in summary.json (`iterations`); paths relative to the run directory, None
    for a file the plant did not write (the in-process SITL has no link to log)."""

    index: int
    mse: float
    rms_continuous: float | None = None
    max_error: float | None = None  # m: the largest distance to the reference path during the stream
    lag_s: float | None = None  # s the flown path ran behind the reference; None: not measured
    t0: float = 0.0
    waypoint_rate: float | None = None  # rows/s flown: the mission's times the speed factor
    speed: float = 1.0  # the speed schedule's factor this flight flew at (learning.speeds)
    table: str = ""
    flight: str | None = None
    tlog: str | None = None
    rows: str = ""
    skipped_rows: list = field(default_factory=list)
    hover_noise: float | None = None
    yaw_rms_deg: float | None = None  # the flown heading's row error; None: not measured
    # The autopilot's own log (PX4 ULog, ArduPilot dataflash) that covers this flight (fly --fetch-ulog):
    # one per landing, so every flight of one fly names the same file. None: not downloaded.
    vehicle_log: str | None = None
    # What learned the table (the first table is the reference, flown by the run's law) and what
    # flew it: a resume may change either. None in entries of releases that did not record them.
    law: str | None = None
    gain: list | None = None
    options: dict | None = None
    vehicle: dict | None = None
    seeds: dict | None = None
    table_from: str | None = None  # the file `fly --table` gave for this (first) table; None: the run's own
    others: dict = field(default_factory=dict)  # keys another release wrote: kept as they were

    def to_json(self) -> dict:
        entry = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "others"}
        if entry["table_from"] is None:  # said only of a table fly --table gave
            del entry["table_from"]
        return {**entry, **self.others}

    @classmethod
    def from_json(cls, entry: dict) -> "IterationRecord":
        """KeyError, TypeError or ValueError for an entry no fly wrote."""
        known = {f.name for f in dataclasses.fields(cls)} - {"others"}
        record = cls(**{k: v for k, v in entry.items() if k in known},
                     others={k: v for k, v in entry.items() if k not in known})
        record.index, record.mse = int(record.index), float(record.mse)
        if not record.table:
            raise KeyError("table")
        for name, kind in (("law", str), ("gain", list), ("options", dict), ("vehicle", dict), ("seeds", dict),
                           ("table_from", str)):
            if not isinstance(getattr(record, name), (kind, type(None))):
                raise TypeError(f"{name} is not a {kind.__name__}")
        return record


_NUMBER = (int, float)


@dataclass
class Summary:
    """summary.json, the run's account of itself: rewritten by the session after every step, read
    by a resume, `report` and `fly --resume`. Every key may be missing (an earlier release's run);
    keys another release wrote are kept as they were (`others`)."""

    mission: str = ""
    mission_file: str = "mission.yaml"
    mission_digest: str | None = None  # of mission.yaml (and its CSV table): the mission it belongs to
    law: str | None = None  # what learns the run's next tables: the law of its latest fly
    gain: list | None = None
    options: dict | None = None
    stop_mse: float | None = None
    iteration_limit: int | None = None
    iterations: list[IterationRecord] = field(default_factory=list)
    stop_reason: str = "running"
    stop: str | None = None  # the typed stop reason (session.Stop), None while running
    criterion_met_at: int | None = None
    best_iteration: int | None = None
    best_table: str | None = None
    noise_floor: dict | None = None
    origin: dict | None = None  # the mission frame's origin in the autopilot's local frame
    model: dict | None = None
    clips: list = field(default_factory=list)
    next_table: dict | None = None  # written, not flown yet: its path and what learned it
    seeds: dict = field(default_factory=dict)  # of the latest fly's plant; each flight's entry says its own
    vehicle: dict = field(default_factory=dict)
    versions: dict = field(default_factory=dict)
    others: dict = field(default_factory=dict)

    _KINDS = {"mission": str, "mission_file": str, "mission_digest": str, "law": str, "gain": list, "options": dict,
              "stop_mse": _NUMBER, "iteration_limit": int, "iterations": list, "stop_reason": str, "stop": str,
              "criterion_met_at": int, "best_iteration": int, "best_table": str, "noise_floor": dict,
              "origin": dict, "model": dict, "clips": list, "next_table": dict, "seeds": dict, "vehicle": dict,
              "versions": dict}

    def to_json(self) -> dict:
        entry = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "others"}
        entry["iterations"] = [record.to_json() for record in self.iterations]
        return {**entry, **{k: v for k, v in self.others.items() if k not in entry}}

    @classmethod
    def from_json(cls, data: dict) -> "Summary":
        """RunFileError naming the key of a summary no fly wrote."""
        known = {f.name for f in dataclasses.fields(cls)} - {"others"}
        values = {}
        for key in known & set(data):
            value = data[key]
            if value is None:
                continue
            kind = cls._KINDS[key]
            if isinstance(value, bool) or not isinstance(value, kind):
                raise RunFileError(f"summary.json is not one fly wrote ({key} is {json.dumps(value)[:40]})")
            values[key] = value
        try:
            values["iterations"] = [IterationRecord.from_json(entry) for entry in values.get("iterations", [])]
        except (AttributeError, KeyError, TypeError, ValueError, OverflowError) as problem:
            raise RunFileError(f"summary.json is not one fly wrote (iterations: {type(problem).__name__}: "
                               f"{problem})") from None
        return cls(**values, others={k: v for k, v in data.items() if k not in known})


@dataclass
class FlightsOnDisk:
    """What a run directory holds of its flights, checked against the mission it flies."""

    summary: Summary
    records: list[IterationRecord]
    flights: list[tuple[np.ndarray, np.ndarray]]  # (table, samples: read_rows) of each record, mission frame
    origin: dict | None  # the mission frame's origin in the autopilot's local frame, once known
    pending: Path | None  # a table written and not flown yet


def _checked_origin(origin: dict | None) -> dict | None:
    """The take-off origin a run recorded: a known mode and three finite numbers."""
    from .missions import ORIGINS

    if origin is None:
        return None
    local = [float(v) for v in origin["local_ned"]]
    if len(local) != 3 or not all(math.isfinite(v) for v in local) or origin["mode"] not in ORIGINS:
        raise ValueError(f"origin {origin!r} is not a mode and three finite numbers")
    return {"mode": origin["mode"], "local_ned": local}


class RunDirectory:
    """One run's folder: where each file goes, in which format, and reading them back."""

    def __init__(self, path: Path):
        self.path = Path(path)

    @classmethod
    def create(cls, out: Path, mission: Mission, tags: tuple[str, ...] = ()) -> "RunDirectory":
        """A new run directory in `out`, named by the mission, its law and `tags` (run_name)."""
        return cls(_new_run_directory(Path(out), mission, tags))

    def __str__(self) -> str:
        return str(self.path)

    def lock(self):
        return run_directory_lock(self.path)

    def relative(self, path: Path) -> str:
        return str(path.relative_to(self.path))

    def table_path(self, k: int) -> Path:
        return self.path / "tables" / f"u_{k:03d}.csv"

    def rows_path(self, k: int) -> Path:
        return self.path / "flights" / f"flight_{k:03d}_rows.csv"

    def write_table(self, k: int, mission: Mission, table: np.ndarray) -> Path:
        path = self.table_path(k)
        write_table(path, mission.times, table, mission.frame)
        return path

    def write_rows(self, k: int, samples: np.ndarray, frame: str) -> Path:
        path = self.rows_path(k)
        _write_rows(path, samples, frame)
        return path

    def recording_path(self, k: int) -> Path:
        """Flight k's MCAP recording (written while it flies: one that did not finish is there too)."""
        return self.path / "flights" / f"flight_{k:03d}.mcap"

    def session_log(self, k: int) -> Path:
        """The link log of one `fly`, from flight k on: a new file per attempt."""
        return unused_path(self.path / "flights" / f"link_from_{k:03d}.tlog")

    def new_flight_files(self, k: int) -> FlightFiles:
        """Flight k's recording and link log, to be written: files an attempt at flight k left when
        it never finished are kept, set aside as *.unfinished.*, with their recovered copies."""
        mcap = self.recording_path(k)
        tlog = mcap.with_suffix(".tlog")
        for left in (mcap, tlog):
            if left.exists():
                aside = unused_path(left.with_name(f"{left.stem}.unfinished{left.suffix}"))
                left.rename(aside)
                if left == mcap and recovered_path(mcap).exists():
                    recovered_path(mcap).rename(recovered_path(aside))
        self.recover()
        return FlightFiles(mcap, tlog)

    def recover(self) -> list[Path]:
        """Complete, indexed copies of the recordings a kill cut short."""
        return recover_unfinished(self.path / "flights")

    def table_files(self) -> list[Path]:
        return sorted((self.path / "tables").glob("u_*.csv"))

    def read_summary(self) -> Summary:
        """OSError, or RunFileError for a summary.json no fly wrote."""
        return Summary.from_json(_read_summary_json(self.path))

    def write_summary(self, summary: Summary) -> None:
        atomic_write(self.path / "summary.json", json.dumps(summary.to_json(), indent=2) + "\n")

    def mission_digest(self, mission: Mission) -> str:
        """What summary.json records of the mission it belongs to: the sha256 of this folder's
        mission.yaml and of the CSV table it brought along, if any. OSError if one cannot be read."""
        digest = hashlib.sha256()
        table = _table_brought_along(mission)
        for path in [self.path / "mission.yaml"] + ([self.path / table] if table else []):
            with open(path, "rb") as handle:
                for block in iter(lambda: handle.read(1 << 16), b""):
                    digest.update(block)
        return f"sha256:{digest.hexdigest()}"

    def check_mission(self, summary: Summary, mission: Mission) -> None:
        """RunFileError unless `summary` was written for this folder's mission.yaml; summaries of
        earlier releases recorded no digest and are not checked."""
        recorded = summary.mission_digest
        if recorded is None:
            return
        try:
            digest = self.mission_digest(mission)
        except OSError as problem:
            raise RunFileError(f"{self.path}: cannot read its mission ({problem.strerror or problem}); restore "
                               f"mission.yaml from a copy of this run") from None
        if recorded != digest:
            raise RunFileError(f"{self.path / 'summary.json'} was not written for {self.path / 'mission.yaml'} "
                               f"(it records the mission {str(recorded)[:19]}..., the file is {digest[:19]}...): "
                               f"they are not of one run, or the mission was edited after it flew; put back the one "
                               f"replaced or edited from a copy of this run")

    def read_flights(self, mission: Mission) -> FlightsOnDisk:
        """Every flight the summary lists, its table and sampled positions read and checked against
        `mission`; RunFileError naming the file and the fix for anything a fly did not write."""
        summary_path = self.path / "summary.json"
        try:
            summary = self.read_summary()
        except OSError as problem:
            raise RunFileError(f"{self.path} is not a run directory ({problem}); give the folder 'fly' "
                               f"printed") from None
        except RunFileError as problem:
            raise RunFileError(f"{self.path}: {problem}; restore it from a copy of this run") from None
        self.check_mission(summary, mission)
        records = summary.iterations
        try:
            origin = _checked_origin(summary.origin)
        except (AttributeError, KeyError, TypeError, ValueError, OverflowError) as problem:
            raise RunFileError(f"{summary_path} is not one fly wrote ({type(problem).__name__}: {problem}); "
                               f"restore it from a copy") from None
        rows = len(mission.rows) + 1  # the start, then the timed rows
        flights = []
        for record in records:
            table_path, positions_path = self.path / record.table, self.rows_path(record.index)
            _, table = read_table(table_path)
            positions = read_rows(positions_path)
            for path, shape in ((table_path, table.shape[0]), (positions_path, positions.shape[0])):
                if shape != rows:
                    raise RunFileError(f"{path} has {shape} rows, the mission {rows} (the start and "
                                       f"{rows - 1} timed rows): restore it from a copy")
            flights.append((table, positions))
        tables = self.table_files()
        pending = tables[-1] if len(tables) > len(records) else None
        return FlightsOnDisk(summary, records, flights, origin, pending)
