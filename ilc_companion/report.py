"""`ilc-companion report RUN_DIR`: a run's figures and a Markdown report, from the run directory
alone (tables, sampled rows, MCAP recordings, summary), of every iteration or those chosen, and of
a flight that did not finish (an abort) from its recording. `report RUN1 RUN2 ...` compares runs
(comparison.py).

Every file is read through the run directory's and the recorder's readers; a recording that is
missing or cannot be read leaves its part of the figures out, and the report says so."""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError

from . import extras
from .errors import BadInput
from .frames import angle_difference, enu_to_frame, interpolate_angle, yaw_from_enu_quaternion
from .learning import mean_square_terms, row_errors
from .missions import Mission, MissionError, load_mission
from .progress import format_floor, format_mse
from .recorder import read_messages
from .run_directory import (IterationRecord, RunDirectory, RunDirectoryBusy, RunDirectoryError, Summary, read_rows,
                            read_table)
from .trajectory import reference_path
from .ulog import vehicle_log_section

_REPORT_DIR = "report"
FIGURE_DPI = 110


class ReportError(BadInput):
    pass


# -- which iterations --------------------------------------------------------------------------


def parse_iterations(text: str | None) -> list[int] | None:
    """`--iterations 0,3,5` or `0-2,5` (or `all`): the flights to draw, None for all of them."""
    if text is None or text.strip().lower() == "all":
        return None
    chosen: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        low, dash, high = part.partition("-")
        if not (low.isdigit() and (not dash or high.isdigit())):
            raise ReportError(f"--iterations {text!r}: {part!r} is not an iteration or a range; give numbers and "
                              f"ranges such as 0,3,5 or 0-2,5 (or all)")
        first, last = int(low), int(high) if dash else int(low)
        if last < first:
            raise ReportError(f"--iterations {text!r}: the range {part!r} runs backwards; write {last}-{first}")
        chosen.update(range(first, last + 1))
    return sorted(chosen)


# -- reading a run back ------------------------------------------------------------------------

@dataclass
class Recording:
    """What a flight's recording holds of its stream, in the mission frame: every pose from the
    moment row 0 became active, and which rows became active when."""

    times: np.ndarray  # s, the vehicle's clock
    positions: np.ndarray  # (n, 3)
    yaw: np.ndarray  # rad
    row_times: np.ndarray  # when each row recorded became active
    rows: np.ndarray  # which

    @property
    def t0(self) -> float | None:
        """When row 0 became active (the stream's first pose if no row was recorded)."""
        if len(self.row_times):
            return float(self.row_times[0])
        return float(self.times[0]) if len(self.times) else None


@dataclass
class FlightView:
    """One flight as the report draws it: a completed one (its entry, samples and row errors) or the
    one that did not finish (entry None: what its recording shows)."""

    index: int
    table_name: str
    table: np.ndarray  # the start, then the timed rows (mission frame, yaw in radians)
    period: float  # s each row was held
    t0: float | None  # when row 0 became active; None: not known (no recording of an unfinished flight)
    entry: IterationRecord | None = None
    errors: np.ndarray | None = None  # row errors (x, y, z, yaw)
    samples: np.ndarray | None = None  # a completed flight's positions at the hover's and each row's end
    recording: Recording | None = None

    @property
    def finished(self) -> bool:
        return self.entry is not None


@dataclass
class RunView:
    run_dir: Path
    summary: Summary
    mission: Mission
    entries: list[IterationRecord]
    terms: np.ndarray  # (len(entries), 3): each flight's x, y and z terms of its MSE
    flights: list[FlightView]  # the chosen ones, in order; the unfinished one last
    unfinished: FlightView | None
    notes: list[str] = field(default_factory=list)  # parts left out, and why


def _load(run_dir: Path) -> tuple[Summary, Mission]:
    run = RunDirectory(run_dir)
    try:
        is_run = (run_dir / "summary.json").is_file()
    except OSError as problem:  # a name over 255 bytes, a symlink loop
        raise ReportError(f"{run_dir}: {problem.strerror or problem}; give the run directory 'fly' printed") from None
    if not is_run:
        raise ReportError(f"{run_dir} is not a run directory (no summary.json there); give the folder 'fly' printed")
    try:
        summary = run.read_summary()
        mission = load_mission(str(run_dir / "mission.yaml"))
    except (OSError, RunDirectoryError, MissionError) as problem:
        raise ReportError(f"{run_dir} is not a readable run directory ({problem})") from None
    try:
        run.check_mission(summary, mission)  # another mission's figures under this one's title: none
    except RunDirectoryError as problem:
        raise ReportError(str(problem)) from None
    return summary, mission


def _recover(run_dir: Path) -> list[Path]:
    """Complete, indexed copies of the run's recordings a kill cut short (not while a fly writes them)."""
    try:
        run = RunDirectory(run_dir)
        with run.lock():
            return run.recover()
    except RunDirectoryBusy:
        return []
    except (RunDirectoryError, OSError) as problem:  # no flights folder, or one that cannot be written
        raise ReportError(f"{run_dir}: cannot recover its recordings ({problem})") from None


