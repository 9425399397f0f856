"""Iterative Learning Control laws: pure numpy, arrays in and arrays out, no I/O.

A table u is N + 1 rows over (x, y, z, yaw) in the mission frame: row 0 is the start, the point the
vehicle hovers still at before the stream, and rows 1..N are the timed rows. The reference r is the
N timed rows; the first table is u_0 = [r(0); r] (`initial_table`). A flight's positions y are
N + 1 samples too: y(0) at the end of the hover, y(j + 1) at the end of timed row j's hold. An error
e_k is (N, 4): e_k(j) = r(j) - y(j + 1).

One law is one class in a file of this package (its docstring says what it does and when to use
it); its dataclass fields are its options, declared with `option(...)`: default (the tuned value),
bounds, unit and help, once. The mission's `learning.options` are checked against them when the
mission loads (`create`), and `default_gain` is the Γ a mission without `learning.gain` flies.

Every law states what one step costs, checked before the first flight (a vehicle hovers while the
step runs): `step_memory(rows)`, the bytes it adds at its peak for a table of that many rows after
up to MOST_FLIGHTS flights, must stay within STEP_MEMORY_LIMIT, and a law whose time grows fast
with the rows caps them with `max_rows`; `row_limit()` is the most rows it accepts, and
`cost_problem(rows)` says why a table is too large. The base class states a step that holds a few
copies of the table (`table_copies`), as the P-type laws do; a law with matrices of the rows
overrides `step_memory`.

    law = laws.create("norm-optimal", {"weight": 0.02})      # LawError names a bad name or option
    next_table, model = law.next_table(tables, positions, errors, gain, reference)

Adding a law: one file, say ilc_companion/laws/p_type_damped.py,

    from dataclasses import dataclass

    import numpy as np

    from . import Law, check_shapes, initial_table, option, register


    @register
    @dataclass(frozen=True)
    class PTypeDamped(Law):
        \"\"\"u_{k+1} = u_k + Γ e_k - β (u_k - r): P-type that forgets part of what it learned.\"\"\"

        name = "p-type-damped"
        default_gain = (0.2, 0.2, 0.0, 0.0)
        forgetting: float = option(0.05, 0.0, 1.0, "", "share β of the learned correction dropped per flight")

        def learn(self, tables, positions, errors, gain, reference):
            table, error = check_shapes(tables[-1], errors[-1])
            rows = table[1:] + gain * error - self.forgetting * (table[1:] - reference)
            return initial_table(rows), {}

and one line at the end of this file: `from .p_type_damped import PTypeDamped`.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..errors import BadInput, CompanionError
from ..settings import Setting, SettingError

AXES = ("x", "y", "z", "yaw")

# What one learning step may add to the companion's memory: on a companion computer (a Raspberry Pi
# class board, 1 to 4 GB) the rest is the link's, the recorder's and the system's.
STEP_MEMORY_LIMIT = 256 * 2**20
STEP_OVERHEAD = 4 * 2**20  # bytes any step takes beyond its arrays (the interpreter's, numpy's buffers)
MOST_FLIGHTS = 101  # a session's flights at most: the baseline and learning.iterations (at most 100)
ROW_BYTES = 4 * 8  # one row of a table: x, y, z, yaw as doubles


class LawError(CompanionError):
    """A law that cannot compute the next table; `option` names the option at fault, if one is."""

    def __init__(self, message: str, option: str | None = None):
        super().__init__(message)
        self.option = option


class LawOptionError(LawError, BadInput):
    """No such law, or an option it does not take or cannot take that value of: bad input."""


def option(default, low=None, high=None, unit: str = "", help: str = ""):
    """A law's option: a dataclass field with its tuned default, bounds (inclusive), unit and help;
    `Law.options()` declares it as a Setting, of the kind its annotation says."""
    return dataclasses.field(default=default, metadata={"low": low, "high": high, "unit": unit, "help": help})


_OPTION_KINDS = {bool: "bool", int: "int", float: "number"}


@dataclass(frozen=True)
class Law:
    """A learning law with its options set. Subclasses set `name`, may set `default_gain`, declare
    their options as fields with `option(...)` and implement `learn`."""

    name: ClassVar[str]
    # Γ over (x, y, z, yaw) a mission without learning.gain flies; None: the mission must give one.
    default_gain: ClassVar[tuple[float, float, float, float] | None] = None
    # The most rows of a table a step is allowed for beyond what its memory allows, where its time
    # grows fast with the rows; None: as many as STEP_MEMORY_LIMIT allows.
    max_rows: ClassVar[int | None] = None
    table_copies: ClassVar[int] = 8  # tables (N + 1 rows) the base step_memory says a step holds at once
    max_rows_why: ClassVar[str] = ""  # what max_rows keeps short, for the message that refuses a table

    @classmethod
    def options(cls) -> tuple[Setting, ...]:
        kinds = typing.get_type_hints(cls)
        return tuple(Setting(f.name, _OPTION_KINDS[kinds[f.name]], f.default, f.metadata["unit"], f.metadata["help"],
                             f.metadata["low"], f.metadata["high"]) for f in dataclasses.fields(cls))

    @classmethod
    def from_options(cls, given: dict | None) -> "Law":
        """The law with `given` options, the others (and those given as null) at their defaults;
        LawError naming the first bad one."""
        given = {name: value for name, value in (given or {}).items() if value is not None}  # null: the default
        declared = {o.name: o for o in cls.options()}
        unknown = sorted(set(given) - set(declared), key=str)
        if unknown:
            takes = ", ".join(declared) or "none"
            raise LawOptionError(f"law {cls.name} has no option {unknown[0]!r} (it takes: {takes})", str(unknown[0]))
        checked = {}
        for name, value in given.items():
            try:
                checked[name] = declared[name].check(value)
            except SettingError as problem:
                raise LawOptionError(f"law {cls.name} option {name}: {problem}", name) from None
        return cls(**checked)

    def as_options(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def step_memory(self, rows: int) -> int:
        """Bytes one step adds at its peak for a table of `rows` timed rows, after up to MOST_FLIGHTS
        flights (which the loop holds, not the step)."""
        return STEP_OVERHEAD + self.table_copies * ROW_BYTES * (rows + 1)

    def row_limit(self) -> int:
        """The most timed rows this law learns a table of: within STEP_MEMORY_LIMIT and max_rows."""
        low, high = 1, self.max_rows or 2**40
        if self.step_memory(high) <= STEP_MEMORY_LIMIT:
            return high
        while high - low > 1:  # step_memory grows with the rows
            middle = (low + high) // 2
            low, high = (middle, high) if self.step_memory(middle) <= STEP_MEMORY_LIMIT else (low, middle)
        return low

    def cost_problem(self, rows: int) -> str | None:
        """Why a table of `rows` timed rows is too large for one step of this law, or None."""
        limit = self.row_limit()
        if rows <= limit:
            return None
        memory = self.step_memory(rows)
        if memory > STEP_MEMORY_LIMIT:
            why = (f"its learning step would need {_bytes(memory)} of memory, over the {_bytes(STEP_MEMORY_LIMIT)} "
                   f"a step may use")
        else:
            why = f"its learning step {self.max_rows_why or 'would take too long'}"
        return f"{rows} rows are too many for {self.name}: {why}; it learns at most {limit} rows"

    def next_table(self, tables: list[np.ndarray], positions: list[np.ndarray], errors: list[np.ndarray], gain,
                   reference: np.ndarray) -> tuple[np.ndarray, dict]:
        """u_{k+1} from every flight so far: tables[k] and positions[k] (N + 1 rows each, the start
        first), errors[k] (N rows), Γ over (x, y, z, yaw), the reference's N rows. Returns the table
        and what the law wants recorded about its model (summary.json `model`)."""
        try:
            with np.errstate(all="ignore"):  # what garbage history makes of it is judged by the guards
                return self.learn(tables, positions, errors, np.asarray(gain, dtype=float), reference)
        except LawOptionError:
            raise
        except (LawError, np.linalg.LinAlgError, ValueError, OverflowError) as problem:  # e.g. an SVD of 1e300 rows
            raise LawError(f"the {self.name} law could not compute the next table from this run's flights "
                           f"({problem}); check the run's tables for hand-edited rows") from None

    def learn(self, tables, positions, errors, gain: np.ndarray, reference) -> tuple[np.ndarray, dict]:
        raise NotImplementedError


def _bytes(count: int) -> str:
    return f"{count / 2**30:.1f} GiB" if count >= 2**30 else f"{count / 2**20:.0f} MiB"


LAWS: dict[str, type[Law]] = {}  # by name, in the order registered


def register(law: type[Law]) -> type[Law]:
    """Class decorator: `create` and mission files know the law by its `name`."""
    LAWS[law.name] = law
    return law


def create(name: str, options: dict | None = None) -> Law:
    """The law called `name` with `options` (the others at their tuned defaults)."""
    if name not in LAWS:
        raise LawOptionError(f"unknown learning law {name!r}; choose one of {', '.join(LAWS)}")
    return LAWS[name].from_options(options)


def check_shapes(table: np.ndarray, error: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The latest table and error as float arrays; LawError unless they are (N + 1, 4) and (N, 4)."""
    table = np.asarray(table, dtype=float)
    error = np.asarray(error, dtype=float)
    if table.ndim != 2 or error.ndim != 2 or table.shape[1] != 4 or table.shape != (len(error) + 1, 4):
        raise LawError(f"table {table.shape} must be (N + 1, 4): the start and the rows of error {error.shape}")
    return table, error


