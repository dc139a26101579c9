"""MAVSDK-Python (``mavsdk==4.1.0``, the native binding with its own libcmavsdk) flies our sitl
in ``--stock-px4`` as it flies PX4: arm, take off, OFFBOARD position setpoints, land.

Set up as tests/test_mavsdk.py sets up its ArduPilot flights (its ``run`` and ``first`` are
used here): MAVSDK listens on ``udpin://127.0.0.1:PORT``, the vehicle sends to it, the sim runs
at a modest speed-up because MAVSDK's timeouts are wall-clock. What MAVSDK does with a PX4
vehicle, as seen on the wire: it knows it from the heartbeat's autopilot (PX4), decodes its
modes from main and sub mode, reads and sets parameters bytewise (set_takeoff_altitude is
MIS_TAKEOFF_ALT), takes off with NAV_TAKEOFF (its param7 NaN: the altitude is the parameter's),
streams the offboard setpoint at 20 Hz of wall time once one is set and then asks for OFFBOARD
(main mode 6), and leaves OFFBOARD for Hold (AUTO.LOITER) on ``offboard.stop()``.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from mavclient import SitlProcess, free_udp_port
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync
from test_mavsdk import first, run

SPEEDUP = 3.0  # MAVSDK's 20 Hz wall setpoints are 6.7 Hz of sim time: above PX4's 2 Hz
SYSID = 4
GOAL = (5.0, 0.0, -3.0)  # NED m of the vehicle's own origin, where it booted: 5 m north


@dataclass
class Px4Drone:
    """One discovered vehicle and the MAVSDK plugins the test uses."""

    system: object
    action: ActionAsync
    offboard: OffboardAsync
    telemetry: TelemetryAsync


@contextlib.asynccontextmanager
async def px4_with_mavsdk(tmp: Path) -> AsyncIterator[Px4Drone]:
    """A ``--stock-px4`` sitl process and a MAVSDK instance connected to it; both ended on
    exit. Skipped only when MAVSDK's library cannot start here."""
    port = free_udp_port()
    try:
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    except OSError as exc:  # libcmavsdk not loadable on this machine
        pytest.skip(f"MAVSDK cannot start: {exc}")
    sitl = None
    try:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        sitl = SitlProcess(
            tmp, sysid=SYSID, speedup=SPEEDUP, die_with_parent=True,
            extra=["--stock-px4", "--mavlink", f"udpout:127.0.0.1:{port}"],
        )  # fmt: skip
        system = await sdk.first_autopilot(timeout_s=30.0)
        assert system is not None, f"MAVSDK discovered no autopilot; sitl log:\n{_log(sitl)}"
        yield Px4Drone(system, ActionAsync(system), OffboardAsync(system), TelemetryAsync(system))
    finally:
        try:
            sdk.destroy()
        finally:
            if sitl is not None:
                sitl.close()


def _log(sitl: SitlProcess) -> str:
    return sitl.log.read_text()[-3000:] if sitl.log.exists() else ""


def _stopped_at(pv, goal: tuple[float, float, float]) -> bool:
    """A PositionVelocityNed within 0.3 m of ``goal`` and slower than 0.3 m/s."""
    p, v = pv.position, pv.velocity
    here = (p.north_m, p.east_m, p.down_m)
    return math.dist(here, goal) < 0.3 and math.hypot(v.north_m_s, v.east_m_s, v.down_m_s) < 0.3


def test_arm_takeoff_offboard_north_and_land(tmp_path):
    """Health, arm in Hold, take off (AUTO.TAKEOFF, then Hold at MIS_TAKEOFF_ALT), OFFBOARD
    with a position setpoint, 5 m north, offboard.stop (Hold), land, disarmed on the ground."""

    async def body():
        async with px4_with_mavsdk(tmp_path) as drone:
            t = drone.telemetry
            assert await drone.system.autopilot_type() == Autopilot.PX4
            assert await first(t.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 10.0,
                               "Hold at boot")  # fmt: skip
            await first(t.subscribe_health(),
                        lambda h: h.is_armable and h.is_local_position_ok
                        and h.is_home_position_ok, 40.0, "health ok and armable")  # fmt: skip
            await t.set_rate_position_velocity_ned(10.0)

            await drone.action.arm()
            assert await first(t.subscribe_armed(), bool, 5.0, "armed")
            await drone.action.set_takeoff_altitude(3.0)  # MIS_TAKEOFF_ALT
            await drone.action.takeoff()
            await first(t.subscribe_flight_mode(), lambda m: m == FlightMode.TAKEOFF, 5.0,
                        "AUTO.TAKEOFF")  # fmt: skip
            await first(t.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 30.0,
                        "Hold after the take-off")  # fmt: skip
            top = await first(t.subscribe_position_velocity_ned(), lambda pv: True, 5.0, "NED")
            assert -top.position.down_m == pytest.approx(3.0, abs=0.5), top

            await drone.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -3.0, 0.0))
            await drone.offboard.start()
            await first(t.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5.0,
                        "OFFBOARD")  # fmt: skip
            await drone.offboard.set_position_ned(PositionNedYaw(*GOAL, 0.0))
            await first(t.subscribe_position_velocity_ned(), lambda pv: _stopped_at(pv, GOAL),
                        30.0, "5 m north in OFFBOARD")  # fmt: skip
            await drone.offboard.stop()
            await first(t.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 5.0,
                        "Hold after offboard.stop")  # fmt: skip

            await drone.action.land()
            await first(t.subscribe_flight_mode(), lambda m: m == FlightMode.LAND, 5.0, "LAND")
            await first(t.subscribe_armed(), lambda a: not a, 60.0, "disarmed after landing")
            assert await t.landed_state() == LandedState.ON_GROUND
            down = await first(t.subscribe_position_velocity_ned(), lambda pv: True, 5.0, "NED")
            assert math.hypot(down.position.north_m - GOAL[0], down.position.east_m) < 0.5, down
            assert abs(down.position.down_m) < 0.3, down

    run(body(), timeout_s=120.0)
