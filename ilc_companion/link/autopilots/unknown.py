"""An autopilot no registered autopilot profile claims (MAV_AUTOPILOT_GENERIC, or one the companion does not
know): its modes are only numbers, and it is commanded the PX4 way, the MAVLink common set's
nearest reading. A vehicle is taken for one until its first heartbeat."""

from __future__ import annotations

from .px4 import PX4


class Unknown(PX4):
    name = "unknown"
    log_suffix = ".log"
    autopilots = ()

    def mode_name(self, custom_mode: int) -> str:
        return f"custom-{custom_mode}"


PROFILE = Unknown()