def _samples(run_dir: Path, k: int, reference: np.ndarray) -> np.ndarray:
    """Flight k's sampled positions, checked against the mission's row count."""
    path = RunDirectory(run_dir).rows_path(k)
    try:
        samples = read_rows(path)
    except RunDirectoryError as problem:
        raise ReportError(str(problem)) from None
    if len(samples) != len(reference) + 1:
        raise ReportError(f"{path} has {len(samples) - 1} rows, the mission {len(reference)}: restore it from a copy")
    return samples


def _table(run_dir: Path, name: str, reference: np.ndarray) -> np.ndarray:
    path = run_dir / name
    try:
        _, table = read_table(path)
    except RunDirectoryError as problem:
        raise ReportError(str(problem)) from None
    if len(table) != len(reference) + 1:
        raise ReportError(f"{path} has {len(table) - 1} rows, the mission {len(reference)}: restore it from a copy")
    return table


def _read_recording(path: Path, frame: str) -> Recording:
    """The stream of one recording (McapError, OSError and the like for one that cannot be read)."""
    times, points, yaws, row_times, rows = [], [], [], [], []
    streaming = False
    for topic, t, data in read_messages(path, topics=["/phase", "/vehicle/pose", "/waypoint"]):
        if topic == "/phase":
            streaming = data["message"] == "stream"  # a foxglove.Log of the phase
        elif not streaming:
            continue
        elif topic == "/waypoint":
            row_times.append(t)
            rows.append(int(data["index"]))
        else:
            pose = data["pose"]
            p = pose["position"]
            times.append(t)
            points.append(enu_to_frame((p["x"], p["y"], p["z"]), frame))
            yaws.append(yaw_from_enu_quaternion(pose["orientation"], frame))
    return Recording(np.array(times, dtype=float), np.array(points, dtype=float).reshape(-1, 3),
                     np.array(yaws, dtype=float), np.array(row_times, dtype=float), np.array(rows, dtype=int))


_UNREADABLE = (OSError, McapError, EOFError, struct.error, ValueError, KeyError, TypeError, IndexError,
               AttributeError, RecursionError)


def _recording(run_dir: Path, name: str | None, frame: str, notes: list[str], what: str) -> Recording | None:
    """A flight's recording, or None (and a note saying why) when it is missing or unreadable."""
    if not name:
        notes.append(f"{what} has no recording (its plant wrote none): its path over time is not drawn.")
        return None
    path = run_dir / name
    try:
        recording = _read_recording(path, frame)
    except FileNotFoundError:
        notes.append(f"{what}: {name} is missing: its path over time is not drawn.")
        return None
    except _UNREADABLE as problem:
        notes.append(f"{what}: {name} cannot be read ({type(problem).__name__}: {str(problem)[:80]}): its path "
                     f"over time is not drawn.")
        return None
    if not len(recording.times):
        notes.append(f"{what}: {name} holds no pose while the table streamed (an empty or damaged recording): its "
                     f"path over time is not drawn.")
        return None
    return recording


def _unfinished(run_dir: Path, summary: Summary, mission: Mission, k: int, notes: list[str]) -> FlightView | None:
    """Flight k, the one after the last completed, if it left a recording: it began and did not
    finish (an abort, an interrupt, a lost link). What it flew is what its recording shows."""
    run = RunDirectory(run_dir)
    path = run.recording_path(k)
    if not path.is_file():
        return None
    table_name = (summary.next_table or {}).get("table") or run.relative(run.table_path(k))
    if not isinstance(table_name, str) or not (run_dir / table_name).is_file():
        notes.append(f"flight {k} did not finish and its table is missing: it is not drawn.")
        return None
    table = _table(run_dir, table_name, mission.rows)
    recording = _recording(run_dir, run.relative(path), mission.frame, notes, f"flight {k}, which did not finish")
    period = 1.0 / (mission.timing.waypoint_rate * mission.learning.speed_of_flight(k))
    view = FlightView(k, table_name, table, period, recording.t0 if recording else None, recording=recording)
    if recording is not None:
        view.errors = _errors_until_the_end(mission, view)
    return view


def _errors_until_the_end(mission: Mission, flight: FlightView) -> np.ndarray | None:
    """The row errors of the rows a flight that did not finish held to their end: its recorded
    positions and heading at each row's end (interpolated between reports, as a plant samples
    them), against the reference rows. None if it finished none."""
    recording = flight.recording
    ends = flight.t0 + (np.arange(len(mission.rows)) + 1) * flight.period
    reached = int(np.searchsorted(ends, recording.times[-1], side="right"))
    if reached == 0 or len(recording.times) < 2:
        return None
    at = ends[:reached]
    positions = np.column_stack([np.interp(at, recording.times, recording.positions[:, i]) for i in range(3)])
    yaw = interpolate_angle(at, recording.times, recording.yaw)
    return row_errors(mission.rows[:reached], np.vstack([np.r_[positions[0], yaw[0]], np.c_[positions, yaw]]))


