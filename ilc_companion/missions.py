"""Mission files: the reference trajectory, its timing, and the learning and safety settings.

A mission is YAML (see missions/lemniscate.yaml). Loading validates every key against its
declaration in FIELDS below (the shape's parameters against ilc_companion/shapes, the law's options
against ilc_companion/laws) and reports the first problem as `file:line: key.path: what is wrong
(what to write)`;
nothing flies from a mission that does not load. Values are data only: nothing in a mission file
is ever evaluated as code.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from . import guards, laws, shapes, trajectory
from .errors import BadInput
from .frames import FRAMES, to_ned


class MissionError(BadInput):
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
    interpolation: str = "hold"  # hold | linear | spline: the path between rows (trajectory.py)
    feed_forward: str = "none"  # none | velocity | velocity+acceleration: the path's motion, sent with it
    lead: float = 0.0  # s: each setpoint is the path's point this long ahead of the instant it is sent


@dataclass(frozen=True)
class Learning:
    law: str
    gain: tuple[float, float, float, float]  # Γ over (x, y, z, yaw)
    stop_mse: float  # m^2
    iterations: int  # learning iterations after the baseline flight
    options: dict[str, Any] = field(default_factory=dict)  # as written: the law's defaults fill in the rest
    stop_on_criterion: bool = True  # stop once the MSE is under stop_mse (false: fly all iterations)
    # The speed schedule: factors of the path's speed, slowest first, the last 1.0; each but the
    # last is flown `flights_per_speed` times, learning, before the next takes the correction on.
    speeds: tuple[float, ...] = (1.0,)
    flights_per_speed: int = 2

    def speed_of_flight(self, k: int) -> float:
        """The speed factor flight k (0 the reference) flies at."""
        return self.speeds[min(k // self.flights_per_speed, len(self.speeds) - 1)]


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
    max_acceleration: float = 5.0  # m/s^2 a moving path (linear, spline) may ask of the vehicle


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

    def with_law(self, name: str) -> "Mission":
        """The mission flown by the law `name` (fly --law): its options kept if they fit that law,
        else the law's tuned defaults; and the law's default gain, since the mission's Γ was chosen
        for its own law (the mission's, if the law has none). LawError for a law there is not."""
        if name == self.learning.law:
            return self
        law_class = type(laws.create(name))  # LawError names the laws there are
        try:
            law_class.from_options(self.learning.options)
            options = dict(self.learning.options)
        except laws.LawError:
            options = {}
        too_large = law_class.from_options(options).cost_problem(len(self.rows))
        if too_large:
            raise laws.LawError(f"{too_large}{_other_laws(len(self.rows))}")
        gain = law_class.default_gain or self.learning.gain
        return replace(self, learning=replace(self.learning, law=name, gain=gain, options=options))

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
            "slowest_flight_s": self.duration / min(self.learning.speeds),  # the speed schedule's first stage
            "extent_min": [round(float(v), 4) for v in lo],
            "extent_max": [round(float(v), 4) for v in hi],
            "law": self.learning.law,
            "gain": list(self.learning.gain),
            "stop_mse": self.learning.stop_mse,
            "iterations": self.learning.iterations,
            "stop_on_criterion": self.learning.stop_on_criterion,
            "options": laws.create(self.learning.law, self.learning.options).as_options(),  # what flies
        }


# ---- the fields of a mission file ------------------------------------------------------------


