"""Loading a mission: finding the file, reading each section against its declaration, building
the reference rows (a shape, or a CSV table), then the mission's own checks (checks.py)."""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .. import laws, shapes
from .checks import check_mission
from .document import Document, MissionError, Section
from .records import Learning, Mission, Safety, Timing
from . import schema  # its limits read when used, so that a test may lower one


def bundled_missions() -> dict[str, Path]:
    """Missions shipped with the package, by name."""
    folder = resources.files("ilc_companion.mission_files")
    return {Path(entry.name).stem: Path(str(entry)) for entry in folder.iterdir() if entry.name.endswith(".yaml")}


def resolve(name_or_path: str) -> Path:
    path = Path(name_or_path)
    try:
        exists, is_file = path.exists(), path.is_file()
    except OSError as problem:  # a name over 255 bytes, a symlink loop
        raise MissionError(f"{_one_line(str(path))}: cannot read: {problem.strerror or problem}") from None
    if path.suffix.lower() in (".yaml", ".yml", ".csv") or exists:
        if not is_file:
            raise MissionError(f"{_one_line(str(path))}: no such mission file")
        return path
    bundled = bundled_missions()
    if name_or_path in bundled:
        return bundled[name_or_path]
    raise MissionError(f"no mission named {name_or_path!r}: give a file path or one of "
                       f"{', '.join(sorted(bundled))} (see 'ilc-companion missions')")


@dataclass(frozen=True)
class Override:
    """A mission key set from outside the file: `fly --set KEY.PATH=VALUE`, `--gain`, a sweep's axis."""

    path: tuple[str, ...]  # the key's path: ("learning", "gain")
    value: Any  # plain data, as YAML reads the text given
    label: str  # what gave it, as messages about it name it: "--set learning.gain=[0.5, 0.5, 0, 0]"

    @classmethod
    def of(cls, key: str, value: Any, label: str) -> "Override":
        """A key set to plain data (a list, a number, a mapping), e.g. from --gain or a sweep's axis."""
        return cls(tuple(key.split(".")), value, label)

    @classmethod
    def parse(cls, text: str, option: str = "--set") -> "Override":
        """KEY.PATH=VALUE, the value read as YAML (plain data: no tags); MissionError naming the fix."""
        key, equals, value = text.partition("=")
        shown = _one_line(text)
        label = f"{option} {shown if len(shown) <= 80 else shown[:77] + '...'}"
        path = tuple(key.strip().split("."))
        if not equals or not all(part.strip() and part.isprintable() for part in path):
            raise MissionError(f"{label}: give KEY.PATH=VALUE, e.g. learning.gain=[0.5, 0.5, 0, 0] (the keys of "
                               f"'ilc-companion check --fields')")
        try:
            data = Document(value, Path("VALUE")).data
        except MissionError as problem:
            raise MissionError(f"{label}: {str(problem).split(': ', 1)[-1].removeprefix('(top level): ')}") from None
        return cls(tuple(part.strip() for part in path), data, label)

    def __str__(self) -> str:
        """KEY.PATH=VALUE, the value as YAML writes it in one line."""
        value = yaml.safe_dump(self.value, default_flow_style=True, width=10**6).strip()
        return f"{'.'.join(self.path)}={value.removesuffix(chr(10) + '...').strip()}"


def load_mission(name_or_path: str, overrides: tuple[Override, ...] = ()) -> Mission:
    """The mission of a bundled name or a file, with `overrides` applied to its keys before they
    are checked; MissionError for the first problem."""
    source = resolve(name_or_path)
    if source.suffix.lower() == ".csv":
        return _csv_mission(source, overrides)
    try:
        with open(source, "rb") as handle:
            raw = handle.read(schema.MISSION_FILE_LIMIT + 1)
        text = raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as problem:
        raise MissionError(f"{source}: cannot read: {problem}") from None
    if len(raw) > schema.MISSION_FILE_LIMIT:
        raise MissionError(f"{source}: over {schema.MISSION_FILE_LIMIT // 2**20} MiB, not a mission (a reference that "
                           f"large goes in a CSV table: reference.generator csv)")
    return parse_mission(text, source, overrides)


