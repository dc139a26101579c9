"""The one way out for targets (gcs/flight/targets.py), the guard's obstacles and keep-out
spheres (gcs/flight/separation.py), the clear-column rule of a climb (gcs/flight/takeoff.py)
and the formation-safe GCS failsafe set and read back (gcs/flight/failsafe_setup.py), on stub
vehicles whose numbers are worked out by hand."""

import asyncio
import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from gcs.flight.context import FlightContext
from gcs.flight.failsafe_setup import set_gcs_failsafe
from gcs.flight.members import Particle
from gcs.flight.separation import SeparationGuard
from gcs.flight.targets import LOST_KEEP_OUT_MAX_M, OVERSHOOT, TargetSender
from gcs.link.autopilot_dialect import ARDUCOPTER
from gcs.link.param_codec import param_value_as_float, param_value_for_wire
from gcs.link.vehicle_link import CommandFailed
from protocol.mavlink import mavlink as mav
from protocol.scenario import load_scenario

BOX = ((-100.0, -100.0, -100.0), (100.0, 100.0, -1.0))


@dataclass
class StubState:
    armed: bool = True
    landed_state: int = mav.MAV_LANDED_STATE_IN_AIR
    position_local: tuple | None = (0.0, 0.0, 0.0)
    velocity_ned: tuple = (0.0, 0.0, 0.0)


@dataclass
class StubVehicle:
    """What the sender reads of a VehicleLink: state, position, its age, goto."""

    sysid: int
    position_ned: tuple[float, float, float]
    age_s: float = 0.0
    state: StubState = field(default_factory=StubState)
    sent: list = field(default_factory=list)

    def position_heard_s(self) -> float:
        return self.age_s

    def goto(self, position_ned, yaw_rad=None) -> None:
        self.sent.append(position_ned)


class StubFleet:
    def __init__(self, vehicles: list[StubVehicle]) -> None:
        self.vehicles = {v.sysid: v for v in vehicles}

    def positions(self, sysids):
        return np.array([self.vehicles[s].position_ned for s in sysids], dtype=float)


class StubClock:
    speedup = 1.0

    def now(self) -> float:
        return 0.0


def _sender(particles: list[Particle]) -> TargetSender:
    scenario = load_scenario("paper")
    fleet = StubFleet([p.vehicle for p in particles])
    ctx = FlightContext(scenario, StubClock(), fleet, "model", lambda text: None, particles)
    sender = TargetSender(ctx)
    sender.guard = SeparationGuard(2.0, *BOX)
    return sender


def _particle(sysid, pos, target, phase="search", **vehicle) -> Particle:
    p = Particle(StubVehicle(sysid, pos, **vehicle), pos, target=np.array(target, float))
    p.phase = phase
    return p


def test_an_obstacle_is_not_moved_and_its_keep_out_sphere_is_kept_clear():
    """Drone 0 at the origin wants to fly 10 m east; drone 1 (not steered) stands 6 m east
    with a 2 m keep-out radius. The cap on 0's step toward 1 is k_pd / T * (gap - r - sep)
    = 0.5 / 1.5 * (6 - 2 - 2) = 2/3 m; without the radius it would be 4/3 m."""
    guard = SeparationGuard(2.0, *BOX)
    pos = np.array([[0.0, 0.0, -10.0], [0.0, 6.0, -10.0]])
    targets = np.array([[0.0, 10.0, -10.0], [0.0, -50.0, -10.0]])
    steered = np.array([True, False])
    safe, changed = guard.apply(targets, pos, None, steered, np.array([0.0, 2.0]))
    assert safe[0] == pytest.approx([0.0, 2.0 / 3.0, -10.0])
    assert safe[1] == pytest.approx(targets[1])  # an obstacle's row comes back unchanged
    assert changed.tolist() == [True, False]
    no_radius, _ = guard.apply(targets, pos, None, steered, np.zeros(2))
    assert no_radius[0] == pytest.approx([0.0, 4.0 / 3.0, -10.0])


def test_a_drone_inside_a_keep_out_sphere_is_pushed_out():
    guard = SeparationGuard(2.0, *BOX)
    pos = np.array([[0.0, 0.0, -10.0], [0.0, 3.0, -10.0]])
    targets = pos.copy()
    safe, _ = guard.apply(targets, pos, None, np.array([True, False]), np.array([0.0, 5.0]))
    # the cap is 0.5 / 1.5 * (3 - 5 - 2) = -4/3 m: at least that far away from drone 1
    assert safe[0][1] == pytest.approx(-4.0 / 3.0)


