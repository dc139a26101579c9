"""The GCS mission (DESIGN.md "The GCS mission"), as a state machine on the event loop.

connect -> configure -> GUIDED -> arm -> take off -> go to start -> search -> converged (or
out of iterations) -> source estimate -> final action -> done. Every transition is logged.
Every way it can end early (a vehicle refusing what the mission needs, arming or take-off
refused, vehicles lost, no gas readings, Ctrl-C or SIGTERM through :meth:`Mission.abort`)
ends the same way: ``failure`` says why in summary.json, which is always written.
During the search, one PSO iteration runs per ``period_s`` of sim time; between iterations
the separation guard runs at ``guard_rate_hz`` and sends the (guarded) targets. A vehicle
that stops heart-beating is dropped from the swarm and taken back when it comes back (put
in GUIDED, re-armed and taken off if it restarted or landed); with fewer than 2 left the
mission fails.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.checkpoint import CHECKPOINT_NAME, Checkpoint, CheckpointError, CheckpointWriter
from gcs.link.clock import MissionClock
from gcs.link.fleet import Fleet
from gcs.link.link_budget import budget_vehicles
from gcs.link.vehicle_link import CommandFailed, GasSample, VehicleLink, streams_for
from gcs.outputs import OutputError, ProgressDisplay, SamplesWriter, write_summary
from gcs.planners import Observation, Planner, make_planner
from gcs.planners.stopping import search_converged
from gcs.search.sensor_health import SensorHealth
from gcs.search.separation import SeparationGuard
from gcs.search.source_fit import SourceEstimate, average_by_location, fit_source
from gcs.search.starts import start_positions
from protocol.modes import CopterMode
from protocol.scenario import Scenario, scenario_to_dict
from sitl.environment import FilamentPlume, GaussianPlume, plume_from_section

__all__ = ["Mission", "MissionFailed"]

log = logging.getLogger("plumefleet.gcs")

HEARTBEAT_PERIOD_SIM_S = 1.0  # a vehicle heart-beats at 1 Hz of its sim time
# Lost after this many heartbeat periods of silence (sim time): the second missed beat is
# half a period overdue, so a killed vehicle is marked within 3 periods of its death.
# There is no wall-time floor: a vehicle wrongly dropped because a busy machine starved it
# still flies GUIDED and rejoins at the next check. What would make the measure wrong is
# the GCS itself stalled (its sockets unread), so silence counts only over a window the
# GCS was awake through (see Mission._check_links).
LOST_AFTER_HEARTBEATS = 2.5
# ... but never less than this wall time: at a high --speedup 2.5 periods are a fraction of a
# wall second, and a busy machine (or a radio bridge starved of CPU) delays heartbeats that
# long (1.5 s held in the suite with two CPU burners beside it; 1.0 s did not); a drone
# dropped for that loses its place for nothing. At --speedup 1.6 or less the heartbeat rule
# alone applies.
LOST_AFTER_MIN_WALL_S = 1.5
# The mission fails when fewer than 2 vehicles have been in the swarm for this long (wall
# s): a busy machine can starve every vehicle process at once for a second or more (seen
# with six sitl processes and a test run beside them on 2 cores); that drops them all as
# lost, and they rejoin as soon as they are heard, but it must not end the mission.
FAIL_AFTER_MIN_WALL_S = 3.0
TAKE_BACK_RETRY_SIM_S = 10.0  # a take-back that failed is tried again this much later
REGROUP_TIMEOUT_SIM_S = 120.0  # fewer than 2 in the swarm, others heard: wait this long
POSITION_TIMEOUT_SIM_S = 20.0  # a returning vehicle's first position, once streams are asked
START_TIMEOUT_SIM_S = 240.0
LANDING_TIMEOUT_SIM_S = 300.0
CLIMB_TIMEOUT_SIM_S = 60.0
TAKE_OFF_TRIES = 3  # arm and take off again when a take-off failed because the vehicle disarmed
ARM_TIMEOUT_SIM_S = 120.0  # ArduCopter refuses arming for ~30 sim s after boot (no position yet)
NEGATIVE_SIGMAS = 5.0  # a reading below -5 sigma of the sensor's absolute noise is a fault
GAS_TIMEOUT_SIM_S = 20.0  # --sensor vehicle: sim s after configure for a first gas reading


class MissionFailed(Exception):
    """The mission cannot go on; the message says why."""


@dataclass
class Particle:
    """One drone's part in the search; ``lost_at_s`` / ``rejoined_at_s``: the sim times
    (GCS clock, s) it was dropped as lost and taken back into the swarm."""

    vehicle: VehicleLink
    start_ned: tuple[float, float, float]
    active: bool = True
    target: np.ndarray = field(default_factory=lambda: np.zeros(3))
    samples: int = 0
    best_iterations: int = 0  # search iterations it held the swarm's global best
    lost_at_s: list[float] = field(default_factory=list)
    rejoined_at_s: list[float] = field(default_factory=list)
    take_back_after_s: float = -math.inf  # sim time before which no take-back is tried
    configured: bool = False  # streams, origin and params done (a late one's take-back does it)


class Mission:
    """Fly one scenario with the vehicles of a fleet.

    Parameters
    ----------
    scenario : what to search and how.
    fleet : the connected vehicles.
    clock : sim time.
    out_dir : where summary.json and samples.csv go.
    sensor : "vehicle" (the vehicles' PLUME readings) or "model" (the scenario's plume
        evaluated at reported positions).
    expected : how many vehicles to wait for.
    listeners : called with (event name, payload dict) for every state, iteration and event
        (the zenoh bus and the Rerun view hang here).
    """

    def __init__(
        self,
        scenario: Scenario,
        fleet: Fleet,
        clock: MissionClock,
        out_dir: Path,
        sensor: str = "vehicle",
        expected: int | None = None,
        seed: int = 0,
        progress: ProgressDisplay | None = None,
        listeners: list[Callable[[str, dict[str, Any]], None]] | None = None,
        resume: Checkpoint | None = None,
    ) -> None:
        self.scenario = scenario
        self.fleet = fleet
        self.clock = clock
        self.out_dir = out_dir
        self.sensor = sensor
        self.expected = expected or len(scenario.fleet.start_ned)
        self.seed = seed
        self.progress = progress or ProgressDisplay(max_iterations=scenario.pso.max_iterations)
        self.listeners = listeners or []
        self.plume: GaussianPlume | FilamentPlume = plume_from_section(scenario.plume)
        self.status = "connect"
        self.particles: list[Particle] = []
        self.iteration = 0
        self.min_separation = math.inf
        self.all_samples: list[tuple[int, GasSample]] = []
        self.history: list[float] = []
        self.tick_late_s: list[float] = []  # wall seconds each search tick woke up late
        self.samples_writer: SamplesWriter | None = None
        self.converged = False
        self.failure: str | None = None
        self._abort_reason: str | None = None
        self._body: asyncio.Task | None = None
        self._taking_back: dict[int, asyncio.Task] = {}  # sysid: its _take_back task
        self._awake_since_wall = -math.inf  # when the search loop last woke on time (wall s)
        self._wall_start = time.monotonic()
        s = scenario
        self.guard = SeparationGuard(s.mission.separation_m, s.search.min_ned, s.search.max_ned)
        self.swarm: Planner | None = None  # the planner ([planner] name, --planner)
        self.health: SensorHealth | None = None  # --sensor vehicle: gas sensor verdicts
        self.sensor_faults: dict[int, dict[str, Any]] = {}  # sysid: its latest sensor fault
        self.resume = resume  # --resume: the checkpoint the search goes on from
        self.resumed_from: int | None = None  # the iteration it was written after
        self.fit_excluded_rows: list[list[int]] = []  # samples.csv rows [first, end) not fitted
        self.checkpoints = CheckpointWriter(out_dir / CHECKPOINT_NAME, on_error=self.event)

    # -- events ------------------------------------------------------------------------------
    def emit(self, kind: str, payload: dict[str, Any]) -> None:
        for listener in self.listeners:
            try:
                listener(kind, payload)
            except Exception:  # a listener must never stop the mission
                log.exception("listener failed on %s", kind)

    def event(self, text: str) -> None:
        log.info(text)
        self.progress.event(text)
        self.emit("event", {"t": self.clock.now(), "text": text})

    def transition(self, status: str) -> None:
        self.status = status
        self.event(f"mission: {status}")

    # -- the run -----------------------------------------------------------------------------
    def abort(self, reason: str) -> None:
        """End the mission now with ``failure`` = ``reason`` (the first reason given wins);
        safe to call at any time, also before :meth:`run` or after it ended."""
        if self._abort_reason is None:
            self._abort_reason = reason
            if self._body is not None:
                self._body.cancel()

    async def run(self) -> dict[str, Any]:
        """Fly the whole mission; returns the summary (also written to summary.json)."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        append_at = self.resume.samples_bytes if self.resume is not None else None
        if self.resume is None:
            self.checkpoints.discard()
        self.samples_writer = SamplesWriter(self.out_dir / "samples.csv", on_error=self.event,
                                            append_at=append_at)  # fmt: skip
        helpers = []
        if self.listeners:
            self.emit("scenario", {"source": self.scenario.source,
                                   "scenario": scenario_to_dict(self.scenario)})  # fmt: skip
            helpers.append(asyncio.create_task(self._stream_states()))
        self._body = asyncio.create_task(self._fly(helpers))
        if self._abort_reason is not None:
            self._body.cancel()
        estimate = None
        try:
            estimate = await self._body
        except (MissionFailed, CommandFailed) as exc:
            self._fail(str(exc))
        except asyncio.CancelledError:
            if self._abort_reason is None or not self._body.cancelled():
                raise  # run itself was cancelled, not the mission aborted
            self._fail(self._abort_reason)
        finally:
            for task in [*helpers, *self._taking_back.values()]:
                task.cancel()
            self.samples_writer.flush()
            self.samples_writer.close()
        if self.failure is not None:
            estimate = await self._estimate_or_none()
        summary = self._summary(estimate)
        if self.samples_writer.error is not None:
            summary["samples_error"] = self.samples_writer.error
        try:
            write_summary(self.out_dir / "summary.json", summary)
        except OutputError as exc:  # returned, not written: the command line reports it
            self.event(str(exc))
            summary["summary_error"] = str(exc)
        self.emit("summary", summary)
        self.transition("done" if self.failure is None else "failed")
        return summary

    def _fail(self, reason: str) -> None:
        self.failure = reason
        self.event(f"mission failed: {reason}")

    async def _fly(self, helpers: list[asyncio.Task]):
        """Every state from connect to the final action; returns the source estimate."""
        await self._connect()
        await self._configure()
        if self.sensor == "vehicle":
            helpers.append(asyncio.create_task(self._watch_gas()))
        if self.resume is None:
            await self._take_off()
            await self._go_to_start()
        else:
            await self._take_back_all()
        await self._search()
        self.checkpoints.save(self, finished=True)  # nothing left to resume
        await self._end_take_backs()
        self.transition("source estimate")
        estimate = await self._estimate_or_none()  # a fit that fails is an event, not a crash
        await self._final_action()
        return estimate

    async def _watch_gas(self) -> None:
        """--sensor vehicle: after GAS_TIMEOUT_SIM_S, name each vehicle that sent no gas
        reading; abort the mission when none did."""
        await self.clock.sleep(GAS_TIMEOUT_SIM_S)
        name = self.fleet.gas_name
        active = self._active()
        silent = [p.vehicle.sysid for p in active if p.vehicle.gas_readings == 0]
        for sysid in silent:
            self.event(f"vehicle {sysid}: no NAMED_VALUE_FLOAT {name!r} within "
                       f"{GAS_TIMEOUT_SIM_S:.0f} sim s; it flies without gas readings")  # fmt: skip
        if active and len(silent) == len(active):
            self.abort(f"no vehicle sent a NAMED_VALUE_FLOAT named {name!r} within "
                       f"{GAS_TIMEOUT_SIM_S:.0f} sim s; for vehicles without a gas sensor use "
                       "--sensor model (or --gas-name for the name they send)")  # fmt: skip

    async def _connect(self) -> None:
        self.transition("connect")
        await self.fleet.wait_for(self.expected, timeout_wall_s=60.0)
        vehicles = sorted(self.fleet.vehicles.values(), key=lambda v: v.sysid)
        if len(vehicles) < 2:
            raise MissionFailed(f"only {len(vehicles)} vehicle(s) answered; a swarm needs 2")
        if len(vehicles) < self.expected:
            self.event(f"only {len(vehicles)} of {self.expected} vehicles answered; flying those")
        starts = start_positions(self.scenario, len(vehicles), self.seed)
        self.particles = [Particle(v, s, target=np.array(s, float))
                          for v, s in zip(vehicles, starts, strict=True)]  # fmt: skip
        self.fleet.members = {p.vehicle.sysid for p in self.particles}
        self.clock.forget_all_but(self.fleet.members)
        for p in self.particles:
            if self.sensor == "model":
                p.vehicle.sensor_model = self.plume
                p.vehicle.sensor_rate_hz = self.scenario.sensor.rate_hz
        self.event("vehicles: " + ", ".join(str(p.vehicle.sysid) for p in self.particles))
        if self.resume is not None:
            try:
                self.resume.restore(self)
            except CheckpointError as exc:
                raise MissionFailed(f"cannot resume: {exc}") from None
            self.event(f"resuming the search after iteration {self.resumed_from} "
                       f"({len(self.all_samples)} samples kept)")  # fmt: skip

    async def _each(self, what: str, action, late_ok: bool = False) -> None:
        """``action(particle)`` for every active particle at once; a particle whose action
        raises leaves the swarm (``late_ok``, a setup step: it is taken back like a lost one
        once it answers, and joins the search late); with fewer than 2 left the mission
        fails, naming why."""
        active = [p for p in self.particles if p.active]
        results = await asyncio.gather(*(action(p) for p in active), return_exceptions=True)
        reasons = []
        for p, result in zip(active, results, strict=True):
            if isinstance(result, BaseException):
                if not isinstance(result, Exception):
                    raise result  # cancelled: the mission is being aborted
                reason = (str(result) if isinstance(result, CommandFailed)
                          else f"vehicle {p.vehicle.sysid}: {what} failed: {result!r}")  # fmt: skip
                reasons.append(reason)
                p.active = False
                if late_ok:
                    p.lost_at_s.append(round(self.clock.now(), 2))
                    reason += "; it joins the search when it is ready"
                self.event(reason)
        if sum(p.active for p in self.particles) < 2:
            raise MissionFailed(f"fewer than 2 vehicles left after {what}: " + "; ".join(reasons))

    async def _configure(self) -> None:
        self.transition("configure")
        streams = streams_for(self.sensor)
        link = self.scenario.link  # link budget (gcs/link/link_budget.py): rates sized to the link
        for line in budget_vehicles([p.vehicle for p in self.particles], streams,
                                    self.scenario.mission.guard_rate_hz, link.baud,
                                    self.clock.speedup, self.fleet.signing_key is not None,
                                    link.headroom):  # fmt: skip
            self.event(line)

        await self._each("configure", self._configure_vehicle, late_ok=True)

    async def _configure_vehicle(self, p: Particle) -> None:
        """Streams, origin and FS_GCS_TIMEOUT of one vehicle, each command retried until its
        deadline (gcs/link/vehicle_link.py); CommandFailed names what did not answer."""
        v = p.vehicle
        await v.request_version()
        await v.request_streams(streams_for(self.sensor), warn=self.event)
        await v.request_origin()
        try:
            timeout = await v.read_param("FS_GCS_TIMEOUT", timeout_wall_s=1.0)
            log.info("vehicle %d: FS_GCS_TIMEOUT %.1f s", v.sysid, timeout)
        except CommandFailed as exc:  # optional: only logged
            self.event(f"{exc}; its GCS failsafe timeout is unknown")
        p.configured = True

    async def _take_off(self) -> None:
        self.transition("guided")
        await self._each("GUIDED", lambda p: p.vehicle.set_mode(CopterMode.GUIDED), late_ok=True)
        self.transition("arm")
        await self._each("arming", lambda p: p.vehicle.arm(ARM_TIMEOUT_SIM_S, log=self.event),
                         late_ok=True)  # fmt: skip
        self.transition("take off")
        await self._each("take-off", lambda p: self._arm_and_climb(p.vehicle, p.start_ned[2]),
                         late_ok=True)  # fmt: skip

    async def _arm_and_climb(self, v: VehicleLink, target_d: float, again: bool = False) -> None:
        """Arm ``v`` (at once when it still is) and :meth:`_climb` towards ``target_d``, up
        to TAKE_OFF_TRIES times while it turns out disarmed after a failure: one armed and
        left waiting on the ground (for the others, or for a take-off that a lossy link
        delays) disarms itself after DISARM_DELAY (10 s). ``again``: events say "re-armed",
        "taken off" (a take-back)."""
        for tries_left in range(TAKE_OFF_TRIES - 1, -1, -1):
            await v.arm(ARM_TIMEOUT_SIM_S, log=self.event)
            if again:
                self.event(f"vehicle {v.sysid} re-armed")
            try:
                await self._climb(v, target_d)
            except CommandFailed as exc:
                await self.clock.sleep(2.0 * HEARTBEAT_PERIOD_SIM_S)  # its heartbeat says
                if tries_left == 0 or v.state.armed:
                    raise
                self.event(f"{exc}; it disarmed on the ground: arming it again")
                continue
            if again:
                self.event(f"vehicle {v.sysid} taken off")
            return

    async def _climb(self, v: VehicleLink, target_d: float) -> None:
        """Take ``v`` off from where it stands towards mission-frame down ``target_d`` (m, at
        least 2 m up) and return once it is half way; CommandFailed if it is refused or
        has not got there within CLIMB_TIMEOUT_SIM_S."""
        home_d = v.position_ned[2]
        altitude = max(2.0, home_d - target_d)
        await v.takeoff(altitude)
        end = self.clock.now() + CLIMB_TIMEOUT_SIM_S
        while v.position_ned[2] > home_d - 0.5 * altitude:
            if self.clock.now() > end:
                raise CommandFailed(f"vehicle {v.sysid}: take-off did not climb "
                                    f"within {CLIMB_TIMEOUT_SIM_S:.0f} sim s")  # fmt: skip
            await self.clock.sleep(0.2)

    async def _go_to_start(self) -> None:
        self.transition("go to start positions")
        for p in self.particles:
            p.target = np.array(p.start_ned, float)
        tol = self.scenario.mission.start_tolerance_m
        end = self.clock.now() + START_TIMEOUT_SIM_S
        late_s = 0.0
        while True:
            self._judge_links(late_s)  # radio drop-outs and failsafes happen here too
            self._guard_tick(leader=None)
            ready = [
                math.dist(p.vehicle.position_ned, p.start_ned) < tol
                and math.hypot(*p.vehicle.state.velocity_ned) < 0.3
                for p in self.particles if p.active
            ]  # fmt: skip
            if all(ready):
                return
            if self.clock.now() > end:
                self.event(f"{ready.count(False)} drone(s) not at their start; searching anyway")
                return
            late_s = await self.clock.sleep(1.0 / self.scenario.mission.guard_rate_hz)

    def _active(self) -> list[Particle]:
        return [p for p in self.particles if p.active]

    async def _check_links(self, late_s: float = 0.0) -> None:
        """:meth:`_judge_links`; while fewer than 2 vehicles are in the swarm the search
        waits for them (their take-backs go on), MissionFailed when that lasts
        FAIL_AFTER_MIN_WALL_S (at least the loss window) with none of them heard, or
        REGROUP_TIMEOUT_SIM_S while some are heard but not yet back (a busy machine or a
        GCS stall can run every vehicle's failsafe at once; landed, they need a minute)."""
        silent = self._judge_links(late_s)
        window = self._loss_window_wall_s()
        end = self.clock.wall() + max(FAIL_AFTER_MIN_WALL_S, window)
        regroup_end = self.clock.now() + REGROUP_TIMEOUT_SIM_S
        while len(self._active()) < 2:
            heard = [p.vehicle.sysid for p in self.particles
                     if not p.active and p.vehicle.alive(window)]  # fmt: skip
            if self.clock.wall() > end and (not heard or self.clock.now() > regroup_end):
                left = len(self._active())
                why = (f"no heartbeat for {LOST_AFTER_HEARTBEATS:g} heartbeat periods from "
                       f"vehicle(s) {', '.join(str(s) for s in silent)}" if not heard
                       else f"vehicle(s) {', '.join(str(s) for s in heard)} heard but not "
                       f"taken back within {REGROUP_TIMEOUT_SIM_S:.0f} sim s")  # fmt: skip
                raise MissionFailed(f"all vehicles lost: {why}" if left == 0
                                    else f"fewer than 2 vehicles remain: {why}")  # fmt: skip
            late_s = await self.clock.sleep(1.0 / self.scenario.mission.guard_rate_hz)
            silent = self._judge_links(late_s)

    def _loss_window_wall_s(self) -> float:
        """Wall seconds of silence after which a vehicle is lost: LOST_AFTER_HEARTBEATS
        heartbeat periods of sim time, at least LOST_AFTER_MIN_WALL_S."""
        heartbeats_s = LOST_AFTER_HEARTBEATS * HEARTBEAT_PERIOD_SIM_S / self.clock.speedup
        return max(heartbeats_s, LOST_AFTER_MIN_WALL_S)

    def _judge_links(self, late_s: float) -> list[int]:
        """Drop every active vehicle silent for LOST_AFTER_HEARTBEATS heartbeat periods (sim
        time) from the swarm, and every one heard out of GUIDED or disarmed (its GCS
        failsafe ran in a radio drop-out shorter than the loss window: it ignores GUIDED
        targets now); start taking back (:meth:`_take_back`) every lost one heard
        again. ``late_s``: how late (wall s) the search loop woke for this check; a GCS that
        slept through part of the window has not read its sockets, so vehicles are judged
        only once it has been awake on time for a whole window. Returns the silent ones'
        system ids."""
        window = self._loss_window_wall_s()
        now = self.clock.wall()
        if late_s > 0.5 * window:
            self._awake_since_wall = now
        judged = now - self._awake_since_wall >= window
        lost = []
        for p in self.particles:
            v = p.vehicle
            alive = v.alive(window)
            if not alive:
                lost.append(v.sysid)
            if p.active and not alive and judged:
                p.active = False
                p.lost_at_s.append(round(self.clock.now(), 2))
                silent_s = (now - v.state.heartbeat_wall) * self.clock.speedup
                self.event(f"vehicle {v.sysid} lost: no heartbeat for {silent_s:.1f} sim s; "
                           "dropped from the swarm")  # fmt: skip
            elif p.active and alive and not _flies_guided(v):
                p.active = False
                p.lost_at_s.append(round(self.clock.now(), 2))
                armed = "armed" if v.state.armed else "disarmed"
                self.event(f"vehicle {v.sysid} lost: heard in {_mode_name(v.state.mode)}, "
                           f"{armed}; dropped from the swarm")  # fmt: skip
            elif (not p.active and p.lost_at_s and alive and v.sysid not in self._taking_back
                  and self.clock.now() >= p.take_back_after_s):  # fmt: skip
                self._taking_back[v.sysid] = asyncio.create_task(self._take_back(p))
        return lost

    async def _take_back(self, p: Particle) -> None:
        """A lost vehicle heard again rejoins the swarm: at once if it still flies in GUIDED;
        otherwise (a restarted autopilot on the ground, or one whose GCS failsafe ran LAND or
        RTL) once it is in GUIDED again and, if it is on the ground, has asked-for streams
        again (a rebooted autopilot streams nothing until asked), has been re-armed (with the
        usual back-off) and has taken off towards its target altitude; one whose setup failed
        is configured first. It rejoins once its heartbeat says GUIDED and armed. Runs as a
        task of its own so the search never waits; every command is retried until its
        deadline (a lossy link), a failure is an event, tried again after
        TAKE_BACK_RETRY_SIM_S."""
        v = p.vehicle
        try:
            late = not p.configured
            if late:
                self.event(f"vehicle {v.sysid} answers: configuring it to join late")
                await self._configure_vehicle(p)
            st = v.state
            # disarmed: restarted, or landed by its failsafe (ArduCopter disarms on touchdown);
            # the landed state is not trusted here, its stream may be off on a budget
            grounded = not st.armed
            if grounded or st.mode != CopterMode.GUIDED:
                self.event(f"vehicle {v.sysid} is back in {_mode_name(st.mode)}, "
                           f"{'armed' if st.armed else 'disarmed'}"
                           f"{' on the ground' if grounded else ''}: taking it back")  # fmt: skip
                if grounded and not late:  # streams asked for just now when late
                    await self._fresh_position(v)
                await v.set_mode(CopterMode.GUIDED)
                if grounded:
                    # its target, but not below the search volume (a landed one's is the ground)
                    target_d = min(float(p.target[2]), self.scenario.search.max_ned[2])
                    await self._arm_and_climb(v, target_d, again=True)
                n, e, d = v.position_ned  # out of LAND or RTL low down: hold, above the floor
                hold = (n, e, min(d, self.scenario.search.max_ned[2]))
                await self._heard_flying_guided(v, hold)
                going_to_start = self.status == "go to start positions"
                # the next iteration gives it a target (before the search: its start)
                p.target = np.array(p.start_ned if going_to_start else hold, float)
            p.active = True
            p.rejoined_at_s.append(round(self.clock.now(), 2))
            self.event(f"vehicle {v.sysid} is back: rejoins the swarm")
        except CommandFailed as exc:
            p.take_back_after_s = self.clock.now() + TAKE_BACK_RETRY_SIM_S
            self.event(f"vehicle {v.sysid} not taken back ({exc}); trying again in "
                       f"{TAKE_BACK_RETRY_SIM_S:.0f} sim s")  # fmt: skip
        finally:
            self._taking_back.pop(v.sysid, None)

    async def _take_back_all(self) -> None:
        """--resume: every vehicle is taken back by :meth:`_take_back` (GUIDED again; re-armed
        and taken off if its GCS failsafe landed it), all at once, retried every
        TAKE_BACK_RETRY_SIM_S, for up to START_TIMEOUT_SIM_S; those taken back hold where
        they are meanwhile. One still out then is lost (taken back later as any lost
        vehicle); MissionFailed when fewer than 2 are back."""
        self.transition("take back")
        for p in self.particles:
            p.active = False
        end = self.clock.now() + START_TIMEOUT_SIM_S
        while not all(p.active for p in self.particles) and self.clock.now() < end:
            for p in self.particles:
                sysid = p.vehicle.sysid
                if (not p.active and sysid not in self._taking_back
                        and self.clock.now() >= p.take_back_after_s):  # fmt: skip
                    self._taking_back[sysid] = asyncio.create_task(self._take_back(p))
            self._guard_tick(None)
            await self.clock.sleep(1.0 / self.scenario.mission.guard_rate_hz)
        for task in self._taking_back.values():
            task.cancel()
        for p in self.particles:
            if not p.active:
                p.lost_at_s.append(round(self.clock.now(), 2))
                self.event(f"vehicle {p.vehicle.sysid} lost: not taken back within "
                           f"{START_TIMEOUT_SIM_S:.0f} sim s")  # fmt: skip
        if len(self._active()) < 2:
            raise MissionFailed("fewer than 2 vehicles taken back after the resume")

    async def _end_take_backs(self) -> None:
        """The search is over: wait up to FAIL_AFTER_MIN_WALL_S for vehicles lost within
        that time (a busy machine starves some out) to be heard again, then stop every
        take-back and bring every lost vehicle heard flying in GUIDED (also one stopped
        mid-take-off) back for the final action (one in LAND or RTL ends its flight itself)."""
        recent_s = FAIL_AFTER_MIN_WALL_S * self.clock.speedup
        end = self.clock.wall() + FAIL_AFTER_MIN_WALL_S
        while self.clock.wall() < end and any(
            not p.active and p.lost_at_s and self.clock.now() - p.lost_at_s[-1] < recent_s
            for p in self.particles
        ):
            self._judge_links(await self.clock.sleep(1.0 / self.scenario.mission.guard_rate_hz))
        for task in self._taking_back.values():
            task.cancel()
        window = self._loss_window_wall_s()
        for p in self.particles:
            v = p.vehicle
            flying = v.state.armed and v.state.mode == CopterMode.GUIDED
            if not p.active and p.lost_at_s and v.alive(window) and flying:
                p.active = True
                p.rejoined_at_s.append(round(self.clock.now(), 2))
                self.event(f"vehicle {v.sysid} is back: rejoins for the final action")

    async def _heard_flying_guided(self, v: VehicleLink, hold_ned: tuple[float, ...]) -> None:
        """Send ``v`` to ``hold_ned`` (mission frame, m) until its heartbeat says GUIDED and
        armed (ACKs come before the heartbeat that shows them, and :meth:`_judge_links` goes
        by the heartbeat); CommandFailed when that takes POSITION_TIMEOUT_SIM_S. The hold
        keeps one that left LAND just above the ground from settling there and disarming."""
        end = self.clock.now() + POSITION_TIMEOUT_SIM_S
        v.goto(hold_ned, 0.0)
        while not _flies_guided(v):
            if self.clock.now() > end:
                raise CommandFailed(f"vehicle {v.sysid}: heartbeat not GUIDED and armed within "
                                    f"{POSITION_TIMEOUT_SIM_S:.0f} sim s")  # fmt: skip
            await self.clock.sleep(0.2)
            v.goto(hold_ned, 0.0)

    async def _fresh_position(self, v: VehicleLink) -> None:
        """Ask a returning vehicle for the mission's streams again and wait until it reports
        a position (the one held may be from before it went silent); CommandFailed when
        none comes within POSITION_TIMEOUT_SIM_S."""
        held_t = v.state.position_t
        await v.request_streams(streams_for(self.sensor), warn=self.event)
        end = self.clock.now() + POSITION_TIMEOUT_SIM_S
        while v.state.position_t == held_t:
            if self.clock.now() > end:
                raise CommandFailed(f"vehicle {v.sysid}: no LOCAL_POSITION_NED within "
                                    f"{POSITION_TIMEOUT_SIM_S:.0f} sim s")  # fmt: skip
            await self.clock.sleep(0.2)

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
        self._record_separation(pos)

    async def _stream_states(self) -> None:
        """Emit every active vehicle's state at the guard rate, all mission long (for the
        bus and the view; only runs when there are listeners)."""
        dt = 1.0 / self.scenario.mission.guard_rate_hz
        while True:
            for p in self._active():
                v = p.vehicle
                if v.state.position_local is None:
                    continue
                self.emit("vehicle", {"t": v.state.position_t, "sysid": v.sysid,
                                      "position_ned": list(v.position_ned),
                                      "velocity_ned": list(v.state.velocity_ned),
                                      "attitude_rpy": list(v.state.attitude_rpy),
                                      "armed": v.state.armed, "mode": v.state.mode,
                                      "concentration": v.state.concentration,
                                      "battery": v.state.battery_pct if v.state.battery_pct >= 0
                                      else None,
                                      "rotor_speeds": list(v.state.rotor_speeds),
                                      "target_ned": [float(x) for x in p.target]})  # fmt: skip
            await self.clock.sleep(dt)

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
            next_iteration += s.pso.period_s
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
            self.progress.iteration(self.iteration, gbest_val, spread, self.min_separation,
                                    int(active.sum()), self.clock.now())  # fmt: skip
            self.emit("iteration", {
                "iteration": self.iteration, "t": self.clock.now(),
                "gbest_position_ned": [float(x) for x in gbest_pos],
                "gbest_concentration": gbest_val, "spread_m": spread,
                "min_separation_m": self.min_separation, "status": self.status,
            })  # fmt: skip
            self.checkpoints.save(self)
            if self._converged(spread, int(active.sum())):
                self.converged = True
                self.transition("converged")
                return
        self.event(f"no convergence within {s.pso.max_iterations} iterations")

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

    async def _estimate_or_none(self):
        """The source estimate from what was sampled, or None (recorded as an event) when
        there is nothing to fit or the fit fails."""
        if not self.all_samples:
            self.event("no source estimate: no gas samples")
            return None
        try:
            return await self._estimate()
        except (ValueError, np.linalg.LinAlgError) as exc:
            self.event(f"no source estimate: {exc}")
            return None

    async def _estimate(self):
        """The source fit over a snapshot of the samples, in a worker thread: with unknowns
        it takes long enough (0.1-1 s) to starve the vehicles of heartbeats on the loop."""
        estimate = await self.clock.to_thread(self._fit_source, list(self.all_samples))
        q_sigma, e = estimate.q_sigma, self.scenario.estimate
        self.event(
            "source estimate: max at "
            + ", ".join(f"{x:.2f}" for x in estimate.max_position_ned)
            + f"; Q {estimate.q:.3g} "
            + ("(not fixed by the samples)" if q_sigma is None else f"+- {q_sigma:.2g}")
            + (f"; fitted {', '.join(e.unknown)} too" if e.unknown else "")
        )
        return estimate

    def _fit_source(self, samples: list) -> SourceEstimate:
        """gcs/search/source_fit.py on (sysid, sample) pairs, as the scenario's [estimate]
        and [sensor] say."""
        pts = np.array([x.position_ned for _, x in samples])
        vals = np.array([x.concentration for _, x in samples])
        s, e, sensor = self.scenario.search, self.scenario.estimate, self.scenario.sensor
        counts = None
        if e.average_cell_m > 0.0:  # an unsteady plume: fit the time-averaged field
            pts, vals, counts = average_by_location(pts, vals, e.average_cell_m)
        prior = self.plume.steady_equivalent(s.min_ned, s.max_ned)  # (3.6) for the mean field
        return fit_source(pts, vals, prior, s.min_ned, s.max_ned, unknown=e.unknown,
                          noise_rel=sensor.noise_rel, noise_abs=sensor.noise_abs,
                          counts=counts)  # fmt: skip

    def _landing_spots(self) -> dict[int, np.ndarray]:
        """Distinct ground columns for the drones, on a grid of 2 x separation around the
        swarm's centre, each drone taking the nearest free spot at its own altitude. In a
        vertical search plane the drones stand above one another: landing straight down
        would bring them together."""
        active = self._active()
        pos = self.fleet.positions([p.vehicle.sysid for p in active])
        spacing = 2.0 * max(self.scenario.mission.separation_m, 1.0)
        k = math.ceil(math.sqrt(len(active)))
        centre = pos.mean(axis=0)
        grid = [centre[:2] + spacing * np.array([i - (k - 1) / 2, j - (k - 1) / 2])
                for i in range(k) for j in range(k)]  # fmt: skip
        pairs = sorted((np.linalg.norm(pos[a, :2] - g), a, b)
                       for a in range(len(active)) for b, g in enumerate(grid))  # fmt: skip
        spots: dict[int, np.ndarray] = {}
        used: set[int] = set()
        for _, a, b in pairs:
            if a not in spots and b not in used:
                spots[a] = np.array([grid[b][0], grid[b][1], pos[a, 2]])
                used.add(b)
        return {active[a].vehicle.sysid: spot for a, spot in spots.items()}

    async def _spread_out_for_landing(self) -> None:
        spots = self._landing_spots()
        for p in self._active():
            p.target = spots[p.vehicle.sysid]
        lo = np.minimum(np.array(self.scenario.search.min_ned), np.min(list(spots.values()), 0))
        hi = np.maximum(np.array(self.scenario.search.max_ned), np.max(list(spots.values()), 0))
        guard = dataclasses.replace(self.guard, min_ned=tuple(lo), max_ned=tuple(hi))
        end = self.clock.now() + START_TIMEOUT_SIM_S
        while self.clock.now() < end:
            self._guard_tick(None, guard)
            if all(math.dist(p.vehicle.position_ned[:2], p.target[:2]) < 0.5
                   for p in self._active() if _flies_guided(p.vehicle)):  # fmt: skip
                return  # (one whose GCS failsafe ran in a radio drop-out is landing already)
            await self.clock.sleep(1.0 / self.scenario.mission.guard_rate_hz)
        self.event("landing spots not all reached; landing anyway")

    async def _final_action(self) -> None:
        action = self.scenario.mission.final_action
        self.transition(f"final action: {action}")
        if action == "hold":
            return
        if action == "land":
            self.event("spreading out over separate landing spots")
            await self._spread_out_for_landing()
        command = "land" if action == "land" else "return_to_launch"
        await self._each(action, lambda p: self._end_flight(p.vehicle, command))
        end = self.clock.now() + LANDING_TIMEOUT_SIM_S
        window = self._loss_window_wall_s()
        # every vehicle heard, also one out of the swarm (its failsafe landing it)
        while any(p.vehicle.state.armed and p.vehicle.alive(window) for p in self.particles):
            if self.clock.now() > end:
                self.event("vehicles still armed after the landing timeout")
                return
            self._record_separation(self.fleet.positions([p.vehicle.sysid for p in self._active()]))
            await self.clock.sleep(0.5)
        self.event("all vehicles landed and disarmed")

    async def _end_flight(self, v: VehicleLink, command: str) -> None:
        """``v.land()`` or ``v.return_to_launch()``; refused is fine when the vehicle is on
        the ground or already in LAND or RTL (its GCS failsafe ran in a radio drop-out)."""
        try:
            await getattr(v, command)()
        except CommandFailed:
            if v.state.armed and v.state.mode not in (CopterMode.LAND, CopterMode.RTL):
                raise
            self.event(f"vehicle {v.sysid}: already {_mode_name(v.state.mode)}"
                       f"{'' if v.state.armed else ', landed'}")  # fmt: skip

    def _record_separation(self, pos: np.ndarray) -> None:
        """Keep the smallest distance between any two drones seen so far (``pos``: (N, 3))."""
        if len(pos) >= 2:
            gaps = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
            np.fill_diagonal(gaps, np.inf)
            self.min_separation = min(self.min_separation, float(gaps.min()))

    def _summary(self, estimate) -> dict[str, Any]:
        s = self.scenario
        truth_pos, truth_val = self.plume.true_maximum(s.search.min_ned, s.search.max_ned)
        summary: dict[str, Any] = {
            "converged": self.converged and self.failure is None,
            "iterations": self.iteration,
            "sim_time_s": round(self.clock.now(), 3),
            "wall_time_s": round(time.monotonic() - self._wall_start, 3),
            "scenario": s.source,
            "sensor": self.sensor,
            "signed": self.fleet.signing_key is not None,
            "separation_m": s.mission.separation_m,
            "failure": self.failure,
            "true_max_position_ned": list(truth_pos),
            "true_max_concentration": truth_val,
            "true_max_of": self.plume.truth,  # the steady field, or an unsteady one's time average
            "min_separation_m": self.min_separation if math.isfinite(self.min_separation) else None,
            "gcs_tick_late_ms": _lateness_ms(self.tick_late_s),
            "sim_wall_ratio": self.clock.sim_wall_ratio(),  # measured from the vehicles' clocks
            "clock": self.clock.report(),  # how sim time was kept (gcs/link/clock.py)
        }
        if self.resumed_from is not None:
            summary["resumed_from_iteration"] = self.resumed_from
        # what each link's decoders dropped (gcs/link/decode_stats.py), and systems heard that
        # are not in the mission (a heartbeat makes a vehicle; they are never flown)
        summary["link_decode"] = {t.url: t.stats.to_json() for t in self.fleet.transports}
        flown = {p.vehicle.sysid for p in self.particles}
        summary["strangers"] = sorted(s for s in self.fleet.vehicles if s not in flown)
        summary["planner"] = self.scenario.planner.name
        if self.swarm is not None:  # where the planner believes the maximum is
            planned = [float(x) for x in self.swarm.estimate]
            summary["planner_estimate_ned"] = planned
            summary["planner_estimate_error_m"] = math.dist(planned, truth_pos)
        if self.swarm is not None and np.isfinite(self.swarm.gbest[1]):
            best_pos, best_val = self.swarm.gbest
            summary["best_position_ned"] = [float(x) for x in best_pos]
            summary["best_concentration"] = best_val
            summary["error_m"] = float(np.linalg.norm(best_pos - np.array(truth_pos)))
        else:
            summary["best_position_ned"] = None
            summary["best_concentration"] = None
            summary["error_m"] = None
        if estimate is not None:
            est = estimate.to_json()
            est["max_error_m"] = math.dist(estimate.max_position_ned, truth_pos)
            src = s.plume.source_ned
            true_outlet = (src[0], src[1], src[2] - s.plume.stack_height)
            est["source_error_m"] = math.dist(estimate.position_ned, true_outlet)
            summary["source_estimate"] = est
        else:
            summary["source_estimate"] = None
        summary["vehicles"] = {
            str(p.vehicle.sysid): {
                "samples": p.samples,
                "lost": len(p.lost_at_s),
                "lost_at_s": p.lost_at_s,
                "rejoined_at_s": p.rejoined_at_s,
                "in_swarm": p.active,
                "final_mode": _mode_name(p.vehicle.state.mode),
                "armed": p.vehicle.state.armed,
                "start_ned": list(p.start_ned),
                "sensor_fault": self.sensor_faults.get(p.vehicle.sysid),
                "best_iterations": p.best_iterations,
                "command_retries": p.vehicle.command_retries,
                "duplicates_ignored": p.vehicle.duplicates,
                "clock": self.clock.vehicle_report(p.vehicle.sysid),
            }
            for p in self.particles
        }
        return summary


def _flies_guided(v: VehicleLink) -> bool:
    """The vehicle's last heartbeat says GUIDED and armed (it follows GUIDED targets)."""
    return v.state.armed and v.state.mode == CopterMode.GUIDED


def _mode_name(number: int) -> str:
    try:
        return CopterMode(number).name
    except ValueError:
        return str(number)


def _lateness_ms(late_s: list[float]) -> dict[str, float | int] | None:
    """How late the search loop's ticks woke (ms of wall time): count, mean, p99, max."""
    if not late_s:
        return None
    ms = np.asarray(late_s) * 1000.0
    return {
        "ticks": int(ms.size),
        "mean": round(float(ms.mean()), 3),
        "p99": round(float(np.percentile(ms, 99)), 3),
        "max": round(float(ms.max()), 3),
    }
