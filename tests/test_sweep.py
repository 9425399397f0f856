"""Sweeps (ilc_companion/sweep): the spec, each trial flown as `fly` flies it, Ray running them,
failures as rows, resuming, Ctrl-C, and a Ray cluster reached by --address."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ilc_companion.cli import main
from ilc_companion.sweep.spec import SweepSpecError, fly_arguments, load_spec
from ilc_companion.sweep.trials import run_trial

REPO = Path(__file__).resolve().parents[1]
needs_sitl = pytest.mark.skipif(__import__("importlib").util.find_spec("numba") is None,
                                reason="the in-process plant is the bundled SITL's (pip install '.[sitl]')")
needs_ray = pytest.mark.skipif(__import__("importlib").util.find_spec("ray") is None,
                               reason="sweeps run on Ray (pip install '.[sweep]')")

SPEC = """\
mission: lemniscate
iterations: 1
plant: in-process
axes:
  law: [p-type, norm-optimal]
  seed: {from: 0, to: 1}
"""


def write(folder: Path, text: str, name: str = "spec.yaml") -> Path:
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


def spec_error(path: Path) -> str:
    with pytest.raises(SweepSpecError) as raised:
        load_spec(path)
    return str(raised.value)


def test_a_grid_is_every_combination_in_a_fixed_order_and_random_draws_repeat(tmp_path):
    spec = load_spec(write(tmp_path, SPEC))
    assert spec.trials() == [{"law": "p-type", "seed": 0}, {"law": "p-type", "seed": 1},
                             {"law": "norm-optimal", "seed": 0}, {"law": "norm-optimal", "seed": 1}]
    drawn = SPEC.replace("plant: in-process", "plant: in-process\nsearch: random\ndraws: 5").replace(
        "seed: {from: 0, to: 1}", "gain: {low: 0.1, high: 1.0, log: true}")
    spec = load_spec(write(tmp_path, drawn))
    trials = spec.trials()
    assert len(trials) == 5 and trials == spec.trials()  # the same draws every time (random_seed 0)
    assert all(0.1 <= t["gain"] <= 1.0 and t["law"] in ("p-type", "norm-optimal") for t in trials)
    assert len({t["gain"] for t in trials}) == 5


@pytest.mark.parametrize("edit, where, says", [
    (("plant: in-process", "plant: in-process\nspeed_up: 2"), "speed_up", "unknown key"),
    (("law: [p-type, norm-optimal]", "colour: [red]"), "axes.colour", "no such axis: the axes are law, gain"),
    (("seed: {from: 0, to: 1}", "seed: {from: 3, to: 1}"), "axes.seed", "give to >= from"),
    (("seed: {from: 0, to: 1}", "gain: {low: 0.1, high: 1}"), "axes.gain", "use search: random or tune"),
    (("seed: {from: 0, to: 1}", "seed: [0, -1]"), "axes.seed.1", "-1 is out of range"),
    (("seed: {from: 0, to: 1}", "gain: [0.2, [0, 0]]"), "axes.gain.1", "expected a list of 4 numbers"),
    (("iterations: 1", "iterations: 1\nrank_by: mse-at-x"), "rank_by", "is not one of: mse-last"),
    (("plant: in-process", "plant: connect"), "connect", "plant connect needs the vehicles"),
    (("mission: lemniscate", "mission: nowhere.yaml"), "mission", "the base mission does not load"),
    (("seed: {from: 0, to: 1}", "gain: [0.1]\n  set.learning.gain: [[0.3, 0.3, 0, 0]]"), "axes.set.learning.gain",
     "sets learning.gain, which the axis gain sets too"),
    (("seed: {from: 0, to: 1}", "speed: [2]\n  set.timing.waypoint_rate: [3]"), "axes.set.timing.waypoint_rate",
     "which the axis speed sets too"),
    (("seed: {from: 0, to: 1}", "options.weight: [2024-01-01]"), "axes.options.weight.0", "YAML read a date"),
    (("iterations: 1", "iterations: 1\nrank_by: mse-at-2"), "rank_by", "a trial flies 2 flights"),
    (("plant: in-process", "plant: in-process\nwind: hurricane"), "wind", "not one of the bundled SITL's profiles"),
])
def test_a_bad_spec_names_its_file_line_and_key(tmp_path, edit, where, says):
    path = write(tmp_path, SPEC.replace(*edit))
    message = spec_error(path)
    assert message.startswith(f"{path}:") and f": {where}: " in message and says in message, message


def test_a_range_too_wide_to_draw_from_is_refused(tmp_path):
    text = SPEC.replace("plant: in-process", "plant: in-process\nsearch: random").replace(
        "seed: {from: 0, to: 1}", "gain: {low: -1.0e+308, high: 1.0e+308}")
    assert "too wide to draw from" in spec_error(write(tmp_path, text))


def test_a_trial_is_named_by_what_it_flies_so_a_resume_flies_what_an_edit_changed(tmp_path):
    from ilc_companion.sweep.runner import planned

    names = [name for name, _, _ in planned(load_spec(write(tmp_path, SPEC)), tmp_path)]
    reordered = SPEC.replace("  law: [p-type, norm-optimal]\n  seed: {from: 0, to: 1}\n",
                             "  seed: [1, 0]\n  law: [norm-optimal, p-type]\n")
    assert sorted(n for n, _, _ in planned(load_spec(write(tmp_path, reordered, "b.yaml")), tmp_path)) == sorted(names)
    for edit in (("iterations: 1", "iterations: 2"), ("mission: lemniscate", "mission: lemniscate-fast"),
                 ("plant: in-process", "plant: in-process\nwind: calm")):
        edited = load_spec(write(tmp_path, SPEC.replace(*edit), "c.yaml"))
        assert not set(n for n, _, _ in planned(edited, tmp_path)) & set(names), edit


def test_random_draws_over_lists_are_distinct_and_a_repeated_value_is_one_trial(tmp_path):
    drawn = SPEC.replace("plant: in-process", "plant: in-process\nsearch: random\ndraws: 8")
    trials = load_spec(write(tmp_path, drawn)).trials()
    assert len(trials) == 4 and len({json.dumps(t, sort_keys=True) for t in trials}) == 4  # the whole grid, once
    assert len(load_spec(write(tmp_path, SPEC.replace("{from: 0, to: 1}", "[0, 0]"))).trials()) == 2


def test_a_result_json_that_is_not_one_a_trial_wrote_is_flown_again(tmp_path):
    from ilc_companion.sweep.trials import finished

    folder = tmp_path / "trial-x"
    folder.mkdir()
    good = {"trial": "trial-x", "mse": [0.1, 0.01], "error": None, "exit_code": 0, "stop": "criterion",
            "stop_reason": "criterion", "run_dir": None, "rms_continuous": 0.1, "lag_s": None, "floor_hover": None,
            "floor_flights": None, "wall_s": 1.0}
    (folder / "result.json").write_text(json.dumps(good))
    assert finished(folder) == good
    for damage in ({"mse": 5}, {"mse": [0.1, "a"]}, {"exit_code": "0"}, {"trial": "trial-y"}, {"error": 3}):
        (folder / "result.json").write_text(json.dumps({**good, **damage}))
        assert finished(folder) is None, damage


def test_results_of_an_axis_mixing_numbers_and_lists_are_written(tmp_path):
    pytest.importorskip("pyarrow")
    from ilc_companion.sweep.results import write_results

    spec = load_spec(write(tmp_path, SPEC.replace("seed: {from: 0, to: 1}", "gain: [0.3, [0.3, 0.3, 0, 0]]")))
    rows = [{"trial": f"t{i}", "axis:law": "p-type", "axis:gain": gain, "mse": [0.1, 0.01 * (i + 1)], "error": None,
             "exit_code": 0} for i, gain in enumerate((0.3, [0.3, 0.3, 0.0, 0.0]))]
    written = write_results(spec, rows, tmp_path)
    assert [p.name for p in written] == ["results.csv", "results.parquet", "sweep.md"]
    assert "| 1 | law p-type, gain 0.3 | 1 | 0.0100 |" in (tmp_path / "sweep.md").read_text()


@pytest.mark.parametrize("argv, says", [
    (["--out", "FILE"], "is not a folder"),
    (["--workers", "100000"], "--workers 100000: give 1 to 1024"),
    (["--workers", "2", "--address", "127.0.0.1:1"], "only without --address"),
])
def test_bad_sweep_arguments_are_one_line_and_exit_2(tmp_path, capsys, argv, says):
    (tmp_path / "FILE").write_text("")
    argv = [str(tmp_path / "FILE") if a == "FILE" else a for a in argv]
    assert main(["sweep", str(write(tmp_path, SPEC)), "--dry-run", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and says in err, err


def test_each_axis_is_the_fly_option_or_mission_key_it_names(tmp_path):
    text = SPEC.replace("seed: {from: 0, to: 1}", "gain: [0.5]\n  speed: [2.0]\n  options.weight: [0.05]\n"
                                                   "  set.timing.hover_after: [1.5]\n  wind: [calm]")
    spec = load_spec(write(tmp_path, text))
    argv = fly_arguments(spec, spec.trials()[1], tmp_path / "out")
    assert argv[argv.index("--law") + 1] == "norm-optimal" and argv[argv.index("--gain") + 1] == "0.5"
    assert argv[argv.index("--wind") + 1] == "calm" and argv[argv.index("--plant") + 1] == "in-process"
    sets = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
    assert sets == ["timing.waypoint_rate=2.0", "learning.options.weight=0.05", "timing.hover_after=1.5"]


@needs_sitl
@pytest.mark.sitl  # in-process sessions
def test_a_trial_flies_exactly_what_fly_flies_and_a_refused_one_is_a_row_with_its_error(tmp_path, capsys):
    spec = load_spec(write(tmp_path, SPEC))
    row = run_trial(spec, {"law": "norm-optimal", "seed": 1}, tmp_path / "trial")
    assert row["error"] is None and len(row["mse"]) == 2
    assert main(["fly", "--plant", "in-process", "--law", "norm-optimal", "--seed", "1", "--iterations", "1",
                 "--out", str(tmp_path / "fly"), "--quiet", "--no-report"]) == 0
    (run_dir,) = (tmp_path / "fly").iterdir()
    flown = [e["mse"] for e in json.loads((run_dir / "summary.json").read_text())["iterations"]]
    assert row["mse"] == flown  # every digit
    assert json.loads((tmp_path / "trial" / "result.json").read_text())["mse"] == flown
    refused = run_trial(spec, {"law": "p-type", "options.weight": 0.1}, tmp_path / "refused")
    assert refused["exit_code"] == 2 and refused["mse"] == [] and "has no option 'weight'" in refused["error"]


@needs_sitl
@pytest.mark.sitl  # the bundled SITL as a process, in exact lockstep
def test_a_trial_of_plant_mavlink_flies_its_own_bundled_sitl_as_fly_does(tmp_path):
    spec = load_spec(write(tmp_path, SPEC.replace("plant: in-process", "plant: mavlink")))
    row = run_trial(spec, {"law": "p-type", "seed": 0}, tmp_path / "trial")
    assert row["error"] is None
    assert row["mse"] == [0.016033367332622016, 0.010232964560207192]  # the seed's session in exact lockstep


@pytest.mark.slow  # waits out the trial's --timeout
def test_a_trial_whose_vehicle_never_answers_is_a_row_with_that_error(tmp_path):
    text = SPEC.replace("plant: in-process", f"plant: connect\nconnect: [udpin:127.0.0.1:{_free_port()}]\n"
                                              f"timeout: 2").replace("law: [p-type, norm-optimal]", "law: [p-type]")
    spec = load_spec(write(tmp_path, text))
    row = run_trial(spec, spec.trials()[0], tmp_path / "trial", vehicle=spec.connect[0])
    assert row["exit_code"] == 1 and row["mse"] == [] and row["run_dir"] is None
    assert "heartbeat" in row["error"] and (tmp_path / "trial" / "result.json").is_file(), row["error"]


def sweep(*argv, timeout=600, cwd=REPO, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ilc_companion.cli", "sweep", *argv], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, **kwargs)


@needs_sitl
@needs_ray
@pytest.mark.sitl  # starts Ray and flies in-process sessions: about 20 s
def test_a_sweep_on_ray_records_every_trial_a_failing_one_too_and_resumes_without_flying_them_again(tmp_path):
    text = SPEC.replace("seed: {from: 0, to: 1}", "options.weight: [0.05]")  # p-type has no weight: refused
    spec = write(tmp_path, text)
    out = tmp_path / "out"
    done = sweep(str(spec), "--out", str(out), "--workers", "2")
    assert done.returncode == 0, done.stderr
    rows = sorted((json.loads(p.read_text()) for p in (out / "trials").glob("*/result.json")),
                  key=lambda r: r["axis:law"], reverse=True)
    assert [(r["axis:law"], r["exit_code"]) for r in rows] == [("p-type", 2), ("norm-optimal", 0)]
    assert "law p-type has no option 'weight'" in rows[0]["error"] and len(rows[1]["mse"]) == 2
    table = (out / "results.csv").read_text().splitlines()
    assert table[0].startswith("trial,law,options.weight,mse_0,mse_1,") and len(table) == 3
    assert "| 1 | law norm-optimal, options.weight 0.05 | 1 |" in (out / "sweep.md").read_text()
    stamps = {p: p.stat().st_mtime_ns for p in (out / "trials").glob("*/result.json")}
    again = sweep(str(spec), "--out", str(out))
    assert again.returncode == 0 and "2 of 2 trials finished before: not flown again" in again.stderr
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps


def _parents() -> dict[int, int]:
    """pid -> parent pid of every live process (Linux /proc), zombies left out."""
    found = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z":
            found[int(stat.parent.name)] = int(fields[1])
    return found


def _descendants(pid: int) -> set[int]:
    parents, found, frontier = _parents(), set(), {pid}
    while frontier:
        frontier = {child for child, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


@needs_sitl
@needs_ray
@pytest.mark.sitl  # starts Ray, flies a few trials
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds Ray's processes in /proc (Linux)")
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_ctrl_c_exits_130_keeps_the_finished_trials_and_leaves_no_ray_process(tmp_path, signum):
    text = SPEC.replace("iterations: 1", "iterations: 3").replace("seed: {from: 0, to: 1}", "seed: {from: 0, to: 5}")
    out = tmp_path / "out"
    process = subprocess.Popen([sys.executable, "-m", "ilc_companion.cli", "sweep", str(write(tmp_path, text)),
                                "--out", str(out), "--workers", "1"], cwd=REPO, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    seen: set[int] = set()
    deadline = time.monotonic() + 300
    while not list((out / "trials").glob("*/result.json")) and time.monotonic() < deadline:
        seen |= _descendants(process.pid)
        time.sleep(0.2)
    seen |= _descendants(process.pid)
    process.send_signal(signum)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 128 + signum, err
    assert "interrupted;" in err and "run the same command to fly the rest" in err
    finished = list((out / "trials").glob("*/result.json"))
    assert 1 <= len(finished) < 12 and (out / "results.csv").is_file()
    time.sleep(2)
    left = seen & set(_parents())
    assert seen and left == set()  # Ray's own processes (raylet, GCS, workers) among them, all gone


@needs_sitl
@needs_ray
@pytest.mark.sitl  # Ray Tune over in-process sessions
def test_a_tune_search_keeps_its_trials_in_the_sweep_s_folder_with_their_figures(tmp_path):
    text = SPEC.replace("plant: in-process", "plant: in-process\nsearch: tune\nsamples: 3\nrank_by: mse-sum").replace(
        "law: [p-type, norm-optimal]\n  seed: {from: 0, to: 1}", "gain: {low: 0.1, high: 0.5}")
    write(tmp_path, text)
    done = sweep("spec.yaml", "--out", "relative-out", "--workers", "2", cwd=tmp_path)  # Tune runs trials elsewhere
    assert done.returncode == 0, done.stderr
    with open(tmp_path / "relative-out" / "results.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 3 and all(0.1 <= float(r["gain"]) <= 0.5 for r in rows)
    full = [r for r in rows if r["mse_1"]]
    assert full and all(r["rms_continuous"] and r["stop"] for r in full)  # the trial's own row, read back
    assert all(Path(r["run_dir"]).is_relative_to(tmp_path / "relative-out" / "trials") for r in full)
    assert all(float(r["figure"]) == pytest.approx(float(r["mse_0"]) + float(r["mse_1"])) for r in full)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@needs_sitl
@needs_ray
@pytest.mark.slow
@pytest.mark.sitl  # a two-node Ray cluster on this machine, flying in-process sessions
def test_a_sweep_runs_on_a_two_node_ray_cluster_through_address(tmp_path):
    import tempfile

    ray = Path(sys.executable).with_name("ray")
    port = _free_port()
    sockets = tempfile.mkdtemp(prefix="ray-", dir="/tmp")  # Ray's socket paths must stay under 108 bytes
    env = {**os.environ, "RAY_ENABLE_UV_RUN_RUNTIME_ENV": "0"}
    head = subprocess.Popen([str(ray), "start", "--head", "--port", str(port), "--num-cpus", "1", "--block",
                             "--include-dashboard", "false", "--temp-dir", sockets],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    nodes = [head]
    try:
        address = f"127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while subprocess.run([str(ray), "status", "--address", address], capture_output=True).returncode != 0:
            assert time.monotonic() < deadline and head.poll() is None, "the head node did not start"
            time.sleep(1)
        nodes.append(subprocess.Popen([str(ray), "start", "--address", address, "--num-cpus", "1", "--block",
                                       "--resources", '{"second_node": 1}'],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env))
        while "second_node" not in subprocess.run([str(ray), "status", "--address", address], capture_output=True,
                                                  text=True).stdout:
            assert time.monotonic() < deadline, "the second node did not join"
            time.sleep(1)
        done = sweep(str(write(tmp_path, SPEC)), "--out", str(tmp_path / "out"), "--address", address, env=env)
        assert done.returncode == 0, done.stderr
        rows = [json.loads(p.read_text()) for p in (tmp_path / "out" / "trials").glob("*/result.json")]
        assert len(rows) == 4 and all(r["error"] is None and len(r["mse"]) == 2 for r in rows)
    finally:
        for node in reversed(nodes):
            node.send_signal(signal.SIGTERM)
            node.wait(timeout=60)
        shutil.rmtree(sockets, ignore_errors=True)


@pytest.mark.slow  # the command line as a process
def test_an_address_with_no_cluster_is_one_line_and_exit_2(tmp_path):
    pytest.importorskip("ray")
    done = sweep(str(write(tmp_path, SPEC)), "--out", str(tmp_path / "out"), "--address",
                 f"127.0.0.1:{_free_port()}", timeout=180)
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "no Ray cluster there" in done.stderr and "ray start --head" in done.stderr
