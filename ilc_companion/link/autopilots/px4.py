"""PX4: custom_mode is main mode << 16 | sub mode << 24; offboard flies the setpoint stream."""

from __future__ import annotations

import math
from typing import Sequence

from ..mavlink2 import mavutil
from . import CUSTOM_MODE, AutopilotProfile, mavlink, whole_number

_AUTO = mavutil.PX4_CUSTOM_MAIN_MODE_AUTO
# pymavlink's names for PX4's modes (px4_map), where the companion says it otherwise.
_RENAMED = {"LOITER": "hold", "POSCTL": "position", "ALTCTL": "altitude"}
# (main mode, sub mode) -> name; sub modes only count in AUTO. pymavlink's table has no AUTO_READY.
_MODES = {(main, sub): _RENAMED.get(name, name.lower()) for name, (_, main, sub) in mavutil.px4_map.items()}
_MODES[(_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_READY)] = "ready"
_NUMBERS = {name: numbers for numbers, name in _MODES.items()}


def _numbers(custom_mode: int) -> tuple[int, int]:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    return main, sub if main == _AUTO else 0


class PX4(AutopilotProfile):
    name = "px4"
    log_suffix = ".ulg"  # ULog: what pyulog and PX4 Flight Review read
    autopilots = (mavlink.MAV_AUTOPILOT_PX4,)
    companion_mode = "offboard"
    takeoff_mode = "takeoff"  # AUTO_TAKEOFF, which ends in Hold
    takeoff_altitude_amsl = True
    own_names = {"guided": "offboard"}  # ArduPilot's word for what PX4 calls offboard

    def mode_name(self, custom_mode: int) -> str:
        main, sub = _numbers(custom_mode)
        name = _MODES.get((main, sub))
        if name is None:
            return f"auto-{sub}" if main == _AUTO else f"px4-{main}"
        return name

    def custom_mode(self, wanted: str) -> int:
        main, sub = _NUMBERS[self.reported_mode(wanted)]
        return main << 16 | sub << 24

    def set_mode_params(self, wanted: str) -> tuple[float, float, float]:
        main, sub = _NUMBERS[self.reported_mode(wanted)]
        return CUSTOM_MODE, main, sub

    def mode_from_set_mode(self, params: Sequence[float]) -> str | None:
        base_mode, main = whole_number(params[0]), whole_number(params[1])
        if base_mode is None or main is None or not base_mode & CUSTOM_MODE:
            return None
        if main != _AUTO:
            return _MODES.get((main, 0))
        sub = whole_number(params[2])
        return None if sub is None else _MODES.get((main, sub))

    def takeoff_params(self, altitude: float, ground_amsl: float | None) -> tuple[float, ...]:
        # param7 is an altitude above mean sea level: above where the vehicle stands, or NaN (PX4
        # then climbs to its MIS_TAKEOFF_ALT); NaN yaw and position keep the current ones.
        amsl = ground_amsl + altitude if ground_amsl is not None else math.nan
        return -1, 0, 0, math.nan, math.nan, math.nan, amsl

    def mode_before_arming(self, mode: str) -> str | None:
        # PX4 goes back to the mode it landed from (offboard, after the last session) and will not
        # arm there without a setpoint stream: "temporarily rejected" for ever.
        return "hold" if mode == self.companion_mode else None

    def why_no_position(self, heard: dict[str, float], ekf_flags: int | None, refused: dict[str, bool]) -> str:
        if heard.get("ATTITUDE"):
            return "the vehicle's estimator has no position yet (GPS/optical flow/motion capture?)"
        if refused.get("LOCAL_POSITION_NED"):
            return ("the vehicle refused to stream it (MAV_CMD_SET_MESSAGE_INTERVAL): on PX4 check this link's "
                    "MAVLink mode (MAV_n_MODE Onboard) and rate (MAV_n_RATE)")
        return ("the vehicle sends no telemetry although asked (MAV_CMD_SET_MESSAGE_INTERVAL): check its MAVLink "
                "stream settings for this link (PX4: MAV_n_MODE, MAV_n_RATE) and the link's bandwidth")


PROFILE = PX4()
