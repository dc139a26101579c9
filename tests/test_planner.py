"""PSO, Morse repulsion, separation guard and source fit: pure code against independent
models (the analytic plume, a PD-flown double integrator, synthetic samples)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from gcs.flight.landing import landing_spots
from gcs.flight.separation import SeparationGuard
from gcs.planners.pso import LEADER_SEARCH_FLOOR_M, ParticleSwarm, inertia, morse_repulsion
from gcs.search.source_fit import fit_source
from protocol.plume import GaussianPlume
from protocol.scenario import PsoSection, load_scenario

LO, HI = (1.0, -100.0, -100.0), (1.0, 100.0, -1.0)
STARTS = np.array([[1, 70, -25], [1, 30, -50], [1, 40, -40], [1, 5, -45], [1, 10, -15],
                   [1, 60, -40]], float)  # fmt: skip
PEAK = np.array([1.0, 0.0, -20.0])
PLUME = GaussianPlume()


def test_inertia_reading_of_table_4_5():
    s = PsoSection()
    assert inertia(s, 1) == pytest.approx(1.1)
    assert inertia(s, 3) == pytest.approx(1.1 * 0.85**2)


def test_morse_pushes_close_particles_apart_and_vanishes_beyond_rs():
    pos = np.array([[0.0, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 5.0, 0.0]])
    push = morse_repulsion(pos, alpha=4.0, beta=0.3, rs=1.0)
    # -dU/dr of U = alpha (exp(-beta r) - exp(-beta rs)) at r = 0.5: alpha beta exp(-0.15)
    magnitude = 4.0 * 0.3 * math.exp(-0.3 * 0.5)
    np.testing.assert_allclose(push[0], [0.0, -magnitude, 0.0])
    np.testing.assert_allclose(push[1], [0.0, magnitude, 0.0])
    np.testing.assert_allclose(push[2], 0.0)

    # the potential's numerical gradient agrees
    def potential(r):
        return 4.0 * (math.exp(-0.3 * r) - math.exp(-0.3 * 1.0))

    h = 1e-6
    assert -(potential(0.5 + h) - potential(0.5 - h)) / (2 * h) == pytest.approx(magnitude)


@pytest.mark.parametrize("seed", range(20))
def test_pso_on_the_analytic_plume_converges(seed):
    swarm = ParticleSwarm(PsoSection(), LO, HI, 6, seed)
    pos = STARTS.copy()
    active = np.ones(6, bool)
    for _ in range(200):
        pos = swarm.step(pos, PLUME.concentration_grid(pos), active)
    best, value = swarm.gbest
    assert np.linalg.norm(best - PEAK) < 0.5
    assert value == pytest.approx(PLUME.concentration(*PEAK), rel=1e-3)
    assert np.all(pos[:, 0] == 1.0)  # clamped to the search plane


def test_local_neighbourhood_uses_the_best_within_scope():
    swarm = ParticleSwarm(PsoSection(neighbourhood="local", scope_l=5.0), LO, HI, 3)
    pos = np.array([[1, 0, -20], [1, 3, -20], [1, 50, -20]], float)
    swarm.observe(pos, np.array([1.0, 0.5, 0.9]), np.ones(3, bool))
    p2 = swarm.neighbourhood_best(pos, np.ones(3, bool))
    np.testing.assert_allclose(p2[1], pos[0])  # 3 m away: within scope
    np.testing.assert_allclose(p2[2], pos[2])  # alone: its own best


def fly_pd_swarm(guard, seconds=120, seed=0):
    """Six particles flown by the vehicles' PD law (Kp 2, Kd 1, error leashed to 2.5 m,
    acceleration tilt-limited to g tan 30 deg), targets from the PSO each second, guarded at
    10 Hz; returns the smallest pair distance seen."""
    swarm = ParticleSwarm(PsoSection(), LO, HI, 6, seed)
    pos, vel = STARTS.copy(), np.zeros((6, 3))
    last, dt, smallest = pos.copy(), 0.01, np.inf
    for _ in range(seconds):
        target = swarm.step(pos, PLUME.concentration_grid(pos), np.ones(6, bool), pos - last)
        last = pos.copy()
        for k in range(100):
            if k % 10 == 0:
                safe, _ = guard.apply(target, pos)
            err = safe - pos
            length = np.linalg.norm(err, axis=1, keepdims=True)
            err = np.where(length > 2.5, err / np.maximum(length, 1e-9) * 2.5, err)
            acc = 2.0 * err - vel
            norm = np.linalg.norm(acc, axis=1, keepdims=True)
            acc = np.where(norm > 5.66, acc / np.maximum(norm, 1e-9) * 5.66, acc)
            vel += acc * dt
            pos += vel * dt
            gaps = [np.linalg.norm(pos[i] - pos[j]) for i in range(6) for j in range(i + 1, 6)]
            smallest = min(smallest, *gaps)
    return smallest


@pytest.mark.parametrize("seed", range(6))
def test_separation_guard_keeps_pd_flown_particles_apart(seed):
    tolerance = 0.75  # m: what the PD loop's overshoot and the 0.1 s guard period allow
    guard = SeparationGuard(2.0, LO, HI)
    assert fly_pd_swarm(guard, seed=seed) >= 2.0 - tolerance


def test_without_the_guard_the_thesis_morse_term_lets_drones_touch():
    assert fly_pd_swarm(SeparationGuard(0.0, LO, HI), seconds=60) < 0.5


def test_guard_caps_the_approach_and_pushes_back_inside_the_separation():
    guard = SeparationGuard(2.0, LO, HI)
    pos = np.array([[1, 0, -20], [1, 5, -20], [1, 6.5, -30]], float)
    targets = np.array([[1, 5, -20], [1, 0, -20], [1, 6.5, -30]], float)  # 0 and 1 swap
    safe, changed = guard.apply(targets, pos)
    # gap 5 m: each may step at most 0.5 / 1.5 * (5 - 2) = 1 m toward the other
    assert safe[0][1] == pytest.approx(1.0) and safe[1][1] == pytest.approx(4.0)
    assert changed[:2].all() and not changed[2]
    # closer than the separation: the target backs away, and sideways moves stay free
    pos = np.array([[1, 0, -20], [1, 1, -20]], float)
    safe, _ = guard.apply(np.array([[1, 0, -25], [1, 1, -20]], float), pos)
    assert safe[0][1] < 0.0  # pushed away from its neighbour to the east
    assert safe[0][2] == pytest.approx(-25.0)  # the climb it wanted is kept
    assert np.all(safe[:, 0] == 1.0)  # inside the search plane


def test_guard_makes_room_for_the_leader_at_the_best_point():
    guard = SeparationGuard(2.0, LO, HI)
    # the leader (0) is 4 m from the best point it is sent to; drone 1 (no reading of its
    # own, drawn only by the global best) is already there and wants it too; drone 2 is
    # 1.5 m below it and wants to climb 0.5 m toward it; drone 3 holds 8 m away
    best = np.array([1.0, 0.0, -20.0])
    pos = np.array([[1, -4, -20], [1, 0.2, -20], [1, 0, -21.5], [1, 8, -20]], float)
    targets = np.array([best, best, [1, 0, -21.0], [1, 8, -20]], float)
    without, _ = guard.apply(targets, pos)  # no leader named: both stay on the point
    assert np.linalg.norm(without[1] - best) < 0.3 and np.linalg.norm(without[2] - best) < 2.0
    safe, changed = guard.apply(targets, pos, leader=0)
    room = np.linalg.norm(safe - best, axis=1)
    assert room[1] >= 2.0 - 1e-9 and safe[1][1] > 0.0  # out of the way, on its own side
    assert room[2] >= 2.0 - 1e-9 and safe[2][2] < -21.5  # it backs off downward instead
    np.testing.assert_allclose(safe[3], [1, 8, -20])  # far enough: untouched
    assert changed[1] and changed[2] and not changed[3]


def test_leader_search_radius_never_shrinks_below_the_placement_floor():
    settings = PsoSection(leader_search_m=1.0)
    swarm = ParticleSwarm(settings, LO, HI, 3, seed=2)
    pos = np.array([[1, 0, -20], [1, 4, -20], [1, -4, -20]], float)
    swarm.step(pos, np.array([1.0, 0.5, 0.5]), np.ones(3, bool))
    for _ in range(60):  # never an improvement: the radius halves every 3 failures
        swarm.step(pos, np.array([0.9, 0.5, 0.5]), np.ones(3, bool))
    assert swarm.search_radius == LEADER_SEARCH_FLOOR_M


def test_separation_is_recorded_from_fresh_positions_only():
    """A drone whose link went dark flies on: its last-heard position is no measure of how
    close the others come (real VehicleLinks fed LOCAL_POSITION_NED bytes, sim time set)."""
    from gcs.flight.context import FlightContext
    from gcs.flight.members import Particle
    from gcs.flight.targets import POSITION_FRESH_SIM_S, TargetSender
    from gcs.link.clock import LockstepClock
    from gcs.link.vehicle_link import VehicleLink
    from protocol.mavlink import mavlink as mav
    from protocol.mavlink import new_codec

    clock, ground = LockstepClock(), new_codec(255, 190)  # speedup 1: the sim-time bound rules
    links = {s: VehicleLink(s, None, ("127.0.0.1", 1), ground, clock, (0.0, 0.0, 0.0))
             for s in (1, 2, 3)}  # fmt: skip
    for link in links.values():
        link.state.armed = True  # airborne: armed, landed state not ON_GROUND

    def heard(sysid: int, t_s: float, east: float) -> None:
        msg = mav.MAVLink_local_position_ned_message(round(1000 * t_s), 0.0, east, -20.0,
                                                     0.0, 0.0, 0.0)  # fmt: skip
        links[sysid].handle(ground.parse_buffer(msg.pack(new_codec(sysid, 1)))[0])

    particles = [Particle(v, (0.0, 0.0, -20.0)) for v in links.values()]
    ctx = FlightContext(load_scenario("paper"), clock, None, "model", print, particles)
    sender = TargetSender(ctx)

    def record() -> None:
        sender._record(particles, np.array([p.vehicle.position_ned for p in particles]))

    heard(3, 7.0, 0.1)  # vehicle 3 last heard 3 s ago, 0.1 m from where vehicle 1 is now
    clock.set_time(10.0)
    heard(1, 9.9, 0.0)
    heard(2, 9.9, 5.0)
    assert links[3].position_age_s() == pytest.approx(3.0)
    assert links[3].position_age_s() > POSITION_FRESH_SIM_S >= links[1].position_age_s()
    record()
    assert sender.min_separation_m == pytest.approx(5.0)
    heard(3, 10.0, 2.0)  # heard again: counted
    record()
    assert sender.min_separation_m == pytest.approx(2.0)
    assert sender.closest_pair == (1, 3)
    heard(2, 9.95, 1.0)  # heard now, whatever its own clock says: counted
    assert links[2].position_heard_s() == 0.0
    record()
    assert sender.min_separation_m == pytest.approx(1.0)


def test_a_search_loop_woken_periods_late_does_not_replay_the_missed_iterations():
    """Replayed back to back, missed periods would see no reading yet count towards the stall
    rule (a free-running search on a starved ground station ended early, 1 m off)."""
    from gcs.flight.context import FlightContext
    from gcs.link.clock import LockstepClock
    from gcs.search.record import SearchRecord
    from gcs.search.search_loop import SearchLoop

    events: list[str] = []
    scenario = SimpleNamespace(pso=PsoSection(period_s=0.5))
    ctx = FlightContext(scenario, LockstepClock(), None, "model", events.append)
    search = SearchLoop(ctx, None, None, SearchRecord(), None, seed=0)

    ctx.clock.set_time(10.2)  # due at 10.0, woke 0.2 s late: the next one is due on time
    assert search._next_iteration_s(10.0) == 10.5
    assert events == []
    ctx.clock.set_time(10.5)  # exactly on time
    assert search._next_iteration_s(10.5) == 11.0
    ctx.clock.set_time(12.3)  # due at 11.0, woke 1.3 s late: 11.5 and 12.0 are not replayed
    assert search._next_iteration_s(11.0) == 12.5
    assert events == ["search loop 1.3 sim s late: 2 planner period(s) folded into this iteration"]


def test_guard_off_leaves_targets_alone():
    targets = np.array([[1, 0, -20], [1, 0.1, -20]], float)
    safe, changed = SeparationGuard(0.0, LO, HI).apply(targets, targets)
    np.testing.assert_array_equal(safe, targets)
    assert not changed.any()


def test_least_squares_recovers_a_known_source_within_its_uncertainty():
    truth = GaussianPlume(q=25.0, stack_height=23.0, source_ned=(0.0, 4.0, 0.0))
    prior = GaussianPlume()  # the scenario's guess: source at e = 0, H = 20, Q = 20
    rng = np.random.default_rng(5)
    pts = np.column_stack([np.ones(400), rng.uniform(-60, 60, 400), rng.uniform(-60, -2, 400)])
    clean = truth.concentration_grid(pts)
    noisy = clean * (1.0 + 0.02 * rng.standard_normal(400))
    est = fit_source(pts, noisy, prior, LO, HI)
    # crosswind unit for wind toward north is (0, -1, 0): e = +4 is an offset of -4
    for value, sigma, true in ((est.crosswind_m, est.crosswind_sigma, -4.0),
                               (est.stack_height, est.stack_height_sigma, 23.0),
                               (est.q, est.q_sigma, 25.0)):  # fmt: skip
        assert abs(value - true) < 3.5 * sigma, (value, sigma, true)
        assert sigma < 0.05 * abs(true) + 0.2
    assert est.max_position_ned == pytest.approx((1.0, 4.0, -23.0), abs=0.3)


def test_fit_can_also_recover_the_sigmas():
    truth = GaussianPlume(sigma_y=25.0, sigma_z=15.0)
    rng = np.random.default_rng(2)
    pts = np.column_stack([np.ones(300), rng.uniform(-60, 60, 300), rng.uniform(-60, -2, 300)])
    est = fit_source(pts, truth.concentration_grid(pts), GaussianPlume(), LO, HI, unknown=["sigma"])
    assert (est.sigma_y, est.sigma_z) == (
        pytest.approx(25.0, rel=1e-3),
        pytest.approx(15.0, rel=1e-3),
    )


def _pair_gaps(points: np.ndarray) -> list[float]:
    return [float(np.linalg.norm(points[i] - points[j]))
            for i in range(len(points)) for j in range(i + 1, len(points))]  # fmt: skip


@pytest.mark.parametrize("own", [[], [0], [2, 4], [0, 1, 2, 3, 4, 5]])
def test_landing_spots_are_apart_and_clear_of_drones_landing_on_their_own(own):
    # the thesis' vertical plane: six drones stacked within 2 m sideways (n fixed, e, d vary)
    pos = np.array([[1, 0.0, -12], [1, 1.0, -16], [1, -0.5, -20], [1, 0.5, -24],
                    [1, 1.5, -28], [1, -1.0, -32]], float)  # fmt: skip
    lands_itself = np.zeros(6, bool)
    lands_itself[own] = True
    spots = landing_spots(pos, 4.0, lands_itself)
    np.testing.assert_array_equal(spots[:, 2], pos[:, 2])  # each at its own altitude
    np.testing.assert_array_equal(spots[own], pos[own])  # those landing keep their column
    columns = spots[:, :2]
    others = [b for b in range(6) if b not in own]
    assert len(others) < 2 or min(_pair_gaps(columns[others])) >= 4.0 - 1e-9
    for a in own:  # nobody else is sent within a spacing of a column someone lands in
        assert all(np.linalg.norm(columns[b] - columns[a]) >= 4.0 - 1e-9 for b in others)
    if not own:  # the plain case: each the nearest free spot of a 3 x 3 grid round the centre
        assert max(np.linalg.norm(columns - pos[:, :2].mean(axis=0), axis=1)) <= 4.0 * 2**0.5
