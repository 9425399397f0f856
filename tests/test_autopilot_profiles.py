"""The autopilot profiles: mode encodings round-trip, wanted modes report the autopilot's own names,
and a heartbeat picks the right autopilot profile (or the unknown one)."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from ilc_companion.link import autopilots
from ilc_companion.link.autopilots import PROFILES, UNKNOWN, for_autopilot, named

# Every mode the companion or the bundled SITL asks a vehicle for, by its wanted name.
WANTED = ("offboard", "guided", "hold", "position", "land", "rtl", "takeoff", "manual")


@pytest.mark.parametrize("autopilot_profile", [*PROFILES.values(), UNKNOWN], ids=lambda d: d.name)
@pytest.mark.parametrize("wanted", WANTED)
def test_every_wanted_mode_round_trips_through_do_set_mode_and_heartbeat(autopilot_profile, wanted):
    reported = autopilot_profile.reported_mode(wanted)
    assert autopilot_profile.mode_from_set_mode(autopilot_profile.set_mode_params(wanted)) == reported
    if autopilot_profile is not UNKNOWN:  # its heartbeats carry only numbers
        assert autopilot_profile.mode_name(autopilot_profile.custom_mode(wanted)) == reported


@pytest.mark.parametrize("autopilot_profile", PROFILES.values(), ids=lambda d: d.name)
def test_the_companion_mode_is_its_own_name_and_reported_as_such(autopilot_profile):
    assert autopilot_profile.reported_mode(autopilot_profile.companion_mode) == autopilot_profile.companion_mode
    companion = autopilot_profile.companion_mode
    assert autopilot_profile.mode_name(autopilot_profile.custom_mode(companion)) == companion


def test_px4_modes_are_what_its_heartbeat_and_do_set_mode_say():
    px4 = named("px4")
    assert px4.set_mode_params("offboard") == (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
    assert px4.set_mode_params("hold") == (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3)
    assert px4.custom_mode("land") == 4 << 16 | 6 << 24
    assert px4.mode_name(4 << 16 | 1 << 24) == "ready"  # not in pymavlink's table
    assert px4.mode_name(3 << 16 | 9 << 24) == "position"  # a sub mode counts only in AUTO
    assert px4.mode_name(4 << 16 | 99 << 24) == "auto-99"
    assert px4.mode_name(42 << 16) == "px4-42"
    assert px4.reported_mode("hold") == "hold" and px4.reported_mode("guided") == "offboard"


def test_arducopter_reports_its_own_names_for_the_wanted_modes():
    copter = named("ardupilot")
    assert [copter.reported_mode(m) for m in ("hold", "position", "offboard", "takeoff", "manual")] == \
        ["brake", "loiter", "guided", "guided", "stabilize"]
    assert copter.set_mode_params("hold") == (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 17, 0)
    assert copter.mode_name(4) == "guided" and copter.mode_name(17) == "brake"
    assert copter.mode_name(200) == "copter-200"


@pytest.mark.parametrize("autopilot_profile", [*PROFILES.values(), UNKNOWN], ids=lambda d: d.name)
@pytest.mark.parametrize("params", [(0, 4, 3), (1, math.nan, 0), (1, 4.5, 0), (math.inf, 4, 3), (1, 250, 0)])
def test_do_set_mode_without_the_custom_bit_or_whole_known_numbers_names_no_mode(autopilot_profile, params):
    assert autopilot_profile.mode_from_set_mode(params) is None


def test_px4_do_set_mode_needs_a_whole_sub_mode_only_in_auto():
    px4 = named("px4")
    assert px4.mode_from_set_mode((1, 3, math.nan)) == "position"
    assert px4.mode_from_set_mode((1, 4, math.nan)) is None


def test_unknown_wanted_modes_are_refused_before_anything_is_sent():
    for autopilot_profile in PROFILES.values():
        with pytest.raises(KeyError):
            autopilot_profile.set_mode_params("no-such-mode")


def test_take_off_altitude_is_amsl_on_px4_and_above_home_on_arducopter():
    assert named("px4").takeoff_params(1.5, 852.0)[6] == 853.5
    assert math.isnan(named("px4").takeoff_params(1.5, None)[6])  # PX4 then climbs to MIS_TAKEOFF_ALT
    assert named("ardupilot").takeoff_params(1.5, 852.0)[6] == 1.5
    assert named("px4").takeoff_altitude_amsl and not named("ardupilot").takeoff_altitude_amsl


def test_arming_modes():
    px4, copter = named("px4"), named("ardupilot")
    assert px4.mode_before_arming("offboard") == "hold"  # PX4 does not arm in offboard without a stream
    assert px4.mode_before_arming("hold") is None
    assert copter.mode_before_arming("stabilize") == "guided"  # ArduCopter takes off in GUIDED
    assert copter.mode_before_arming("guided") is None


def test_only_arducopter_must_be_asked_for_its_stream_groups():
    assert named("ardupilot").stream_groups and "EKF_STATUS_REPORT" in named("ardupilot").extra_telemetry_hz
    assert "POSITION_TARGET_LOCAL_NED" in named("ardupilot").extra_telemetry_hz  # GUIDED's echo, only when asked
    assert not named("px4").stream_groups and not named("px4").extra_telemetry_hz


def test_a_heartbeat_picks_its_autopilot_profile_and_an_unknown_autopilot_gets_the_unknown_one():
    assert for_autopilot(mavlink.MAV_AUTOPILOT_PX4) is named("px4")
    assert for_autopilot(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA) is named("ardupilot")
    claimed = {autopilot for autopilot_profile in PROFILES.values() for autopilot in autopilot_profile.autopilots}
    unclaimed = for_autopilot(min(set(range(256)) - claimed))
    assert unclaimed is UNKNOWN and unclaimed.name == "unknown"
    assert unclaimed.mode_name(1234) == "custom-1234"
    assert unclaimed.companion_mode == "offboard"  # commanded the PX4 way


def test_no_two_autopilot_profiles_claim_one_autopilot_and_names_are_unique():
    claimed = [autopilot for autopilot_profile in PROFILES.values() for autopilot in autopilot_profile.autopilots]
    assert len(claimed) == len(set(claimed))
    assert len(PROFILES) == len(autopilots.REGISTERED) and {"px4", "ardupilot"} <= set(PROFILES)


def test_an_unregistered_name_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown autopilot profile 'no-such'; choose one of px4, ardupilot"):
        named("no-such")


def test_the_companion_never_imports_the_sitl():
    import pathlib
    import re

    package = pathlib.Path(autopilots.__file__).parents[2]
    offenders = [str(path) for path in package.rglob("*.py")
                 if re.search(r"^\s*(from|import) sitl\b", path.read_text(), re.MULTILINE)]
    assert offenders == []
