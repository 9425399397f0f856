"""The companion's subcommands: fly, missions, check."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import math
import os
import re
import shlex
import signal
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

from .link.signing import load_signing_key

from .sitl_child import SitlChildProcess, SitlChildUsageError, offboard_loss_timeout
from . import extras
from .errors import BadInput, CompanionError
from .flight import Flight
from .live import DEFAULT_PORT, LiveView, parse_address
from .link import BACKENDS, Connection, LinkError, open_link, parse_connection
from .link.log_download import NoVehicleLogs
from .plant import FlightAborted
from .missions import Mission, MissionError, Override, bundled_missions, fields_table, load_mission
from .progress import Progress, format_floor, format_mse, one_line
from . import feasibility, laws
from .comparison import write_comparison
from .report import ReportError, parse_iterations, write_report
from .run_directory import RunDirectory, RunDirectoryBusy, RunDirectoryError, atomic_write, unused_path
from .session import Session, SessionError, given_table

# The bundled SITL's pace under the MAVSDK backend, which cannot lockstep: the fastest at which the
# recorded trajectory is as good as at real time (benchmarks/fly_timing.py; docs/timing.md).
MAVSDK_SITL_SPEED = "8"
# Where the bundled SITL's ground-station link sends: PX4 SITL's and QGroundControl's default.
GCS_PORT = 14550


PLANTS = ("mavlink", "in-process")


class UsageError(BadInput):
    """A bad command line: said before anything starts, exit code 2."""


def add_fly_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mission", default="lemniscate",
                        help="mission name (see 'ilc-companion missions'), path to a mission YAML file, or path "
                             "to a CSV t,x,y,z[,yaw_deg] flown at the rate of its t column with default keys "
                             "(default lemniscate)")
    parser.add_argument("--connect", metavar="URL",
                        help="fly a real vehicle or an already running SITL: udpin:0.0.0.0:14540 (PX4), "
                             "tcp:127.0.0.1:5760 (ArduPilot), /dev/ttyACM0,57600, or MAVSDK forms such as "
                             "udpin://0.0.0.0:14540. Without it the bundled SITL is started and flown.")
    parser.add_argument("--backend", default="pymavlink", choices=BACKENDS,
                        help="MAVLink implementation of the vehicle link (default pymavlink)")
    parser.add_argument("--plant", default="mavlink", choices=PLANTS,
                        help="what flies the tables: mavlink (a vehicle over MAVLink: the bundled SITL's process, "
                             "or --connect) or in-process (the bundled SITL stepped inside this process, no "
                             "MAVLink: a session in seconds, for tuning a law; --wind and --seed apply)")
    parser.add_argument("--iterations", type=int, default=None, metavar="K",
                        help="learning iterations after the baseline flight, so at most K + 1 flights; 0 flies "
                             "the reference (or --table) once (default: the mission's iteration limit)")
    parser.add_argument("--table", metavar="TABLE.csv",
                        help="fly this waypoint table first instead of the reference: one a run wrote "
                             "(RUN/tables/u_K.csv; another day's, another vehicle's), of this mission, checked against "
                             "its rows, frame and every safety limit before anything starts. With --iterations 0 it "
                             "flies once; with more, learning starts from it. Not with --resume")
    parser.add_argument("--out", default="runs", metavar="DIR", help="where run directories go (default runs/)")
    parser.add_argument("--resume", metavar="RUN_DIR",
                        help="continue a run directory from its last table (its mission.yaml is flown, by the law "
                             "the run was flown with; --iterations counts from the start of that run; default: the "
                             "limit it was started with)")
    _add_law_argument(parser)
    parser.add_argument("--no-report", action="store_true", help="do not write the report at the end")
    parser.add_argument("--speed", default=None, metavar="F|max",
                        help="pace of the bundled SITL: by default it runs in exact lockstep with the companion, "
                             "as fast as the two go and the same run every time; a factor (1 = real time) also "
                             "paces it to the wall clock, for watching: open QGroundControl, or 'mavproxy.py "
                             f"--master=udpin:0.0.0.0:{GCS_PORT}', then 'fly --speed 1' (docs/watching.md); in "
                             "lockstep the run is the same at any pace; with --backend mavsdk (no lockstep) the "
                             f"default is {MAVSDK_SITL_SPEED}; ignored with --connect")
    parser.add_argument("--gcs-port", type=int, default=GCS_PORT, metavar="PORT",
                        help="UDP port on 127.0.0.1 the bundled SITL's ground-station link sends to, where "
                             f"QGroundControl and MAVProxy listen (default {GCS_PORT}, as PX4 SITL's); 0 closes the "
                             "link; it never changes a flight; ignored with --connect")
    parser.add_argument("--exact-lockstep", action="store_true",
                        help="with --connect: the vehicle is a bundled SITL you started with --exact-lockstep, whose "
                             "time moves only as fly grants it (for timing studies; never a real vehicle, which "
                             "waits for nobody). Without --connect it is how fly always runs its own SITL")
    parser.add_argument("--fetch-ulog", action="store_true",
                        help="after landing, download the vehicle's own flight log over MAVLink (as QGroundControl "
                             "does) into the run's flights/ folder, named for the flights it covers "
                             "(flight_000-005.ulg; ArduPilot's dataflash log as .bin); report plots PX4's estimate "
                             "and ground truth from it; a vehicle without logs (the bundled SITL) is said once, "
                             "and a failed download is a warning: the run is kept as it is")
    parser.add_argument("--wind", default="lab", help="disturbance profile of the bundled SITL (default lab; the "
                                                      "profiles: "
                                                      "ilc-companion sitl --help)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bundled SITL's noise (default 0)")
    parser.add_argument("--signing-key", metavar="file:PATH|env:NAME",
                        help="sign every MAVLink 2 packet with this key and accept only signed ones (the bundled "
                             "SITL is started with the same key); never printed or logged")
    parser.add_argument("--timeout", type=float, default=60.0, metavar="S",
                        help="seconds to wait for the vehicle and its position estimate (default 60)")
    parser.add_argument("--live", nargs="?", const=str(DEFAULT_PORT), default=None, metavar="[HOST:]PORT",
                        help=f"serve the recording's channels while it flies, to Foxglove (Open connection, "
                             f"Foxglove WebSocket, ws://HOST:PORT; default port {DEFAULT_PORT}, host 127.0.0.1, "
                             f"0.0.0.0 for other machines); with the bundled SITL give --speed 1 to watch at real "
                             f"time (needs the [live] extra)")
    output = parser.add_mutually_exclusive_group()
    output.add_argument("--quiet", action="store_true", help="print only the result")
    output.add_argument("--json", action="store_true", help="progress and result as JSON lines (for scripts)")


def _add_law_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--law", metavar="NAME",
                        help=f"fly this learning law instead of the mission's ({', '.join(laws.LAWS)}), with its tuned "
                             f"gain, and the mission's options if they fit it (else its tuned ones)")
    parser.add_argument("--gain", metavar="G|X,Y,Z,YAW",
                        help="the learning gain Γ: one number for every axis the mission learns (its non-zero "
                             "entries), or four for x, y, z and yaw; kept in the run's mission.yaml")
    parser.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                        help="set a mission key, checked as the file's own (e.g. learning.options.weight=0.05, "
                             "timing.lead=0.2; the keys: 'ilc-companion check --fields'); repeatable; kept in the "
                             "run's mission.yaml")


def add_check_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", nargs="?", help="mission name, or path to a YAML file or a CSV t,x,y,z[,yaw_deg]")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    _add_law_argument(parser)
    parser.add_argument("--vehicle", choices=tuple(feasibility.VEHICLE_CLASSES),
                        help="predict the first flight on this class of vehicle only (default: each of them); "
                             "the prediction is a linear model of its loops, without wind")
    parser.add_argument("--fields", action="store_true",
                        help="print every key a mission file may hold (unit, default, allowed values), each shape's "
                             "parameters and each law's options, as Markdown tables")


def _mission_to_fly(args: argparse.Namespace) -> Mission:
    """The mission `fly` (or `check`) is given, flown by --law, or on --resume by the law the run
    flew; --set and --gain applied to its keys (and then --law recorded with them)."""
    resume = getattr(args, "resume", None)
    if resume and (args.set or args.gain is not None):
        raise UsageError(f"--resume {resume}: a run flies its own mission.yaml; --set and --gain are for a new run")
    if resume and getattr(args, "table", None):
        raise UsageError(f"--resume {resume}: a run flies on from its own last table; --table starts a new run")
    if resume:
        mission = load_mission(str(Path(resume) / "mission.yaml"))
    else:
        sets = tuple(Override.parse(text) for text in args.set)
        if args.gain is not None and any(o.path == ("learning", "gain") for o in sets):
            raise UsageError("--gain and --set learning.gain both set the gain: give one of them")
        if args.law is not None:
            mission = _with_law(load_mission(args.mission), args.law, None)
            if not sets and args.gain is None:
                return mission  # its run records the law in summary.json, as a resume reads it
            # Written into the run's mission.yaml with the other keys: a resume flies what flew.
            learned = mission.learning
            sets = (Override.of("learning.law", learned.law, f"--law {args.law}"),
                    Override.of("learning.options", dict(learned.options), f"--law {args.law}"),
                    Override.of("learning.gain", list(learned.gain), f"--law {args.law}")) + sets
        mission = load_mission(args.mission, sets)
        if args.gain is not None:
            gain = Override.of("learning.gain", _gain(args.gain, mission.learning.gain), f"--gain {args.gain}")
            mission = load_mission(args.mission, sets + (gain,))
        return mission
    law = args.law
    if law is None and resume:
        try:
            law = RunDirectory(Path(resume)).read_summary().law
        except (OSError, RunDirectoryError):
            return mission  # Session.resume says what is wrong with the run
    return _with_law(mission, law, resume)


def _gain(text: str, learned: tuple[float, ...]) -> list[float]:
    """--gain G (every axis `learned` has non-zero) or X,Y,Z,YAW, as numbers the mission then checks."""
    parts = [part.strip() for part in text.split(",")]
    numbers = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
    values = [float(part) for part in parts] if all(numbers.match(part) for part in parts) else []
    if len(values) not in (1, 4) or not all(math.isfinite(v) for v in values):
        raise UsageError(f"--gain {text}: give one number (every axis the mission learns) or four, x,y,z,yaw "
                         f"(e.g. --gain 0.5 or --gain 0.5,0.5,0,0)")
    if len(values) == 1:
        return [values[0] if g else 0.0 for g in learned]
    return values


def _with_law(mission: Mission, law: str | None, resume: str | None) -> Mission:
    """`mission` flown by `law` (--law, or the law a resumed run flew); UsageError naming the fix."""
    if law is None:
        return mission
    try:
        return mission.with_law(law)
    except laws.LawError as problem:
        if law in laws.LAWS:  # a law that cannot learn this mission's table
            given = f"--law {law}" if resume is None else f"--resume {resume}: its law {law}"
            raise UsageError(f"{given}: {problem}") from None
        given = (f"--law {law!r}" if resume is None
                 else f"--resume {resume}: its summary.json names the law {law!r}, which")
        raise UsageError(f"{given} is not a learning law here; choose one of {', '.join(laws.LAWS)}") from None


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM: the run stops in order; the exit status is 128 + the signal, as shells do."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.exit_code = 128 + signum


class Signals:
    """SIGINT (Ctrl-C), SIGTERM (a service manager, `kill`) and SIGHUP (the terminal or the SSH
    session closed) stop the run in order: while it flies, the first one raises Interrupted and the
    vehicle is told to hold, then land or hold as the mission says. Installed explicitly: a process
    started in the background by a script inherits SIGINT ignored, and a flight must still stop
    when told to. Only the first one counts: a second Ctrl-C while the companion tells the vehicle
    to hold and land must not cut that short.

    Once the session is over (`hold`), a signal is only noted: nothing may cut short the shutdown
    of the link and the bundled SITL, or the one result line; the report, which can be written
    again, is the one step it may stop (`interruptible`)."""

    def __init__(self):
        self.received: int | None = None
        self._holding = False
        if threading.current_thread() is threading.main_thread():  # elsewhere (a sweep's worker) Python has none
            for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                signal.signal(signum, self._on_signal)

    def _on_signal(self, signum, frame):
        if self.received is not None:
            return
        self.received = signum
        if not self._holding:
            raise Interrupted(signum)

    def hold(self) -> None:
        self._holding = True

    @contextlib.contextmanager
    def interruptible(self):
        self._holding = False
        try:
            yield
        finally:
            self._holding = True

    @property
    def exit_code(self) -> int:
        return 128 + self.received


def _is_file(path: Path) -> bool:
    try:
        return path.is_file()
    except OSError:  # a name over 255 bytes: no such file either
        return False


def _check_output_folder(out: Path) -> None:
    """--out must be a folder fly can create run directories in: said before anything starts."""
    too_long = [part for part in out.parts if len(part.encode()) > 255]  # what a file name can hold
    if too_long:
        raise UsageError(f"--out {out}: the name {too_long[0][:20]}... is over 255 bytes; give a shorter path")
    existing = out
    try:
        while not existing.exists() and existing != existing.parent:
            if existing.is_symlink():
                raise UsageError(f"--out {out}: {existing} is a link that leads nowhere; give a folder")
            existing = existing.parent
    except OSError as problem:
        raise UsageError(f"--out {out}: {problem.strerror or problem}; give a folder for the run directories") from None
    if not existing.is_dir():
        raise UsageError(f"--out {out}: {existing} is not a folder; give a folder for the run directories")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"--out {out}: {existing} is not writable; give a folder you can write to")


def _check_fly_arguments(args: argparse.Namespace) -> None:
    if args.iterations is not None and not 0 <= args.iterations <= 100:
        raise UsageError(f"--iterations {args.iterations} is outside 0..100")
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise UsageError(f"--timeout {args.timeout:g}: give a positive number of seconds (default 60)")
    if args.seed < 0:
        raise UsageError(f"--seed {args.seed} is negative: give 0 or a positive whole number")
    if not 0 <= args.gcs_port <= 65535:
        raise UsageError(f"--gcs-port {args.gcs_port} is outside 0..65535: give a UDP port, or 0 to close the "
                         f"ground-station link (default {GCS_PORT})")
    if args.fetch_ulog and args.backend != "pymavlink":
        raise UsageError("--fetch-ulog needs --backend pymavlink: the MAVSDK backend downloads no logs")
    if args.fetch_ulog and args.plant == "in-process":
        raise UsageError("--fetch-ulog downloads a vehicle's log over MAVLink: --plant in-process has no vehicle")
    if args.exact_lockstep and args.backend != "pymavlink":
        raise UsageError("--exact-lockstep needs --backend pymavlink: MAVSDK keeps its own time")
    if args.plant == "in-process" and args.live is not None:
        raise UsageError("--live serves a vehicle's flight as it flies; --plant in-process has no clock to watch it "
                         "by: fly it over MAVLink (the default plant) to watch it")
    if args.plant == "in-process" and (args.connect is not None or args.backend != "pymavlink"):
        raise UsageError("--plant in-process flies the bundled SITL inside this process, without MAVLink: it takes "
                         "no --connect or --backend")
    if not args.resume:
        if not args.out.strip():
            raise UsageError("--out '': give a folder for the run directories (default runs/)")
        _check_output_folder(Path(args.out))


def _failed(args: argparse.Namespace, outcome: "Outcome") -> int:
    """One line on stderr; with --json also the one JSON result line a script reads, on stdout:
    the error, its kind, the exit code, the run directory and the stop code where a session began."""
    message = one_line(outcome.message)
    print(f"ilc-companion fly: {message}", file=sys.stderr)
    if args.json:
        session = outcome.session
        print(json.dumps({"error": message, "kind": outcome.kind, "exit_code": outcome.code,
                          "run_dir": str(outcome.run_dir) if outcome.run_dir else None,
                          "stop": session.stop.kind.value if session and session.stop else None}))
    return outcome.code


def failure_kind(problem: BaseException) -> str:
    """What failed, in a word a script can act on: input (a bad argument, file or run directory,
    said before anything flew), guard (a safety limit stopped a flight or refused a table), vehicle
    (it refused, disarmed or was taken over), link (it stopped answering), disk, interrupted."""
    if isinstance(problem, KeyboardInterrupt):
        return "interrupted"
    if isinstance(problem, BadInput):
        return "input"
    if isinstance(problem, (FlightAborted, SessionError)):
        return "guard"
    if isinstance(problem, LinkError):
        return "link"
    if isinstance(problem, OSError):
        return "disk"
    return "vehicle"


@dataclass
class Outcome:
    """How `fly` ended, said once everything it started has shut down: 0 with the session, or
    an exit code and its one-line message."""

    code: int
    message: str = ""
    run_dir: Path | None = None
    session: Session | None = None
    kind: str | None = None  # failure_kind of what ended it; None when it flew to its end


def fly(args: argparse.Namespace) -> int:
    signals = Signals()
    progress = Progress("quiet" if args.quiet else "json" if args.json else "auto")
    try:
        outcome = _fly(args, progress, signals)
    except Interrupted as interrupt:  # before there was a vehicle to tell anything
        signals.hold()
        outcome = Outcome(interrupt.exit_code, "interrupted before a vehicle answered; nothing was commanded",
                          kind="interrupted")
    if outcome.code:
        return _failed(args, outcome)
    run_dir = outcome.run_dir
    rerun = _report_later(run_dir)
    if signals.received is not None:  # while the link and the bundled SITL shut down
        return _failed(args, Outcome(signals.exit_code, f"interrupted after the last flight; {rerun}", run_dir,
                                     outcome.session, "interrupted"))
    if not args.no_report:
        try:
            with signals.interruptible():
                report_dir = write_report(run_dir)
            progress.message(f"report: {report_dir / 'report.md'}")
        except ReportError as problem:
            print(f"ilc-companion fly: no report: {one_line(str(problem))}", file=sys.stderr)
        except Interrupted as interrupt:
            return _failed(args, Outcome(interrupt.exit_code, f"interrupted while writing the report; {rerun}",
                                         run_dir, outcome.session, "interrupted"))
    try:
        _report(outcome.session, run_dir, args)
    except BrokenPipeError:
        raise  # the reader left: cli.main ends quietly
    except OSError as problem:  # stdout is a full disk, a closed file: the run itself is safe
        print(f"ilc-companion fly: cannot print the result ({problem.strerror or problem}); it is in "
              f"{run_dir / 'summary.json'}", file=sys.stderr)
        return 1
    return 0


class _Listener(Progress):
    """Progress that prints nothing and hands each flight's figures to `on_iteration`."""

    def __init__(self, on_iteration):
        super().__init__("quiet")
        self.on_iteration = on_iteration

    def __call__(self, info: dict) -> None:
        if info.get("phase") == "iteration":
            self.on_iteration(info)