@dataclass(frozen=True)
class Field:
    """One key of a mission file, declared once: the reader checks it against this, `check --fields`
    prints it, and README.md's table of fields is tested against it. A section is a field of kind
    `mapping`; `reference.parameters` and `learning.options` hold the shape's parameters and the
    law's options (ilc_companion/shapes, ilc_companion/laws)."""

    key: str  # its path in the file, e.g. timing.settle.hold
    kind: str  # a key of _KIND_TEXT
    default: Any  # None: the mission must give it, unless `default_text` says where the reader finds one
    unit: str = ""
    help: str = ""
    low: float | None = None  # inclusive bounds of a number (of each number of a list)
    high: float | None = None
    choices: tuple[str, ...] | Callable[[], tuple[str, ...]] | None = None  # a callable: a registry, read when used
    default_text: str = ""  # a default the reader works out (the file's name, the law's gain)

    def allowed(self) -> tuple[str, ...] | None:
        return self.choices() if callable(self.choices) else self.choices

    def default_shown(self) -> str:
        if self.default_text:
            return self.default_text
        if self.default is None:
            return "required"
        if isinstance(self.default, bool):
            return str(self.default).lower()
        if isinstance(self.default, float):
            return f"{self.default:g}"
        if isinstance(self.default, tuple):
            return "[" + ", ".join(f"{v:g}" for v in self.default) + "]"
        return str(self.default) if self.default not in ("", {}) else "none"

    def bounds_shown(self) -> str:
        if self.allowed():
            return "one of: " + ", ".join(self.allowed())
        text = _KIND_TEXT["number" if self.kind == "positive" and self.low is not None else self.kind]
        if self.low is not None and self.high is not None:
            return f"{text}, {self.low:g} to {self.high:g}"
        if self.low is not None:
            return f"{text}, at least {self.low:g}"
        return f"{text}, at most {self.high:g}" if self.high is not None else text


