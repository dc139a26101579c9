"""The search loop: one planner step per ``period_s`` of sim time, the guard in between.

:class:`SearchLoop` is a part of :class:`gcs.mission.Mission` (a mixin over its ``scenario``,
``fleet``, ``clock``, ``sensor``, ``particles``, ``samples_writer``, ``listeners``, ``progress``
and ``event``). Each period it drains the drones' samples into samples.csv and the planner's
:class:`~gcs.planners.Observation` (a faulty gas sensor's left out, gcs/search/sensor_health.py),
steps the planner, checks the stop rules (gcs/planners/stopping.py) and writes a checkpoint;
between periods the separation guard (gcs/search/separation.py, the Morse term of thesis (3.4))
sends the targets at ``guard_rate_hz`` and the links are judged (gcs/link/link_loss.py).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from gcs.link.members import Particle
from gcs.link.vehicle_link import GasSample
from gcs.planners import Observation, Planner, make_planner
from gcs.planners.stopping import search_converged
from gcs.search.sensor_health import SensorHealth
from gcs.search.separation import SeparationGuard

__all__ = ["SearchLoop"]

NEGATIVE_SIGMAS = 5.0  # a reading below -5 sigma of the sensor's absolute noise is a fault
POSITION_FRESH_SIM_S = 1.0  # separation counts positions at most 10 telemetry periods old ...
POSITION_FRESH_MIN_WALL_S = 0.3  # ... and at least 0.3 wall s (a fast run on a busy machine)


class SearchLoop:
    """Planner steps, sensor judging, stop rules and the separation guard (mixed into
    :class:`gcs.mission.Mission`)."""

    def make_planner(self, n: int) -> Planner:
        """The scenario's planner for ``n`` drones, fresh (a resume then loads its state)."""
        s = self.scenario
        return make_planner(s.planner.name, s, n, s.pso.seed + self.seed)

    def make_sensor_health(self, sysids: list[int]) -> SensorHealth:
        """--sensor vehicle: the judge of these vehicles' gas sensors, fresh."""
        allowance = NEGATIVE_SIGMAS * self.scenario.sensor.noise_abs
        return SensorHealth(sysids, negative_allowance=allowance)

    async def _search(self) -> None:
        self.transition("search")
        s = self.scenario
        n = len(self.particles)
        if self.swarm is None:  # else restored from a checkpoint
            self.swarm = self.make_planner(n)
        for p in self.particles:
            p.vehicle.drain_samples()
            p.vehicle.drain_readings()
        sysids = [p.vehicle.sysid for p in self.particles]
        if self.sensor == "vehicle" and self.health is None:  # the model's cannot fail
            self.health = self.make_sensor_health(sysids)
        last_pos = self.fleet.positions(sysids)
        guard_dt = 1.0 / s.mission.guard_rate_hz
        next_iteration = self.clock.now() + s.pso.period_s
        leader: int | None = None
        while self.iteration < s.pso.max_iterations:
            while self.clock.now() < next_iteration - 1e-9:
                self._guard_tick(leader)
                late_s = await self.clock.sleep(min(guard_dt, next_iteration - self.clock.now()))
                self.tick_late_s.append(late_s)
                await self._check_links(late_s)
            next_iteration = self._next_iteration_s(next_iteration)
            self.iteration += 1
            pos = self.fleet.positions(sysids)
            active = np.array([p.active for p in self.particles])
            fitness = np.full(n, -np.inf)
            sample_pos = pos.copy()
            healthy: list[tuple[int, GasSample]] = []  # this period's fitted samples
            self._judge_sensors()
            for i, p in enumerate(self.particles):
                samples = p.vehicle.drain_samples()
                p.samples += len(samples)
                first_row = self.samples_writer.rows
                self.samples_writer.write(p.vehicle.sysid, samples)
                if self.listeners:
                    self.emit(
                        "samples",
                        {
                            "sysid": p.vehicle.sysid,
                            "t": [x.t for x in samples],
                            "position_ned": [list(x.position_ned) for x in samples],
                            "concentration": [x.concentration for x in samples],
                        },
                    )
                if self.health is not None and self.health.faulty(p.vehicle.sysid):
                    if samples:  # out of the fitness and the source fit; it still flies
                        self.fit_excluded_rows.append([first_row, self.samples_writer.rows])
                    continue
                self.all_samples.extend((p.vehicle.sysid, x) for x in samples)
                healthy.extend((i, x) for x in samples)
                if samples:
                    best = max(samples, key=lambda x: x.concentration)
                    fitness[i] = best.concentration
                    sample_pos[i] = best.position_ned
            self.samples_writer.flush()
            obs = Observation(self.clock.now(), pos, pos - last_pos, fitness, sample_pos, active,
                              np.array([x.position_ned for _, x in healthy]).reshape(-1, 3),
                              np.array([x.concentration for _, x in healthy]),
                              np.array([i for i, _ in healthy], dtype=int))  # fmt: skip
            targets = self.swarm.step(obs)
            last_pos = pos
            for p, target in zip(self.particles, targets, strict=True):
                p.target = target
            gbest_pos, gbest_val = self.swarm.gbest
            if self.swarm.gbest_holder is not None:
                self.particles[self.swarm.gbest_holder].best_iterations += 1
            lead = self.swarm.leader  # the drone the guard lets close in
            leader = None if lead is None else self.particles[lead].vehicle.sysid
            act = pos[active]
            spread = float(np.max(np.linalg.norm(act - self.swarm.estimate, axis=1)))
            self.history.append(gbest_val)
            self.emit("iteration", {
                "iteration": self.iteration, "t": self.clock.now(),
                "gbest_position_ned": [float(x) for x in gbest_pos],
                "gbest_concentration": gbest_val, "spread_m": spread,
                "min_separation_m": self.min_separation, "status": self.status,
            })  # fmt: skip
            self.checkpoints.save(self)
            self.after_disk(functools.partial(  # the line says: this iteration is on the disk
                self.progress.iteration, self.iteration, gbest_val, spread, self.min_separation,
                int(active.sum()), self.clock.now()))  # fmt: skip
            if self._converged(spread, int(active.sum())):
                self.converged = True
                self.transition("converged")
                return
        self.event(f"no convergence within {s.pso.max_iterations} iterations")

    def _next_iteration_s(self, due_s: float) -> float:
        """When the iteration after the one due at ``due_s`` is due: one ``period_s`` on, or,
        when the loop woke later than that (a starved ground station, free-running), the
        first period boundary still ahead. Missed periods are not replayed: back to back they
        would see no new reading, yet count towards the stall rule and end a search early."""
        period = self.scenario.pso.period_s
        late_s = self.clock.now() - due_s
        if late_s < period:
            return due_s + period
        missed = math.floor(late_s / period)
        self.event(f"search loop {late_s:.1f} sim s late: {missed} planner period(s) folded "
                   "into this iteration")  # fmt: skip
        return due_s + (missed + 1) * period

    def _judge_sensors(self) -> None:
        """--sensor vehicle: judge this period's raw readings (gcs/search/sensor_health.py); a newly
        faulty drone's personal best is forgotten (its sensor may have lied before it was
        caught), each fault and recovery is an event."""
        if self.health is None:
            return
        readings = {p.vehicle.sysid: p.vehicle.drain_readings() for p in self.particles}
        judged = {p.vehicle.sysid: readings[p.vehicle.sysid] for p in self._active()}  # not lost
        for sysid, fault in self.health.judge(judged, self.clock.now()):
            if fault is None:
                self.sensor_faults[sysid]["recovered_s"] = round(self.clock.now(), 3)
                self.event(f"vehicle {sysid}: gas sensor recovered: back in the fitness")
                continue
            self.sensor_faults[sysid] = {**fault.to_json(), "iteration": self.iteration,
                                         "recovered_s": None}  # fmt: skip
            i = next(i for i, p in enumerate(self.particles) if p.vehicle.sysid == sysid)
            self.swarm.forget(i)
            self.event(f"vehicle {sysid}: gas sensor fault: {fault.detail}; "
                       "left out of the fitness, flying on in the swarm")  # fmt: skip

    def _converged(self, spread: float, n_active: int) -> bool:
        """gcs/planners/stopping.py; ``spread``: the farthest drone from the planner's estimate."""
        return search_converged(self.scenario.convergence, self.scenario.mission.separation_m,
                                self.history, spread, n_active, self.swarm.settled)  # fmt: skip

    def _guard_tick(self, leader: int | None, guard: SeparationGuard | None = None) -> None:
        """Separation guard (``guard``, default the search box's) at the telemetry rate;
        sends every active drone its target."""
        active = self._active()
        if not active:
            return
        sysids = [p.vehicle.sysid for p in active]
        pos = self.fleet.positions(sysids)
        targets = np.array([p.target for p in active])
        lead = next((i for i, p in enumerate(active) if p.vehicle.sysid == leader), None)
        safe, _ = (guard or self.guard).apply(targets, pos, lead)
        for p, target in zip(active, safe, strict=True):
            p.vehicle.goto(tuple(float(x) for x in target), 0.0)
        self._record_separation(active, pos)

    def _record_separation(self, particles: list[Particle], positions: np.ndarray) -> None:
        """Keep the smallest distance between any two of ``particles``' drones seen so far
        (``positions``: theirs, (N, 3)), from positions at most POSITION_FRESH_SIM_S old
        (POSITION_FRESH_MIN_WALL_S of wall time at least): a drone whose link has gone dark
        flies on to its target, so its last-heard position is not where it is."""
        fresh_s = max(POSITION_FRESH_SIM_S, POSITION_FRESH_MIN_WALL_S * self.clock.speedup)
        fresh = [p.vehicle.position_age_s() <= fresh_s for p in particles]
        pos = positions[np.array(fresh, dtype=bool)]
        if len(pos) >= 2:
            gaps = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
            np.fill_diagonal(gaps, np.inf)
            self.min_separation = min(self.min_separation, float(gaps.min()))