def fly_quietly(argv: list[str], on_iteration=lambda info: None) -> Outcome:
    """`fly ARGV` as a program runs it (a sweep's trial): the same checks, plants, session and
    files as the command line; nothing printed, each flight's figures to `on_iteration`; how it
    ended as an Outcome (an interrupt's code is 128 + its signal, the vehicle told to hold first)."""
    from .cli import build_parser

    try:
        args = build_parser(sitl_arguments=False).parse_args(["fly", *argv])
    except SystemExit:
        return Outcome(2, f"not a fly command line: {' '.join(argv)}", kind="input")
    signals = Signals()
    try:
        return _fly(args, _Listener(on_iteration), signals)
    except Interrupted as interrupt:  # before there was a vehicle to tell anything
        signals.hold()
        return Outcome(interrupt.exit_code, "interrupted before a vehicle answered; nothing was commanded",
                       kind="interrupted")


def _report_later(run_dir: Path) -> str:
    return f"the run is complete in {run_dir}: write its report with 'ilc-companion report {run_dir}'"


def _fly(args: argparse.Namespace, progress: Progress, signals: Signals) -> Outcome:
    """Fly the session; once it is over, whatever the reason, signals are held while the link and
    the bundled SITL shut down (the ExitStack)."""
    try:
        if args.resume and not _is_file(Path(args.resume) / "summary.json"):
            raise UsageError(f"--resume {args.resume}: not a run directory (no summary.json there); give the "
                             f"folder 'fly' printed")
        mission = _mission_to_fly(args)
        _check_fly_arguments(args)
        # Read and judged before the vehicle is asked anything: a table that cannot fly starts nothing.
        first_table = given_table(Path(args.table), mission) if args.table else None
        signing_key = load_signing_key(args.signing_key) if args.signing_key else None
        bundled = args.connect is None
        connection = Connection("udpin", "127.0.0.1", 0) if bundled else parse_connection(args.connect)
        if bundled and args.backend != "pymavlink":
            # MAVSDK listens on its own port; the SITL is pointed at it.
            connection = Connection("udpin", "127.0.0.1", _free_udp_port())
    except BadInput as problem:
        return Outcome(problem.exit_code, str(problem), kind="input")
    with contextlib.ExitStack() as stack:
        try:
            live = None
            if args.live is not None:
                try:
                    live = LiveView(*parse_address(args.live))
                except BadInput as problem:
                    return Outcome(problem.exit_code, str(problem), kind="input")
                stack.callback(live.close)
                progress.message(f"live on {live.address} (Foxglove: Open connection, Foxglove WebSocket)")
            return _fly_session(args, progress, signals, stack, mission, connection, signing_key, first_table, live)
        finally:
            signals.hold()  # before the stack shuts the link and the bundled SITL down


