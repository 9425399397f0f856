"""Mission files: the reference trajectory, its timing, and the learning and safety settings.

A mission is YAML (see missions/lemniscate.yaml). Loading validates every key against the schema
below and reports the first problem as `file:line: key.path: what is wrong (what to write)`;
nothing flies from a mission that does not load. Values are data only: nothing in a mission file
is ever evaluated as code.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from . import laws
from .frames import FRAMES, to_ned


ORIGINS = ("takeoff", "local")


class MissionError(ValueError):
    """A mission that cannot be flown, with the file, line and key path of the problem."""


# ---- the loaded mission -----------------------------------------------------------------------


@dataclass(frozen=True)
class Timing:
    waypoint_rate: float  # rows per second: each row is held 1/waypoint_rate s
    setpoint_rate: float  # Hz at which the active row is re-sent
    settle_position: float  # m: a repetition starts once the hover stays within this spread ...
    settle_speed: float  # m/s: ... every report slower than this ...
    settle_drift: float  # m/s: ... its mean drift (first to last report of the window) under this ...
    settle_hold: float  # s: ... over a window this long ...
    settle_start: float  # m: ... with its mean this close to the start (0: half max_tracking_error, at least 0.3 m)
    settle_timeout: float  # s: give up settling after this long
    hover_after: float  # s hovering at the first row after the table ends


@dataclass(frozen=True)
class Learning:
    law: str
    gain: tuple[float, float, float, float]  # Γ over (x, y, z, yaw)
    stop_mse: float  # m^2
    iterations: int  # learning iterations after the baseline flight
    options: dict[str, Any] = field(default_factory=dict)
    stop_on_criterion: bool = True  # stop once the MSE is under stop_mse (false: fly all iterations)


@dataclass(frozen=True)
class Safety:
    fence_min: tuple[float, float, float]  # mission frame, m
    fence_max: tuple[float, float, float]
    max_correction: float  # m, |u_k - reference| per row
    max_step: float  # m between consecutive rows
    max_speed: float  # m/s: row step times waypoint rate
    max_tracking_error: float  # m: abort the repetition beyond this
    on_violation: str  # refuse | clip
    on_abort: str  # return | land: after an aborted repetition (fence left, error over the limit)
    on_interrupt: str  # land | hold: after Ctrl-C or SIGTERM


@dataclass(frozen=True)
class Mission:
    name: str
    description: str
    source: Path
    frame: str  # enu | ned
    generator: str
    times: np.ndarray  # sample times t_sigma of the rows
    rows: np.ndarray  # (N, 4): x, y, z, yaw (rad) in the mission frame
    timing: Timing
    learning: Learning
    safety: Safety
    # takeoff: positions are relative to where the vehicle stood when it armed (heights above that
    # ground); local: the autopilot's local frame as it is (a motion-capture room whose origin is
    # surveyed).
    origin: str = "takeoff"

    @property
    def duration(self) -> float:
        """Seconds of streaming the table: every row held 1/waypoint_rate."""
        return len(self.rows) / self.timing.waypoint_rate

    def rows_ned(self) -> np.ndarray:
        """The reference as (N, 4) NED rows (x north, y east, z down, yaw from north clockwise)."""
        return to_ned(self.rows, self.frame)

    def summary(self) -> dict[str, Any]:
        lo, hi = self.rows[:, :3].min(axis=0), self.rows[:, :3].max(axis=0)
        return {
            "name": self.name,
            "file": str(self.source),
            "frame": self.frame,
            "origin": self.origin,
            "reference": self.generator,
            "rows": len(self.rows),
            "waypoint_rate": self.timing.waypoint_rate,
            "setpoint_rate": self.timing.setpoint_rate,
            "duration_s": self.duration,
            "extent_min": [round(float(v), 4) for v in lo],
            "extent_max": [round(float(v), 4) for v in hi],
            "law": self.learning.law,
            "gain": list(self.learning.gain),
            "stop_mse": self.learning.stop_mse,
            "iterations": self.learning.iterations,
            "stop_on_criterion": self.learning.stop_on_criterion,
            "options": self.learning.options,
        }


# ---- reference generators ---------------------------------------------------------------------


def _lemniscate(t, p):
    w, a = p["omega"], p["amplitude"]
    x = p["center"][0] + a * np.sin(w * t)
    y = p["center"][1] + a * np.sin(w * t) * np.cos(w * t)
    return np.c_[x, y, np.full_like(t, p["z"]), np.full_like(t, math.radians(p["yaw_deg"]))]


def _circle(t, p):
    w, r = p["omega"], p["radius"]
    angle = w * t
    x = p["center"][0] + r * np.cos(angle)
    y = p["center"][1] + r * np.sin(angle)
    if p["face_along_path"]:
        yaw = angle + math.copysign(math.pi / 2, w)
    else:
        yaw = np.full_like(t, math.radians(p["yaw_deg"]))
    return np.c_[x, y, np.full_like(t, p["z"]), yaw]


def _rectangle(t, p):
    """An inspection loop around a width x length box, one lap per `period` seconds, corners included."""
    w, length = p["width"], p["length"]
    cx, cy = p["center"]
    corners = np.array([[-w / 2, -length / 2], [w / 2, -length / 2], [w / 2, length / 2],
                        [-w / 2, length / 2], [-w / 2, -length / 2]]) + (cx, cy)
    edges = np.r_[0.0, np.cumsum(np.hypot(*np.diff(corners, axis=0).T))]
    s = (np.asarray(t) % p["period"]) / p["period"] * edges[-1]
    x = np.interp(s, edges, corners[:, 0])
    y = np.interp(s, edges, corners[:, 1])
    return np.c_[x, y, np.full_like(s, p["z"]), np.full_like(s, math.radians(p["yaw_deg"]))]


def _figure_eight_3d(t, p):
    w, a = p["omega"], p["amplitude"]
    x = p["center"][0] + a * np.sin(w * t)
    y = p["center"][1] + 0.5 * a * np.sin(2 * w * t)
    z = p["z"] + p["z_amplitude"] * np.sin(w * t)
    yaw = np.radians(p["yaw_amplitude_deg"]) * np.sin(w * t)
    return np.c_[x, y, z, yaw]


_CENTER = ("center", "pair", [0.0, 0.0])
GENERATORS: dict[str, tuple[Callable, tuple]] = {
    # name: (function, parameters as (key, kind, default); default None means required)
    "lemniscate": (_lemniscate, (("amplitude", "positive", 1.0), ("omega", "positive", 0.3), ("z", "number", None),
                                 ("yaw_deg", "number", 0.0), _CENTER)),
    "circle": (_circle, (("radius", "positive", 1.0), ("omega", "nonzero", 0.3), ("z", "number", None),
                         ("yaw_deg", "number", 0.0), ("face_along_path", "bool", False), _CENTER)),
    "rectangle": (_rectangle, (("width", "positive", 2.0), ("length", "positive", 1.0), ("period", "positive", 20.0),
                               ("z", "number", None), ("yaw_deg", "number", 0.0), _CENTER)),
    "figure-eight-3d": (_figure_eight_3d, (("amplitude", "positive", 1.0), ("omega", "positive", 0.3),
                                           ("z", "number", None), ("z_amplitude", "number", 0.3),
                                           ("yaw_amplitude_deg", "number", 30.0), _CENTER)),
}
LAWS = laws.LAWS  # the laws laws.next_table implements; their options are checked at load time too


# ---- validation with line numbers -------------------------------------------------------------


class _Doc:
    """A YAML document as plain data plus the line of every key path, for error messages."""

    MAX_NODES = 100_000  # a mission is a few hundred nodes; aliases must not expand beyond this

    def __init__(self, text: str, source: Path):
        self.source = source
        self.lines: dict[tuple, int] = {}
        self._nodes = 0
        self._open: set[int] = set()  # collection nodes being built: an alias to one of them is a cycle
        loader = None
        try:
            loader = yaml.SafeLoader(text)  # the reader checks the characters here already
            node = loader.get_single_node()
            self.data = self._build(node, (), loader) if node is not None else None
        except yaml.MarkedYAMLError as problem:
            mark = problem.problem_mark or problem.context_mark
            line = mark.line + 1 if mark else 1
            context = ""
            if problem.context and problem.context_mark and problem.context_mark is not mark:
                context = f" ({problem.context} at line {problem.context_mark.line + 1})"
            raise MissionError(f"{source}:{line}: not valid YAML: {problem.problem}{context}") from None
        except yaml.reader.ReaderError as problem:
            line = text.count("\n", 0, max(problem.position, 0)) + 1 if isinstance(text, str) else 1
            char = f"U+{problem.character:04X}" if isinstance(problem.character, int) else repr(problem.character)
            raise MissionError(f"{source}:{line}: not valid YAML: character {char} is not allowed "
                               f"({problem.reason})") from None
        except yaml.YAMLError as problem:
            raise MissionError(f"{source}:1: not valid YAML: {problem}") from None
        except RecursionError:
            raise MissionError(f"{source}:1: not valid YAML: nested too deeply") from None
        finally:
            if loader is not None:
                loader.dispose()

    def _where(self, path: tuple) -> str:
        # a key with a line break or control character would break the one-line message: quote it
        return ".".join(str(p) if str(p).isprintable() else repr(p) for p in path) or "(top level)"

    def _build(self, node, path, loader):
        self.lines.setdefault(path, node.start_mark.line + 1)
        self._nodes += 1
        if self._nodes > self.MAX_NODES:
            raise MissionError(f"{self.source}:{node.start_mark.line + 1}: {self._where(path)}: "
                               f"more than {self.MAX_NODES} values (aliases expanding?): write the mission out")
        if isinstance(node, (yaml.MappingNode, yaml.SequenceNode)):
            plain = "tag:yaml.org,2002:map" if isinstance(node, yaml.MappingNode) else "tag:yaml.org,2002:seq"
            if node.tag != plain:
                raise MissionError(f"{self.source}:{node.start_mark.line + 1}: {self._where(path)}: the tag "
                                   f"{node.tag} is not allowed (missions are plain data: remove the tag)")
            if id(node) in self._open:
                raise MissionError(f"{self.source}:{node.start_mark.line + 1}: {self._where(path)}: "
                                   f"an alias refers to a value that contains it (write the value out)")
            self._open.add(id(node))
            try:
                return self._build_collection(node, path, loader)
            finally:
                self._open.discard(id(node))
        return self._scalar(node, path, loader)

    def _scalar(self, node, path, loader):
        """A scalar's value: text its type cannot read (2001-13-45, !!int foo) is the mission's error."""
        line = node.start_mark.line + 1
        text = node.value
        shown = repr(text) if len(text) <= 40 else f"{text[:40]!r}... ({len(text)} characters)"
        try:
            value = loader.construct_object(node)
        except (ValueError, TypeError, AttributeError, KeyError, OverflowError):  # PyYAML's own, unwrapped
            raise MissionError(f"{self.source}:{line}: {self._where(path)}: {shown} is not a valid "
                               f"{node.tag.rsplit(':', 1)[-1]} (quote it if it is text)") from None
        if isinstance(value, int) and value.bit_length() > 1024:  # beyond any float; str() of it may fail
            raise MissionError(f"{self.source}:{line}: {self._where(path)}: expected a finite number, "
                               f"got a too large integer {shown}")
        return value

    def _build_collection(self, node, path, loader):
        if isinstance(node, yaml.MappingNode):
            out = {}
            for key_node, value_node in node.value:
                line = key_node.start_mark.line + 1
                if not isinstance(key_node, yaml.ScalarNode):
                    raise MissionError(f"{self.source}:{line}: {self._where(path)}: keys must be names, "
                                       f"not a {'list' if isinstance(key_node, yaml.SequenceNode) else 'mapping'}")
                key = self._scalar(key_node, path, loader)
                if not isinstance(key, str):
                    raise MissionError(f"{self.source}:{line}: {self._where(path)}: keys must be names, "
                                       f"not {key!r}")
                if key in out:
                    raise MissionError(f"{self.source}:{line}: {self._where(path + (key,))}: given twice")
                self.lines[path + (key,)] = line  # errors about a key point at the key, not at its value
                out[key] = self._build(value_node, path + (key,), loader)
            return out
        return [self._build(item, path + (i,), loader) for i, item in enumerate(node.value)]

    def error(self, path: tuple, message: str) -> MissionError:
        probe = path
        while probe and probe not in self.lines:
            probe = probe[:-1]
        line = self.lines.get(probe, 1)
        return MissionError(f"{self.source}:{line}: {self._where(path)}: {message}")


class _Section:
    """Reads one mapping of the document, checking types and ranges, then that nothing is left over."""

    def __init__(self, doc: _Doc, value: Any, path: tuple):
        self.doc, self.path = doc, path
        if value is None:
            value = {}
        if not isinstance(value, dict):
            raise doc.error(path, f"expected a mapping of keys, got {_describe(value)}")
        self.value = value
        self.used: set[str] = set()

    def section(self, key: str, required: bool = True) -> "_Section":
        if required and key not in self.value:
            raise self.doc.error(self.path + (key,), "missing (this section is required)")
        self.used.add(key)
        return _Section(self.doc, self.value.get(key), self.path + (key,))

    def get(self, key: str, kind: str, default: Any = None, low=None, high=None, choices=None) -> Any:
        path = self.path + (key,)
        self.used.add(key)
        if key not in self.value or self.value[key] is None:
            if default is None:
                expected = f"one of: {', '.join(choices)}" if choices else _KIND_TEXT.get(kind, kind)
                raise self.doc.error(path, f"missing (expected {expected})")
            return default
        value = _coerce(self.doc, path, self.value[key], kind, choices)
        for v in value if isinstance(value, tuple) else (value,):
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                if low is not None and v < low or high is not None and v > high:
                    expected = (f"{low} to {high}" if low is not None and high is not None
                                else f"at least {low}" if low is not None else f"at most {high}")
                    raise self.doc.error(path, f"{v} is out of range (expected {expected})")
        return value

    def finish(self) -> None:
        unknown = sorted(set(self.value) - self.used)
        if unknown:
            known = ", ".join(sorted(self.used))
            raise self.doc.error(self.path + (unknown[0],), f"unknown key (known here: {known})")


_KIND_TEXT = {
    "number": "a number", "positive": "a number > 0", "nonzero": "a non-zero number", "int": "a whole number",
    "str": "text", "bool": "true or false", "pair": "a list of 2 numbers", "triple": "a list of 3 numbers",
    "gain": "a list of 4 numbers (x, y, z, yaw)", "mapping": "a mapping",
}


def _describe(value: Any) -> str:
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)} items"
    if isinstance(value, dict):
        return "a mapping"
    return f"{value!r} ({type(value).__name__})"


def _number(doc, path, value) -> float:
    if isinstance(value, str):
        try:
            number = float(value)
        except ValueError:
            number = None
        if number is not None and not math.isfinite(number):
            raise doc.error(path, f"expected a finite number, got {value!r} (text to YAML; and NaN or infinity "
                                  f"cannot fly)")
        if number is not None:  # YAML 1.1 reads 1e9 as text: its exponent needs a dot, 1.0e9
            raise doc.error(path, f"expected a number, got {value!r}, which YAML reads as text: write "
                                  f"{number!r} (an exponent needs a dot before it, e.g. 1.0e9)")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise doc.error(path, f"expected a number, got {_describe(value)}")
    try:
        number = float(value)
    except OverflowError:
        raise doc.error(path, "expected a finite number, got a too large integer") from None
    if not math.isfinite(number):
        raise doc.error(path, f"expected a finite number, got {value}")
    return number


def _coerce(doc, path, value, kind, choices):
    if kind in ("number", "positive", "nonzero"):
        v = _number(doc, path, value)
        if kind == "positive" and v <= 0:
            raise doc.error(path, f"must be > 0, got {v}")
        if kind == "nonzero" and v == 0:
            raise doc.error(path, "must not be 0")
        return v
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise doc.error(path, f"expected a whole number, got {_describe(value)}")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise doc.error(path, f"expected true or false, got {_describe(value)}")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise doc.error(path, f"expected text, got {_describe(value)}")
        if choices and value not in choices:
            raise doc.error(path, f"{value!r} is not one of: {', '.join(choices)}")
        return value
    if kind in ("pair", "triple", "gain"):
        n = {"pair": 2, "triple": 3, "gain": 4}[kind]
        if not isinstance(value, list) or len(value) != n:
            raise doc.error(path, f"expected {_KIND_TEXT[kind]}, got {_describe(value)}")
        return tuple(_number(doc, path + (i,), v) for i, v in enumerate(value))
    raise AssertionError(kind)


# ---- loading ----------------------------------------------------------------------------------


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
    if path.suffix in (".yaml", ".yml") or exists:
        if not is_file:
            raise MissionError(f"{_one_line(str(path))}: no such mission file")
        return path
    bundled = bundled_missions()
    if name_or_path in bundled:
        return bundled[name_or_path]
    raise MissionError(f"no mission named {name_or_path!r}: give a file path or one of "
                       f"{', '.join(sorted(bundled))} (see 'ilc-companion missions')")


def load_mission(name_or_path: str) -> Mission:
    source = resolve(name_or_path)
    try:
        with open(source, "rb") as handle:
            raw = handle.read(MISSION_FILE_LIMIT + 1)
        text = raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as problem:
        raise MissionError(f"{source}: cannot read: {problem}") from None
    if len(raw) > MISSION_FILE_LIMIT:
        raise MissionError(f"{source}: over {MISSION_FILE_LIMIT // 2**20} MiB, not a mission (a reference that "
                           f"large goes in a CSV table: reference.generator csv)")
    return parse_mission(text, source)


def parse_mission(text: str, source: Path) -> Mission:
    doc = _Doc(text, source)
    if doc.data is None:
        raise MissionError(f"{source}:1: (top level): the file is empty (write a mission; see the bundled "
                           f"lemniscate.yaml)")
    top = _Section(doc, doc.data, ())
    name = top.get("name", "str", default=source.stem)
    if not name.strip() or name in (".", "..") or any(c in name for c in "/\\") or not name.isprintable():
        raise doc.error(("name",), f"{name!r} cannot name a run directory (write letters, digits, - or _)")
    if len(name.encode("utf-8")) > MAX_NAME_BYTES:  # run directories add a time stamp; file names stop at 255
        raise doc.error(("name",), f"{len(name)} characters are too long to name a run directory: at most "
                                   f"{MAX_NAME_BYTES} bytes")
    description = top.get("description", "str", default="")
    frame = top.get("frame", "str", choices=FRAMES)
    origin = top.get("origin", "str", default="takeoff", choices=ORIGINS)
    times, rows, generator = _reference(doc, top.section("reference"), source)
    timing = _timing(top.section("timing"))
    learning = _learning(top.section("learning"))
    safety = _safety(top.section("safety"))
    top.finish()
    mission = Mission(name, description, source, frame, generator, times, rows, timing, learning, safety, origin)
    _check_mission(doc, mission)
    return mission


def _reference(doc: _Doc, ref: _Section, source: Path):
    generator = ref.get("generator", "str", choices=tuple(GENERATORS) + ("csv",))
    if generator == "csv":
        file = ref.get("file", "str")
        ref.finish()
        times, rows = _read_csv(doc, ref.path + ("file",), (source.parent / file))
        return times, rows, f"csv:{file}"
    times = _sample_times(doc, ref.section("samples"))
    function, spec = GENERATORS[generator]
    params_section = ref.section("parameters")
    params = {}
    for key, kind, default in spec:
        params[key] = params_section.get(key, kind, default=default)
    params_section.finish()
    ref.finish()
    with np.errstate(all="ignore"):  # huge parameters overflow: refused just below, not warned about
        rows = function(times, params)
    bad = np.flatnonzero(~np.all(np.isfinite(rows), axis=1))
    if bad.size:
        raise doc.error(ref.path + ("parameters",), f"reference row {int(bad[0])} is not finite (at t = "
                                                    f"{times[bad[0]]}): the parameters are too large")
    return times, rows, generator


def _sample_times(doc: _Doc, samples: _Section) -> np.ndarray:
    start = samples.get("start", "number", default=0.0)
    stop = samples.get("stop", "number")
    step = samples.get("step", "positive")
    samples.finish()
    if stop <= start:
        raise doc.error(samples.path + ("stop",), f"must be after start ({start}), got {stop}")
    ratio = (stop - start) / step
    if not math.isfinite(ratio) or ratio >= 100_000:
        raise doc.error(samples.path + ("step",), f"gives {ratio + 1:.0f} rows; at most 100000")
    count = int(math.floor(ratio + 1e-9)) + 1
    times = start + step * np.arange(count)
    if np.any(np.diff(times) <= 0):  # a step below the float resolution at start: t repeats (as for csv)
        raise doc.error(samples.path + ("step",), f"{step} is too small a step from {start}: the sample times "
                                                  f"do not increase")
    return times


def _one_line(text: str) -> str:
    return text if text.isprintable() else repr(text)


MAX_FENCE = 10_000.0  # m from the origin: the fence, and so every row, stays within this
MAX_NAME_BYTES = 200  # a run directory is NAME-YYYYmmdd-HHMMSS[-n]: under the 255 bytes of a file name
MISSION_FILE_LIMIT = 1024 * 1024  # bytes of YAML; the bundled missions are about 2 kB
REFERENCE_FILE_LIMIT = 16 * 1024 * 1024  # bytes; read no more than this of a CSV reference


def _read_csv(doc: _Doc, path: tuple, file: Path):
    """A table of rows: header t,x,y,z[,yaw_deg]; one row per line."""
    shown = _one_line(str(file))  # a name with a line break must not break the message
    if file.exists() and not file.is_file():  # /dev/zero, a FIFO: a read would never end
        raise doc.error(path, f"cannot read the table {shown}: not a regular file (name a CSV table)")
    try:
        with open(file, "rb") as handle:
            raw = handle.read(REFERENCE_FILE_LIMIT + 1)
    except OSError as problem:
        raise doc.error(path, f"cannot read the table {shown}: {problem.strerror or problem}") from None
    if len(raw) > REFERENCE_FILE_LIMIT:
        raise doc.error(path, f"{shown} is over {REFERENCE_FILE_LIMIT // 2**20} MiB: a reference table is at most "
                              f"a few hundred thousand rows")
    try:
        text = raw.decode("utf-8-sig")  # -sig: spreadsheets write a BOM
        lines = list(csv.reader(io.StringIO(text, newline="")))
    except (UnicodeDecodeError, csv.Error, ValueError) as problem:
        raise doc.error(path, f"cannot read the table {shown}: {problem}") from None
    if not lines:
        raise doc.error(path, f"{shown} is empty")
    header = [h.strip() for h in lines[0]]
    if header[:4] != ["t", "x", "y", "z"] or header[4:] not in ([], ["yaw_deg"]):
        raise doc.error(path, f"{shown}:1: header must be t,x,y,z or t,x,y,z,yaw_deg, "
                              f"got {_one_line(','.join(header))}")
    values = []
    for number, line in enumerate(lines[1:], start=2):
        if not line or all(not cell.strip() for cell in line):
            continue
        if len(line) != len(header):
            raise doc.error(path, f"{shown}:{number}: expected {len(header)} columns, got {len(line)}")
        try:
            row = [float(cell) for cell in line]
        except ValueError:
            raise doc.error(path, f"{shown}:{number}: not a number in {_one_line(','.join(line))}") from None
        if not all(math.isfinite(v) for v in row):
            raise doc.error(path, f"{shown}:{number}: values must be finite")
        values.append(row if len(row) == 5 else row + [0.0])
    if len(values) < 2:
        raise doc.error(path, f"{shown}: needs at least 2 rows")
    table = np.array(values)
    if np.any(np.diff(table[:, 0]) <= 0):
        raise doc.error(path, f"{shown}: times in column t must increase")
    table[:, 4] = np.radians(table[:, 4])
    return table[:, 0], table[:, 1:]


def _timing(s: _Section) -> Timing:
    waypoint_rate = s.get("waypoint_rate", "positive", high=50.0)
    setpoint_rate = s.get("setpoint_rate", "positive", default=20.0, low=2.0, high=100.0)
    settle = s.section("settle", required=False)
    timing = Timing(
        waypoint_rate=waypoint_rate,
        setpoint_rate=setpoint_rate,
        settle_position=settle.get("position_tolerance", "positive", default=0.05, high=1.0),
        settle_speed=settle.get("speed_tolerance", "positive", default=0.05, high=1.0),
        settle_drift=settle.get("drift_tolerance", "positive", default=0.003, high=1.0),
        settle_hold=settle.get("hold", "number", default=2.0, low=0.0, high=60.0),
        settle_start=settle.get("start_tolerance", "positive", default=0.0, high=20.0),
        settle_timeout=settle.get("timeout", "positive", default=60.0, high=600.0),
        hover_after=s.get("hover_after", "number", default=2.0, low=0.0, high=60.0),
    )
    settle.finish()
    s.finish()
    if setpoint_rate < waypoint_rate:
        raise s.doc.error(s.path + ("setpoint_rate",),
                          f"{setpoint_rate} Hz is below the waypoint rate {waypoint_rate}: every row must be sent")
    return timing


def _learning(s: _Section) -> Learning:
    law = s.get("law", "str", choices=LAWS)
    gain = s.get("gain", "gain", low=0.0, high=2.0)
    stop_mse = s.get("stop_mse", "positive", high=10.0)
    iterations = s.get("iterations", "int", low=0, high=100)
    stop_on_criterion = s.get("stop_on_criterion", "bool", default=True)
    options_value = s.value.get("options")
    s.used.add("options")
    if options_value is None:
        options_value = {}
    if not isinstance(options_value, dict):
        raise s.doc.error(s.path + ("options",), f"expected a mapping, got {_describe(options_value)}")
    s.finish()
    try:
        laws.resolve_options(law, options_value)  # unknown or out-of-range options: refuse before flying
    except laws.LawError as problem:
        unknown = sorted(set(options_value) - set(laws.OPTIONS.get(law, {})))
        bad = unknown[0] if unknown else next((k for k in options_value if f" {k}" in str(problem)), None)
        raise s.doc.error(s.path + ("options",) + ((bad,) if bad else ()), str(problem)) from None
    return Learning(law, gain, stop_mse, iterations, dict(options_value), stop_on_criterion)


def _safety(s: _Section) -> Safety:
    fence = s.section("fence")
    fence_min = fence.get("min", "triple")
    fence_max = fence.get("max", "triple")
    fence.finish()
    if any(abs(v) > MAX_FENCE for v in fence_min + fence_max):
        raise s.doc.error(fence.path, f"a fence reaches beyond {MAX_FENCE:g} m: no flight room is that large "
                                      f"(min {list(fence_min)}, max {list(fence_max)})")
    if any(lo >= hi for lo, hi in zip(fence_min, fence_max)):
        raise s.doc.error(fence.path + ("max",), f"every max must exceed its min: min {list(fence_min)}, "
                                                 f"max {list(fence_max)}")
    safety = Safety(
        fence_min=fence_min,
        fence_max=fence_max,
        max_correction=s.get("max_correction", "positive", default=0.5, high=10.0),
        max_step=s.get("max_step", "positive", default=0.5, high=10.0),
        max_speed=s.get("max_speed", "positive", default=2.0, high=20.0),
        max_tracking_error=s.get("max_tracking_error", "positive", default=1.0, high=20.0),
        on_violation=s.get("on_violation", "str", default="refuse", choices=("refuse", "clip")),
        on_abort=s.get("on_abort", "str", default="return", choices=("return", "land")),
        on_interrupt=s.get("on_interrupt", "str", default="land", choices=("land", "hold")),
    )
    s.finish()
    return safety


def _check_mission(doc: _Doc, m: Mission) -> None:
    lo, hi = np.array(m.safety.fence_min), np.array(m.safety.fence_max)
    # The ground is z = 0 (the take-off point, or the local origin): up is +z in ENU, -z in NED.
    up = 1.0 if m.frame == "enu" else -1.0
    floor = lo[2] if m.frame == "enu" else -hi[2]
    if floor < 0:
        key = "min" if m.frame == "enu" else "max"
        axis, fix = ("up is +z", "0 or above") if up > 0 else ("NED: down is +z", "0 or below")
        raise doc.error(("safety", "fence", key), f"the fence's floor is {-floor:g} m below the ground (z = 0 is the "
                                                   f"ground; {axis}): put fence.{key} z at {fix}")
    height = up * m.rows[:, 2]
    below = np.flatnonzero(height <= 0)
    if below.size:
        j = int(below[0])
        where = "on" if height[j] == 0 else "below"
        axis = "up is +z" if up > 0 else "NED: down is +z, so heights are negative"
        raise doc.error(("reference",), f"reference row {j} is at z = {m.rows[j, 2]:g}, {where} the ground "
                                        f"(z = 0; {axis}): move the path above it")
    outside = np.flatnonzero(np.any((m.rows[:, :3] < lo) | (m.rows[:, :3] > hi), axis=1))
    if outside.size:
        j = int(outside[0])
        raise doc.error(("safety", "fence"), f"reference row {j} at {[round(float(v), 3) for v in m.rows[j, :3]]} is outside "
                                             f"the fence; widen the fence or move the path")
    with np.errstate(over="ignore"):  # rows 1e200 apart inside a fence of 1e300: inf, refused below
        steps = np.linalg.norm(np.diff(m.rows[:, :3], axis=0), axis=1)
    if steps.size and steps.max() * m.timing.waypoint_rate > m.safety.max_speed:
        j = int(steps.argmax())
        raise doc.error(("safety", "max_speed"), f"rows {j}->{j + 1} need {steps[j] * m.timing.waypoint_rate:.2f} m/s "
                                                 f"at {m.timing.waypoint_rate} waypoints/s, over max_speed "
                                                 f"{m.safety.max_speed}")
    if steps.size and steps.max() > m.safety.max_step:
        j = int(steps.argmax())
        raise doc.error(("safety", "max_step"), f"rows {j}->{j + 1} are {steps[j]:.3f} m apart, over max_step "
                                                f"{m.safety.max_step}")
