"""`ilc-companion sitl`: run the simulated vehicle behind its MAVLink endpoint until stopped."""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import sys
import time
from pathlib import Path

from ilc_companion.errors import BadInput
from ilc_companion.link.signing import load_signing_key
from ilc_companion.progress import one_line
from ilc_companion.sitl_child import ARGUMENTS_ON_STDIN

from .clock import Pacer, parse_speed
from .commander import FlightMode
from .lockstep import ExactLockstep, Lockstep
from .personality import PERSONALITIES
from .profiles import PROFILES
from .signing import SigningState

API_REMOTE_BASE = 14540  # PX4 SITL: the offboard/API link sends to 14540 + instance
API_LOCAL_BASE = 14580
GCS_REMOTE = 14550  # the ground-station link sends to 14550, where QGroundControl listens
GCS_LOCAL_BASE = 18570
PARENT_CHECK_PERIOD = 0.2  # wall s between checks that the starting program still runs (--exit-with-parent)
STAND_WAIT = 0.05  # wall s a lockstep stand waits for input at a time: how soon a stop is noticed


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.set_defaults(started_by=None)  # the pid that started a SITL started ahead (_started_ahead)
    parser.add_argument("--speed", default="1", metavar="F|max",
                        help="simulated seconds per wall second, or 'max' for as fast as the CPU allows (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the non-repeatable disturbances (default 0)")
    parser.add_argument("--wind", default="lab", choices=sorted(PROFILES),
                        help="disturbance profile (default lab; see README)")
    parser.add_argument("--instance", type=int, default=0, metavar="N",
                        help="shift all ports by N so several vehicles can run side by side (default 0)")
    parser.add_argument("--autopilot", default="px4", choices=tuple(PERSONALITIES),
                        help="MAVLink personality: PX4 modes/offboard or ArduCopter modes/GUIDED (default px4)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S simulated seconds (default: run until Ctrl-C)")
    parser.add_argument("--api-port", type=int, default=None, metavar="PORT",
                        help="where the API link sends (default 14540 + N)")
    parser.add_argument("--gcs-port", type=int, default=None, metavar="PORT",
                        help="where the ground-station link sends (default 14550; 0 disables the link)")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="start with a writable parameter changed, e.g. MIS_TAKEOFF_ALT=1.5 (repeatable)")
    parser.add_argument("--truth-log", metavar="CSV", help="write the simulator's ground truth here at 50 Hz")
    parser.add_argument("--setpoint-log", metavar="CSV",
                        help="write every accepted setpoint here with the simulated time it arrived")
    parser.add_argument("--signing-key", metavar="file:PATH|env:NAME",
                        help="require MAVLink 2 signing with this key: unsigned packets are dropped "
                             "(except RADIO_STATUS) and everything sent is signed")
    parser.add_argument("--signing-state", metavar="PATH",
                        help="where the vehicle keeps its signing timestamps across restarts, so a packet "
                             "captured before a restart is refused after it (default: KEY.timestamps.json next "
                             "to a key file; for env: keys ~/.local/state/ilc-companion/)")
    parser.add_argument("--lockstep", action="store_true",
                        help="hold simulated time for a streaming companion that fell behind (see sitl/lockstep.py)")
    parser.add_argument("--exact-lockstep", action="store_true",
                        help="advance simulated time only as far as the companion grants "
                             "(ilc_companion/link/lockstep.py): what `fly` uses with its own SITL, the same run "
                             "every time; --speed then only caps the pace, for watching")
    parser.add_argument("--lockstep-companion", metavar="HOST:PORT|any",
                        help="with --exact-lockstep: only the companion at this address may grant time (default: "
                             "where the API link sends, --api-port); 'any': the first peer whose grant it takes. "
                             "Its system and component ids are pinned at its first grant")
    parser.add_argument("--exit-with-parent", action="store_true",
                        help="stop when the process that started it is gone (for programs that start the SITL)")
    parser.add_argument("--ready-json", action="store_true",
                        help="print the start line as JSON (for programs that start the SITL)")