def _fly_session(args, progress, signals, stack, mission, connection, signing_key, first_table=None,
                live=None) -> Outcome:
    iterations = mission.learning.iterations if args.iterations is None else args.iterations
    run_dir = plant = session = first = None  # first: the record this fly's first flight will be
    if args.resume:  # owned and read before anything starts: another fly may be flying it
        run = RunDirectory(Path(args.resume))
        run_dir = run.path
        try:
            stack.enter_context(run.lock())
            session = Session.resume(run, mission, args.iterations)
        except RunDirectoryBusy as problem:
            return Outcome(1, str(problem), run_dir, kind="input")
        except (SessionError, RunDirectoryError) as problem:  # damaged, or its next table unsafe: bad input
            return Outcome(2, f"{problem} (run kept in {run_dir})", run_dir, kind="input")
    try:
        try:
            if args.plant == "in-process":
                plant, vehicle, seeds = _in_process_plant(args, mission)
                progress.message(f"in-process SITL ({args.wind}, seed {args.seed}): no MAVLink, no wall clock")
            else:
                plant, vehicle, seeds = _mavlink_plant(args, mission, stack, connection, signing_key, progress)
                plant.live = live
            if args.resume:
                session.vehicle, session.seeds = vehicle, seeds  # what flies from here: each flight keeps its own
                progress.message(f"resuming {run_dir} after {len(session.records)} flights")
            else:
                run = RunDirectory.create(Path(args.out), mission, run_tags(args))
                run_dir = run.path
                stack.enter_context(run.lock())
                progress.message(f"run directory {run_dir}")
                session = Session(mission, run, iterations, seeds=seeds, vehicle=vehicle, first_table=first_table,
                                  table_from=str(Path(args.table).resolve()) if args.table else None)
                if args.table:
                    progress.message(f"flying {args.table} first, instead of the reference")
            if not session.records and first_table is None:  # the prediction is the reference's, not a table's
                _warn_if_first_flight_breaks(mission, plant, args, progress)
            first = len(session.records)
            session.fly(plant, live.watching(progress) if live else progress)
        finally:
            signals.hold()
    except (CompanionError, OSError) as problem:  # OSError: a full disk, a folder that cannot be written
        if failure_kind(problem) in ("guard", "vehicle") and session is not None:  # it stopped, the link lives
            _fetch_vehicle_log(args, plant, session, first, progress, signals)
        bundled = args.connect is None
        then = f"; {plant.left_vehicle}" if plant and plant.left_vehicle and not bundled else ""
        code = problem.exit_code if isinstance(problem, CompanionError) else 1
        # A run that flew reports what flew until it stopped (an abort's recording included).
        kept = f" (run kept in {run_dir}; 'ilc-companion report {run_dir}' shows what flew)" if run_dir else ""
        return Outcome(code, f"{problem}{then}{kept}", run_dir,
                       session, failure_kind(problem))
    except KeyboardInterrupt as interrupt:
        code = getattr(interrupt, "exit_code", 130)
        if session is not None and session.flown_to_its_end:  # while it landed, or just after
            what = f"; {plant.left_vehicle}" if plant.left_vehicle else ""
            return Outcome(code, f"interrupted after the last flight{what}; {_report_later(run_dir)}", run_dir,
                           session, "interrupted")
        if plant and plant.left_vehicle:
            what = plant.left_vehicle
        elif isinstance(plant, Flight) and plant.link.status.armed:
            what = "the vehicle is armed and was told nothing: watch it"
        else:
            what = "the vehicle was not armed, so nothing was commanded"
        return Outcome(code, f"interrupted; {what}" + (f"; resume with --resume {run_dir}" if run_dir else ""),
                       run_dir, session, "interrupted")
    _fetch_vehicle_log(args, plant, session, first, progress, signals)
    return Outcome(0, run_dir=run_dir, session=session)


