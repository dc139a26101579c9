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

This module holds the mission's record and runs its phases in order. The flight phases are
objects of their own in gcs/flight/, each given the same narrow view (gcs/flight/context.py):
``takeoff`` (configure, with the formation-safe GCS failsafe, to go to start), ``link_watch``
(who is lost), ``recovery`` (rejoining), ``landing`` (the final action). None of them sends a
target: each proposes, and one sender (gcs/flight/targets.py) guards every proposal against
every airborne vehicle and sends it, from take-off to the last touchdown. The search in
gcs/search/ (``search_loop``: planner steps and stop rules; ``source_estimate``: the fit) is
still mixed into :class:`Mission`, as it owns the record a checkpoint saves; summary.json's
content is gcs/summary.py's. Every task the mission starts it ends before :meth:`Mission.run`
returns (and so before the links close).
"""

from __future__ import annotations

import asyncio
import functools
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gcs.checkpoint import CHECKPOINT_NAME, Checkpoint, CheckpointError, CheckpointWriter
from gcs.disk_worker import DiskWorker
from gcs.flight.context import FlightContext
from gcs.flight.landing import Landing
from gcs.flight.link_watch import LinkWatch
from gcs.flight.members import MissionFailed, Particle
from gcs.flight.recovery import Recovery
from gcs.flight.takeoff import TakeOff
from gcs.flight.targets import TargetSender
from gcs.link.clock import LockstepClock, MissionClock
from gcs.link.fleet import Fleet
from gcs.link.vehicle_link import CommandFailed
from gcs.loop_stall import LoopStallMeter
from gcs.outputs import OutputError, ProgressDisplay, SamplesWriter, write_summary
from gcs.search.record import SearchRecord
from gcs.search.search_loop import SearchLoop
from gcs.search.source_estimate import SourceEstimation
from gcs.search.starts import start_positions
from gcs.summary import mission_summary
from protocol.plume import Plume, plume_from_section
from protocol.scenario import Scenario, scenario_to_dict

__all__ = ["Mission", "MissionFailed"]

log = logging.getLogger("plumefleet.gcs")

GAS_TIMEOUT_SIM_S = 20.0  # --sensor vehicle: sim s after configure for a first gas reading


class Mission:
    """Fly one scenario with the vehicles of a fleet: the phases in order, their outputs.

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
        self.plume: Plume = plume_from_section(scenario.plume)
        self.status = "connect"
        self.phases: list[dict[str, Any]] = []  # every transition: name, sim s, wall Unix s
        self.lockstep = isinstance(clock, LockstepClock)
        self.samples_writer: SamplesWriter | None = None
        self.failure: str | None = None
        self._abort_reason: str | None = None
        self._body: asyncio.Task | None = None
        self.wall_start = time.monotonic()  # wall s (monotonic) the mission began
        self.resume = resume  # --resume: the checkpoint the search goes on from
        self.disk = DiskWorker()  # samples.csv and checkpoint.json writes, off the loop
        self.loop_stalls = LoopStallMeter()  # how long the loop was held (summary.json)
        self._loop: asyncio.AbstractEventLoop | None = None  # run()'s, for the disk's reports
        self.checkpoints = CheckpointWriter(out_dir / CHECKPOINT_NAME, on_error=self._disk_event,
                                            disk=self.disk)  # fmt: skip
        # the phases, each an object on the same narrow view (gcs/flight/context.py)
        self.flight = FlightContext(scenario, clock, fleet, sensor, self.event)
        self.targets = TargetSender(self.flight)  # the one way out for every target
        self.links = LinkWatch(self.flight, on_return=lambda p: self.recovery.start(p),
                               returning=lambda sysid: self.recovery.returning(sysid))  # fmt: skip
        self.takeoff = TakeOff(self.flight, self.links, self.targets)
        self.recovery = Recovery(self.flight, self.takeoff, self.links)
        self.record = SearchRecord()  # what the search found (checkpoint, summary.json)
        self.search = SearchLoop(self.flight, self.links, self.targets, self.record, self, seed)
        self.estimation = SourceEstimation(scenario, clock, self.plume, self.record, self.event)
        self.landing = Landing(self.flight, self.takeoff, self.links, self.recovery)

    def emit(self, kind: str, payload: dict[str, Any]) -> None:
        """``payload`` to every listener that takes ``kind`` (a listener with a ``kinds``
        attribute takes only those; gcs/flight_log.py)."""
        for listener in self.listeners:
            if not _takes(listener, kind):
                continue
            try:
                listener(kind, payload)
            except Exception:  # a listener must never stop the mission
                log.exception("listener failed on %s", kind)

    def event(self, text: str) -> None:
        log.info(text)
        self.progress.event(text)
        self.emit("event", {"t": self.clock.now(), "text": text})

    def after_disk(self, fn: Callable[[], None]) -> None:
        """Call ``fn`` on the mission's loop once every write handed to the disk so far is
        done (a progress line printed only when what it reports is on the disk)."""
        self.disk.submit(lambda: self._on_loop(fn))

    def _on_loop(self, fn: Callable[[], None]) -> None:
        self._loop.call_soon_threadsafe(fn)  # set by run(), before anything is written

    def save_checkpoint(self) -> None:
        """checkpoint.json after this iteration (gcs/checkpoint.py), on the disk's thread."""
        self.checkpoints.save(self)

    def _disk_event(self, text: str) -> None:
        """:meth:`event` for a report from the disk's thread: run on the mission's loop."""
        self._on_loop(functools.partial(self.event, text))

    @property
    def particles(self) -> list[Particle]:
        """Every vehicle the mission flies (the flight phases' list)."""
        return self.flight.particles

    @particles.setter
    def particles(self, value: list[Particle]) -> None:
        self.flight.particles = value

    def transition(self, status: str) -> None:
        """Enter mission phase ``status`` (an event; summary.json's ``phases`` keep the sim
        and wall times, so that the vehicles' truth logs can be read by phase)."""
        self.status = status
        self.phases.append({"phase": status, "t": round(self.clock.now(), 3),
                            "wall_unix_s": round(time.time(), 3)})  # fmt: skip
        self.event(f"mission: {status}")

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
        self._loop = asyncio.get_running_loop()
        append_at = self.resume.samples_bytes if self.resume is not None else None
        if self.resume is None:
            self.checkpoints.discard()
        self.samples_writer = SamplesWriter(self.out_dir / "samples.csv",
                                            on_error=self._disk_event, append_at=append_at,
                                            disk=self.disk)  # fmt: skip
        helpers = [asyncio.create_task(self.loop_stalls.run())]
        if any(_takes(listener, "vehicle") for listener in self.listeners):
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
            await self.recovery.close()
            for task in helpers:
                task.cancel()
            await asyncio.gather(*helpers, return_exceptions=True)  # all ended before the links
            self.samples_writer.flush()
            self.samples_writer.close()
            self.disk.close()  # every row and checkpoint handed over is on the disk
            await asyncio.sleep(0)  # and a failure the disk reported is an event
        if self.failure is not None:
            estimate = await self.estimation.estimate_or_none()
        summary = mission_summary(self, estimate)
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
        self.transition("configure")
        await self.takeoff.configure()
        if self.sensor == "vehicle":
            helpers.append(asyncio.create_task(self._watch_gas()))
        helpers.append(asyncio.create_task(self.targets.run()))  # to the last touchdown
        if self.resume is None:
            await self.takeoff.take_off(self.transition)
            self.transition("go to start positions")
            await self.takeoff.go_to_start()
        else:
            self.transition("take back")
            self.flight.swarm_phase = "search"  # each holds where it is taken back
            await self.recovery.take_back_all()
        await self.search.run()
        self.checkpoints.save(self, finished=True)  # nothing left to resume
        await self.recovery.end_take_backs()
        self.transition("source estimate")
        estimate = await self.estimation.estimate_or_none()  # a failed fit is an event
        await self.landing.final_action(self.transition)
        return estimate

    async def _watch_gas(self) -> None:
        """--sensor vehicle: after GAS_TIMEOUT_SIM_S, name each vehicle of the mission that
        sent no gas reading, in the swarm or out of it for now (a stock vehicle still waiting
        for its position estimate has left the swarm for a while); abort when none did."""
        await self.clock.sleep(GAS_TIMEOUT_SIM_S)
        name = self.fleet.gas_name
        silent = [p.vehicle.sysid for p in self.particles if p.vehicle.gas_readings == 0]
        for sysid in silent:
            self.event(f"vehicle {sysid}: no NAMED_VALUE_FLOAT {name!r} within "
                       f"{GAS_TIMEOUT_SIM_S:.0f} sim s; it flies without gas readings")  # fmt: skip
        if len(silent) == len(self.particles):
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
            self.event(f"resuming the search after iteration {self.record.resumed_from} "
                       f"({len(self.record.all_samples)} samples kept)")  # fmt: skip

    async def _stream_states(self) -> None:
        """Emit every active vehicle's state at the guard rate, all mission long (for the
        bus and the view; only runs when there are listeners)."""
        dt = 1.0 / self.scenario.mission.guard_rate_hz
        while True:
            for p in self.particles:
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
            await self.clock.idle(dt)  # an output: its ticks must not split lockstep rounds


def _takes(listener: Callable[[str, dict[str, Any]], None], kind: str) -> bool:
    """Whether ``listener`` wants events of ``kind`` (all, unless it names its ``kinds``)."""
    kinds = getattr(listener, "kinds", None)
    return kinds is None or kind in kinds
