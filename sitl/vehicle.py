"""Vehicle description: airframe and closed-autopilot gains, loaded from a YAML parameter file."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import yaml

DEFAULT_VEHICLE_FILE = Path(__file__).with_name("mambo.yaml")


@dataclass(frozen=True)
class Airframe:
    mass: float
    inertia: tuple[float, float, float]
    rotor_distance: float
    thrust_coefficient: float
    torque_coefficient: float
    max_rotor_speed: float
    min_rotor_speed: float
    motor_time_constant: float
    rotor_positions: tuple[tuple[float, float], ...]
    rotor_spin: tuple[int, int, int, int]
    drag_linear: float
    drag_quadratic: float
    rotational_drag: float

    @property
    def moment_arm(self) -> float:
        """Distance of each rotor from the body x and y axes (X configuration)."""
        return self.rotor_distance * math.sqrt(2.0) / 2.0

    def rotor_xy(self) -> np.ndarray:
        """Rotor hub positions in the body frame, shape (4, 2), metres."""
        return np.asarray(self.rotor_positions, dtype=float) * self.moment_arm


@dataclass(frozen=True)
class AutopilotGains:
    rate: float
    position_p: float
    position_d: float
    roll_p: float
    pitch_p: float
    roll_i: float
    pitch_i: float
    roll_d: float
    pitch_d: float
    yaw_p: float
    yaw_d: float
    altitude_p: float
    altitude_i: float
    altitude_d: float
    max_tilt: float
    attitude_integral_limit: float
    altitude_integral_limit: float
    min_thrust_fraction: float


@dataclass(frozen=True)
class Vehicle:
    airframe: Airframe
    autopilot: AutopilotGains
    gravity: float
    physics_rate: float

    @property
    def weight(self) -> float:
        return self.airframe.mass * self.gravity

    @property
    def hover_rotor_speed(self) -> float:
        """Rotor speed at which the four rotors together carry the weight, rad/s."""
        return math.sqrt(self.weight / (4.0 * self.airframe.thrust_coefficient))


class VehicleFileError(ValueError):
    """The vehicle parameter file is missing a key, has an unknown one, or a bad value."""


def _build(cls, section: dict, where: str):
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(section) - names)
    missing = sorted(names - set(section))
    if unknown or missing:
        raise VehicleFileError(f"{where}: unknown keys {unknown}, missing keys {missing}")
    values = {}
    for f in fields(cls):
        value = section[f.name]
        if isinstance(value, list):
            value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        values[f.name] = value
    return cls(**values)


def load_vehicle(path: str | Path | None = None) -> Vehicle:
    path = Path(path) if path else DEFAULT_VEHICLE_FILE
    with open(path, encoding="utf-8") as handle:
        raw = yaml.safe_load(handle)
    try:
        vehicle = Vehicle(
            airframe=_build(Airframe, raw["airframe"], f"{path}: airframe"),
            autopilot=_build(AutopilotGains, raw["autopilot"], f"{path}: autopilot"),
            gravity=float(raw["gravity"]),
            physics_rate=float(raw["physics_rate"]),
        )
    except KeyError as missing:
        raise VehicleFileError(f"{path}: missing section {missing}") from None
    if vehicle.physics_rate < 1000 or vehicle.physics_rate % vehicle.autopilot.rate:
        raise VehicleFileError(f"{path}: physics_rate must be >= 1000 Hz and a multiple of the autopilot rate")
    return vehicle
