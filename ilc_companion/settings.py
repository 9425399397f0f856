"""A setting, declared once: a mission key, a shape's parameter and a law's option are each a
`Setting` (name, kind, default, unit, help, bounds, choices), and `Setting.check` is the one checker
of a value given for any of them. Pure: no file, no YAML; the mission reader adds the file and line
to a `SettingError`, a law adds its name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

from .errors import BadInput

KIND_TEXT = {
    "number": "a number", "positive": "a number > 0", "nonzero": "a non-zero number", "int": "a whole number",
    "str": "text", "bool": "true or false", "pair": "a list of 2 numbers", "triple": "a list of 3 numbers",
    "gain": "a list of 4 numbers (x, y, z, yaw)", "mapping": "a mapping",
    "speeds": "a list of 1 to 10 increasing numbers in (0, 1], the last 1", "texts": "a list of texts",
}
_LIST_LENGTH = {"pair": 2, "triple": 3, "gain": 4}


class SettingError(BadInput):
    """A value a setting does not take; `inside` is the position within the value at fault (a
    list's index), so the reader can point at its line."""

    def __init__(self, message: str, inside: tuple = ()):
        super().__init__(message)
        self.inside = inside


@dataclass(frozen=True)
class Setting:
    """One setting: `kind` is a key of KIND_TEXT; `default` None means it must be given (unless
    `default_text` says where a default is worked out); low/high bound a number, or each number of
    a list, inclusively; `choices` (a callable: a registry, read when used) the texts allowed."""

    name: str  # a mission key's path (timing.settle.hold), a parameter's or an option's name
    kind: str
    default: Any
    unit: str = ""
    help: str = ""
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | Callable[[], tuple[str, ...]] | None = None
    default_text: str = ""  # a default the reader works out (the file's name, the law's gain)

    def allowed(self) -> tuple[str, ...] | None:
        return self.choices() if callable(self.choices) else self.choices

    def expected(self) -> str:
        """What a value of this setting is, for a message about a missing one."""
        allowed = self.allowed()
        return f"one of: {', '.join(allowed)}" if allowed else KIND_TEXT[self.kind]

    def check(self, value: Any) -> Any:
        """`value` as this setting takes it (a float for a number, a tuple for a list), or
        SettingError saying what is wrong and what to write."""
        checked = _coerce(value, self.kind, self.allowed())
        for v in checked if isinstance(checked, tuple) else (checked,):
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                if self.low is not None and v < self.low or self.high is not None and v > self.high:
                    raise SettingError(f"{v} is out of range (expected {self._range()})")
        return checked

    def _range(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        if self.low is not None and self.high is not None:
            return f"{self.low} to {self.high}{unit}"
        return f"at least {self.low}{unit}" if self.low is not None else f"at most {self.high}{unit}"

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
        text = KIND_TEXT["number" if self.kind == "positive" and self.low is not None else self.kind]
        if self.low is not None and self.high is not None:
            return f"{text}, {self.low:g} to {self.high:g}"
        if self.low is not None:
            return f"{text}, at least {self.low:g}"
        return f"{text}, at most {self.high:g}" if self.high is not None else text


def describe(value: Any) -> str:
    """A value as a message shows what was given."""
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)} items"
    if isinstance(value, dict):
        return "a mapping"
    return f"{value!r} ({type(value).__name__})"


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


def _number(value: Any, inside: tuple = ()) -> float:
    if isinstance(value, str):
        try:
            number = float(value)
        except ValueError:
            number = None
        if number is not None and not math.isfinite(number):
            raise SettingError(f"expected a finite number, got {value!r} (text to YAML; and NaN or infinity "
                               f"cannot fly)", inside)
        if number is not None:  # YAML 1.1 reads 1e9 as text: its exponent needs a dot and a sign, 1.0e+9
            raise SettingError(f"expected a number, got {value!r}, which YAML reads as text: write "
                               f"{yaml_float(number)} (an exponent needs a dot before it and a sign, "
                               f"e.g. 1.0e+9)", inside)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SettingError(f"expected a number, got {describe(value)}", inside)
    try:
        number = float(value)
    except OverflowError:
        raise SettingError("expected a finite number, got a too large integer", inside) from None
    if not math.isfinite(number):
        raise SettingError(f"expected a finite number, got {value}", inside)
    return number


def _coerce(value: Any, kind: str, choices: tuple[str, ...] | None) -> Any:
    if kind in ("number", "positive", "nonzero"):
        v = _number(value)
        if kind == "positive" and v <= 0:
            raise SettingError(f"must be > 0, got {v}")
        if kind == "nonzero" and v == 0:
            raise SettingError("must not be 0")
        return v
    if kind == "int":
        if isinstance(value, float) and not math.isfinite(value):
            raise SettingError(f"expected a finite number, got {value!r}")
        if isinstance(value, bool) or not isinstance(value, int):
            raise SettingError(f"expected a whole number, got {describe(value)}")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise SettingError(f"expected true or false, got {describe(value)}")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise SettingError(f"expected text, got {describe(value)}")
        if choices and value not in choices:
            raise SettingError(f"{value!r} is not one of: {', '.join(choices)}")
        return value
    if kind == "speeds":
        if not isinstance(value, list) or not 1 <= len(value) <= 10:
            raise SettingError(f"expected {KIND_TEXT[kind]}, got {describe(value)}")
        speeds = tuple(_number(v, (i,)) for i, v in enumerate(value))
        if speeds[-1] != 1.0 or any(not 0 < a < b for a, b in zip(speeds, speeds[1:])) or speeds[0] <= 0:
            raise SettingError(f"{list(speeds)}: the factors must rise, each above 0, to a last 1.0 (full speed)")
        return speeds
    if kind == "texts":
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise SettingError(f"expected {KIND_TEXT[kind]}, got {describe(value)}")
        return tuple(value)
    if kind in _LIST_LENGTH:
        if not isinstance(value, list) or len(value) != _LIST_LENGTH[kind]:
            raise SettingError(f"expected {KIND_TEXT[kind]}, got {describe(value)}")
        return tuple(_number(v, (i,)) for i, v in enumerate(value))
    raise ValueError(f"a setting of unknown kind {kind!r}")  # a declaration's mistake, not the user's