def parse_mission(text: str, source: Path, overrides: tuple[Override, ...] = (), generated: str = "") -> Mission:
    """The mission `text` holds (read from `source`); `generated`: the text is not the file's but
    written from it (a CSV mission), and this label names the file in every error about its keys."""
    doc = Document(text, source)
    if doc.data is None:
        raise MissionError(f"{source}:1: (top level): the file is empty (write a mission; see the bundled "
                           f"lemniscate.yaml)")
    if generated:  # no line of the file to point at: the errors name the file and the key
        doc.overridden.update({(key,): generated for key in doc.data})
    for override in overrides:
        doc.override(override.path, override.value, override.label)
    top = Section(doc, doc.data, ())
    name = top.read("name", default=source.stem)
    if not name.strip() or name in (".", "..") or any(c in name for c in "/\\") or not name.isprintable():
        raise doc.error(("name",), f"{name!r} cannot name a run directory (write letters, digits, - or _)")
    if len(name.encode("utf-8")) > schema.MAX_NAME_BYTES:  # run directories add a time stamp; file names stop at 255
        raise doc.error(("name",), f"{len(name)} characters are too long to name a run directory: at most "
                                   f"{schema.MAX_NAME_BYTES} bytes")
    description = top.read("description")
    frame = top.read("frame")
    origin = top.read("origin")
    times, rows, generator, table_rows_rate = _reference(doc, top.section("reference"), source)
    timing = _timing(top.section("timing"))
    if table_rows_rate is not None and not rate_fits(times, timing.waypoint_rate):
        table = generator.removeprefix("csv:")
        raise doc.error(("timing", "waypoint_rate"), f"{timing.waypoint_rate:g} rows/s holds each row "
                                                     f"{1 / timing.waypoint_rate:.6g} s, but the rows of {table} are "
                                                     f"{1 / table_rows_rate:.6g} s apart (its t column): write "
                                                     f"waypoint_rate: {table_rows_rate:g}, or resample the table (a "
                                                     f"slower first flight: learning.speeds)")
    learning = _learning(top.section("learning"))
    safety = _safety(top.section("safety"))
    top.finish()
    given = tuple(str(o) for o in overrides)
    flown_text = _with_overrides(doc.data, source, overrides) if overrides else text if generated else ""
    mission = Mission(name, description, source, frame, generator, times, rows, timing, learning, safety, origin,
                      given, flown_text)
    check_mission(doc, mission)
    return mission


def _with_overrides(data: dict, source: Path, overrides: tuple[Override, ...]) -> str:
    """The mission as flown, as YAML: what the run directory keeps, so a resume flies it again."""
    header = [f"# {source.name} with " + ", ".join(o.label for o in overrides),
              "# (written by ilc-companion from the file and those keys; the file's comments are not kept)"]
    return "\n".join(_one_line(line) for line in header) + "\n" + yaml.safe_dump(data, sort_keys=False,
                                                                                allow_unicode=True)


def _reference(doc: Document, ref: Section, source: Path):
    generator = ref.read("generator")
    if generator == "csv":
        file = ref.read("file")
        ref.finish()
        where = ref.path + ("file",)
        times, rows, lines = read_reference_csv(source.parent / file, lambda message: doc.error(where, message))
        rate = table_rate(times, lines, _one_line(file), lambda message: doc.error(where, message))
        return times, rows, f"csv:{file}", rate
    times, shape_times = _sample_times(doc, ref.section("samples"))
    shape = shapes.SHAPES[generator]
    params_section = ref.section("parameters")
    params = {spec.name: params_section.read_setting(spec) for spec in shape.parameters}
    params_section.finish()
    ref.finish()
    with np.errstate(all="ignore"):  # huge parameters overflow: refused just below, not warned about
        rows = shape.rows(shape_times, params)
    bad = np.flatnonzero(~np.all(np.isfinite(rows), axis=1))
    if bad.size:
        raise doc.error(ref.path + ("parameters",), f"reference row {int(bad[0])} is not finite (at t = "
                                                    f"{times[bad[0]]}): the parameters are too large")
    return times, rows, generator, None


