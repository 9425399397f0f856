"""Will a mission's first flight keep within its tracking-error limit? Before anything flies, the
reference is streamed, as a plant streams it, to a linear model of a class of vehicle, and judged
by the flight's own checks (flight_core.StreamChecks). Pure numpy.

A multicopter's cascaded position loops, seen from the setpoint, are close to a position gain Kp
(1/s: the velocity asked per metre off) over a velocity loop with a time constant tau (s), whose
acceleration comes only after the attitude loop has tilted the airframe (a time constant of its
own), the feed-forward a setpoint carries added where the autopilot adds it:

    v_cmd = Kp (setpoint - x) + v_ff     a_cmd = (v_cmd - v) / tau + a_ff     a' = (a_cmd - a) / attitude

A staircase (no feed-forward) then runs about 1 / Kp behind a moving path; a path that carries its
motion keeps only what the attitude loop's delay costs on its curves. The first flight flies the
reference as its table, at the first speed of the schedule; what it would break is what a user can
change before taking off. The model knows nothing of wind, saturation or the attitude loop: it is
an estimate, and says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from . import guards
from .flight_core import RowSchedule, StreamChecks
from .missions import Mission
from .missions.schema import MAX_DURATION
from .trajectory import TablePath, tracking_figures

STEP = 0.01  # s: the model's step, and how often it is judged (telemetry comes at 30-50 Hz)


@dataclass(frozen=True)
class Axis:
    """One axis's loops as the model has them."""

    position_gain: float  # 1/s
    velocity_time_constant: float  # s
    acceleration_time_constant: float  # s: the attitude (or thrust) loop's, before an acceleration is had


@dataclass(frozen=True)
class VehicleClass:
    name: str
    what: str  # where its figures come from
    horizontal: Axis
    vertical: Axis


# From the loops' own gains. The Mambo's are the bundled SITL's (sitl/mambo.yaml, its controller's
# PD on tilt: x'' = g (Kp e - Kd v), so Kp / Kd per metre and tau = 1 / (g Kd); its altitude loop
# a force: tau = mass / Kd; the attitude constant between the slow poles of its roll (0.28 s) and
# pitch (0.1 s) loops; the motors' 0.02 s under the thrust); a test reads them back from that file.
# PX4's and ArduCopter's are their parameters' defaults (MPC_XY_P, MPC_XY_VEL_P_ACC, MPC_Z_P,
# MPC_Z_VEL_P_ACC; PSC_POSXY_P, PSC_VELXY_P, PSC_POSZ_P, PSC_VELZ_P), their attitude constant
# the Mambo's: an estimate, not fitted to flights.
VEHICLE_CLASSES = {
    "mambo": VehicleClass("mambo", "the bundled SITL's Parrot Mambo and the seed's PD loops",
                          Axis(0.24 / 0.1, 1.0 / (9.81 * 0.1), 0.2), Axis(0.8 / 0.5, 0.063 / 0.5, 0.02)),
    "px4": VehicleClass("px4", "a PX4 multicopter at its default gains", Axis(0.95, 1.0 / 1.8, 0.2),
                        Axis(1.0, 1.0 / 4.0, 0.05)),
    "ardupilot": VehicleClass("ardupilot", "an ArduCopter at its default gains", Axis(1.0, 1.0 / 2.0, 0.2),
                              Axis(1.0, 1.0 / 5.0, 0.05)),
}


@dataclass(frozen=True)
class Prediction:
    vehicle: VehicleClass
    speed: float  # the first flight's factor of the path's speed
    lag: float | None  # s behind the path, as a flight measures it (None: the path hardly moves)
    largest: float  # m: the largest tracking error, judged as the flight judges it
    row: int  # where the error first goes over the limit (the flight would abort there), else where largest
    at: float  # s into the stream, there
    limit: float  # m: safety.max_tracking_error
    rms: float  # m: the continuous tracking figures a flight reports (rms_continuous, max_error)
    continuous_largest: float

    @property
    def breaks(self) -> bool:
        return self.largest > self.limit

    def to_json(self) -> dict:
        return {"vehicle": self.vehicle.name, "speed": self.speed, "lag_s": self.lag,
                "largest_error_m": round(self.largest, 4), "row": self.row, "max_tracking_error": self.limit,
                "breaks": self.breaks}

    def line(self) -> str:
        lag = f"{self.lag:.2f} s behind the path, " if self.lag is not None else ""
        speed = f" at {self.speed:g} of its speed" if self.speed != 1.0 else ""
        judged = (f"over max_tracking_error {self.limit:g} m from row {self.row}" if self.breaks else
                  f"within max_tracking_error {self.limit:g} m")
        return f"{self.vehicle.name}{speed}: {lag}tracking error up to {self.largest:.2f} m, {judged}"