def test_keep_out_grows_with_the_position_age_up_to_how_far_the_vehicle_can_have_got():
    """Last heard at rest 10 m up, 4 m short of the last target it was sent, top speed
    5 m/s: in GUIDED (or braking, or with no failsafe) it can be at most OVERSHOOT * 4 m
    beyond where it was (the guard keeps the separation from that); landing, also anywhere
    down its column;
    returning home or with its failsafe not known, LOST_KEEP_OUT_MAX_M."""
    p = _particle(1, (0.0, 0.0, -10.0), (0.0, 4.0, -10.0), age_s=0.5)
    p.top_speed_m_s = 5.0
    p.gcs_failsafe = {"action": "brake", "timeout_s": 5.0}
    other = _particle(2, (0.0, 40.0, -10.0), (0.0, 40.0, -10.0))
    sender = _sender([p, other])
    sender.tick()  # sends p its target (4 m east)
    assert sender.keep_out_m(p) == 0.0  # fresh: where it is
    p.vehicle.age_s = 2.0  # 1 s beyond fresh: 5 m at top speed
    assert sender.keep_out_m(p) == pytest.approx(5.0)
    p.vehicle.age_s = 60.0
    reach = OVERSHOOT * 4.0
    assert sender.keep_out_m(p) == pytest.approx(reach)
    p.gcs_failsafe = {"action": "off"}
    assert sender.keep_out_m(p) == pytest.approx(reach)
    p.gcs_failsafe = {"action": "land"}
    assert sender.keep_out_m(p) == pytest.approx(10.0)  # its column, 10 m down
    p.gcs_failsafe = {"action": "rtl"}
    assert sender.keep_out_m(p) == LOST_KEEP_OUT_MAX_M
    p.gcs_failsafe = {"warning": "no FS_GCS_ENABLE"}
    assert sender.keep_out_m(p) == LOST_KEEP_OUT_MAX_M


def test_the_sender_sends_only_steered_phases_and_guards_them_against_everyone_airborne():
    """Drone 1 searches toward drone 2's spot; drone 2 braked on its failsafe (lost, not
    steered), drone 3 lands on its own. Only 1 is sent a target, and it stops short of 2."""
    one = _particle(1, (0.0, 0.0, -10.0), (0.0, 8.0, -10.0))
    two = _particle(2, (0.0, 8.0, -10.0), (0.0, 8.0, -10.0), phase="lost")
    three = _particle(3, (0.0, -30.0, -5.0), (0.0, -30.0, -5.0), phase="landing")
    sender = _sender([one, two, three])
    sender.tick()
    assert len(one.vehicle.sent) == 1 and not two.vehicle.sent and not three.vehicle.sent
    sent = one.vehicle.sent[0]
    assert sent[1] == pytest.approx(0.5 / 1.5 * (8.0 - 2.0))
    assert sender.min_separation_m == pytest.approx(8.0)
    assert sender.closest_pair == (1, 2)


def test_separation_counts_every_airborne_vehicle_with_a_fresh_position_only():
    one = _particle(1, (0.0, 0.0, -10.0), (0.0, 0.0, -10.0))
    stale = _particle(2, (0.0, 1.0, -10.0), (0.0, 1.0, -10.0), phase="lost", age_s=5.0)
    grounded = _particle(3, (0.0, 0.5, 0.0), (0.0, 0.5, 0.0), phase="lost")
    grounded.vehicle.state.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
    recovering = _particle(4, (0.0, 3.0, -10.0), (0.0, 3.0, -10.0), phase="recovery")
    sender = _sender([one, stale, grounded, recovering])
    sender.tick()
    assert sender.min_separation_m == pytest.approx(3.0)
    assert sender.closest_pair == (1, 4)
    assert recovering.vehicle.sent  # a vehicle being taken back is steered too


def test_a_column_is_taken_by_an_airborne_vehicle_over_or_under_it():
    low = _particle(1, (0.0, 0.0, 0.0), (0.0, 0.0, -20.0), phase="lost")
    low.vehicle.state.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
    above = _particle(2, (0.0, 1.5, -12.0), (0.0, 1.5, -12.0))
    sender = _sender([low, above])
    assert sender.in_column(low, above=True, clear_m=2.0) == 2  # 1.5 m aside < 2 m
    assert sender.in_column(low, above=False, clear_m=2.0) is None  # nothing under it
    assert sender.in_column(above, above=False, clear_m=2.0) == 1  # 2 would land on 1
    low.vehicle.position_ned = (0.0, 4.0, 0.0)
    assert sender.in_column(above, above=False, clear_m=2.0) is None  # 2.5 m aside, clear
    low.vehicle.state.landed_state = mav.MAV_LANDED_STATE_IN_AIR  # braked low, in the air
    low.vehicle.position_ned = (0.0, 0.0, -3.0)
    assert sender.in_column(above, above=False, clear_m=2.0) == 1  # landing 2 would hit 1
    above.vehicle.position_ned = (0.0, 2.5, -12.0)
    assert sender.in_column(low, above=True, clear_m=2.0) is None
    above.vehicle.age_s = 3.0  # not heard for 2 s beyond fresh: its sphere covers the column
    assert sender.in_column(low, above=True, clear_m=2.0) == 2


@pytest.mark.parametrize("param_type, value", [
    (mav.MAV_PARAM_TYPE_INT8, 7), (mav.MAV_PARAM_TYPE_INT32, -123456),
    (mav.MAV_PARAM_TYPE_UINT16, 65535), (mav.MAV_PARAM_TYPE_REAL32, 5.5),
])  # fmt: skip
@pytest.mark.parametrize("bytewise", [False, True])
def test_param_set_values_decode_back_to_themselves(param_type, value, bytewise):
    wire = param_value_for_wire(value, param_type, bytewise)
    msg = mav.MAVLink_param_value_message(b"X", wire, param_type, 1, 0)
    assert param_value_as_float(msg, bytewise) == pytest.approx(value)
    if bytewise and param_type == mav.MAV_PARAM_TYPE_INT8:
        assert wire != 7.0  # PX4's encoding: the int's bytes, not a float cast


