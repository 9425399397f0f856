"""MAVSDK 4.x (the native ctypes binding, asyncio wrapper) flies the SITL: Action arm / take-off /
land, Telemetry (position_velocity_ned, attitude, armed, flight_mode, health, landed_state) and
Offboard set_position_ned / start / stop.

MAVSDK's own timeouts are wall-clock (0.5 s per command ACK, 3 s without heartbeat drops the
vehicle; its offboard re-send is 20 Hz of wall time), so the SITL runs at 4x real time here;
pytest-asyncio is not needed: asyncio.run().
"""

import asyncio
import math

from sitl_process import SitlProcess, free_udp_port

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync
import pytest  # noqa: E402


pytestmark = pytest.mark.sitl  # every test here flies the bundled SITL

SPEED = 4
TARGET = PositionNedYaw(1.0, 0.5, -1.0, 30.0)


async def first(subscription, predicate, timeout, what):
    """The first value of an async-generator subscription satisfying predicate (wall timeout)."""
    seen = []

    async def scan():
        async for value in subscription:
            seen.append(value)
            if predicate(value):
                return value

    try:
        return await asyncio.wait_for(scan(), timeout)
    except asyncio.TimeoutError:
        last = seen[-1] if seen else None
        raise AssertionError(f"timed out after {timeout} s waiting for {what}; last value {last}") from None
    finally:
        await subscription.aclose()


def distance(pvn, target) -> float:
    p = pvn.position
    return math.dist((p.north_m, p.east_m, p.down_m), (target.north_m, target.east_m, target.down_m))


async def fly(port: int) -> dict:
    facts = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://0.0.0.0:{port}")
        system = await mavsdk.first_autopilot(timeout_s=20.0)
        assert system is not None, "MAVSDK found no autopilot"
        action, telemetry, offboard = ActionAsync(system), TelemetryAsync(system), OffboardAsync(system)

        health = await first(telemetry.subscribe_health(),
                             lambda h: h.is_local_position_ok and h.is_armable, 20, "health ok and armable")
        facts["health"] = health
        assert await telemetry.armed() is False
        await first(telemetry.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 10, "on ground")
        await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 10, "boot mode Hold")
        facts["takeoff_altitude"] = await action.get_takeoff_altitude()  # MIS_TAKEOFF_ALT via params

        await action.arm()
        await first(telemetry.subscribe_armed(), bool, 5, "armed")
        modes = []

        async def watch_modes():
            async for mode in telemetry.subscribe_flight_mode():
                if not modes or modes[-1] != mode:
                    modes.append(mode)

        watcher = asyncio.ensure_future(watch_modes())
        await action.takeoff()
        pvn = await first(telemetry.subscribe_position_velocity_ned(), lambda p: p.position.down_m < -0.95,
                          20, "climbed to about 1 m")
        await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 10, "Hold after take-off")
        await first(telemetry.subscribe_landed_state(), lambda s: s == LandedState.IN_AIR, 10, "in air")
        await asyncio.sleep(2.0 / SPEED)  # 2 s simulated
        pvn = await telemetry.position_velocity_ned()
        facts["after_takeoff"] = pvn
        euler = await first(telemetry.subscribe_attitude_euler(), lambda e: True, 5, "attitude euler")
        quaternion = await first(telemetry.subscribe_attitude_quaternion(), lambda q: True, 5, "quaternion")
        facts["hover_attitude"] = (euler, quaternion)

        # Offboard: a setpoint first, then start; MAVSDK keeps streaming it at 20 Hz (wall).
        await offboard.set_position_ned(TARGET)
        await offboard.start()
        await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5, "Offboard mode")
        facts["offboard_active"] = await offboard.is_active()
        pvn = await first(telemetry.subscribe_position_velocity_ned(), lambda p: distance(p, TARGET) < 0.15,
                          20, f"within 0.15 m of {TARGET}")
        await asyncio.sleep(8.0 / SPEED)  # 8 s simulated: settle
        facts["offboard_settled"] = await telemetry.position_velocity_ned()
        facts["offboard_attitude"] = await telemetry.attitude_euler()
        facts["mode_in_offboard"] = await telemetry.flight_mode()

        await offboard.stop()  # MAVSDK puts the vehicle in Hold
        await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 5, "Hold after stop")
        facts["offboard_active_after_stop"] = await offboard.is_active()
        await asyncio.sleep(3.0 / SPEED)  # 3 s simulated
        facts["held"] = await telemetry.position_velocity_ned()

        await action.land()
        await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.LAND, 5, "Land mode")
        await first(telemetry.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 20, "landed")
        facts["landed"] = await telemetry.position_velocity_ned()
        await first(telemetry.subscribe_armed(), lambda armed: not armed, 10, "auto-disarm")
        watcher.cancel()
        facts["modes"] = modes
    return facts


def test_mavsdk_flight():
    port = free_udp_port()
    with SitlProcess(api_port=port, speed=SPEED, wind="calm", seed=0) as sitl:
        facts = asyncio.run(asyncio.wait_for(fly(port), 90))
        assert sitl.alive()

    assert facts["health"].is_home_position_ok or facts["health"].is_global_position_ok
    assert facts["takeoff_altitude"] == 1.0
    assert FlightMode.TAKEOFF in facts["modes"], facts["modes"]
    assert abs(facts["after_takeoff"].position.down_m + 1.0) < 0.08
    assert math.hypot(facts["after_takeoff"].position.north_m, facts["after_takeoff"].position.east_m) < 0.05
    euler, quaternion = facts["hover_attitude"]
    assert abs(euler.roll_deg) < 3 and abs(euler.pitch_deg) < 3
    assert math.isclose(math.hypot(quaternion.w, quaternion.x, quaternion.y, quaternion.z), 1.0, abs_tol=1e-3)
    assert facts["offboard_active"] is True
    settled = facts["offboard_settled"]
    assert distance(settled, TARGET) < 0.08, settled.position
    assert math.hypot(settled.velocity.north_m_s, settled.velocity.east_m_s, settled.velocity.down_m_s) < 0.1
    assert abs(facts["offboard_attitude"].yaw_deg - TARGET.yaw_deg) < 3, facts["offboard_attitude"]
    assert facts["mode_in_offboard"] == FlightMode.OFFBOARD
    assert facts["offboard_active_after_stop"] is False
    assert distance(facts["held"], TARGET) < 0.1, facts["held"].position
    landed = facts["landed"].position
    assert math.hypot(landed.north_m - TARGET.north_m, landed.east_m - TARGET.east_m) < 0.1
    assert abs(landed.down_m) < 0.05