ORIGINS = ("takeoff", "local")
FIELDS: tuple[Field, ...] = (
    Field("name", "str", None, help="names the run directories", default_text="the file's name"),
    Field("description", "str", "", help="what the mission is for, shown by 'ilc-companion missions'"),
    Field("frame", "str", None, choices=FRAMES, help="x east, y north, z up (enu) or x north, y east, z down (ned)"),
    Field("origin", "str", "takeoff", choices=ORIGINS,
          help="positions relative to where the vehicle armed, or the autopilot's local frame as it is"),
    Field("reference", "mapping", None, help="the path: a shape and its sample times, or a CSV table"),
    Field("reference.generator", "str", None, choices=lambda: (*shapes.SHAPES, "csv"),
          help="the shape (its parameters: 'ilc-companion check --fields'), or csv"),
    Field("reference.file", "str", None, default_text="required with csv",
          help="the CSV table t,x,y,z[,yaw_deg], relative to the mission file"),
    Field("reference.parameters", "mapping", None, default_text="required with a shape",
          help="the shape's parameters; those not given are the shape's defaults"),
    Field("reference.samples", "mapping", None, default_text="required with a shape",
          help="sample times t = start, start + step, ... up to stop: one row each"),
    Field("reference.samples.start", "number", 0.0, "s", "time of the first row"),
    Field("reference.samples.stop", "number", None, "s", "time of the last row (included when on the step)"),
    Field("reference.samples.step", "positive", None, "s", "time between rows of the reference"),
    Field("reference.samples.ramp", "number", 0.0, "s", "the shape's clock speeds up from rest over this long "
          "after start and slows to rest over this long before it stops (a fast path that starts and ends at rest)",
          low=0.0),
    Field("reference.samples.dwell", "number", 0.0, "s", "the last rows, this long before stop, rest where the "
          "shape's clock stopped (the vehicle catches up there, so the end of the path is learned too)", low=0.0),
    Field("timing", "mapping", None, help="how fast the table is streamed, and when a hover counts as settled"),
    Field("timing.waypoint_rate", "positive", None, "rows/s", "each row is held 1/waypoint_rate s", high=50.0),
    Field("timing.setpoint_rate", "positive", 20.0, "Hz", "the active row is re-sent at this rate", low=2.0,
          high=100.0),
    Field("timing.settle", "mapping", {}, help="a flight starts once a hover at the start is this still"),
    Field("timing.settle.position_tolerance", "positive", 0.05, "m", "spread of the hover", high=1.0),
    Field("timing.settle.speed_tolerance", "positive", 0.05, "m/s", "every report slower than this", high=1.0),
    Field("timing.settle.drift_tolerance", "positive", 0.003, "m/s", "mean drift over the window", high=1.0),
    Field("timing.settle.hold", "number", 2.0, "s", "the window", low=0.0, high=60.0),
    Field("timing.settle.start_tolerance", "positive", 0.0, "m", "how near the start the hover's mean must be",
          high=20.0, default_text="half max_tracking_error, at least 0.3"),
    Field("timing.settle.timeout", "positive", 60.0, "s", "give up settling after this long; longer than the hold",
          high=600.0),
    Field("timing.hover_after", "number", 2.0, "s", "hover at the first row after the table", low=0.0, high=60.0),
    Field("timing.interpolation", "str", "hold", choices=trajectory.INTERPOLATIONS,
          help="the setpoint between rows: hold each row (a staircase), linear, or a spline through them"),
    Field("timing.feed_forward", "str", "none", choices=trajectory.FEED_FORWARDS,
          help="the path's motion sent with each setpoint (needs linear or spline): the autopilot then need "
               "not lag to move"),
    Field("timing.lead", "number", 0.0, "s", "each setpoint is the path's point this long ahead (needs linear or "
          "spline): gives back the lag a vehicle's own loops keep, which every flight reports", low=0.0, high=2.0),
    Field("learning", "mapping", None, help="the law that rewrites the table between flights, and when to stop"),
    Field("learning.law", "str", None, choices=lambda: tuple(laws.LAWS), help="the learning law"),
    Field("learning.gain", "gain", None, "",
          "Γ over (x, y, z, yaw); its non-zero entries choose the axes learned (yaw: the flown heading's error, "
          "in rad; the MSE and stop_mse stay x, y and z's)",
          low=0.0, high=2.0, default_text="the law's"),
    Field("learning.options", "mapping", {}, help="the law's options; those not given are the law's tuned defaults"),
    Field("learning.stop_mse", "positive", None, "m^2", "the criterion: MSE of a flight's rows", high=10.0),
    Field("learning.iterations", "int", None, "", "learning iterations after the baseline flight", low=0,
          high=laws.MOST_FLIGHTS - 1),
    Field("learning.stop_on_criterion", "bool", True, help="stop once the MSE is under stop_mse (false: fly all)"),
    Field("learning.speeds", "speeds", (1.0,), "", "the speed schedule: factors of the path's speed, slowest first, "
          "ending at 1; a slower stage's correction is carried on to the next"),
    Field("learning.flights_per_speed", "int", 2, "", "flights at each speed before the last", low=1, high=50),
    Field("safety", "mapping", None, help="what a table and a flight must stay within"),
    Field("safety.fence", "mapping", None, help="the box every row and the vehicle stay in"),
    Field("safety.fence.min", "triple", None, "m", "lowest x, y, z (mission frame)"),
    Field("safety.fence.max", "triple", None, "m", "highest x, y, z (mission frame)"),
    Field("safety.max_correction", "positive", 0.5, "m", "a learned row from its reference row", high=10.0),
    Field("safety.max_step", "positive", 0.5, "m", "between consecutive rows", high=10.0),
    Field("safety.max_speed", "positive", 2.0, "m/s", "a row step times the waypoint rate", high=20.0),
    Field("safety.max_acceleration", "positive", 5.0, "m/s^2", "what a moving path (linear, spline) asks of the "
          "vehicle", high=50.0),
    Field("safety.max_tracking_error", "positive", 1.0, "m", "a flight further off its row is aborted", high=20.0),
    Field("safety.on_violation", "str", "refuse", choices=("refuse", "clip"),
          help="a learned table over a limit: stop the session, or clip it back inside"),
    Field("safety.on_abort", "str", "return", choices=("return", "land"),
          help="after an aborted flight: fly back to the first row and land there, or land where it is"),
    Field("safety.on_interrupt", "str", "land", choices=("land", "hold"), help="after Ctrl-C or SIGTERM"),
)
FIELD = {f.key: f for f in FIELDS}


