"""A sweep's spec: the base mission, the plant, and the axes a trial varies, read from YAML with
the line of every key (the mission reader's), each key declared as a Setting.

    mission: lemniscate          # a bundled name, or a path relative to the spec
    iterations: 3                # learning iterations per trial (default: the mission's)
    plant: in-process            # in-process | mavlink (the bundled SITL, one per trial) | connect
    connect: [udpin:0.0.0.0:14540]   # plant connect: the vehicles, each flies one trial at a time
    timeout: 60                  # s each trial waits for its vehicle (fly --timeout)
    search: grid                 # grid: every combination; random: `draws` of them; tune: Ray Tune
    rank_by: mse-last            # mse-last | mse-best | mse-at-K | mse-sum | rms-last: what ranks them
    axes:
      law: [p-type, norm-optimal]
      gain: [0.2, 0.5]           # as fly --gain: one number for the learned axes, or four
      seed: {from: 0, to: 8}     # the plant's noise seed; wind: [calm, lab]; speed: [0.5, 1.0]
      options.weight: [0.01, 0.1]    # a law option; set.KEY.PATH: any mission key
"""

from __future__ import annotations

import importlib
import itertools
import json
import math
import random
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import BadInput
from ..missions import MissionError, Override, load_mission
from ..missions.document import Document, Section
from ..settings import Setting, SettingError

PLANTS = ("in-process", "mavlink", "connect")
SEARCHES = ("grid", "random", "tune")
SPEC_FILE_LIMIT = 1024 * 1024
MAX_TRIALS = 100_000
_RANK = re.compile(r"^(mse-last|mse-best|mse-sum|rms-last|mse-at-(\d+))$")

KEYS = {s.name: s for s in (
    Setting("mission", "str", None, help="the base mission: a bundled name, or a path relative to the spec"),
    Setting("iterations", "int", -1, help="learning iterations per trial", low=-1, high=100,
            default_text="the mission's"),
    Setting("plant", "str", "in-process", choices=PLANTS, help="what flies each trial"),
    Setting("connect", "texts", (), help="with plant connect: the vehicles, each flies one trial at a time"),
    Setting("timeout", "positive", 60.0, "s", "what each trial waits for its vehicle, as fly --timeout", high=3600.0),
    Setting("search", "str", "grid", choices=SEARCHES, help="every combination, random draws, or Ray Tune"),
    Setting("draws", "int", 10, help="random: how many configurations are drawn", low=1, high=MAX_TRIALS),
    Setting("random_seed", "int", 0, help="random and tune: the seed of the draws", low=0),
    Setting("rank_by", "str", "mse-last", help="what ranks configurations: mse-last, mse-best, mse-at-K, mse-sum "
                                                "(over the session's flights: how fast it learns), rms-last"),
    Setting("wind", "str", "lab", help="the bundled SITL's disturbance profile, unless an axis varies it"),
    Setting("seed", "int", 0, help="the bundled SITL's noise seed, unless an axis varies it", low=0),
    Setting("samples", "int", 8, help="tune: configurations tried", low=1, high=10_000),
    Setting("grace", "int", 1, help="tune: flights before early stopping may end a configuration", low=1,
            high=100),
    Setting("scheduler", "str", "asha", choices=("asha", "fifo"),
            help="tune: asha stops poor configurations early; fifo flies every one to the end"),
)}
AXIS_NAMES = "law, gain, seed, wind, speed, options.NAME, set.KEY.PATH"


class SweepSpecError(BadInput):
    """A spec that cannot be swept, with the file, line and key of the problem."""


@dataclass(frozen=True)
class Axis:
    name: str  # law | gain | seed | wind | speed | options.NAME | set.KEY.PATH
    values: tuple = ()  # grid and random: the values; tune: a range instead
    low: float | None = None
    high: float | None = None
    log: bool = False

    @property
    def is_range(self) -> bool:
        return self.low is not None