def run_tags(args: argparse.Namespace) -> tuple[str, ...]:
    """What this fly's command line changed of the mission and the bundled SITL, for the run's name
    (its mission and law name it first: run_directory.run_name): g0.5 (--gain), KEY+VALUE of each
    --set (weight0.1 for learning.options.weight=0.1; g for learning.gain), table-NAME (--table),
    wind-PROFILE and s+SEED (the SITL's, when it flies and they are not the defaults)."""
    tags = []
    if args.gain is not None:
        tags.append(f"g{args.gain}")
    for text in args.set:
        key, _, value = text.partition("=")
        last = key.strip().split(".")[-1]
        tags.append(("g" if last == "gain" else last) + value.strip().strip("[]"))
    if getattr(args, "table", None):
        tags.append(f"table-{Path(args.table).stem}")
    if args.connect is None:  # the bundled SITL flies (its process, or in-process): its disturbances
        if args.wind != "lab":
            tags.append(f"wind-{args.wind}")
        if args.seed:
            tags.append(f"s{args.seed}")
    return tuple(tags)


def _fetch_vehicle_log(args, plant, session: Session, first: int, progress, signals: Signals) -> None:
    """--fetch-ulog: the vehicle's own log of the flights this fly flew (from record `first` on),
    into the run directory, and named in their summary entries. It never changes how the run
    ended: what went wrong is one warning line, and a Ctrl-C stops only the download."""
    flown = session.records[first:] if first is not None else []
    if not args.fetch_ulog or not isinstance(plant, Flight) or not flown:
        return
    if plant.link.status.armed:
        _warn("--fetch-ulog: the vehicle is still armed, so its log is not closed; download it with a ground "
              "station once it has landed")
        return
    name = f"flight_{flown[0].index:03d}" + (f"-{flown[-1].index:03d}" if len(flown) > 1 else "")
    flights = session.run.path / "flights"
    progress.message("downloading the vehicle's log")
    try:
        with signals.interruptible():
            log = plant.link.download_newest_log(lambda suffix: unused_path(flights / f"{name}{suffix}"), args.timeout)
    except NoVehicleLogs as problem:
        _warn(f"--fetch-ulog: {problem}; the run is complete without it")
        return
    except (LinkError, OSError) as problem:
        _warn(f"--fetch-ulog: the vehicle's log was not downloaded ({problem}); the run is complete without it")
        return
    except Interrupted:
        _warn("--fetch-ulog: interrupted: the vehicle's log was not downloaded (nothing of it was written)")
        return
    relative = session.run.relative(log.path)
    try:
        session.attach_vehicle_log(relative, first)
    except OSError as problem:  # summary.json could not be rewritten (a full disk): the log is there all the same
        _warn(f"--fetch-ulog: the vehicle's log is {log.path}, but summary.json could not name it "
              f"({problem.strerror or problem})")
        return
    progress.message(f"vehicle log {relative}: {log.size / 1e6:.1f} MB in {log.seconds:.1f} s "
                     f"({log.requests} request{'s' if log.requests > 1 else ''})")


