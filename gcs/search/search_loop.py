"""The search phase: one planner step per ``period_s`` of sim time, the links judged in between.

:class:`SearchLoop` is given the flight phases' view (gcs/flight/context.py), the link watch,
the sender, the search's record (gcs/search/record.py) and the mission's outputs
(:class:`SearchOutputs`: samples.csv, the listeners, the checkpoint, the progress line). Each
period it drains the drones' samples into samples.csv and the planner's
:class:`~gcs.planners.Observation` (a faulty gas sensor's left out, gcs/search/sensor_health.py),
steps the planner, proposes its targets (the sender, gcs/flight/targets.py, guards them with
the Morse-like guard of thesis (3.4) and sends them at ``guard_rate_hz``), checks the stop
rules (gcs/planners/stopping.py) and writes a checkpoint; between periods the links are
judged (gcs/flight/link_watch.py).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from gcs.flight.context import FlightContext
from gcs.flight.link_watch import LinkWatch
from gcs.flight.targets import TargetSender
from gcs.link.vehicle_link import GasSample
from gcs.outputs import ProgressDisplay, SamplesWriter
from gcs.planners import Observation, Planner, make_planner
from gcs.planners.stopping import search_converged
from gcs.search.record import SearchRecord
from gcs.search.sensor_health import SensorHealth

__all__ = ["SearchLoop", "SearchOutputs"]

NEGATIVE_SIGMAS = 5.0  # a reading below -5 sigma of the sensor's absolute noise is a fault


class SearchOutputs(Protocol):
    """What the search writes to: the mission's outputs."""

    samples_writer: SamplesWriter
    progress: ProgressDisplay
    status: str

    def emit(self, kind: str, payload: dict[str, Any]) -> None: ...
    def transition(self, status: str) -> None: ...
    def save_checkpoint(self) -> None: ...
    def after_disk(self, fn: Callable[[], None]) -> None: ...


