"""One vehicle as the GCS sees it: its latest state and a small awaitable API over MAVLink.

Modelled on MAVSDK-Python's action/telemetry/param plugins: ``follow_targets``, ``arm``,
``takeoff``, ``goto``, ``land``, ``read_param``, and telemetry as time-stamped state. The
mission never touches raw MAVLink, nor mode numbers: each vehicle is flown in its own
autopilot's dialect (ArduCopter's GUIDED, PX4's OFFBOARD under a setpoint stream; learnt
from its heartbeat, gcs/link/autopilot_dialect.py). Positions are converted between the
vehicle's own LOCAL_NED origin (its GPS_GLOBAL_ORIGIN) and the mission frame, so real
autopilots with origins of their own line up with SITL drones that share the scenario's.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from gcs.link.autopilot_dialect import SETPOINT_PERIOD_S, Dialect, dialect_for
from gcs.link.clock import MissionClock
from gcs.link.command_acks import ACK_TIMEOUT_WALL_S, AUTOPILOT_COMPONENT, CommandAcks
from gcs.link.link_budget import BudgetPlan, TargetPacer
from gcs.link.param_codec import encodes_bytewise, param_value_as_float, param_value_for_wire
from gcs.link.reading_placement import Placed, ReadingPlacer
from gcs.link.transport import Address, Transport
from protocol.frames import ned_from_geodetic
from protocol.mavlink import frame, gcs_heartbeat
from protocol.mavlink import mavlink as mav
from protocol.statustext import StatusTextAssembler

__all__ = [
    "DEFAULT_GAS_NAME",
    "STREAMS",
    "CommandFailed",
    "GasSample",
    "Stream",
    "VehicleLink",
    "streams_for",
]

log = logging.getLogger("plumefleet.gcs")

COMMAND_RETRIES = 3  # tries again at least this often ...
COMMAND_TIMEOUT_SIM_S = 30.0  # ... and until this long has passed: a radio drop-out outlasts 3
DUPLICATE_WINDOW = 128  # datagrams: a copy of one of a vehicle's last 128 is a duplicate
REBOOT_GAP_S = 10.0  # a position this much older than the held one: the vehicle restarted
ORIGIN_TIMEOUT_SIM_S = 120.0  # an ArduCopter sets its EKF origin some 30 sim s after boot
ORIGIN_RETRY_SIM_S = 2.0
VERSION_WAIT_WALL_S = 1.0
REASON_GRACE_WALL_S = 0.05  # after a refusal with no STATUSTEXT yet, wait this long for one
OFFBOARD_LEAD_SIM_S = 1.0  # PX4: setpoints streamed this long before OFFBOARD is asked for
MODE_CONFIRM_SIM_S = 5.0  # PX4: its heartbeat must show the mode within this
DEFAULT_GAS_NAME = "PLUME"

Warn = Callable[[str], None]


@dataclass(frozen=True, slots=True)
class Stream:
    """A message the GCS asks a vehicle to send (SET_MESSAGE_INTERVAL) at ``rate_hz``; a
    ``needed`` one refused ends that vehicle's part, an optional one refused is a warning."""

    name: str
    rate_hz: float
    needed: bool
    why: str


STREAMS: tuple[Stream, ...] = (  # the one rate table: what the mission asks for, nothing else
    Stream("LOCAL_POSITION_NED", 10.0, True, "positions and velocities: the search"),
    Stream("EXTENDED_SYS_STATE", 2.0, False, "landed state"),
    Stream("SYS_STATUS", 1.0, False, "battery, for the view"),
    Stream("ATTITUDE", 10.0, False, "for the view"),
    Stream("SERVO_OUTPUT_RAW", 2.0, False, "rotor outputs, for the view"),
    Stream("NAMED_VALUE_FLOAT", 5.0, False, "gas readings (--sensor vehicle); a Lua "
           "script sends them unasked"),
)  # fmt: skip