def read_run(run_dir: Path, chosen: list[int] | None = None, recordings: bool = True) -> RunView:
    """Everything the report of `run_dir` draws, read through the run directory's readers;
    ReportError naming the file for one no fly wrote."""
    run_dir = Path(run_dir)
    summary, mission = _load(run_dir)
    reference = mission.rows
    entries = summary.iterations
    notes: list[str] = []
    try:
        index = [e.index for e in entries]
        samples = [_samples(run_dir, k, reference) for k in index]
        errors = [row_errors(reference, flown) for flown in samples]
        terms = np.array([mean_square_terms(e) for e in errors]).reshape(-1, 3)
        next_index = index[-1] + 1 if index else 0
        unfinished = _unfinished(run_dir, summary, mission, next_index, notes) if recordings else None
        if not entries and unfinished is None:
            raise ReportError(f"{run_dir} has no flight to report on: none finished and none left a recording "
                              f"(stopped by {summary.stop_reason})")
        known = index + ([unfinished.index] if unfinished else [])
        if chosen is not None:
            missing = [k for k in chosen if k not in known]
            if missing:
                raise ReportError(f"--iterations: {run_dir} has no flight {', '.join(map(str, missing))}; its flights "
                                  f"are {_ranges(known)}")
        wanted = known if chosen is None else chosen
        flights = []
        for entry, error, flown in zip(entries, errors, samples):
            if entry.index not in wanted:
                continue
            what = f"iteration {entry.index}"
            recording = _recording(run_dir, entry.flight, mission.frame, notes, what) if recordings else None
            period = 1.0 / float(entry.waypoint_rate or mission.timing.waypoint_rate * float(entry.speed))
            flights.append(FlightView(entry.index, entry.table, _table(run_dir, entry.table, reference), period,
                                      float(entry.t0), entry, error, flown, recording))
        if unfinished is not None and unfinished.index in wanted:
            flights.append(unfinished)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, OverflowError, ZeroDivisionError,
            OSError) as problem:
        raise ReportError(f"{run_dir / 'summary.json'} is not one fly wrote ({type(problem).__name__}: {problem}); "
                          f"restore it from a copy") from None
    return RunView(run_dir, summary, mission, entries, terms, flights, unfinished, notes)


def _ranges(numbers: list[int]) -> str:
    """0, 1, 2, 3, 5 as '0-3, 5'."""
    parts, start = [], None
    for i, n in enumerate(numbers):
        if start is None:
            start = n
        if i + 1 == len(numbers) or numbers[i + 1] != n + 1:
            parts.append(str(start) if start == n else f"{start}-{n}")
            start = None
    return ", ".join(parts) or "none"


# -- words -------------------------------------------------------------------------------------

def noise_floor_sentence(floor: dict | None) -> str:
    if not isinstance(floor, dict):
        return "Noise floor: not measured (no flight of this run hovered still at its start)."
    return (f"Noise floor (the MSE no table removes on this vehicle; from below by the hover before each "
            f"flight, from above by the two most alike consecutive flights): {format_floor(floor)}. "
            f"Learning cannot bring the MSE much below it.")


def floor_bracket(floor: dict | None) -> tuple[float, float] | None:
    """(low, high) m² of a run's noise floor, one value twice when only one side was measured."""
    if not isinstance(floor, dict):
        return None
    values = [float(v) for v in (floor.get("hover"), floor.get("flights"))
              if isinstance(v, (int, float)) and math.isfinite(v) and v > 0]
    return (min(values), max(values)) if values else None


def learned_by(entry: IterationRecord | None, summary: Summary) -> str:
    """The law, Γ and options that learned a flight's table, as the report says it. Entries of
    releases that did not record them have the run's own (what that release knew)."""
    said = entry if entry is not None and entry.law is not None else summary
    return f"**{said.law}**, Γ = {said.gain}" + (f", options {options_words(said.options)}" if said.options else "")


def options_words(options: dict | None) -> str:
    """A law's options as people write them: 'lead 2, q_bandwidth 0.2' (not a Python dict)."""
    def said(value) -> str:  # as the mission's YAML writes it
        return str(value).lower() if isinstance(value, bool) else _fact(value)
    return ", ".join(f"{key} {said(value)}" for key, value in (options or {}).items()) or "–"


def plant_words(entry: IterationRecord | None, summary: Summary) -> str:
    """What flew a flight, in a few words: the plant or connection, then the backend, wind and seed."""
    vehicle = (entry.vehicle if entry is not None else None) or summary.vehicle or {}
    seeds = (entry.seeds if entry is not None else None) or summary.seeds or {}
    words = [vehicle.get("plant") or vehicle.get("connect") or "not recorded", vehicle.get("backend"),
             f"wind {vehicle['sitl_wind']}" if "sitl_wind" in vehicle else None,
             f"seed {seeds['sitl_noise']}" if "sitl_noise" in seeds else None]
    return ", ".join(str(word) for word in words if word is not None)


# What summary.json's `vehicle` and `seeds` keys mean, for the vehicle's table; a key not named
# here (another release's) is shown as it is written.
FACT_NAMES = {
    "plant": "plant", "connect": "connection", "backend": "MAVLink backend", "signed": "signed link",
    "autopilot": "autopilot", "sitl_speed": "bundled SITL's speed", "sitl_wind": "bundled SITL's wind",
    "sitl_lockstep": "bundled SITL's lockstep", "sitl_COM_OF_LOSS_T": "bundled SITL's COM_OF_LOSS_T [s]",
    "sitl_noise": "bundled SITL's noise seed",
}