def predict_first_flight(mission: Mission, vehicle: VehicleClass, speed: float | None = None) -> Prediction:
    """The first flight of `mission` (the reference as its table, at the schedule's first speed
    unless `speed`) streamed to the model of `vehicle`."""
    speed = min(mission.learning.speeds) if speed is None else speed
    timing = mission.timing
    rows = mission.rows_ned()
    table = np.vstack([rows[:1], rows])  # the first table: its start at the first row
    schedule = RowSchedule(0.0, 1.0 / (timing.waypoint_rate * speed), len(rows))
    checks = StreamChecks(mission, schedule)
    times = np.arange(1, int(math.floor(schedule.end / STEP)) + 1) * STEP
    setpoint, velocity, acceleration = _streamed(mission, table, schedule, checks.moving, times - STEP)
    positions = _respond(vehicle, table[0, :3], setpoint, velocity, acceleration)
    active = np.minimum((times / schedule.period).astype(int), len(rows) - 1)
    expected = checks.reference_path.positions(times) if checks.moving else rows[active, :3]
    errors = np.linalg.norm(expected - positions, axis=1)
    limit = mission.safety.max_tracking_error
    over = np.flatnonzero(errors > limit)
    k = int(over[0]) if over.size else int(np.argmax(errors))
    tracking = tracking_figures(checks.reference_path, times, positions)
    return Prediction(vehicle, speed, tracking.lag, float(errors.max()), int(active[k]), float(times[k]), limit,
                      tracking.rms, tracking.largest)


def advice(mission: Mission, prediction: Prediction) -> str:
    """What to change so that the first flight keeps within its limit: the speed to start the
    schedule at, the motion to send with the setpoints, or the limit it would need."""
    vehicle, limit = prediction.vehicle, prediction.limit
    fixes = []
    first = _fastest_within(mission, vehicle, prediction.speed, 0.8 * limit)
    if first is not None:
        schedule = [first, round((first + 1) / 2, 2), 1] if len(mission.learning.speeds) == 1 else None
        fixes.append(f"start the speed schedule at {first:g}" + (f" (learning.speeds: {schedule})" if schedule else
                                                                 " (learning.speeds)"))
    timing, safety = mission.timing, mission.safety
    if timing.feed_forward != "velocity+acceleration":
        interpolation = "spline" if timing.interpolation == "hold" else timing.interpolation
        smooth = replace(mission, timing=replace(timing, interpolation=interpolation,
                                                 feed_forward="velocity+acceleration"))
        moving = predict_first_flight(smooth, vehicle, prediction.speed)
        if not moving.breaks:
            reference = np.vstack([mission.rows[:1], mission.rows])
            jolts = [v for v in guards.violations(reference, reference, safety, timing.waypoint_rate * moving.speed,
                                                  interpolation) if v.limit == "max_acceleration"]
            at_rest = (", starting it from rest (reference.samples.ramp): as it is, it asks more than "
                       "safety.max_acceleration" if jolts else "")
            fixes.append(f"send the path's motion (timing.interpolation: {interpolation}, timing.feed_forward: "
                         f"velocity+acceleration; predicted {moving.largest:.2f} m){at_rest}")
    fixes.append(f"raise safety.max_tracking_error to {_rounded_up(prediction.largest * 1.25):g} m if the fence "
                 f"leaves room")
    return "; or ".join(fixes)


def warning(mission: Mission, p: Prediction) -> str | None:
    """One line saying the first flight is predicted (`p`) to abort, and what to change; None if it
    keeps within its limit."""
    if not p.breaks:
        return None
    lag = f"{p.lag:.2f} s behind the path, " if p.lag is not None else ""
    speed = f" at {p.speed:g} of its speed" if p.speed != 1.0 else ""
    return (f"the first flight{speed} is predicted to break safety.max_tracking_error {p.limit:g} m at row {p.row} "
            f"({p.at:.1f} s in) on {p.vehicle.what} ({lag}{p.largest:.2f} m off at most; a linear model's estimate, "
            f"without wind): {advice(mission, p)}")


def _streamed(mission: Mission, table: np.ndarray, schedule: RowSchedule, moving: bool, times: np.ndarray):
    """The setpoint in force at each of `times` (NED position, velocity and acceleration fed
    forward, zero where none is sent): a staircase's active row, or a moving path's point as last
    sent at the setpoint rate, `lead` ahead."""
    timing = mission.timing
    if not moving:
        rows = table[1:, :3]
        zeros = np.zeros((len(times), 3))
        return rows[np.minimum((times / schedule.period).astype(int), len(rows) - 1)], zeros, zeros
    send_period = 1.0 / timing.setpoint_rate
    sent = np.floor(times / send_period + 1e-9) * send_period
    path = TablePath(table, schedule.t0, schedule.period, timing.interpolation)
    values, velocities, accelerations = (a[:, :3] for a in path.evaluate(sent + timing.lead))
    if timing.feed_forward == "none":
        velocities = np.zeros_like(velocities)
    if timing.feed_forward != "velocity+acceleration":
        accelerations = np.zeros_like(accelerations)
    return values, velocities, accelerations