def initial_table(reference: np.ndarray) -> np.ndarray:
    """Timed rows with their start at the first of them: u_0 from the reference, and the tables
    of the laws that keep the start at row 0."""
    reference = np.asarray(reference, dtype=float)
    return np.r_[reference[:1], reference]


def noise_floor_from_flights(tables: list[np.ndarray], positions: list[np.ndarray]) -> float | None:
    """An upper bound on the MSE no table can remove: half the mean square difference between the
    two consecutive flights that flew the most alike tables (rows and axes averaged like the MSE).
    What those two flights did differently is their noise plus the effect of their small change of
    table, so the bound is tight once learning has settled or where noise is all there is (a GPS-
    class vehicle, whose noise is mostly in motion and which a hover shows too calm). None before
    two flights."""
    if len(tables) < 2:
        return None
    with np.errstate(over="ignore"):  # a hand-edited table of 1e308: its pair is simply not the most alike
        pairs = [(float(np.mean((tables[k][:, :3] - tables[k - 1][:, :3]) ** 2)),
                  0.5 * float(np.mean((positions[k][:, :3] - positions[k - 1][:, :3]) ** 2)))
                 for k in range(1, len(tables))]
    return min(pairs)[1]


# The laws, each registering itself; they build on the base above, so they are imported after it.
from .p_type import PType, p_type  # noqa: E402
from .p_type_filtered import PTypeFiltered, p_type_filtered, shift_rows, zero_phase_lowpass  # noqa: E402
from .norm_optimal import NormOptimal  # noqa: E402
from .lifted_model import consecutive_differences, fit_markov, lifted, where_flown  # noqa: E402

__all__ = ["AXES", "LAWS", "Law", "LawError", "LawOptionError", "MOST_FLIGHTS", "NormOptimal", "PType",
           "PTypeFiltered", "STEP_MEMORY_LIMIT", "STEP_OVERHEAD", "check_shapes",
           "consecutive_differences", "create", "fit_markov", "initial_table", "lifted", "noise_floor_from_flights",
           "option", "p_type", "p_type_filtered", "register", "shift_rows", "where_flown", "zero_phase_lowpass"]