def fields_table() -> list[str]:
    """The mission's fields, its limits, then each shape's parameters and each law's options (with
    the most rows it learns), as Markdown tables."""
    lines = ["| field | unit | default | allowed | what |", "|---|---|---|---|---|"]
    lines += [f"| `{f.key}` | {f.unit} | {f.default_shown()} | {f.bounds_shown()} | {f.help} |" for f in FIELDS]
    lines += ["", "What a mission that loads stays within, whatever its fields say:", "",
              "| limit | at most | why |", "|---|---|---|"]
    lines += [f"| {what} | {value} | {why} |" for what, value, why in _limits()]
    for shape in shapes.SHAPES.values():
        lines += ["", f"`reference.parameters` of `{shape.name}`: {shape.help}", "",
                  "| parameter | unit | default | allowed | what |", "|---|---|---|---|---|"]
        lines += [f"| `{p.name}` | {p.unit} | {Field(p.name, p.kind, p.default).default_shown()} | "
                  f"{Field(p.name, p.kind, None, low=p.low, high=p.high).bounds_shown()} | {p.help} |"
                  for p in shape.parameters]
    for law in laws.LAWS.values():
        gain = f"; Γ {list(law.default_gain)} unless learning.gain is given" if law.default_gain else ""
        tuned = law()
        rows = min(tuned.row_limit(), MAX_ROWS)
        cost = (f"; learns at most {rows} rows{': its step ' + law.max_rows_why if rows == law.max_rows else ''}; "
                f"a step then adds at most {tuned.step_memory(rows) / 2**20:.0f} MiB")
        lines += ["", f"`learning.options` of `{law.name}`{gain}{cost}", ""]
        if not law.options():
            lines.append("(no options)")
            continue
        lines += ["| option | unit | default | allowed | what |", "|---|---|---|---|---|"]
        lines += [f"| `{o.name}` | {o.unit} | {str(o.default).lower() if o.kind is bool else o.default} | "
                  f"{o.bounds()} | {o.help} |" for o in law.options()]
    return lines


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

    def section(self, key: str) -> "_Section":
        """The mapping under `key`, required unless its Field has a default."""
        if FIELD[self._key(key)].default is None and key not in self.value:
            raise self.doc.error(self.path + (key,), "missing (this section is required)")
        self.used.add(key)
        return _Section(self.doc, self.value.get(key), self.path + (key,))

    def read(self, key: str, default: Any = None) -> Any:
        """The value of `key`, checked against its Field; `default` for one the reader works out."""
        spec = FIELD[self._key(key)]
        return self.get(key, spec.kind, spec.default if default is None else default, spec.low, spec.high,
                        spec.allowed())

    def parameter(self, spec: "shapes.Parameter") -> Any:
        return self.get(spec.name, spec.kind, spec.default, spec.low, spec.high)

    def _key(self, key: str) -> str:
        return ".".join(str(p) for p in self.path + (key,))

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
    "speeds": "a list of 1 to 10 increasing numbers in (0, 1], the last 1",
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
        if number is not None:  # YAML 1.1 reads 1e9 as text: its exponent needs a dot and a sign, 1.0e+9
            raise doc.error(path, f"expected a number, got {value!r}, which YAML reads as text: write "
                                  f"{yaml_float(number)} (an exponent needs a dot before it and a sign, "
                                  f"e.g. 1.0e+9)")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise doc.error(path, f"expected a number, got {_describe(value)}")
    try:
        number = float(value)
    except OverflowError:
        raise doc.error(path, "expected a finite number, got a too large integer") from None
    if not math.isfinite(number):
        raise doc.error(path, f"expected a finite number, got {value}")
    return number


