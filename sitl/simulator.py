"""One simulated vehicle: physics, disturbances, estimator, closed autopilot and commander,
stepped together at the autopilot rate by one clock. This is the whole vehicle below MAVLink.
"""

from __future__ import annotations

import math

from .commander import Commander, MotorState
from .controller import Autopilot
from .disturbances import Disturbances
from .profiles import Profile, get_profile
from .estimator import Estimator
from .parameters import ParameterStore
from .physics import Physics
from .vehicle import Vehicle, load_vehicle

# Geodetic position of the local NED origin (a lab on the UFMG campus, Belo Horizonte).
ORIGIN_LAT_DEG = -19.8695
ORIGIN_LON_DEG = -43.9640
ORIGIN_ALT_M = 852.0
_EARTH_RADIUS = 6378137.0


class Battery:
    """A 1S LiPo (Mambo: 660 mAh) drained by the rotors' power; enough for telemetry realism."""

    capacity_mah = 660.0
    cells = 1

    def __init__(self):
        self.used_mah = 0.0
        self.current = 0.0

    def update(self, rotor_power_w: float, dt: float) -> None:
        self.current = 0.15 + rotor_power_w / 3.7
        self.used_mah += self.current * dt / 3.6

    @property
    def remaining(self) -> float:
        return max(0.0, 1.0 - self.used_mah / self.capacity_mah)

    @property
    def voltage(self) -> float:
        return 3.5 + 0.7 * self.remaining - 0.05 * self.current


class Simulator:
    """Advance with step(); read the vehicle through `estimate`, `commander`, `battery`, `time_us`."""

    def __init__(self, vehicle: Vehicle | None = None, profile: str | Profile = "lab", seed: int = 0,
                 personality: str = "px4", parameter_overrides: dict | None = None,
                 estimator_convergence_time: float = 1.0, preflight_time: float = 0.0):
        self.vehicle = vehicle or load_vehicle()
        self.profile = profile if isinstance(profile, Profile) else get_profile(profile)
        self.seed = seed
        self.personality = personality
        self.rate = self.vehicle.autopilot.rate
        self.dt = 1.0 / self.rate
        self._period_us = int(round(1e6 / self.rate))
        self.time_us = 0
        self.parameters = ParameterStore(self.vehicle, parameter_overrides)
        self.physics = Physics(self.vehicle)
        self.disturbances = Disturbances(self.profile, seed, self.dt)
        self.estimator = Estimator(estimator_convergence_time)
        self.autopilot = Autopilot(self.vehicle)
        self.commander = Commander(self.parameters, personality, preflight_time)
        self.battery = Battery()
        self.motor_state = MotorState.OFF
        self.setpoint = None
        self.estimate = self.estimator.update(0.0, self.physics, self.disturbances)

    _warm = False  # this process compiled its kernels

    @classmethod
    def warm_up(cls) -> None:
        """Compile every kernel now, by flying a throwaway vehicle briefly (once a process).

        numba compiles (or loads from its cache) on first use; without this the first take-off
        would stall the simulated vehicle for a second while its controller compiles."""
        if cls._warm:
            return
        scratch = Simulator(profile="calm")
        for _ in range(int(1.2 * scratch.rate)):
            scratch.step()
        scratch.commander.request_arm(True)
        scratch.commander.request_takeoff(1.0)
        for _ in range(10):
            scratch.step()
        cls._warm = True

    @property
    def time(self) -> float:
        return self.time_us * 1e-6

    def step(self) -> None:
        """One autopilot period (5 ms at 200 Hz): sense, decide, control, then move."""
        now = self.time
        physics = self.physics
        self.disturbances.update(physics.position)
        estimate = self.estimator.update(now, physics, self.disturbances)
        self.setpoint, self.motor_state = self.commander.tick(now, estimate, physics.on_ground)
        if self.motor_state is MotorState.FLY:
            setpoint = self.setpoint
            command = self.autopilot.fly(estimate.position, estimate.velocity, estimate.euler, estimate.body_rates,
                                         setpoint.position, setpoint.yaw, setpoint.velocity, setpoint.acceleration,
                                         setpoint.yaw_rate)
        elif self.motor_state is MotorState.IDLE:
            command = self.autopilot.idle()
        else:
            command = self.autopilot.stop()
        physics.step(command, self.disturbances.wind, self.dt)
        self.battery.update(self._rotor_power(), self.dt)
        self.time_us += self._period_us

    def _rotor_power(self) -> float:
        """Aerodynamic power of the rotors, W (torque times speed, over a motor efficiency of 0.5)."""
        w = self.physics.rotor_speeds
        return 2.0 * self.vehicle.airframe.torque_coefficient * float(w @ (w * w))

    def local_to_global(self, ned) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m AMSL) of a local NED position (flat-earth, fine over a lab)."""
        lat = ORIGIN_LAT_DEG + math.degrees(ned[0] / _EARTH_RADIUS)
        lon = ORIGIN_LON_DEG + math.degrees(ned[1] / (_EARTH_RADIUS * math.cos(math.radians(ORIGIN_LAT_DEG))))
        return lat, lon, ORIGIN_ALT_M - ned[2]
