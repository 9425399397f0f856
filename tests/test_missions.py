"""Mission files: the bundled missions, validation of bad ones (file, line, key path), YAML safety,
the `missions` / `check` / `fly` command lines, and a seeded fuzz of the loader.

Fast and in-process: nothing here starts a SITL or opens a socket.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import random
import re
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from ilc_companion import cli, commands, laws, shapes
from ilc_companion.frames import from_ned, to_ned
from ilc_companion.missions import Mission, MissionError, Override, bundled_missions, load_mission

from mission_texts import GOOD_CSV, LEMNISCATE_TEXT, csv_mission, edit, write

BUNDLED = bundled_missions()


# ---- helpers ----------------------------------------------------------------------------------


def line_of(text: str, fragment: str) -> int:
    """1-based number of the only line of `text` that contains `fragment`."""
    hits = [n for n, line in enumerate(text.splitlines(), start=1) if fragment in line]
    assert len(hits) == 1, f"{fragment!r} is on lines {hits}"
    return hits[0]


def mission_error(path: Path) -> str:
    """Load `path`, which must fail with a MissionError itself (not a subclass, not another exception)."""
    with pytest.raises(Exception) as caught:
        load_mission(str(path))
    assert type(caught.value) is MissionError, f"{type(caught.value).__name__}: {caught.value}"
    message = str(caught.value)
    assert "\n" not in message, f"not one line: {message!r}"
    return message


def assert_error(path: Path, line: int, key: str, *fragments: str) -> str:
    """The message is `FILE:LINE: key.path: problem ...` and mentions every fragment."""
    message = mission_error(path)
    prefix = f"{path}:{line}: {key}: "
    assert message.startswith(prefix), f"expected {prefix!r}..., got {message!r}"
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    return message


# ---- 1. bundled missions ----------------------------------------------------------------------


def test_the_issue_s_missions_are_bundled():
    assert {"lemniscate", "lemniscate-slow", "circle", "rectangle", "figure-eight-3d"} <= set(BUNDLED)
    for name, path in BUNDLED.items():
        assert path.is_file() and path.suffix == ".yaml" and path.stem == name


@pytest.mark.parametrize("name", sorted(BUNDLED))
def test_every_bundled_mission_loads_by_name_and_by_path(name):
    by_name = load_mission(name)
    by_path = load_mission(str(BUNDLED[name]))
    assert by_name.name == name
    assert by_name.source == BUNDLED[name]
    assert np.array_equal(by_name.rows, by_path.rows)
    assert by_name.rows.shape == (len(by_name.times), 4) and len(by_name.rows) >= 2
    assert np.all(np.isfinite(by_name.rows))
    assert np.all(np.diff(by_name.times) > 0)
    lo, hi = np.array(by_name.safety.fence_min), np.array(by_name.safety.fence_max)
    assert np.all(by_name.rows[:, :3] >= lo) and np.all(by_name.rows[:, :3] <= hi)
    assert by_name.timing.setpoint_rate >= by_name.timing.waypoint_rate
    # The seed's law, except where the vehicle's noise needs the filtered one (GPS-class positioning)
    # or a fast path does (a rough correction is an acceleration the path would ask of the vehicle).
    filtered = name == "lemniscate-gps" or by_name.timing.interpolation != "hold"
    assert by_name.learning.law == ("p-type-filtered" if filtered else "p-type")


def test_lemniscate_is_the_seed_s_experiment():
    m = load_mission("lemniscate")
    t = np.arange(43) * 0.5
    assert len(m.rows) == 43
    assert m.times == pytest.approx(t, abs=1e-12)
    assert m.times[0] == 0.0 and m.times[-1] == pytest.approx(21.0, abs=1e-12)
    assert m.frame == "enu"
    assert m.rows[:, 0] == pytest.approx(np.sin(0.3 * t), abs=1e-12)
    assert m.rows[:, 1] == pytest.approx(np.sin(0.3 * t) * np.cos(0.3 * t), abs=1e-12)
    assert m.rows[:, 2] == pytest.approx(np.ones(43), abs=1e-12)
    assert m.rows[:, 3] == pytest.approx(np.zeros(43), abs=1e-12)
    assert m.timing.waypoint_rate == 1.0
    assert m.learning.law == "p-type"
    assert m.learning.gain == (0.2, 0.2, 0.0, 0.0)
    assert m.learning.stop_mse == 0.01
    assert m.learning.iterations == 5 and isinstance(m.learning.iterations, int)
    assert m.duration == pytest.approx(43.0)


def test_stop_on_criterion_and_law_options():
    # the seed flew all its iterations and judged the result against stop_mse
    assert load_mission("lemniscate").learning.stop_on_criterion is False
    assert load_mission("lemniscate-slow").learning.stop_on_criterion is False
    assert load_mission("circle").learning.stop_on_criterion is True  # the default: stop when good enough
    assert load_mission("circle").learning.options == {}


def test_law_with_options_loads(tmp_path):
    text = edit(T, "law: p-type", "law: norm-optimal\n  options: {weight: 0.1, memory: 8}")
    m = load_mission(str(write(tmp_path, text, "norm.yaml")))
    assert m.learning.law == "norm-optimal"
    assert m.learning.options == {"weight": 0.1, "memory": 8}


def test_lemniscate_slow_differs_only_in_rate_and_stop():
    fast, slow = load_mission("lemniscate"), load_mission("lemniscate-slow")
    assert slow.timing.waypoint_rate == 0.5
    assert slow.learning.stop_mse == 0.02
    assert np.array_equal(slow.rows, fast.rows) and np.array_equal(slow.times, fast.times)
    assert slow.learning.gain == fast.learning.gain and slow.learning.iterations == 5
    assert slow.duration == pytest.approx(86.0)


def test_other_generators_have_their_shapes():
    circle = load_mission("circle")
    assert np.hypot(circle.rows[:, 0], circle.rows[:, 1]) == pytest.approx(np.full(len(circle.rows), 0.8))
    assert circle.rows[:, 2] == pytest.approx(np.full(len(circle.rows), 1.2))
    # nose along the path: yaw is the tangent direction (angle + 90 degrees for an anticlockwise lap)
    angle = np.arctan2(circle.rows[:, 1], circle.rows[:, 0])
    assert np.angle(np.exp(1j * (circle.rows[:, 3] - angle - np.pi / 2))) == pytest.approx(
        np.zeros(len(angle)), abs=1e-9)

    rect = load_mission("rectangle")
    for corner in ([-1.0, -0.5], [1.0, -0.5], [1.0, 0.5], [-1.0, 0.5]):  # corners included
        assert np.min(np.hypot(*(rect.rows[:, :2] - corner).T)) < 1e-9, corner
    assert np.max(np.abs(rect.rows[:, 0])) == pytest.approx(1.0) and np.max(np.abs(rect.rows[:, 1])) == \
        pytest.approx(0.5)

    eight = load_mission("figure-eight-3d")
    assert np.ptp(eight.rows[:, 2]) > 0.5  # climbs and sinks 0.3 m
    assert np.max(np.abs(eight.rows[:, 3])) == pytest.approx(math.radians(30), rel=0.02)


def test_rows_ned_of_an_enu_mission():
    m = load_mission("lemniscate")
    ned = m.rows_ned()
    assert ned[:, 0] == pytest.approx(m.rows[:, 1], abs=1e-12)  # north = ENU y
    assert ned[:, 1] == pytest.approx(m.rows[:, 0], abs=1e-12)  # east = ENU x
    assert ned[:, 2] == pytest.approx(-m.rows[:, 2], abs=1e-12)  # down = -up: 1 m up is z = -1
    assert ned[:, 2] == pytest.approx(np.full(43, -1.0))
    assert ned[:, 3] == pytest.approx(np.full(43, math.pi / 2), abs=1e-12)  # ENU yaw 0 (east) = NED +pi/2
    assert not np.shares_memory(ned, m.rows)


@pytest.mark.parametrize("enu_yaw, ned_yaw", [(0.0, math.pi / 2), (math.pi / 2, 0.0), (math.pi, -math.pi / 2),
                                              (-math.pi / 2, -math.pi + 0.0), (math.pi / 4, math.pi / 4)])
def test_enu_yaw_to_ned_yaw(enu_yaw, ned_yaw):
    got = to_ned(np.array([[0.0, 0.0, 0.0, enu_yaw]]), "enu")[0, 3]
    assert abs(np.angle(np.exp(1j * (got - ned_yaw)))) < 1e-12
    assert -math.pi <= got < math.pi


def test_to_ned_from_ned_round_trip():
    rng = np.random.default_rng(0)
    rows = np.c_[rng.uniform(-5, 5, (200, 3)), rng.uniform(-3.1, 3.1, 200)]
    for frame in ("enu", "ned"):
        assert from_ned(to_ned(rows, frame), frame) == pytest.approx(rows, abs=1e-12)
        assert to_ned(from_ned(rows, frame), frame) == pytest.approx(rows, abs=1e-12)
    assert to_ned(rows, "ned") == pytest.approx(rows)
    assert not np.allclose(to_ned(rows, "enu"), rows)


def ned_lemniscate(yaw_deg: str = "0.0") -> str:
    """The bundled lemniscate written in NED: z down, so its height and fence are negative."""
    text = edit(LEMNISCATE_TEXT, "frame: enu", "frame: ned")
    text = edit(text, "z: 1.0, yaw_deg: 0.0", f"z: -1.0, yaw_deg: {yaw_deg}")
    return edit(text, "fence: {min: [-1.6, -1.6, 0.3], max: [1.6, 1.6, 2.0]}",
                "fence: {min: [-1.6, -1.6, -2.0], max: [1.6, 1.6, -0.3]}")


def test_a_ned_mission_is_sent_as_written(tmp_path):
    m = load_mission(str(write(tmp_path, ned_lemniscate(), "ned.yaml")))
    assert m.frame == "ned"
    assert np.array_equal(m.rows_ned(), m.rows)
    assert m.rows[:, 2] == pytest.approx(np.full(43, -1.0))


def test_a_copy_of_the_bundled_mission_loads(tmp_path):
    """The baseline of every bad-mission test below: unedited, the text loads."""
    m = load_mission(str(write(tmp_path, LEMNISCATE_TEXT, "copy.yaml")))
    assert np.array_equal(m.rows, load_mission("lemniscate").rows)
    assert m.name == "lemniscate"


# ---- 2. bad missions --------------------------------------------------------------------------
#
# Each case: (id, edit of the lemniscate text, the fragment on the line the error must name (or
# the line number itself), key path, fragments of the message).

T = LEMNISCATE_TEXT
BAD = [
    ("unknown-top-level-key", T + "colour: red\n", "colour: red", "colour", ["unknown key"]),
    ("unknown-nested-key", edit(T, "  setpoint_rate: 20", "  setpoint_rat: 20"), "setpoint_rat:",
     "timing.setpoint_rat", ["unknown key", "setpoint_rate"]),
    ("unknown-parameter", edit(T, "omega: 0.3, z: 1.0", "omgea: 0.3, z: 1.0"), "omgea",
     "reference.parameters.omgea", ["unknown key", "omega"]),
    ("string-for-number", edit(T, "stop_mse: 0.01 ", 'stop_mse: "small"'), "stop_mse:",
     "learning.stop_mse", ["expected a number", "small"]),
    ("bare-word-for-number", edit(T, "waypoint_rate: 1.0", "waypoint_rate: fast"), "waypoint_rate:",
     "timing.waypoint_rate", ["expected a number", "fast"]),
    ("float-for-int", edit(T, "iterations: 5", "iterations: 2.5"), "iterations:",
     "learning.iterations", ["whole number"]),
    ("mapping-for-section", edit(T, "safety:\n", "safety: 5\nold_safety:\n"), "safety: 5",
     "safety", ["expected a mapping"]),
    ("list-for-number", edit(T, "hover_after: 2.0", "hover_after: [2.0]"), "hover_after:",
     "timing.hover_after", ["expected a number"]),
    ("iterations-negative", edit(T, "iterations: 5", "iterations: -1"), "iterations:",
     "learning.iterations", ["out of range", "0 to 100"]),
    ("iterations-101", edit(T, "iterations: 5", "iterations: 101"), "iterations:",
     "learning.iterations", ["out of range"]),
    ("gain-3", edit(T, "gain: [0.2, 0.2, 0.0, 0.0]", "gain: [0.2, 3.0, 0.0, 0.0]"), "gain:",
     "learning.gain", ["3.0", "out of range"]),
    ("gain-negative", edit(T, "gain: [0.2, 0.2, 0.0, 0.0]", "gain: [0.2, 0.2, -0.1, 0.0]"), "gain:",
     "learning.gain", ["out of range"]),
    ("waypoint-rate-100", edit(T, "waypoint_rate: 1.0", "waypoint_rate: 100"), "waypoint_rate:",
     "timing.waypoint_rate", ["100", "out of range", "at most 50"]),
    ("waypoint-rate-0", edit(T, "waypoint_rate: 1.0", "waypoint_rate: 0"), "waypoint_rate:",
     "timing.waypoint_rate", ["> 0"]),
    ("setpoint-rate-1000", edit(T, "setpoint_rate: 20", "setpoint_rate: 1000"), "setpoint_rate:",
     "timing.setpoint_rate", ["out of range"]),
    ("step-negative", edit(T, "21.0, step: 0.5", "21.0, step: -0.5"), "samples:",
     "reference.samples.step", ["> 0"]),
    ("stop-before-start", edit(T, "stop: 21.0", "stop: -1.0"), "samples:",
     "reference.samples.stop", ["after start"]),
    ("missing-frame", edit(T, "frame: enu            # x east, y north, z up (the seed's frame); sent to the "
                              "vehicle as NED\n", ""), 1, "frame", ["missing", "enu", "ned"]),
    ("missing-generator", edit(T, "  generator: lemniscate\n", ""), "reference:",
     "reference.generator", ["missing", "lemniscate", "csv"]),
    ("missing-law", edit(T, "  law: p-type\n", ""), "learning:", "learning.law", ["missing", "p-type"]),
    ("missing-waypoint-rate", edit(T, "  waypoint_rate: 1.0  # rows per second: each row is held for 1 s\n", ""),
     "timing:", "timing.waypoint_rate", ["missing", "number"]),
    ("missing-z", edit(T, "z: 1.0, yaw_deg", "yaw_deg"), "parameters:", "reference.parameters.z",
     ["missing"]),
    ("missing-fence", edit(T, "  fence: {min: [-1.6, -1.6, 0.3], max: [1.6, 1.6, 2.0]}\n", ""), "safety:",
     "safety.fence", ["missing"]),
    ("missing-section", edit(T, "safety:\n", "safety_settings:\n"), 1, "safety", ["missing"]),
    ("unknown-generator", edit(T, "generator: lemniscate", "generator: spiral"), "generator:",
     "reference.generator", ["'spiral'", "not one of", "lemniscate", "csv"]),
    ("unknown-law", edit(T, "law: p-type", "law: q-type"), "law:", "learning.law", ["'q-type'", "p-type"]),
    # a law's options are checked at load time, not after the first flight
    ("unknown-law-option", edit(T, "law: p-type", "law: p-type-filtered\n  options: {gamma: 1}"), "options:",
     "learning.options.gamma", ["no option 'gamma'", "q_bandwidth"]),
    ("option-for-a-law-without-options", edit(T, "law: p-type", "law: p-type\n  options: {lead: 1}"), "options:",
     "learning.options.lead", ["no option 'lead'"]),
    ("law-option-out-of-range", edit(T, "law: p-type", "law: norm-optimal\n  options:\n    q_bandwidth: 0.9"),
     "q_bandwidth", "learning.options.q_bandwidth", ["out of range"]),
    ("law-option-not-a-number", edit(T, "law: p-type", "law: norm-optimal\n  options: {memory: lots}"),
     "options:", "learning.options.memory", ["whole number"]),
    ("options-not-a-mapping", edit(T, "law: p-type", "law: norm-optimal\n  options: [1]"), "options:",
     "learning.options", ["expected a mapping"]),
    ("number-for-stop-on-criterion", edit(T, "stop_on_criterion: false", "stop_on_criterion: 0"),
     "stop_on_criterion", "learning.stop_on_criterion", ["true or false"]),
    ("unknown-frame", edit(T, "frame: enu", "frame: xyz"), "frame:", "frame", ["'xyz'", "enu", "ned"]),
    ("unknown-on-violation", edit(T, "on_violation: refuse", "on_violation: ignore"), "on_violation:",
     "safety.on_violation", ["refuse", "clip"]),
    ("gain-3-items", edit(T, "gain: [0.2, 0.2, 0.0, 0.0]", "gain: [0.2, 0.2, 0.0]"), "gain:",
     "learning.gain", ["list of 4 numbers", "3 items"]),
    ("gain-5-items", edit(T, "gain: [0.2, 0.2, 0.0, 0.0]", "gain: [0.2, 0.2, 0.0, 0.0, 0.0]"), "gain:",
     "learning.gain", ["list of 4 numbers"]),
    ("gain-scalar", edit(T, "gain: [0.2, 0.2, 0.0, 0.0]", "gain: 0.2"), "gain:",
     "learning.gain", ["list of 4 numbers"]),
    ("fence-2-items", edit(T, "min: [-1.6, -1.6, 0.3]", "min: [-1.6, -1.6]"), "fence:",
     "safety.fence.min", ["list of 3 numbers"]),
    ("setpoint-below-waypoint", edit(edit(T, "waypoint_rate: 1.0", "waypoint_rate: 10"),
                                     "setpoint_rate: 20", "setpoint_rate: 5"), "setpoint_rate:",
     "timing.setpoint_rate", ["below the waypoint rate"]),
    ("fence-min-equals-max", edit(T, "max: [1.6, 1.6, 2.0]", "max: [1.6, 1.6, 0.3]"), "fence:",
     "safety.fence.max", ["exceed"]),
    ("fence-min-over-max", edit(T, "min: [-1.6, -1.6, 0.3]", "min: [1.7, -1.6, 0.3]"), "fence:",
     "safety.fence.max", ["exceed"]),
    ("reference-above-fence", edit(T, "z: 1.0, yaw_deg", "z: 2.5, yaw_deg"), "fence:",
     "safety.fence", ["row 0", "outside the fence"]),
    ("reference-beside-fence", edit(T, "amplitude: 1.0,", "amplitude: 1.7,"), "fence:",
     "safety.fence", ["outside the fence"]),
    ("reference-at-float-max", edit(T, "amplitude: 1.0,", "amplitude: 1.0e+308,"), "fence:",  # found by the fuzz
     "safety.fence", ["outside the fence", "e+307, "]),  # the row itself, not inf from rounding it
    ("speed-over-max", edit(T, "max_speed: 1.5", "max_speed: 0.1"), "max_speed:",
     "safety.max_speed", ["over max_speed 0.1"]),
    ("rate-too-fast-for-max-speed", edit(edit(T, "waypoint_rate: 1.0", "waypoint_rate: 20"),
                                         "setpoint_rate: 20", "setpoint_rate: 40"), "max_speed:",
     "safety.max_speed", ["at 20.0 waypoints/s", "over max_speed 1.5"]),
    ("step-over-max-step", edit(T, "max_step: 0.5", "max_step: 0.05"), "max_step:",
     "safety.max_step", ["over max_step"]),
    ("nan", edit(T, "stop_mse: 0.01", "stop_mse: .nan"), "stop_mse:", "learning.stop_mse", ["finite"]),
    ("inf", edit(T, "z: 1.0, yaw_deg", "z: .inf, yaw_deg"), "parameters:", "reference.parameters.z",
     ["finite"]),
    ("minus-inf-in-list", edit(T, "min: [-1.6, -1.6, 0.3]", "min: [-.inf, -1.6, 0.3]"), "fence:",
     "safety.fence.min.0", ["finite"]),
    ("huge-integer", edit(T, "max_speed: 1.5", "max_speed: 1" + "0" * 400), "max_speed:",
     "safety.max_speed", ["finite"]),
    ("yes-for-int", edit(T, "iterations: 5", "iterations: yes"), "iterations:", "learning.iterations",
     ["boolean"]),
    ("yes-for-number", edit(T, "waypoint_rate: 1.0", "waypoint_rate: yes"), "waypoint_rate:",
     "timing.waypoint_rate", ["boolean"]),
    ("false-in-gain", edit(T, "gain: [0.2, 0.2, 0.0, 0.0]", "gain: [0.2, 0.2, false, 0.0]"), "gain:",
     "learning.gain.2", ["boolean"]),
    ("number-for-bool", edit(load_mission("circle").source.read_text(encoding="utf-8"),
                             "face_along_path: true", "face_along_path: 1"), "face_along_path",
     "reference.parameters.face_along_path", ["true or false"]),
    ("duplicate-key", edit(T, "  setpoint_rate: 20 ", "  waypoint_rate: 2.0\n  setpoint_rate: 20 "),
     "waypoint_rate: 2.0", "timing.waypoint_rate", ["given twice"]),
    ("duplicate-top-level-section", T + "timing: {waypoint_rate: 2.0}\n", "timing: {", "timing",
     ["given twice"]),
    ("too-many-rows", edit(T, "21.0, step: 0.5", "21.0, step: 0.0001"), "samples:", "reference.samples.step",
     ["over the 20000 a mission may have"]),
    ("denormal-step", edit(T, "21.0, step: 0.5", "21.0, step: 1.0e-320"), "samples:", "reference.samples.step",
     ["over the 20000 a mission may have"]),
    ("number-key", T + "12: twelve\n", "12: twelve", "(top level)", ["keys must be names"]),
    ("name-with-slash", edit(T, "name: lemniscate", "name: ../../elsewhere"), "name:", "name",
     ["run directory"]),
    ("sequence-document", "- frame: enu\n- reference: {}\n", 1, "(top level)", ["expected a mapping"]),
    ("recursive-alias", edit(T, "  hover_after: 2.0", "  hover_after: &loop [*loop]"), "hover_after",
     "timing.hover_after.0", ["alias"]),
]


@pytest.mark.parametrize("text, where, key, fragments", [case[1:] for case in BAD], ids=[case[0] for case in BAD])
def test_bad_mission_names_file_line_and_key(tmp_path, text, where, key, fragments):
    path = write(tmp_path, text)
    line = where if isinstance(where, int) else line_of(text, where)
    assert_error(path, line, key, *fragments)


def test_there_are_at_least_ten_kinds_of_bad_mission():
    assert len({case[0] for case in BAD}) == len(BAD) >= 40


def test_alias_bomb_is_refused_quickly(tmp_path):
    lines = ["a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 9)]
    start = time.monotonic()
    message = mission_error(write(tmp_path, "\n".join(lines) + "\n" + T))
    assert time.monotonic() - start < 5
    assert "more than" in message


@pytest.mark.slow  # nesting thousands deep
def test_deep_nesting_is_a_mission_error(tmp_path):
    mission_error(write(tmp_path, "x: " + "[" * 5000 + "]" * 5000 + "\n" + T))


def test_tab_indentation_is_reported_with_its_line(tmp_path):
    text = edit(T, "  setpoint_rate: 20", "\tsetpoint_rate: 20")
    path = write(tmp_path, text)
    message = mission_error(path)
    assert message.startswith(f"{path}:{line_of(text, 'setpoint_rate')}: not valid YAML: ")
    assert "\\t" in message


def test_unclosed_bracket_is_reported_with_both_lines(tmp_path):
    text = edit(T, "max: [1.6, 1.6, 2.0]}", "max: [1.6, 1.6, 2.0]")
    path = write(tmp_path, text)
    message = mission_error(path)
    # the parser notices on the next line; the message also names the line where the brace opened
    assert message.startswith(f"{path}:{line_of(text, 'max_correction')}: not valid YAML: ")
    assert f"at line {line_of(text, 'fence:')}" in message
    assert "'}'" in message


def test_unclosed_quote_is_reported(tmp_path):
    text = edit(T, "on_abort: return", 'on_abort: "return')
    path = write(tmp_path, text)
    message = mission_error(path)
    assert message.startswith(f"{path}:") and ": not valid YAML: " in message


@pytest.mark.parametrize("text", ["", "\n\n", "# nothing but a comment\n", "---\n", "~\n"])
def test_empty_file(tmp_path, text):
    assert_error(write(tmp_path, text), 1, "(top level)", "empty")


def test_control_character_is_reported_with_its_line(tmp_path):
    text = edit(T, "on_abort: return", "on_abort: ret\x07urn")
    path = write(tmp_path, text)
    message = mission_error(path)
    assert message.startswith(f"{path}:{line_of(text, 'on_abort')}: not valid YAML: ")
    assert "U+0007" in message


def test_not_utf8_is_a_mission_error(tmp_path):
    path = write(tmp_path, T.encode("utf-8").replace("Γ".encode("utf-8"), b"\xff"))
    assert mission_error(path).startswith(f"{path}: cannot read")


def test_two_documents_are_refused(tmp_path):
    path = write(tmp_path, T + "---\n" + T)
    assert "not valid YAML" in mission_error(path)


def test_missing_file_and_unknown_name(tmp_path):
    missing = tmp_path / "nope.yaml"
    assert mission_error(missing) == f"{missing}: no such mission file"
    message = mission_error(Path("no-such-mission"))
    assert "'no-such-mission'" in message and "lemniscate" in message


# ---- 2b. CSV reference tables -----------------------------------------------------------------



def test_good_csv_table_loads_relative_to_the_mission_file(tmp_path, monkeypatch):
    folder = tmp_path / "missions"
    folder.mkdir()
    (folder / "table.csv").write_text(GOOD_CSV, encoding="utf-8")
    path = write(folder, csv_mission(), "csv.yaml")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # the table is found next to the mission, not in the working directory
    m = load_mission(str(path))
    assert m.times == pytest.approx([0, 1, 2, 3])
    assert m.rows[:, :3] == pytest.approx(np.array([[0, 0, 1], [0.1, 0, 1], [0.2, 0.1, 1.1], [0.3, 0.1, 1.2]]))
    assert m.rows[:, 3] == pytest.approx([0, math.pi / 2, math.pi, -math.pi / 2])
    assert m.generator == "csv:table.csv"
    assert m.summary()["rows"] == 4


def test_csv_without_yaw_and_with_a_spreadsheet_bom(tmp_path):
    (tmp_path / "table.csv").write_bytes(b"\xef\xbb\xbft, x ,y,z\r\n0,0,0,1\r\n\r\n1,0.1,0,1\r\n")
    m = load_mission(str(write(tmp_path, csv_mission(), "csv.yaml")))
    assert m.rows == pytest.approx(np.array([[0, 0, 1, 0], [0.1, 0, 1, 0]]))


CSV_BAD = [
    ("missing-file", None, ["cannot read the table", "table.csv"]),
    ("empty-file", "", ["empty"]),
    ("bad-header", "t,x,y\n0,0,0\n1,0.1,0\n", ["header must be t,x,y,z", "t,x,y"]),
    ("bad-header-names", "time,x,y,z\n0,0,0,1\n1,0.1,0,1\n", ["table.csv:1: header"]),
    ("not-a-number", "t,x,y,z\n0,0,0,1\n\n2,0.1,oops,1\n", ["table.csv:4:", "not a number", "oops"]),
    ("nan-cell", "t,x,y,z\n0,0,0,1\n1,nan,0,1\n", ["table.csv:3:", "finite"]),
    ("short-row", "t,x,y,z\n0,0,0,1\n1,0.1,0\n", ["table.csv:3:", "expected 4 columns"]),
    ("one-row", "t,x,y,z\n0,0,0,1\n", ["at least 2 rows"]),
    ("equal-times", "t,x,y,z\n0,0,0,1\n1,0.1,0,1\n1,0.2,0,1\n", ["must increase"]),
    ("decreasing-times", "t,x,y,z\n0,0,0,1\n2,0.1,0,1\n1,0.2,0,1\n", ["must increase"]),
    ("not-utf8", b"t,x,y,z\n0,0,0,1\n1,0.1,0,1\xff\n", ["cannot read the table"]),
]


@pytest.mark.parametrize("content, fragments", [case[1:] for case in CSV_BAD], ids=[case[0] for case in CSV_BAD])
def test_bad_csv_table(tmp_path, content, fragments):
    if isinstance(content, bytes):
        (tmp_path / "table.csv").write_bytes(content)
    elif content is not None:
        (tmp_path / "table.csv").write_text(content, encoding="utf-8")
    text = csv_mission()
    assert_error(write(tmp_path, text), line_of(text, "file: table.csv"), "reference.file", *fragments)


def test_csv_table_outside_the_fence(tmp_path):
    (tmp_path / "table.csv").write_text("t,x,y,z\n0,0,0,1\n1,0.1,0,5\n", encoding="utf-8")
    text = csv_mission()
    assert_error(write(tmp_path, text), line_of(text, "fence:"), "safety.fence", "row 1", "outside")


def test_csv_mission_refuses_generator_keys(tmp_path):
    (tmp_path / "table.csv").write_text(GOOD_CSV, encoding="utf-8")
    text = edit(csv_mission(), "  file: table.csv\n", "  file: table.csv\n  samples: {stop: 3, step: 1}\n")
    assert_error(write(tmp_path, text), line_of(text, "samples:"), "reference.samples", "unknown key")


def test_csv_file_that_is_a_directory(tmp_path):
    (tmp_path / "table.csv").mkdir()
    text = csv_mission()
    assert_error(write(tmp_path, text), line_of(text, "file:"), "reference.file", "cannot read the table")


def circle_csv(step: float, rows: int = 63, radius: float = 0.5) -> str:
    """A circle at 1 m, 0.1 rad and `step` s between rows (t written to 4 decimals, as a spreadsheet
    would), the nose turning with it."""
    return "t,x,y,z,yaw_deg\n" + "".join(
        f"{i * step:.4f},{radius * math.cos(0.1 * i) - radius:.4f},{radius * math.sin(0.1 * i):.4f},1.0,"
        f"{math.degrees(0.1 * i) - 180:.2f}\n" for i in range(rows))


@pytest.mark.parametrize("step, rate", [(0.1, 10.0), (0.5, 2.0), (1 / 30, 30.0), (2.0, 0.5)])
def test_a_csv_path_is_a_mission_at_the_rate_of_its_t_column(tmp_path, capsys, step, rate):
    path = write(tmp_path, circle_csv(step), "my circle.csv")
    assert cli.main(["check", str(path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["waypoint_rate"] == rate and summary["rows"] == 63 and summary["reference"] == "csv:my circle.csv"
    assert summary["duration_s"] == pytest.approx(63 * step, rel=1e-3) and summary["name"] == "my circle"
    m = load_mission(str(path))
    assert m.times == pytest.approx(np.round(np.arange(63) * step, 4))
    assert m.rows[1, 3] == pytest.approx(0.1 - math.pi, abs=1e-4)
    assert (m.frame, m.safety.max_speed, m.learning.law) == ("enu", 2.0, "p-type-filtered")  # the defaults
    assert m.timing.setpoint_rate == max(20.0, rate)  # every row sent
    lo, hi = m.rows[:, :3].min(axis=0), m.rows[:, :3].max(axis=0)
    assert np.allclose(m.safety.fence_min[:2], lo[:2] - 1.0, atol=1e-3) and m.safety.fence_min[2] == 0.3
    assert np.allclose(m.safety.fence_max, hi + 1.0, atol=1e-3)
    # The mission written from it loads as a YAML mission beside the table: what a run directory keeps.
    kept = write(tmp_path, m.text, "kept.yaml")
    again = load_mission(str(kept))
    assert again.timing.waypoint_rate == rate and again.summary() == {**m.summary(), "file": str(kept)}


def test_a_csv_mission_takes_set_and_its_errors_name_the_csv_and_the_key(tmp_path):
    path = write(tmp_path, circle_csv(0.1), "fast.csv")
    m = load_mission(str(path), (Override.parse("learning.iterations=2"), Override.parse("safety.max_speed=3")))
    assert (m.learning.iterations, m.safety.max_speed) == (2, 3.0) and m.text.startswith("# fast.csv with --set")
    message = str(pytest.raises(MissionError, load_mission, str(path), (Override.parse("safety.max_speed=0.1"),))
                  .value)
    assert message.startswith("--set safety.max_speed=0.1: safety.max_speed: rows 0->1 need 0.50 m/s")
    fast = write(tmp_path, circle_csv(0.1, radius=3.0), "faster.csv")  # 3 m/s: over the default max_speed 2
    message = mission_error(fast)
    assert message.startswith(f"{fast} (a CSV mission: --set KEY.PATH=VALUE changes a key): safety.max_speed: "), \
        message
    assert "over max_speed 2" in message


@pytest.mark.parametrize("content, fragments", [
    ("t,x,y,z\n0,0,0,1\n0.1,0.01,0,1\n0.25,0.02,0,1\n0.35,0.03,0,1\n",
     [":4: row 2 is 0.15 s after row 1, but most rows are 0.1 s apart", "evenly spaced"]),
    ("t,x,y,z\n0,0,0,1\n0.01,0.001,0,1\n0.02,0.002,0,1\n", [":", "0.01 s apart", "100 rows/s, over the 50",
                                                             "resample it at 0.02 s or more"]),
    ("t,x,y,z\n0,0,0,1\n1,0.1,0,1\n1,0.2,0,1\n", ["must increase"]),
    ("row,t,x,y,z,yaw_deg,frame\nstart,,0,0,1,0,enu\n0,0,0,0,1,0,enu\n1,1,0,0,1,0,enu\n",
     ["a waypoint table a run wrote", "fly --table"]),
])
def test_a_csv_mission_that_cannot_fly_is_one_line_naming_the_rows(tmp_path, capsys, content, fragments):
    path = write(tmp_path, content, "path.csv")
    message = mission_error(path)
    assert message.startswith(str(path)), message
    for fragment in fragments:
        assert fragment in message, message
    assert cli.main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err == f"ilc-companion check: {message}\n"


def test_a_yaml_mission_whose_csv_spacing_is_not_its_waypoint_rate_names_both(tmp_path, capsys):
    (tmp_path / "table.csv").write_text(circle_csv(0.1), encoding="utf-8")
    text = edit(csv_mission(), "max_speed: 1.5", "max_speed: 2")  # the mission's rate: 1 row/s; the table's: 10
    path = write(tmp_path, text)
    assert_error(path, line_of(text, "waypoint_rate:"), "timing.waypoint_rate", "1 rows/s holds each row 1 s",
                 "the rows of table.csv are 0.1 s apart", "write waypoint_rate: 10")
    assert cli.main(["check", str(path)]) == 2
    assert "are 0.1 s apart" in capsys.readouterr().err
    assert load_mission(str(write(tmp_path, edit(text, "waypoint_rate: 1.0", "waypoint_rate: 10"), "ok.yaml")))
    (tmp_path / "table.csv").write_text("t,x,y,z\n0,0,0,1\n1,0.1,0,1\n3,0.2,0,1\n4,0.3,0,1\n", encoding="utf-8")
    assert_error(path, line_of(text, "file: table.csv"), "reference.file", "table.csv:4: row 2 is 2 s after row 1")


# ---- 3. YAML safety ---------------------------------------------------------------------------


@pytest.mark.parametrize("old, new, key", [
    ("iterations: 5", "iterations: !!python/object/apply:os.system ['touch {marker}']", "learning.iterations"),
    ("settle: {", "settle: !!python/object:os.system {", "timing.settle"),
    ("gain: [0.2, 0.2, 0.0, 0.0]", "gain: !!python/object/apply:os.system [0.2, 0.2, 0.0, 0.0]", "learning.gain"),
    ("stop_mse: 0.01", "stop_mse: !!python/object/new:float ['0.01']", "learning.stop_mse"),
    ("law: p-type", "law: !!python/name:os.system", None),
    ("law: p-type", "law: !!python/object/apply:subprocess.check_output [['touch', '{marker}']]", "learning.law"),
    ("frame: enu", "frame: !!set {enu: null}", "frame"),
])
def test_python_tags_are_refused_and_nothing_runs(tmp_path, old, new, key):
    marker = tmp_path / "evaluated"
    text = edit(T, old, new.replace("{marker}", str(marker)))
    path = write(tmp_path, text)
    message = mission_error(path)
    line = line_of(text, new.split(":")[0] + ":")
    if key is None:
        assert message.startswith(f"{path}:{line}: not valid YAML: ")
    else:
        assert message.startswith(f"{path}:{line}: {key}: ")
    assert "tag" in message
    assert not marker.exists()


# ---- 4. command line --------------------------------------------------------------------------


@pytest.mark.parametrize("written, read", [("010", 8), ("1:30", 90), ("-0_7", -7)])
def test_numbers_yaml_1_1_reads_as_another_number_are_refused(tmp_path, written, read):
    text = edit(T, "hover_after: 2.0", f"hover_after: {written}")
    message = mission_error(write(tmp_path, text))
    assert f"timing.hover_after: '{written}' reads as {read} in YAML 1.1" in message, message
    assert load_mission(str(write(tmp_path, edit(T, "hover_after: 2.0", "hover_after: 0.5"), "ok.yaml")))


def test_cli_missions_lists_every_bundled_mission(capsys):
    assert cli.main(["missions"]) == 0
    out = capsys.readouterr().out
    listed = {line.split()[0] for line in out.splitlines() if line.strip()}
    assert listed == set(BUNDLED)
    assert "BROKEN" not in out
    assert re.search(r"^lemniscate\s+43 rows\s+43\.0 s\s+1 wp/s", out, re.M)
    assert re.search(r"^lemniscate-slow\s+43 rows\s+86\.0 s\s+0\.5 wp/s", out, re.M)
    lines = out.splitlines()
    for column in ("rows", " s ", "wp/s"):  # the columns line up
        assert len({line.index(column) + len(column) for line in lines}) == 1, column
    for line in lines:  # descriptions end on a whole word (or ...), never cut inside one
        name, description = line.split()[0], re.split(r"\s{2,}", line, maxsplit=5)[5].removesuffix(" ...")
        full = " ".join(load_mission(name).description.split())
        assert full.startswith(description) and full[len(description):][:1] in ("", " ", "."), line


def test_cli_check_prints_the_summary(capsys):
    assert cli.main(["check", "lemniscate"]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    assert re.search(r"^rows\s+43$", captured.out, re.M)
    assert re.search(r"^duration_s\s+43\.0$", captured.out, re.M)
    assert re.search(r"^extent_min\s+\[-0\.99\d*, -0\.49\d*, 1\.0\]$", captured.out, re.M)
    assert re.search(r"^frame\s+enu$", captured.out, re.M)


def test_cli_check_json(capsys):
    assert cli.main(["check", "lemniscate-slow", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["name"] == "lemniscate-slow"
    assert summary["rows"] == 43
    assert summary["duration_s"] == 86.0
    assert summary["waypoint_rate"] == 0.5 and summary["stop_mse"] == 0.02
    assert summary["gain"] == [0.2, 0.2, 0.0, 0.0] and summary["iterations"] == 5
    assert summary["extent_min"] == pytest.approx([-1.0, -0.5, 1.0], abs=0.01)
    assert summary["extent_max"] == pytest.approx([1.0, 0.5, 1.0], abs=0.01)


def test_cli_check_bad_mission(tmp_path, capsys):
    text = edit(T, "iterations: 5", "iterations: -1")
    path = write(tmp_path, text)
    assert cli.main(["check", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.endswith("\n") and captured.err.count("\n") == 1
    assert captured.err.startswith(f"ilc-companion check: {path}:{line_of(text, 'iterations:')}: "
                                   f"learning.iterations: ")
    assert "Traceback" not in captured.err


@pytest.mark.parametrize("content", [b"", b"\xff\xfe", b"a: [", b"!!python/object/apply:os.system ['true']"])
def test_cli_check_never_tracebacks(tmp_path, capsys, content):
    path = write(tmp_path, content)
    assert cli.main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"ilc-companion check: {path}") and err.count("\n") == 1


def test_cli_fly_refuses_a_bad_mission_before_connecting(tmp_path, capsys, no_vehicle):
    text = edit(T, "max_speed: 1.5", "max_speed: 0.1")
    path = write(tmp_path, text)
    out = tmp_path / "runs"
    start = time.monotonic()
    assert cli.main(["fly", "--mission", str(path), "--out", str(out), "--quiet"]) == 2
    assert time.monotonic() - start < 5
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"ilc-companion fly: {path}:{line_of(text, 'max_speed')}: safety.max_speed: ")
    assert not out.exists()  # no run directory for a mission that never flew


def test_cli_fly_refuses_an_unknown_mission_name(tmp_path, capsys, no_vehicle):
    assert cli.main(["fly", "--mission", "no-such-mission", "--out", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ilc-companion fly: no mission named 'no-such-mission'") and err.count("\n") == 1


def test_cli_fly_refuses_a_bad_connection_string(tmp_path, capsys, no_vehicle):
    assert cli.main(["fly", "--connect", "nonsense://x", "--out", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ilc-companion fly: ") and err.count("\n") == 1
    assert "'nonsense://x'" in err
    assert "Traceback" not in err
    assert not (tmp_path / "runs").exists()


def test_cli_fly_refuses_iterations_out_of_range(tmp_path, capsys, no_vehicle):
    assert cli.main(["fly", "--iterations", "101", "--out", str(tmp_path / "runs")]) == 2
    assert "--iterations 101" in capsys.readouterr().err


# ---- 5. fuzz ----------------------------------------------------------------------------------

_KEY = re.compile(rb"^(\s*)([A-Za-z_]+):", re.M)
_VALUES = [b"yes", b"no", b".nan", b"-.inf", b"-1", b"0", b"1e400", b"1.0e+400", b"1" + b"0" * 400, b"[1, 2]",
           b"[1, 2, 3, 4]", b"{a: 1}", b"'text'", b"~", b"", b"!!python/name:os.system", b"&a [*a]", b"[", b"}",
           b"\t", b"2001-12-14", b"!!binary aGVsbG8=", b"0x10", b"0o17", b"1_000", b"csv", b"ned", b"norm-optimal",
           b"*undefined", b"|\n  text", b"- a\n- b", b"\"\\0\"", b"0.3", b"5", b"1.0e-320"]
_CHARS = b":-[]{},#&*!|>'\"%@`\t\n \x00\x07\xff"


def _mutate(data: bytes, rnd: random.Random) -> bytes:
    for _ in range(rnd.randint(1, 3)):
        lines = data.split(b"\n")
        kind = rnd.randrange(7)
        if kind == 0 and data:  # delete a byte
            i = rnd.randrange(len(data))
            data = data[:i] + data[i + 1:]
        elif kind == 1 and len(lines) > 1:  # delete a line
            del lines[rnd.randrange(len(lines))]
            data = b"\n".join(lines)
        elif kind == 2:  # duplicate or swap lines
            i, j = rnd.randrange(len(lines)), rnd.randrange(len(lines))
            if rnd.random() < 0.5:
                lines.insert(j, lines[i])
            else:
                lines[i], lines[j] = lines[j], lines[i]
            data = b"\n".join(lines)
        elif kind == 3:  # rename a key: to another key of the file, or a misspelling
            keys = list(_KEY.finditer(data))
            if keys:
                match = rnd.choice(keys)
                other = rnd.choice(keys).group(2)
                new = other if rnd.random() < 0.5 else match.group(2)[:-1] + bytes([rnd.choice(b"xyz_")])
                data = data[:match.start(2)] + new + data[match.end(2):]
        elif kind == 4:  # swap a value for another
            candidates = [n for n, line in enumerate(lines) if b": " in line]
            if candidates:
                n = rnd.choice(candidates)
                head, _, tail = lines[n].partition(b": ")
                comment = b"  #" + tail.split(b"#", 1)[1] if b"#" in tail and rnd.random() < 0.5 else b""
                lines[n] = head + b": " + rnd.choice(_VALUES) + comment
                data = b"\n".join(lines)
        elif kind == 5:  # insert a character
            i = rnd.randrange(len(data) + 1)
            data = data[:i] + bytes([rnd.choice(_CHARS)]) + data[i:]
        else:  # truncate
            data = data[:rnd.randrange(len(data) + 1)]
    return data


@pytest.mark.slow  # thousands of mutated mission files
def test_fuzzed_missions_load_or_raise_mission_error(tmp_path):
    rnd = random.Random(0)
    base = LEMNISCATE_TEXT.encode("utf-8")
    path = tmp_path / "fuzz.yaml"
    loaded = refused = 0
    failures = []
    for case in range(300):
        data = _mutate(base, rnd)
        path.write_bytes(data)
        try:
            m = load_mission(str(path))
        except MissionError as problem:
            refused += 1
            message = str(problem)
            if not message.startswith(f"{path}") or "\n" in message:
                failures.append((case, data, f"badly formed message {message!r}"))
        except Exception as problem:  # noqa: BLE001 - exactly what this test is looking for
            failures.append((case, data, f"{type(problem).__name__}: {problem}"))
        else:
            loaded += 1
            # what loads is a flyable mission: finite rows inside its fence, summary serialisable
            lo, hi = np.array(m.safety.fence_min), np.array(m.safety.fence_max)
            if not (np.all(np.isfinite(m.rows)) and np.all(m.rows[:, :3] >= lo) and np.all(m.rows[:, :3] <= hi)
                    and m.timing.setpoint_rate >= m.timing.waypoint_rate):
                failures.append((case, data, "loaded a mission that breaks its own limits"))
            json.dumps(m.summary())
    assert not failures, "\n\n".join(f"case {c}: {why}\n{d!r}" for c, d, why in failures[:5])
    # the mutations must exercise both outcomes, or the fuzz proves nothing
    assert loaded >= 20 and refused >= 100, (loaded, refused)


# ---- 5b. property-based fuzz (hypothesis) -----------------------------------------------------
#
# Two properties, each over a fixed (derandomized) set of examples so CI is reproducible:
#   structure-aware: a shipped mission parsed with yaml, its tree mutated (keys deleted, added,
#     renamed; values swapped for other types, numbers pushed out of range, lists shrunk or grown),
#     dumped back and loaded: a mission whose invariants hold, or a one-line MissionError naming
#     the file, a line of the file and the key path of the problem;
#   text-level: arbitrary bytes and hostile YAML (tags, alias bombs, deep nesting, tabs, huge
#     numbers, bad UTF-8): a MissionError naming the file, and nothing in the file ever runs.

_SCHEMA_KEYS = sorted(
    {"name", "description", "frame", "reference", "generator", "file", "parameters", "samples", "start", "stop",
     "step", "timing", "waypoint_rate", "setpoint_rate", "settle", "position_tolerance", "speed_tolerance",
     "drift_tolerance", "hold", "timeout", "hover_after", "learning", "law", "gain", "stop_mse", "iterations",
     "stop_on_criterion", "options", "safety", "fence", "min", "max", "max_correction", "max_step", "max_speed",
     "max_tracking_error", "on_violation", "on_abort", "on_interrupt"}
    | {p.name for shape in shapes.SHAPES.values() for p in shape.parameters}
    | {o.name for law in laws.LAWS.values() for o in law.options()})
_WORDS = ["enu", "ned", "csv", *shapes.SHAPES, *laws.LAWS, "refuse", "clip", "return", "land", "hold", "table.csv",
          "missing.csv", "", " ", ".", "..", "a/b", "x\ny", "tab\there", "nul\x00", "2001-13-45", "1e400", "~",
          "!!python/object/apply:os.system", "*alias", "Γ"]
_SPECIAL_NUMBERS = [0, -0.0, -1, 1, 2, 5e-324, 1e-320, 0.01, 0.5, 1.0, 10, 20, 50, 50.0001, 60, 100, 101, 600, 601,
                    2 ** 53 + 1, 2 ** 63, -2 ** 63, 10 ** 400, -10 ** 400, 1e300, 1e308, -1e308,
                    1.7976931348623157e308, math.inf, -math.inf, math.nan]
_numbers = st.one_of(st.sampled_from(_SPECIAL_NUMBERS), st.sampled_from(_SPECIAL_NUMBERS), st.floats(),
                     st.integers(-10 ** 30, 10 ** 30))
_scalars = st.one_of(st.none(), st.booleans(), _numbers, st.sampled_from(_WORDS), st.text(max_size=12))
_keys = st.one_of(st.sampled_from(_SCHEMA_KEYS), st.text(max_size=8))
_values = st.recursive(
    _scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=5), st.dictionaries(_keys, inner, max_size=3)),
    max_leaves=8)


def _tree_paths(tree, prefix=()):
    """Every node of a plain yaml tree as (path, node), parents before children, in file order."""
    yield prefix, tree
    if isinstance(tree, dict):
        for key, value in tree.items():
            yield from _tree_paths(value, prefix + (key,))
    elif isinstance(tree, list):
        for i, value in enumerate(tree):
            yield from _tree_paths(value, prefix + (i,))


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _times(value, factor):
    """value * factor, or the value itself when an integer is too large for a float."""
    try:
        return value * factor
    except OverflowError:
        return value


def _set(tree, path, value):
    """`tree` with the node at `path` replaced (the root replaced when the path is empty)."""
    if not path:
        return value
    parent = tree
    for part in path[:-1]:
        parent = parent[part]
    parent[path[-1]] = value
    return tree


def _parent(tree, path):
    for part in path[:-1]:
        tree = tree[part]
    return tree


@st.composite
def _mutated_mission(draw):
    """(name of the shipped mission or 'csv', its mutated tree, the mutations as text for the report)."""
    name = draw(st.sampled_from(sorted(BUNDLED) + ["csv"]))
    tree = yaml.safe_load(csv_mission() if name == "csv" else BUNDLED[name].read_text(encoding="utf-8"))
    done = []
    for _ in range(draw(st.integers(1, 4))):
        nodes = list(_tree_paths(tree))
        kind = draw(st.sampled_from(["delete", "add", "rename", "replace", "replace", "word", "number", "number",
                                     "scale", "list", "copy"]))
        if kind == "delete":
            candidates = [p for p, _ in nodes if p]
        elif kind in ("add", "rename"):
            candidates = [p for p, n in nodes if isinstance(n, dict)]
        elif kind == "number":
            candidates = [p for p, n in nodes if _is_number(n)]
        elif kind == "word":
            candidates = [p for p, n in nodes if isinstance(n, str)]
        elif kind == "scale":
            candidates = [p for p, n in nodes if isinstance(n, (dict, list))]
        elif kind == "list":
            candidates = [p for p, n in nodes if isinstance(n, list)]
        else:
            candidates = [p for p, _ in nodes]
        if not candidates:
            continue
        path = draw(st.sampled_from(candidates))
        node = dict(nodes)[path]
        if kind == "delete":
            del _parent(tree, path)[path[-1]]
        elif kind == "add":  # a key the schema knows, in the wrong place, or an unknown one
            key = draw(st.one_of(_keys, st.none(), st.integers(), st.booleans()))
            node[key] = draw(_values)
            path += (key,)
        elif kind == "rename":
            if not node:
                continue
            old = draw(st.sampled_from(list(node)))
            new = draw(st.one_of(_keys, st.just(str(old)[:-1] + "_"), st.just(str(old).upper())))
            node[new] = node.pop(old)
            path += (f"{old}->{new}",)
        elif kind == "replace":  # any other type: None, bool, number, text, list, mapping
            tree = _set(tree, path, draw(_values))
        elif kind == "word":  # another word the schema knows: law norm-optimal, generator csv, frame ned, ...
            tree = _set(tree, path, draw(st.sampled_from(_WORDS)))
        elif kind == "number":  # out of range, non-finite, huge, negative, just over a limit
            tree = _set(tree, path, draw(st.one_of(
                _numbers, st.sampled_from([-node, _times(node, 1e6), _times(node, 1e-6), _times(node, 1 + 1e-9),
                                           _times(node, 1 - 1e-9)]))))
        elif kind == "scale":  # every number of a section scaled together: amplitude, omega and z at once
            factor = draw(st.sampled_from([-1, 0, 1e-300, 1e3, 1e150, 1e300, 1e308]))
            for sub, value in list(_tree_paths(node)):
                if _is_number(value):
                    node = _set(node, sub, _times(value, factor))
            tree = _set(tree, path, node)
        elif kind == "list":
            change = draw(st.sampled_from(["empty", "drop", "extend", "double"]))
            if change == "empty":
                node.clear()
            elif change == "drop" and node:
                del node[draw(st.integers(0, len(node) - 1))]
            elif change == "extend":
                node.extend(draw(st.lists(_values, min_size=1, max_size=3)))
            else:
                node.extend(list(node))
        else:  # a real value of the mission moved to another place (a mapping where a list goes, ...)
            source = draw(st.sampled_from([p for p, _ in nodes]))
            tree = _set(tree, path, copy.deepcopy(dict(nodes)[source]))
            path += (f"<-{'.'.join(map(str, source))}",)
        done.append(f"{kind} {'.'.join(map(str, path))}")
    return name, tree, done


def _rendered(path) -> str:
    """A key path as missions.py writes it in messages."""
    return ".".join(str(p) if str(p).isprintable() else repr(p) for p in path) or "(top level)"


def _check_invariants(m: Mission) -> None:
    """What a mission that loads guarantees to the flight code."""
    assert isinstance(m, Mission)
    assert m.frame in ("enu", "ned")
    assert m.name.strip() and m.name.isprintable() and not any(c in m.name for c in "/\\") and m.name not in (".", "..")
    rows, times = m.rows, m.times
    assert rows.ndim == 2 and rows.shape[1] == 4 and len(rows) >= 1 and times.shape == (len(rows),)
    assert np.all(np.isfinite(rows)), f"non-finite reference rows: {rows[~np.isfinite(rows).all(axis=1)][:3]}"
    assert np.all(np.isfinite(times)) and np.all(np.diff(times) > 0), "sample times must increase"
    assert np.all(np.isfinite(m.rows_ned()))
    s = m.safety
    lo, hi = np.array(s.fence_min), np.array(s.fence_max)
    assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)
    assert np.all(rows[:, :3] >= lo) and np.all(rows[:, :3] <= hi), "a row outside the fence"
    # Nothing below the ground (z = 0): every row above it, the fence's floor not under it.
    assert np.all(m.rows_ned()[:, 2] < 0), "a row on or below the ground"
    assert (lo[2] if m.frame == "enu" else -hi[2]) >= 0, "a fence reaching below the ground"
    assert len(m.name.encode()) <= 200, "a name too long for a run directory"
    t = m.timing
    assert 0 < t.waypoint_rate <= 50 and 2 <= t.setpoint_rate <= 100 and t.setpoint_rate >= t.waypoint_rate
    assert 0 < t.settle_position <= 1 and 0 < t.settle_speed <= 1 and 0 < t.settle_drift <= 1
    assert 0 <= t.settle_hold <= 60 and t.settle_hold < t.settle_timeout <= 600 and 0 <= t.hover_after <= 60
    assert math.isfinite(m.duration) and m.duration > 0
    steps = np.linalg.norm(np.diff(rows[:, :3], axis=0), axis=1)
    assert steps.size == 0 or (steps.max() <= s.max_step and steps.max() * t.waypoint_rate <= s.max_speed)
    assert 0 < s.max_correction <= 10 and 0 < s.max_step <= 10 and 0 < s.max_speed <= 20
    assert 0 < s.max_tracking_error <= 20
    assert (s.on_violation, s.on_abort, s.on_interrupt) in [(v, a, i) for v in ("refuse", "clip")
                                                            for a in ("return", "land") for i in ("land", "hold")]
    learning = m.learning
    assert learning.law in laws.LAWS and len(learning.gain) == 4 and all(0 <= g <= 2 for g in learning.gain)
    assert 0 < learning.stop_mse <= 10 and type(learning.iterations) is int and 0 <= learning.iterations <= 100
    assert isinstance(learning.stop_on_criterion, bool)
    laws.create(learning.law, learning.options)  # the options the flight will use resolve
    json.dumps(m.summary(), allow_nan=False)


def _refusal(path: Path, problem: BaseException) -> str:
    """The message of a refusal, which must be a MissionError itself, on one line, without a traceback."""
    assert type(problem) is MissionError, f"{type(problem).__name__} escaped the loader: {problem!r}"
    message = str(problem)
    assert "\n" not in message and "\r" not in message, f"not one line: {message!r}"
    assert "Traceback" not in message and 'File "' not in message, message
    assert message.startswith(f"{path}"), f"does not name the file: {message!r}"
    return message


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    """A folder shared by the examples of one test (hypothesis refuses function-scoped tmp_path)."""
    folder = tmp_path_factory.mktemp("hypothesis")
    (folder / "table.csv").write_text(GOOD_CSV, encoding="utf-8")
    return folder


@pytest.mark.slow  # 500 hypothesis cases
@settings(max_examples=500, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(case=_mutated_mission())
def test_mutated_mission_trees_load_or_name_the_key(fuzz_dir, case):
    _, tree, mutations = case
    text = yaml.safe_dump(tree, sort_keys=False)
    path = fuzz_dir / "fuzz.yaml"
    path.write_text(text, encoding="utf-8")
    try:
        with warnings.catch_warnings():  # a numpy overflow or any other warning while loading is a bug too
            warnings.simplefilter("error")
            m = load_mission(str(path))
    except Exception as problem:  # noqa: BLE001 - which exception is exactly what is tested
        message = _refusal(path, problem)
        event("refused")
        # FILE:LINE: key.path: problem -- the line is one of the file's, the key path one of the tree's
        # (or a key the schema wanted under one of its mappings)
        found = re.match(re.escape(f"{path}:") + r"(\d+): ", message)
        assert found, f"no line number: {message!r} after {mutations}"
        assert 1 <= int(found.group(1)) <= max(1, text.count("\n")), message
        rest = message[found.end():]
        assert not rest.startswith("not valid YAML"), f"yaml.safe_dump wrote what the loader cannot read: {message!r}"
        nodes = dict(_tree_paths(tree))
        # a section written as null reads as an empty one, so a key can be missing under it too
        wanted = {p + (k,) for p, n in nodes.items() if isinstance(n, dict) or n is None for k in _SCHEMA_KEYS}
        wanted |= {p + (i,) for p, n in nodes.items() if isinstance(n, list) for i in range(4)}
        keys = {_rendered(p) for p in set(nodes) | wanted}
        assert any(rest.startswith(f"{key}: ") for key in keys), \
            f"no key path of the mission in {message!r} after {mutations}"
    else:
        event("loaded")
        _check_invariants(m)


_HOSTILE = [  # YAML that must be refused as data, never constructed as objects; the test fills in {marker}
    "!!python/object/apply:os.system ['touch {marker}']",
    "!!python/object/apply:subprocess.check_output [['touch', '{marker}']]",
    "!!python/object/new:os.system ['touch {marker}']",
    "!!python/object/apply:os.system\n  args: ['touch {marker}']",
    "!!python/name:os.system", "!!python/module:os", "!!python/object:builtins.dict {a: 1}",
    "!<tag:yaml.org,2002:python/object/apply:os.system> ['touch {marker}']",
    "!os.system ['touch {marker}']", "!!binary aGVsbG8=", "!!binary '@@@'", "!!timestamp 2001-12-14",
    "!!timestamp not-a-date", "2001-13-45", "2001-02-30 25:61:61", "!!int foo", "!!int 0x", "!!float x",
    "!!bool maybe", "!!set {a: null}", "!!omap [a: 1]", "!!pairs [a: 1]", "!!str 1", "!!null x", "!!merge x",
    "!!value x", "!local 1", "&a [*a]", "&a {b: *a}", "*undefined", "[", "{", "}", "]", "'", '"', "|", ">", "? [a]",
    "? {a: 1}", "- a", "--- x", "...", "%YAML 1.1", "0x_", "0o9", "1_000", ".nan", "-.inf", "1.0e+400", "-1.0e+400",
    "0.0e-400", "1" + "0" * 400, "1" * 4301, "0b" + "1" * 5000, "\t", "\x00", "\x07", "\x85", "\u2028", "\ufeff",
    "\ud7ff", "\U0001f681",
]
_MISSION_LINES = LEMNISCATE_TEXT.splitlines()


@st.composite
def _hostile_text(draw):
    """The bytes of a mission file: random, or the bundled lemniscate with hostile pieces in it."""
    kind = draw(st.sampled_from(["bytes", "text", "splice", "splice", "splice", "bomb", "deep", "number", "byte"]))
    hostile = st.sampled_from(_HOSTILE)
    if kind == "bytes":
        return draw(st.binary(max_size=300))
    if kind == "text":
        return draw(st.text(max_size=300)).encode("utf-8", "surrogatepass")
    if kind == "splice":  # a line of the mission replaced by, or completed with, a hostile piece
        lines = list(_MISSION_LINES)
        for _ in range(draw(st.integers(1, 3))):
            n = draw(st.integers(0, len(lines) - 1))
            piece = draw(st.one_of(hostile, hostile, hostile, st.text(max_size=20)))
            head, colon, _ = lines[n].partition(": ")
            how = draw(st.sampled_from(["value", "line", "key", "indent"]))
            if how == "value" and colon:
                lines[n] = f"{head}: {piece}"
            elif how == "key":
                lines[n] = f"{piece}: {lines[n].strip()}"
            elif how == "indent":
                lines[n] = draw(st.sampled_from(["\t", " ", "   ", "\t  "])) + lines[n]
            else:
                lines.insert(n, piece)
        return "\n".join(lines).encode("utf-8", "surrogatepass")
    if kind == "bomb":  # billion laughs, of a modest size: refused or loaded fast, never expanded
        width, levels = draw(st.integers(2, 8)), draw(st.integers(1, 7))
        refs = ["a0: &a0 [lol]"] + [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]"
                                    for i in range(1, levels + 1)]
        where = draw(st.sampled_from(["top", "value"]))
        if where == "top":
            return ("\n".join(refs) + "\n" + LEMNISCATE_TEXT).encode()
        return (LEMNISCATE_TEXT.replace("  stop_mse: 0.01 ", "  stop_mse: [" + ", ".join(
            r.split(": ", 1)[1] for r in refs) + "]\n  #") + "\n").encode()
    if kind == "deep":
        depth = draw(st.sampled_from([10, 100, 300, 1000, 3000]))
        style = draw(st.sampled_from(["[", "{a: ", "block", "- "]))
        if style == "[":
            nested = "[" * depth + "]" * depth
        elif style == "{a: ":
            nested = "{a: " * depth + "1" + "}" * depth
        elif style == "block":
            nested = "\n" + "".join(" " * i + "a:\n" for i in range(1, depth)) + " " * depth + "a: 1"
        else:
            nested = "\n" + "".join(" " * i + "-\n" for i in range(1, depth)) + " " * depth + "- 1"
        return LEMNISCATE_TEXT.replace("  hover_after: 2.0", "  hover_after: " + nested).encode()
    if kind == "number":
        digits = draw(st.sampled_from([20, 310, 400, 4300, 4301, 10_000]))
        sign = draw(st.sampled_from(["", "-", "+", "0.", "1.", "1e", "0x"]))
        key = draw(st.sampled_from(["waypoint_rate", "iterations", "stop_mse", "hover_after", "max_speed"]))
        line = next(line for line in _MISSION_LINES if f"{key}:" in line)
        return LEMNISCATE_TEXT.replace(line, f"{line.split(':')[0]}: {sign}{'9' * digits}").encode()
    data = LEMNISCATE_TEXT.encode("utf-8")  # a raw byte that is not UTF-8 or not allowed in YAML
    i = draw(st.integers(0, len(data)))
    return data[:i] + draw(st.sampled_from([b"\xff", b"\xfe", b"\x80", b"\xc3", b"\xed\xa0\x80", b"\x00",
                                            b"\x1b", b"\r", b"\t"])) + data[i:]


@pytest.mark.slow  # 400 hypothesis cases
@settings(max_examples=400, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(data=_hostile_text())
def test_hostile_mission_text_is_only_ever_a_mission_error(fuzz_dir, data):
    marker = fuzz_dir / "evaluated"
    path = fuzz_dir / "hostile.yaml"
    if b"{marker}" in data:
        event("carries a tag that would run code")
    path.write_bytes(data.replace(b"{marker}", str(marker).encode()))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            m = load_mission(str(path))
    except Exception as problem:  # noqa: BLE001 - which exception is exactly what is tested
        message = _refusal(path, problem)
        assert re.match(re.escape(f"{path}") + r"(:\d+)?: ", message), message
        event("refused")
    else:
        event("loaded")
        _check_invariants(m)
    assert not marker.exists(), f"loading the mission ran code: {data[:200]!r}"


# What the two properties found in missions.py (and review next to them), kept as fixed examples:
# each used to escape the loader as another exception, load NaN rows, warn, or break the message's line.
_TIMES_REPEAT = ("{start: 0.0, stop: 21.0, step: 0.5}", "{start: 1.0e+16, stop: 1.0000000000000004e+16, step: 0.5}")


@pytest.mark.parametrize("edits, where, key, fragment", [
    # PyYAML's scalar constructors raise plain Python errors, not YAMLError
    pytest.param([("hover_after: 2.0", "hover_after: 2001-13-45")], "hover_after", "timing.hover_after",
                 "not a valid timestamp", id="bad-date"),
    pytest.param([("hover_after: 2.0", "hover_after: !!timestamp not-a-date")], "hover_after", "timing.hover_after",
                 "not a valid timestamp", id="bad-timestamp-tag"),
    pytest.param([("hover_after: 2.0", "hover_after: !!int foo")], "hover_after", "timing.hover_after",
                 "not a valid int", id="int-tag-on-text"),
    pytest.param([("hover_after: 2.0", "hover_after: !!float x")], "hover_after", "timing.hover_after",
                 "not a valid float", id="float-tag-on-text"),
    pytest.param([("hover_after: 2.0", "hover_after: !!bool maybe")], "hover_after", "timing.hover_after",
                 "not a valid bool", id="bool-tag-on-text"),
    pytest.param([("hover_after: 2.0", "!!int foo: 2.0")], "foo", "timing", "not a valid int", id="int-tag-on-key"),
    # Python's 4300-digit limit on int(text) and on str(int)
    pytest.param([("iterations: 5", "iterations: " + "9" * 4301)], "iterations:", "learning.iterations",
                 "4301 characters", id="int-over-4300-digits"),
    pytest.param([("iterations: 5", "iterations: 0x" + "9" * 4000)], "iterations:", "learning.iterations",
                 "too large", id="hex-int-over-4300-digits"),
    pytest.param([("frame: enu", "frame: 0b" + "1" * 15000)], "frame", "frame", "too large",
                 id="binary-int-over-4300-digits"),
    # the option check once did int(value) before its range check: int(nan), int(inf) raised
    pytest.param([("law: p-type", "law: norm-optimal\n  options: {lead: .nan}")], "options",
                 "learning.options.lead", "finite", id="nan-int-option"),
    pytest.param([("law: p-type", "law: norm-optimal\n  options: {memory: -.inf}")], "options",
                 "learning.options.memory", "finite", id="infinite-int-option"),
    # omega * t overflows, sin(inf) is NaN, and NaN is never outside the fence: this mission used to load
    pytest.param([("omega: 0.3", "omega: 1.0e+308")], "parameters", "reference.parameters", "not finite",
                 id="omega-overflows-to-nan-rows"),
    # a step below the float resolution at start: t repeats; the rows barely move, so this used to load
    pytest.param([("omega: 0.3", "omega: 1.0e-20"), _TIMES_REPEAT], "samples", "reference.samples.step",
                 "do not increase", id="sample-times-repeat"),
])
def test_fuzz_findings_are_mission_errors(tmp_path, edits, where, key, fragment):
    text = T
    for old, new in edits:
        text = edit(text, old, new)
    path = write(tmp_path, text)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning from numpy on the way either
        assert_error(path, line_of(text, where), key, fragment)


def test_a_table_name_with_a_line_break_keeps_the_message_on_one_line(tmp_path):
    text = csv_mission('"table\\n.csv"')
    assert_error(write(tmp_path, text), line_of(text, "file:"), "reference.file", "cannot read the table",
                 "table\\n.csv")


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
def test_csv_file_that_never_ends_is_refused_at_once(tmp_path, device):
    text = csv_mission().replace("table.csv", device)
    started = time.monotonic()
    assert_error(write(tmp_path, text), line_of(text, "file:"), "reference.file", "not a regular file")
    assert time.monotonic() - started < 2


def test_csv_file_over_the_size_limit_is_refused_without_reading_it_all(tmp_path, monkeypatch):
    from ilc_companion.missions import schema

    monkeypatch.setattr(schema, "REFERENCE_FILE_LIMIT", 2**20)
    (tmp_path / "table.csv").write_text("t,x,y,z\n" + "".join(f"{i},0,0,1\n" for i in range(120_000)))
    text = csv_mission()
    assert_error(write(tmp_path, text), line_of(text, "file:"), "reference.file", "is over 1 MiB")


@pytest.mark.parametrize("frame, z, fence, says", [
    ("enu", "-1.0", "{min: [-1.6, -1.6, -2.0], max: [1.6, 1.6, 2.0]}",
     "safety.fence.min: the fence's floor is 2 m below"),
    ("enu", "-1.0", "{min: [-1.6, -1.6, 0.0], max: [1.6, 1.6, 2.0]}", "reference: reference row 0 is at z = -1, below"),
    ("enu", "0.0", "{min: [-1.6, -1.6, 0.0], max: [1.6, 1.6, 2.0]}", "reference: reference row 0 is at z = 0, on the"),
    ("ned", "1.0", "{min: [-1.6, -1.6, -2.0], max: [1.6, 1.6, 2.0]}",
     "safety.fence.max: the fence's floor is 2 m below"),
    ("ned", "1.0", "{min: [-1.6, -1.6, -2.0], max: [1.6, 1.6, 0.0]}", "reference row 0 is at z = 1, below the ground"),
])
def test_a_path_or_fence_below_the_ground_is_a_mission_error(tmp_path, frame, z, fence, says):
    text = edit(LEMNISCATE_TEXT, "frame: enu", f"frame: {frame}")
    text = edit(text, "z: 1.0, yaw_deg", f"z: {z}, yaw_deg")
    text = edit(text, "fence: {min: [-1.6, -1.6, 0.3], max: [1.6, 1.6, 2.0]}", f"fence: {fence}")
    message = mission_error(write(tmp_path, text))
    assert says in message, message


@pytest.mark.parametrize("written, says", [
    ("1e9", "'1e9', which YAML reads as text: write 1000000000.0"),
    ("1e-3", "'1e-3', which YAML reads as text: write 0.001"),
    ("NaN", "'NaN' (text to YAML; and NaN or infinity cannot fly)"),
    ("inf", "'inf' (text to YAML; and NaN or infinity cannot fly)"),
    (".nan", "expected a finite number, got nan"),
])
def test_numbers_yaml_reads_as_text_get_a_hint(tmp_path, written, says):
    text = edit(LEMNISCATE_TEXT, "stop_mse: 0.01 ", f"stop_mse: {written} ")
    assert_error(write(tmp_path, text), line_of(text, "stop_mse:"), "learning.stop_mse", says)


def test_a_ned_yaw_of_any_size_is_sent_as_an_angle_and_a_fence_stays_within_10_km(tmp_path):
    m = load_mission(str(write(tmp_path, ned_lemniscate(yaw_deg="1.0e+300"), "yawed.yaml")))
    assert np.all(np.abs(m.rows_ned()[:, 3]) <= np.pi)  # what reaches the link is an angle, not 1e300
    far = edit(LEMNISCATE_TEXT, "fence: {min: [-1.6, -1.6, 0.3], max: [1.6, 1.6, 2.0]}",
               "fence: {min: [-1.0e+39, -1.6, 0.3], max: [1.6, 1.6, 2.0]}")
    assert "a fence reaches beyond 10000 m" in mission_error(write(tmp_path, far, "far.yaml"))


def test_a_mission_file_over_1_mib_is_refused_without_reading_it_all(tmp_path):
    huge = tmp_path / "huge.yaml"
    with open(huge, "wb") as handle:
        handle.truncate(1500 * 2**20)  # sparse: 1.5 GB a reader that reads it all would hold
    started = time.monotonic()
    assert "over 1 MiB, not a mission" in mission_error(huge)
    assert time.monotonic() - started < 2


# ---- laws, shapes and fields each declared once -----------------------------------------------


def test_a_mission_naming_only_its_law_flies_the_law_s_tuned_gain_and_options(tmp_path):
    text = edit(T, "  gain: [0.2, 0.2, 0.0, 0.0]   # Γ over (x, y, z, yaw), seed eq. 18\n", "")
    m = load_mission(str(write(tmp_path, edit(text, "law: p-type", "law: norm-optimal"), "tuned.yaml")))
    assert m.learning.gain == (0.8, 0.8, 0.0, 0.0) and m.learning.options == {}
    assert m.summary()["options"] == laws.create("norm-optimal").as_options()
    # A gain written is the mission's, whatever the law's own.
    written = load_mission(str(write(tmp_path, edit(T, "law: p-type", "law: norm-optimal"), "written.yaml")))
    assert written.learning.gain == (0.2, 0.2, 0.0, 0.0)


def test_a_law_without_a_gain_of_its_own_needs_the_mission_s(tmp_path, monkeypatch):
    monkeypatch.setattr(laws, "LAWS", dict(laws.LAWS))
    monkeypatch.setattr(laws.PType, "default_gain", None)
    text = edit(T, "  gain: [0.2, 0.2, 0.0, 0.0]   # Γ over (x, y, z, yaw), seed eq. 18\n", "")
    message = mission_error(write(tmp_path, text))
    assert message.endswith("learning.gain: missing (expected a list of 4 numbers (x, y, z, yaw))"), message


def test_a_shape_registered_in_one_file_is_a_generator_missions_name(tmp_path, monkeypatch):
    monkeypatch.setattr(shapes, "SHAPES", dict(shapes.SHAPES))

    @shapes.shape("line", shapes.Setting("length", "positive", 1.0, "m", "along x", high=3.0), shapes.HEIGHT)
    def line(t, p):
        """A line along x, out and back."""
        x = p["length"] * np.abs(np.sin(0.1 * t))
        return np.c_[x, np.zeros_like(t), np.full_like(t, p["z"]), np.zeros_like(t)]

    text = edit(T, "generator: lemniscate", "generator: line")
    m = load_mission(str(write(tmp_path, edit(text, "amplitude: 1.0, omega: 0.3, z: 1.0, yaw_deg: 0.0",
                                              "length: 1.5, z: 1.0"), "line.yaml")))
    np.testing.assert_allclose(m.rows[:, 0], 1.5 * np.abs(np.sin(0.1 * m.times)))
    too_long = write(tmp_path, edit(text, "amplitude: 1.0, omega: 0.3, z: 1.0, yaw_deg: 0.0", "length: 4.0, z: 1"))
    assert mission_error(too_long).endswith("reference.parameters.length: 4.0 is out of range (expected at most 3.0 m)")
    unknown = write(tmp_path, edit(T, "generator: lemniscate", "generator: spiral"))
    assert "is not one of: lemniscate, circle, rectangle, figure-eight-3d, line, csv" in mission_error(unknown)


def test_a_law_registered_in_one_file_is_a_law_missions_name(tmp_path, monkeypatch):
    from dataclasses import dataclass

    monkeypatch.setattr(laws, "LAWS", dict(laws.LAWS))

    @laws.register
    @dataclass(frozen=True)
    class Cautious(laws.PType):
        name = "cautious"
        default_gain = (0.1, 0.1, 0.0, 0.0)
        patience: int = laws.option(2, 1, 5, "flights", "flights between steps")

    text = edit(T, "  gain: [0.2, 0.2, 0.0, 0.0]   # Γ over (x, y, z, yaw), seed eq. 18\n", "")
    m = load_mission(str(write(tmp_path, edit(text, "law: p-type", "law: cautious"), "cautious.yaml")))
    assert m.learning.gain == (0.1, 0.1, 0.0, 0.0) and m.summary()["options"] == {"patience": 2}
    bad = write(tmp_path, edit(text, "law: p-type", "law: cautious\n  options: {patience: 9}"))
    assert mission_error(bad).endswith("learning.options.patience: law cautious option patience: 9 is out of range "
                                       "(expected 1 to 5 flights)")


def test_every_mission_field_is_declared_once_and_read_from_its_declaration(monkeypatch):
    from ilc_companion import missions

    table = "\n".join(missions.fields_table())
    for f in missions.FIELDS:
        assert f"| `{f.name}` | {f.unit} | {f.default_shown()} |" in table
    # The readers take defaults and bounds from the declaration: change one and the mission follows.
    hover = missions.FIELD["timing.hover_after"]
    monkeypatch.setitem(missions.FIELD, hover.name, dataclasses.replace(hover, default=7.5))
    assert load_mission("circle").timing.hover_after == 7.5
    monkeypatch.setitem(missions.FIELD, hover.name, dataclasses.replace(hover, default=2.0, high=1.0))
    with pytest.raises(MissionError, match=r"timing.hover_after: 2.0 is out of range \(expected 0.0 to 1.0 s\)"):
        load_mission("lemniscate")


def test_docs_missions_holds_the_tables_check_fields_prints_from_the_declarations(capsys):
    """docs/missions.md is what `check --fields` generates: a key, shape parameter or law option
    declared differently (default, unit, bounds, help) fails here until the page is regenerated."""
    from ilc_companion.cli import main

    assert main(["check", "--fields"]) == 0
    printed = capsys.readouterr().out
    page = (Path(__file__).resolve().parents[1] / "docs" / "missions.md").read_text(encoding="utf-8")
    assert printed.strip() in page, "regenerate the tables of docs/missions.md with 'ilc-companion check --fields'"


# ---- what check accepts, fly can fly (issue 19, item 9) ----------------------------------------


@pytest.mark.parametrize("hold, timeout", [("5.0", "3"), ("2.0", "2"), ("60.0", "0.5")])
def test_a_settle_timeout_not_longer_than_the_hold_is_refused(tmp_path, hold, timeout):
    # The settle check needs `hold` seconds of still reports before a flight starts: a timeout that
    # is not longer than that always expires first, so fly would fail every time.
    text = edit(T, "hold: 2.0, timeout: 60}", f"hold: {hold}, timeout: {timeout}}}")
    message = assert_error(write(tmp_path, text), line_of(text, "settle:"), "timing.settle.timeout",
                           f"{float(timeout)} s", f"hold {float(hold)} s", "longer")
    assert "\n" not in message


def test_a_settle_timeout_just_longer_than_the_hold_loads(tmp_path):
    m = load_mission(str(write(tmp_path, edit(T, "hold: 2.0, timeout: 60}", "hold: 2.0, timeout: 2.5}"))))
    assert (m.timing.settle_hold, m.timing.settle_timeout) == (2.0, 2.5)


@pytest.mark.parametrize("law", list(laws.LAWS))
def test_a_yaw_gain_loads_for_every_law_because_every_law_learns_yaw(tmp_path, law):
    text = edit(T, "law: p-type", f"law: {law}")
    text = edit(text, "gain: [0.2, 0.2, 0.0, 0.0]", "gain: [0.2, 0.2, 0.0, 0.5]")
    assert load_mission(str(write(tmp_path, text))).learning.gain == (0.2, 0.2, 0.0, 0.5)


def test_the_bundled_missions_learn_no_yaw():
    """Their MSE lists are the seed's and earlier releases' to every digit: a yaw gain would move them."""
    shipped = sorted((Path(__file__).resolve().parents[1] / "missions").glob("*.yaml"))
    assert shipped
    for path in shipped:
        assert load_mission(str(path)).learning.gain[3] == 0, path.name


def test_the_gain_s_help_says_which_axes_are_learned_and_the_laws_do_that():
    """The help of learning.gain (docs/missions.md, check --fields) and what every law does agree:
    a non-zero entry learns its axis, a zero one leaves the axis at its reference."""
    from ilc_companion.missions import FIELD

    help_text = FIELD["learning.gain"].help
    assert "non-zero entries choose the axes learned" in help_text and "yaw" in help_text
    m = load_mission("lemniscate")
    reference = m.rows
    rng = np.random.default_rng(0)
    gain = (0.5, 0.0, 0.5, 0.0)  # x and z learned, y and yaw not
    for name in laws.LAWS:
        law = laws.create(name)
        tables = [laws.initial_table(reference)]
        positions, errors = [], []
        for _ in range(3):  # a loop with a lag and an offset on every axis
            u = tables[-1]
            y = 0.8 * u[:, :3] + 0.2 * np.r_[u[:1, :3], u[:-1, :3]] + [0.05, -0.04, 0.03]
            y += rng.normal(0, 1e-3, y.shape)
            positions.append(y)
            errors.append(np.c_[reference[:, :3] - y[1:], np.zeros(len(reference))])
            tables.append(law.next_table(tables, positions, errors, gain, reference)[0])
        learned = tables[-1] - laws.initial_table(reference)
        assert np.abs(learned[:, 0]).max() > 1e-3 and np.abs(learned[:, 2]).max() > 1e-3, name
        assert np.all(learned[:, 1] == 0) and np.all(learned[:, 3] == 0), name


# ---- the YAML exponent hint (issue 19, item 12) -------------------------------------------------


@pytest.mark.parametrize("written", ["1e-300", "5e3", "2E-4", "-3e2", "1e20", "7e-12", "1.5e300"])
def test_the_exponent_hint_suggests_a_form_yaml_reads_as_the_same_number(tmp_path, written):
    text = edit(LEMNISCATE_TEXT, "stop_mse: 0.01 ", f"stop_mse: {written} ")
    message = assert_error(write(tmp_path, text), line_of(text, "stop_mse:"), "learning.stop_mse",
                           f"'{written}', which YAML reads as text")
    suggested = re.search(r"write (\S+) ", message).group(1)
    assert suggested != written
    value = yaml.safe_load(suggested)
    assert type(value) is float and value == float(written), (suggested, value)
    example = re.search(r"e\.g\. (\S+?)\)", message).group(1)  # the rule's own example parses too
    assert type(yaml.safe_load(example)) is float, example


# ---- a mission's size, duration and learning cost (issue 19, item 4) -----------------------------


def slow_path_csv(rows: int, rate: float = 50.0) -> str:
    """A table of `rows` rows along a slow figure-eight (steps of a few mm), 1/rate s apart: a CSV's
    t spacing is its waypoint rate (issue 23), so a table flown at another rate is sampled at it."""
    along = np.arange(rows) * 0.02  # the path's shape does not depend on the rate
    table = np.c_[np.arange(rows) / rate, np.sin(0.003 * along), 0.5 * np.sin(0.006 * along), np.ones(rows)]
    return "t,x,y,z\n" + "".join(f"{r[0]:.12g},{r[1]:.5f},{r[2]:.5f},{r[3]:.1f}\n" for r in table)


def fast_mission(law: str = "norm-optimal", rate: str = "50", file: str = "table.csv") -> str:
    """The lemniscate's settings, its reference a CSV table flown at `rate` rows/s by `law`."""
    text = edit(csv_mission(file), "waypoint_rate: 1.0", f"waypoint_rate: {rate}")
    text = edit(text, "setpoint_rate: 20 ", "setpoint_rate: 50 ")
    return edit(text, "law: p-type", f"law: {law}")


