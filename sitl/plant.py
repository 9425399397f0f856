"""The bundled SITL as a plant of the companion's learning session, stepped in this process: no
MAVLink, no wall clock, a whole session in seconds (`ilc-companion fly --plant in-process`).

It flies a table as the MAVLink plant does (hover still at the start by the same settle check, each
row held for 1 / waypoint_rate, the same in-flight limits, back to the start), but it samples the
estimate exactly at each row's end, where a link samples reports that arrive on their own schedule
and interpolates; and setpoints reach the autopilot at every control period, not at the setpoint
rate. Its figures are those of a perfect link: docs/architecture.md says where they differ.
"""

from __future__ import annotations

import time

import numpy as np

from ilc_companion.errors import BadInput
from ilc_companion.settle import SettleDetector
from ilc_companion.frames import positions_from_ned, to_ned, yaw_from_ned
from ilc_companion.learning import FlownTable
from ilc_companion.link.status import Sample
from ilc_companion.missions import Mission
from ilc_companion.flight_core import RowSchedule, StreamChecks
from ilc_companion.plant import ControlTaken, FlightAborted, FlightError, FlightFiles, Plant
from ilc_companion.recorder import FlightRecorder
from ilc_companion.trajectory import TablePath, tracking_figures

from .commander import FlightMode
from .profiles import PROFILES
from .simulator import Simulator

# Control periods between the reports this plant looks at (settle check, in-flight limits) and
# records: 50 Hz at the autopilot's 200 Hz, the rate the MAVLink plant gets LOCAL_POSITION_NED at.
REPORT_EVERY = 4


