"""Autopilot profiles: what differs between PX4, ArduCopter and the rest on the wire.

An `AutopilotProfile` is chosen once per link, from the `autopilot` field of the first autopilot HEARTBEAT
(`for_autopilot`), and from then on the link asks it instead of branching on names: how a
HEARTBEAT's custom_mode reads as a mode name, which MAV_CMD_DO_SET_MODE parameters enter a mode,
what name the vehicle will report once it is in it (ArduCopter's hold is BRAKE), which mode flies
the setpoint stream (PX4 offboard, ArduCopter GUIDED), how a take-off is commanded, and which
telemetry must be asked for. The bundled SITL uses the same objects to speak as the autopilot it
pretends to be (HEARTBEAT custom_mode, DO_SET_MODE decoding), so the two cannot drift apart.

Mode names are the companion's lower-case vocabulary. A *wanted* mode is a generic name the rest of
the companion asks for: "offboard" or "guided" (the companion's mode, see `companion_mode`),
"hold", "position", "land", "rtl", "takeoff", "manual". A *reported* mode is the autopilot's own
name for it, what `mode_name` reads from its heartbeat: the same words on PX4, ArduCopter's own
on ArduPilot ("brake", "loiter", "stabilize").

Adding an autopilot profile takes one new file and one registration line:

1. `ilc_companion/link/autopilots/<name>.py`: a subclass of `AutopilotProfile` that sets `name` (what
   `VehicleStatus.autopilot` will say), `autopilots` (the MAV_AUTOPILOT values that select it),
   `companion_mode`, `takeoff_mode` and `own_names` (wanted -> its own names), and implements
   `mode_name`, `custom_mode`, `set_mode_params`, `mode_from_set_mode` and `takeoff_params`;
   override the other methods where it differs from the defaults. The module ends with
   `PROFILE = <TheClass>()`.
2. Add the module's name to `REGISTERED` below.

`tests/test_autopilot_profiles.py` checks every registered autopilot profile: each mode it can enter round-trips
through DO_SET_MODE and HEARTBEAT encoding, and no two claim the same MAV_AUTOPILOT value.
"""

from __future__ import annotations

import importlib
import math
from typing import Sequence

from ..mavlink2 import mavlink

CUSTOM_MODE = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

# The autopilot profile modules of this package, in the order they are tried: one line per autopilot profile.
REGISTERED = ("px4", "ardupilot")


def whole_number(value: float) -> int | None:
    """A MAVLink float parameter that must be a whole number; None if it is not (NaN, inf, 2.5)."""
    if not math.isfinite(value) or value != int(value):
        return None
    return int(value)


class AutopilotProfile:
    """One autopilot's MAVLink conventions. Stateless: one instance serves every link."""

    name = "unknown"  # VehicleStatus.autopilot
    autopilots: tuple[int, ...] = ()  # MAV_AUTOPILOT values of the heartbeats it reads
    companion_mode = "offboard"  # the mode that flies the companion's setpoint stream
    takeoff_mode = "takeoff"  # the mode the autopilot's own take-off climbs in
    takeoff_altitude_amsl = True  # MAV_CMD_NAV_TAKEOFF param7: above mean sea level, or above home
    own_names: dict[str, str] = {}  # wanted mode -> the autopilot's own name, where they differ
    extra_telemetry_hz: dict[str, float] = {}  # messages it must be asked for besides the companion's own
    # REQUEST_DATA_STREAM groups (MAV_DATA_STREAM -> Hz) for firmware that ignores
    # SET_MESSAGE_INTERVAL; empty: that message is never sent.
    stream_groups: dict[int, int] = {}
    log_suffix = ".log"  # of the flight logs it sends over MAVLink (LOG_DATA)

    def mode_name(self, custom_mode: int) -> str:
        """The mode a HEARTBEAT's custom_mode says the vehicle is in (a made-up name if unknown)."""
        raise NotImplementedError

    def reported_mode(self, wanted: str) -> str:
        """The name the vehicle will report once it is in the `wanted` mode."""
        return self.own_names.get(wanted, wanted)

    def custom_mode(self, wanted: str) -> int:
        """The HEARTBEAT custom_mode of a vehicle in the `wanted` mode; KeyError if it has no such mode."""
        raise NotImplementedError

    def set_mode_params(self, wanted: str) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE param1..3 that enter `wanted`; KeyError if the autopilot has no such mode."""
        raise NotImplementedError

    def mode_from_set_mode(self, params: Sequence[float]) -> str | None:
        """The vehicle's side of `set_mode_params`: the own name of the mode DO_SET_MODE param1..3
        ask for, or None if they name none of its modes (or are not whole numbers)."""
        raise NotImplementedError

    def takeoff_params(self, altitude: float, ground_amsl: float | None) -> tuple[float, ...]:
        """MAV_CMD_NAV_TAKEOFF param1..7 for a climb to `altitude` m above the ground the vehicle
        stands on, whose height above mean sea level is `ground_amsl` (None: not known yet)."""
        raise NotImplementedError

    def mode_before_arming(self, mode: str) -> str | None:
        """The mode to enter before arming a vehicle now in `mode`, or None to arm where it is."""
        return None

    def why_no_position(self, heard: dict[str, float], ekf_flags: int | None, refused: dict[str, bool]) -> str:
        """Why a vehicle that was asked for LOCAL_POSITION_NED sends none, said as a fix: `heard`
        maps the message types that came to when, `ekf_flags` are its last EKF_STATUS_REPORT's,
        `refused` names the messages whose SET_MESSAGE_INTERVAL it refused."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"<{type(self).__name__} autopilot profile {self.name!r}>"


def _load(module: str) -> AutopilotProfile:
    return importlib.import_module(f"{__name__}.{module}").PROFILE


PROFILES: dict[str, AutopilotProfile] = {profile.name: profile for profile in map(_load, REGISTERED)}


def for_autopilot(autopilot: int) -> AutopilotProfile:
    """The autopilot profile of a HEARTBEAT's `autopilot` field; `UNKNOWN` if no registered one claims it."""
    for autopilot_profile in PROFILES.values():
        if autopilot in autopilot_profile.autopilots:
            return autopilot_profile
    return UNKNOWN


def named(name: str) -> AutopilotProfile:
    """A registered autopilot profile by its name ("px4", "ardupilot")."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown autopilot profile {name!r}; choose one of {', '.join(PROFILES)}") from None


# An autopilot no autopilot profile claims: its modes are only numbers, and it is commanded the PX4 way.
from .unknown import PROFILE as UNKNOWN  # noqa: E402 - it subclasses an autopilot profile, which needs AutopilotProfile above
