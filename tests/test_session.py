"""The learning session's bookkeeping, with a fake flight (a linear plant) instead of a vehicle."""

import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ilc_companion import laws
from ilc_companion.errors import CompanionError as SessionError  # every damaged run, whichever part found it
from ilc_companion.frames import wrap_angle
from ilc_companion.learning import FlownTable, LearningLoop, Stop
from ilc_companion.missions import load_mission
from ilc_companion.plant import ControlTaken, LinearPlant
from ilc_companion.recorder import FlightRecorder
from ilc_companion.run_directory import (RunDirectory, RunFileError, read_rows, read_table, read_table_file,
                                         write_table)
from ilc_companion.session import Session

from fakes import FakeFlight, new_run_directory, new_session


def test_seed_session_flies_every_iteration_and_never_overwrites_a_table(tmp_path):
    mission = load_mission("lemniscate")
    flight = FakeFlight(mission)
    session = new_session(tmp_path, mission)
    session.fly(flight)
    summary = json.loads((session.run_dir / "summary.json").read_text())
    assert [e["index"] for e in summary["iterations"]] == [0, 1, 2, 3, 4, 5]
    mse = [e["mse"] for e in summary["iterations"]]
    # P-type on y = 0.8 u + d leaves (1 - 0.2 * 0.8) of the error per flight: MSE x 0.7056.
    np.testing.assert_allclose(np.array(mse[1:]) / mse[:-1], 0.84 ** 2, rtol=1e-6)
    assert summary["stop_reason"].startswith("iteration limit: 5") and summary["criterion_met_at"] is not None
    assert summary["stop"] == "iteration limit" and session.stop.kind is Stop.ITERATION_LIMIT
    assert summary["best_iteration"] == 5 and summary["best_table"] == "tables/u_005.csv"
    tables = sorted(p.name for p in (session.run_dir / "tables").iterdir())
    assert tables == [f"u_{k:03d}.csv" for k in range(6)]
    # Each flight flew the table on disk for it.
    for k, flown in enumerate(flight.flown):
        _, rows = read_table(session.run_dir / "tables" / f"u_{k:03d}.csv")
        np.testing.assert_allclose(rows[:, :3], flown[:, :3], atol=1e-6)
    assert flight.prepared == 1 and flight.finished == 1 and flight.aborted == 0


def test_criterion_stops_a_mission_that_asks_for_it(tmp_path):
    mission = load_mission("circle")  # stop_on_criterion defaults to true
    session = new_session(tmp_path, mission)
    session.fly(FakeFlight(mission, offset=(0.03, 0.0, 0.0)))
    assert session.stop_reason.startswith("criterion") and len(session.results) == 1
    assert session.stop.kind is Stop.CRITERION


def test_divergence_guard_stops_and_keeps_the_best_table(tmp_path):
    mission = load_mission("lemniscate")
    # A disturbance that grows every flight faster than the law removes it: MSE rises.
    session = new_session(tmp_path, mission)
    session.fly(FakeFlight(mission, drift=0.6))
    assert session.stop_reason.startswith("diverging") and session.stop.kind is Stop.DIVERGING
    mse = [r["mse"] for r in session.results]
    assert mse[-1] > mse[-2] > mse[-3] and len(mse) < 6
    summary = json.loads((session.run_dir / "summary.json").read_text())
    assert summary["best_iteration"] == int(np.argmin(mse))


def with_safety(mission, **changes):
    return dataclasses.replace(mission, safety=dataclasses.replace(mission.safety, **changes))


def test_noise_sized_rises_at_the_floor_are_not_divergence(tmp_path):
    mission = load_mission("lemniscate")
    wanted = [4e-5, 4.2e-5, 4.5e-5, 4.4e-5, 4.7e-5, 5.0e-5]  # +5 %, +7 %: what noise does at the floor
    flight = FakeFlight(mission)

    def fly(index, table, files, speed=1.0):
        positions = laws.initial_table(mission.rows)[:, :3]
        positions[:, 0] += np.sqrt(3 * wanted[index])  # MSE over the three axes = wanted
        return FlownTable(positions)

    flight.fly = fly
    session = new_session(tmp_path, mission)
    session.fly(flight)
    assert session.stop_reason.startswith("iteration limit") and len(session.results) == 6
    np.testing.assert_allclose([r["mse"] for r in session.results], wanted, rtol=1e-9)


def test_fence_guard_refuses_a_table_that_would_leave_it(tmp_path):
    mission = with_safety(load_mission("lemniscate"), max_correction=5.0)
    session = new_session(tmp_path, mission)
    session.fly(FakeFlight(mission, gain=0.8, offset=(3.0, 0.0, 0.0)))  # learning would push rows out
    # e = -3 m on y each flight: u_1 moves 0.6 m (inside), u_2 another 0.5 m, past the fence at -1.6 m.
    assert session.stop_reason.startswith("fence: table u_002 refused, row")
    assert session.stop.kind is Stop.TABLE_REFUSED
    assert len(session.results) == 2 and not (session.run_dir / "tables" / "u_002.csv").exists()


def test_correction_guard_refuses_by_default_and_clips_when_asked(tmp_path):
    mission = load_mission("lemniscate")  # max_correction 0.5 m, on_violation: refuse
    refused = new_session(tmp_path / "refuse", mission)
    refused.fly(FakeFlight(mission, gain=0.8, offset=(3.0, 0.0, 0.0)))
    assert refused.stop_reason.startswith("max_correction: table u_001 refused, the start has correction 0.600 m")
    assert len(refused.results) == 1
    clipping = with_safety(mission, on_violation="clip", max_correction=5.0, fence_min=(-9.0, -9.0, 0.3),
                           fence_max=(9.0, 9.0, 2.0), max_step=0.25)  # the reference's own steps reach 0.21 m
    session = new_session(tmp_path / "clip", clipping, iterations=3)
    flight = FakeFlight(clipping, gain=0.8, offset=(0.0, 0.0, 0.0))
    # A law that asks for one wild row: the guard clips it to the step limit and flies on.
    spike = lambda law, tables, positions, errors, gain, reference: (  # noqa: E731
        laws.initial_table(reference) + np.r_[np.zeros((21, 4)), [[0.0, 3.0, 0.0, 0.0]],
                                              np.zeros((len(reference) - 21, 4))], {})
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(laws.Law, "next_table", spike)
        session.fly(flight)
    assert len(session.results) == 4 and session.stop_reason.startswith("iteration limit")
    summary = json.loads((session.run_dir / "summary.json").read_text())
    assert {c["limit"] for c in summary["clips"]} == {"max_step"}
    assert [c["row"] for c in summary["clips"] if c["table"] == "u_001"] == [20, 21]
    flown = flight.flown[1]
    steps = np.linalg.norm(np.diff(flown[:, :3], axis=0), axis=1)
    assert steps.max() <= 0.25 + 1e-9