def _respond(vehicle: VehicleClass, start: np.ndarray, setpoint: np.ndarray, velocity: np.ndarray,
             acceleration: np.ndarray) -> np.ndarray:
    """Positions at the end of each STEP, from a hover at `start`, the setpoint held over each
    step: the exact response of the linear loops (each axis its own, about the hover), as the
    input convolved with the loops' response to one step of it (by FFT: a long flight is 10^5 steps)."""
    positions = np.empty_like(setpoint)
    for axis in range(3):
        loops = vehicle.vertical if axis == 2 else vehicle.horizontal
        kp, tau, lag = loops.position_gain, loops.velocity_time_constant, loops.acceleration_time_constant
        # State (x, v, a) about the hover: x' = v, v' = a, a' = (a_cmd - a) / lag, where
        # a_cmd = (kp (sp - x) + v_ff - v) / tau + a_ff.
        system = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-kp / (tau * lag), -1.0 / (tau * lag), -1.0 / lag]])
        drive = (kp * (setpoint[:, axis] - start[axis]) + velocity[:, axis]) / (tau * lag) + acceleration[:, axis] / lag
        response = _step_response(system, len(drive))
        size = 1 << (len(drive) + len(response)).bit_length()  # a power of two: the FFT's fastest
        swept = np.fft.irfft(np.fft.rfft(drive, size) * np.fft.rfft(response, size), size)[:len(drive)]
        positions[:, axis] = start[axis] + swept
    return positions


def _step_response(system: np.ndarray, most: int) -> np.ndarray:
    """x after k + 1 steps (k = 0, 1, ...) for a unit input held over the first step only, from
    rest: the loops' memory, up to `most` steps or until it has died away."""
    transition, gain = _discrete(system, STEP)
    block = 100  # steps per matrix product: a step at a time in Python took most of a fly's start
    states = [gain]
    for _ in range(block - 1):
        states.append(transition @ states[-1])
    chunk, jump = np.stack(states, axis=1), np.linalg.matrix_power(transition, block)
    out, peak = [], 0.0
    while len(out) * block < most:
        out.append(chunk[0])
        peak = max(peak, float(np.abs(chunk[0]).max()))
        if np.abs(chunk[:, -1]).max() < 1e-13 * peak:
            break
        chunk = jump @ chunk
    return np.concatenate(out)[:most]


def _discrete(system: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^(A dt), the integral of e^(A s) over [0, dt] times the last unit vector): a system driven
    on its last state by an input held over the step, from the exponential of the augmented matrix."""
    n = len(system)
    augmented = np.zeros((n + 1, n + 1))
    augmented[:n, :n] = system * dt
    augmented[n - 1, n] = dt
    exponential = _expm(augmented)
    return exponential[:n, :n], exponential[:n, n]


def _expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring a Taylor series: the model's matrices are small
    and well scaled (no scipy needed for a 3 x 3)."""
    squarings = max(0, int(math.ceil(math.log2(max(np.abs(m).sum(axis=1).max(), 1e-300) / 0.25))))
    scaled = m / 2.0 ** squarings
    term = np.eye(len(m))
    result = term.copy()
    for n in range(1, 18):
        term = term @ scaled / n
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def _fastest_within(mission: Mission, vehicle: VehicleClass, speed: float, error: float) -> float | None:
    """The fastest first speed below `speed`, in steps of 0.05, whose first flight keeps within
    `error` (found by halving: the error grows with the speed); None if not even the slowest a
    flight may stream at (MAX_DURATION) does."""
    def keeps(steps: int) -> bool:
        return predict_first_flight(mission, vehicle, steps / 20).largest <= error

    low = max(1, math.ceil(20 * mission.duration / MAX_DURATION))  # in twentieths
    high = int(round(speed * 20)) - 1
    if high < low or not keeps(low):
        return None
    while low < high:  # keeps(low) holds throughout
        middle = (low + high + 1) // 2
        low, high = (middle, high) if keeps(middle) else (low, middle - 1)
    return low / 20


def _rounded_up(value: float) -> float:
    """`value` to 2 significant digits, never below it."""
    scale = 10.0 ** (math.floor(math.log10(value)) - 1)
    return math.ceil(value / scale * (1 - 1e-12)) * scale