def yaml_float(number: float) -> str:
    """`number` written as YAML 1.1 (PyYAML) reads it back, as a float: Python writes 1e-300 and
    1e+20, which YAML reads as text; its floats need a dot in the mantissa and a sign on the
    exponent (1.0e-300, 1.0e+20)."""
    text = repr(float(number))
    mantissa, e, exponent = text.partition("e")
    if not e:
        return text  # 5000.0, 0.0002: Python already writes the dot
    if "." not in mantissa:
        mantissa += ".0"
    return f"{mantissa}e{exponent if exponent[0] in '+-' else '+' + exponent}"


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
    if kind == "speeds":
        if not isinstance(value, list) or not 1 <= len(value) <= 10:
            raise doc.error(path, f"expected {_KIND_TEXT[kind]}, got {_describe(value)}")
        speeds = tuple(_number(doc, path + (i,), v) for i, v in enumerate(value))
        if speeds[-1] != 1.0 or any(not 0 < a < b for a, b in zip(speeds, speeds[1:])) or speeds[0] <= 0:
            raise doc.error(path, f"{list(speeds)}: the factors must rise, each above 0, to a last 1.0 (full speed)")
        return speeds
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
    name = top.read("name", default=source.stem)
    if not name.strip() or name in (".", "..") or any(c in name for c in "/\\") or not name.isprintable():
        raise doc.error(("name",), f"{name!r} cannot name a run directory (write letters, digits, - or _)")
    if len(name.encode("utf-8")) > MAX_NAME_BYTES:  # run directories add a time stamp; file names stop at 255
        raise doc.error(("name",), f"{len(name)} characters are too long to name a run directory: at most "
                                   f"{MAX_NAME_BYTES} bytes")
    description = top.read("description")
    frame = top.read("frame")
    origin = top.read("origin")
    times, rows, generator = _reference(doc, top.section("reference"), source)
    timing = _timing(top.section("timing"))
    learning = _learning(top.section("learning"))
    safety = _safety(top.section("safety"))
    top.finish()
    mission = Mission(name, description, source, frame, generator, times, rows, timing, learning, safety, origin)
    _check_mission(doc, mission)
    return mission


def _reference(doc: _Doc, ref: _Section, source: Path):
    generator = ref.read("generator")
    if generator == "csv":
        file = ref.read("file")
        ref.finish()
        times, rows = _read_csv(doc, ref.path + ("file",), (source.parent / file))
        return times, rows, f"csv:{file}"
    times, shape_times = _sample_times(doc, ref.section("samples"))
    shape = shapes.SHAPES[generator]
    params_section = ref.section("parameters")
    params = {spec.name: params_section.parameter(spec) for spec in shape.parameters}
    params_section.finish()
    ref.finish()
    with np.errstate(all="ignore"):  # huge parameters overflow: refused just below, not warned about
        rows = shape.rows(shape_times, params)
    bad = np.flatnonzero(~np.all(np.isfinite(rows), axis=1))
    if bad.size:
        raise doc.error(ref.path + ("parameters",), f"reference row {int(bad[0])} is not finite (at t = "
                                                    f"{times[bad[0]]}): the parameters are too large")
    return times, rows, generator


def _sample_times(doc: _Doc, samples: _Section) -> tuple[np.ndarray, np.ndarray]:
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
    if not math.isfinite(ratio) or ratio + 1e-9 >= MAX_ROWS:
        raise doc.error(samples.path + ("step",), f"gives {ratio + 1:.0f} rows, over the {MAX_ROWS} a mission "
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
    return (start + ramp * gained((t - start) / ramp) + np.clip(np.minimum(t, stop) - start - ramp, 0.0, None)
            - ramp * gained((t - (stop - ramp)) / ramp))


def _one_line(text: str) -> str:
    return text if text.isprintable() else repr(text)


MAX_FENCE = 10_000.0  # m from the origin: the fence, and so every row, stays within this
# Rows of a reference: each is kept by every flight of the session and written to its tables and
# sampled rows (up to 101 flights); 20000 rows are 400 s at 50 waypoints/s.
MAX_ROWS = 20_000
# Seconds one flight streams its rows (rows / waypoint_rate): a multirotor's battery lasts 15 to 30
# minutes, and the settle, the hover after and the return come on top.
MAX_DURATION = 1800.0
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
                              f"{MAX_ROWS} rows")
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
    count = sum(1 for line in lines[1:] if line and any(cell.strip() for cell in line))
    if count > MAX_ROWS:
        raise doc.error(path, f"{shown} has {count} rows, over the {MAX_ROWS} a mission may have: sample the "
                              f"path more coarsely, or split it into missions")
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


def _learning(s: _Section) -> Learning:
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


def _safety(s: _Section) -> Safety:
    fence = s.section("fence")
    fence_min = fence.read("min")
    fence_max = fence.read("max")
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


