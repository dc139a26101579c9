"""One SITL vehicle process: the clock, the link, the autopilot and the gas sensor.

The loop keeps sim time at ``speedup`` x wall time: it steps physics in whole 1 kHz steps
until sim time catches up with the wall, then services the socket and sends what telemetry
is due, then sleeps in ``select`` until the next step is due. When the machine cannot keep
up it never skips physics: it lets sim time fall behind, says so (STATUSTEXT and log), and
carries on from there.
"""

from __future__ import annotations

import logging
import select
import signal
import time
from collections import Counter
from pathlib import Path

from protocol.frames import geodetic_from_ned
from protocol.mavlink import mavlink as mav
from protocol.mavlink import new_codec
from protocol.scenario import Scenario
from sitl.autopilot import Autopilot, ParamStore
from sitl.commands import handle_message
from sitl.environment import GasSensor, GustDisturbance, plume_from_section
from sitl.link import Link
from sitl.mission_protocol import MissionProtocol
from sitl.profile import DEFAULT, Profile
from sitl.simulation import Simulation
from sitl.telemetry import Telemetry

__all__ = ["Vehicle"]

log = logging.getLogger("plumefleet.sitl")

MAX_LAG_S = 0.25  # wall seconds behind before sim time is allowed to slip
LAG_REPORT_INTERVAL_S = 10.0
STEPS_PER_SERVICE = 20  # service the socket at least every 20 physics steps


class Vehicle:
    """A simulated ArduCopter-like vehicle behind a MAVLink link.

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
    profile : what the vehicle imitates (sitl.profile: our default, or stock ArduCopter, whose
        EKF origin is where it boots, so its local frame starts at the spawn point).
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
    ) -> None:
        self.system_id = system_id
        self.link = link
        self.speedup = speedup
        self.profile = profile
        self.origin = (scenario.origin.lat, scenario.origin.lon, scenario.origin.alt)
        if profile.own_origin:  # the origin moves to the spawn point, the vehicle to 0, 0
            self.origin = geodetic_from_ned(self.origin, spawn_ned[0], spawn_ned[1], 0.0)
            spawn_ned = (0.0, 0.0, spawn_ned[2])
        self.codec = new_codec(system_id, 1, signing_key)
        self.counters: Counter[str] = Counter()
        self.params = ParamStore(
            params_path,
            {
                "SYSID_THISMAV": system_id,
                "SIM_NOISE_REL": scenario.sensor.noise_rel,
                "SIM_NOISE_ABS": scenario.sensor.noise_abs,
                "SIM_PLUME_HZ": scenario.sensor.rate_hz,
            },
        )
        self.plume = plume_from_section(scenario.plume)
        self.seed = seed
        self._gust_settings: tuple[float, float] | None = None
        self._plume_hz: float | None = None
        sim = Simulation(initial_state=(*spawn_ned, *(0.0,) * 9))
        self.autopilot = Autopilot(sim, self.params, self.announce, profile.position_ready_s)
        self.sensor = GasSensor(self.plume, seed=seed)
        self.telemetry = Telemetry(self)
        mission_path = params_path.with_suffix(".mission.json") if params_path else None
        self.missions = MissionProtocol(self, mission_path)
        self.on_params_changed()
        self._stop = False
        for problem in self.params.load_problems:
            log.warning(problem)

    # -- services for handlers -----------------------------------------------------------------
    def send(self, msg) -> None:
        """Encode and send one message to every peer."""
        self.link.send(msg.pack(self.codec))

    def announce(self, severity: int, text: str) -> None:
        """A STATUSTEXT to every peer and a log line."""
        log.info("sysid %d t=%.2f: %s", self.system_id, self.autopilot.time_s, text)
        self.send(mav.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0))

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

    def receive(self) -> None:
        """Decode and act on every datagram waiting; nothing in them can stop the loop."""
        for data, _addr, decoder in self.link.receive():
            signing = decoder.signing
            rejected_before = signing.reject_count + signing.badsig_count
            try:
                messages = decoder.parse_buffer(data) or []
            except Exception:  # pymavlink raises on some malformed input even when robust
                self.counters["bad_data"] += 1
                decoder.buf = bytearray()
                decoder.buf_index = 0
                continue
            rejected = signing.reject_count + signing.badsig_count - rejected_before
            self.counters["signing_rejected"] += rejected
            for msg in messages:
                if msg.get_type() == "BAD_DATA":
                    self.counters["bad_data"] += 1
                    continue
                self.counters["messages"] += 1
                try:
                    handle_message(self, msg)
                except Exception:  # a handler bug must not take the vehicle down
                    self.counters["handler_errors"] += 1
                    log.exception("sysid %d: error handling %s", self.system_id, msg.get_type())

    def send_due_telemetry(self) -> None:
        for msg in self.telemetry.due(self.autopilot.time_s):
            self.send(msg)

    def run(self) -> None:
        """Fly until SIGINT/SIGTERM."""
        signal.signal(signal.SIGTERM, self.stop)
        signal.signal(signal.SIGINT, self.stop)
        ap = self.autopilot
        dt = ap.sim.dt
        wall0 = time.monotonic()
        sim0 = ap.time_s
        last_lag_report = -LAG_REPORT_INTERVAL_S
        log.info("sysid %d: up on %s, speedup %g", self.system_id, self.link.kind, self.speedup)
        while not self._stop:
            target = sim0 + (time.monotonic() - wall0) * self.speedup
            steps = 0
            while ap.time_s + dt <= target + 1e-12 and steps < STEPS_PER_SERVICE:
                ap.step()
                steps += 1
            behind_s = (target - ap.time_s) / self.speedup
            if behind_s > MAX_LAG_S:
                # cannot keep up: slow sim time rather than skip physics
                wall0 += behind_s
                self.counters["lag_events"] += 1
                now = time.monotonic()
                if now - last_lag_report > LAG_REPORT_INTERVAL_S:
                    last_lag_report = now
                    self.announce(
                        4, f"SITL: cannot keep up with speedup {self.speedup:g}, sim time slowed"
                    )
            self.receive()
            self.missions.update()
            self.send_due_telemetry()
            if steps < STEPS_PER_SERVICE:
                wait = max(0.0, (ap.time_s + dt - target) / self.speedup)
                select.select(self.link.filenos(), [], [], min(wait, 0.05))
        log.info(
            "sysid %d: stopping at sim t=%.2f s; counters %s",
            self.system_id,
            ap.time_s,
            dict(self.counters),
        )
        self.link.close()
