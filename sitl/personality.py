"""The autopilots this SITL can pretend to be (`--autopilot`), each in one place.

A personality is the companion's own `AutopilotProfile` object (its modes on the wire, take-off and
telemetry conventions, which the SITL must speak exactly as the companion reads them) plus what
the simulated vehicle does differently as that autopilot: how it boots, refuses and disarms, and
the HEARTBEAT and AUTOPILOT_VERSION details of its firmware. Mode names here are the companion's
wanted names, which are the values of `sitl.commander.FlightMode`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from ilc_companion.link.autopilots import AutopilotProfile, named

_CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
_STABILIZE = mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
_GUIDED = mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
_AUTO = mavlink.MAV_MODE_FLAG_AUTO_ENABLED
_MANUAL_INPUT = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED

_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
)


def _version(major: int, minor: int, patch: int) -> int:
    return major << 24 | minor << 16 | patch << 8 | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL


@dataclass(frozen=True)
class Personality:
    autopilot_profile: AutopilotProfile
    # -- the vehicle (sitl.commander) --
    boot_mode: str
    prearm_refusal: int  # the MAV_RESULT of an arm a failed pre-arm check refuses
    prearm_text: str  # its STATUSTEXT, "{}" the failed check
    hold_after_disarm: bool  # whether it leaves land/rtl/takeoff/offboard for hold on disarming
    # s of the estimator's first good fixes before it reports a position
    estimator_convergence_time: float
    # s after boot during which the pre-arm checks fail although a position is reported
    preflight_time: float
    # -- its MAVLink (sitl.mavlink_endpoint) --
    prearm_verdict_per_mode: bool  # whether the SYS_STATUS pre-arm bit judges the current mode too
    streams_when_asked: bool  # it streams only its unasked streams until a client asks for more
    acks_set_mode: bool  # it answers SET_MODE with a COMMAND_ACK whose command is the message id
    force_arm: frozenset  # COMPONENT_ARM_DISARM param2 values that force (dis)arming
    params_bytewise: bool  # integer parameters' bits in the float field (PX4), or a C cast
    capabilities: int  # AUTOPILOT_VERSION
    flight_sw_version: int
    base_mode: int  # HEARTBEAT base_mode without the armed bit, in every mode but these:
    base_mode_of: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.autopilot_profile.name

    def heartbeat_base_mode(self, mode: str) -> int:
        return self.base_mode_of.get(mode, self.base_mode)


PX4 = Personality(
    named("px4"),
    boot_mode="hold",  # without an RC
    prearm_refusal=mavlink.MAV_RESULT_TEMPORARILY_REJECTED, prearm_text="Arming denied: {}",
    hold_after_disarm=True,
    estimator_convergence_time=1.0,
    # PX4 reports a position before its pre-arm checks pass (its yaw estimate settles about 5 s
    # after boot: "heading estimate not stable") and answers an early arm "temporarily rejected".
    preflight_time=5.0,
    prearm_verdict_per_mode=True,  # no RC: manual fails
    streams_when_asked=False, acks_set_mode=False,
    force_arm=frozenset({21196.0}),
    params_bytewise=True,
    capabilities=_CAPABILITIES | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
    flight_sw_version=_version(1, 14, 0),
    # as PX4's commander computes it
    base_mode=_CUSTOM | _AUTO | _GUIDED | _STABILIZE,
    base_mode_of={"manual": _CUSTOM | _MANUAL_INPUT | _STABILIZE,
                  "position": _CUSTOM | _MANUAL_INPUT | _STABILIZE | _GUIDED},
)

ARDUCOPTER = Personality(
    named("ardupilot"),
    boot_mode="manual",  # STABILIZE
    prearm_refusal=mavlink.MAV_RESULT_FAILED, prearm_text="PreArm: {}",
    hold_after_disarm=False,
    estimator_convergence_time=3.0,  # its EKF is slower to report a position
    preflight_time=0.0,
    # whether the mode can arm is checked when arming, so a client switches to GUIDED then
    prearm_verdict_per_mode=False,
    # its SRn_/MAVn_ rates are 0 on a port no ground station configured
    streams_when_asked=True, acks_set_mode=True,
    force_arm=frozenset({21196.0, 2989.0}),  # 2989 forces arming, 21196 disarming
    params_bytewise=False,
    capabilities=_CAPABILITIES | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
    flight_sw_version=_version(4, 5, 0),
    # as ArduCopter's GCS_MAVLINK computes it
    base_mode=_CUSTOM | _MANUAL_INPUT | _STABILIZE | _GUIDED,
    base_mode_of={"manual": _CUSTOM | _MANUAL_INPUT | _STABILIZE},
)

PERSONALITIES = {personality.name: personality for personality in (PX4, ARDUCOPTER)}