def _sample_times(doc: Document, samples: Section) -> tuple[np.ndarray, np.ndarray]:
    """The rows' times, and the shape's clock at them (reference.samples.ramp)."""
    start = samples.read("start")
    stop = samples.read("stop")
    step = samples.read("step")
    ramp = samples.read("ramp")
    dwell = samples.read("dwell")
    samples.finish()
    if stop <= start:
        raise doc.error(samples.path + ("stop",), f"must be after start ({start}), got {stop}")
    if dwell >= stop - start:
        raise doc.error(samples.path + ("dwell",), f"{dwell} s is not shorter than the {stop - start:g} s from start "
                                                   f"to stop: the path would not move")
    moving = stop - dwell - start
    if 2 * ramp > moving:
        raise doc.error(samples.path + ("ramp",), f"{ramp} s at each end is more than the {moving:g} s the path "
                                                  f"moves: write at most {moving / 2:g}")
    ratio = (stop - start) / step
    if not math.isfinite(ratio) or ratio + 1e-9 >= schema.MAX_ROWS:
        raise doc.error(samples.path + ("step",), f"gives {ratio + 1:.0f} rows, over the {schema.MAX_ROWS} a mission "
                                                  f"may have: write a larger step")
    count = int(math.floor(ratio + 1e-9)) + 1
    times = start + step * np.arange(count)
    if np.any(np.diff(times) <= 0):  # a step below the float resolution at start: t repeats (as for csv)
        raise doc.error(samples.path + ("step",), f"{step} is too small a step from {start}: the sample times "
                                                  f"do not increase")
    return times, ramped_clock(times, start, stop - dwell, ramp)


def ramped_clock(t: np.ndarray, start: float, stop: float, ramp: float) -> np.ndarray:
    """The shape's clock at times `t`: its rate rises from 0 to 1 over `ramp` s after `start` and
    falls back to 0 over `ramp` s before `stop`, where it stops (smoothstep rates, so the
    acceleration starts from 0 as well); each ramp costs the shape ramp / 2 s of its own time.
    ramp 0: the clock is t up to `stop`."""
    if ramp <= 0:
        return np.minimum(t, stop)
    def gained(x):  # the integral of the smoothstep 3x^2 - 2x^3 from 0 to x, x in [0, 1]
        x = np.clip(x, 0.0, 1.0)
        return x ** 3 - x ** 4 / 2
    with np.errstate(over="ignore"):  # a ramp of a few ulps: t / ramp is inf, which the clip makes 1
        return (start + ramp * gained((t - start) / ramp) + np.clip(np.minimum(t, stop) - start - ramp, 0.0, None)
                - ramp * gained((t - (stop - ramp)) / ramp))


def _one_line(text: str) -> str:
    return text if text.isprintable() else repr(text)


