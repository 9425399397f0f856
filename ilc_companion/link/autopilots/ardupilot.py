"""ArduCopter: custom_mode is the copter mode number; GUIDED flies the setpoint stream and the
take-off, and telemetry comes only when asked for."""

from __future__ import annotations

from typing import Sequence

from ..mavlink2 import mavutil
from . import CUSTOM_MODE, AutopilotProfile, mavlink, whole_number

_MODES = {number: name.lower() for number, name in mavutil.mode_mapping_acm.items()}
_NUMBERS = {name: number for number, name in _MODES.items()}
# EKF_STATUS_REPORT flags it needs for GUIDED flight: attitude, horizontal velocity, relative and
# absolute horizontal position, absolute vertical position.
EKF_POSITION_FLAGS = (mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_POS_HORIZ_REL
                      | mavlink.EKF_POS_HORIZ_ABS | mavlink.EKF_POS_VERT_ABS)


class ArduCopter(AutopilotProfile):
    name = "ardupilot"
    log_suffix = ".bin"  # dataflash: what MAVExplorer and mavlogdump read
    autopilots = (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,)
    companion_mode = "guided"
    takeoff_mode = "guided"  # NAV_TAKEOFF is taken in GUIDED, which the vehicle stays in
    takeoff_altitude_amsl = False
    # ArduCopter has no separate offboard and take-off modes; it holds in BRAKE, holds position
    # in LOITER, and its manual mode is STABILIZE.
    own_names = {"offboard": "guided", "takeoff": "guided", "hold": "brake", "position": "loiter",
                 "manual": "stabilize"}
    # Whether its EKF can fly GUIDED yet; and what GUIDED tracks (it echoes the target only when
    # asked, with a type_mask of what it uses): a feed-forward it ignores is said so.
    extra_telemetry_hz = {"EKF_STATUS_REPORT": 2.0, "POSITION_TARGET_LOCAL_NED": 5.0}
    # Its legacy stream groups that carry the same messages: POSITION (LOCAL_POSITION_NED,
    # GLOBAL_POSITION_INT), EXTRA1 (ATTITUDE), EXTENDED_STATUS (SYS_STATUS, EXTENDED_SYS_STATE),
    # EXTRA3 (EKF_STATUS_REPORT). It streams nothing on a port until asked.
    stream_groups = {mavlink.MAV_DATA_STREAM_POSITION: 50, mavlink.MAV_DATA_STREAM_EXTRA1: 50,
                     mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: 2, mavlink.MAV_DATA_STREAM_EXTRA3: 2}

    def mode_name(self, custom_mode: int) -> str:
        return _MODES.get(custom_mode, f"copter-{custom_mode}")

    def custom_mode(self, wanted: str) -> int:
        return _NUMBERS[self.reported_mode(wanted)]

    def set_mode_params(self, wanted: str) -> tuple[float, float, float]:
        return CUSTOM_MODE, self.custom_mode(wanted), 0

    def mode_from_set_mode(self, params: Sequence[float]) -> str | None:
        base_mode, number = whole_number(params[0]), whole_number(params[1])
        if base_mode is None or number is None or not base_mode & CUSTOM_MODE:
            return None
        return _MODES.get(number)

    def takeoff_params(self, altitude: float, ground_amsl: float | None) -> tuple[float, ...]:
        return 0, 0, 0, 0, 0, 0, altitude  # param7 above home

    def mode_before_arming(self, mode: str) -> str | None:
        return None if mode == self.takeoff_mode else self.takeoff_mode  # it arms for a GUIDED take-off in GUIDED

    def why_no_position(self, heard: dict[str, float], ekf_flags: int | None, refused: dict[str, bool]) -> str:
        if ekf_flags is not None and ekf_flags & EKF_POSITION_FLAGS != EKF_POSITION_FLAGS:
            return (f"its EKF has no position yet (EKF_STATUS_REPORT flags 0x{ekf_flags:04x}): wait for GPS lock "
                    f"and the EKF origin, or check its position sources (EK3_SRC1_*)")
        if heard.get("ATTITUDE") or heard.get("GLOBAL_POSITION_INT"):
            return ("it sends other telemetry but no local position: its EKF origin is not set (GPS lock, "
                    "or set one from the ground station)")
        return ("it sends no telemetry although asked (SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM): set the "
                "stream rates of the port the companion is on, e.g. MAV1_POSITION and MAV1_EXTRA1 to 50 "
                "(SR1_POSITION/SR1_EXTRA1 before ArduPilot 4.7)")


PROFILE = ArduCopter()