@dataclass(frozen=True)
class Spec:
    source: Path
    mission: str  # resolved: a bundled name or an absolute path
    iterations: int | None
    plant: str
    connect: tuple[str, ...]
    search: str
    draws: int
    random_seed: int
    rank_by: str
    wind: str
    seed: int
    axes: tuple[Axis, ...]
    timeout: float = 60.0
    samples: int = 8
    grace: int = 1
    scheduler: str = "asha"
    text: str = field(default="", repr=False)  # the spec as written, kept in the sweep's folder

    def trials(self) -> list[dict[str, Any]]:
        """Every trial's settings (axis name -> value), in a fixed order: a grid's combinations,
        or `draws` random ones (a range axis drawn uniformly, or log-uniformly)."""
        names = [a.name for a in self.axes]
        draw = random.Random(self.random_seed)
        if self.search == "grid" or not any(a.is_range for a in self.axes):
            grid = _unique(dict(zip(names, combo)) for combo in itertools.product(*(a.values for a in self.axes)))
            # random over lists only: distinct draws from the grid (a repeated trial would fly the same flights)
            return grid if self.search == "grid" else draw.sample(grid, min(self.draws, len(grid)))
        return _unique({a.name: _drawn(a, draw) for a in self.axes} for _ in range(self.draws))

    def rank_iteration(self) -> int | None:
        match = _RANK.match(self.rank_by)
        return int(match.group(2)) if match and match.group(2) else None


def _unique(trials) -> list[dict]:
    """The trials in order, each setting once (`seed: [0, 0]` is one trial)."""
    seen, kept = set(), []
    for trial in trials:
        key = json.dumps(trial, sort_keys=True)
        if key not in seen:
            seen.add(key)
            kept.append(trial)
    return kept


def _drawn(axis: Axis, draw: random.Random):
    if not axis.is_range:
        return draw.choice(axis.values)
    if axis.log:
        return math.exp(draw.uniform(math.log(axis.low), math.log(axis.high)))
    return draw.uniform(axis.low, axis.high)


def load_spec(path: str | Path) -> Spec:
    source = Path(path)
    try:
        raw = source.read_bytes()[:SPEC_FILE_LIMIT + 1]
        text = raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as problem:
        raise SweepSpecError(f"{source}: cannot read the sweep spec ({getattr(problem, 'strerror', None) or problem})"
                             f"; give a YAML file (see docs/sweeps.md)") from None
    if len(raw) > SPEC_FILE_LIMIT:
        raise SweepSpecError(f"{source}: over {SPEC_FILE_LIMIT // 2**20} MiB, not a sweep spec")
    try:
        return _parse(text, source)
    except MissionError as problem:  # the mission reader's messages: file:line: key: problem
        raise SweepSpecError(str(problem)) from None


def _parse(text: str, source: Path) -> Spec:
    doc = Document(text, source)
    if not isinstance(doc.data, dict):
        raise doc.error((), "a sweep spec is a mapping of keys: mission, plant, axes, ... (see docs/sweeps.md)")
    top = Section(doc, doc.data, ())
    read = {name: top.read_setting(setting) for name, setting in KEYS.items()}
    axes_value = doc.data.get("axes")
    top.used.add("axes")
    top.finish()
    mission = read["mission"]
    relative = source.parent / mission
    if relative.suffix.lower() in (".yaml", ".yml", ".csv") or relative.exists():
        mission = str(relative.resolve())
    if not _RANK.match(read["rank_by"]):
        raise doc.error(("rank_by",), f"{read['rank_by']!r} is not one of: mse-last, mse-best, mse-sum, rms-last, "
                                      f"mse-at-K (K an iteration, e.g. mse-at-3)")
    if read["plant"] == "connect" and not read["connect"]:
        raise doc.error(("connect",), "plant connect needs the vehicles: connect: [udpin:0.0.0.0:14540, ...]")
    if read["plant"] != "connect" and read["connect"]:
        raise doc.error(("connect",), f"given with plant {read['plant']}: set plant: connect to fly those vehicles")
    axes = _axes(doc, axes_value, read["search"])
    _check_no_axis_sets_another(doc, axes)
    _check_winds(doc, read["wind"], next((a for a in axes if a.name == "wind"), None))
    spec = Spec(source, mission, None if read["iterations"] < 0 else read["iterations"], read["plant"],
                tuple(read["connect"]), read["search"], read["draws"], read["random_seed"], read["rank_by"],
                read["wind"], read["seed"], axes, read["timeout"], read["samples"], read["grace"], read["scheduler"],
                text)
    if spec.search == "grid" and math.prod(len(a.values) for a in axes) > MAX_TRIALS:
        raise doc.error(("axes",), f"the grid has {math.prod(len(a.values) for a in axes)} trials, over "
                                   f"{MAX_TRIALS}: use search: random with draws")
    try:
        base = load_mission(spec.mission)
    except MissionError as problem:
        raise doc.error(("mission",), f"the base mission does not load: {problem}") from None
    flights = (base.learning.iterations if spec.iterations is None else spec.iterations) + 1
    if spec.rank_iteration() is not None and spec.rank_iteration() >= flights:
        raise doc.error(("rank_by",), f"{spec.rank_by}: a trial flies {flights} flights, iterations 0 to "
                                      f"{flights - 1}: rank by one of them, or give more iterations")
    return spec