def streams_for(sensor: str) -> tuple[Stream, ...]:
    """The streams to ask for with ``--sensor`` ``sensor``: no gas stream for "model"."""
    return tuple(s for s in STREAMS if sensor == "vehicle" or s.name != "NAMED_VALUE_FLOAT")


class CommandFailed(Exception):
    """A command was refused or never acknowledged; the message says which and why."""


@dataclass(frozen=True, slots=True)
class GasSample:
    """One gas reading: sim time (s, the vehicle's clock), mission-frame NED position (m)
    where it was taken, concentration (unit of Q)."""

    t: float
    position_ned: tuple[float, float, float]
    concentration: float


@dataclass
class VehicleState:
    """The latest of everything a vehicle reported; times are its own sim seconds."""

    mode: int = -1
    autopilot: int | None = None  # HEARTBEAT.autopilot (MAV_AUTOPILOT)
    capabilities: int | None = None  # AUTOPILOT_VERSION.capabilities, once received
    armed: bool = False
    system_status: int = 0
    landed_state: int = 0
    position_local: tuple[float, float, float] | None = None
    velocity_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    position_t: float = 0.0
    position_wall: float = -math.inf  # when it arrived, on the clock's wall() base
    attitude_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude_t: float = 0.0
    rotor_speeds: tuple[float, ...] = ()
    battery_pct: int = -1
    battery_v: float = 0.0
    concentration: float | None = None
    concentration_t: float = 0.0
    origin_geodetic: tuple[float, float, float] | None = None
    heartbeat_wall: float = -math.inf
    # the longest time between two heartbeats, in the link timeouts' base (wall s; sim s in
    # lockstep)
    heartbeat_gap_max_wall_s: float = 0.0