def _fact(value) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if value is None:
        return "–"
    if isinstance(value, dict):
        return ", ".join(f"{k} {v}" for k, v in value.items())
    if isinstance(value, list):
        return ", ".join(map(str, value))
    return str(value).replace("|", "\\|")


def vehicle_table(entries: list[IterationRecord], summary: Summary, unfinished: int | None) -> list[str]:
    """The vehicle's facts (summary.json's `vehicle` and `seeds`) as a Markdown table: one column,
    or one per vehicle where the flights were flown by more than one (a resume on another plant)."""
    groups: list[tuple[list[int], dict]] = []
    flights = [(e.index, {**(e.vehicle or summary.vehicle or {}), **(e.seeds or summary.seeds or {})})
               for e in entries]
    if unfinished is not None:
        flights.append((unfinished, {**(summary.vehicle or {}), **(summary.seeds or {})}))
    for k, facts in flights:
        if groups and groups[-1][1] == facts:
            groups[-1][0].append(k)
        else:
            groups.append(([k], facts))
    if not groups or not any(facts for _, facts in groups):
        return ["The vehicle's facts were not recorded (a run of an earlier release)."]
    keys = list(dict.fromkeys(key for _, facts in groups for key in facts))
    heads = ["value"] if len(groups) == 1 else [f"flight{'s' if len(ks) > 1 else ''} {_ranges(ks)}"
                                                for ks, _ in groups]
    lines = ["| fact | " + " | ".join(heads) + " |", "|---|" + "---|" * len(heads)]
    for key in keys:
        lines.append(f"| {FACT_NAMES.get(key, key)} | " + " | ".join(_fact(facts.get(key)) for _, facts in groups)
                     + " |")
    return lines


def _figure(value: float | None, form: str) -> str:
    return "–" if value is None else format(value, form)


# -- figures -----------------------------------------------------------------------------------

def _save(plt, fig, path: Path) -> None:
    """Lay a figure out, write it, and free it (a report draws many)."""
    fig.tight_layout()
    fig.savefig(path, dpi=FIGURE_DPI)
    plt.close(fig)


def _colours(plt, flights: list[FlightView]) -> dict[int, tuple]:
    """Iterations from dark (early) to light (late); the flight that did not finish in red."""
    finished = [f.index for f in flights if f.finished]
    ramp = plt.get_cmap("viridis")(np.linspace(0.0, 0.85, max(len(finished), 1)))
    colours = {k: tuple(ramp[i]) for i, k in enumerate(finished)}
    colours.update({f.index: (0.85, 0.1, 0.1, 1.0) for f in flights if not f.finished})
    return colours


def _label(flight: FlightView, best: int | None) -> str:
    if not flight.finished:
        return f"flight {flight.index} (did not finish)"
    return f"iteration {flight.index}" + (" (best)" if flight.index == best else "")


def _stream_times(flight: FlightView) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time since row 0, positions, yaw) of a flight's recorded stream up to the end of its rows."""
    recording = flight.recording
    t0 = flight.t0 if flight.t0 is not None else recording.t0
    end = t0 + (len(flight.table) - 1) * flight.period
    keep = recording.times <= end + 1e-9
    return recording.times[keep] - t0, recording.positions[keep], recording.yaw[keep]


def _distance(view: RunView, flight: FlightView) -> tuple[np.ndarray, np.ndarray]:
    """(time since row 0, distance to the reference at the same instant) over a flight's stream:
    what the continuous RMS sums, row errors and between them."""
    times, positions, _ = _stream_times(flight)
    path = reference_path(view.mission.rows, 0.0, flight.period)
    return times, np.linalg.norm(positions - path.positions(times), axis=1)


def _has_yaw(mission: Mission, flights: list[FlightView]) -> bool:
    """Whether the mission's yaw is worth a figure: its reference turns, or a table's heading does."""
    turns = np.ptp(np.unwrap(mission.rows[:, 3])) > 1e-6
    learned = mission.learning.gain[3] != 0.0 or any(
        np.max(np.abs(angle_difference(f.table[1:, 3], mission.rows[:, 3]))) > 1e-6 for f in flights)
    return bool(turns or learned)