def fly_until_it_fails(tmp_path, at: int, problem: Exception):
    """A session whose flight `at` raises `problem`: (session, flight, summary.json)."""
    mission = load_mission("lemniscate")
    flight = FakeFlight(mission)
    flight.fail_at = (at, problem)
    session = new_session(tmp_path, mission)
    with pytest.raises(type(problem)):
        session.fly(flight)
    return session, flight, json.loads((session.run_dir / "summary.json").read_text())


def test_an_error_keeps_the_files_and_says_why(tmp_path):
    session, flight, summary = fly_until_it_fails(tmp_path, 0, RuntimeError("link lost"))
    assert summary["stop_reason"] == "stopped: link lost" and flight.interrupts == 1 and flight.handed_over == 0
    assert (session.run_dir / "tables" / "u_000.csv").exists()
    assert (session.run_dir / "flights" / "link_from_000.tlog").exists() and not flight.open_tlogs


def test_a_pilot_who_takes_over_is_left_alone(tmp_path):
    _, flight, summary = fly_until_it_fails(tmp_path, 1, ControlTaken("the vehicle left offboard mode (now position)"))
    # No hold, no landing: only the stream stopped.
    assert (flight.handed_over, flight.aborted, flight.finished) == (1, 0, 0)
    assert summary["stop_reason"] == "stopped: the vehicle left offboard mode (now position)"
    assert len(summary["iterations"]) == 1


def test_resume_after_an_unfinished_flight_sets_its_files_aside(tmp_path):
    mission = load_mission("lemniscate")
    flight = FakeFlight(mission)
    flight.fail_at = (1, RuntimeError("battery low"))
    session = new_session(tmp_path, mission, iterations=2)
    with pytest.raises(RuntimeError):
        session.fly(flight)
    flights = session.run_dir / "flights"
    unfinished_mcap = (flights / "flight_001.mcap").read_bytes()
    assert (flights / "flight_001.tlog").read_text() == "log flight_001.tlog"
    for attempt in (2, 3):  # fails at flight 1 again, then flies it
        resumed = Session.resume(session.run_dir, mission, iterations=2)
        retry = FakeFlight(mission)
        if attempt == 2:
            retry.fail_at = (1, RuntimeError("battery low again"))
        try:
            resumed.fly(retry)
        except RuntimeError:
            pass
    assert [r["index"] for r in resumed.results] == [0, 1, 2]
    names = sorted(p.name for p in flights.iterdir())
    # Every attempt's recording is kept; the canonical names hold the flights that finished.
    assert "flight_001.unfinished.mcap" in names and "flight_001.unfinished.2.mcap" in names
    assert (flights / "flight_001.unfinished.mcap").read_bytes() == unfinished_mcap
    assert [n for n in names if n.startswith("link_from")] == ["link_from_000.tlog", "link_from_001.2.tlog",
                                                             "link_from_001.tlog"]


def test_resume_continues_from_the_last_table(tmp_path):
    mission = load_mission("lemniscate")
    first = new_session(tmp_path, mission, iterations=2)
    first.fly(FakeFlight(mission))
    mse_before = [r["mse"] for r in first.results]
    resumed = Session.resume(first.run_dir, load_mission(str(first.run_dir / "mission.yaml")), iterations=4)
    assert len(resumed.loop.tables) == 3 and resumed.next_table_path is None
    flight = FakeFlight(mission)
    resumed.fly(flight)
    mse = [r["mse"] for r in resumed.results]
    assert mse[:3] == mse_before and len(mse) == 5
    np.testing.assert_allclose(np.array(mse[3:]) / mse[2:4], 0.84 ** 2, rtol=1e-6)
    assert sorted(p.name for p in (first.run_dir / "tables").iterdir()) == [f"u_{k:03d}.csv" for k in range(5)]
    with pytest.raises(SessionError, match="not a run directory"):
        Session.resume(tmp_path / "nothing", mission, None)


def test_tables_keep_their_start_and_older_tables_start_at_their_first_row(tmp_path):
    mission = load_mission("lemniscate")
    table = laws.initial_table(mission.rows)
    table[0, :2] = (0.12, -0.34)
    write_table(tmp_path / "u_001.csv", mission.times, table, "enu")
    times, back = read_table(tmp_path / "u_001.csv")
    np.testing.assert_allclose(back, table, atol=1e-6)
    np.testing.assert_allclose(times, mission.times)
    lines = (tmp_path / "u_001.csv").read_text().splitlines()
    assert lines[0] == "row,t,x,y,z,yaw_deg,frame" and lines[1].startswith("start,,0.120000,-0.340000,")
    assert lines[2].startswith("0,0,") and lines[-1].startswith("42,21,") and lines[-1].endswith(",enu")
    # A table of the release before: a comment line, the start's label in the t column.
    previous = tmp_path / "u_002.csv"
    previous.write_text("# waypoint table, frame ned, yaw in degrees\nt,x,y,z,yaw_deg\nstart,0.1,0.2,-1,0\n"
                        "0,0.3,0.4,-1,90\n0.5,0.5,0.6,-1,0\n")
    times, back, frame = read_table_file(previous)
    np.testing.assert_allclose(times, [0.0, 0.5])
    np.testing.assert_allclose(back, [[0.1, 0.2, -1, 0], [0.3, 0.4, -1, np.pi / 2], [0.5, 0.6, -1, 0]])
    assert frame == "ned"
    # A table of the previous release: no start row, the vehicle hovered at its row 0.
    older = tmp_path / "u_000.csv"
    older.write_text("# waypoint table, frame enu, yaw in degrees\nt,x,y,z,yaw_deg\n0,0.1,0.2,1,0\n0.5,0.3,0.4,1,0\n")
    times, back = read_table(older)
    np.testing.assert_allclose(times, [0.0, 0.5])
    np.testing.assert_allclose(back[:, :3], [[0.1, 0.2, 1], [0.1, 0.2, 1], [0.3, 0.4, 1]])