# What each axis sets, so that two axes never set one key (the later would silently win). The law
# axis sets only the law: a gain or an option axis beside it sets those as fly --law --gain does.
def _keys_set(name: str) -> set[str]:
    if name in ("gain", "law"):
        return {"learning." + name}
    if name == "speed":
        return {"timing.waypoint_rate", "timing.setpoint_rate"}
    if name.startswith("options."):
        return {"learning." + name}
    return {name[4:]} if name.startswith("set.") else set()


def _check_no_axis_sets_another(doc: Document, axes: tuple[Axis, ...]) -> None:
    for i, first in enumerate(axes):
        for second in axes[i + 1:]:
            for a in _keys_set(first.name):
                for b in _keys_set(second.name):
                    if a == b or b.startswith(a + ".") or a.startswith(b + "."):
                        raise doc.error(("axes", second.name), f"sets {b}, which the axis {first.name} sets too: "
                                                               f"keep one of them")


def _check_winds(doc: Document, wind: str, axis: Axis | None) -> None:
    """The bundled SITL's profiles, where this copy has the SITL: looked up as `fly --plant
    in-process` loads it, by name at run time (the companion never depends on it)."""
    try:
        PROFILES = importlib.import_module("sitl.profiles").PROFILES
    except ImportError:
        return
    for path, value in [(("wind",), wind)] + [(("axes", "wind", i), v) for i, v in enumerate(axis.values if axis
                                                                                            else ())]:
        if value not in PROFILES:
            raise doc.error(path, f"{value!r} is not one of the bundled SITL's profiles: {', '.join(PROFILES)}")


def _axes(doc: Document, value: Any, search: str) -> tuple[Axis, ...]:
    if value is None:
        return ()
    if not isinstance(value, dict):
        raise doc.error(("axes",), f"expected a mapping of axes ({AXIS_NAMES}) to their values")
    axes = []
    for name, values in value.items():
        path = ("axes", name)
        if name not in ("law", "gain", "seed", "wind", "speed") and not re.match(r"^(options|set)\.\w", name):
            raise doc.error(path, f"no such axis: the axes are {AXIS_NAMES}")
        if isinstance(values, dict) and set(values) <= {"from", "to"} and {"from", "to"} <= set(values):
            try:
                low, high = (Setting("range", "int", None, low=0).check(values[k]) for k in ("from", "to"))
            except SettingError as problem:
                raise doc.error(path, f"from/to: {problem}") from None
            if high < low or high - low >= MAX_TRIALS:
                raise doc.error(path, f"from {low} to {high}: give to >= from, at most {MAX_TRIALS} values")
            axes.append(Axis(name, tuple(range(low, high + 1))))
        elif isinstance(values, dict):
            axes.append(_range_axis(doc, path, name, values, search))
        elif isinstance(values, list) and values:
            axes.append(Axis(name, tuple(_checked_value(doc, path + (i,), name, v) for i, v in enumerate(values))))
        else:
            raise doc.error(path, "expected a list of values, {from: A, to: B} (whole numbers), or, for random and "
                                  "tune, {low: A, high: B, log: false}")
    return tuple(axes)