class SearchLoop:
    """Planner steps, sensor judging and stop rules; ``seed`` offsets the scenario's PSO
    seed (--seed)."""

    def __init__(
        self,
        ctx: FlightContext,
        links: LinkWatch,
        targets: TargetSender,
        record: SearchRecord,
        out: SearchOutputs,
        seed: int,
    ) -> None:
        self.ctx = ctx
        self.links = links
        self.targets = targets
        self.record = record
        self.out = out
        self.seed = seed

    def make_planner(self, n: int) -> Planner:
        """The scenario's planner for ``n`` drones, fresh (a resume then loads its state)."""
        s = self.ctx.scenario
        return make_planner(s.planner.name, s, n, s.pso.seed + self.seed)

    def make_sensor_health(self, sysids: list[int]) -> SensorHealth:
        """--sensor vehicle: the judge of these vehicles' gas sensors, fresh."""
        allowance = NEGATIVE_SIGMAS * self.ctx.scenario.sensor.noise_abs
        return SensorHealth(sysids, negative_allowance=allowance)

    async def run(self) -> None:
        """Search until the stop rules say converged or ``max_iterations`` are spent."""
        ctx, rec = self.ctx, self.record
        self.out.transition("search")
        ctx.enter("search")
        s = ctx.scenario
        if rec.swarm is None:  # else restored from a checkpoint
            rec.swarm = self.make_planner(len(ctx.particles))
        for p in ctx.particles:
            p.vehicle.drain_samples()
            p.vehicle.drain_readings()
        sysids = [p.vehicle.sysid for p in ctx.particles]
        if ctx.sensor == "vehicle" and rec.health is None:  # the model's cannot fail
            rec.health = self.make_sensor_health(sysids)
        last_pos = ctx.fleet.positions(sysids)
        next_iteration = ctx.clock.now() + s.pso.period_s
        while rec.iteration < s.pso.max_iterations:
            while ctx.clock.now() < next_iteration - 1e-9:
                nap_s = min(ctx.guard_period_s, next_iteration - ctx.clock.now())
                late_s = await ctx.clock.sleep(nap_s)
                rec.tick_late_s.append(late_s)
                await self.links.check(late_s)
            next_iteration = self._next_iteration_s(next_iteration)
            rec.iteration += 1
            pos = ctx.fleet.positions(sysids)
            active = np.array([p.active for p in ctx.particles])
            self._judge_sensors()
            fitness, sample_pos, healthy = self._drain_samples(pos)
            obs = Observation(ctx.clock.now(), pos, pos - last_pos, fitness, sample_pos, active,
                              np.array([x.position_ned for _, x in healthy]).reshape(-1, 3),
                              np.array([x.concentration for _, x in healthy]),
                              np.array([i for i, _ in healthy], dtype=int))  # fmt: skip
            for p, target in zip(ctx.particles, rec.swarm.step(obs), strict=True):
                p.target = target  # proposed: the sender guards and sends it
            last_pos = pos
            spread = self._after_step(pos[active])
            if self._converged(spread, int(active.sum())):
                rec.converged = True
                self.out.transition("converged")
                return
        ctx.event(f"no convergence within {s.pso.max_iterations} iterations")

    def _drain_samples(
        self, pos: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, list[tuple[int, GasSample]]]:
        """This period's samples of every drone into samples.csv, the listeners and the
        record; returns each drone's fitness (its best reading, -inf without one or with a
        faulty sensor), where that reading was taken, and the healthy (index, sample)
        pairs."""
        ctx, rec, out = self.ctx, self.record, self.out
        fitness = np.full(len(ctx.particles), -np.inf)
        sample_pos = pos.copy()
        healthy: list[tuple[int, GasSample]] = []
        for i, p in enumerate(ctx.particles):
            samples = p.vehicle.drain_samples()
            p.samples += len(samples)
            first_row = out.samples_writer.rows
            out.samples_writer.write(p.vehicle.sysid, samples)
            out.emit("samples", {"sysid": p.vehicle.sysid, "t": [x.t for x in samples],
                                 "position_ned": [list(x.position_ned) for x in samples],
                                 "concentration": [x.concentration for x in samples]})  # fmt: skip
            if rec.health is not None and rec.health.faulty(p.vehicle.sysid):
                if samples:  # out of the fitness and the source fit; it still flies
                    rec.fit_excluded_rows.append([first_row, out.samples_writer.rows])
                continue
            rec.all_samples.extend((p.vehicle.sysid, x) for x in samples)
            healthy.extend((i, x) for x in samples)
            if samples:
                best = max(samples, key=lambda x: x.concentration)
                fitness[i] = best.concentration
                sample_pos[i] = best.position_ned
        out.samples_writer.flush()
        return fitness, sample_pos, healthy

    def _after_step(self, active_pos: np.ndarray) -> float:
        """Book the planner's step: the global best's holder and the leader the guard lets
        close in, the history, the iteration's event, checkpoint and progress line.
        Returns the swarm's spread (the farthest active drone from the planner's
        estimate, m)."""
        ctx, rec, out = self.ctx, self.record, self.out
        swarm = rec.swarm
        gbest_pos, gbest_val = swarm.gbest
        if swarm.gbest_holder is not None:
            ctx.particles[swarm.gbest_holder].best_iterations += 1
        lead = swarm.leader
        self.targets.leader = None if lead is None else ctx.particles[lead].vehicle.sysid
        spread = float(np.max(np.linalg.norm(active_pos - swarm.estimate, axis=1)))
        rec.history.append(gbest_val)
        closest = self.targets.min_separation_m
        out.emit("iteration", {
            "iteration": rec.iteration, "t": ctx.clock.now(),
            "gbest_position_ned": [float(x) for x in gbest_pos],
            "gbest_concentration": gbest_val, "spread_m": spread,
            "min_separation_m": closest, "status": out.status,
        })  # fmt: skip
        out.save_checkpoint()
        out.after_disk(functools.partial(  # the line says: this iteration is on the disk
            out.progress.iteration, rec.iteration, gbest_val, spread, closest,
            len(active_pos), ctx.clock.now()))  # fmt: skip
        return spread

    def _next_iteration_s(self, due_s: float) -> float:
        """When the iteration after the one due at ``due_s`` is due: one ``period_s`` on, or,
        when the loop woke later than that (a starved ground station, free-running), the
        first period boundary still ahead. Missed periods are not replayed: back to back they
        would see no new reading, yet count towards the stall rule and end a search early."""
        period = self.ctx.scenario.pso.period_s
        late_s = self.ctx.clock.now() - due_s
        if late_s < period:
            return due_s + period
        missed = math.floor(late_s / period)
        self.ctx.event(f"search loop {late_s:.1f} sim s late: {missed} planner period(s) "
                       "folded into this iteration")  # fmt: skip
        return due_s + (missed + 1) * period

    def _judge_sensors(self) -> None:
        """--sensor vehicle: judge this period's raw readings (gcs/search/sensor_health.py); a
        newly faulty drone's personal best is forgotten (its sensor may have lied before it
        was caught), each fault and recovery is an event."""
        ctx, rec = self.ctx, self.record
        if rec.health is None:
            return
        readings = {p.vehicle.sysid: p.vehicle.drain_readings() for p in ctx.particles}
        judged = {p.vehicle.sysid: readings[p.vehicle.sysid] for p in ctx.active()}
        for sysid, fault in rec.health.judge(judged, ctx.clock.now()):
            if fault is None:
                rec.sensor_faults[sysid]["recovered_s"] = round(ctx.clock.now(), 3)
                ctx.event(f"vehicle {sysid}: gas sensor recovered: back in the fitness")
                continue
            rec.sensor_faults[sysid] = {**fault.to_json(), "iteration": rec.iteration,
                                        "recovered_s": None}  # fmt: skip
            i = next(i for i, p in enumerate(ctx.particles) if p.vehicle.sysid == sysid)
            rec.swarm.forget(i)
            ctx.event(f"vehicle {sysid}: gas sensor fault: {fault.detail}; "
                      "left out of the fitness, flying on in the swarm")  # fmt: skip

    def _converged(self, spread: float, n_active: int) -> bool:
        """gcs/planners/stopping.py; ``spread``: the farthest drone from the planner's
        estimate."""
        s = self.ctx.scenario
        return search_converged(s.convergence, s.mission.separation_m, self.record.history,
                                spread, n_active, self.record.swarm.settled)  # fmt: skip