def _warn(text: str) -> None:
    print(f"ilc-companion fly: warning: {one_line(text)}", file=sys.stderr)


def _mavlink_plant(args, mission, stack, connection, signing_key, progress):
    """(Flight over a connected link, vehicle facts, seeds); the bundled SITL's process started first
    unless --connect. The vehicle first: one that never answers or reports no position, or that
    this backend cannot fly, leaves no run directory behind."""
    bundled = args.connect is None
    # With its own SITL and pymavlink, the vehicle's time moves only as the companion grants it.
    exact = args.backend == "pymavlink" and (bundled or args.exact_lockstep)
    speed = args.speed or ("max" if exact else MAVSDK_SITL_SPEED)
    link = open_link(connection, args.backend, signing_key, exact_lockstep=exact)
    stack.callback(link.close)
    seeds = {}
    vehicle = {"connect": "bundled SITL" if bundled else args.connect, "backend": args.backend,
               "signed": signing_key is not None}
    if bundled:
        port = link.local_port() if connection.port == 0 else connection.port
        lockstep = "exact" if exact else "off"  # MAVSDK keeps its own time: no lockstep through it
        # In exact lockstep the vehicle waits for the companion, which keeps the stream alive on the
        # vehicle's clock: the failsafe keeps a real vehicle's 1 s.
        loss = 1.0 if exact else offboard_loss_timeout(speed)
        stack.enter_context(SitlChildProcess(port, speed, args.wind, args.seed, signing_key=signing_key,
                                             lockstep=lockstep, params={"COM_OF_LOSS_T": loss},
                                             on_stop=progress.message, gcs_port=args.gcs_port,
                                             ahead=args.sitl_ahead))
        seeds = {"sitl_noise": args.seed}
        vehicle.update({"sitl_speed": speed, "sitl_wind": args.wind, "sitl_lockstep": lockstep,
                        "sitl_COM_OF_LOSS_T": loss})
        progress.message(f"bundled SITL started ({args.wind}, seed {args.seed}, "
                         + ("exact lockstep" if exact else "free-running") + f", speed {speed}"
                         + (f"; ground station: udpin:0.0.0.0:{args.gcs_port}" if args.gcs_port else "") + ")")
    progress.message("connecting" if bundled else f"waiting for the vehicle on {connection}")
    link.connect(args.timeout)
    link.wait_position(args.timeout)  # a vehicle that cannot tell where it is leaves no run directory
    return Flight(link, mission, progress, connect_timeout=args.timeout), vehicle, seeds


