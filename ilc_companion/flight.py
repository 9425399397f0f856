"""The MAVLink plant: one repetition of a mission over a vehicle link: go to the table's start,
settle, stream its rows, return.

A table is the start (the point to hover still at) and then N timed rows (ilc_companion/learning.py).
Every time here is the vehicle's clock (seconds): row j becomes active at t0 + j / waypoint_rate and
the active row is re-sent at the setpoint rate, so a SITL running 50x faster than real time is flown
50x faster by the same code. What a flight returns is the reported position at the end of the hover
and of each row's hold interval (interpolated between the two reports around it); the session
turns it into row errors (learning.row_errors). docs/architecture.md draws one flight.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .flight_core import RowSchedule, StreamChecks
from .frames import box_to_ned, interpolate_angle, positions_from_ned, to_ned, yaw_from_ned
from .learning import FlownTable
from .link.base import VehicleLink
from .link.errors import LinkError
from .link.status import Sample
from .missions import Mission
from .plant import ControlTaken, FlightAborted, FlightError, FlightFiles, Plant, VehicleDisarmed
from .recorder import FlightRecorder
from .settle import SettleDetector
from .trajectory import PathPoint, TablePath, tracking_figures


LAST_COMMAND_REFUSED = "the vehicle did not take the companion's last command: watch it"
HOLD_TOLD = "the vehicle was told to hold: land it"
FRESH_REPORT_WAIT = 0.05  # wall s at most that a due action waits for a report after a pause
# Wall s: waits towards a due time end in steps this short, each on the clock's newest estimate:
# one long sleep computed from the measured speed oversleeps by the speed's error.
FINAL_APPROACH = 0.002
TAKEOFF_TOLERANCE = 0.15  # m from the take-off height at which the climb counts as done
TAKEOFF_SHARE = 0.7  # of the take-off height climbed, with the autopilot's take-off over: done too
TICK_EPSILON = 1e-6  # s: a vehicle clock counts milliseconds
ARM_ANSWER_WAIT = 1.0  # s (link clock) an interrupted arming waits to hear whether the vehicle armed
# Recording calls written at a time while the link waits for the vehicle under exact lockstep (a
# few tens of us): an answer that comes meanwhile is read soon, the rest written at the next wait.
RECORDED_WHILE_WAITING = 4


Progress = Callable[[dict], None]


@dataclass
class Flight(Plant):
    """Flies repetitions of one mission on one connected vehicle."""

    link: VehicleLink
    mission: Mission
    progress: Progress = lambda info: None
    connect_timeout: float = 30.0  # s to wait for the vehicle's heartbeat, its position, its readiness
    telemetry_timeout: float = 1.0  # s on the link's clock without a position report, once they flow: a stall
    # The mission frame's origin in the autopilot's local NED frame: where the vehicle stood when it
    # armed (origin: takeoff), or the autopilot's own origin (origin: local). Everything above the
    # link (rows, fence, errors, checks, recordings) is relative to it; only sent setpoints and
    # received positions cross it.
    origin: np.ndarray | None = None
    _ground_z: float = 0.0  # mission-frame z of the ground the vehicle took off from
    left_vehicle: str = ""  # what the link saw of the vehicle when the companion stopped early
    _armed_by_companion: bool = False  # armed (or found flying) by this flight: a later disarm is news
    _warned_feed_forward: bool = False  # said once that the vehicle ignores the feed-forward
    live: object | None = None  # a live.LiveView (fly --live): what is recorded goes there too, and between flights
    _recorder: FlightRecorder | None = None
    _between: FlightRecorder | None = None  # between flights: to the live view alone
    _epoch_at_boot: float | None = None  # the epoch s the vehicle's clock read 0 at, fixed for the session
    _phase: str = ""
    _samples: list[Sample] = field(default_factory=list)
    # (vehicle s, NED yaw rad) of each attitude report
    _headings: list[tuple[float, float]] = field(default_factory=list)
    _newest: Sample | None = None  # the newest position report seen
    _last_report: float = 0.0  # on the link's clock, when it was seen

    # -- whole-session steps --------------------------------------------------------------------
    def prepare(self, origin: np.ndarray | None = None) -> np.ndarray:
        """Wait for the vehicle, its position and its readiness; arm and take off unless it is
        already flying (a resumed session keeps the origin it flew in, `origin`)."""
        if origin is not None:
            self.origin = np.asarray(origin, dtype=float)
        self._prepare()
        return self.origin

    def _prepare(self) -> None:
        link = self.link
        self._set_phase("connect")
        link.connect(self.connect_timeout)
        self._set_phase("preflight")
        link.wait_position(self.connect_timeout)
        if link.status.armed and link.status.landed == "in_air":
            self._armed_by_companion = True
            if self.origin is None:
                if self.mission.origin == "takeoff":
                    raise FlightError("the vehicle is already flying and this run recorded no take-off origin: "
                                      "land it and fly again (or resume the run it took off in)")
                self.origin = np.zeros(3)
            self._check_where_it_flies()
            return
        link.wait_ready(self.connect_timeout, lambda: self._set_phase("pre-arm checks"))
        ground = self._ground_position()
        self.origin = ground if self.mission.origin == "takeoff" else np.zeros(3)
        self._ground_z = float(ground[2] - self.origin[2])
        self._set_phase("arm")
        link.arm(self.connect_timeout)
        self._armed_by_companion = True
        first = self.mission.rows_ned()[0]
        # Above the ground it stands on: the autopilot's local z there can be off by metres.
        ground_z = self._ground_z
        altitude = max(0.3, ground_z - float(first[2]))
        self._set_phase("takeoff")
        link.takeoff(altitude)
        target_z = ground_z - altitude
        self._wait_vehicle(lambda: self._took_off(target_z, altitude), 60.0,
                           "the take-off to finish", "check the vehicle's messages and the take-off altitude")

    def _check_where_it_flies(self) -> None:
        """A vehicle found flying is flown relative to the origin the run recorded: it must be inside
        the mission's fence by that origin (give or take the tracking-error limit), or the origin is
        not this vehicle's take-off point (another run's folder, an edited summary)."""
        lo, hi = box_to_ned(self.mission.safety.fence_min, self.mission.safety.fence_max, self.mission.frame)
        position = self._latest_sample().position
        outside = float(np.linalg.norm(np.maximum(lo - position, 0) + np.maximum(position - hi, 0)))
        if outside > self.mission.safety.max_tracking_error:
            raise FlightError(f"the vehicle is flying {outside:.2f} m outside the mission's fence as measured from "
                              f"this run's take-off origin: it did not take off there (is this the run it flew?); "
                              f"land it and fly again")

    def _took_off(self, target_z: float, altitude: float) -> bool:
        """At the take-off height, or, on a vehicle whose height estimate wanders (GPS/baro), in the air
        with its own take-off finished and most of the height climbed; by its rangefinder too, if it
        has one (a GPS-class estimate and the land detector can both say "flying" on the ground)."""
        self._check_armed()
        status = self.link.status
        z = self._latest_sample().position[2]
        measured = status.height_above_ground()
        if measured is not None and measured < TAKEOFF_SHARE * altitude:
            return False
        if abs(z - target_z) < TAKEOFF_TOLERANCE:
            return True
        return (status.landed == "in_air" and status.mode != "takeoff"
                and z <= target_z + (1.0 - TAKEOFF_SHARE) * altitude)

    def _ground_position(self) -> np.ndarray:
        """The mean of a second of position reports on the ground (local frame): one report of a
        GPS-class estimate can be tens of cm off."""
        self.origin = None  # the reports below stay in the autopilot's frame
        start = self._now()
        samples = []
        while self._now() - start < 1.0:
            samples += [s.position for s in self._pump(0.05)]
        return np.mean(samples or [self.link.last_sample.position], axis=0)

    def finish(self) -> None:
        """Land where the vehicle is and wait for it to disarm."""
        self._set_phase("land")
        self.link.land()
        self._wait_vehicle(lambda: not self.link.status.armed, 120.0, "the vehicle to land and disarm",
                           "watch it: it may need a manual landing")
        self._set_phase("landed")

    def abort(self, action: str) -> None:
        self._hold()
        # Aborted before the stream: it never hovered still at the start, where a return would
        # send it to settle again; it lands where it is, beside the start.
        self._after_abort("land" if self._phase == "go-to-start" else action)

    def interrupted(self, land: bool) -> None:
        if self._phase in ("land", "landed") and not self.link.status.armed:
            self.left_vehicle = "the vehicle had landed"
            return
        if self._phase == "land":
            # Landing as told, or about to: a hold would stop it in the air, and a landing follows.
            if self.link.status.mode == self.link.autopilot_profile.reported_mode("land"):
                self.link.stop_commanding()
                self.left_vehicle = "the vehicle was left landing"
            else:
                self._if_armed(self.link.land, "the vehicle was told to land")
            return
        self._hold()
        if land:
            self._land_now()

    def session_log(self, path):
        return self._tlog(path)

    @contextlib.contextmanager
    def _tlog(self, path):
        self.link.start_tlog(path)
        try:
            yield
        finally:
            self.link.stop_tlog(path)

    def _hold(self) -> None:
        """Stop streaming and let the autopilot hold: never leave a flying vehicle without a mode."""
        self._if_armed(self.link.hold, HOLD_TOLD)

    def hand_over(self) -> None:
        """Stop streaming and command nothing: whoever took over keeps the vehicle."""
        self.link.stop_commanding()
        self.left_vehicle = ("the vehicle was left to whoever took over" if self.link.status.armed
                             else "nothing more was commanded")

    def _land_now(self) -> None:
        """Command a landing and do not wait for it (after Ctrl-C the user wants the prompt back)."""
        held = self.left_vehicle == HOLD_TOLD
        self._if_armed(self.link.land, f"the vehicle was told to {'hold, then to ' if held else ''}land")

    def _if_armed(self, command, outcome: str) -> None:
        """A last-resort command: only to an armed vehicle, and a refusal leaves it as it is."""
        if self._phase == "arm" and not self.link.status.armed:
            # Stopped while arming: the vehicle's answer to an ARM on its way decides whether it
            # needs telling.
            with contextlib.suppress(LinkError):
                self.link.wait_for(lambda: self.link.status.armed, ARM_ANSWER_WAIT, "", "")
        if not self.link.status.armed:
            if self._armed_by_companion:  # it landed, or its autopilot disarmed it (a failsafe, the ground)
                self.left_vehicle = "the vehicle had disarmed by itself"
            return
        try:
            command()
            self.left_vehicle = outcome
        except LinkError as problem:
            self.left_vehicle = f"{LAST_COMMAND_REFUSED} ({problem})"

    def _after_abort(self, action: str) -> None:
        """The mission's action once the vehicle holds: `return` flies back to the first row, hovers
        and lands there; `land` lands where it is. If that fails the vehicle is told to hold again,
        and what is left of it says why."""
        if not self.link.status.armed:
            return
        try:
            if action == "return":
                self._set_phase("return")
                first = self.mission.rows_ned()[0]
                self._stream_until(first, self._settle_detector(first), self.mission.timing.settle_timeout,
                                   start_position_control=True)
            self.finish()
            self.left_vehicle = "the vehicle landed"
        except ControlTaken as problem:  # a pilot or a failsafe has it now: nothing more is commanded
            self.hand_over()
            self.left_vehicle = f"the return after the abort was cut short ({problem}); {self.left_vehicle}"
        except (LinkError, FlightError) as problem:
            what = "return to the first row and landing" if action == "return" else "landing"
            self._hold()
            self.left_vehicle = f"the {what} after the abort failed ({problem}); {self.left_vehicle}"

    # -- one repetition -------------------------------------------------------------------------
    def fly(self, index: int, table: np.ndarray, files: FlightFiles | None, speed: float = 1.0) -> FlownTable:
        # Under exact lockstep the vehicle waits for the companion's turn: the recording is written
        # while it steps instead (the link calls while_waiting then), everything and in order.
        defer = files is not None and self.link.lockstep and hasattr(self.link, "while_waiting")
        recorder = FlightRecorder(files.recording, deferred=defer, boot_epoch=self._boot_epoch(), about=files.about,
                                  live=self.live) if files else None
        self._recorder = recorder
        if defer:
            self.link.while_waiting = lambda: recorder.catch_up(RECORDED_WHILE_WAITING)
        with self._tlog(files.link_log) if files else contextlib.nullcontext():
            try:
                return self._repetition(index, to_ned(table, self.mission.frame), recorder, speed)
            finally:
                self._recorder = None
                if defer:
                    self.link.while_waiting = None
                if recorder:
                    recorder.close(self.link.clock.now())

    def _repetition(self, index: int, table_ned: np.ndarray, recorder: FlightRecorder | None,
                    speed: float) -> FlownTable:
        timing = self.mission.timing
        reference = self.mission.rows_ned()
        if recorder:
            recorder.reference_path(self._now(), reference)
            recorder.table(self._now(), table_ned)
        start, rows = table_ned[0], table_ned[1:]
        self._set_phase("go-to-start")
        settle = self._settle_detector(start)
        self._stream_until(start, settle, timing.settle_timeout, start_position_control=True)
        t0 = math.ceil(self._now() * 10) / 10  # a round start time makes logs easier to read
        self._set_phase("stream")
        n = len(rows)
        schedule = RowSchedule(t0, 1.0 / (timing.waypoint_rate * speed), n)
        path = TablePath(table_ned, t0, schedule.period, timing.interpolation)
        checks = StreamChecks(self.mission, schedule, self._ground_z)
        end = schedule.end
        send_period = 1.0 / timing.setpoint_rate
        next_send = t0
        active = -1
        skipped = []
        samples_before, headings_before = len(self._samples), len(self._headings)
        while True:
            # Within TICK_EPSILON of a due time is at it: under exact lockstep the clock stands exactly
            # on the tick that was asked for, which float sums of periods miss by an ulp.
            now = self._now() + TICK_EPSILON
            if now >= end:
                break
            row = schedule.row_at(now)
            if row != active or now >= next_send:
                if row != active:
                    skipped.extend(range(active + 1, row))
                    active = row
                    if recorder:
                        recorder.waypoint(now, row, n)
                        recorder.reference(now, reference[row])
                if checks.moving:
                    self._send_point(path.at(now + timing.lead), now)
                else:
                    self._send(rows[row], now)
                next_send = max(next_send + send_period, now + 0.5 * send_period)
            samples = self._pump_until(min(next_send, schedule.ends(active), end))
            self._check_in_control()  # a disarm or a takeover explains what the samples show: first
            for sample in samples:
                expected = checks.expected(sample.time, active)
                error = expected - sample.position
                if recorder:
                    recorder.error(sample.time, error)
                broken = checks.broken(sample.position, expected, active, self.link.status.height_above_ground())
                if broken:
                    self._check_armed(broken)
                    raise FlightAborted(broken)
                self.progress({"phase": "stream", "index": index, "row": active, "rows": n, "time": sample.time,
                               "error": math.hypot(*error)})
        self._warn_if_feed_forward_ignored(t0)
        # Back to the start on schedule; the reports just after `end`, needed to interpolate the
        # last row, come in while the vehicle returns.
        self._set_phase("return")
        self._stream_for(start, max(timing.hover_after, 0.1))
        flown = self._samples[max(samples_before - 1, 0):]  # from the last report of the hover on
        times = np.array([s.time for s in flown])
        positions = np.array([s.position for s in flown])
        sample_times = schedule.sample_times()  # the hover's end, then each row's
        sampled = np.column_stack([np.interp(sample_times, times, positions[:, i]) for i in range(3)])
        yaw = self._heading_at(sample_times, self._headings[max(headings_before - 1, 0):])
        in_stream = (times >= t0) & (times <= end)
        tracking = tracking_figures(checks.reference_path, times[in_stream], positions[in_stream])
        return FlownTable(positions_from_ned(sampled, self.mission.frame), yaw=yaw, t0=t0,
                          rms_continuous=tracking.rms, max_error=tracking.largest, lag=tracking.lag,
                          skipped_rows=skipped, hover_noise=settle.hover_noise)

    def _heading_at(self, times: np.ndarray, headings: list[tuple[float, float]]) -> np.ndarray | None:
        """The flown yaw (mission frame) at `times`, interpolated between the attitude reports around
        each; None (not measured, so not learned) unless the reports span them all."""
        if len(headings) < 2 or headings[0][0] > times[0] or headings[-1][0] < times[-1]:
            return None
        stamps, yaws = np.array(headings).T
        return yaw_from_ned(interpolate_angle(times, stamps, yaws), self.mission.frame)

    # -- internals ------------------------------------------------------------------------------
    def _set_phase(self, phase: str) -> None:
        self._phase = phase
        t = self._now() if self.link.clock.valid else 0.0
        if sink := self._sink():
            sink.phase(t, phase)
        self.progress({"phase": phase, "time": t})

    def _sink(self) -> FlightRecorder | None:
        """Where what the vehicle does goes: the flight's recording (and the live view), or between
        flights the live view alone, once the vehicle's clock runs."""
        if self._recorder is not None or self.live is None:
            return self._recorder
        if self._between is None and self.link.clock.valid:
            self._between = FlightRecorder(None, boot_epoch=self._boot_epoch(), live=self.live)
        return self._between

    def _boot_epoch(self) -> float:
        """The epoch s at which the vehicle's clock read 0, as recordings place its times: fixed the
        first time it is asked, so every flight of a session shares one timeline."""
        if self._epoch_at_boot is None:
            self._epoch_at_boot = time.time() - self._now()
        return self._epoch_at_boot

    def _now(self) -> float:
        return self.link.clock.now()

    def _latest_sample(self) -> Sample:
        if self.link.last_sample is None:
            raise FlightError("no position report from the vehicle yet")
        return self._relative(self.link.last_sample)

    def _relative(self, sample: Sample) -> Sample:
        """A report of the autopilot's local frame in the mission's (NED about the origin)."""
        if self.origin is None:
            return sample
        return Sample(sample.time, sample.position - self.origin, sample.velocity)

    def _pump(self, timeout: float = 0.0, until: float | None = None) -> list[Sample]:
        """Handle telemetry for `timeout` s (or, under exact lockstep, until vehicle time `until`)."""
        received = self.link.pump(timeout) if until is None else self.link.pump_until(until)
        new = [self._relative(sample) for sample in received]
        self.link.check_alive()
        now = self.link.now()  # wall time, or the vehicle's under exact lockstep (it stands while we wait)
        # The link's newest report, also one its own waits (ACKs, mode changes) consumed.
        if self.link.last_sample is not self._newest:
            self._newest = self.link.last_sample
            self._last_report = now
        elif (self._last_report and now - self._last_report > self.telemetry_timeout
              and self.link.status.last_heartbeat > self._last_report):  # silent altogether: check_alive says so
            raise FlightError(f"telemetry stalled: no position report for {now - self._last_report:.1f} s while "
                              f"heartbeats go on, though the companion asked for it again; streaming stopped. "
                              f"Check the vehicle's stream rates (LOCAL_POSITION_NED; another ground station "
                              f"may be changing them) and the link's bandwidth")
        status = self.link.status
        sink = self._sink()
        if new:
            self._samples.extend(new)
            if sink:
                for s in new:
                    sink.vehicle(s.time, s.position, s.velocity, status.attitude)
        while status.attitudes:
            t, attitude = status.attitudes.popleft()
            self._headings.append((t, float(attitude[2])))
            if sink:
                sink.attitude(t, attitude)
        return new

    def _pump_until(self, vehicle_time: float) -> list[Sample]:
        """Handle telemetry until the vehicle clock reads `vehicle_time`; the samples that came in.

        If the time seems up just after this process was paused, the clock is extrapolating past
        the pause: a fresh report, waited for briefly, says whether the vehicle's time really came
        (a simulator on the same machine paused too)."""
        clock = self.link.clock
        if self.link.lockstep:  # the vehicle stops exactly there
            return self._pump(until=vehicle_time) if vehicle_time > self._now() + TICK_EPSILON else []
        new: list[Sample] = []
        patience = None
        while True:
            remaining = (vehicle_time - self._now()) / clock.speed
            if remaining > 0:
                new.extend(self._pump(min(max(remaining / 2, FINAL_APPROACH), remaining, 0.05)))
                continue
            if not clock.stale():
                return new
            now = time.monotonic()
            # A few report intervals, and never long: the link may really have gone quiet.
            patience = patience or now + min(FRESH_REPORT_WAIT, 3 * clock.interval / clock.speed)
            if now >= patience:
                return new
            new.extend(self._pump(0.002))

    def _send(self, row: np.ndarray, now: float) -> None:
        self.link.send_setpoint(row[:3] + self.origin, row[3])
        if sink := self._sink():
            sink.setpoint(now, row[:3], row[3])

    def _warn_if_feed_forward_ignored(self, since: float) -> None:
        """Say once if the vehicle's echo of what it tracks, from the stream on, uses none of the
        motion it is sent (a vehicle that sends no echo, as ArduPilot unasked, is not judged)."""
        feed_forward, echo = self.mission.timing.feed_forward, self.link.status.setpoint_echo
        if feed_forward == "none" or self._warned_feed_forward or echo is None or echo.time < since:
            return
        ignored = [part for part, used in (("velocity", echo.uses_velocity), ("acceleration", echo.uses_acceleration))
                   if part in feed_forward and not used]
        if ignored:
            self._warned_feed_forward = True
            self.progress({"warning": f"the vehicle ignores the {' and '.join(ignored)} sent with each setpoint (what "
                                      f"it says it tracks, POSITION_TARGET_LOCAL_NED, has none): it flies the path as "
                                      f"positions, lagging them; check how its offboard/GUIDED mode takes setpoints"})

    def _send_point(self, point: PathPoint, now: float) -> None:
        """A moving path's point, with as much of its motion as the mission sends as feed-forward."""
        velocity, acceleration, yaw_rate = point.motion(self.mission.timing.feed_forward)
        self.link.send_setpoint(point.position + self.origin, point.yaw, velocity_ned=velocity,
                                acceleration_ned=acceleration, yaw_rate=yaw_rate)
        if self._recorder:
            self._recorder.setpoint(now, point.position, point.yaw)

    def _settle_detector(self, row: np.ndarray) -> "SettleDetector":
        return SettleDetector(self.mission, row[:3], self._latest_sample)

    def _stream_until(self, row: np.ndarray, done: Callable[[], bool], timeout: float,
                      start_position_control: bool = False) -> None:
        """Stream one row until done() or `timeout` vehicle seconds; switch to offboard/guided first."""
        period = 1.0 / self.mission.timing.setpoint_rate
        start = self._now()
        if start_position_control and self.link.status.mode != self.link.position_control_mode():
            for _ in range(3):  # PX4 wants a setpoint stream before it accepts offboard
                self._send(row, self._now())
                self._pump_until(self._now() + period)
            self.link.start_position_control()
        while not done():
            now = self._now()
            if now - start > timeout:
                if isinstance(done, SettleDetector):
                    raise done.timed_out()
                raise FlightError(f"streaming one row did not end within {timeout:.0f} s")
            self._send(row, now)
            self._pump_until(now + period)
            self._check_in_control()

    def _stream_for(self, row: np.ndarray, seconds: float) -> None:
        end = self._now() + seconds
        self._stream_until(row, lambda: self._now() >= end, seconds + 1.0)

    def _check_in_control(self) -> None:
        self._check_armed()
        mode = self.link.status.mode
        if mode != self.link.position_control_mode():
            said = self.link.status.last_words()
            raise ControlTaken(f"the vehicle left {self.link.position_control_mode()} mode (now {mode}"
                              + (f", it said '{said}'" if said else "") + "): someone or a failsafe took over; "
                              "the companion stopped streaming and does not fight it")

    def _check_armed(self, broken: str = "") -> None:
        """A vehicle disarmed in flight is its own stop. Its heartbeat's word decides; a disarm the
        vehicle only said (STATUSTEXT, a second before its heartbeat) decides when a limit breaks
        meanwhile (`broken`): the fall explains it. A text alone, which anyone on an unsigned link
        can send, never ends a flight."""
        status = self.link.status
        if not self._armed_by_companion or status.armed:
            return
        if not status.heartbeat_armed:
            why = "its heartbeat says so" if status.armed_by == "heartbeat" else status.armed_by
        elif broken:
            why = f"{status.armed_by}, and then {broken}"
        else:
            return
        raise VehicleDisarmed(f"the vehicle disarmed in flight ({why}): a kill switch, a ground station or a failsafe "
                              f"stopped its motors; the companion stopped streaming and commands nothing more: check "
                              f"the vehicle")

    def _wait_vehicle(self, condition: Callable[[], bool], vehicle_seconds: float, what: str, fix: str) -> None:
        start = self._now()
        wall_start = time.monotonic()
        while not condition():
            if self._now() - start > vehicle_seconds or time.monotonic() - wall_start > max(vehicle_seconds, 30.0):
                raise FlightError(f"timed out waiting for {what}: {fix}")
            self._pump(0.05)