class VehicleLink:
    """A vehicle behind a transport; feed it every message from its system id.

    Parameters
    ----------
    sysid : the vehicle's MAVLink system id.
    transport, address : where it is reached.
    encoder : the GCS's MAVLink codec (sysid 255), shared by all vehicles.
    clock : sim time.
    mission_origin : the mission frame's (lat, lon, alt).
    gas_name : the NAMED_VALUE_FLOAT name that carries gas readings (--sensor vehicle).
    """

    def __init__(
        self,
        sysid: int,
        transport: Transport,
        address: Address,
        encoder: Any,
        clock: MissionClock,
        mission_origin: tuple[float, float, float],
        gas_name: str = DEFAULT_GAS_NAME,
    ) -> None:
        self.sysid = sysid
        self.transport = transport
        self.address = address
        self.encoder = encoder
        self.clock = clock
        self.mission_origin = mission_origin
        self.state = VehicleState()
        self.offset_ned = (0.0, 0.0, 0.0)  # mission = local + offset
        self.samples: deque[GasSample] = deque()
        self.readings: deque[GasSample] = deque(maxlen=512)  # every reading, NaN included
        self.statustexts: deque[tuple[int, str]] = deque(maxlen=50)  # (number, text)
        self._texts_seen = 0  # STATUSTEXTs received so far (numbers them)
        self._texts = StatusTextAssembler()
        self.gas_name = gas_name
        self.gas_readings = 0  # NAMED_VALUE_FLOATs named gas_name received
        self.acks = CommandAcks((encoder.srcSystem, encoder.srcComponent), clock.wall)
        self._params: dict[str, asyncio.Future] = {}
        self._origin_seen = asyncio.Event()
        self._version_seen = asyncio.Event()
        self.sensor_model = None  # a plume: sample it at reported positions (--sensor model)
        self.placer = ReadingPlacer(reboot_gap_s=REBOOT_GAP_S)  # where each reading was taken
        self._model_next_t = 0.0
        self.sensor_rate_hz = 5.0
        self.command_retries = 0  # COMMAND_LONGs sent again for want of an ACK
        self.last_attempts = 0  # how many copies the last command() sent
        self.duplicates = 0  # datagrams received twice (a radio's duplicate), ignored
        self._recent: deque[bytes] = deque(maxlen=DUPLICATE_WINDOW)
        self._recent_set: set[bytes] = set()
        # link budget (gcs/link/link_budget.py, set by budget_vehicles at configure): planned
        # stream rates, and the pacing of targets; None on links without a budget
        self.budget: BudgetPlan | None = None
        self.pacer: TargetPacer | None = None
        # the last target sent (local frame, yaw) and when (sim s): PX4's stream resends it
        self._setpoint: tuple[float, float, float, float] | None = None
        self._setpoint_sent_s = -math.inf

    @property
    def dialect(self) -> Dialect:
        """How this vehicle's autopilot is flown, from its last heartbeat."""
        return dialect_for(self.state.autopilot)

    def mode_name(self) -> str:
        """Its current mode's name in its autopilot's words (GUIDED, OFFBOARD, ...)."""
        return self.dialect.mode_name(self.state.mode)

    def follows_targets(self) -> bool:
        """Armed, and in the mode that follows the GCS's targets (GUIDED, OFFBOARD)."""
        return self.state.armed and self.dialect.follows_targets(self.state.mode)

    # -- receiving ---------------------------------------------------------------------------
    def handle(self, msg: Any) -> None:
        """Update state from one message of this vehicle; a duplicated datagram (the same
        bytes, sequence number included, as one of the last DUPLICATE_WINDOW) is ignored, so
        a copy of an old COMMAND_ACK never answers a newer command."""
        if self._duplicate(msg.get_msgbuf()):
            self.duplicates += 1
            return
        kind = msg.get_type()
        st = self.state
        if kind == "HEARTBEAT":
            if msg.type == mav.MAV_TYPE_GCS:
                return
            st.mode = msg.custom_mode
            st.autopilot = msg.autopilot
            st.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            st.system_status = msg.system_status
            now = self.clock.wall()
            if math.isfinite(st.heartbeat_wall):
                st.heartbeat_gap_max_wall_s = max(st.heartbeat_gap_max_wall_s,
                                                  now - st.heartbeat_wall)  # fmt: skip
            st.heartbeat_wall = now
        elif kind == "LOCAL_POSITION_NED":
            t = msg.time_boot_ms / 1000.0
            local, velocity = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz)
            for placed in self.placer.position(t, local, velocity):  # late ones fill the track
                self._add_sample(placed)
            if st.position_t - REBOOT_GAP_S < t < st.position_t:
                return  # overtaken on the way by a newer one
            st.position_local, st.velocity_ned, st.position_t = local, velocity, t
            st.position_wall = self.clock.wall()
            if st.position_t + 1.0 / self.sensor_rate_hz < self._model_next_t:
                self._model_next_t = st.position_t  # its clock went back: it rebooted
            if self.sensor_model is not None and st.position_t >= self._model_next_t:
                self._model_next_t = st.position_t + 1.0 / self.sensor_rate_hz
                pos = self.position_ned
                value = self.sensor_model.concentration_at(pos, st.position_t)  # at its sim time
                self._add_sample(Placed(t, float(value), local))
        elif kind == "ATTITUDE":
            st.attitude_rpy = (msg.roll, msg.pitch, msg.yaw)
            st.attitude_t = msg.time_boot_ms / 1000.0
        elif kind == "NAMED_VALUE_FLOAT":
            name = msg.name.decode("ascii", "replace") if isinstance(msg.name, bytes) else msg.name
            if name.rstrip("\x00") == self.gas_name and self.sensor_model is None:
                self.gas_readings += 1
                for placed in self.placer.reading(msg.time_boot_ms / 1000.0, float(msg.value)):
                    self._add_sample(placed)
        elif kind == "EXTENDED_SYS_STATE":
            st.landed_state = msg.landed_state
        elif kind == "SYS_STATUS":
            st.battery_pct = msg.battery_remaining
            st.battery_v = msg.voltage_battery / 1000.0
        elif kind == "SERVO_OUTPUT_RAW":
            st.rotor_speeds = (msg.servo1_raw, msg.servo2_raw, msg.servo3_raw, msg.servo4_raw)
        elif kind == "GPS_GLOBAL_ORIGIN":
            st.origin_geodetic = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
            self.offset_ned = ned_from_geodetic(self.mission_origin, *st.origin_geodetic)
            self._origin_seen.set()
        elif kind == "COMMAND_ACK":
            self.acks.receive(msg)  # which command it answers: gcs/link/command_acks.py
        elif kind == "PARAM_VALUE":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id
            fut = self._params.get(name)
            if fut is not None and not fut.done():
                try:
                    bytewise = encodes_bytewise(st.capabilities, st.autopilot)
                    fut.set_result(param_value_as_float(msg, bytewise))
                except ValueError as exc:
                    fut.set_exception(CommandFailed(f"vehicle {self.sysid}: {name}: {exc}"))
        elif kind == "AUTOPILOT_VERSION":
            st.capabilities = msg.capabilities
            self._version_seen.set()
        elif kind == "STATUSTEXT":  # long ones come in chunks (protocol/statustext.py)
            for text in self._texts.add(msg.text, msg.id, msg.chunk_seq):
                self._texts_seen += 1
                self.statustexts.append((self._texts_seen, text))

    def _duplicate(self, raw: bytes) -> bool:
        """``raw`` equals one of the last DUPLICATE_WINDOW datagrams received (the vehicle's
        sequence number wraps after 256 sent, more than 128 received)."""
        raw = bytes(raw)
        if raw in self._recent_set:
            return True
        if len(self._recent) == self._recent.maxlen:
            self._recent_set.discard(self._recent[0])
        self._recent.append(raw)
        self._recent_set.add(raw)
        return False

    def _add_sample(self, placed: Placed) -> None:
        """A reading placed on the vehicle's track (gcs/link/reading_placement.py), kept in
        the mission frame at the mission's sim time (the time of samples.csv and of the
        progress lines)."""
        pos = tuple(a + b for a, b in zip(placed.local_ned, self.offset_ned, strict=True))
        sample = GasSample(self.clock.mission_time(self.sysid, placed.t), pos, placed.value)  # type: ignore[arg-type]
        self.readings.append(sample)
        if not math.isfinite(placed.value):
            return  # kept in readings only, for the sensor health check
        self.samples.append(sample)
        self.state.concentration = placed.value
        self.state.concentration_t = placed.t

    # -- state in the mission frame ----------------------------------------------------------
    @property
    def position_ned(self) -> tuple[float, float, float]:
        """Latest position in the mission frame, m (origin-corrected)."""
        local = self.state.position_local or (0.0, 0.0, 0.0)
        return tuple(a + b for a, b in zip(local, self.offset_ned, strict=True))  # type: ignore[return-value]

    def position_age_s(self) -> float:
        """Sim seconds since the latest position was measured (infinite before the first)."""
        if self.state.position_local is None:
            return math.inf
        return self.clock.now() - self.clock.mission_time(self.sysid, self.state.position_t)

    def position_heard_s(self) -> float:
        """Sim seconds since the latest position arrived (the clock's ``wall()`` base times
        its speedup): how long the vehicle has flown unseen. Unlike
        :meth:`position_age_s` it does not grow for a vehicle whose own clock fell behind
        the fleet's (stopped for a while, it runs on from where it stood)."""
        return (self.clock.wall() - self.state.position_wall) * self.clock.speedup

    def alive(self, timeout_wall_s: float) -> bool:
        """Heard a heartbeat within ``timeout_wall_s`` wall seconds."""
        return self.clock.wall() - self.state.heartbeat_wall <= timeout_wall_s

    def drain_samples(self) -> list[GasSample]:
        """Every finite reading since the last call."""
        out = list(self.samples)
        self.samples.clear()
        return out

    def drain_readings(self) -> list[GasSample]:
        """Every gas reading since the last call as received, NaN and infinities included
        (:meth:`drain_samples` gives only the finite ones)."""
        out = list(self.readings)
        self.readings.clear()
        return out

    # -- sending -----------------------------------------------------------------------------
    def send(self, msg: Any) -> None:
        self.transport.send(frame(msg, self.encoder), self.address)

    def send_heartbeat(self) -> None:
        self.send(gcs_heartbeat())

    async def command(
        self, command: int, *params: float, retries: int = COMMAND_RETRIES,
        timeout_sim_s: float = COMMAND_TIMEOUT_SIM_S,
    ) -> int:  # fmt: skip
        """COMMAND_LONG, sent again every ACK_TIMEOUT_WALL_S until acknowledged: at least
        ``retries`` times and until ``timeout_sim_s`` have passed, ``confirmation`` counting
        the copies (a vehicle runs a copy of a non-idempotent command once: see
        sitl/command_repeats.py). Returns the MAV_RESULT of the ACK that answers it (see
        gcs/link/command_acks.py: never a late ACK of an earlier chain); CommandFailed when
        none came."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        deadline = self.clock.now() + timeout_sim_s
        attempt = 0
        self.last_attempts = 0
        fut = self.acks.begin(command)
        try:
            while attempt <= retries or self.clock.now() < deadline:
                self.send(mav.MAVLink_command_long_message(
                    self.sysid, AUTOPILOT_COMPONENT, command, min(attempt, 255), *p))  # fmt: skip
                self.acks.sent(command)
                self.command_retries += attempt > 0
                attempt += 1
                self.last_attempts = attempt
                try:
                    return await self.clock.wait_for(asyncio.shield(fut), ACK_TIMEOUT_WALL_S)
                except TimeoutError:
                    continue
        finally:
            self.acks.end(command, fut)
        raise CommandFailed(f"vehicle {self.sysid}: no COMMAND_ACK for command {command} "
                            f"in {attempt} tries")  # fmt: skip

    def reason(self, since: int, result: int) -> str:
        """Why a command sent when ``since`` STATUSTEXTs had arrived got ``result``: the
        latest STATUSTEXT since then (ArduPilot sends it just before the ACK), else the
        MAV_RESULT's name."""
        fresh = [text for number, text in self.statustexts if number > since]
        if fresh:
            return fresh[-1]
        entry = mav.enums["MAV_RESULT"].get(result)
        return entry.name if entry is not None else f"result {result}"

    async def command_result(self, command: int, *params: float) -> tuple[int, str]:
        """:meth:`command`, and the vehicle's reason for its answer (see :meth:`reason`)."""
        since = self._texts_seen
        result = await self.command(command, *params)
        if result != mav.MAV_RESULT_ACCEPTED and self._texts_seen == since:
            await self.clock.pause(REASON_GRACE_WALL_S)  # a STATUSTEXT queued behind the ACK
        return result, self.reason(since, result)

    async def command_ok(self, command: int, *params: float, what: str) -> None:
        """A command that must be ACCEPTED; raises CommandFailed with the vehicle's reason."""
        result, reason = await self.command_result(command, *params)
        if result != mav.MAV_RESULT_ACCEPTED:
            raise CommandFailed(f"vehicle {self.sysid}: {what} refused: {reason}")

    async def request_streams(self, streams: tuple[Stream, ...], warn: Warn) -> None:
        """Ask for each stream at its rate (a real ArduCopter streams nothing until asked).

        Every stream is asked for; then the needed ones refused raise CommandFailed naming
        the vehicle, each stream and the vehicle's reason. An optional one refused is
        reported through ``warn`` (naming vehicle, stream and reason). One not answered
        within the command's deadline raises at once: the link is down."""
        if self.budget is not None:
            streams = self._budgeted(streams)
        refused = []
        for stream in streams:
            msg_id = getattr(mav, f"MAVLINK_MSG_ID_{stream.name}")
            try:
                result, reason = await self.command_result(
                    mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                    msg_id,
                    1e6 / stream.rate_hz if stream.rate_hz > 0 else -1,  # -1: off
                )
            except CommandFailed as exc:  # unanswered until the deadline: the link is down
                raise CommandFailed(f"{exc} (stream {stream.name})") from None
            if result == mav.MAV_RESULT_ACCEPTED:
                continue
            if stream.rate_hz <= 0:  # asked to stop a stream the vehicle does not have: fine
                log.debug("vehicle %d: %s off refused: %s", self.sysid, stream.name, reason)
                continue
            if stream.needed:
                refused.append(f"stream {stream.name} refused: {reason}")
            else:
                warn(f"vehicle {self.sysid}: optional stream {stream.name} ({stream.why}) "
                     f"refused: {reason}")  # fmt: skip
        if refused:
            raise CommandFailed(f"vehicle {self.sysid}: " + "; ".join(refused))

    def _budgeted(self, streams: tuple[Stream, ...]) -> tuple[Stream, ...]:
        """Link budget: the streams at the plan's rates (0: turned off, with the streams the
        plan quiets), after one REQUEST_DATA_STREAM(ALL, stop) that silences the vehicle's
        default streams, as ArduPilot's stream groups take it."""
        self.send(mav.MAVLink_request_data_stream_message(
            self.sysid, 1, mav.MAV_DATA_STREAM_ALL, 0, 0))  # fmt: skip
        known = {s.name: s for s in streams}
        return tuple(
            replace(known[name], rate_hz=hz) if name in known
            else Stream(name, hz, False, "not asked for; off on a budget")
            for name, hz in self.budget.rates_hz.items()
        )  # fmt: skip

    async def request_origin(self, timeout_sim_s: float = ORIGIN_TIMEOUT_SIM_S) -> None:
        """Get the vehicle's GPS_GLOBAL_ORIGIN (REQUEST_MESSAGE, asked again every
        ORIGIN_RETRY_SIM_S: ArduCopter accepts the request but sends nothing until its EKF
        origin is set). Raises CommandFailed with the last reason after ``timeout_sim_s``."""
        deadline = self.clock.now() + timeout_sim_s
        why = "no answer"
        while not self._origin_seen.is_set():
            if self.clock.now() > deadline:
                raise CommandFailed(
                    f"vehicle {self.sysid}: no GPS_GLOBAL_ORIGIN within {timeout_sim_s:.0f} "
                    f"sim s (origin not set; {why})"
                )
            try:
                result, reason = await self.command_result(
                    mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
                )
                why = "request accepted" if result == mav.MAV_RESULT_ACCEPTED else reason
            except CommandFailed:
                why = "request not acknowledged"
            wait_wall_s = ORIGIN_RETRY_SIM_S / self.clock.speedup
            try:
                await self.clock.wait_for(self._origin_seen.wait(), wait_wall_s)
            except TimeoutError:
                continue

    async def request_version(self) -> None:
        """Ask once for AUTOPILOT_VERSION (its capabilities say how parameters are
        encoded) and wait briefly; optional: a vehicle that does not answer is read by
        its heartbeat's autopilot type instead."""
        try:
            result = await self.command(
                mav.MAV_CMD_REQUEST_MESSAGE,
                mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                retries=1,
                timeout_sim_s=0.0,
            )
        except CommandFailed:
            return
        if result == mav.MAV_RESULT_ACCEPTED:
            with contextlib.suppress(TimeoutError):
                await self.clock.wait_for(self._version_seen.wait(), VERSION_WAIT_WALL_S)

    async def read_param(self, name: str, timeout_wall_s: float = 2.0) -> float:
        """A parameter's value as a float, whatever its type and the vehicle's encoding
        (see gcs/link/param_codec.py); raises CommandFailed when it is never answered (a stock
        autopilot ignores names it does not have)."""
        request = mav.MAVLink_param_request_read_message(self.sysid, 1, name.encode(), -1)
        return await self._param_answer(name, request, "not answered", timeout_wall_s)

    async def set_param(self, name: str, value: float, param_type: int,
                        timeout_wall_s: float = 2.0) -> float:  # fmt: skip
        """PARAM_SET ``name`` to ``value`` (of MAV_PARAM_TYPE ``param_type``, encoded as the
        vehicle decodes) and return the value its PARAM_VALUE answer says it now holds
        (which may differ: a vehicle clamps or refuses); CommandFailed when unanswered."""
        bytewise = encodes_bytewise(self.state.capabilities, self.state.autopilot)
        try:
            wire = param_value_for_wire(value, param_type, bytewise)
        except ValueError as exc:
            raise CommandFailed(f"vehicle {self.sysid}: {name}: {exc}") from None
        request = mav.MAVLink_param_set_message(self.sysid, 1, name.encode(), wire, param_type)
        return await self._param_answer(name, request, "not set (no answer)", timeout_wall_s)

    async def _param_answer(self, name: str, request: Any, failed: str,
                            timeout_wall_s: float) -> float:  # fmt: skip
        """Send ``request`` (up to COMMAND_RETRIES more times) until a PARAM_VALUE of
        ``name`` answers; its value, or CommandFailed saying ``failed``."""
        fut = asyncio.get_running_loop().create_future()
        self._params[name] = fut
        try:
            for _ in range(COMMAND_RETRIES + 1):
                self.send(request)
                try:
                    return await self.clock.wait_for(asyncio.shield(fut), timeout_wall_s)
                except TimeoutError:
                    continue
        finally:
            self._params.pop(name, None)
        raise CommandFailed(f"vehicle {self.sysid}: parameter {name} {failed}")

    async def follow_targets(self, hold_ned: tuple[float, float, float] | None = None) -> None:
        """Put the vehicle in the mode that follows the GCS's targets, holding ``hold_ned``
        (mission frame; None: where it is). ArduCopter: GUIDED (it holds its stopping point
        until a target comes). PX4: the setpoint streams for OFFBOARD_LEAD_SIM_S first (PX4
        refuses OFFBOARD without a live stream), then OFFBOARD, confirmed by its heartbeat
        (PX4 acknowledges DO_SET_MODE twice: ACCEPTED from its MAVLink layer at once, then
        commander's answer). CommandFailed names the vehicle's reason when refused."""
        dialect = self.dialect
        if dialect.streams_setpoints:
            self.goto(hold_ned or self.position_ned, 0.0)
            end = self.clock.now() + OFFBOARD_LEAD_SIM_S
            while self.clock.now() < end:
                await self.clock.sleep(SETPOINT_PERIOD_S)
                self.keep_setpoint()
        since = self._texts_seen
        await self.command_ok(mav.MAV_CMD_DO_SET_MODE, *dialect.guided_command(),
                              what=f"mode {dialect.guided_name}")  # fmt: skip
        if not dialect.streams_setpoints:
            return
        end = self.clock.now() + MODE_CONFIRM_SIM_S
        while not dialect.follows_targets(self.state.mode):
            if self.clock.now() > end:
                reason = self.reason(since, mav.MAV_RESULT_TEMPORARILY_REJECTED)
                raise CommandFailed(
                    f"vehicle {self.sysid}: mode {dialect.guided_name} not "
                    f"entered within {MODE_CONFIRM_SIM_S:.0f} sim s: {reason}"
                )
            await self.clock.sleep(SETPOINT_PERIOD_S)
            self.keep_setpoint()

    def keep_setpoint(self) -> None:
        """PX4: resend the last target when SETPOINT_PERIOD_S of sim time passed since it
        went out (OFFBOARD leaves after COM_OF_LOSS_T without one; a target the guard sent
        stays the target, as GUIDED holds its last); nothing for ArduCopter, or before the
        first target, or while disarmed on the ground (nothing to hold)."""
        if self._setpoint is None or not self.dialect.streams_setpoints:
            return
        now = self.clock.now()
        if now - self._setpoint_sent_s >= 0.9 * SETPOINT_PERIOD_S and self.state.armed:
            self._send_setpoint(*self._setpoint)

    async def arm(self, timeout_sim_s: float, log: Warn | None = None) -> None:
        """Arm, retrying with back-off (1, 2, 4, 8, 8 ... sim s) while the vehicle refuses
        (a real ArduCopter refuses for tens of seconds after boot until its EKF is ready);
        ``log`` hears each refusal. Raises CommandFailed with the vehicle's last reason
        once ``timeout_sim_s`` have passed."""
        deadline = self.clock.now() + timeout_sim_s
        wait = 1.0
        while True:
            try:
                result, reason = await self.command_result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            except CommandFailed as exc:  # no ACK: a radio drop-out; the deadline decides
                result, reason = None, str(exc)
            if result == mav.MAV_RESULT_ACCEPTED:
                return
            if self.clock.now() > deadline:
                raise CommandFailed(f"vehicle {self.sysid}: not armed within "
                                    f"{timeout_sim_s:.0f} sim s: {reason}")  # fmt: skip
            if log:
                log(f"vehicle {self.sysid}: not armed yet ({reason}); retry in {wait:.0f} s")
            await self.clock.sleep(wait)
            wait = min(wait * 2.0, 8.0)

    async def takeoff(self, altitude_m: float) -> None:
        """NAV_TAKEOFF to ``altitude_m`` above home. A stock ArduCopter refuses a retried
        take-off once the first copy has lifted it off ("can't takeoff again"): a refusal
        after retries while the vehicle reports itself in the air counts as done."""
        here = math.nan if self.dialect.takeoff_amsl else 0.0  # PX4: NaN lat, lon: where it is
        result, reason = await self.command_result(
            mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, here, here,
            self._takeoff_altitude(altitude_m))  # fmt: skip
        in_air = (mav.MAV_LANDED_STATE_TAKEOFF, mav.MAV_LANDED_STATE_IN_AIR)
        retried_in_air = self.last_attempts > 1 and self.state.landed_state in in_air
        if result != mav.MAV_RESULT_ACCEPTED and not (retried_in_air and self.state.armed):
            raise CommandFailed(f"vehicle {self.sysid}: takeoff refused: {reason}")

    def _takeoff_altitude(self, altitude_m: float) -> float:
        """NAV_TAKEOFF's param7 for a climb of ``altitude_m`` from where the vehicle is:
        metres above home (ArduCopter), or above mean sea level (PX4: its EKF origin's
        altitude less its local down; NaN, PX4's MIS_TAKEOFF_ALT, before the origin is
        known)."""
        st = self.state
        if not self.dialect.takeoff_amsl:
            return altitude_m
        if st.origin_geodetic is None or st.position_local is None:
            return math.nan
        return st.origin_geodetic[2] - st.position_local[2] + altitude_m

    def goto(self, position_ned: tuple[float, float, float], yaw_rad: float | None = None) -> None:
        """Fly to a mission-frame position (SET_POSITION_TARGET_LOCAL_NED, fire and forget;
        the vehicle echoes it)."""
        local = [p - o for p, o in zip(position_ned, self.offset_ned, strict=True)]
        target = (*local, yaw_rad or 0.0)
        if self.pacer is not None and not self.pacer.due(self.clock.now(), target):
            return  # link budget: paced (see gcs/link/link_budget.py TargetPacer)
        self._setpoint = (local[0], local[1], local[2], yaw_rad)
        self._send_setpoint(*self._setpoint)

    def _send_setpoint(self, n: float, e: float, d: float, yaw_rad: float | None) -> None:
        """One SET_POSITION_TARGET_LOCAL_NED (local frame), position and yaw (None: none)."""
        self._setpoint_sent_s = self.clock.now()
        mask = 0b100111111000 if yaw_rad is not None else 0b110111111000
        self.send(mav.MAVLink_set_position_target_local_ned_message(
            int(self.clock.now() * 1000) & 0xFFFFFFFF, self.sysid, 1, mav.MAV_FRAME_LOCAL_NED,
            mask, n, e, d, 0, 0, 0, 0, 0, 0, yaw_rad or 0.0, 0))  # fmt: skip

    async def land(self) -> None:
        await self.command_ok(mav.MAV_CMD_NAV_LAND, what="land")

    async def return_to_launch(self) -> None:
        await self.command_ok(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, what="RTL")