def _save_signing_state(state: SigningState, endpoint) -> None:
    try:
        state.save(*endpoint.signing_timestamps())
    except OSError as problem:  # the folder went away mid-run: fly on, but say so
        print(f"ilc-companion sitl: cannot save the signing state in {state.path} ({problem})", file=sys.stderr)


def _check_writable(option: str, path: str) -> None:
    """A log the SITL cannot create is bad input, said before anything starts."""
    try:
        with open(path, "a", encoding="utf-8"):
            pass
    except OSError as problem:
        raise ValueError(f"{option} {path}: cannot write it ({problem.strerror or problem}); "
                         f"give a path in a folder that exists and is writable") from None


def _parse_params(items: list[str]) -> dict[str, float]:
    overrides = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            overrides[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--param {item!r}: write NAME=VALUE with a number, e.g. MIS_TAKEOFF_ALT=1.5") from None
    return overrides


def _lockstep_companion(text: str | None, api_peer: tuple[str, int]) -> tuple[str, int] | None:
    """The address the exact lockstep takes grants from, as recvfrom() reports it (numeric): by
    default where the API link sends; None for 'any'."""
    if text is None:
        return socket.gethostbyname(api_peer[0]), api_peer[1]
    if text == "any":
        return None
    host, sep, port = text.rpartition(":")
    try:
        if not sep or not port.isdigit() or not 0 < int(port) <= 65535:
            raise ValueError
        return socket.gethostbyname(host), int(port)
    except (ValueError, OSError):
        raise ValueError(f"--lockstep-companion {text!r}: write HOST:PORT (e.g. 127.0.0.1:14540) or any") from None


STREAMED_MODES = (FlightMode.OFFBOARD, FlightMode.GUIDED)


def main(args: argparse.Namespace) -> int:
    # Imported here: they load numba, which `ilc-companion fly` and `--help` need not pay for.
    from .endpoint_streams import GCS_STREAM_INTERVALS_US
    from .mavlink_endpoint import LinkSpec, MavlinkEndpoint
    from .simulator import Simulator
    from .truth_log import SetpointLog, TruthLog

    try:
        speed = parse_speed(args.speed)
        if args.lockstep and args.exact_lockstep:
            raise ValueError("--lockstep and --exact-lockstep: choose one (exact is what fly uses)")
        if args.lockstep_companion and not args.exact_lockstep:
            raise ValueError("--lockstep-companion is for --exact-lockstep only")
        overrides = _parse_params(args.param)
        signing_key = load_signing_key(args.signing_key) if args.signing_key else None
        signing_state = None
        if signing_key is not None:
            signing_state = (SigningState(Path(args.signing_state)) if args.signing_state
                             else SigningState.beside(args.signing_key, signing_key))
            signing_before = signing_state.load()
            try:
                signing_state.save(*signing_before)
            except OSError as problem:
                why = problem.strerror or problem
                raise ValueError(f"cannot keep the signing state in {signing_state.path} ({why}); give "
                                 f"--signing-state PATH in a writable folder") from None
        if args.instance < 0 or args.instance > 100:
            raise ValueError(f"--instance {args.instance} is outside 0..100")
        if args.duration is not None and not (math.isfinite(args.duration) and 0 < args.duration <= 1e9):
            raise ValueError(f"--duration {args.duration:g}: give a positive number of simulated seconds (at most 1e9)")
        for option, port in (("--api-port", args.api_port), ("--gcs-port", args.gcs_port)):
            if port is not None and not 0 <= port <= 65535:
                raise ValueError(f"{option} {port} is outside 0..65535")
        api_peer = ("127.0.0.1", args.api_port if args.api_port is not None else API_REMOTE_BASE + args.instance)
        companion = _lockstep_companion(args.lockstep_companion, api_peer) if args.exact_lockstep else None
        if args.seed < 0:
            raise ValueError(f"--seed {args.seed} is negative: give 0 or a positive whole number")
        for option, path in (("--truth-log", args.truth_log), ("--setpoint-log", args.setpoint_log)):
            if path is not None:
                _check_writable(option, path)
    except (ValueError, BadInput) as problem:  # its own checks; the signing key's, shared with the companion
        print(f"ilc-companion sitl: {one_line(str(problem))}", file=sys.stderr)
        return 2
    Simulator.warm_up()
    try:
        personality = PERSONALITIES[args.autopilot]
        sim = Simulator(profile=args.wind, seed=args.seed, personality=args.autopilot,
                        parameter_overrides=overrides,
                        estimator_convergence_time=personality.estimator_convergence_time,
                        preflight_time=personality.preflight_time)
    except ValueError as problem:
        print(f"ilc-companion sitl: {one_line(str(problem))}", file=sys.stderr)
        return 2
    n = args.instance
    api_port = args.api_port if args.api_port is not None else API_REMOTE_BASE + n
    gcs_port = args.gcs_port if args.gcs_port is not None else GCS_REMOTE
    links = [LinkSpec("api", ("127.0.0.1", API_LOCAL_BASE + n if args.api_port is None else 0),
                      ("127.0.0.1", api_port))]
    if gcs_port:
        links.append(LinkSpec("gcs", ("127.0.0.1", GCS_LOCAL_BASE + n if args.gcs_port is None else 0),
                              ("127.0.0.1", gcs_port), GCS_STREAM_INTERVALS_US))
    try:
        endpoint = MavlinkEndpoint(sim, links, signing_key=signing_key)
    except OSError as problem:
        print(f"ilc-companion sitl: cannot open the MAVLink ports ({problem}); "
              f"another SITL may be running: use --instance N", file=sys.stderr)
        return 2
    if signing_state:
        endpoint.restore_signing_timestamps(*signing_before)
    truth = TruthLog(args.truth_log) if args.truth_log else None
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    ports = endpoint.bound_ports()
    _announce(args, speed, api_port, gcs_port, ports)
    # In lockstep a pause of the whole machine (a VM's host pausing it) pauses both ends: simulated
    # time slips with it, so the vehicle does not fly on while its companion cannot.
    pacer = Pacer(speed, max_lag=0.01 if args.lockstep else 0.5)
    setpoints = SetpointLog(args.setpoint_log, sim, clock=lambda: pacer.vehicle_time(sim.time, sim.dt)) \
        if args.setpoint_log else None
    sockets = endpoint.sockets()
    lockstep = Lockstep(speed=speed or 1.0) if args.lockstep else None
    exact = ExactLockstep(endpoint, sim, companion) if args.exact_lockstep else None
    if exact:
        endpoint.transmit()  # the first heartbeat tells the companion where the vehicle is
    if lockstep:
        endpoint.setpoint_stamp_listener = lambda stamp_ms: lockstep.setpoint(stamp_ms, sim.time)
    end_us = None if args.duration is None else int(args.duration * 1e6)
    wall_start = time.monotonic()
    # A parent killed with SIGKILL cannot stop its child: the child notices it was orphaned.
    parent = (args.started_by or os.getppid()) if args.exit_with_parent else None
    parent_checked = signing_saved = wall_start
    try:
        while not stop and (end_us is None or sim.time_us < end_us):
            wall = time.monotonic()
            if parent is not None and wall - parent_checked > PARENT_CHECK_PERIOD:
                parent_checked = wall
                if os.getppid() != parent:
                    print("ilc-companion sitl: the program that started it is gone; stopping", file=sys.stderr)
                    break
            if signing_state and wall - signing_saved > SigningState.SAVE_PERIOD:
                signing_saved = wall
                _save_signing_state(signing_state, endpoint)
            if exact and not exact.released:
                if not exact.may_step(sim.time_us):
                    exact.stand(sim.time_us, STAND_WAIT)
                    pacer.restart(sim.time)  # stood for the companion: no sprint to catch up
                    continue
                # To the granted tick in one go (at most MAX_GRANT_AHEAD_MS): nothing is read on the way.
                # The loop every tick of a flight goes through, twenty grants a vehicle second: lean.
                until_us = exact.granted_us if end_us is None else min(exact.granted_us, end_us)
                capped = pacer.speed is not None
                while sim.time_us < until_us and not stop:
                    sim.step()
                    if truth:
                        truth.record(sim)
                    if capped:
                        pacer.wait(sim.time, [], None)  # a pace cap only: input waits for the next stand
                    endpoint.transmit()
                continue
            sim.step()
            if truth:
                truth.record(sim)
            # Input is handled as it arrives; the tick's telemetry leaves once its time has come.
            pacer.wait(sim.time, sockets, endpoint.receive)
            endpoint.service()
            # Held before the next tick would carry the vehicle past the lead, not after it did.
            if lockstep and lockstep.wait(sim.time + sim.dt, sim.commander.mode in STREAMED_MODES, sockets,
                                          endpoint.service):
                pacer.restart(sim.time)  # held for the companion: no sprint to catch up
    finally:
        if signing_state:
            _save_signing_state(signing_state, endpoint)
        endpoint.close()
        for log in (truth, setpoints):
            if log:
                log.close()
    wall = time.monotonic() - wall_start
    held = f"; held {lockstep.holds} times, {lockstep.held_wall:.1f} s, for the companion" if lockstep else ""
    if exact:
        released = exact.released_seconds()
        held = (f"; exact lockstep: stood {exact.waits} times, {exact.waited_wall:.2f} s wall waiting for the "
                f"companion, {wall - exact.waited_wall - released:.2f} s stepping"
                + (f", {released:.2f} s running on its own once released" if released else "")
                + (f"; refused {exact.refused} lockstep messages not from its companion" if exact.refused else ""))
    print(f"SITL stopped at {sim.time:.1f} s simulated after {wall:.1f} s wall "
          f"({sim.time / max(wall, 1e-9):.1f}x real time){held}", file=sys.stderr, flush=True)
    return 0


def _announce(args, speed, api_port, gcs_port, ports) -> None:
    info = {
        "autopilot": args.autopilot,
        "instance": args.instance,
        "speed": "max" if speed is None else speed,
        "wind": args.wind,
        "seed": args.seed,
        "signing": bool(args.signing_key),
        "api_port": api_port,
        "gcs_port": gcs_port or None,
        "bound": ports,
        "pymavlink": f"udpin:0.0.0.0:{api_port}",
        "mavsdk": f"udpin://0.0.0.0:{api_port}",
    }
    if args.ready_json:
        print(json.dumps(info), flush=True)
        return
    pace = "as fast as possible" if speed is None else f"{speed:g}x real time"
    print(f"ilc-companion SITL ({args.autopilot}, wind {args.wind}, seed {args.seed}, {pace}) ready.\n"
          f"  API link: sends to 127.0.0.1:{api_port}; connect with pymavlink "
          f"'{info['pymavlink']}' or MAVSDK '{info['mavsdk']}'", flush=True)
    if gcs_port:
        print(f"  Ground-station link: sends to 127.0.0.1:{gcs_port} (QGroundControl and MAVProxy "
              f"'--master=udpin:0.0.0.0:{gcs_port}' listen there)", flush=True)
    print("  Ctrl-C stops it.", flush=True)


def standalone() -> int:
    parser = argparse.ArgumentParser(prog="python -m sitl", description=__doc__)
    add_arguments(parser)
    if sys.argv[1:] == [ARGUMENTS_ON_STDIN]:
        return _started_ahead(parser)
    return main(parser.parse_args())


def _started_ahead(parser: argparse.ArgumentParser) -> int:
    """Started by a companion before it knew the arguments (ilc_companion/sitl_child.py): load and
    compile everything now, beside the companion's own start, then take them from stdin as one JSON
    line, {"argv": [...], "environment": {...}} (the environment a signing key comes in). No line
    (stdin closed): nobody needs this vehicle, and it stops."""
    from .simulator import Simulator

    started_by = os.getppid()  # before the warm-up: a starter killed during it leaves its line behind
    Simulator.warm_up()
    line = sys.stdin.readline()
    if not line.strip():
        return 0
    request = json.loads(line)
    os.environ.update(request.get("environment", {}))
    args = parser.parse_args(request["argv"])
    args.started_by = started_by
    return main(args)