def _warn_if_first_flight_breaks(mission: Mission, plant, args, progress: Progress) -> None:
    """Before take-off: say so if the first flight is predicted to break its tracking-error limit on
    this vehicle's class (the bundled SITL's Mambo, or the autopilot it turned out to be)."""
    if args.plant == "in-process" or args.connect is None:
        name = "mambo"
    else:
        name = plant.link.status.autopilot  # px4 | ardupilot | unknown: a vehicle of no known class
    vehicle = feasibility.VEHICLE_CLASSES.get(name)
    why = vehicle and feasibility.warning(mission, feasibility.predict_first_flight(mission, vehicle))
    if why:
        progress.message(f"warning: {why}; flying it anyway: the limit stops it if so")


def _in_process_plant(args, mission):
    """(the bundled SITL stepped in this process, vehicle facts, seeds)."""
    try:
        module = importlib.import_module("sitl.plant")
    except ImportError as problem:
        missing = extras.missing_extra(problem)
        if missing is not None:
            raise missing from None
        if isinstance(problem, ModuleNotFoundError) and (problem.name or "").split(".")[0] == "sitl":
            raise SitlChildUsageError("--plant in-process: the bundled SITL is not installed with this copy of "
                                         "ilc-companion") from None
        raise
    plant = module.InProcessPlant(mission, args.wind, args.seed)  # BadInput for a --wind it has not
    return plant, {"plant": "in-process SITL", "sitl_wind": args.wind}, {"sitl_noise": args.seed}