def test_pandas_reads_a_learned_table_and_a_rows_file_as_they_are(tmp_path):
    """Issue 23: tables and rows files are plain CSV, the start their row 0, named so."""
    import pandas

    mission = load_mission("lemniscate")
    session = new_session(tmp_path, mission, iterations=1)
    session.fly(FakeFlight(mission))
    path = session.run_dir / "tables" / "u_001.csv"
    table = pandas.read_csv(path)
    assert list(table.columns) == ["row", "t", "x", "y", "z", "yaw_deg", "frame"] and len(table) == 44
    assert table["row"][0] == "start" and np.isnan(table["t"][0]) and list(table["row"][1:4]) == ["0", "1", "2"]
    assert set(table["frame"]) == {"enu"}
    times, learned = read_table(path)
    np.testing.assert_allclose(table["t"][1:], times)
    np.testing.assert_allclose(table[["x", "y", "z"]], learned[:, :3], atol=1e-6)
    np.testing.assert_allclose(np.radians(table["yaw_deg"]), learned[:, 3], atol=1e-6)
    assert np.abs(learned[1:, :2] - mission.rows[:, :2]).max() > 0.01  # a learned table: not the reference
    rows = pandas.read_csv(session.run_dir / "flights" / "flight_001_rows.csv")
    assert list(rows.columns) == ["row", "x", "y", "z", "yaw_deg", "frame"] and rows["row"][0] == "start"
    np.testing.assert_allclose(rows[["x", "y", "z"]], read_rows(session.run_dir / "flights" /
                                                                  "flight_001_rows.csv")[:, :3])


def test_row_samples_keep_the_hover_and_older_files_read_back(tmp_path):
    session = new_session(tmp_path, load_mission("lemniscate"), iterations=0)
    flight = FakeFlight(session.mission)
    session.fly(flight)
    rows = (session.run_dir / "flights" / "flight_000_rows.csv").read_text().splitlines()
    assert rows[1].startswith("start,") and rows[2].startswith("0,") and len(rows) == 1 + 1 + 43
    assert rows[0] == "row,x,y,z,yaw_deg,frame" and rows[-1].startswith("42,") and rows[-1].endswith(",enu")
    assert read_rows(session.run_dir / "flights" / "flight_000_rows.csv").shape == (44, 4)
    older = tmp_path / "flight_000_rows.csv"  # an earlier release: row samples only, no yaw
    older.write_text("# reported position at the end of each row's hold, frame enu\nrow,x,y,z\n0,1,2,3\n1,4,5,6\n")
    nan = np.nan
    np.testing.assert_allclose(read_rows(older), [[1, 2, 3, nan], [1, 2, 3, nan], [4, 5, 6, nan]])
    mixed = tmp_path / "mixed_rows.csv"  # every row has the columns of the first
    mixed.write_text("# rows\nrow,x,y,z,yaw_deg\nstart,1,2,3,90\n0,4,5,6\n")
    with pytest.raises(RunFileError, match="mixed_rows.csv:4: expected 5 finite numbers"):
        read_rows(mixed)


def test_the_yaw_error_is_the_shorter_turn_and_a_yaw_not_measured_is_not_learned():
    from ilc_companion.learning import mean_square_error, row_errors, yaw_rms

    reference = np.array([[0.0, 0.0, 1.0, 3.1], [0.0, 0.0, 1.0, -3.1]])
    # Each row flown 0.083 rad past its reference, across +-pi.
    flown = np.array([[0.0, 0.0, 1.0, 3.1], [0.1, 0.0, 1.0, -3.1], [0.0, 0.0, 1.0, 3.1]])
    errors = row_errors(reference, flown)
    np.testing.assert_allclose(errors[:, 3], [3.1 + 3.1 - 2 * np.pi, -3.1 - 3.1 + 2 * np.pi])  # not 6.2 rad
    assert yaw_rms(reference, flown) == pytest.approx(2 * np.pi - 6.2)
    np.testing.assert_array_equal(errors[:, :3], reference[:, :3] - flown[1:, :3])
    assert mean_square_error(errors) == pytest.approx(0.01 / 6)  # the positional MSE, yaw or none
    for unmeasured in (flown[:, :3], np.c_[flown[:, :3], np.full(3, np.nan)]):
        np.testing.assert_array_equal(row_errors(reference, unmeasured)[:, 3], 0.0)
        assert yaw_rms(reference, unmeasured) is None
        assert mean_square_error(row_errors(reference, unmeasured)) == mean_square_error(errors)


def with_yaw_gain(mission, yaw_gain):
    gain = (*mission.learning.gain[:3], yaw_gain)
    return dataclasses.replace(mission, learning=dataclasses.replace(mission.learning, gain=gain,
                                                                     stop_on_criterion=False))


