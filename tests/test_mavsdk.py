"""The real modern client, MAVSDK-Python (``mavsdk==4.1.0``: the native binding that carries its
own libcmavsdk, no mavsdk_server), flying our sitl as it flies ArduCopter.

Each test starts one ``python -m sitl`` process. MAVSDK listens on ``udpin://127.0.0.1:PORT``
and the vehicle sends to it (``--mavlink udpout:127.0.0.1:PORT``): MAVSDK's own ``udpout``
binds 0.0.0.0, its ``udpin`` binds the loopback address it is given. MAVSDK's timeouts are
wall-clock (0.5 s per try), so the sim runs at a modest speed-up.

What MAVSDK 4.1.0 expects of an ArduPilot vehicle (read from its source, checked on the wire):
health from SYS_STATUS bits (gyro, accel, mag, GPS present+healthy; PREARM_CHECK healthy = armable)
and from the first HOME_POSITION; get_param_int only for INT8/16/32 PARAM_VALUEs, and a set is
done when PARAM_VALUE echoes the same type and value; AUTOPILOT_VERSION must carry the MISSION_INT
capability or mission_raw refuses to transfer; goto_location is DO_REPOSITION as COMMAND_INT
(frame GLOBAL, AMSL, CHANGE_MODE flag) after a switch to GUIDED; start_mission is DO_SET_MODE AUTO
then MAV_CMD_MISSION_START; "Hold" is BRAKE, and arm() switches to it first from AUTO, RTL or LAND.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from mavclient import SitlProcess, free_udp_port
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError, ParamResult
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

from protocol.frames import geodetic_from_ned, ned_from_geodetic
from protocol.mavlink import mavlink as mav
from sitl.control import ControllerGains

SPEEDUP = 3.0
SYSID = 3  # not 1, so that SYSID_THISMAV == sysid says something
GCS_SYSID = 255  # the vehicle's SYSID_MYGCS default, as a GCS operator would set MAVSDK up
WP_RADIUS_M = 2.0  # ArduCopter's WPNAV_RADIUS default (200 cm)


@dataclass
class Drone:
    """One discovered vehicle and the MAVSDK plugins the tests use."""

    system: object
    action: ActionAsync
    telemetry: TelemetryAsync
    param: ParamAsync
    mission: MissionRawAsync


@contextlib.asynccontextmanager
async def flying_with_mavsdk(
    tmp: Path, sysid: int = SYSID, gcs_sysid: int | None = GCS_SYSID
) -> AsyncIterator[Drone]:
    """A sitl process and a MAVSDK instance connected to it; both ended on exit.

    ``gcs_sysid`` None keeps MAVSDK's own ground-station id (245), as a new user has it.

    SitlProcess gives the vehicle ``--mavlink udpin:...`` first; the later ``--mavlink`` wins."""
    port = free_udp_port()
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    if gcs_sysid is not None:
        config.system_id = gcs_sysid
    sdk = Mavsdk(config)
    sitl = None
    try:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        sitl = SitlProcess(
            tmp, sysid=sysid, speedup=SPEEDUP, extra=["--mavlink", f"udpout:127.0.0.1:{port}"],
            die_with_parent=True,  # libcmavsdk can abort this process (see test_rearm_after_land)
        )  # fmt: skip
        system = await sdk.first_autopilot(timeout_s=30.0)
        assert system is not None, f"MAVSDK discovered no autopilot; sitl log:\n{_log(sitl)}"
        yield Drone(
            system,
            ActionAsync(system),
            TelemetryAsync(system),
            ParamAsync(system),
            MissionRawAsync(system),
        )
    finally:
        try:
            sdk.destroy()
        finally:
            if sitl is not None:
                sitl.close()


def _log(sitl: SitlProcess) -> str:
    return sitl.log.read_text()[-3000:] if sitl.log.exists() else ""


def run(coro, timeout_s: float = 240.0):
    """Run one async test body with a wall-clock limit."""

    async def bounded():
        async with asyncio.timeout(timeout_s):
            return await coro

    return asyncio.run(bounded())


async def first(stream, predicate: Callable[[object], bool], timeout_s: float, what: str):
    """The first item of a MAVSDK subscription that satisfies ``predicate`` (wall timeout)."""
    last = None
    async with contextlib.aclosing(stream) as items:
        try:
            async with asyncio.timeout(timeout_s):
                async for item in items:
                    last = item
                    if predicate(item):
                        return item
        except TimeoutError:
            pass
    raise AssertionError(f"{what}: not within {timeout_s} s wall; last value {last}")


class Background:
    """Every item of a MAVSDK subscription, kept (as ``keep`` maps it; None drops it) by a task
    from the moment this object is made (``await started()`` before acting)."""

    def __init__(self, stream, keep: Callable[[object], object]) -> None:
        self.items: list = []
        self._task = asyncio.create_task(self._collect(stream, keep))

    async def _collect(self, stream, keep) -> None:
        async with contextlib.aclosing(stream) as items:
            async for item in items:
                kept = keep(item)
                if kept is not None:
                    self.items.append(kept)

    async def started(self) -> None:
        await asyncio.sleep(0)  # the task subscribes at its first step

    def last(self):
        assert self.items, "nothing received"
        return self.items[-1]

    async def until(self, predicate: Callable[[object], bool], timeout_s: float, what: str):
        """The first kept item satisfying ``predicate``, waiting up to ``timeout_s`` wall."""
        try:
            async with asyncio.timeout(timeout_s):
                while True:
                    hit = next((i for i in self.items if predicate(i)), None)
                    if hit is not None:
                        return hit
                    await asyncio.sleep(0.05)
        except TimeoutError:
            last = self.items[-1] if self.items else None
            raise AssertionError(f"{what}: not within {timeout_s} s wall; last {last}") from None

    async def stop(self) -> None:
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task


def _track(drone: Drone, home: tuple[float, float, float]) -> Background:
    """Every GLOBAL_POSITION_INT MAVSDK delivers, as NED metres from home."""
    return Background(
        drone.telemetry.subscribe_position(),
        lambda p: None if math.isnan(p.latitude_deg) else _ned(home, p),
    )


def _ned(home: tuple[float, float, float], p) -> tuple[float, float, float]:
    """A MAVSDK Position (GLOBAL_POSITION_INT) as NED metres from ``home``."""
    return ned_from_geodetic(home, p.latitude_deg, p.longitude_deg, p.absolute_altitude_m)


def _horizontal(a, b) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def _distance(a, b) -> float:
    return math.dist(a, b)


async def _home(drone: Drone) -> tuple[float, float, float]:
    h = await first(
        drone.telemetry.subscribe_home(),
        lambda h: not math.isnan(h.latitude_deg),
        20.0,
        "HOME_POSITION",
    )
    return h.latitude_deg, h.longitude_deg, h.absolute_altitude_m


async def _wait_ready(drone: Drone):
    """Health as a MAVSDK user waits for it: all ok and armable in one report."""
    return await first(
        drone.telemetry.subscribe_health(),
        lambda h: h.is_armable and _all_ok(h),
        40.0,
        "health all ok and armable",
    )


def _all_ok(h) -> bool:
    return (
        h.is_gyrometer_calibration_ok
        and h.is_accelerometer_calibration_ok
        and h.is_magnetometer_calibration_ok
        and h.is_local_position_ok
        and h.is_global_position_ok
        and h.is_home_position_ok
    )


def _socket_inodes() -> set[str]:
    out = set()
    for fd in os.listdir("/proc/self/fd"):
        with contextlib.suppress(OSError):
            target = os.readlink(f"/proc/self/fd/{fd}")
            if target.startswith("socket:["):
                out.add(target[8:-1])
    return out


def _local_addresses(inodes: set[str]) -> dict[str, list[str]]:
    """{'udp': [...], 'tcp': [...]} local addresses (hex ip:port) of these socket inodes."""
    found: dict[str, list[str]] = {"udp": [], "tcp": [], "udp6": [], "tcp6": []}
    for kind in found:
        with open(f"/proc/net/{kind}") as f:
            for line in f.readlines()[1:]:
                cols = line.split()
                if cols[9] in inodes:
                    found[kind].append(cols[1])
    return found


# -- tests -------------------------------------------------------------------------------


def test_discovery_sockets_and_typed_params(tmp_path):
    """Discovery as ArduPilot; only loopback UDP sockets; parameters read with their types."""

    async def body():
        before = _socket_inodes()
        async with flying_with_mavsdk(tmp_path) as drone:
            assert await drone.system.get_system_id() == SYSID
            assert await drone.system.autopilot_type() == Autopilot.ARDUPILOT
            assert await drone.system.has_autopilot()

            sockets = _local_addresses(_socket_inodes() - before)
            assert sockets["udp"], "MAVSDK's socket not found"
            assert all(a.startswith("0100007F:") for a in sockets["udp"]), sockets  # 127.0.0.1
            assert not sockets["tcp"] and not sockets["tcp6"] and not sockets["udp6"], sockets

            assert await drone.param.get_param_int("SYSID_THISMAV") == SYSID
            assert await drone.param.get_param_int("ANGLE_MAX") == 3000
            kp = await drone.param.get_param_float("PSC_KP")
            assert kp == pytest.approx(ControllerGains().kp, rel=1e-6)
            with pytest.raises(ParamError) as wrong:
                await drone.param.get_param_float("SYSID_THISMAV")
            assert wrong.value.result == ParamResult.WRONG_TYPE
            with pytest.raises(ParamError) as wrong:
                await drone.param.get_param_int("PSC_KP")
            assert wrong.value.result == ParamResult.WRONG_TYPE

            await drone.param.set_param_int("RTL_ALT", 2500)  # AP_Int32, cm
            assert await drone.param.get_param_int("RTL_ALT") == 2500
            await drone.param.set_param_float("FENCE_ALT_MAX", 80.5)  # AP_Float, m
            assert await drone.param.get_param_float("FENCE_ALT_MAX") == pytest.approx(80.5)

            everything = await drone.param.get_all_params()
            ints = {p.name: p.value for p in everything.int_params}
            floats = {p.name: p.value for p in everything.float_params}
            assert ints["SYSID_THISMAV"] == SYSID and ints["RTL_ALT"] == 2500
            assert floats["FENCE_ALT_MAX"] == pytest.approx(80.5)
            assert "PSC_KP" in floats and "PSC_KP" not in ints

    run(body())


def test_health_then_arm_at_once(tmp_path):
    """A client that waits for health_all_ok and is_armable, then arms, is accepted at once;
    home is never reported before the global position is good. MAVSDK as it comes (GCS id 245)."""

    async def body():
        async with flying_with_mavsdk(tmp_path, gcs_sysid=None) as drone:
            seen = []

            def record(h):
                seen.append(h)
                return h.is_armable and _all_ok(h)

            await first(drone.telemetry.subscribe_health(), record, 40.0, "health ok, armable")
            await drone.action.arm()  # raises ActionError(COMMAND_DENIED) if refused
            assert await first(drone.telemetry.subscribe_armed(), bool, 5.0, "armed")
            early_home = [h for h in seen if h.is_home_position_ok and not h.is_global_position_ok]
            assert not early_home, f"home reported before position: {early_home[0]}"
            await drone.action.disarm()
            await first(drone.telemetry.subscribe_armed(), lambda a: not a, 5.0, "disarmed")

    run(body())


def _item(
    seq, command, x, y, z, p1=0.0, p3=0.0, frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT
) -> MissionItem:
    """A mission item as a GCS uploads it to ArduPilot: item 0 (home) is the current one; z in
    metres above home unless ``frame`` says otherwise."""
    return MissionItem(
        seq=seq, frame=frame, command=command, current=1 if seq == 0 else 0,
        autocontinue=1, param1=p1, param2=0.0, param3=p3, param4=0.0,
        x=x, y=y, z=z, mission_type=0,
    )  # fmt: skip


def _at(home, n: float, e: float, up: float) -> tuple[int, int, float]:
    """x, y (1e-7 deg) and z (m above home) of a point N/E metres from home."""
    lat, lon, _ = geodetic_from_ned(home, n, e, 0.0)
    return round(lat * 1e7), round(lon * 1e7), up


def _home_item(home) -> MissionItem:
    x, y, _ = _at(home, 0.0, 0.0, 0.0)
    return _item(0, mav.MAV_CMD_NAV_WAYPOINT, x, y, home[2], frame=mav.MAV_FRAME_GLOBAL)


def _mission(home: tuple[float, float, float]) -> tuple[list[MissionItem], list]:
    """Home, take-off to 8 m, three waypoints and a 3 s loiter; returns (items, NED targets of
    items 1..N, with None for the take-off's horizontal position)."""

    def at(n, e, up):
        return _at(home, n, e, up)

    targets = [(None, 8.0), ((15.0, 0.0), 8.0), ((15.0, 12.0), 10.0), ((0.0, 12.0), 8.0),
               ((0.0, 0.0), 6.0)]  # fmt: skip
    items = [
        _home_item(home),
        _item(1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 8.0),
        _item(2, mav.MAV_CMD_NAV_WAYPOINT, *at(15.0, 0.0, 8.0)),
        _item(3, mav.MAV_CMD_NAV_WAYPOINT, *at(15.0, 12.0, 10.0)),
        # 3 s; param3 1 = clockwise, the form ArduCopter gives back for any param3 >= 0
        _item(4, mav.MAV_CMD_NAV_LOITER_TIME, *at(0.0, 12.0, 8.0), 3, 1),
        _item(5, mav.MAV_CMD_NAV_WAYPOINT, *at(0.0, 0.0, 6.0)),
    ]
    return items, targets


async def _finished(drone: Drone, timeout_s: float = 5.0) -> None:
    """Wait until MAVSDK's is_mission_finished() (it reads MISSION_CURRENT.mission_state)."""
    async with asyncio.timeout(timeout_s):
        while not await drone.mission.is_mission_finished():
            await asyncio.sleep(0.1)


def _fields(i: MissionItem) -> tuple:
    """What a download must give back (``current`` is the vehicle's, not ours)."""
    return (i.seq, i.frame, i.command, i.autocontinue, i.param1, i.param2, i.param3, i.param4,
            i.x, i.y, round(i.z, 2), i.mission_type)  # fmt: skip


def test_takeoff_goto_mission_land(tmp_path):
    """The whole MAVSDK flow: health, arm, takeoff, goto_location, mission_raw upload and
    download, start_mission (AUTO) to the end, land, disarmed."""

    async def body():
        async with flying_with_mavsdk(tmp_path) as drone:
            t = drone.telemetry
            await _wait_ready(drone)
            home = await _home(drone)
            track = _track(drone, home)
            await track.started()
            try:
                await drone.action.arm()
                await drone.action.set_takeoff_altitude(5.0)
                await drone.action.takeoff()
                await first(t.subscribe_position(),
                            lambda p: abs(p.relative_altitude_m - 5.0) < 0.3, 30.0,
                            "takeoff to 5 m")  # fmt: skip
                assert await first(t.subscribe_in_air(), bool, 5.0, "in_air")
                assert await first(
                    t.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5.0, "GUIDED"
                )

                # goto_location: AMSL altitude, DO_REPOSITION as COMMAND_INT.
                goal = (12.0, -8.0, -7.0)
                lat, lon, alt = geodetic_from_ned(home, *goal)
                await drone.action.goto_location(lat, lon, alt, 0.0)
                await first(t.subscribe_position(),
                            lambda p: _distance(_ned(home, p), goal) < 1.0, 40.0,
                            "arrival at the goto_location point")  # fmt: skip
                await asyncio.sleep(2.0)
                assert _distance(track.last(), goal) < 1.0, track.last()

                # mission_raw: upload, download, compare.
                items, targets = _mission(home)
                await drone.mission.upload_mission(items)
                down = await drone.mission.download_mission()
                assert len(down) == len(items)
                assert [_fields(i) for i in down[1:]] == [_fields(i) for i in items[1:]]
                d0 = down[0]  # item 0 is home
                assert (d0.command, d0.frame) == (mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_FRAME_GLOBAL)
                assert abs(d0.x - items[0].x) <= 1 and abs(d0.y - items[0].y) <= 1
                assert d0.z == pytest.approx(home[2], abs=0.02)

                # AUTO: mission progress to the end, position at each item as it is reached.
                n = len(items)
                progress = Background(drone.mission.subscribe_mission_progress(),
                                      lambda p: (p.current, p.total, track.last()))  # fmt: skip
                await progress.started()
                try:
                    await drone.mission.start_mission()
                    await first(t.subscribe_flight_mode(), lambda m: m == FlightMode.MISSION,
                                5.0, "AUTO")  # fmt: skip
                    await progress.until(lambda r: r[1] == n and r[0] >= n, 90.0,
                                         "mission progress to the last item")  # fmt: skip
                finally:
                    await progress.stop()
                # item k reached: the first progress report with current > k
                reached = {k: next(r[2] for r in progress.items if r[0] > k) for k in range(1, n)}
                await _finished(drone)  # MISSION_CURRENT.mission_state COMPLETE comes next
                for seq, (horizontal, up) in enumerate(targets, start=1):
                    pos = reached[seq]
                    assert -pos[2] == pytest.approx(up, abs=1.0), (seq, pos)
                    if horizontal is not None:
                        assert _horizontal(pos, horizontal) <= WP_RADIUS_M + 1.0, (seq, pos)
                    else:
                        assert _horizontal(pos, goal) <= 1.5, (seq, pos)  # climbs in place
                await asyncio.sleep(2.0)
                assert _distance(track.last(), (0.0, 0.0, -6.0)) < 1.0, track.last()

                # land, then on the ground and disarmed (ArduCopter disarms on touchdown).
                await drone.action.land()
                assert not await first(t.subscribe_in_air(), lambda a: not a, 60.0, "landed")
                await first(t.subscribe_armed(), lambda a: not a, 20.0, "disarmed")
                assert await t.landed_state() == LandedState.ON_GROUND
                assert abs(track.last()[2]) < 0.3, track.last()

                # clear_mission for ArduPilot uploads one item; home remains.
                await drone.mission.clear_mission()
                assert len(await drone.mission.download_mission()) == 1

            finally:
                await track.stop()

    run(body())


def test_rearm_after_land(tmp_path):
    """After a LAND, MAVSDK's arm() asks for "Hold" first (BRAKE on 4.1.0): the vehicle must take
    that mode on the ground and refuse to arm in it, as ArduCopter does; GUIDED then arms."""

    async def body():
        async with flying_with_mavsdk(tmp_path) as drone:
            t = drone.telemetry
            await _wait_ready(drone)
            await drone.action.arm()
            await drone.action.set_takeoff_altitude(3.0)
            await drone.action.takeoff()
            await first(t.subscribe_position(), lambda p: p.relative_altitude_m > 2.7, 30.0,
                        "takeoff to 3 m")  # fmt: skip
            await drone.action.land()
            await first(t.subscribe_armed(), lambda a: not a, 60.0, "disarmed after LAND")
            assert await first(t.subscribe_flight_mode(), lambda m: m == FlightMode.LAND, 5.0,
                               "LAND")  # fmt: skip

            # After LAND, MAVSDK 4.1.0's arm() first asks for "Hold", which it maps to
            # BRAKE (17) on copters. ArduCopter enters BRAKE on the ground (ModeBrake::init
            # always succeeds) but does not arm in it. hold() first: if the vehicle refused
            # that mode change inside arm(), libcmavsdk would abort the whole process.
            await drone.action.hold()
            await first(t.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 5.0,
                        "BRAKE (MAVSDK's HOLD)")  # fmt: skip
            with pytest.raises(ActionError) as refused:
                await drone.action.arm()
            assert refused.value.result == ActionResult.FAILED  # ArduCopter: MAV_RESULT_FAILED
            assert not await t.armed()
            # The way back: takeoff() switches to GUIDED before its NAV_TAKEOFF (refused while
            # disarmed, as ArduCopter's do_user_takeoff); in GUIDED arm() is accepted.
            with pytest.raises(ActionError) as refused:
                await drone.action.takeoff()
            assert refused.value.result == ActionResult.FAILED
            await first(t.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5.0,
                        "GUIDED")  # fmt: skip
            await drone.action.arm()
            assert await first(t.subscribe_armed(), bool, 5.0, "armed again in GUIDED")
            await drone.action.disarm()

    run(body())


def test_auto_mission_from_the_ground(tmp_path):
    """A mission flown from the ground: arm, start_mission (4.1.0 sends DO_SET_MODE AUTO and
    then MAV_CMD_MISSION_START, which ArduCopter needs to take off in AUTO without RC), take-off,
    a waypoint, NAV_LAND there, and the disarm at the mission's end (exit_mission)."""

    async def body():
        async with flying_with_mavsdk(tmp_path) as drone:
            t = drone.telemetry
            await _wait_ready(drone)
            home = await _home(drone)
            items = [
                _home_item(home),
                _item(1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 4.0),
                _item(2, mav.MAV_CMD_NAV_WAYPOINT, *_at(home, 8, 6, 4)),
                _item(3, mav.MAV_CMD_NAV_LAND, *_at(home, 8, 6, 0)),
            ]
            await drone.mission.upload_mission(items)
            track = _track(drone, home)
            await track.started()
            try:
                await drone.action.arm()
                await drone.mission.start_mission()
                await first(t.subscribe_flight_mode(), lambda m: m == FlightMode.MISSION, 5.0,
                            "AUTO")  # fmt: skip
                await first(t.subscribe_position(), lambda p: p.relative_altitude_m > 3.5, 30.0,
                            "take-off in AUTO")  # fmt: skip
                await first(t.subscribe_armed(), lambda a: not a, 90.0, "disarm at mission end")
                assert not await first(t.subscribe_in_air(), lambda a: not a, 5.0, "on ground")
                assert _horizontal(track.last(), (8.0, 6.0)) < 1.0, track.last()
                assert abs(track.last()[2]) < 0.3, track.last()
                await _finished(drone)
            finally:
                await track.stop()

    run(body())