def read_reference_csv(file: Path, error) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """(times, rows with yaw in rad, the line of each row) of a reference table: header
    t,x,y,z[,yaw_deg], one row per line; `error(message)` is the MissionError to raise."""
    shown = _one_line(str(file))  # a name with a line break must not break the message
    if file.exists() and not file.is_file():  # /dev/zero, a FIFO: a read would never end
        raise error(f"cannot read the table {shown}: not a regular file (name a CSV table)")
    try:
        with open(file, "rb") as handle:
            raw = handle.read(schema.REFERENCE_FILE_LIMIT + 1)
    except OSError as problem:
        raise error(f"cannot read the table {shown}: {problem.strerror or problem}") from None
    if len(raw) > schema.REFERENCE_FILE_LIMIT:
        raise error(f"{shown} is over {schema.REFERENCE_FILE_LIMIT // 2**20} MiB: a reference table is "
                              f"at most {schema.MAX_ROWS} rows")
    try:
        text = raw.decode("utf-8-sig")  # -sig: spreadsheets write a BOM
        lines = list(csv.reader(io.StringIO(text, newline="")))
    except (UnicodeDecodeError, csv.Error, ValueError) as problem:
        raise error(f"cannot read the table {shown}: {problem}") from None
    if not lines:
        raise error(f"{shown} is empty")
    header = [h.strip() for h in lines[0]]
    if header[:5] == ["row", "t", "x", "y", "z"]:
        raise error(f"{shown} is a waypoint table a run wrote (its tables/u_K.csv), not a reference: fly it once "
                    f"with fly --table {shown} --iterations 0 --mission MISSION, or give a path t,x,y,z[,yaw_deg]")
    if header[:4] != ["t", "x", "y", "z"] or header[4:] not in ([], ["yaw_deg"]):
        raise error(f"{shown}:1: header must be t,x,y,z or t,x,y,z,yaw_deg, "
                              f"got {_one_line(','.join(header))}")
    count = sum(1 for line in lines[1:] if line and any(cell.strip() for cell in line))
    if count > schema.MAX_ROWS:
        raise error(f"{shown} has {count} rows, over the {schema.MAX_ROWS} a mission may have: sample the "
                              f"path more coarsely, or split it into missions")
    values, numbers = [], []
    for number, line in enumerate(lines[1:], start=2):
        if not line or all(not cell.strip() for cell in line):
            continue
        if len(line) != len(header):
            raise error(f"{shown}:{number}: expected {len(header)} columns, got {len(line)}")
        try:
            row = [float(cell) for cell in line]
        except ValueError:
            raise error(f"{shown}:{number}: not a number in {_one_line(','.join(line))}") from None
        if not all(math.isfinite(v) for v in row):
            raise error(f"{shown}:{number}: values must be finite")
        values.append(row if len(row) == 5 else row + [0.0])
        numbers.append(number)
    if len(values) < 2:
        raise error(f"{shown}: needs at least 2 rows")
    table = np.array(values)
    if np.any(np.diff(table[:, 0]) <= 0):
        raise error(f"{shown}: times in column t must increase")
    table[:, 4] = np.radians(table[:, 4])
    return table[:, 0], table[:, 1:], numbers


# How far the t column of a CSV reference may stray from even spacing, and its spacing from
# 1/waypoint_rate, as a share of the spacing: a row is held 1/waypoint_rate s whatever its t says, so
# t must say that; 1 % leaves room for times written with few digits (1/30 s as 0.033, 0.067, ...).
SPACING_TOLERANCE = 0.01


def table_rate(times: np.ndarray, lines: list[int], shown: str, error) -> float:
    """Rows per second of a CSV reference, from its t column: the simplest rate (fewest digits)
    whose rows, i / rate s after the first, each lie within SPACING_TOLERANCE of a row of their t;
    `error(message)` naming the first row off, at its line, if t is not evenly spaced."""
    gaps = np.diff(times)
    typical = float(np.median(gaps))
    off = np.flatnonzero(np.abs(gaps - typical) > SPACING_TOLERANCE * typical)
    if off.size:
        j = int(off[0]) + 1
        raise error(f"{shown}:{lines[j]}: row {j} is {gaps[j - 1]:.6g} s after row {j - 1}, but most rows are "
                    f"{typical:.6g} s apart: each row is held 1/waypoint_rate s, so t must be evenly spaced "
                    f"(resample the table)")
    fitted = (len(times) - 1) / float(times[-1] - times[0])
    for rate in [float(f"{fitted:.{digits}g}") for digits in range(1, 7)] + [fitted]:
        if rate_fits(times, rate):
            return rate
    drift = np.abs(times - times[0] - np.arange(len(times)) / fitted)
    j = int(np.argmax(drift))
    raise error(f"{shown}:{lines[j]}: row {j} is at t = {times[j]:.6g} s, {drift[j]:.3g} s from where rows "
                f"{1 / fitted:.6g} s apart put it: each row is held 1/waypoint_rate s, so t must be evenly spaced "
                f"(resample the table)")