def _report(session: Session, run_dir: Path, args) -> None:
    if args.json:  # what a script acts on: the best table, the floor, why it stopped, what learned
        best = session.loop.best_iteration
        print(json.dumps({"run_dir": str(run_dir), "iterations": session.results,
                          "stop_reason": session.stop_reason, "stop": session.stop.kind.value if session.stop else None,
                          "best_iteration": session.records[best].index if best is not None else None,
                          "best_table": session.records[best].table if best is not None else None,
                          "noise_floor": session.noise_floor, **session.learned_by}))
        return
    for entry in session.results:
        print(f"iteration {entry['index']}: MSE {format_mse(entry['mse'])} m^2")
    if session.noise_floor:
        print(f"noise floor {format_floor(session.noise_floor)} (what no table removes on this vehicle)")
    print(f"stopped by {session.stop_reason}")
    print(f"run directory: {run_dir}")


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def add_sweep_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", metavar="SPEC.yaml", help="the sweep: base mission, plant and axes (docs/sweeps.md)")
    parser.add_argument("--out", metavar="DIR", help="the sweep's folder (default sweeps/SPEC-NAME); running the "
                                                     "same command again flies only the trials not finished")
    parser.add_argument("--dry-run", action="store_true", help="print the trials and their fly command lines, fly "
                                                                "nothing")
    parser.add_argument("--address", metavar="HOST:PORT",
                        help="run the trials on this Ray cluster ('ray start --head' prints it; 'auto': the one this "
                             "machine belongs to); default: a Ray started for the sweep on this machine")
    parser.add_argument("--workers", type=int, metavar="N",
                        help="trials at once on this machine (default: one per CPU); not with --address")


