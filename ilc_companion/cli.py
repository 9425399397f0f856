"""Command line of ilc-companion."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from . import __version__, extras
from .sitl_child import SitlStartedAhead


def _bundled_sitl():
    """The bundled SITL's command line, if this copy has it: the companion never depends on it."""
    try:
        return importlib.import_module("sitl.runner")
    except ModuleNotFoundError:
        return None


def _no_sitl(args: argparse.Namespace) -> int:
    print("ilc-companion sitl: the bundled SITL is not installed with this copy of ilc-companion", file=sys.stderr)
    return 2


def build_parser(sitl_arguments: bool = True) -> argparse.ArgumentParser:
    """The whole command line. Without `sitl_arguments` the `sitl` command is listed but its
    arguments are not declared: they come from the bundled SITL, whose import (its physics, numba)
    costs every other command most of a second."""
    from . import commands

    parser = argparse.ArgumentParser(
        prog="ilc-companion",
        description="Iterative Learning Control for quadrotors whose autopilot is closed: fly a repeated "
                    "mission over MAVLink and rewrite its waypoint table between flights.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    fly = sub.add_parser("fly", help="fly a mission repeatedly, learning between flights",
                         description="Fly a mission over MAVLink (the bundled SITL unless --connect is given), "
                                     "record every flight, and rewrite the waypoint table between flights.")
    commands.add_fly_arguments(fly)
    fly.set_defaults(handler=commands.fly, sitl_ahead=None)

    report = sub.add_parser(
        "report", help="write plots and a Markdown report of a run directory, or compare runs",
        description="One run: figures of every iteration (MSE and its x, y, z terms with the noise floor, top view, "
                    "tracking error over time, per-axis position and row error, the learned correction u_k - r, "
                    "yaw where the mission turns), report.md and iterations.csv, into RUN_DIR/report/; a flight "
                    "that did not finish (an abort) is drawn from its recording. Several runs: their MSE curves "
                    "overlaid and a table side by side, into --out.")
    report.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    report.add_argument("--iterations", metavar="LIST",
                        help="the flights a run's figures draw: 0,3,5 or 0-2,5 (default: all of them)")
    report.add_argument("--out", metavar="DIR",
                        help="where to write: one run's report (default RUN_DIR/report), or several runs' "
                             "comparison (default beside the first run, comparison-RUN1-vs-RUN2)")
    report.set_defaults(handler=commands.report)

    sweep = sub.add_parser("sweep", help="fly many learning sessions (laws, gains, seeds, winds, ...) as Ray tasks",
                           description="Fly every trial of a sweep spec as one learning session, as 'fly' flies it, "
                                       "on this machine or a Ray cluster; results.csv and sweep.md in its folder.")
    commands.add_sweep_arguments(sweep)
    sweep.set_defaults(handler=commands.sweep)

    listing = sub.add_parser("missions", help="list the bundled missions")
    listing.set_defaults(handler=commands.missions)

    check = sub.add_parser("check", help="validate a mission file and print its summary")
    commands.add_check_arguments(check)
    check.set_defaults(handler=commands.check)

    sitl = sub.add_parser(
        "sitl", help="run the bundled simulated quadrotor (PX4- or ArduPilot-style MAVLink)",
        description="Run the bundled SITL quadrotor: Parrot-Mambo physics, the seed paper's closed "
                    "cascaded autopilot, and a PX4-style MAVLink 2 endpoint.")
    runner = _bundled_sitl() if sitl_arguments else None
    if runner is not None:
        runner.add_arguments(sitl)
        sitl.set_defaults(handler=runner.main)
    else:
        sitl.set_defaults(handler=_no_sitl)
    return parser


def _may_start_the_bundled_sitl(argv: list[str]) -> bool:
    """Whether this is a `fly` that may start the bundled SITL, guessed from its words before the
    parser is built: it only decides whether the SITL starts ahead (a wrong guess costs time, not
    a different flight)."""
    return argv[:1] == ["fly"] and not any(word in ("-h", "--help") or word.startswith(("--connect", "--plant"))
                                           for word in argv[1:])


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # The SITL's own start (numba's kernels above all) runs beside the companion's imports, on the
    # other core, instead of after them.
    ahead = SitlStartedAhead.if_installed() if _may_start_the_bundled_sitl(argv) else None
    try:
        return _run(argv, ahead)
    finally:
        if ahead is not None:
            ahead.close()


def _run(argv: list[str], ahead: SitlStartedAhead | None) -> int:
    parser = build_parser(sitl_arguments="sitl" in argv)
    args = parser.parse_args(argv)
    if not getattr(args, "handler", None):
        parser.print_help()
        return 2
    if ahead is not None:
        if args.command == "fly" and args.connect is None and args.plant == "mavlink":
            args.sitl_ahead = ahead
        else:  # the guess was wrong (an abbreviated --connect): not kept idle through a whole session
            ahead.close()
    try:
        return args.handler(args)
    except KeyboardInterrupt as interrupt:
        return getattr(interrupt, "exit_code", 130)
    except ImportError as problem:  # an extra this copy was installed without, or one that fails to import
        missing = extras.missing_extra(problem)
        if missing is None:
            raise
        print(f"ilc-companion {args.command}: {missing}", file=sys.stderr)
        return missing.exit_code
    except BrokenPipeError:  # `ilc-companion report RUN | head -1`: the reader left, as with any tool
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 141


if __name__ == "__main__":
    sys.exit(main())