class InProcessPlant(Plant):
    def __init__(self, mission: Mission, profile: str = "lab", seed: int = 0):
        if profile not in PROFILES:
            raise BadInput(f"--wind {profile}: unknown disturbance profile {profile!r}; choose one of "
                           f"{', '.join(PROFILES)}")
        self.mission = mission
        self.sim = Simulator(profile=profile, seed=seed)
        self.origin = np.zeros(3)
        self._recorder: FlightRecorder | None = None
        self._boot_epoch = time.time() - self.sim.time  # its recordings place the simulator's clock here
        self._offboard = False
        self._steps = 0

    # -- Plant ----------------------------------------------------------------------------------
    def prepare(self, origin):
        sim, commander = self.sim, self.sim.commander
        self._run(1.5)  # the estimator converges on the ground
        self.origin = sim.estimate.position.copy() if self.mission.origin == "takeoff" else np.zeros(3)
        armed = commander.request_arm(True)
        if not armed.ok:
            raise FlightError(f"the in-process SITL refused to arm: {armed.reason}")
        altitude = max(0.3, -float(self.mission.rows_ned()[0][2]))
        took_off = commander.request_takeoff(altitude)
        if not took_off.ok:
            raise FlightError(f"the in-process SITL refused to take off to {altitude:.2f} m: {took_off.reason}")
        self._run(6.0)
        return self.origin

    def fly(self, index: int, table: np.ndarray, files: FlightFiles | None, speed: float = 1.0) -> FlownTable:
        self._recorder = FlightRecorder(files.recording, boot_epoch=self._boot_epoch, about=files.about) if files \
            else None
        try:
            return self._fly(to_ned(table, self.mission.frame), speed)
        finally:
            if self._recorder:
                self._recorder.close(self.sim.time)
                self._recorder = None

    def finish(self):
        self.sim.commander.request_land()
        for _ in range(int(60 * self.sim.rate)):
            if not self.sim.commander.armed:
                return
            self.sim.step()
        raise FlightError("the in-process SITL did not land and disarm within 60 s")

    def abort(self, action):
        self.left_vehicle = "the in-process SITL was stopped"

    def hand_over(self):
        self.left_vehicle = "the in-process SITL was stopped"

    def interrupted(self, land):
        self.left_vehicle = "the in-process SITL was stopped"

    # -- one table ------------------------------------------------------------------------------
    def _fly(self, table_ned: np.ndarray, speed: float) -> FlownTable:
        sim, mission = self.sim, self.mission
        timing = mission.timing
        reference = mission.rows_ned()
        start, rows = table_ned[0], table_ned[1:]
        if self._recorder:
            self._recorder.reference_path(sim.time, reference)
        self._phase("go-to-start")
        settle = SettleDetector(mission, start[:3], self._sample)
        deadline = sim.time + timing.settle_timeout
        while not settle():
            if sim.time > deadline:
                raise settle.timed_out()
            self._hold_row(start, REPORT_EVERY)
            self._check_in_control()
        self._phase("stream")
        steps_per_row = max(1, int(round(sim.rate / (timing.waypoint_rate * speed))))
        schedule = RowSchedule(sim.time, steps_per_row / sim.rate, len(rows))  # rows end on control periods
        path = TablePath(table_ned, schedule.t0, schedule.period, timing.interpolation)
        checks = StreamChecks(mission, schedule)  # no rangefinder on the bundled SITL: no floor by it
        sampled, times, positions = [self._sample().position], [], []
        headings = [float(sim.estimate.euler[2])]  # NED, at the same instants as `sampled`
        for j, row in enumerate(rows):
            if self._recorder:
                self._recorder.waypoint(sim.time, j, len(rows))
                self._recorder.reference(sim.time, reference[j])
            for done in range(0, steps_per_row, REPORT_EVERY):
                steps = min(REPORT_EVERY, steps_per_row - done)
                if checks.moving:
                    self._follow(path, steps)
                else:
                    self._hold_row(row, steps)
                self._check_in_control()
                sample = self._sample()
                times.append(sample.time)
                positions.append(sample.position)
                broken = checks.broken(sample.position, checks.expected(sample.time, j), j)
                if broken:
                    raise FlightAborted(broken)
            sampled.append(self._sample().position)
            headings.append(float(sim.estimate.euler[2]))
        self._phase("return")
        self._hold_row(start, max(1, int(round(max(timing.hover_after, 0.1) * sim.rate))))
        self._check_in_control()
        tracking = tracking_figures(checks.reference_path, times, positions)
        return FlownTable(positions_from_ned(np.array(sampled), mission.frame),
                          yaw=yaw_from_ned(headings, mission.frame), t0=schedule.t0, rms_continuous=tracking.rms,
                          max_error=tracking.largest, lag=tracking.lag, hover_noise=settle.hover_noise)

    def _check_in_control(self) -> None:
        """The SITL's commander left offboard by itself (a failsafe): it flies the vehicle now."""
        commander = self.sim.commander
        if commander.mode != FlightMode.OFFBOARD:
            why = f", {commander.failsafe_reason}" if commander.failsafe_reason else ""
            raise ControlTaken(f"the vehicle left offboard mode (now {commander.mode.value}{why}): a failsafe took "
                               f"over; the companion stopped streaming and does not fight it")

    def _sample(self) -> Sample:
        estimate = self.sim.estimate
        return Sample(self.sim.time, estimate.position - self.origin, estimate.velocity.copy())

    def _hold_row(self, row: np.ndarray, steps: int) -> None:
        """Command one row (NED about the origin) for `steps` control periods, offboard from the first."""
        for _ in range(steps):
            self._step(row[:3], row[3])

    def _follow(self, path: TablePath, steps: int) -> None:
        """Command a moving path's point at every control period for `steps` periods, with the
        motion the mission sends as feed-forward."""
        for _ in range(steps):
            point = path.at(self.sim.time + self.mission.timing.lead)
            velocity, acceleration, yaw_rate = point.motion(self.mission.timing.feed_forward)
            self._step(point.position, point.yaw, velocity=velocity, acceleration=acceleration, yaw_rate=yaw_rate)

    def _step(self, position: np.ndarray, yaw: float, **motion) -> None:
        """One control period with this setpoint (NED about the origin), offboard from the first;
        the estimate and the setpoint recorded at the report rate."""
        sim = self.sim
        sim.commander.offboard_setpoint(position + self.origin, yaw, **motion)
        if not self._offboard:
            sim.commander.request_mode(FlightMode.OFFBOARD)
            self._offboard = True
        sim.step()
        self._steps += 1
        if self._recorder and self._steps % REPORT_EVERY == 0:
            estimate = sim.estimate
            self._recorder.vehicle(sim.time, estimate.position - self.origin, estimate.velocity, estimate.euler)
            self._recorder.setpoint(sim.time, position, yaw)

    def _run(self, seconds: float) -> None:
        for _ in range(int(round(seconds * self.sim.rate))):
            self.sim.step()

    def _phase(self, phase: str) -> None:
        if self._recorder:
            self._recorder.phase(self.sim.time, phase)