def _limits() -> list[tuple[str, str, str]]:
    """(what, its limit, why) of every limit a mission is held to beyond its fields' bounds."""
    return [
        ("rows of the reference", f"{MAX_ROWS}", "every flight keeps and writes them; a law may learn fewer "
                                                  "(learning.options below)"),
        ("seconds one flight streams its rows (rows / waypoint_rate)", f"{MAX_DURATION:g} s",
         "a multirotor's battery lasts 15 to 30 minutes; the settle, the hover after and the return come on top"),
        ("memory one learning step adds", f"{laws.STEP_MEMORY_LIMIT // 2**20} MiB",
         "the vehicle hovers while it runs; a companion computer keeps the rest for the link and the recorder"),
        ("distance of the fence from the origin", f"{MAX_FENCE:g} m", "no flight room is larger"),
        ("size of the mission file", f"{MISSION_FILE_LIMIT // 2**20} MiB", "a reference that large goes in a CSV"),
        ("size of a CSV reference", f"{REFERENCE_FILE_LIMIT // 2**20} MiB", "read no further than this"),
    ]


def _other_laws(rows: int) -> str:
    """' (law X or Y learns N rows)', or nothing when none does."""
    fits = [name for name in laws.LAWS if laws.create(name).cost_problem(rows) is None]
    return f" (fly fewer rows, or the law {' or '.join(fits)})" if fits else " (fly fewer rows)"


def _rounded_up(value: float) -> float:
    """`value` to 3 significant digits, never below it."""
    scale = 10.0 ** (math.floor(math.log10(value)) - 2)
    return math.ceil(value / scale * (1 - 1e-12)) * scale


def _check_mission(doc: _Doc, m: Mission) -> None:
    if m.duration > MAX_DURATION * (1 + 1e-12):
        rate = _rounded_up(len(m.rows) / MAX_DURATION)
        raise doc.error(("timing", "waypoint_rate"), f"{len(m.rows)} rows at {m.timing.waypoint_rate:g} rows/s "
                                                     f"stream for {m.duration:.4g} s, over the {MAX_DURATION:g} s "
                                                     f"one flight may: write a waypoint_rate of at least {rate:g}, or "
                                                     f"fewer rows")
    slowest = min(m.learning.speeds)
    if m.duration / slowest > MAX_DURATION * (1 + 1e-12):
        raise doc.error(("learning", "speeds"), f"at {slowest:g} of its speed the path streams for "
                                                f"{m.duration / slowest:.4g} s, over the {MAX_DURATION:g} s one flight "
                                                f"may: start the schedule at "
                                                f"{_rounded_up(m.duration / MAX_DURATION):g} or faster")
    too_large = laws.create(m.learning.law, m.learning.options).cost_problem(len(m.rows))
    if too_large:
        raise doc.error(("learning", "law"), f"{too_large}{_other_laws(len(m.rows))}")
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
        where = [round(float(v), 3) for v in m.rows[j, :3]]
        raise doc.error(("safety", "fence"), f"reference row {j} at {where} is outside "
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
    reference = np.vstack([m.rows[:1], m.rows])  # the first table: the start at the first row
    too_fast = guards.acceleration_violation(reference, m.safety, m.timing.waypoint_rate, m.timing.interpolation)
    if too_fast:
        raise doc.error(("safety", "max_acceleration"),
                        f"the reference flown as a {m.timing.interpolation} path asks {too_fast.value:.2f} m/s^2 at "
                        f"{too_fast.where}, over max_acceleration {m.safety.max_acceleration:g}: slow the path or "
                        f"raise the limit if the vehicle can")
    jump = guards.lead_violation(reference, m.safety, m.timing.waypoint_rate, m.timing.interpolation, m.timing.lead)
    if jump:
        raise doc.error(("timing", "lead"), f"{m.timing.lead} s: the first setpoint would be {jump.value:.3f} m ahead "
                                            f"of the start, over max_step {m.safety.max_step}: start the path at rest "
                                            f"(reference.samples.ramp) or shorten the lead")
