"""Bad command lines: one line naming the problem, the documented exit status (2: bad input, said
before anything starts), nothing created, and with --json one JSON result line on stdout."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ilc_companion import commands
from ilc_companion.cli import main

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def keep_signal_handlers():
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, handler in handlers.items():
        signal.signal(s, handler)


def run(capsys, *argv) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err: str, command: str) -> str:
    assert err.count("\n") == 1 and err.startswith(f"ilc-companion {command}: ") and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("argv, says", [
    (["--timeout", "0"], "--timeout 0: give a positive number of seconds"),
    (["--timeout", "-5"], "--timeout -5: give a positive number of seconds"),
    (["--timeout", "nan"], "--timeout nan: give a positive number of seconds"),
    (["--seed", "-1"], "--seed -1 is negative"),
    (["--connect", ""], "empty"),
    (["--out", ""], "--out '': give a folder"),
    (["--iterations", "101"], "--iterations 101 is outside 0..100"),
    (["--fetch-ulog", "--backend", "mavsdk"], "--fetch-ulog needs --backend pymavlink"),
    (["--fetch-ulog", "--plant", "in-process"], "--fetch-ulog downloads a vehicle's log over MAVLink"),
    (["--gcs-port", "70000"], "--gcs-port 70000 is outside 0..65535: give a UDP port, or 0 to close"),
    # The bundled SITL checks its own --wind and --speed: these start it.
    pytest.param(["--wind", "hurricane"], "argument --wind: invalid choice: 'hurricane'", marks=pytest.mark.sitl),
    pytest.param(["--speed", "fast"], "--speed must be a number or 'max', not 'fast'", marks=pytest.mark.sitl),
    pytest.param(["--speed", "0"], "--speed 0.0 is outside 0.01..10000", marks=pytest.mark.sitl),
    (["--out", "{file}"], "is not a folder"),
    (["--out", "{file}/runs"], "is not a folder"),
    (["--resume", "{tmp}/nothing"], "not a run directory (no summary.json there)"),
    (["--plant", "in-process", "--connect", "udpin:0.0.0.0:14540"], "--plant in-process flies the bundled SITL inside"),
    (["--plant", "in-process", "--wind", "hurricane"], "--wind hurricane: unknown disturbance profile 'hurricane'"),
    (["--law", "pid"], "--law 'pid' is not a learning law here; choose one of p-type, p-type-filtered, norm-optimal"),
])
@pytest.mark.parametrize("json_output", [False, True])
def test_bad_fly_arguments_are_one_line_and_exit_2_before_anything_starts(tmp_path, capsys, argv, says, json_output):
    (tmp_path / "file").write_text("not a folder")
    argv = [a.format(file=tmp_path / "file", tmp=tmp_path) for a in argv]
    out_dir = [] if "--out" in argv else ["--out", str(tmp_path / "runs")]
    started = time.monotonic()
    code, out, err = run(capsys, "fly", *argv, *out_dir, *(["--json"] if json_output else []))
    assert time.monotonic() - started < 5  # no SITL started, no vehicle waited for
    assert code == 2 and says in one_line(err, "fly")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]  # nothing created
    if json_output:
        (line,) = out.splitlines()
        assert json.loads(line) == {"error": err.strip().removeprefix("ilc-companion fly: "), "exit_code": 2,
                                    "kind": "input", "run_dir": None, "stop": None}
    else:
        assert out == ""


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only folder")
def test_a_read_only_output_folder_is_bad_input(tmp_path, capsys):
    folder = tmp_path / "ro"
    folder.mkdir(mode=0o555)
    code, _, err = run(capsys, "fly", "--out", str(folder / "runs"))
    assert code == 2 and "is not writable" in one_line(err, "fly")


@pytest.mark.slow  # waits out --timeout
def test_json_failure_of_a_vehicle_that_never_answers_is_one_json_line_and_no_chatter(tmp_path):
    """Over TCP pymavlink prints "Connection refused sleeping" to stdout, where a script reads JSON."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]  # nothing listens here
    result = subprocess.run([sys.executable, "-m", "ilc_companion.cli", "fly", "--connect", f"tcp:127.0.0.1:{port}",
                             "--timeout", "2", "--out", str(tmp_path), "--json"], cwd=REPO, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 1
    (line,) = result.stdout.splitlines()
    answer = json.loads(line)
    assert answer["exit_code"] == 1 and f"127.0.0.1:{port}" in answer["error"], answer
    assert "sleeping" not in result.stderr and "Traceback" not in result.stderr


def test_a_mission_name_too_long_for_a_folder_fails_check(tmp_path, capsys):
    text = (REPO / "missions" / "lemniscate.yaml").read_text().replace("name: lemniscate", "name: " + "n" * 300)
    (tmp_path / "long.yaml").write_text(text)
    code, _, err = run(capsys, "check", str(tmp_path / "long.yaml"))
    assert code == 2 and "too long to name a run directory" in one_line(err, "check")


@pytest.mark.parametrize("argv, says", [
    (["--truth-log", "/nonexistent/x.csv"], "--truth-log /nonexistent/x.csv: cannot write it"),
    (["--setpoint-log", "/nonexistent/x.csv"], "--setpoint-log /nonexistent/x.csv: cannot write it"),
    (["--duration", "-1"], "--duration -1: give a positive number"),
    (["--duration", "0"], "--duration 0: give a positive number"),
    (["--seed", "-1"], "--seed -1 is negative"),
    (["--duration", "1e308"], "--duration 1e+308: give a positive number"),
    (["--api-port", "70000"], "--api-port 70000 is outside 0..65535"),
    (["--gcs-port", "-5"], "--gcs-port -5 is outside 0..65535"),
    (["--signing-key", "env:ILC_TEST_KEY", "--signing-state", "/dev/zero"], "is unreadable (ValueError: not a regular"),
    (["--signing-key", "env:ILC_TEST_KEY", "--signing-state", "{infinite}"], "is unreadable (OverflowError"),
])
def test_bad_sitl_arguments_are_one_line_and_exit_2(capsys, monkeypatch, tmp_path, argv, says):
    monkeypatch.setenv("ILC_TEST_KEY", "a passphrase for the tests")
    (tmp_path / "state.json").write_text('{"timestamp": Infinity, "streams": []}')
    argv = [a.format(infinite=tmp_path / "state.json") for a in argv]
    code, out, err = run(capsys, "sitl", *argv)
    assert code == 2 and says in one_line(err, "sitl") and out == ""


# ---- every command, every kind of bad path -------------------------------------------------------

def _bad_path(folder: Path, kind: str, name: str) -> str:
    """A path a user could mistype or a hostile one could hand over."""
    if kind == "missing":
        return str(folder / name / "nothing.yaml")
    if kind == "folder":
        (folder / name).mkdir(exist_ok=True)
        return str(folder / name)
    if kind == "garbage":
        (folder / f"{name}.yaml").write_bytes(bytes(range(256)) * 3)
        return str(folder / f"{name}.yaml")
    if kind == "empty":
        (folder / f"{name}.csv").write_bytes(b"")
        return str(folder / f"{name}.csv")
    if kind == "loop":
        link = folder / f"{name}.loop"
        if not link.is_symlink():
            link.symlink_to(link)
        return str(link)
    if kind == "too-long":
        return str(folder / ("x" * 300) / "y")
    return {"device": "/dev/zero", "null": "/dev/null", "root": "/"}[kind]


_KINDS = ["missing", "folder", "garbage", "empty", "loop", "too-long", "device", "null", "root"]
_NO_FOLDER = [k for k in _KINDS if k not in ("missing", "folder", "root")]  # where nothing can be created
_COMMANDS = {  # command line with the bad path in it, the kinds of path that are bad there, the exit status
    "fly --mission": (lambda p: ["fly", "--mission", p], _KINDS, 2),
    "fly --resume": (lambda p: ["fly", "--resume", p], _KINDS, 2),
    "fly --out": (lambda p: ["fly", "--out", p + "/runs"], _NO_FOLDER, 2),
    "fly --signing-key": (lambda p: ["fly", "--signing-key", f"file:{p}"], _KINDS, 2),
    "check": (lambda p: ["check", p], _KINDS, 2),
    "report": (lambda p: ["report", p], _KINDS, 2),
    "sitl --truth-log": (lambda p: ["sitl", "--truth-log", p + "/truth.csv"], _NO_FOLDER + ["missing"], 2),
    "sitl --setpoint-log": (lambda p: ["sitl", "--setpoint-log", p + "/points.csv"], _NO_FOLDER + ["missing"], 2),
    "sitl --signing-key": (lambda p: ["sitl", "--signing-key", f"file:{p}"], _KINDS, 2),
}
_CASES = [(command, kind) for command, (_, kinds, _) in sorted(_COMMANDS.items()) for kind in kinds]


@pytest.fixture(scope="module")
def bad_paths_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("bad-paths")


@pytest.mark.slow  # every command x every kind of bad path x 4 names: hundreds of cases
@pytest.mark.parametrize("command, kind", _CASES)
@settings(max_examples=4, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.text(st.characters(codec="utf-8", exclude_characters="/\x00"), min_size=1, max_size=20)
       .filter(lambda n: n not in (".", "..")))
def test_a_bad_path_is_one_line_and_the_documented_exit_status(bad_paths_dir, capsys, command, kind, name):
    """Every command, every kind of bad path, any file name (line breaks, control characters)."""
    build, _, status = _COMMANDS[command]
    argv = build(_bad_path(bad_paths_dir, kind, name))
    if command.startswith("fly") and command != "fly --out":
        argv += ["--out", str(bad_paths_dir / "runs")]
    started = time.monotonic()
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse's own refusals
        code = exit_.code
    out, err = capsys.readouterr()
    assert time.monotonic() - started < 10, "bad input must be refused before anything starts"
    assert code == status, (argv, code, err)
    assert "Traceback" not in err and err.count("\n") == 1, err
    assert not (bad_paths_dir / "runs").exists() or not any((bad_paths_dir / "runs").iterdir())


@pytest.mark.slow  # runs the command line as processes
def test_the_companion_runs_without_the_bundled_sitl(tmp_path):
    """Installed on a vehicle's computer alone (no sitl package): it checks missions and flies
    vehicles; only what needs the bundled SITL says it is not there."""
    hide = ("import sys, importlib.abc\n"
            "class Hide(importlib.abc.MetaPathFinder):\n"
            "    def find_spec(self, name, path, target=None):\n"
            "        if name == 'sitl' or name.startswith('sitl.'): raise ModuleNotFoundError(name)\n"
            "sys.meta_path.insert(0, Hide())\n"
            "from ilc_companion.cli import main\n"
            "sys.exit(main(sys.argv[1:]))\n")

    def run_without_sitl(*argv):
        return subprocess.run([sys.executable, "-c", hide, *argv], cwd=REPO, capture_output=True, text=True,
                              timeout=60)

    assert run_without_sitl("check", "lemniscate").returncode == 0
    fly = run_without_sitl("fly", "--out", str(tmp_path), "--timeout", "1")
    assert fly.returncode == 1 and "the bundled SITL is not installed" in fly.stderr, fly.stderr
    sitl = run_without_sitl("sitl")
    assert sitl.returncode == 2 and "not installed" in sitl.stderr
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    vehicle = run_without_sitl("fly", "--connect", f"udpin:127.0.0.1:{port}", "--timeout", "1", "--out", str(tmp_path))
    assert vehicle.returncode == 1 and "waiting for a heartbeat" in vehicle.stderr, vehicle.stderr
    assert "Traceback" not in fly.stderr + sitl.stderr + vehicle.stderr



@pytest.mark.sitl  # flies the bundled SITL
@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full (Linux)")
def test_a_result_that_cannot_be_printed_is_one_line_and_the_run_is_kept(tmp_path):
    """`fly > /dev/full`: the flight is on disk; the companion says where, instead of a traceback."""
    with open("/dev/full", "w") as full:
        result = subprocess.run([sys.executable, "-m", "ilc_companion.cli", "fly", "--iterations", "0", "--quiet",
                                 "--no-report", "--out", str(tmp_path)], cwd=REPO, stdout=full,
                                stderr=subprocess.PIPE, text=True, timeout=240)
    (run,) = tmp_path.iterdir()
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    assert result.stderr.strip().splitlines()[-1] == (f"ilc-companion fly: cannot print the result (No space left "
                                                      f"on device); it is in {run / 'summary.json'}")
    assert json.loads((run / "summary.json").read_text())["iterations"][0]["mse"] > 0


def test_every_package_of_the_source_tree_is_installed():
    """pyproject lists the packages a wheel carries: a package missing there installs from a
    checkout (editable) and is absent from `pip install .`."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+

    root = Path(__file__).resolve().parents[1]
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(init.parent.relative_to(root).parts) for top in ("ilc_companion", "sitl")
             for init in (root / top).rglob("__init__.py")}
    assert found <= listed, f"add {sorted(found - listed)} to [tool.setuptools] packages in pyproject.toml"


def check_json(capsys, *argv) -> dict:
    code, out, err = run(capsys, "check", *argv, "--json")
    assert code == 0 and err == "", err
    return json.loads(out)


def test_law_flies_the_mission_by_another_law(capsys):
    from ilc_companion import laws

    plain = check_json(capsys, "lemniscate")
    assert (plain["law"], plain["gain"], plain["options"]) == ("p-type", [0.2, 0.2, 0.0, 0.0], {})
    switched = check_json(capsys, "lemniscate", "--law", "norm-optimal")
    assert switched["law"] == "norm-optimal" and switched["gain"] == [0.8, 0.8, 0.0, 0.0]
    assert switched["options"] == laws.create("norm-optimal").as_options()
    # lemniscate-gps's options (lead 1, q_bandwidth 0.1) fit norm-optimal: kept; p-type has none: dropped.
    gps = check_json(capsys, "lemniscate-gps", "--law", "norm-optimal")["options"]
    assert gps == {**laws.create("norm-optimal").as_options(), "lead": 1, "q_bandwidth": 0.1}
    assert check_json(capsys, "lemniscate-gps", "--law", "p-type")["options"] == {}
    # The mission's own law: the mission as written.
    assert check_json(capsys, "lemniscate", "--law", "p-type") == plain


def test_gain_and_set_change_a_mission_s_keys_checked_as_the_file_s_own(capsys):
    assert check_json(capsys, "lemniscate", "--gain", "0.5")["gain"] == [0.5, 0.5, 0.0, 0.0]  # the axes it learns
    assert check_json(capsys, "lemniscate", "--gain", "0.1,0.2,0.3,0")["gain"] == [0.1, 0.2, 0.3, 0.0]
    tuned = check_json(capsys, "lemniscate", "--law", "norm-optimal", "--gain", "0.3",
                       "--set", "learning.options.weight=0.05", "--set", "timing.hover_after=1.5")
    assert (tuned["law"], tuned["gain"], tuned["options"]["weight"]) == ("norm-optimal", [0.3, 0.3, 0.0, 0.0], 0.05)
    # null is the default, for a law's option as for a mission key.
    assert check_json(capsys, "lemniscate", "--law", "norm-optimal", "--set",
                      "learning.options.weight=null")["options"]["weight"] == 0.01
    # Set on the command line, a gain stays what it was set to whatever the law.
    assert check_json(capsys, "lemniscate", "--set", "learning.gain=[0.1, 0.1, 0, 0]", "--law",
                      "norm-optimal")["gain"] == [0.1, 0.1, 0.0, 0.0]
    for argv, says in ((["--gain", "0.5,x"], "--gain 0.5,x: give one number"),
                       (["--gain", "3"], "--gain 3: learning.gain: 3.0 is out of range (expected 0.0 to 2.0)"),
                       (["--set", "learning.gian=1"], "--set learning.gian=1: learning.gian: unknown key (known here:"),
                       (["--set", "timing"], "--set timing: give KEY.PATH=VALUE"),
                       (["--set", "frame.x=1"], "--set frame.x=1: frame is not a section of keys"),
                       (["--set", "learning.gain=!!python/object:os.system x"], "could not determine a constructor"),
                       (["--set", "timing.lead=0.2"], "--set timing.lead=0.2: timing.lead: 0.2 s: a held row"),
                       (["--set", "learning.iterations=010"], "'010' reads as 8 in YAML 1.1 (octal)"),
                       (["--set", "timing.hover_after=1:30"], "'1:30' reads as 90 in YAML 1.1 (base 60)")):
        code, out, err = run(capsys, "check", "lemniscate", *argv)
        assert code == 2 and out == "" and says in one_line(err, "check"), err


def test_a_run_keeps_what_was_set_in_its_mission_yaml_and_a_resume_flies_it(tmp_path, capsys):
    pytest.importorskip("numba", reason="the in-process plant is the bundled SITL's")
    code, _, err = run(capsys, "fly", "--plant", "in-process", "--law", "norm-optimal", "--gain", "0.4", "--set",
                       "learning.options.weight=0.05", "--iterations", "1", "--out", str(tmp_path), "--quiet",
                       "--no-report")
    assert code == 0, err
    (run_dir,) = tmp_path.iterdir()
    kept = (run_dir / "mission.yaml").read_text()
    assert kept.startswith("# lemniscate.yaml with --law norm-optimal") and "--gain 0.4" in kept.splitlines()[0]
    code, _, err = run(capsys, "fly", "--resume", str(run_dir), "--iterations", "2", "--plant", "in-process",
                       "--quiet", "--no-report")
    assert code == 0, err
    flights = json.loads((run_dir / "summary.json").read_text())["iterations"]
    assert [(f["law"], f["gain"], f["options"]["weight"]) for f in flights] == [("norm-optimal", [0.4, 0.4, 0, 0],
                                                                                 0.05)] * 3
    code, _, err = run(capsys, "fly", "--resume", str(run_dir), "--gain", "0.2")
    assert code == 2 and "--set and --gain are for a new run" in one_line(err, "fly")


@pytest.mark.sitl  # in-process sessions
def test_json_results_say_the_best_table_floor_stop_and_law_and_a_failure_its_kind(tmp_path, capsys):
    pytest.importorskip("numba", reason="the in-process plant is the bundled SITL's")
    code, out, _ = run(capsys, "fly", "--plant", "in-process", "--iterations", "1", "--out", str(tmp_path), "--json",
                       "--no-report")
    result = json.loads(out.splitlines()[-1])
    assert code == 0 and result["stop"] == "iteration limit" and result["best_iteration"] in (0, 1)
    assert result["best_table"] == f"tables/u_00{result['best_iteration']}.csv"
    assert set(result["noise_floor"]) == {"hover", "flights"}
    assert (result["law"], result["gain"], result["options"]) == ("p-type", [0.2, 0.2, 0.0, 0.0], {})
    code, out, _ = run(capsys, "fly", "--plant", "in-process", "--iterations", "1", "--out", str(tmp_path), "--json",
                       "--set", "safety.max_tracking_error=0.01")
    failed = json.loads(out.splitlines()[-1])
    assert code == 1 and (failed["kind"], failed["stop"]) == ("guard", "aborted"), failed
    assert "max_tracking_error 0.01 m" in failed["error"]
    code, out, _ = run(capsys, "fly", "--plant", "in-process", "--out", str(tmp_path), "--json", "--gain", "9")
    assert code == 2 and json.loads(out)["kind"] == "input"


def test_a_resumed_run_keeps_the_law_it_was_flown_by(tmp_path, capsys):
    import argparse

    from ilc_companion.missions import load_mission
    from ilc_companion.run_directory import RunDirectory
    from ilc_companion.session import Session

    mission = load_mission("lemniscate")
    run_directory = RunDirectory.create(tmp_path, mission)
    run_dir = run_directory.path
    Session(mission.with_law("norm-optimal"), run_directory, 5)._write_summary()  # what fly --law norm-optimal wrote
    resumed = commands._mission_to_fly(argparse.Namespace(resume=str(run_dir), law=None, mission="lemniscate", set=[],
                                                           gain=None))
    assert resumed.learning == mission.with_law("norm-optimal").learning
    told = commands._mission_to_fly(argparse.Namespace(resume=str(run_dir), law="p-type", mission="lemniscate", set=[],
                                                        gain=None))
    assert told.learning == mission.learning
    summary = json.loads((run_dir / "summary.json").read_text())
    (run_dir / "summary.json").write_text(json.dumps({**summary, "law": "q-type"}))
    code, _, err = run(capsys, "fly", "--resume", str(run_dir))
    assert code == 2 and f"--resume {run_dir}: its summary.json names the law 'q-type', which is not a learning law " \
                         f"here; choose one of p-type" in one_line(err, "fly")


def test_a_law_registered_in_a_test_is_one_check_knows(capsys, monkeypatch):
    from dataclasses import dataclass

    from ilc_companion import laws

    monkeypatch.setattr(laws, "LAWS", dict(laws.LAWS))

    @laws.register
    @dataclass(frozen=True)
    class Cautious(laws.PType):
        name = "cautious"
        default_gain = (0.1, 0.1, 0.0, 0.0)

    assert check_json(capsys, "lemniscate", "--law", "cautious")["gain"] == [0.1, 0.1, 0.0, 0.0]
    code, out, err = run(capsys, "check", "lemniscate", "--law", "pid")
    assert code == 2 and out == "" and one_line(err, "check").endswith(
        "choose one of p-type, p-type-filtered, norm-optimal, cautious\n")
    code, out, _ = run(capsys, "check", "--fields")
    assert code == 0 and "`learning.options` of `cautious`; Γ [0.1, 0.1, 0.0, 0.0]" in out
    assert "| `learning.law` |  | required | one of: p-type, p-type-filtered, norm-optimal, cautious |" in out


def test_check_without_a_mission_says_what_to_give(capsys):
    code, out, err = run(capsys, "check")
    assert code == 2 and out == "" and "give a mission name, or path to a YAML file or a CSV" in one_line(err, "check")


def fly_args(*argv):
    from ilc_companion.cli import build_parser

    return build_parser().parse_args(["fly", *argv])


def test_a_run_is_named_by_its_mission_its_law_and_what_the_command_line_changed(tmp_path):
    """Issue 23: MISSION-LAW[-TAGS]-YYYYmmdd-HHMMSS, filesystem-safe and bounded."""
    from ilc_companion.missions import load_mission
    from ilc_companion.run_directory import RunDirectory, run_name

    stamp = "20261221-184500"
    assert run_name("lemniscate", "norm-optimal", commands.run_tags(fly_args("--gain", "0.5")), stamp) == \
        "lemniscate-norm-optimal-g0.5-20261221-184500"
    assert run_name("lemniscate", "p-type", commands.run_tags(fly_args()), stamp) == "lemniscate-p-type-" + stamp
    tags = commands.run_tags(fly_args("--gain", "0.5,0.5,0,0", "--set", "learning.options.weight=0.1", "--set",
                                      "safety.fence.min=[-2, -2, 0.3]", "--seed", "3", "--wind", "gusty"))
    assert run_name("lemniscate", "norm-optimal", tags, stamp) == (
        "lemniscate-norm-optimal-g0.5_0.5_0_0-weight0.1-min-2_-2_0.3-wind-gusty-s3-" + stamp)
    assert run_name("m", "p-type", commands.run_tags(fly_args("--set", "description=a/b c\\d")), stamp) == \
        "m-p-type-descriptiona_b_c_d-" + stamp
    # the vehicle's own wind and noise are not the bundled SITL's: a --connect run is not tagged by them
    assert commands.run_tags(fly_args("--connect", "udpin:0.0.0.0:14540", "--seed", "3", "--wind", "gusty")) == ()
    # Long tags are cut with a digest, so two runs still differ by name; no name passes a file name's limit.
    many = [fly_args(*sum((["--set", f"learning.options.option_{i}={i + extra}"] for i in range(12)), []))
            for extra in (0, 1)]
    names = [run_name("lemniscate", "norm-optimal", commands.run_tags(args), stamp) for args in many]
    assert names[0] != names[1] and all(len(name) <= 240 and "~" in name for name in names)
    longest = run_name("x" * 200, "p-type-filtered", commands.run_tags(many[0]), stamp)
    assert len(longest.encode()) + len("-99") <= 255 and longest.startswith("x" * 200 + "-p-type-filtered-")
    run = RunDirectory.create(tmp_path, load_mission("lemniscate").with_law("norm-optimal"), ("g0.5",))
    assert run.path.name.startswith("lemniscate-norm-optimal-g0.5-2") and run.path.is_dir()


def _tables(tmp_path):
    """Tables of the lemniscate as a run writes them: fine, and each wrong in one way."""
    from ilc_companion import laws
    from ilc_companion.missions import load_mission
    from ilc_companion.run_directory import write_table

    mission = load_mission("lemniscate")
    table = laws.initial_table(mission.rows)
    table[1:, 0] += 0.05  # a correction a law could have learned
    made = {}
    for name, frame, rows, times in (("fine", "enu", table, mission.times), ("ned", "ned", table, mission.times),
                                     ("short", "enu", table[:-1], mission.times[:-1]),
                                     ("shifted", "enu", table, mission.times + 0.5)):
        made[name] = tmp_path / f"{name}.csv"
        write_table(made[name], times, rows, frame)
    outside = table.copy()
    outside[17, 0] = 5.0  # row 16, 5 m east: the fence is +-1.6 m
    write_table(tmp_path / "outside.csv", mission.times, outside, "enu")
    made["outside"] = tmp_path / "outside.csv"
    lines = made["fine"].read_text().splitlines()
    lines[9] = lines[9].replace(lines[9].split(",")[3], "nan", 1)  # row 7's y
    made["nan"] = tmp_path / "nan.csv"
    made["nan"].write_text("\n".join(lines) + "\n")
    made["reference"] = tmp_path / "reference.csv"
    made["reference"].write_text("t,x,y,z\n0,0,0,1\n1,0.1,0,1\n")
    return made


@pytest.mark.parametrize("name, fragments", [
    ("ned", ["its rows are in the ned frame, the mission lemniscate's in enu"]),
    ("short", ["has 43 rows (its start and 42 timed rows), the mission lemniscate 44"]),
    ("shifted", ["its row 0 is at t = 0.5 s, the mission lemniscate's at 0 s"]),
    ("outside", ["fence: row 16 is", "outside the fence", "safety limits, so it does not fly"]),
    ("nan", ["nan.csv:10: expected row 7: 5 finite numbers", "give a table a run wrote"]),
    ("reference", ["is a reference path (t,x,y,z)", "--mission"]),
    ("missing", ["cannot read it (No such file or directory)"]),
])
def test_fly_table_refuses_a_table_that_does_not_fit_the_mission_before_anything_starts(tmp_path, capsys, no_vehicle,
                                                                                        name, fragments):
    tables = _tables(tmp_path)
    path = tables.get(name, tmp_path / "missing.csv")
    out = tmp_path / "runs"
    code, stdout, err = run(capsys, "fly", "--plant", "in-process", "--table", str(path), "--iterations", "0",
                            "--out", str(out), "--json")
    message = one_line(err, "fly")
    assert code == 2 and message.startswith(f"ilc-companion fly: --table {path}"), message
    for fragment in fragments:
        assert fragment in message, message
    assert json.loads(stdout)["kind"] == "input" and not out.exists()


def test_fly_table_is_not_for_a_resume(tmp_path, capsys, no_vehicle):
    from ilc_companion.missions import load_mission
    from ilc_companion.run_directory import RunDirectory
    from ilc_companion.session import Session

    mission = load_mission("lemniscate")
    run_directory = RunDirectory.create(tmp_path, mission)
    Session(mission, run_directory, 5)._write_summary()
    code, _, err = run(capsys, "fly", "--resume", str(run_directory.path), "--table", str(_tables(tmp_path)["fine"]))
    assert code == 2 and "--table starts a new run" in one_line(err, "fly")


@pytest.mark.slow
def test_commands_other_than_sitl_do_not_load_the_simulator():
    """Only `sitl` declares the bundled SITL's arguments: importing it (its physics, numba) cost
    every other command, `fly` over MAVLink too, most of a second."""
    code = ("import sys; from ilc_companion.cli import main; main(['check', 'lemniscate']); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('sitl', 'numba')))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[]"
    help_text = subprocess.run([sys.executable, "-m", "ilc_companion.cli", "sitl", "--help"], capture_output=True,
                               text=True, timeout=60).stdout
    assert "--exact-lockstep" in help_text  # `sitl` still has them all
