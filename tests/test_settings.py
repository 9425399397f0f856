"""The one declaration of a setting and its one checker (ilc_companion/settings.py), shared by
mission keys, shape parameters and law options."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from ilc_companion import laws, missions, shapes
from ilc_companion.settings import Setting, SettingError

PACKAGE = Path(__file__).resolve().parents[1] / "ilc_companion"


@pytest.mark.parametrize("kind, value, checked", [
    ("number", 3, 3.0), ("positive", 0.5, 0.5), ("nonzero", -2, -2.0), ("int", 7, 7), ("bool", False, False),
    ("str", "spline", "spline"), ("pair", [1, 2], (1.0, 2.0)), ("triple", [0, 0, 1], (0.0, 0.0, 1.0)),
    ("gain", [0.2, 0.2, 0, 0], (0.2, 0.2, 0.0, 0.0)), ("speeds", [0.5, 1], (0.5, 1.0)),
])
def test_a_value_of_its_kind_comes_back_as_the_setting_takes_it(kind, value, checked):
    result = Setting("s", kind, None).check(value)
    assert result == checked and type(result) is type(checked)


@pytest.mark.parametrize("kind, value, says, inside", [
    ("number", "1e9", "which YAML reads as text: write 1000000000.0", ()),
    ("number", float("nan"), "expected a finite number", ()),
    ("number", 10**400, "too large integer", ()),
    ("number", True, "expected a number, got true (a boolean)", ()),
    ("positive", 0, "must be > 0", ()),
    ("nonzero", 0.0, "must not be 0", ()),
    ("int", 1.5, "expected a whole number, got 1.5 (float)", ()),
    ("int", math.inf, "expected a finite number", ()),
    ("bool", 1, "expected true or false, got 1 (int)", ()),
    ("str", 3, "expected text", ()),
    ("triple", [0, "x", 1], "expected a number, got 'x'", (1,)),
    ("gain", [0, 0, 0], "expected a list of 4 numbers", ()),
    ("speeds", [1.0, 0.5], "the factors must rise", ()),
    ("speeds", [0.5, float("inf")], "expected a finite number", (1,)),
])
def test_a_wrong_value_says_what_is_wrong_and_where_inside_it(kind, value, says, inside):
    with pytest.raises(SettingError) as raised:
        Setting("s", kind, None).check(value)
    assert says in str(raised.value) and raised.value.inside == inside


def test_bounds_and_choices_are_the_declaration_s():
    gain = Setting("g", "gain", None, "", low=0.0, high=2.0)
    with pytest.raises(SettingError, match=r"3.0 is out of range \(expected 0.0 to 2.0\)"):
        gain.check([0.2, 3.0, 0, 0])  # every number of a list is bounded
    rate = Setting("r", "positive", 1.0, "rows/s", high=50.0)
    with pytest.raises(SettingError, match=r"at most 50.0 rows/s"):
        rate.check(60)
    registry = ["a"]
    choice = Setting("c", "str", "a", choices=lambda: tuple(registry))  # a registry, read when checked
    registry.append("b")
    assert choice.check("b") == "b" and choice.bounds_shown() == "one of: a, b"
    with pytest.raises(SettingError, match="'z' is not one of: a, b"):
        choice.check("z")


def test_mission_keys_shape_parameters_and_law_options_are_all_settings_checked_alike():
    declared = [*missions.FIELDS, *(p for s in shapes.SHAPES.values() for p in s.parameters),
                *(o for law in laws.LAWS.values() for o in law.options())]
    assert declared and all(isinstance(s, Setting) for s in declared)
    # The same wrong value gets the same words from a mission key, a shape's parameter and a law's option.
    words = set()
    memory = next(o for o in laws.NormOptimal.options() if o.name == "memory")
    for setting in (missions.FIELD["learning.iterations"], memory):
        with pytest.raises(SettingError) as raised:
            setting.check(2.5)
        words.add(str(raised.value))
    with pytest.raises(laws.LawOptionError) as raised:
        laws.create("norm-optimal", {"memory": 2.5})
    words.add(str(raised.value).split(": ", 1)[1])
    assert words == {"expected a whole number, got 2.5 (float)"}
    omega = next(p for p in shapes.SHAPES["circle"].parameters if p.name == "omega")
    with pytest.raises(SettingError, match="must not be 0"):
        omega.check(0)


def test_no_module_but_settings_checks_a_setting_s_kind():
    """One checker: the words of a kind check appear in settings.py alone."""
    phrases = re.compile(r"expected a whole number|expected true or false|is out of range \(expected|must be > 0")
    found = [str(path.relative_to(PACKAGE)) for path in PACKAGE.rglob("*.py")
             if path.name != "settings.py" and phrases.search(path.read_text(encoding="utf-8"))]
    assert found == []