class ParamVehicle:
    """A vehicle's parameter store: ``limit`` clamps FS_GCS_ENABLE (as an old firmware
    would), ``missing`` names parameters it does not have."""

    sysid = 3
    dialect = ARDUCOPTER  # its heartbeat says ArduPilot

    def __init__(self, limit: int = 7, missing: tuple[str, ...] = ()) -> None:
        self.params = {"FS_GCS_ENABLE": 0.0, "FS_GCS_TIMEOUT": 5.0, "FS_OPTIONS": 16.0}
        self.limit, self.missing = limit, missing

    async def set_param(self, name, value, param_type, timeout_wall_s=2.0):
        if name in self.missing:
            raise CommandFailed(f"vehicle 3: parameter {name} not set (no answer)")
        self.params[name] = min(value, self.limit) if name == "FS_GCS_ENABLE" else value
        return self.params[name]

    async def read_param(self, name, timeout_wall_s=2.0):
        if name in self.missing:
            raise CommandFailed(f"vehicle 3: parameter {name} not answered")
        return self.params[name]


def _set(vehicle, **mission):
    section = load_scenario("paper").mission
    if mission:
        import dataclasses

        section = dataclasses.replace(section, **mission)
    said = []
    report = asyncio.run(set_gcs_failsafe(vehicle, section, said.append))
    return report, said


def test_the_failsafe_is_set_to_brake_and_read_back():
    vehicle = ParamVehicle()
    report, said = _set(vehicle, gcs_failsafe_timeout_s=3.0)
    assert report == {"asked": "brake", "FS_GCS_ENABLE": 7, "FS_GCS_TIMEOUT": 3.0,
                      "action": "brake", "timeout_s": 3.0, "FS_OPTIONS": 24}  # fmt: skip
    assert vehicle.params == {"FS_GCS_ENABLE": 7, "FS_GCS_TIMEOUT": 3.0, "FS_OPTIONS": 24}
    assert said == []


def test_a_vehicle_that_clamps_or_lacks_the_failsafe_is_flown_with_a_warning():
    report, said = _set(ParamVehicle(limit=5))
    assert report["FS_GCS_ENABLE"] == 5 and report["action"] == "land"
    assert "not as asked" in said[0] and "holds 5" in report["warning"]
    report, said = _set(ParamVehicle(missing=("FS_GCS_TIMEOUT",)))
    assert "FS_GCS_ENABLE" not in report and "not set" in report["warning"]
    assert said == [
        "vehicle 3: parameter FS_GCS_TIMEOUT not set (no answer): its GCS "
        "failsafe is not known; flown without it"
    ]


def test_keep_leaves_the_vehicle_s_own_failsafe_and_reports_it():
    vehicle = ParamVehicle()
    vehicle.params["FS_GCS_ENABLE"] = 0.0
    report, said = _set(vehicle, gcs_failsafe="keep")
    assert report["FS_GCS_ENABLE"] == 0 and report["action"] == "off" and not said
    assert math.isclose(report["timeout_s"], 5.0) and "FS_OPTIONS" not in report
    assert vehicle.params["FS_OPTIONS"] == 16  # untouched


def test_a_vehicle_without_fs_options_is_flown_with_a_warning():
    report, said = _set(ParamVehicle(missing=("FS_OPTIONS",)))
    assert report["action"] == "brake" and report["FS_OPTIONS"] is None
    assert said[0].startswith("vehicle 3: parameter FS_OPTIONS not answered: a GCS failsafe")


def test_the_column_of_a_vehicle_waiting_to_climb_is_cleared():
    """Vehicle 1 waits on the ground to climb; vehicle 2 hovers 1 m aside of its column, 10 m
    up. The column's point at 2's altitude is an obstacle 1 m wider than the 2 m clearance
    a climb waits for: the cap on 2's step toward it is 0.5 / 1.5 * (1 - 1 - 2) = -2/3 m."""
    waiting = _particle(1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), phase="climb wait")
    waiting.vehicle.state.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
    hovering = _particle(2, (0.0, 1.0, -10.0), (0.0, 1.0, -10.0))
    sender = _sender([waiting, hovering])
    sender.tick()
    assert hovering.vehicle.sent[-1] == pytest.approx((0.0, 1.0 + 2.0 / 3.0, -10.0))
    assert not waiting.vehicle.sent
    waiting.phase = "recovery"  # it has climbed and holds: no column kept any more
    waiting.vehicle.state.landed_state = mav.MAV_LANDED_STATE_IN_AIR
    waiting.vehicle.position_ned = (0.0, -20.0, -10.0)
    sender.tick()
    assert hovering.vehicle.sent[-1] == pytest.approx((0.0, 1.0, -10.0))