def rate_fits(times: np.ndarray, rate: float) -> bool:
    """Rows flown i / rate s after the first stay within SPACING_TOLERANCE of a row of their t."""
    drift = np.abs(times - times[0] - np.arange(len(times)) / rate)
    return bool(np.max(drift) <= SPACING_TOLERANCE / rate)


# A CSV path given as a mission flies with these; its fence is its path's box this far out.
CSV_MISSION_LAW = "p-type-filtered"  # learns any number of rows, and learns what repeats, not one flight's noise
CSV_MISSION_STOP_MSE = 0.001  # m^2: about 3 cm RMS
CSV_MISSION_ITERATIONS = 5
CSV_MISSION_FENCE_MARGIN = 1.0  # m: the default max_tracking_error, so a flight is aborted before the fence


def _csv_mission(source: Path, overrides: tuple[Override, ...]) -> Mission:
    """A CSV path t,x,y,z[,yaw_deg] as a mission: its rate from its t column, the keys' defaults for
    timing and safety, a fence around its path, the CSV_MISSION_* learning; the mission YAML written
    from them is what its run directory keeps (and a resume flies)."""
    shown = _one_line(str(source))
    times, rows, lines = read_reference_csv(source, MissionError)
    rate = table_rate(times, lines, shown, MissionError)
    spacing = 1 / rate
    high = schema.FIELD["timing.waypoint_rate"].high
    if rate > high * (1 + 1e-9):
        raise MissionError(f"{shown}: its rows are {spacing:.6g} s apart (its t column), {rate:g} rows/s, over the "
                           f"{high:g} a mission streams: resample it at {1 / high:g} s or more")
    setpoint = schema.FIELD["timing.setpoint_rate"].default
    margin = CSV_MISSION_FENCE_MARGIN
    lo, hi = rows[:, :3].min(axis=0) - margin, rows[:, :3].max(axis=0) + margin
    floor = max(0.0, min(0.3, (lo[2] + margin) / 2))  # below the lowest row, never below the ground (z = 0)
    fence = {"min": [round(float(v), 3) for v in (lo[0], lo[1], floor)], "max": [round(float(v), 3) for v in hi]}
    data = {
        "name": source.stem,
        "description": f"the path of {source.name}, flown at the rate of its t column",
        "frame": "enu",
        "reference": {"generator": "csv", "file": source.name},
        # every row is sent: above the setpoint rate's default, rows are re-sent at the waypoint rate
        "timing": {"waypoint_rate": rate, **({"setpoint_rate": float(math.ceil(rate))} if rate > setpoint else {})},
        "learning": {"law": CSV_MISSION_LAW, "stop_mse": CSV_MISSION_STOP_MSE, "iterations": CSV_MISSION_ITERATIONS},
        "safety": {"fence": fence},
    }
    text = "\n".join(_one_line(line) for line in [
        f"# {source.name} as a mission, written by ilc-companion: rows {spacing:.6g} s apart fly at {rate:g} rows/s;",
        f"# every other key is its default (ilc-companion check --fields), the fence the path's box {margin:g} m out",
    ]) + "\n" + yaml.safe_dump(data, sort_keys=False, allow_unicode=True, default_flow_style=None)
    label = f"{shown} (a CSV mission: --set KEY.PATH=VALUE changes a key)"
    return parse_mission(text, source, overrides, generated=label)