def test_the_flown_yaw_is_recorded_learned_through_a_resume_and_leaves_the_mse_alone(tmp_path):
    """circle turns its nose a whole turn (through +-180 degrees); the plant flies 0.05 rad behind.
    P-type on y = r + 0.8 (u - r) + offset leaves (1 - Γ 0.8) of the yaw error per flight."""
    mission = with_yaw_gain(load_mission("circle"), 0.5)
    flight = FakeFlight(mission, yaw_offset=-0.05)
    flight.fail_at = (3, RuntimeError("battery low"))
    session = new_session(tmp_path, mission, iterations=4)
    with pytest.raises(RuntimeError):
        session.fly(flight)
    rows = read_rows(session.run_dir / "flights" / "flight_000_rows.csv")
    np.testing.assert_allclose(wrap_angle(rows[1:, 3] - (mission.rows[:, 3] - 0.05)), 0.0, atol=1e-5)
    resumed = Session.resume(session.run_dir, mission, 4)  # the yaw read back from the rows files
    resumed.fly(FakeFlight(mission, yaw_offset=-0.05))
    entries = json.loads((session.run_dir / "summary.json").read_text())["iterations"]
    yaw_rms_deg = np.array([e["yaw_rms_deg"] for e in entries])
    assert yaw_rms_deg[0] == pytest.approx(np.degrees(0.05), rel=1e-4)
    np.testing.assert_allclose(yaw_rms_deg[1:] / yaw_rms_deg[:-1], 1 - 0.5 * 0.8, rtol=1e-3)
    unlearned = new_session(tmp_path / "without", with_yaw_gain(mission, 0.0), iterations=4)
    unlearned.fly(FakeFlight(mission, yaw_offset=-0.05))
    # The yaw learned moves no position: the same MSE (to the rows files' micrometres after the resume).
    assert [e["mse"] for e in entries] == pytest.approx([r["mse"] for r in unlearned.results], rel=1e-6)
    assert [r["yaw_rms_deg"] for r in unlearned.results] == pytest.approx([yaw_rms_deg[0]] * 5, rel=1e-4)


def flown_then_pending(tmp_path, iterations=2, stopped_in=1):
    """A run stopped while flight `stopped_in` flew (by default 1, after flight 0): its table written,
    not flown."""
    mission = load_mission("lemniscate")
    flight = FakeFlight(mission)
    flight.fail_at = (stopped_in, RuntimeError("battery low"))
    session = new_session(tmp_path, mission, iterations=iterations)
    with pytest.raises(RuntimeError):
        session.fly(flight)
    return mission, session.run_dir


