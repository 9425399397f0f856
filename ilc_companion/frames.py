"""The two frames a mission may be written in, and every conversion between them.

The autopilots speak NED (x north, y east, z down, yaw clockwise from north); a mission may be
written in ENU (x east, y north, z up, yaw anticlockwise from east), and Foxglove draws ENU/FLU.
Everything between the link and the files converts here, so a frame bug has one place to live.
Rows are (x, y, z, yaw in radians); positions are (x, y, z); every function takes one or many.
"""

from __future__ import annotations

import math

import numpy as np

FRAMES = ("enu", "ned")


def wrap_angle(angle):
    """An angle (radians) in [-pi, pi): a yaw of 1e300 degrees is still an angle."""
    return (np.asarray(angle, dtype=float) + np.pi) % (2 * np.pi) - np.pi


def angle_difference(a, b):
    """a - b as the shorter turn, in (-pi, pi]: a heading error, whichever way the angles wrap."""
    return -wrap_angle(np.asarray(b, dtype=float) - np.asarray(a, dtype=float))


def interpolate_angle(times, at_times, angles):
    """Angles (radians) sampled at `at_times`, interpolated at `times` along the unwrapped signal
    (a heading through +-pi turns the short way), wrapped to [-pi, pi)."""
    return wrap_angle(np.interp(times, at_times, np.unwrap(np.asarray(angles, dtype=float))))


def swap_positions(positions: np.ndarray) -> np.ndarray:
    """ENU positions to NED, or NED to ENU (the swap is its own inverse)."""
    positions = np.asarray(positions, dtype=float)
    return np.stack([positions[..., 1], positions[..., 0], -positions[..., 2]], axis=-1)


def yaw_swap(yaw):
    """ENU yaw to NED yaw, or back: pi/2 - yaw, wrapped."""
    return wrap_angle(np.pi / 2 - np.asarray(yaw, dtype=float))


def to_ned(rows: np.ndarray, frame: str) -> np.ndarray:
    """Mission-frame rows (x, y, z, yaw) to NED."""
    rows = np.asarray(rows, dtype=float)
    if frame == "ned":
        ned = rows.copy()
        ned[:, 3] = wrap_angle(ned[:, 3])
        return ned
    return np.c_[swap_positions(rows[:, :3]), yaw_swap(rows[:, 3])]


def from_ned(rows_ned: np.ndarray, frame: str) -> np.ndarray:
    """NED rows to the mission frame (the inverse of to_ned, up to the yaw wrap)."""
    return to_ned(rows_ned, frame)


def yaw_from_ned(yaw_ned, frame: str):
    """NED yaws (one or many) in the mission frame, wrapped."""
    return wrap_angle(yaw_ned) if frame == "ned" else yaw_swap(yaw_ned)


def positions_from_ned(ned: np.ndarray, frame: str) -> np.ndarray:
    """(N, 3) NED positions or differences to the mission frame."""
    ned = np.asarray(ned, dtype=float)
    return ned.copy() if frame == "ned" else swap_positions(ned)


def box_to_ned(low, high, frame: str) -> tuple[np.ndarray, np.ndarray]:
    """A box (its low and high corner in the mission frame) as NED low and high corners."""
    low, high = np.array(low, dtype=float), np.array(high, dtype=float)
    if frame == "ned":
        return low, high
    corners = swap_positions(np.array([low, high]))
    return corners.min(axis=0), corners.max(axis=0)


# The three below run for every report a recording keeps (thousands a flight): plain floats, no arrays.
def enu_point(position_ned) -> dict:
    """A NED position as the {x, y, z} ENU point Foxglove draws (the swap above, for one point)."""
    north, east, down = position_ned
    return {"x": float(east), "y": float(north), "z": -float(down)}


def enu_yaw_quaternion(yaw_ned: float) -> dict:
    """A NED yaw as the ENU orientation quaternion of a level body."""
    yaw = math.pi / 2 - float(yaw_ned)
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def enu_attitude_quaternion(roll: float, pitch: float, yaw: float) -> dict:
    """NED/FRD Euler angles to the ENU/FLU orientation quaternion Foxglove expects."""
    # ENU/FLU: roll about forward unchanged, pitch and the yaw direction flip.
    r, p, y = float(roll) / 2, -float(pitch) / 2, (math.pi / 2 - float(yaw)) / 2
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return {"x": sr * cp * cy - cr * sp * sy, "y": cr * sp * cy + sr * cp * sy,
            "z": cr * cp * sy - sr * sp * cy, "w": cr * cp * cy + sr * sp * sy}


def enu_to_frame(point_enu, frame: str) -> tuple[float, float, float]:
    """An ENU point read back from a recording, in the mission frame."""
    x, y, z = (float(v) for v in point_enu)
    return (x, y, z) if frame == "enu" else tuple(float(v) for v in swap_positions((x, y, z)))


def yaw_from_enu_quaternion(orientation: dict, frame: str) -> float:
    """The heading (radians, mission frame) of an ENU/FLU orientation quaternion read back from a
    recording (enu_attitude_quaternion's inverse, for the yaw alone)."""
    x, y, z, w = (float(orientation[k]) for k in "xyzw")
    yaw_enu = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return float(wrap_angle(yaw_enu)) if frame == "enu" else float(yaw_swap(yaw_enu))
