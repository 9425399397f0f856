"""Command line of ilc-companion."""

from __future__ import annotations

import argparse
import sys

from . import __version__


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ilc-companion",
        description="Iterative Learning Control for quadrotors whose autopilot is closed: fly a repeated "
                    "mission over MAVLink and rewrite its waypoint table between flights.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    from sitl import runner

    sitl_parser = commands.add_parser(
        "sitl", help="run the bundled simulated quadrotor (PX4- or ArduPilot-style MAVLink)",
        description="Run the bundled SITL quadrotor: Parrot-Mambo physics, the seed paper's closed "
                    "cascaded autopilot, and a PX4-style MAVLink 2 endpoint.")
    runner.add_arguments(sitl_parser)
    sitl_parser.set_defaults(handler=runner.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "handler", None):
        parser.print_help()
        return 2
    try:
        return args.handler(args)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