def _mse_figure(plt, view: RunView, out: Path) -> bool:
    entries, terms = view.entries, view.terms
    if not entries:
        return False
    index = [e.index for e in entries]
    mse = np.array([e.mse for e in entries])
    fig, ax = plt.subplots(figsize=(8, 4.5))
    bracket = floor_bracket(view.summary.noise_floor)
    if bracket:
        low, high = bracket
        if high > low:
            ax.axhspan(low, high, color="0.6", alpha=0.35, label=f"noise floor {format_mse(low)}–{format_mse(high)} m²")
        else:
            ax.axhline(low, color="0.5", lw=3, alpha=0.5, label=f"noise floor {format_mse(low)} m²")
    ax.semilogy(index, mse, "o-", color="k", lw=2, label="MSE (x + y + z terms)")
    for axis, (name, colour) in enumerate(zip("xyz", ("tab:blue", "tab:orange", "tab:green"))):
        values = terms[:, axis]
        shown = values > 0  # a log axis: an axis with no error at all (z of a 2-D test plant) has no line
        if shown.any():
            ax.semilogy(np.array(index)[shown], values[shown], "s--", ms=4, lw=1, color=colour,
                        label=f"{name} term: mean of e_{name}² / 3")
    ax.axhline(view.mission.learning.stop_mse, color="tab:red", ls=":",
               label=f"stop criterion {view.mission.learning.stop_mse} m²")
    if view.unfinished is not None:
        ax.axvline(view.unfinished.index, color=(0.85, 0.1, 0.1), ls="--", lw=1,
                   label=f"flight {view.unfinished.index} did not finish")
    ax.set_xlabel("iteration k")
    ax.set_ylabel("MSE of row errors [m²]")
    ax.set_title(f"{view.mission.name}: MSE and its x, y, z terms per iteration")
    ax.set_xticks(index + ([view.unfinished.index] if view.unfinished else []))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    _save(plt, fig, out / "mse.png")
    return True


def _top_view(plt, view: RunView, colours, out: Path) -> bool:
    reference, frame = view.mission.rows, view.mission.frame
    fig, ax = plt.subplots(figsize=(7, 5.5))
    ax.plot(reference[:, 0], reference[:, 1], "k--", lw=2, label="reference rows")
    best = view.summary.best_iteration
    for flight in view.flights:
        extra = f", MSE {format_mse(flight.entry.mse)} m²" if flight.finished else ""
        if flight.recording is not None:
            _, positions, _ = _stream_times(flight)
            ax.plot(positions[:, 0], positions[:, 1], lw=1.2 if flight.finished else 2,
                    color=colours[flight.index], label=_label(flight, best) + extra)
        elif flight.samples is not None:  # no recording: where it was at each row's end
            positions = flight.samples[1:, :3]
            ax.plot(positions[:, 0], positions[:, 1], "o-", ms=2.5, lw=0.8, color=colours[flight.index],
                    label=_label(flight, best) + extra + " (at row ends: no recording)")
        else:
            continue
        if not flight.finished:
            ax.plot(positions[-1, 0], positions[-1, 1], "x", ms=12, mew=3, color=colours[flight.index],
                    label="where it stopped")
    ax.set_xlabel(f"x [m] ({frame.upper()})")
    ax.set_ylabel(f"y [m] ({frame.upper()})")
    ax.set_title(f"{view.mission.name}: top view, reference and flown")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    _save(plt, fig, out / "top_view.png")
    return True


def _tracking_figure(plt, view: RunView, colours, out: Path) -> bool:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    best = view.summary.best_iteration
    largest = 0.0
    for flight in view.flights:
        if flight.recording is None:
            continue
        times, distance = _distance(view, flight)
        largest = max(largest, float(distance.max()))
        rms = flight.entry.rms_continuous if flight.finished else float(np.sqrt(np.mean(distance ** 2)))
        ax.plot(times, distance * 100, lw=1 if flight.finished else 2, color=colours[flight.index],
                label=f"{_label(flight, best)}, RMS {_figure(None if rms is None else rms * 100, '.1f')} cm")
    if not ax.lines:
        ax.text(0.5, 0.5, "no recording of the chosen flights holds a pose: nothing to draw", ha="center",
                transform=ax.transAxes, color="0.3")
    limit = view.mission.safety.max_tracking_error
    if largest > 0.6 * limit:  # where the errors come near the limit: far below it, it would flatten them
        ax.axhline(limit * 100, color="tab:red", ls=":", label=f"max_tracking_error {limit:g} m (abort)")
    else:
        ax.plot([], [], color="tab:red", ls=":", label=f"max_tracking_error {limit:g} m (abort), off the scale")
    ax.set_xlabel("time since row 0 [s]")
    ax.set_ylabel("distance to the reference [cm]")
    ax.set_title(f"{view.mission.name}: tracking error over time (to the reference path at the same instant)")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    _save(plt, fig, out / "tracking_error.png")
    return True


def _reference_over_time(ax, mission: Mission, period: float, column: int, scale: float = 1.0) -> None:
    """The reference as the flight is asked to fly it: held rows (a staircase) or the smooth path."""
    rows = mission.rows
    if mission.timing.interpolation == "hold":
        ax.step(np.arange(len(rows)) * period, rows[:, column] * scale, where="post", color="k", ls="--", lw=1.2,
                label="reference (held rows)")
    else:
        times = np.linspace(0.0, len(rows) * period, 20 * len(rows))
        values = reference_path(rows, 0.0, period).evaluate(times)[0][:, column]
        ax.plot(times, values * scale, color="k", ls="--", lw=1.2, label="reference path")


