"""One SITL vehicle process: the clock, the link, the autopilot and the gas sensor.

Both loops are built on one core, :meth:`Vehicle.advance_to`: step physics in whole steps up
to a sim time, in batches of SERVICE_S, and after each batch update the mission protocol
and send the telemetry due (reading the link too when free-running, only when a poll says a
datagram waits). Everything sent in a batch (replies and telemetry) leaves at its end in one
write: on UDP one datagram holding several frames (sitl.link), so no frame waits longer than
one batch and a batch with nothing due sends nothing.

- Free-running (the default) keeps sim time at ``speedup`` x wall time: it advances to where
  the wall clock says sim time is, reads the link, and sleeps in ``select`` until the next
  batch that has telemetry due or a datagram arrives. When the machine cannot keep up it
  never skips physics: it lets sim time fall behind, says so (STATUSTEXT and log), and
  carries on.
- Lockstep (``--lockstep``, sitl/lockstep.py) advances only when the ground station's clock
  grants it: on each grant it first reads the link until it holds every message the ground
  station says it sent (so what was sent before the grant is applied before it steps),
  advances to the grant's end, sends the telemetry due and answers "ready" with how many
  messages it sent. Nothing it does then depends on wall time, so a run repeats exactly.
"""

from __future__ import annotations

import logging
import math
import select
import signal
import time
from collections import Counter, deque
from pathlib import Path
from typing import TYPE_CHECKING

from protocol.frames import geodetic_from_ned
from protocol.mavlink import frame, new_codec
from protocol.mavlink import mavlink as mav
from protocol.plume import plume_from_section
from protocol.scenario import Scenario
from protocol.statustext import statustext_chunks
from protocol.tlog import TRUTH_RATE_HZ
from sitl.autopilot import ParamStore
from sitl.command_repeats import CommandRepeats
from sitl.commands import handle_message
from sitl.environment import GasSensor, GustDisturbance
from sitl.guided_commands import TargetRate, TargetStamps
from sitl.link import Link
from sitl.mission_protocol import MissionProtocol
from sitl.personality import PERSONALITIES
from sitl.profile import DEFAULT, Profile
from sitl.simulation import NATIVE, Simulation
from sitl.telemetry import landed_state

if TYPE_CHECKING:
    from sitl.lockstep import LockstepClient
    from sitl.truth_log import TruthLog

__all__ = ["Vehicle"]

log = logging.getLogger("plumefleet.sitl")

MAX_LAG_S = 0.25  # wall seconds behind before sim time is allowed to slip
LAG_REPORT_INTERVAL_S = 10.0
SERVICE_S = 0.01  # sim s per batch of physics steps (10 at SIM_RATE_HZ 1000): telemetry and
#                   the link are served between batches
MAX_NAP_S = 0.05  # free-running: the longest select between two looks at the clock (wall s)
HELLO_EVERY_S = 0.2  # lockstep: "here" again this often (wall s) until the first grant
DRAIN_TIMEOUT_S = 0.5  # lockstep: a message the ground station sent that has not come
#                        after this long (wall s) is taken as lost on the way