def refuse_plants(monkeypatch):
    """Fail the test if fly gets as far as making a plant."""
    def refuse(*args, **kwargs):
        raise AssertionError("fly made a plant for a mission it must refuse")
    monkeypatch.setattr(commands, "_in_process_plant", refuse)
    monkeypatch.setattr(commands, "open_link", refuse)
    monkeypatch.setattr(commands, "SitlChildProcess", refuse)


def one_json_line(out: str) -> dict:
    assert out.count("\n") == 1, out
    return json.loads(out)


def test_the_issue_s_100000_row_table_is_refused_by_check_and_fly_with_the_limit(tmp_path, capsys, monkeypatch):
    from ilc_companion import missions

    (tmp_path / "table.csv").write_text(slow_path_csv(100_000), encoding="utf-8")
    text = fast_mission()
    path = write(tmp_path, text, "long.yaml")
    started = time.monotonic()
    assert cli.main(["check", str(path), "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1 and "Traceback" not in captured.err
    assert captured.err.startswith(f"ilc-companion check: {path}:{line_of(text, 'file:')}: reference.file: ")
    assert "has 100000 rows" in captured.err and f"over the {missions.MAX_ROWS} a mission may have" in captured.err
    refuse_plants(monkeypatch)
    out = tmp_path / "runs"
    assert cli.main(["fly", "--mission", str(path), "--plant", "in-process", "--json", "--out", str(out)]) == 2
    captured = capsys.readouterr()
    result = one_json_line(captured.out)
    assert result["exit_code"] == 2 and result["run_dir"] is None
    assert f"has 100000 rows, over the {missions.MAX_ROWS}" in result["error"]
    assert captured.err == f"ilc-companion fly: {result['error']}\n"
    assert not out.exists()
    assert time.monotonic() - started < 60  # refused on reading, not after a learning step


def test_rows_up_to_the_limit_load_and_one_more_is_refused(tmp_path, monkeypatch):
    from ilc_companion.missions import schema

    monkeypatch.setattr(schema, "MAX_ROWS", 300)  # the rule, at a size that loads fast
    (tmp_path / "table.csv").write_text(slow_path_csv(300), encoding="utf-8")
    assert len(load_mission(str(write(tmp_path, fast_mission("p-type"), "limit.yaml"))).rows) == 300
    (tmp_path / "table.csv").write_text(slow_path_csv(301), encoding="utf-8")
    assert_error(write(tmp_path, fast_mission("p-type")), line_of(fast_mission(), "file:"), "reference.file",
                 "has 301 rows, over the 300 a mission may have")
    shaped = edit(T, "samples: {start: 0.0, stop: 21.0, step: 0.5}", "samples: {start: 0.0, stop: 30.0, step: 0.1}")
    assert_error(write(tmp_path, shaped), line_of(shaped, "samples:"), "reference.samples.step",
                 "gives 301 rows, over the 300 a mission may have")
    on_it = edit(T, "samples: {start: 0.0, stop: 21.0, step: 0.5}", "samples: {start: 0.0, stop: 29.9, step: 0.1}")
    assert len(load_mission(str(write(tmp_path, on_it, "on.yaml"))).rows) == 300


@pytest.mark.parametrize("rate, refused", [("1.0e-6", True), ("0.02", True), ("0.0239", False), ("1.0", False)])
def test_a_flight_streams_its_rows_for_at_most_the_duration_limit(tmp_path, rate, refused):
    from ilc_companion import missions

    text = edit(T, "waypoint_rate: 1.0", f"waypoint_rate: {rate}")
    path = write(tmp_path, text)
    if not refused:  # 43 rows at 0.0239 rows/s: 1799 s
        assert load_mission(str(path)).duration <= missions.MAX_DURATION
        return
    message = assert_error(path, line_of(text, "waypoint_rate:"), "timing.waypoint_rate",
                           f"over the {missions.MAX_DURATION:g} s one flight may", "at least 0.0239")
    assert f"{43 / float(rate):.4g} s" in message


def test_a_law_s_row_limit_is_checked_before_the_first_flight(tmp_path, capsys, monkeypatch):
    limit = laws.create("norm-optimal").row_limit()
    (tmp_path / "table.csv").write_text(slow_path_csv(limit + 1), encoding="utf-8")
    text = fast_mission("norm-optimal")
    message = assert_error(write(tmp_path, text), line_of(text, "law:"), "learning.law",
                           f"{limit + 1} rows are too many for norm-optimal", f"at most {limit} rows",
                           "p-type-filtered")
    assert "cube" in message  # why: the step's time, while the vehicle hovers
    # The same table with a law that learns it loads; --law cannot swap in one that does not.
    path = write(tmp_path, fast_mission("p-type-filtered"), "filtered.yaml")
    assert len(load_mission(str(path)).rows) == limit + 1
    assert cli.main(["check", str(path), "--law", "norm-optimal"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ilc-companion check: --law norm-optimal: ") and err.count("\n") == 1
    assert f"at most {limit} rows" in err
    refuse_plants(monkeypatch)
    assert cli.main(["fly", "--mission", str(path), "--law", "norm-optimal", "--plant", "in-process", "--json",
                     "--out", str(tmp_path / "runs")]) == 2
    result = one_json_line(capsys.readouterr().out)
    assert result["exit_code"] == 2 and f"at most {limit} rows" in result["error"]
    # and at the limit it loads
    (tmp_path / "table.csv").write_text(slow_path_csv(limit), encoding="utf-8")
    assert len(load_mission(str(write(tmp_path, text, "at-limit.yaml"))).rows) == limit


@st.composite
def _sized_mission(draw):
    """(law, rows, rate, 'csv' or 'samples'): sizes and rates at, just under and just over the limits."""
    from ilc_companion import missions

    law = draw(st.sampled_from(list(laws.LAWS)))
    limit = min(laws.create(law).row_limit(), missions.MAX_ROWS)
    at_limits = st.sampled_from([2, 43, limit - 1, limit, limit + 1, missions.MAX_ROWS, missions.MAX_ROWS + 1,
                                 100_000])
    rows = draw(st.one_of(at_limits, at_limits, st.integers(2, 2 * limit)))
    at_limit = rows / missions.MAX_DURATION  # the slowest rate that streams the rows within the limit
    rate = draw(st.one_of(st.sampled_from([at_limit, at_limit * (1 + 1e-9), at_limit * (1 - 1e-9), 50.0,
                                           1.0e-6]), st.floats(1e-6, 50.0)))
    return law, rows, min(rate, 50.0), draw(st.sampled_from(["csv", "samples"]))


_TABLES: dict[tuple[int, str], str] = {}


@pytest.mark.slow  # 60 hypothesis cases, tables of up to 100,000 rows
@settings(max_examples=60, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(case=_sized_mission())
def test_missions_at_the_size_and_duration_limits_load_within_them_or_name_the_limit(fuzz_dir, case):
    from ilc_companion import missions

    law, rows, rate, how = case
    if how == "csv":  # sampled at the rate it flies at: a CSV's t says its rate
        written = missions.yaml_float(rate)
        if (rows, written) not in _TABLES:
            _TABLES[rows, written] = f"table-{rows}-{len(_TABLES)}.csv"
            (fuzz_dir / _TABLES[rows, written]).write_text(slow_path_csv(rows, float(written)), encoding="utf-8")
        text = fast_mission(law, written, _TABLES[rows, written])
    else:  # the lemniscate's 21 s sampled into `rows` rows
        text = edit(T, "samples: {start: 0.0, stop: 21.0, step: 0.5}",
                    f"samples: {{start: 0.0, stop: 21.0, step: {missions.yaml_float(21.0 / (rows - 1))}}}")
        text = edit(edit(text, "law: p-type", f"law: {law}"), "waypoint_rate: 1.0",
                    f"waypoint_rate: {missions.yaml_float(rate)}")
        text = edit(text, "setpoint_rate: 20 ", "setpoint_rate: 50 ")
    text = edit(text, "max_speed: 1.5", "max_speed: 20")  # what is tested is the size, not the speed
    path = fuzz_dir / "sized.yaml"
    path.write_text(text, encoding="utf-8")
    limit = min(laws.create(law).row_limit(), missions.MAX_ROWS)
    started = time.monotonic()
    try:
        m = load_mission(str(path))
    except Exception as problem:  # noqa: BLE001 - which exception is exactly what is tested
        message = _refusal(path, problem)
        event("refused: " + ("rows" if "a mission may have" in message else "duration" if "one flight may" in message
                             else "the law's rows" if "too many for" in message else "other"))
        assert rows > limit or rows / rate > missions.MAX_DURATION * (1 - 1e-9), f"refused within the limits: {message}"
        assert re.match(re.escape(f"{path}:") + r"\d+: [a-z_.]+: ", message), message
        # the limit it is over, named
        assert (f"over the {missions.MAX_ROWS} a mission may have" in message
                or f"over the {missions.MAX_DURATION:g} s one flight may" in message
                or f"at most {limit} rows" in message), message
    else:
        event("loaded")
        _check_invariants(m)
        assert len(m.rows) <= limit and m.duration <= missions.MAX_DURATION * (1 + 1e-9)
        step = laws.create(m.learning.law, m.learning.options)
        assert step.cost_problem(len(m.rows)) is None
        assert step.step_memory(len(m.rows)) <= laws.STEP_MEMORY_LIMIT  # measured: tests/test_laws.py
    assert time.monotonic() - started < 60  # loading measures; it never runs a step


# ---- fast paths: interpolation, feed-forward, acceleration, the shape's ramped clock ----------


def test_feed_forward_on_a_staircase_is_refused_with_the_fix(tmp_path):
    text = edit(LEMNISCATE_TEXT, "  hover_after: 2.0\n", "  hover_after: 2.0\n  feed_forward: velocity\n")
    assert_error(write(tmp_path, text), line_of(text, "feed_forward"), "timing.feed_forward",
                 "a held row does not move", "interpolation to spline")


def test_a_lead_needs_a_moving_path_and_a_start_it_does_not_jump_from(tmp_path):
    held = edit(LEMNISCATE_TEXT, "  hover_after: 2.0\n", "  hover_after: 2.0\n  lead: 0.2\n")
    assert_error(write(tmp_path, held), line_of(held, "lead"), "timing.lead", "a held row has no point ahead",
                 "interpolation to spline")
    fast = edit(FAST_TEXT, "  feed_forward: velocity+acceleration",
                "  feed_forward: velocity+acceleration\n  lead: 0.3")
    assert load_mission(str(write(tmp_path, fast, "fast.yaml"))).timing.lead == 0.3
    # The path at 1.9 s into its ramp is 0.9 m on: the first setpoint would leap there.
    far = edit(fast, "lead: 0.3", "lead: 1.9")
    assert_error(write(tmp_path, far, "far.yaml"), line_of(far, "lead: 1.9"), "timing.lead",
                 "the first setpoint would be 0.9", "over max_step 0.5", "shorten the lead")
    assert load_mission("lemniscate-fast").timing.lead == 0.0


def test_a_reference_that_asks_more_acceleration_than_allowed_is_refused(tmp_path):
    fast = edit(FAST_TEXT, "max_acceleration: 5.0", "max_acceleration: 1.0")
    message = assert_error(write(tmp_path, fast), line_of(fast, "max_acceleration"), "safety.max_acceleration",
                           "spline path asks", "over max_acceleration 1")
    peak = float(message.split("asks ")[1].split(" m/s^2")[0])
    assert 1.0 < peak < 3.0  # the lemniscate at 0.9 rad/s: about 1.6 m/s^2 at its peak
    # The same rows held as a staircase ask nothing of the path itself: that mission loads.
    held = edit(edit(fast, "interpolation: spline", "interpolation: hold"),
                "feed_forward: velocity+acceleration", "feed_forward: none")
    assert load_mission(str(write(tmp_path, held, "held.yaml"))).timing.interpolation == "hold"


def test_the_ramped_clock_starts_and_ends_the_path_at_rest():
    mission = load_mission("lemniscate-fast")
    rows, step = mission.rows[:, :2], 0.1
    speeds = np.linalg.norm(np.diff(rows, axis=0), axis=1) / step
    assert speeds[0] < 0.05 and speeds[-1] < 0.05  # at rest at both ends
    assert 1.2 < speeds.max() < 1.3  # the shape's own peak, 1.27 m/s, in the middle
    # Without the ramp the shape starts at full speed, which a spline at rest at its ends turns into
    # a jolt far over the limit: the mission says so.
    unramped = edit(FAST_TEXT, "ramp: 1.5", "ramp: 0.0")
    with pytest.raises(MissionError, match=r"safety.max_acceleration: the reference flown as a spline path asks"):
        load_mission_text(unramped)
    held = edit(edit(unramped, "interpolation: spline", "interpolation: hold"),
                "feed_forward: velocity+acceleration", "feed_forward: none")
    assert np.linalg.norm(np.diff(load_mission_text(held)[:2, :2], axis=0)) / step > 1.2


def test_a_ramp_longer_than_half_the_path_is_refused(tmp_path):
    text = edit(FAST_TEXT, "ramp: 1.5", "ramp: 5.0")
    assert_error(write(tmp_path, text), line_of(text, "ramp:"), "reference.samples.ramp", "write at most 4.25")


FAST_TEXT = (Path(__file__).resolve().parents[1] / "missions" / "lemniscate-fast.yaml").read_text()


def load_mission_text(text: str) -> np.ndarray:
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        return load_mission(str(write(Path(folder), text, "m.yaml"))).rows


def test_a_speed_schedule_whose_slow_stage_streams_too_long_is_refused(tmp_path):
    text = edit(LEMNISCATE_TEXT, "  stop_on_criterion: false", "  speeds: [0.001, 1.0]\n  stop_on_criterion: false")
    assert_error(write(tmp_path, text), line_of(text, "speeds:"), "learning.speeds",
                 "at 0.001 of its speed the path streams for 4.3e+04 s, over the 1800 s",
                 "start the schedule at 0.0239")
    fine = load_mission(str(write(tmp_path, edit(text, "[0.001, 1.0]", "[0.5, 1.0]"), "fine.yaml")))
    assert fine.summary()["slowest_flight_s"] == 2 * fine.summary()["duration_s"]


def test_a_ramp_of_a_few_ulps_is_the_clock_without_one_and_warns_of_nothing():
    """Found by the mutated-tree fuzz: ramp 5e-324 s overflowed t / ramp (a RuntimeWarning escaped)."""
    from ilc_companion.missions import ramped_clock

    t = np.linspace(-1.0, 10.0, 111)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tiny = ramped_clock(t, 0.0, 9.0, 5e-324)
    assert tiny == pytest.approx(ramped_clock(t, 0.0, 9.0, 0.0).clip(0.0, None), abs=1e-12)