def _axes_figure(plt, view: RunView, colours, out: Path) -> bool:
    mission = view.mission
    best = view.summary.best_iteration
    period = mission_period(view)
    fig, axes = plt.subplots(3, 2, figsize=(12, 8.5), sharex=True)
    for axis, name in enumerate("xyz"):
        ax = axes[axis, 0]
        _reference_over_time(ax, mission, period, axis)
        for flight in view.flights:
            if flight.recording is None:
                continue
            times, positions, _ = _stream_times(flight)
            ax.plot(times, positions[:, axis], lw=1 if flight.finished else 2, color=colours[flight.index],
                    label=_label(flight, best))
        for flight in view.flights:
            if flight.recording is None and flight.samples is not None:  # no recording: its row ends
                rows = np.arange(1, len(flight.samples)) * flight.period
                ax.plot(rows, flight.samples[1:, axis], "o", ms=2.5, color=colours[flight.index],
                        label=_label(flight, best) + " (at row ends)")
        ax.set_ylabel(f"{name} [m]")
        ax.grid(True, alpha=0.3)
        err = axes[axis, 1]
        for flight in view.flights:
            if flight.errors is not None:
                rows = np.arange(1, len(flight.errors) + 1) * flight.period
                err.plot(rows, flight.errors[:, axis] * 100, "o-", ms=2.5, lw=1 if flight.finished else 2,
                         color=colours[flight.index], label=_label(flight, best))
        if not err.lines:
            err.text(0.5, 0.5, "no row finished: no row error", transform=err.transAxes, ha="center",
                     color="0.3")
        err.axhline(0, color="k", lw=0.6)
        err.set_ylabel(f"e_{name} = r_{name} − y_{name} [cm]")
        err.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="best")
    if axes[0, 1].lines[1:]:
        axes[0, 1].legend(fontsize=7, loc="best")
    axes[0, 0].set_title("position over time (mission frame)")
    axes[0, 1].set_title("row error at the end of each row's hold")
    axes[2, 0].set_xlabel("time since row 0 [s]")
    axes[2, 1].set_xlabel("time since row 0 [s]")
    fig.suptitle(f"{mission.name}: per-axis position and row error")
    _save(plt, fig, out / "axes.png")
    return True


def mission_period(view: RunView) -> float:
    """The hold of a row at the speed of the chosen flights' first (a speed schedule flies others)."""
    return view.flights[0].period if view.flights else 1.0 / view.mission.timing.waypoint_rate


def _unlearned(view: RunView, axis: int) -> bool:
    """Whether every law that learned this run's tables had a gain of 0 on `axis`."""
    gains = [e.gain for e in view.entries if e.gain is not None]
    gains.append(view.summary.gain or list(view.mission.learning.gain))
    try:
        return all(float(gain[axis]) == 0.0 for gain in gains)
    except (TypeError, ValueError, IndexError):  # a law whose gain is not one per axis
        return False


def _correction_figure(plt, view: RunView, colours, out: Path, with_yaw: bool) -> bool:
    mission = view.mission
    best = view.summary.best_iteration
    names = ["x", "y", "z"] + (["yaw"] if with_yaw else [])
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 2.2 * len(names) + 1), sharex=True)
    for axis, (ax, name) in enumerate(zip(axes, names)):
        for flight in view.flights:
            correction = flight.table[1:, axis] - mission.rows[:, axis]
            if name == "yaw":
                correction = np.degrees(angle_difference(flight.table[1:, 3], mission.rows[:, 3]))
            else:
                correction = correction * 100
            times = np.arange(len(correction)) * flight.period
            ax.plot(times, correction, lw=1 if flight.finished else 2, color=colours[flight.index],
                    label=_label(flight, best))
        ax.axhline(0, color="k", lw=0.6)
        if _unlearned(view, axis):
            ax.text(0.01, 0.95, f"Γ_{name} = 0: this law does not learn {name}", transform=ax.transAxes,
                    va="top", fontsize=8, color="0.3")
        ax.set_ylabel(f"u_{name} − r_{name} [{'°' if name == 'yaw' else 'cm'}]")
        ax.grid(True, alpha=0.3)
    limit = mission.safety.max_correction * 100
    for ax in axes[:3]:
        low, high = ax.get_ylim()
        if high > 0.5 * limit or low < -0.5 * limit:  # the guard, where the corrections come near it
            ax.axhline(limit, color="tab:red", ls=":", lw=1)
            ax.axhline(-limit, color="tab:red", ls=":", lw=1)
            ax.text(0.99, 0.95 * limit, f"±max_correction {limit / 100:g} m", transform=ax.get_yaxis_transform(),
                    ha="right", va="top", fontsize=8, color="tab:red")  # just under the upper line
    axes[0].legend(fontsize=7, loc="best", ncol=2)
    axes[-1].set_xlabel("time since row 0 [s] (row j becomes active at j / waypoint rate)")
    fig.suptitle(f"{mission.name}: learned correction per axis, the table flown minus the reference")
    _save(plt, fig, out / "correction.png")
    return True


