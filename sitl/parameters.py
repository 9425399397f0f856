"""The SITL's parameter table: what the MAVLink parameter protocol lists, reads and sets.

Commander and mission parameters are writable; the autopilot's gains are published read-only,
because this autopilot is closed: a ground station may read them, nobody may change them.
"""

from __future__ import annotations

from dataclasses import dataclass

from .vehicle import Vehicle

REAL32 = 9  # MAV_PARAM_TYPE_REAL32
INT32 = 6  # MAV_PARAM_TYPE_INT32


@dataclass
class Parameter:
    name: str
    value: float
    param_type: int
    writable: bool
    minimum: float
    maximum: float
    description: str


class ParameterError(ValueError):
    pass


# name, default, type, minimum, maximum, description
_COMMANDER_PARAMETERS = (
    ("MIS_TAKEOFF_ALT", 1.0, REAL32, 0.2, 10.0, "take-off altitude above home when NAV_TAKEOFF gives none, m"),
    ("MPC_TKO_SPEED", 0.5, REAL32, 0.1, 2.0, "climb speed during take-off, m/s"),
    ("MPC_LAND_SPEED", 0.4, REAL32, 0.1, 1.5, "descent speed when landing, m/s"),
    ("MPC_XY_CRUISE", 0.8, REAL32, 0.1, 3.0, "horizontal speed of return-to-launch, m/s"),
    ("RTL_RETURN_ALT", 1.0, REAL32, 0.3, 10.0, "minimum altitude above home while returning, m"),
    ("COM_OF_LOSS_T", 1.0, REAL32, 0.1, 60.0, "offboard setpoints older than this are lost, s"),
    ("COM_FAIL_ACT_T", 5.0, REAL32, 0.0, 25.0, "hold this long after a failsafe before its action, s"),
    ("COM_OBL_RC_ACT", 4, INT32, 3, 5, "offboard-loss action after the hold: 3 return, 4 land, 5 hold"),
    ("COM_DISARM_LAND", 2.0, REAL32, -1.0, 20.0, "disarm this long after landing (negative: never), s"),
    ("COM_DISARM_PRFLT", 10.0, REAL32, -1.0, 60.0, "disarm if armed this long without taking off, s"),
    ("SYS_AUTOSTART", 4901, INT32, 0, 9999999, "airframe id (read-only here)"),
)

_READ_ONLY_INTEGERS = {"SYS_AUTOSTART"}


def _gain_parameters(vehicle: Vehicle):
    g = vehicle.autopilot
    yield "AP_RATE_HZ", g.rate, "autopilot loop rate, Hz"
    yield "AP_POS_P", g.position_p, "position error to tilt, rad/m"
    yield "AP_POS_D", g.position_d, "body velocity to tilt, rad/(m/s)"
    yield "AP_ROLL_P", g.roll_p, "roll error to torque, N m/rad"
    yield "AP_ROLL_I", g.roll_i, "roll error integral to torque, N m/(rad s)"
    yield "AP_ROLL_D", g.roll_d, "roll rate to torque, N m/(rad/s)"
    yield "AP_PITCH_P", g.pitch_p, "pitch error to torque, N m/rad"
    yield "AP_PITCH_I", g.pitch_i, "pitch error integral to torque, N m/(rad s)"
    yield "AP_PITCH_D", g.pitch_d, "pitch rate to torque, N m/(rad/s)"
    yield "AP_YAW_P", g.yaw_p, "yaw error to torque, N m/rad"
    yield "AP_YAW_D", g.yaw_d, "yaw rate to torque, N m/(rad/s)"
    yield "AP_ALT_P", g.altitude_p, "altitude error to thrust, N/m"
    yield "AP_ALT_I", g.altitude_i, "altitude error integral to thrust, N/(m s)"
    yield "AP_ALT_D", g.altitude_d, "vertical speed to thrust, N/(m/s)"
    yield "AP_MAX_TILT", g.max_tilt, "tilt command limit, rad"


class ParameterStore:
    """Ordered parameter table with MAVLink-style access by name or index."""

    def __init__(self, vehicle: Vehicle, overrides: dict[str, float] | None = None):
        self._items: list[Parameter] = []
        for name, default, ptype, lo, hi, text in _COMMANDER_PARAMETERS:
            self._items.append(Parameter(name, float(default), ptype, name not in _READ_ONLY_INTEGERS, lo, hi, text))
        for name, value, text in _gain_parameters(vehicle):
            self._items.append(Parameter(name, float(value), REAL32, False, value, value, text + " (read-only)"))
        self._by_name = {p.name: p for p in self._items}
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self):
        return iter(self._items)

    def index_of(self, name: str) -> int:
        return self._items.index(self._by_name[name])

    def by_index(self, index: int) -> Parameter:
        if not 0 <= index < len(self._items):
            raise ParameterError(f"no parameter with index {index}")
        return self._items[index]

    def by_name(self, name: str) -> Parameter:
        try:
            return self._by_name[name]
        except KeyError:
            raise ParameterError(f"no parameter named {name!r}") from None

    def __getitem__(self, name: str) -> float:
        return self.by_name(name).value

    def set(self, name: str, value: float) -> Parameter:
        """Set a writable parameter; raises ParameterError (and changes nothing) otherwise."""
        param = self.by_name(name)
        if not param.writable:
            raise ParameterError(f"{name} is read-only: the autopilot is closed")
        value = float(value)
        if value != value or not param.minimum <= value <= param.maximum:
            raise ParameterError(f"{name}={value} is outside [{param.minimum}, {param.maximum}]")
        if param.param_type == INT32:
            value = float(round(value))
        param.value = value
        return param