def edit_cell(path: Path, line: int, column: int, value: str) -> None:
    lines = path.read_text().splitlines()
    cells = lines[line - 1].split(",")
    cells[column] = value
    lines[line - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


def test_resume_refuses_a_flown_table_that_is_not_finite(tmp_path):
    mission, run = flown_then_pending(tmp_path)
    edit_cell(run / "tables" / "u_000.csv", 9, 3, "nan")  # row 6's y
    with pytest.raises(SessionError, match=r"u_000.csv:9: expected row 6: 5 finite numbers and the frame enu, "
                                           r"got '6,3,[0-9.]+,nan,"):
        Session.resume(run, mission, None)


@pytest.mark.parametrize("cell, limit", [((19, 2, "5.0"), "fence"), ((19, 3, "nan"), "finite")])
def test_resume_checks_a_pending_table_against_the_guards_before_take_off(tmp_path, cell, limit):
    mission, run = flown_then_pending(tmp_path)
    edit_cell(run / "tables" / "u_001.csv", *cell)  # row 16, 5 m east: the fence is +-1.6 m
    flight = FakeFlight(mission)
    if limit == "finite":  # reading it already refuses it
        with pytest.raises(SessionError, match="u_001.csv:19: expected row 16: 5 finite numbers"):
            Session.resume(run, mission, None).fly(flight)
    else:
        with pytest.raises(SessionError, match="fence: table tables/u_001.csv refused before it flew, row 16 is"):
            Session.resume(run, mission, None).fly(flight)
        summary = json.loads((run / "summary.json").read_text())
        assert summary["stop_reason"].startswith("fence: table tables/u_001.csv refused before it flew")
        assert summary["stop"] == "unsafe table"
    assert flight.prepared == 0 and flight.flown == []  # no take-off, nothing streamed


def test_every_table_is_checked_right_before_it_flies(tmp_path):
    """Even one the session learned itself: a law or clip that let a bad row through is caught."""
    mission = load_mission("lemniscate")
    session = new_session(tmp_path, mission, iterations=2)
    learn = session._learn

    def corrupted_learn():
        u = learn()
        u[5, 0] = np.nan
        return u

    session._learn = corrupted_learn
    flight = FakeFlight(mission)
    with pytest.raises(SessionError, match="finite: table tables/u_001.csv refused before it flew, row 4"):
        session.fly(flight)
    assert len(flight.flown) == 1 and flight.interrupts == 1


@pytest.mark.parametrize("name, line, text", [
    ("tables/u_000.csv", 8, "0.5,0.1"), ("tables/u_000.csv", 8, "\x00\x01garbage"),
    ("flights/flight_000_rows.csv", 5, "2,0.1,nan,1"), ("flights/flight_000_rows.csv", 5, "x,y"),
])
def test_resume_with_a_garbled_file_names_the_file_and_the_line(tmp_path, name, line, text):
    mission, run = flown_then_pending(tmp_path)
    lines = (run / name).read_text().splitlines()
    lines[line - 1] = text
    (run / name).write_text("\n".join(lines) + "\n")
    with pytest.raises(SessionError, match=f"{name}:{line}: expected row {line - 3}: . finite numbers"):
        Session.resume(run, mission, None)


def test_resume_with_rows_missing_names_the_file(tmp_path):
    mission, run = flown_then_pending(tmp_path)
    rows = run / "flights" / "flight_000_rows.csv"
    rows.write_text("\n".join(rows.read_text().splitlines()[:-3]) + "\n")
    with pytest.raises(SessionError, match="flight_000_rows.csv has 41 rows, the mission 44"):
        Session.resume(run, mission, None)


def test_resume_keeps_the_iteration_limit_the_run_was_started_with(tmp_path):
    mission, run = flown_then_pending(tmp_path, iterations=2)  # the mission's own limit is 5
    assert json.loads((run / "summary.json").read_text())["iteration_limit"] == 2
    resumed = Session.resume(run, mission, None)
    resumed.fly(FakeFlight(mission))
    assert [r["index"] for r in resumed.results] == [0, 1, 2]
    assert Session.resume(run, mission, 4).iterations == 4  # unless told otherwise


def test_a_run_directory_has_one_owner_at_a_time(tmp_path):
    import os

    from ilc_companion.run_directory import RunDirectoryBusy, run_directory_lock

    run = new_run_directory(tmp_path, load_mission("lemniscate"))
    with run_directory_lock(run):
        with pytest.raises(RunDirectoryBusy, match=f"being flown by another ilc-companion \\(PID {os.getpid()}\\)"):
            with run_directory_lock(run):
                pass
    with run_directory_lock(run):  # let go when the owner is done
        pass


def test_resume_recovers_a_recording_a_kill_cut_short_and_keeps_it_with_its_flight(tmp_path):
    from mcap.reader import make_reader

    from ilc_companion.recorder import read_messages

    mission, run = flown_then_pending(tmp_path)
    cut = run / "flights" / "flight_001.mcap"
    recorder = FlightRecorder(cut)  # flight 1 as a kill leaves it: flushed, never closed
    recorder.reference_path(1.0, mission.rows_ned())
    for i in range(200):
        recorder.vehicle(1.0 + i / 50, np.zeros(3), np.zeros(3), np.zeros(3))
    recorder.flush()  # what its flush interval does: the chunk so far is on disk
    original = cut.read_bytes()
    with pytest.raises(Exception):
        list(make_reader(open(cut, "rb")).iter_messages())  # what the hostile review saw
    resumed = Session.resume(run, mission, None)
    resumed.fly(FakeFlight(mission))
    flights = run / "flights"
    assert (flights / "flight_001.unfinished.mcap").read_bytes() == original  # set aside, untouched
    with open(flights / "flight_001.unfinished.recovered.mcap", "rb") as handle:
        topics = [channel.topic for _, channel, _ in make_reader(handle).iter_messages()]
    assert topics.count("/vehicle/pose") == 200 and topics.count("/reference/path") == 1
    assert len(topics) == len(list(read_messages(flights / "flight_001.unfinished.mcap")))
    assert not (flights / "flight_001.recovered.mcap").exists()  # the new flight 1 finished: nothing to recover
    recorder._file.close()


def test_the_stop_reason_says_what_the_link_saw_not_what_was_planned(tmp_path):
    """A vehicle that disarmed by itself mid-stream (it sank to the ground) is not 'held, then returned'."""
    from ilc_companion.flight import Flight
    from ilc_companion.plant import FlightAborted

    mission = load_mission("lemniscate")
    link = SimpleNamespace(status=SimpleNamespace(armed=True), hold=lambda: None, clock=SimpleNamespace(valid=False))
    flight = Flight(link, mission)
    flight._armed_by_companion = True
    link.status.armed = False  # what the link last heard
    flight.abort("return")
    assert flight.left_vehicle == "the vehicle had disarmed by itself"

    fake = FakeFlight(mission)
    fake.fail_at = (0, FlightAborted("tracking error 1.20 m at row 3"))
    fake.abort = lambda action: setattr(fake, "left_vehicle", "the vehicle had disarmed by itself")
    session = new_session(tmp_path, mission)
    with pytest.raises(FlightAborted):
        session.fly(fake)
    summary = json.loads((session.run_dir / "summary.json").read_text())
    assert summary["stop_reason"] == "aborted: tracking error 1.20 m at row 3; the vehicle had disarmed by itself"


_BAD_VALUES = [float("nan"), float("inf"), float("-inf"), 1e308, -1e308, 5.0, -3.0, 2.05, 0.0]


@pytest.mark.slow  # 80 hypothesis sessions
@settings(max_examples=80, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(entry=st.sampled_from(["pending", "flown", "learned"]),
       cells=st.lists(st.tuples(st.integers(0, 43), st.integers(0, 3),
                                st.sampled_from(_BAD_VALUES) | st.floats(-10, 10)), min_size=1, max_size=4))
def test_no_table_that_breaks_the_guards_reaches_the_vehicle_from_any_entry_point(tmp_path_factory, entry, cells):
    """A table edited on disk (pending or already flown) or a law that returns garbage: whatever the
    session hands the flight is finite and inside every guard, or nothing is flown at all."""
    from ilc_companion import guards

    mission, run = flown_then_pending(tmp_path_factory.mktemp("entry"))
    if entry == "learned":
        real = laws.Law.next_table

        def garbage(*args, **kwargs):
            u, model = real(*args, **kwargs)
            for row, column, value in cells:
                u[row, column] = value
            return u, model

        (run / "tables" / "u_001.csv").unlink()  # so the session learns u_001 itself
        laws_patch = pytest.MonkeyPatch()
        laws_patch.setattr(laws.Law, "next_table", garbage)
    else:
        laws_patch = None
        path = run / "tables" / ("u_001.csv" if entry == "pending" else "u_000.csv")
        for row, column, value in cells:
            with np.errstate(over="ignore"):
                column_value = np.degrees(value) if column == 3 else value
            edit_cell(path, 2 + row, 2 + column, repr(float(column_value)))  # the header, then the start
    flight = FakeFlight(mission)
    try:
        Session.resume(run, mission, 2).fly(flight)
    except SessionError:
        pass
    finally:
        if laws_patch:
            laws_patch.undo()
    reference = laws.initial_table(mission.rows)
    for table in flight.flown:
        assert guards.violations(table, reference, mission.safety, mission.timing.waypoint_rate) == [], table


def test_resume_after_the_first_flight_was_interrupted_flies_its_table(tmp_path):
    mission, run = flown_then_pending(tmp_path, iterations=1, stopped_in=0)
    resumed = Session.resume(run, mission, None)  # u_000 written, never flown: not written again
    resumed.fly(FakeFlight(mission))
    assert [r["table"] for r in resumed.results] == ["tables/u_000.csv", "tables/u_001.csv"]


def test_resume_of_a_run_that_flew_all_its_flights_is_refused_before_anything_starts(tmp_path):
    mission = load_mission("lemniscate")
    session = new_session(tmp_path, mission, iterations=1)
    session.fly(FakeFlight(mission))
    with pytest.raises(SessionError, match="has flown all 2 flights of its limit .1 learning iterations.: give "
                                           "--iterations 2 or more"):
        Session.resume(session.run_dir, mission, None)
    assert Session.resume(session.run_dir, mission, 2).iterations == 2
    summary = json.loads((session.run_dir / "summary.json").read_text())
    for damage in ({"iteration_limit": -1}, {"iteration_limit": 1e300},
                   {"origin": {"mode": "takeoff", "local_ned": [float("nan"), 0, 0]}}):
        (session.run_dir / "summary.json").write_text(json.dumps({**summary, **damage}))
        with pytest.raises(SessionError, match="summary.json is not one fly wrote"):
            Session.resume(session.run_dir, mission, None if "iteration_limit" in damage else 5)


def test_a_vehicle_found_flying_far_from_the_run_s_origin_is_not_flown(tmp_path):
    """Resuming the wrong run while the vehicle hovers: its recorded origin would move the fence."""
    from ilc_companion.flight import Flight
    from ilc_companion.plant import FlightError
    from ilc_companion.link.status import Sample

    mission = load_mission("lemniscate")  # fence +-1.6 m, tracking-error limit 1 m
    link = SimpleNamespace(last_sample=Sample(0.0, np.array([0.7, 0.8, -1.0]), np.zeros(3)))
    flight = Flight(link, mission)
    flight.origin = np.zeros(3)
    flight._check_where_it_flies()  # inside the fence: flown
    flight.origin = np.array([-20.0, 0.0, 0.0])  # another run's take-off point, 20 m north
    with pytest.raises(FlightError, match="flying 19.1. m outside the mission's fence as measured from this run"):
        flight._check_where_it_flies()


def test_a_lock_file_that_is_a_link_is_never_followed(tmp_path):
    from ilc_companion.run_directory import run_directory_lock

    run = new_run_directory(tmp_path, load_mission("lemniscate"))
    precious = tmp_path / "precious.txt"
    precious.write_text("keep me")
    (run / ".lock").symlink_to(precious)
    with pytest.raises(SessionError, match="cannot take ownership"):
        with run_directory_lock(run):
            pass
    assert precious.read_text() == "keep me"


def test_a_law_that_cannot_compute_says_so_in_one_line(tmp_path):
    mission = load_mission("lemniscate")
    with pytest.raises(laws.LawError, match="could not compute the next table"):
        history = [laws.initial_table(mission.rows) * 1e300] * 3
        positions = [np.full((44, 3), 1e300)] * 3
        errors = [np.full((43, 4), 1e300)] * 3
        laws.create("norm-optimal", {"lead": 1}).next_table(history, positions, errors, (0.5, 0.5, 0.5, 0.0),
                                                            mission.rows)


def test_the_loop_alone_learns_without_files_or_a_vehicle():
    """The pure loop: a table out, positions in, the next table or a typed reason back."""
    mission = load_mission("lemniscate")  # p-type, Γ = 0.2 on x and y, 5 iterations
    loop, plant = LearningLoop(mission, iteration_limit=2), LinearPlant(mission.rows, gain=1.0, offset=(0.1, 0, 0))
    table = loop.first_table()
    while True:
        loop.add_flight(table, plant.fly(loop.flights, table, None).positions)
        stop = loop.stop_after_flight()
        if stop:
            break
        table = loop.next_table()
    assert stop.kind is Stop.ITERATION_LIMIT and loop.flights == 3
    np.testing.assert_allclose(loop.mse, [0.01 / 3 * 0.8 ** (2 * k) for k in range(3)], rtol=1e-9)
    np.testing.assert_allclose(plant.flown[2][1:, 0] - mission.rows[:, 0], -0.1 * (1 - 0.8 ** 2), atol=1e-12)


def test_iteration_records_round_trip_and_keep_what_another_release_wrote():
    from ilc_companion.run_directory import IterationRecord

    entry = {"index": 3, "mse": 0.002, "rms_continuous": 0.1, "max_error": 0.3, "lag_s": 0.21, "t0": 12.5,
             "waypoint_rate": 1.0,
             "speed": 1.0, "table": "tables/u_003.csv", "flight": "flights/flight_003.mcap", "tlog": None,
             "rows": "flights/flight_003_rows.csv", "skipped_rows": [], "hover_noise": 1e-5, "yaw_rms_deg": 0.4,
             "vehicle_log": "flights/flight_000-003.ulg", "law": "p-type",
             "gain": [0.2, 0.2, 0.0, 0.0], "options": {}, "vehicle": {"plant": "in-process SITL"},
             "seeds": {"sitl_noise": 0}, "battery": 0.8}
    assert IterationRecord.from_json(entry).to_json() == entry
    assert list(IterationRecord.from_json(entry).to_json()) == list(entry)  # summary.json's key order
    given = {**{k: v for k, v in entry.items() if k != "battery"}, "table_from": "/runs/a/tables/u_005.csv"}
    assert IterationRecord.from_json(given).to_json() == given and IterationRecord.from_json(given).table_from
    older = {"index": 0, "mse": 0.01, "table": "tables/u_000.csv"}  # no hover noise, no skipped rows
    assert IterationRecord.from_json(older).hover_noise is None
    assert IterationRecord.from_json(older).law is None  # not recorded: never made up here
    for broken in ({"mse": 0.01, "table": "t"}, {"index": 0, "mse": "much", "table": "t"}, {"index": 0, "mse": 0.1},
                   {"index": 0, "mse": 0.1, "table": "t", "law": 3},
                   {"index": 0, "mse": 0.1, "table": "t", "vehicle": []}):
        with pytest.raises((KeyError, TypeError, ValueError)):
            IterationRecord.from_json(broken)


def test_the_summary_record_round_trips_keeps_other_keys_and_names_a_damaged_one(tmp_path):
    from ilc_companion.run_directory import RunFileError, Summary

    mission = load_mission("lemniscate")
    session = new_session(tmp_path, mission, iterations=1)
    session.fly(FakeFlight(mission))
    written = json.loads((session.run_dir / "summary.json").read_text())
    summary = RunDirectory(session.run_dir).read_summary()
    assert summary.to_json() == written and list(summary.to_json()) == list(written)  # every key, in order
    assert [r.index for r in summary.iterations] == [0, 1] and summary.stop == "iteration limit"
    older = Summary.from_json({"iterations": [], "operator": {"name": "someone"}})  # a release that knew more
    assert older.others == {"operator": {"name": "someone"}} and older.to_json()["operator"] == {"name": "someone"}
    assert Summary.from_json({}).stop_reason == "running"  # an earlier release's keys may all be missing
    for key, value in (("law", 3), ("vehicle", []), ("iteration_limit", 1e300), ("best_iteration", True),
                       ("iterations", [{"index": "x"}])):
        with pytest.raises(RunFileError, match=f"summary.json is not one fly wrote \\({key}"):
            Summary.from_json({**written, key: value})


def test_a_run_directory_of_the_previous_format_reads_back_resumes_and_reports(tmp_path):
    """tests/data/run-format-0.1: a run `fly --iterations 2` wrote before the loop, the plant and the
    run directory were parts of their own (its recordings left out, as a copy without them is)."""
    import shutil

    from ilc_companion.report import write_report

    run = tmp_path / "run"
    shutil.copytree(Path(__file__).parent / "data" / "run-format-0.1", run)
    before = json.loads((run / "summary.json").read_text())
    mission = load_mission(str(run / "mission.yaml"))
    resumed = Session.resume(run, mission, 3)
    # From the rows files, written to the micrometre: the MSE the flights recorded, to that precision.
    assert resumed.loop.mse == pytest.approx([e["mse"] for e in before["iterations"]], rel=1e-5)
    assert resumed.noise_floor["hover"] == pytest.approx(before["noise_floor"]["hover"], rel=1e-12)
    resumed.fly(FakeFlight(mission))
    after = json.loads((run / "summary.json").read_text())
    assert len(after["iterations"]) == 4
    for old, entry in zip(before["iterations"], after["iterations"]):  # kept, and the run's law and vehicle added
        assert {key: entry[key] for key in old} == old
        assert (entry["law"], entry["gain"], entry["vehicle"]) == (before["law"], before["gain"], before["vehicle"])
    assert after["origin"] == before["origin"] and after["seeds"] == before["seeds"]
    assert (write_report(run) / "report.md").is_file()


def learned_by(mission) -> dict:
    """What a flight's entry says of the law that learned its table, for `mission`'s law."""
    learning = mission.learning
    return {"law": learning.law, "gain": list(learning.gain),
            "options": laws.create(learning.law, learning.options).as_options()}  # what flew, defaults included


def test_a_resume_by_another_law_keeps_the_law_each_table_was_learned_by(tmp_path):
    """Resumed with another law, the flights before it (and the table written and not flown yet)
    still say the law that learned them; only the tables learned from then on say the new one."""
    mission = load_mission("lemniscate")  # p-type
    other = mission.with_law("norm-optimal")
    assert learned_by(other) != learned_by(mission)
    flight = FakeFlight(mission)
    flight.fail_at = (2, RuntimeError("battery low"))  # u_002 learned by p-type, never flown
    session = new_session(tmp_path, mission, iterations=3)
    with pytest.raises(RuntimeError):
        session.fly(flight)
    resumed = Session.resume(session.run_dir, other, iterations=4)
    resumed.fly(FakeFlight(other))
    summary = json.loads((session.run_dir / "summary.json").read_text())
    entries = summary["iterations"]
    assert [e["index"] for e in entries] == [0, 1, 2, 3, 4]
    assert [{key: e[key] for key in ("law", "gain", "options")} for e in entries] == \
        [learned_by(mission)] * 3 + [learned_by(other)] * 2
    # The run's own keys say the law that learns its next tables: the one it was last flown by.
    assert (summary["law"], summary["gain"]) == (other.learning.law, list(other.learning.gain))


def test_a_flight_lists_only_the_files_its_plant_wrote(tmp_path):
    """A plant without a link (the in-process SITL) writes no link log: none is listed."""
    mission = load_mission("lemniscate")
    flight = FakeFlight(mission)
    fly_with_log = flight.fly

    def fly_without_a_link_log(index, table, files, speed=1.0):
        flown = fly_with_log(index, table, files)
        files.link_log.unlink()
        return flown

    flight.fly = fly_without_a_link_log
    session = new_session(tmp_path, mission, iterations=1)
    session.fly(flight)
    entries = json.loads((session.run_dir / "summary.json").read_text())["iterations"]
    assert len(entries) == 2
    for entry in entries:
        assert entry["tlog"] is None
        for key in ("table", "rows", "flight"):
            assert (session.run_dir / entry[key]).is_file(), key


def old_run(tmp_path, name: str) -> Path:
    """A copy of tests/data/NAME: a run directory an earlier release wrote."""
    import shutil

    run = tmp_path / name
    shutil.copytree(Path(__file__).parent / "data" / name, run)
    return run


def test_a_run_directory_of_the_c961c0f_format_resumes_by_another_law_and_reports(tmp_path):
    """tests/data/run-format-c961c0f: `fly --plant in-process --iterations 1` as c961c0f wrote it (its
    recordings left out): no law or plant per flight, no mission digest, and a link log listed it never wrote."""
    from ilc_companion.report import write_report

    run = old_run(tmp_path, "run-format-c961c0f")
    summary = json.loads((run / "summary.json").read_text())
    # Keys another release may write, at the top and in a flight's entry: kept as they were.
    summary["operator"] = {"name": "someone"}
    summary["iterations"][0]["battery"] = 0.8
    (run / "summary.json").write_text(json.dumps(summary, indent=2))
    assert (write_report(run) / "report.md").is_file()
    mission = load_mission(str(run / "mission.yaml"))
    other = mission.with_law("norm-optimal")
    resumed = Session.resume(run, other, 3)
    assert resumed.loop.mse == pytest.approx([e["mse"] for e in summary["iterations"]], rel=1e-5)
    resumed.fly(FakeFlight(other))
    after = json.loads((run / "summary.json").read_text())
    assert len(after["iterations"]) == 4 and after["operator"] == summary["operator"]
    for before, entry in zip(summary["iterations"], after["iterations"]):
        assert {key: entry[key] for key in before} == before
        # What the run's own keys said of its flights is theirs now.
        assert (entry["law"], entry["gain"], entry["vehicle"]) == (summary["law"], summary["gain"], summary["vehicle"])
        assert entry["options"] == learned_by(mission.with_law(summary["law"]))["options"]  # as that fly flew it
    assert [e["law"] for e in after["iterations"][2:]] == ["norm-optimal"] * 2
    assert after["mission_digest"] == RunDirectory(run).mission_digest(mission)  # checked from now on
    assert (write_report(run) / "report.md").is_file()


def test_the_mission_digest_covers_the_csv_table_a_run_brought_along(tmp_path):
    from mission_texts import GOOD_CSV, csv_mission, write

    from ilc_companion.run_directory import RunFileError, Summary

    (tmp_path / "table.csv").write_text(GOOD_CSV)
    mission = load_mission(str(write(tmp_path, csv_mission(), "csv.yaml")))
    run = RunDirectory.create(tmp_path / "runs", mission)
    summary = Summary(mission_digest=run.mission_digest(mission))
    run.check_mission(summary, mission)
    table = run.path / "table.csv"
    table.write_text(GOOD_CSV.replace("0.3,0.1,1.2", "0.3,0.1,1.3"))  # another reference, same mission.yaml
    with pytest.raises(RunFileError, match="summary.json was not written for .*mission.yaml"):
        run.check_mission(summary, mission)


def test_a_speed_schedule_learns_slow_first_and_judges_only_full_speed(tmp_path):
    """learning.speeds [0.5, 1.0], two flights at half speed: the plant is told each flight's speed,
    each entry records it (and the rows/s flown); the criterion and the best table are judged at
    full speed only, and the half-speed stage's low MSE is no divergence when full speed starts."""
    import dataclasses

    mission = load_mission("lemniscate")
    mission = dataclasses.replace(mission, learning=dataclasses.replace(
        mission.learning, speeds=(0.5, 1.0), flights_per_speed=2, stop_mse=1e-9, stop_on_criterion=True))
    flight = FakeFlight(mission)
    wanted = [1e-4, 1e-6, 5e-4, 3e-4, 2e-4]  # half speed learns fast; full speed starts higher

    def fly(index, table, files, speed=1.0):
        flight.speeds.append(speed)
        positions = laws.initial_table(mission.rows)[:, :3]
        positions[:, 0] += np.sqrt(3 * wanted[index])
        return FlownTable(positions)

    flight.fly = fly
    session = new_session(tmp_path, mission, iterations=4)
    session.fly(flight)
    assert flight.speeds == [0.5, 0.5, 1.0, 1.0, 1.0]
    summary = json.loads((session.run_dir / "summary.json").read_text())
    assert [e["speed"] for e in summary["iterations"]] == [0.5, 0.5, 1.0, 1.0, 1.0]
    assert [e["waypoint_rate"] for e in summary["iterations"]] == [0.5, 0.5, 1.0, 1.0, 1.0]
    assert summary["stop"] == "iteration limit"  # 1e-6 at half speed -> 5e-4 at full: a new stage, no divergence
    assert summary["best_iteration"] == 4  # 1e-6 was flown at half speed: not the path's figure
    assert summary["criterion_met_at"] is None


@pytest.mark.parametrize("failure, commanded, said", [
    ("link", ["hold", "hold"], "the return to the first row and landing after the abort failed (the vehicle "
                               "refused offboard (denied)); the vehicle was told to hold: land it"),
    ("taken", ["hold", "stop commanding"], "the return after the abort was cut short (the vehicle left offboard); the "
                                   "vehicle was left to whoever took over"),
])
def test_a_return_after_an_abort_that_fails_is_said_not_dropped(failure, commanded, said):
    """Refused: the vehicle is told to hold again. Taken over by a pilot: nothing more is commanded."""
    from ilc_companion.flight import Flight
    from ilc_companion.link.errors import LinkError
    from ilc_companion.plant import ControlTaken

    commands = []
    link = SimpleNamespace(status=SimpleNamespace(armed=True), clock=SimpleNamespace(valid=False),
                           hold=lambda: commands.append("hold"),
                           stop_commanding=lambda: commands.append("stop commanding"))
    flight = Flight(link, load_mission("lemniscate"))

    def fails(*args, **kwargs):
        raise (LinkError("the vehicle refused offboard (denied)") if failure == "link"
               else ControlTaken("the vehicle left offboard"))

    flight._stream_until = fails
    flight.abort("return")
    assert commands == commanded
    assert flight.left_vehicle == said


def test_a_given_first_table_flies_instead_of_the_reference_and_a_resume_keeps_where_it_came_from(tmp_path):
    mission = load_mission("lemniscate")
    given = laws.initial_table(mission.rows)
    given[1:, 1] -= 0.05
    flight = FakeFlight(mission)
    flight.fail_at = (0, RuntimeError("battery low"))
    run = RunDirectory.create(tmp_path, mission)
    session = Session(mission, run, 1, first_table=given, table_from="/elsewhere/u_004.csv")
    with pytest.raises(RuntimeError):
        session.fly(flight)
    np.testing.assert_allclose(read_table(run.path / "tables" / "u_000.csv")[1], given, atol=1e-6)
    resumed = Session.resume(run, mission, None)  # u_000 written, never flown: flown now, its origin kept
    flight = FakeFlight(mission)
    resumed.fly(flight)
    np.testing.assert_allclose(flight.flown[0], given, atol=1e-6)
    entries = json.loads((run.path / "summary.json").read_text())["iterations"]
    assert entries[0]["table_from"] == "/elsewhere/u_004.csv" and "table_from" not in entries[1]