def _yaw_figure(plt, view: RunView, colours, out: Path) -> bool:
    mission = view.mission
    best = view.summary.best_iteration
    fig, (ax, err) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    _reference_over_time(ax, mission, mission_period(view), 3, scale=180 / np.pi)
    for flight in view.flights:
        if flight.recording is None:
            continue
        times, _, yaw = _stream_times(flight)
        reference = np.unwrap(mission.rows[:, 3])
        # The flown heading unwrapped next to the reference's: a turn through ±180° is one line.
        yaw = np.unwrap(yaw)
        yaw += 2 * np.pi * np.round((reference[0] - yaw[0]) / (2 * np.pi))
        ax.plot(times, np.degrees(yaw), lw=1 if flight.finished else 2, color=colours[flight.index],
                label=_label(flight, best))
    for flight in view.flights:
        if flight.errors is not None:
            rows = np.arange(1, len(flight.errors) + 1) * flight.period
            err.plot(rows, np.degrees(flight.errors[:, 3]), "o-", ms=2.5, lw=1 if flight.finished else 2,
                     color=colours[flight.index], label=_label(flight, best))
    err.axhline(0, color="k", lw=0.6)
    ax.set_ylabel("yaw [°] (mission frame)")
    err.set_ylabel("yaw row error [°]")
    err.set_xlabel("time since row 0 [s]")
    ax.set_title(f"{mission.name}: yaw, reference and flown")
    for a in (ax, err):
        a.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    _save(plt, fig, out / "yaw.png")
    return True


# -- the report --------------------------------------------------------------------------------

def _unfinished_lines(view: RunView) -> list[str]:
    flight = view.unfinished
    if flight is None:
        return []
    rows = len(view.mission.rows)
    said = f"Flight {flight.index} (table `{flight.table_name}`) did not finish: {view.summary.stop_reason}."
    if flight.recording is None:
        return ["## The flight that did not finish", "",
                said + " Its recording holds nothing of its stream, so what it flew is not drawn.", ""]
    times, distance = _distance(view, flight)
    reached = int(flight.recording.rows.max()) if len(flight.recording.rows) else None
    done = 0 if flight.errors is None else len(flight.errors)
    partial = (f"; the row errors drawn are of the {done} rows it held to their end, from its recording"
               if done else "")
    where = (f"It streamed {times[-1]:.2f} s after row 0 became active, reaching row {reached} (of rows 0–{rows - 1})"
             if reached is not None else f"It streamed {times[-1]:.2f} s")
    return ["## The flight that did not finish", "", said, "",
            f"{where}; until then its distance to the reference path at the same instant was "
            f"{np.sqrt(np.mean(distance ** 2)):.3f} m RMS and {distance.max():.3f} m at most "
            f"(max_tracking_error {view.mission.safety.max_tracking_error:g} m), {distance[-1]:.3f} m at its last "
            f"report. It is drawn in red, its end marked by a cross in the top view. It has no MSE (it never "
            f"reached the end of its rows){partial}.", ""]


def _iteration_rows(view: RunView) -> list[str]:
    entries, summary = view.entries, view.summary
    if not entries:
        return ["No flight finished: there are no row errors and no MSE to list."]
    laws = [learned_by(e, summary) for e in entries]
    plants = [plant_words(e, summary) for e in entries]
    one_law, one_plant = len(set(laws)) == 1, len(set(plants)) == 1
    one_speed = len({e.speed for e in entries}) == 1  # a speed schedule: say each flight's
    lines = [
        "| iteration |" + ("" if one_speed else " speed |") + " MSE [m²] | x term | y term | z term "
        "| continuous RMS [m] | largest error [m] | behind the path [s] | yaw RMS [°] | table |"
        + ("" if one_law else " law |") + ("" if one_plant else " plant |"),
        "|---:|" + ("" if one_speed else "---:|") + "---:|---:|---:|---:|---:|---:|---:|---:|---|"
        + ("" if one_law else "---|") + ("" if one_plant else "---|"),
    ]
    for e, terms, law, plant in zip(entries, view.terms, laws, plants):
        lines.append(f"| {e.index}{' (best)' if e.index == summary.best_iteration else ''} |"
                     + ("" if one_speed else f" {e.speed:g}x |")
                     + f" {format_mse(e.mse)} | " + " | ".join(format_mse(float(t)) for t in terms)
                     + f" | {_figure(e.rms_continuous, '.4f')} | {_figure(e.max_error, '.4f')} | "
                     f"{_figure(e.lag_s, '.2f')} | {_figure(e.yaw_rms_deg, '.3f')} | `{e.table}` |"
                     + ("" if one_law else f" {law} |") + ("" if one_plant else f" {plant} |"))
    lines += ["", "MSE is the mean over the rows and the x, y and z axes of the squared row error "
              "e_k(j) = r(j) − y_k(j + 1) (docs/learning.md); each axis's term is the mean over the rows of its "
              "squared error divided by three, so the three terms add up to the MSE."]
    return lines


def _write_iterations_csv(view: RunView, out: Path) -> None:
    """The table's figures for a script (report/iterations.csv): one line per completed flight."""
    lines = ["iteration,speed,mse,mse_x,mse_y,mse_z,rms_continuous,max_error,lag_s,yaw_rms_deg"]
    for e, terms in zip(view.entries, view.terms):
        values = [e.mse, *terms, e.rms_continuous, e.max_error, e.lag_s, e.yaw_rms_deg]
        lines.append(f"{e.index},{e.speed:g}," + ",".join("" if v is None else repr(float(v)) for v in values))
    (out / "iterations.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")


