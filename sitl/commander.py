"""Commander: arming, flight modes, take-off/land/return built on the position autopilot, and
failsafes. It turns requests (from the MAVLink endpoint) and the estimated state into the one
setpoint the closed autopilot flies: position and yaw, with the velocity, acceleration and yaw-rate
feed-forward of a streamed setpoint. It knows nothing of MAVLink numbers.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from .parameters import ParameterStore
from .personality import PERSONALITIES


class FlightMode(enum.Enum):
    MANUAL = "manual"  # needs an RC pilot; this SITL has none, so it cannot be armed in it
    POSITION = "position"  # position hold (no RC sticks here: behaves like HOLD)
    HOLD = "hold"  # hold the position where the mode was entered
    OFFBOARD = "offboard"  # PX4: fly streamed setpoints; lose them -> failsafe
    GUIDED = "guided"  # ArduPilot: fly streamed setpoints; no timeout; take-off stays in GUIDED
    TAKEOFF = "takeoff"  # PX4: climb to the take-off altitude, then HOLD
    LAND = "land"
    RTL = "rtl"


class LandedState(enum.IntEnum):
    """Values are MAV_LANDED_STATE."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class Result(enum.IntEnum):
    """Values are MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


@dataclass(frozen=True)
class Outcome:
    result: Result
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.result == Result.ACCEPTED


@dataclass
class Estimate:
    """What the vehicle believes about itself; this is what MAVLink reports."""

    position: np.ndarray  # NED, m
    velocity: np.ndarray  # NED, m/s
    quaternion: np.ndarray  # (w, x, y, z), body to NED
    euler: np.ndarray  # roll, pitch, yaw, rad
    body_rates: np.ndarray  # rad/s
    position_valid: bool


_NO_FEED_FORWARD = np.zeros(3)
_NO_FEED_FORWARD.flags.writeable = False  # shared by every setpoint without one


@dataclass(frozen=True)
class Setpoint:
    """What the commander asks of the autopilot for the next control period.

    The feed-forward is the streamed setpoint's (offboard on PX4, GUIDED on ArduPilot) while the
    commander flies that stream; zero in every other mode, while the stream is stale, and in a
    failsafe hold."""

    position: np.ndarray  # NED, m
    yaw: float  # rad
    velocity: np.ndarray = field(default_factory=lambda: _NO_FEED_FORWARD)  # NED, m/s
    acceleration: np.ndarray = field(default_factory=lambda: _NO_FEED_FORWARD)  # NED, m/s^2
    yaw_rate: float = 0.0  # rad/s
    # Which of "velocity", "acceleration", "yaw_rate" the stream gave (a given zero is in use too).
    feed_forward: frozenset = frozenset()


@dataclass
class StatusMessage:
    severity: int  # MAV_SEVERITY: 2 critical, 3 error, 4 warning, 6 info
    text: str


@dataclass
class OffboardSignal:
    """The last accepted streamed setpoint; None: not given (yaw: keep, feed-forward: zero)."""

    position: np.ndarray | None = None
    yaw: float | None = None
    received_at: float = -math.inf
    velocity: np.ndarray | None = None  # NED, m/s
    acceleration: np.ndarray | None = None  # NED, m/s^2
    yaw_rate: float | None = None  # rad/s

    def feed_forward(self) -> frozenset:
        given = (("velocity", self.velocity), ("acceleration", self.acceleration), ("yaw_rate", self.yaw_rate))
        return frozenset(name for name, value in given if value is not None)


class MotorState(enum.Enum):
    OFF = "off"  # disarmed: rotors stopped
    IDLE = "idle"  # armed on the ground: rotors at idle, autopilot loops reset
    FLY = "fly"  # the autopilot flies the setpoint


_GROUND_MARGIN = 0.08  # m: a setpoint this close above the ground keeps a landed vehicle idle
_TAKEOFF_DONE_TOLERANCE = 0.05  # m
_LANDED_DEBOUNCE = 0.3  # s of continuous ground contact before "landed"
_SETPOINT_LIMIT_XY = 1000.0  # m: offboard positions beyond this are refused as nonsense
_SETPOINT_LIMIT_UP = 120.0  # m above the origin
_SETPOINT_LIMIT_DOWN = 10.0  # m below the origin
# Feed-forward beyond these is refused as nonsense: several times what a lab quadrotor flies
# (the Mambo tilts at most 0.35 rad, about 3.6 m/s^2), yet well above any trajectory's peaks.
_FEED_FORWARD_LIMIT_VELOCITY = 20.0  # m/s, norm of the NED vector
_FEED_FORWARD_LIMIT_ACCELERATION = 30.0  # m/s^2, norm of the NED vector
_FEED_FORWARD_LIMIT_YAW_RATE = 10.0  # rad/s
# Each autopilot flies the setpoint stream in its own mode; the other one it does not have.
_STREAMED_MODE_REFUSALS = {FlightMode.OFFBOARD: "Offboard mode is a PX4 mode; use GUIDED",
                           FlightMode.GUIDED: "GUIDED is an ArduPilot mode; use OFFBOARD"}


class Commander:
    """Mode logic of one vehicle. Times are the vehicle's clock in seconds."""

    def __init__(self, parameters: ParameterStore, personality: str = "px4", preflight_time: float = 0.0):
        if personality not in PERSONALITIES:
            raise ValueError(f"unknown autopilot personality {personality!r}; choose one of {tuple(PERSONALITIES)}")
        self.parameters = parameters
        self.personality = PERSONALITIES[personality]
        self._streamed_mode = FlightMode(self.personality.autopilot_profile.companion_mode)
        # PX4 climbs in a TAKEOFF mode of its own; ArduCopter takes off in GUIDED and stays there.
        self._takeoff_mode = FlightMode(self.personality.autopilot_profile.takeoff_mode)
        # s after boot during which the pre-arm checks fail although a position is reported (PX4:
        # "heading estimate not stable" until its EKF's yaw has settled).
        self.preflight_time = preflight_time
        self.armed = False
        self.mode = FlightMode(self.personality.boot_mode)
        self.landed_state = LandedState.ON_GROUND
        self.home: np.ndarray | None = None  # NED of the arming point
        self.home_yaw = 0.0
        self.messages: list[StatusMessage] = []
        self.offboard = OffboardSignal()
        self.setpoint_listener = None  # called with (position, yaw) for every accepted setpoint
        self.last_setpoint: Setpoint | None = None  # what the autopilot was last told to fly
        self.failsafe_reason = ""
        self._now = 0.0
        self._estimate: Estimate | None = None
        self._ground_contact = True
        self._contact_since = 0.0
        self._armed_at = 0.0
        self._landed_at = 0.0
        self._has_flown = False
        self._target = np.zeros(3)
        self._target_yaw = 0.0
        self._climb_to = 0.0  # NED z the take-off climbs to
        self._guided_takeoff = False
        self._guided_from_stream = False  # GUIDED's target is the stream's (not where it was entered)
        self._rtl_phase = ""
        self._failsafe_action_at = math.inf

    # ---- requests (each answers like a COMMAND_ACK) -------------------------------------------

    def request_arm(self, arm: bool, force: bool = False) -> Outcome:
        if not arm:
            if not self.armed:
                return Outcome(Result.ACCEPTED)
            if self.landed_state != LandedState.ON_GROUND and not force:
                return self._refuse(Result.DENIED, "Disarming denied: vehicle is in the air")
            self._disarm("disarmed by request")
            return Outcome(Result.ACCEPTED)
        if self.armed:
            return Outcome(Result.ACCEPTED)
        if not force:
            reason = self.arming_check()
            if reason:
                # As each autopilot answers a failed pre-arm check (PX4 "temporarily rejected",
                # ArduPilot "failed" with a PreArm text); a client asks again once checks pass.
                personality = self.personality
                return self._refuse(Result(personality.prearm_refusal), personality.prearm_text.format(reason))
        self.armed = True
        self._armed_at = self._now
        self._has_flown = False
        est = self._estimate
        if est is not None:
            self.home = est.position.copy()
            self.home_yaw = est.euler[2]
            self._hold_here()
        self._say(6, "Armed")
        return Outcome(Result.ACCEPTED)

    def request_mode(self, mode: FlightMode) -> Outcome:
        if mode == FlightMode.TAKEOFF:
            return self.request_takeoff(None)
        if mode in _STREAMED_MODE_REFUSALS and mode != self._streamed_mode:
            return self._refuse(Result.UNSUPPORTED, _STREAMED_MODE_REFUSALS[mode])
        if mode == self.mode:
            return Outcome(Result.ACCEPTED)
        est_ok = self._estimate is not None and self._estimate.position_valid
        if mode == FlightMode.MANUAL:
            if self.armed:
                return self._refuse(Result.DENIED, "Manual mode denied: no RC pilot on this vehicle")
        elif not est_ok:
            return self._refuse(Result.TEMPORARILY_REJECTED, f"{mode.value} denied: no position estimate yet")
        if mode == FlightMode.OFFBOARD and not self._offboard_fresh():
            return self._refuse(Result.DENIED, "Offboard denied: stream setpoints first")
        if mode == FlightMode.RTL and self.home is None:
            return self._refuse(Result.DENIED, "Return denied: no home position (arm first)")
        self._enter(mode)
        return Outcome(Result.ACCEPTED)

    def request_takeoff(self, altitude: float | None) -> Outcome:
        """Climb to `altitude` metres above home (None or NaN: MIS_TAKEOFF_ALT)."""
        if altitude is None or not math.isfinite(altitude):
            altitude = self.parameters["MIS_TAKEOFF_ALT"]
        if not 0.2 <= altitude <= 10.0:
            return self._refuse(Result.DENIED, f"Takeoff denied: altitude {altitude:.2f} m outside 0.2..10 m")
        if not self.armed:
            return self._refuse(Result.DENIED, "Takeoff denied: arm first")
        if self._takeoff_mode != FlightMode.TAKEOFF and self.mode != self._takeoff_mode:
            return self._refuse(Result.FAILED, f"Takeoff denied: switch to {self._takeoff_mode.name} first")
        if self.landed_state != LandedState.ON_GROUND:
            return self._refuse(Result.DENIED, "Takeoff denied: already flying")
        est = self._estimate
        self._target = est.position.copy()
        self._target_yaw = est.euler[2]
        self._climb_to = self.home[2] - altitude
        if self._takeoff_mode == FlightMode.TAKEOFF:
            self._enter(FlightMode.TAKEOFF, keep_target=True)
        else:
            self._guided_takeoff = True
        self._say(6, f"Takeoff to {altitude:.2f} m")
        return Outcome(Result.ACCEPTED)

    def request_land(self) -> Outcome:
        return self.request_mode(FlightMode.LAND)

    def request_return(self) -> Outcome:
        return self.request_mode(FlightMode.RTL)

    def offboard_setpoint(self, position, yaw: float | None, velocity=None, acceleration=None,
                          yaw_rate: float | None = None) -> bool:
        """A setpoint from an offboard/guided stream; False if it is refused.

        position: NED, m; yaw: rad (None: keep the yaw; not finite: the same). Feed-forward, None
        when not given (flown as zero): velocity NED m/s, acceleration NED m/s^2, yaw_rate rad/s;
        with no yaw, a yaw rate turns the yaw target at that rate. Refused: a position outside the
        setpoint box, any feed-forward not finite, |velocity| > 20 m/s, |acceleration| > 30 m/s^2
        or |yaw rate| > 10 rad/s (_FEED_FORWARD_LIMIT_*)."""
        if position is None:
            return False
        p = np.asarray(position, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            return False
        if abs(p[0]) > _SETPOINT_LIMIT_XY or abs(p[1]) > _SETPOINT_LIMIT_XY:
            return False
        if not -_SETPOINT_LIMIT_UP <= p[2] <= _SETPOINT_LIMIT_DOWN:
            return False
        v = _feed_forward_vector(velocity, _FEED_FORWARD_LIMIT_VELOCITY)
        a = _feed_forward_vector(acceleration, _FEED_FORWARD_LIMIT_ACCELERATION)
        if v is _REFUSED or a is _REFUSED:
            return False
        if yaw_rate is not None:
            yaw_rate = float(yaw_rate)
            if not (math.isfinite(yaw_rate) and abs(yaw_rate) <= _FEED_FORWARD_LIMIT_YAW_RATE):
                return False
        if yaw is not None and not math.isfinite(yaw):
            yaw = None
        self.offboard = OffboardSignal(p, yaw, self._now, v, a, yaw_rate)
        if self.setpoint_listener is not None:
            self.setpoint_listener(p, yaw)
        if self.mode == FlightMode.GUIDED and not self._guided_takeoff:
            self._target = p.copy()
            self._guided_from_stream = True
            if yaw is not None:
                self._target_yaw = yaw
        return True

    # ---- the control period -------------------------------------------------------------------

    def tick(self, now: float, estimate: Estimate, ground_contact: bool) -> tuple[Setpoint, MotorState]:
        dt = max(0.0, now - self._now)
        self._now = now
        self._estimate = estimate
        if ground_contact and not self._ground_contact:
            self._contact_since = now
        self._ground_contact = ground_contact
        self._update_landed_state(now)
        if self.armed:
            self._auto_disarm(now)
        if self.armed:
            self._fly_mode(now, dt, estimate)
        setpoint = self.last_setpoint = self._setpoint()
        if not self.armed:
            return setpoint, MotorState.OFF
        ground = self.home[2] if self.home is not None else 0.0
        wants_air = self._target[2] < ground - _GROUND_MARGIN
        if self.landed_state == LandedState.ON_GROUND and not wants_air:
            return setpoint, MotorState.IDLE
        return setpoint, MotorState.FLY

    # ---- internals ----------------------------------------------------------------------------

    def preflight_check(self) -> str:
        """Why the vehicle's own pre-arm checks fail now, or "" (the SYS_STATUS pre-arm bit): what
        it needs whatever the mode, unlike arming_check."""
        est = self._estimate
        if est is None or not est.position_valid:
            return "no position estimate yet"
        if self._now < self.preflight_time:
            return "heading estimate not stable"
        return ""

    def arming_check(self) -> str:
        """Why arming would be refused now, or "" if it would pass."""
        preflight = self.preflight_check()
        if preflight:
            return preflight
        if self.mode == FlightMode.MANUAL:
            return "no RC pilot for manual mode; switch to a position mode"
        if self.mode in (FlightMode.LAND, FlightMode.RTL, FlightMode.TAKEOFF):
            return f"cannot arm in {self.mode.value} mode"
        if self.landed_state != LandedState.ON_GROUND:
            return "vehicle is not landed"
        return ""

    def _setpoint(self) -> Setpoint:
        if not self._flying_stream():
            return Setpoint(self._target.copy(), self._target_yaw)
        signal = self.offboard
        return Setpoint(
            self._target.copy(), self._target_yaw,
            _NO_FEED_FORWARD if signal.velocity is None else signal.velocity,
            _NO_FEED_FORWARD if signal.acceleration is None else signal.acceleration,
            0.0 if signal.yaw_rate is None else signal.yaw_rate,
            signal.feed_forward(),
        )

    def _flying_stream(self) -> bool:
        """Whether the autopilot flies the stream's last setpoint now, feed-forward and all."""
        if not self.armed or not self._offboard_fresh():
            return False
        if self.mode == FlightMode.OFFBOARD:
            return True
        return self.mode == FlightMode.GUIDED and self._guided_from_stream and not self._guided_takeoff

    def _enter(self, mode: FlightMode, keep_target: bool = False, failsafe: str = "") -> None:
        self.mode = mode
        self.failsafe_reason = failsafe
        self._failsafe_action_at = math.inf
        self._guided_takeoff = False
        self._guided_from_stream = False
        if not keep_target:
            self._hold_here()
        if mode == FlightMode.OFFBOARD and self.offboard.position is not None:
            self._target = self.offboard.position.copy()
            if self.offboard.yaw is not None:
                self._target_yaw = self.offboard.yaw
        if mode == FlightMode.RTL:
            self._rtl_phase = "climb"
        self._say(6, f"Mode {mode.value}")

    def _hold_here(self) -> None:
        self._guided_from_stream = False
        est = self._estimate
        if est is not None:
            self._target = est.position.copy()
            self._target_yaw = est.euler[2]
            if self.landed_state == LandedState.ON_GROUND and self.home is not None:
                self._target[2] = self.home[2]

    def _offboard_fresh(self) -> bool:
        return self._now - self.offboard.received_at <= self.parameters["COM_OF_LOSS_T"]

    def _fly_mode(self, now: float, dt: float, est: Estimate) -> None:
        if self.mode == FlightMode.OFFBOARD:
            if not self._offboard_fresh():
                self._failsafe("offboard setpoints lost")
                return
            self._target = self.offboard.position.copy()
            if self.offboard.yaw is not None:
                self._target_yaw = self.offboard.yaw
            else:
                self._turn_at_yaw_rate(dt)
        elif self.mode == FlightMode.GUIDED and self._flying_stream():
            if self.offboard.yaw is None:
                self._turn_at_yaw_rate(dt)
        elif self.mode == FlightMode.TAKEOFF or self._guided_takeoff:
            self._climb(dt)
        elif self.mode == FlightMode.LAND:
            if self.landed_state != LandedState.ON_GROUND:
                self._target[2] = min(self._target[2], est.position[2] + 0.3) + self.parameters["MPC_LAND_SPEED"] * dt
        elif self.mode == FlightMode.RTL:
            self._return(dt, est)
        elif self.mode == FlightMode.HOLD and now >= self._failsafe_action_at:
            self._failsafe_action_at = math.inf
            action = int(self.parameters["COM_OBL_RC_ACT"])
            if action == 3 and self.home is not None:
                self._say(4, "Failsafe: returning to launch")
                self._enter(FlightMode.RTL, failsafe=self.failsafe_reason)
            elif action == 4:
                self._say(4, "Failsafe: landing")
                self._enter(FlightMode.LAND, failsafe=self.failsafe_reason)

    def _turn_at_yaw_rate(self, dt: float) -> None:
        """A stream with a yaw rate but no yaw turns the yaw target (as PX4 integrates yawspeed)."""
        if self.offboard.yaw_rate is not None:
            self._target_yaw = _wrap_pi(self._target_yaw + self.offboard.yaw_rate * dt)

    def _climb(self, dt: float) -> None:
        self._target[2] = max(self._climb_to, self._target[2] - self.parameters["MPC_TKO_SPEED"] * dt)
        est = self._estimate
        if self._target[2] == self._climb_to and abs(est.position[2] - self._climb_to) < _TAKEOFF_DONE_TOLERANCE:
            self._say(6, "Takeoff complete")
            if self._guided_takeoff:
                self._guided_takeoff = False
            else:
                self._enter(FlightMode.HOLD, keep_target=True)

    def _return(self, dt: float, est: Estimate) -> None:
        home = self.home
        if self._rtl_phase == "climb":
            target_z = min(est.position[2], home[2] - self.parameters["RTL_RETURN_ALT"])
            self._target[2] = max(target_z, self._target[2] - self.parameters["MPC_TKO_SPEED"] * dt)
            if abs(est.position[2] - target_z) < 0.1:
                self._rtl_phase = "return"
        elif self._rtl_phase == "return":
            offset = home[:2] - self._target[:2]
            distance = float(np.hypot(*offset))
            step = self.parameters["MPC_XY_CRUISE"] * dt
            if distance <= step:
                self._target[:2] = home[:2]
                if float(np.hypot(*(home[:2] - est.position[:2]))) < 0.1:
                    self._rtl_phase = "land"
                    self._target_yaw = self.home_yaw
            else:
                self._target[:2] += offset / distance * step
        elif self.landed_state != LandedState.ON_GROUND:
            self._target[2] = min(self._target[2], est.position[2] + 0.3) + self.parameters["MPC_LAND_SPEED"] * dt

    def _failsafe(self, reason: str) -> None:
        self._say(2, f"Failsafe: {reason}, holding")
        self._enter(FlightMode.HOLD, failsafe=reason)
        self._failsafe_action_at = self._now + self.parameters["COM_FAIL_ACT_T"]

    def _update_landed_state(self, now: float) -> None:
        settled = self._ground_contact and now - self._contact_since >= _LANDED_DEBOUNCE
        if self.landed_state == LandedState.ON_GROUND:
            if not self._ground_contact and self.armed:
                self.landed_state = LandedState.TAKEOFF
                self._has_flown = True
        elif settled:
            self.landed_state = LandedState.ON_GROUND
            self._landed_at = now
            if self.mode in (FlightMode.LAND, FlightMode.RTL):
                self._say(6, "Landing detected")
        elif self.mode == FlightMode.LAND or (self.mode == FlightMode.RTL and self._rtl_phase == "land"):
            self.landed_state = LandedState.LANDING
        elif self.mode == FlightMode.TAKEOFF or self._guided_takeoff:
            self.landed_state = LandedState.TAKEOFF
        else:
            self.landed_state = LandedState.IN_AIR

    def _auto_disarm(self, now: float) -> None:
        if self.landed_state != LandedState.ON_GROUND:
            return
        if self._has_flown:
            delay = self.parameters["COM_DISARM_LAND"]
            if delay >= 0 and now - self._landed_at >= delay:
                self._disarm("auto-disarmed after landing")
        else:
            delay = self.parameters["COM_DISARM_PRFLT"]
            taking_off = self.mode == FlightMode.TAKEOFF or self._guided_takeoff
            if delay >= 0 and now - self._armed_at >= delay and not taking_off:
                self._disarm("auto-disarmed: no take-off after arming")

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.failsafe_reason = ""
        self._guided_takeoff = False
        self._failsafe_action_at = math.inf
        if self.mode in (FlightMode.LAND, FlightMode.RTL, FlightMode.TAKEOFF, FlightMode.OFFBOARD):
            self.mode = FlightMode.HOLD if self.personality.hold_after_disarm else self.mode
        self._say(6, f"Disarmed: {why}")

    def _refuse(self, result: Result, reason: str) -> Outcome:
        self._say(4, reason)
        return Outcome(result, reason)

    def _say(self, severity: int, text: str) -> None:
        self.messages.append(StatusMessage(severity, text))
        del self.messages[:-32]  # a ground station that never drains them must not grow memory


_REFUSED = object()


def _feed_forward_vector(value, limit: float):
    """`value` as a NED vector (None if not given), or _REFUSED if it is malformed, not finite or
    longer than `limit`."""
    if value is None:
        return None
    vector = np.asarray(value, dtype=float)
    if vector.shape != (3,) or not np.all(np.isfinite(vector)) or float(np.linalg.norm(vector)) > limit:
        return _REFUSED
    vector = vector.copy()
    vector.flags.writeable = False  # handed to every setpoint of the stream until the next one
    return vector


def _wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