def _range_axis(doc: Document, path: tuple, name: str, values: dict, search: str) -> Axis:
    if search == "grid":
        raise doc.error(path, "a range {low, high} is drawn from: use search: random or tune, or list the values")
    unknown = set(values) - {"low", "high", "log"}
    if unknown or not {"low", "high"} <= set(values):
        raise doc.error(path, "a range is {low: A, high: B} with log: true or false")
    try:
        low, high = (Setting(k, "number", None).check(values[k]) for k in ("low", "high"))
        log = Setting("log", "bool", False).check(values.get("log", False))
    except SettingError as problem:
        raise doc.error(path, str(problem)) from None
    if not low < high or (log and low <= 0):
        raise doc.error(path, f"low {low} must be below high {high}" + (", both above 0 with log" if log else ""))
    if not math.isfinite(high - low) or max(abs(low), abs(high)) > 1e12:
        raise doc.error(path, f"low {low} to high {high} is too wide to draw from: give at most 1.0e+12 either way")
    if name in ("law", "wind", "seed"):
        raise doc.error(path, f"the {name} axis takes a list of values, not a range")
    return Axis(name, (), low, high, log)


def _checked_value(doc: Document, path: tuple, name: str, value: Any) -> Any:
    """What can be checked of one axis value without its mission (the mission checks the rest)."""
    if not _plain(value):
        raise doc.error(path, f"{value!r} is not a number, text, list or mapping (YAML read a date or time: "
                              f"quote it if it is text)")
    kinds = {"law": Setting("law", "str", None), "wind": Setting("wind", "str", None),
             "seed": Setting("seed", "int", None, low=0), "speed": Setting("speed", "positive", None, high=100.0)}
    try:
        if name in kinds:
            return kinds[name].check(value)
        if name == "gain":
            return Setting("gain", "number", None).check(value) if not isinstance(value, list) else \
                list(Setting("gain", "gain", None).check(value))
    except SettingError as problem:
        raise doc.error(path + problem.inside, str(problem)) from None
    return value


def _plain(value: Any) -> bool:
    if isinstance(value, (list, tuple)):
        return all(_plain(v) for v in value)
    if isinstance(value, dict):
        return all(isinstance(k, str) and _plain(v) for k, v in value.items())
    return value is None or isinstance(value, (str, int, float, bool))


def fly_arguments(spec: Spec, trial: dict[str, Any], out: Path, vehicle: str | None = None) -> list[str]:
    """The `fly` command line of one trial: its run directory goes under `out`; `vehicle` the
    --connect of plant connect."""
    argv = ["--mission", spec.mission, "--out", str(out), "--no-report", "--quiet", "--timeout", repr(spec.timeout),
            "--wind", str(trial.get("wind", spec.wind)), "--seed", str(trial.get("seed", spec.seed))]
    if spec.plant == "in-process":
        argv += ["--plant", "in-process"]
    elif spec.plant == "connect":
        argv += ["--connect", vehicle or spec.connect[0]]
    if spec.iterations is not None:
        argv += ["--iterations", str(spec.iterations)]
    if "law" in trial:
        argv += ["--law", str(trial["law"])]
    if "gain" in trial:
        gain = trial["gain"]
        argv += ["--gain", ",".join(repr(float(g)) for g in gain) if isinstance(gain, list) else repr(float(gain))]
    for name, value in trial.items():
        if name == "speed":  # the rows streamed that much faster; every row still sent
            mission = load_mission(spec.mission)
            rate = mission.timing.waypoint_rate * float(value)
            argv += ["--set", str(Override.of("timing.waypoint_rate", rate, name))]
            if mission.timing.setpoint_rate < rate:
                argv += ["--set", str(Override.of("timing.setpoint_rate", rate, name))]
        elif name.startswith("options."):
            argv += ["--set", str(Override.of("learning." + name, value, name))]
        elif name.startswith("set."):
            argv += ["--set", str(Override.of(name[4:], value, name))]
    return argv