class Vehicle:
    """A simulated ArduCopter-like (or, with ``--stock-px4``, PX4-like) vehicle behind a
    MAVLink link; to its message handlers, a :class:`sitl.commands.CommandedVehicle`.

    Parameters
    ----------
    system_id : MAVLink system id (1-254).
    link : the MAVLink link (UDP, TCP server or serial; see sitl.link).
    scenario : plume, origin, sensor noise.
    spawn_ned : where the vehicle boots (on the ground when d = 0).
    params_path : parameter file (None: not persisted).
    speedup : sim seconds per wall second.
    seed : seeds the sensor noise and gusts.
    signing_key : MAVLink 2 signing secret or None.
    profile : what the vehicle imitates (sitl.profile: our default, stock ArduCopter or stock
        PX4, whose EKF origins are where they boot, so their local frames start at the spawn
        point); its firmware picks the autopilot, telemetry, handlers and parameters
        (sitl.personality).
    truth_log : where every frame sent and received and the true state go (``--tlog``,
        sitl/truth_log.py), or None.
    """

    def __init__(
        self,
        system_id: int,
        link: Link,
        scenario: Scenario,
        spawn_ned: tuple[float, float, float],
        params_path: Path | None,
        speedup: float = 1.0,
        seed: int = 0,
        signing_key: bytes | None = None,
        profile: Profile = DEFAULT,
        truth_log: TruthLog | None = None,
    ) -> None:
        self.system_id = system_id
        self.truth_log = truth_log
        self.link = link
        self.speedup = speedup
        self.profile = profile
        self.origin = (scenario.origin.lat, scenario.origin.lon, scenario.origin.alt)
        if profile.own_origin:  # the origin moves to the spawn point, the vehicle to 0, 0
            self.origin = geodetic_from_ned(self.origin, spawn_ned[0], spawn_ned[1], 0.0)
            spawn_ned = (0.0, 0.0, spawn_ned[2])
        self.codec = new_codec(system_id, 1, signing_key)
        self.counters: Counter[str] = Counter()
        self._text_id = 0  # the id of the last long STATUSTEXT's chunks
        personality = PERSONALITIES[profile.firmware]
        self.handlers = personality.handlers
        self.params = ParamStore(
            params_path,
            {
                **personality.param_defaults,
                "SYSID_THISMAV": system_id,
                "SIM_NOISE_REL": scenario.sensor.noise_rel,
                "SIM_NOISE_ABS": scenario.sensor.noise_abs,
                "SIM_PLUME_HZ": scenario.sensor.rate_hz,
            },
            stock=profile.stock_params,
            extra=personality.extra_params,
        )
        self.plume = plume_from_section(scenario.plume)
        self.seed = seed
        self._gust_settings: tuple[float, float] | None = None
        self._plume_hz: float | None = None
        sim = Simulation(physics_rate_hz=self.params["SIM_RATE_HZ"],
                         initial_state=(*spawn_ned, *(0.0,) * 9))  # fmt: skip
        self.service_steps = max(1, round(SERVICE_S / sim.dt))
        self.clock_offset_steps = 0  # the fleet's sim time minus ours, in steps (lockstep)
        self._truth_every = max(1, round(1.0 / (TRUTH_RATE_HZ * sim.dt)))  # steps per sample
        self._truth_next = self._truth_every  # the fleet step of the next truth sample
        self.autopilot = personality.autopilot(sim, self.params, self.announce,
                                               profile.position_ready_s)  # fmt: skip
        self.sensor = GasSensor(self.plume, seed=seed, response_s=scenario.sensor.response_s,
                                threshold=scenario.sensor.threshold)  # fmt: skip
        self.telemetry = personality.telemetry(self)
        mission_path = params_path.with_suffix(".mission.json") if params_path else None
        self.missions = MissionProtocol(self, mission_path)
        self.repeats = CommandRepeats()  # retried take-offs, relative yaws ... run once
        self.target_stamps = TargetStamps()  # late setpoints ignored by their time stamp
        self.target_rate = TargetRate()  # a setpoint flood cut to 50 Hz
        self.on_params_changed()
        self._stop = False
        self.steps = 0  # physics steps since boot
        self.sent = 0  # MAVLink messages sent since boot
        self.received = 0  # MAVLink messages received since boot (bad ones too)
        self._held: deque = deque()  # datagrams read but not yet decoded (lockstep draining)
        self._written_off = 0  # lockstep: messages the ground station sent that never came
        for problem in self.params.load_problems:
            log.warning(problem)

    # -- services for handlers -----------------------------------------------------------------
    def send(self, msg) -> None:
        """Encode one message (once, for every peer) and queue it on the link; it leaves at
        the end of the batch (:meth:`advance_to`) or of the loop's turn."""
        self.sent += 1
        data = frame(msg, self.codec)
        self.link.send(data)
        if self.truth_log is not None:
            self.truth_log.write(data)

    def announce(self, severity: int, text: str) -> None:
        """A STATUSTEXT to every peer (a text over 50 bytes in chunks, protocol/statustext.py;
        when the telemetry lets it go, :meth:`Telemetry.texts_out`) and a log line."""
        log.info("sysid %d t=%.2f: %s", self.system_id, self.autopilot.time_s, text)
        self._text_id = self._text_id % 65535 + 1
        chunks = [mav.MAVLink_statustext_message(severity, chunk, text_id, seq)
                  for chunk, text_id, seq in statustext_chunks(text, self._text_id)]  # fmt: skip
        for msg in self.telemetry.texts_out(chunks):
            self.send(msg)

    def on_params_changed(self) -> None:
        """Apply parameter values: gains, sensor noise, gusts, stream rates."""
        p = self.params
        self.autopilot.apply_params()
        self.sensor.noise_rel = p["SIM_NOISE_REL"]
        self.sensor.noise_abs = p["SIM_NOISE_ABS"]
        self.sensor.fault = int(p["SIM_GAS_FAULT"])
        self.sensor.fault_start_s = p["SIM_GAS_FAULT_T"]
        gusts = (p["SIM_GUST_SIGMA"], p["SIM_GUST_TAU"])
        if gusts != self._gust_settings:  # a new process only when its settings change
            self._gust_settings = gusts
            sigma, tau = gusts
            self.autopilot.sim.disturbances = [
                GustDisturbance(axis, sigma, tau, seed=self.seed * 10 + i)
                for i, axis in enumerate(("fn", "fe"))
            ] if sigma > 0.0 else []  # fmt: skip
        if self.profile.gas_sensor and p["SIM_PLUME_HZ"] != self._plume_hz:
            # only a change of SIM_PLUME_HZ sets the gas stream's rate: another PARAM_SET must
            # not undo a GCS's SET_MESSAGE_INTERVAL for it
            self._plume_hz = p["SIM_PLUME_HZ"]
            self.telemetry.streams["NAMED_VALUE_FLOAT"].interval_s = 1.0 / self._plume_hz

    def read_gas(self) -> float | None:
        """The gas sensor's report at the vehicle's true position now (None: a failed sensor
        that reports nothing; SIM_GAS_FAULT)."""
        s = self.autopilot.sim.plant.state
        return self.sensor.report(s[0], s[1], s[2], self.autopilot.time_s)

    @property
    def link_stats(self) -> dict[str, int]:
        bad = self.counters["bad_data"] + self.counters["signing_rejected"]
        total = max(1, self.counters["messages"] + bad)
        return {"errors": bad, "drop_rate_centipct": int(10000 * bad / total)}

    # -- the loop ----------------------------------------------------------------------------
    def stop(self, *_args: object) -> None:
        """Ask the loop to end (signal handler)."""
        self._stop = True

    def receive(self, up_to: int | None = None) -> None:
        """Decode and act on every datagram waiting, or only until ``up_to`` messages have
        been received since boot (the rest wait for the next call); nothing in them can stop
        the loop."""
        arrived = self.link.receive()
        self.counters["datagrams"] += len(arrived)  # what the link delivered (tests count it)
        self._held.extend(arrived)
        while self._held and (up_to is None or self.received < up_to):
            data, _addr, decoder = self._held.popleft()
            self._decode(data, decoder)

    def _decode(self, data: bytes, decoder) -> None:
        signing = decoder.signing
        rejected_before = signing.reject_count + signing.badsig_count
        try:
            messages = decoder.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed input even when robust
            self.counters["bad_data"] += 1
            self.received += 1
            decoder.buf = bytearray()
            decoder.buf_index = 0
            return
        rejected = signing.reject_count + signing.badsig_count - rejected_before
        self.counters["signing_rejected"] += rejected
        self.received += rejected + len(messages)
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                self.counters["bad_data"] += 1
                continue
            self.counters["messages"] += 1
            if self.truth_log is not None:
                self.truth_log.write(msg.get_msgbuf())
            try:
                handle_message(self, msg, self.handlers)
            except Exception:  # a handler bug must not take the vehicle down
                self.counters["handler_errors"] += 1
                log.exception("sysid %d: error handling %s", self.system_id, msg.get_type())

    def send_due_telemetry(self) -> None:
        for msg in self.telemetry.due(self.autopilot.time_s):
            self.send(msg)

    def advance_to(self, t_s: float, read_link: bool) -> None:
        """Step physics in whole steps up to sim time ``t_s`` (s since boot), in batches
        that end on multiples of SERVICE_S; after each batch read the link (if
        ``read_link`` and a datagram waits), update the mission protocol, send the telemetry
        due and flush the link (what the batch sent leaves together)."""
        ap = self.autopilot
        link = self.link
        truth = self.truth_log
        target = math.floor(t_s / ap.sim.dt + 1e-6)
        while self.steps < target:
            n = min(target - self.steps, self.service_steps - self.steps % self.service_steps)
            ap.advance(n)
            self.steps += n
            if self.steps % self.service_steps == 0:
                if truth is not None and self.steps + self.clock_offset_steps >= self._truth_next:
                    self._sample_truth()
                if read_link and link.readable():
                    self.receive()
                self.missions.update()
                self.send_due_telemetry()
                link.flush()

    def _sample_truth(self) -> None:
        """The true state to the truth log at the fleet's sim time now; the next sample is
        due at the next multiple of its interval on the fleet's clock, so that the vehicles
        of a lockstep run sample at the same instants."""
        ap = self.autopilot
        step = self.steps + self.clock_offset_steps
        self.truth_log.sample(step * ap.sim.dt, ap.sim.plant.state, self.origin, landed_state(ap))
        self._truth_next = self._truth_step_after(step)

    def _truth_step_after(self, step: int) -> int:
        """The first fleet step after ``step`` on the truth log's grid (multiples of its
        interval; the vehicle samples at the end of that batch)."""
        return (step // self._truth_every + 1) * self._truth_every

    def run(self, lockstep: LockstepClient | None = None) -> None:
        """Fly until SIGINT/SIGTERM, free-running or on ``lockstep``'s grants."""
        signal.signal(signal.SIGTERM, self.stop)
        signal.signal(signal.SIGINT, self.stop)
        how = "lockstep" if lockstep else f"speedup {self.speedup:g}"
        physics = "compiled batch" if NATIVE else "Python"
        log.info("sysid %d: up on %s, %s, physics %g Hz (%s)", self.system_id, self.link.kind,
                 how, self.autopilot.sim.physics_rate_hz, physics)  # fmt: skip
        try:
            if lockstep is None:
                self._run_free()
            else:
                self._run_lockstep(lockstep)
        finally:
            log.info("sysid %d: stopping at sim t=%.2f s; counters %s", self.system_id,
                     self.autopilot.time_s, dict(self.counters))  # fmt: skip
            if lockstep is not None:
                lockstep.close()
            self.link.flush()
            self.link.close()
            if self.truth_log is not None:
                self.truth_log.close()
                if self.truth_log.failure:  # e.g. a full disk: the flight went on without it
                    log.warning("sysid %d: %s", self.system_id, self.truth_log.failure)

    def _run_free(self) -> None:
        """Sim time at ``speedup`` x wall time (see the module docstring)."""
        dt = self.autopilot.sim.dt
        wall0 = time.monotonic()
        sim0 = self.steps * dt
        last_lag_report = -LAG_REPORT_INTERVAL_S
        while not self._stop:
            if self.truth_log is not None:
                self.truth_log.tick()  # flushed within a second however slow sim time runs
            now = time.monotonic()
            target = sim0 + (now - wall0) * self.speedup
            behind_s = (target - self.steps * dt) / self.speedup
            if behind_s > MAX_LAG_S:  # cannot keep up: slow sim time rather than skip physics
                wall0 += behind_s
                target -= behind_s * self.speedup
                self.counters["lag_events"] += 1
                if now - last_lag_report > LAG_REPORT_INTERVAL_S:
                    last_lag_report = now
                    self.announce(
                        4, f"SITL: cannot keep up with speedup {self.speedup:g}, sim time slowed"
                    )
            self.advance_to(target, read_link=True)
            if self.link.readable():
                self.receive()
            self.link.flush()  # the replies to what just came
            batch_s = self.service_steps * dt
            next_batch = (self.steps // self.service_steps + 1) * batch_s
            due = self.telemetry.next_due_s  # nothing to send before it: nap to its batch
            if math.isfinite(due):  # (a datagram still ends the nap; MAX_NAP_S bounds it)
                next_batch = max(next_batch, math.ceil(due / batch_s - 1e-9) * batch_s)
            wake = wall0 + (next_batch - sim0) / self.speedup
            wait = min(max(0.0, wake - time.monotonic()), MAX_NAP_S)
            select.select(self.link.filenos(), [], [], wait)

    def _run_lockstep(self, clock: LockstepClient) -> None:
        """On the ground station's grants (see the module docstring and protocol/bus.py).
        Before the first grant it only reads the link (to learn where the ground station
        is) and says it is here; at the first grant its clock joins the fleet's: the
        fleet's time then is its own, so ``time_boot_ms`` still counts from its boot."""
        dt = self.autopilot.sim.dt
        offset: int | None = None  # fleet steps minus our steps
        while not self._stop:
            grant = clock.next_grant(HELLO_EVERY_S)
            if grant is None:
                if self.truth_log is not None:
                    self.truth_log.tick()  # flushed within a second while no grant comes
                if offset is None:
                    self.receive()
                    self.link.flush()
                    clock.ready(None, None, self.sent, self.received, self._linked())
                continue
            if offset is None:
                offset = round(grant.from_s / dt) - self.steps
                self.clock_offset_steps = offset
                self._truth_next = self._truth_step_after(self.steps + offset)
            self._drain(grant.sent)
            start = round(grant.from_s / dt) - offset  # several steps: sent noted after each
            per_step = round(grant.step_s / dt)
            marks = []
            for k in range(1, round((grant.until_s - grant.from_s) / grant.step_s)):
                self.advance_to((start + k * per_step) * dt, read_link=False)
                marks.append(self.sent)
            self.advance_to((round(grant.until_s / dt) - offset) * dt, read_link=False)
            t_s = (self.steps + offset) * dt
            self.link.flush()  # every message counted in the answer is on its way
            clock.ready(grant.seq, t_s, self.sent, self.received, self._linked(), marks)

    def _linked(self) -> bool:
        """Whether our messages reach the ground station: it has spoken to us, or the
        link sends unasked (udpout, a serial port)."""
        return self.received > 0 or self.link.kind in ("udpout", "serial")

    def _drain(self, expected: int | None) -> None:
        """Lockstep: read the link until ``expected`` messages from the ground station have
        been received since boot (None: it does not know us yet, take what is waiting); one
        missing for DRAIN_TIMEOUT_S wall seconds is written off as lost on the way."""
        if expected is None:
            self.receive()
            return
        target = expected - self._written_off
        deadline = time.monotonic() + DRAIN_TIMEOUT_S
        while True:
            self.receive(up_to=target)
            if self.received >= target:
                return
            wait = deadline - time.monotonic()
            if wait <= 0.0:
                missing = target - self.received
                self._written_off += missing
                self.counters["lockstep_lost"] += missing
                log.warning("sysid %d: %d message(s) from the ground station never came",
                            self.system_id, missing)  # fmt: skip
                return
            self.link.flush()  # replies to what came so far, while waiting for the rest
            select.select(self.link.filenos(), [], [], wait)