def sweep(args: argparse.Namespace) -> int:
    from .sweep import results, runner, spec as specs

    signals = Signals()
    spec = out = plan = None
    try:
        spec = specs.load_spec(args.spec)
        if args.workers is not None and (not 1 <= args.workers <= 1024 or args.address):
            raise UsageError(f"--workers {args.workers}: give 1 to 1024, and only without --address")
        out = Path(args.out or Path("sweeps") / spec.source.stem)
        _check_output_folder(out)
        out = out.resolve()  # trials run in other working folders (Ray Tune's): one absolute path for all
        plan = runner.planned(spec, out)
        if args.dry_run:
            _print_plan(spec, plan, out)
            return 0
        if args.address:
            runner.check_address(args.address)
        out.mkdir(parents=True, exist_ok=True)
        _keep_spec(out, spec.text)
        rows = runner.run_sweep(spec, out, args.address, args.workers, runner.print_line)
        if signals.received is not None:  # Ray Tune ends a search on a signal: its finished trials come back
            raise KeyboardInterrupt
    except BadInput as problem:
        print(f"ilc-companion sweep: {one_line(str(problem))}", file=sys.stderr)
        return problem.exit_code
    except (CompanionError, OSError) as problem:
        print(f"ilc-companion sweep: {one_line(str(problem))}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # Ctrl-C, SIGTERM (Ray may hand it on as a plain KeyboardInterrupt)
        signals.hold()
        code = signals.exit_code if signals.received is not None else 130
        if plan is None:  # before any trial was planned: nothing flew
            print("ilc-companion sweep: interrupted before any trial flew", file=sys.stderr)
            return code
        if spec.search == "tune":
            from .sweep.tune import finished_rows

            done = finished_rows(out)
            said = f"{len(done)} configurations flew to their end, kept in {out} (a search starts anew)"
        else:
            done = [row for _, _, row in runner.planned(spec, out) if row]
            said = f"{len(done)} of {len(plan)} trials finished, kept in {out}: run the same command to fly the rest"
        if done:
            results.write_results(spec, done, out)
        print(f"ilc-companion sweep: interrupted; {said}", file=sys.stderr)
        return code
    signals.hold()
    written = results.write_results(spec, rows, out)
    best = results.configurations(spec, rows)
    if best and results.figure(spec, best[0][1][0]) is not None:
        print(f"best: {results.said(best[0][0])}")
    for path in written:
        print(path)
    if rows and all(row.get("error") for row in rows):
        print(f"ilc-companion sweep: every trial failed (the first: {one_line(rows[0]['error'])}); see "
              f"{out / 'sweep.md'}", file=sys.stderr)
        return 1
    return 0


def _print_plan(spec, plan, out: Path) -> None:
    from .sweep import spec as specs

    if spec.search == "tune":
        print(f"Ray Tune: {spec.samples} configurations of " + ", ".join(
            f"{a.name} {'log-' if a.log else ''}uniform {a.low:g}..{a.high:g}" if a.is_range else
            f"{a.name} one of {list(a.values)}" for a in spec.axes) + f", scheduler {spec.scheduler}, into {out}")
        return
    for name, trial, row in plan:
        argv = specs.fly_arguments(spec, trial, out / "trials" / name / "runs")
        line = shlex.join(["ilc-companion", "fly", *argv])
        print(f"{name} ({'finished' if row else 'to fly'}): {json.dumps(trial)}\n  {line}")
    print(f"{len(plan)} trials, {sum(row is None for _, _, row in plan)} to fly, into {out}")


def _keep_spec(out: Path, text: str) -> None:
    """The spec as flown, in the sweep's folder; one it held before, if other, is kept beside it."""
    kept = out / "sweep.yaml"
    if kept.is_file() and kept.read_text(encoding="utf-8", errors="replace") != text:
        kept.rename(unused_path(out / "sweep.previous.yaml"))
    atomic_write(kept, text)


def report(args: argparse.Namespace) -> int:
    """One run's report, or several runs compared."""
    out = Path(args.out) if args.out else None
    try:
        if len(args.run_dirs) == 1:
            written = write_report(Path(args.run_dirs[0]), parse_iterations(args.iterations), out) / "report.md"
        elif args.iterations is not None:
            raise ReportError("--iterations chooses the figures of one run's report; a comparison shows every "
                              "iteration of each run: leave it out, or report one run")
        else:
            written = write_comparison([Path(r) for r in args.run_dirs], out) / "comparison.md"
    except ReportError as problem:
        print(f"ilc-companion report: {one_line(str(problem))}", file=sys.stderr)
        return 2
    print(written)
    return 0


def missions(args: argparse.Namespace) -> int:
    rows = []
    for name, path in sorted(bundled_missions().items()):
        try:
            m = load_mission(str(path))
        except MissionError as problem:
            rows.append((name, f"BROKEN: {one_line(str(problem))}"))
            continue
        words = " ".join(m.description.split())
        first = words.split(". ")[0].rstrip(".")  # the first sentence, never cut inside a word
        rows.append((name, f"{len(m.rows)} rows", f"{m.duration:.1f} s", f"{m.timing.waypoint_rate:g} wp/s",
                     m.learning.law, first if len(first) <= 90 else first[:first.rfind(" ", 0, 88)] + " ..."))
    widths = [max(len(row[i]) for row in rows if len(row) > 2) for i in range(5)]
    for row in rows:
        if len(row) == 2:
            print(f"{row[0]:{widths[0]}}  {row[1]}")
            continue
        cells = [row[0].ljust(widths[0]), row[1].rjust(widths[1]), row[2].rjust(widths[2]), row[3].rjust(widths[3]),
                 row[4].ljust(widths[4]), row[5]]
        print("  ".join(cells))
    return 0


def check(args: argparse.Namespace) -> int:
    if args.fields:
        print("\n".join(fields_table()))
        return 0
    try:
        if args.mission is None:
            raise UsageError("give a mission name, or path to a YAML file or a CSV path (or --fields for what one "
                             "may hold)")
        mission = _mission_to_fly(args)
    except (MissionError, UsageError) as problem:
        print(f"ilc-companion check: {one_line(str(problem))}", file=sys.stderr)
        return 2
    summary = mission.summary()
    classes = [feasibility.VEHICLE_CLASSES[args.vehicle]] if args.vehicle else feasibility.VEHICLE_CLASSES.values()
    predictions = [feasibility.predict_first_flight(mission, vehicle) for vehicle in classes]
    if args.json:
        print(json.dumps({**summary, "first_flight": [p.to_json() for p in predictions]}))
    else:
        for key, value in summary.items():
            print(f"{key:14s} {value}")
        for p in predictions:
            print(f"{'first_flight':14s} {p.line()}")
    for p in predictions:
        if p.breaks:
            print(f"ilc-companion check: warning: {feasibility.warning(mission, p)}", file=sys.stderr)
    return 0