def _timing(s: Section) -> Timing:
    waypoint_rate = s.read("waypoint_rate")
    setpoint_rate = s.read("setpoint_rate")
    settle = s.section("settle")
    timing = Timing(
        waypoint_rate=waypoint_rate,
        setpoint_rate=setpoint_rate,
        settle_position=settle.read("position_tolerance"),
        settle_speed=settle.read("speed_tolerance"),
        settle_drift=settle.read("drift_tolerance"),
        settle_hold=settle.read("hold"),
        settle_start=settle.read("start_tolerance"),
        settle_timeout=settle.read("timeout"),
        hover_after=s.read("hover_after"),
        interpolation=s.read("interpolation"),
        feed_forward=s.read("feed_forward"),
        lead=s.read("lead"),
    )
    settle.finish()
    s.finish()
    if setpoint_rate < waypoint_rate:
        raise s.doc.error(s.path + ("setpoint_rate",),
                          f"{setpoint_rate} Hz is below the waypoint rate {waypoint_rate}: every row must be sent")
    if timing.feed_forward != "none" and timing.interpolation == "hold":
        raise s.doc.error(s.path + ("feed_forward",), f"{timing.feed_forward}: a held row does not move; set "
                                                      f"timing.interpolation to spline (or linear)")
    if timing.lead and timing.interpolation == "hold":
        raise s.doc.error(s.path + ("lead",), f"{timing.lead} s: a held row has no point ahead of it; set "
                                              f"timing.interpolation to spline (or linear), or the lead to 0")
    if timing.settle_timeout <= timing.settle_hold:  # the hold's window fills no sooner than `hold` s
        raise s.doc.error(settle.path + ("timeout",),
                          f"{timing.settle_timeout} s is not longer than the hold {timing.settle_hold} s, so "
                          f"settling would always time out: write a timeout longer than the hold (default 60)")
    return timing


def _learning(s: Section) -> Learning:
    law_name = s.read("law")
    # Before the gain: without one the mission flies the law's own, and a law may have none.
    options = s.section("options")
    try:
        law = laws.create(law_name, options.value)  # unknown or out-of-range options: refused before flying
    except laws.LawError as problem:
        raise s.doc.error(options.path + ((problem.option,) if problem.option else ()), str(problem)) from None
    if "gain" in s.value or law.default_gain is None:
        gain = s.read("gain")
    else:
        s.used.add("gain")
        gain = law.default_gain
    stop_mse = s.read("stop_mse")
    iterations = s.read("iterations")
    stop_on_criterion = s.read("stop_on_criterion")
    speeds = s.read("speeds")
    flights_per_speed = s.read("flights_per_speed")
    s.finish()
    return Learning(law_name, gain, stop_mse, iterations, dict(options.value), stop_on_criterion, speeds,
                    flights_per_speed)


def _safety(s: Section) -> Safety:
    fence = s.section("fence")
    fence_min = fence.read("min")
    fence_max = fence.read("max")
    fence.finish()
    if any(abs(v) > schema.MAX_FENCE for v in fence_min + fence_max):
        raise s.doc.error(fence.path, f"a fence reaches beyond {schema.MAX_FENCE:g} m: no flight room is that large "
                                      f"(min {list(fence_min)}, max {list(fence_max)})")
    if any(lo >= hi for lo, hi in zip(fence_min, fence_max)):
        raise s.doc.error(fence.path + ("max",), f"every max must exceed its min: min {list(fence_min)}, "
                                                 f"max {list(fence_max)}")
    safety = Safety(
        fence_min=fence_min,
        fence_max=fence_max,
        max_correction=s.read("max_correction"),
        max_step=s.read("max_step"),
        max_speed=s.read("max_speed"),
        max_tracking_error=s.read("max_tracking_error"),
        on_violation=s.read("on_violation"),
        on_abort=s.read("on_abort"),
        on_interrupt=s.read("on_interrupt"),
        max_acceleration=s.read("max_acceleration"),
    )
    s.finish()
    return safety