FIGURES = {  # file: what it shows, in report.md
    "mse.png": "MSE and its x, y, z terms per iteration, with the noise floor and the stop criterion",
    "top_view.png": "top view: the reference and the flown paths",
    "tracking_error.png": "distance to the reference path at the same instant, over time",
    "axes.png": "per-axis position over time, and the row errors",
    "correction.png": "the learned correction per axis: the table flown minus the reference (u_k − r)",
    "yaw.png": "yaw, reference and flown, and its row error",
}


def write_report(run_dir: Path, iterations: list[int] | None = None, out: Path | None = None) -> Path:
    """The report of one run into `out` (default RUN_DIR/report): figures of every iteration or of
    those chosen, report.md and iterations.csv. ReportError (one line) for a run it cannot read."""
    if not extras.installed("report"):
        raise ReportError(f"{extras.ExtraMissing('report')}; then 'ilc-companion report {run_dir}' writes it")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    try:
        is_run = (run_dir / "summary.json").is_file()
    except OSError as problem:
        raise ReportError(f"{run_dir}: {problem.strerror or problem}; give the run directory 'fly' printed") from None
    recovered = _recover(run_dir) if is_run else []
    try:
        view = read_run(run_dir, iterations)
    except ReportError as problem:
        if recovered:
            raise ReportError(f"{problem} (recordings cut short were recovered as "
                              f"{', '.join(str(p.relative_to(run_dir)) for p in recovered)})") from None
        raise
    if recovered:
        view.notes.append("recordings a kill cut short were recovered as complete, indexed copies (the originals "
                          "are kept): " + ", ".join(f"`{p.relative_to(run_dir)}`" for p in recovered) + ".")
    out = Path(out) if out is not None else run_dir / _REPORT_DIR
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as problem:
        raise ReportError(f"{out}: cannot write the report there ({problem.strerror or problem}); give --out a "
                          f"folder that can be written") from None
    for stale in FIGURES:  # a figure an earlier report drew and this one does not: not left to mislead
        (out / stale).unlink(missing_ok=True)
    colours = _colours(plt, view.flights)
    with_yaw = _has_yaw(view.mission, view.flights)
    drawn = [name for name, made in [
        ("mse.png", _mse_figure(plt, view, out)),
        ("top_view.png", bool(view.flights) and _top_view(plt, view, colours, out)),
        ("tracking_error.png", bool(view.flights) and _tracking_figure(plt, view, colours, out)),
        ("axes.png", bool(view.flights) and _axes_figure(plt, view, colours, out)),
        ("correction.png", bool(view.flights) and _correction_figure(plt, view, colours, out, with_yaw)),
        ("yaw.png", with_yaw and _yaw_figure(plt, view, colours, out)),
    ] if made]
    _write_iterations_csv(view, out)
    lines = _markdown(view, drawn, with_yaw)
    lines += vehicle_log_section(view.run_dir, view.summary, view.mission, out, plt)  # fly --fetch-ulog's, if any
    (out / "report.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    return out


def _markdown(view: RunView, drawn: list[str], with_yaw: bool) -> list[str]:
    mission, summary, entries = view.mission, view.summary, view.entries
    laws = [learned_by(e, summary) for e in entries] or [learned_by(None, summary)]
    laws_line = (f"Law {laws[0]}" if len(set(laws)) == 1
                 else "Laws: each table's below, the first learned by " + laws[0])
    best = summary.best_iteration
    lines = [f"# {mission.name}: learning report", "",
             f"{laws_line}; stop criterion {mission.learning.stop_mse} m², "
             f"{mission.timing.waypoint_rate:g} waypoint/s, {len(mission.rows)} rows.", "",
             f"Stopped: {summary.stop_reason}. " + (f"Best iteration: {best} (table `{summary.best_table}`)."
                                                      if best is not None else "No flight finished: no best table."),
             ""]
    lines += _unfinished_lines(view)
    lines += [noise_floor_sentence(summary.noise_floor), "", "## Iterations", ""] + _iteration_rows(view)
    if not with_yaw:
        held = np.degrees(mission.rows[0, 3])
        lines += ["", f"The reference holds its yaw at {held:g}° and no table turns it: no yaw figure; the "
                  f"yaw RMS column is the flown heading's row error."]
    unfinished = view.unfinished.index if view.unfinished else None
    lines += ["", "## The vehicle", ""] + vehicle_table(entries, summary, unfinished)
    shown = [f.index for f in view.flights]
    everything = [e.index for e in entries] + ([unfinished] if unfinished is not None else [])
    lines += ["", "## Figures", "",
              f"Drawn: {'every flight' if shown == everything else 'flights ' + _ranges(shown)} "
              f"(`--iterations` chooses), early dark to late light" + (", the one that did not finish in red"
                                                                        if unfinished in shown else "") + "."]
    if view.notes:
        lines += [""] + [f"- {note}" for note in view.notes]
    for name in drawn:
        lines += ["", f"![{FIGURES[name]}]({name})"]
    return lines
