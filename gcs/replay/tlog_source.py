"""A tlog (ours, MAVProxy's, QGroundControl's) as mission events for ``plumefleet replay``.

Read (protocol/tlog.py's records; a record cut short at the end, a killed writer's, is left
out) and used, every vehicle told apart by its system id:

- HEARTBEAT of an autopilot: ``event`` lines for its mode (ArduPilot's custom modes, PX4's
  main and sub modes, named as pymavlink's mavutil names them) and arming changes;
- GLOBAL_POSITION_INT: the vehicle's position, north and east from latitude and longitude
  about the origin (protocol/frames.py), down from ``relative_alt`` above its home (a real
  flight's AMSL altitude jumps while its GPS settles; a reading without a fix, latitude and
  longitude 0, is left out). A vehicle that sends none with a fix is drawn from its
  LOCAL_POSITION_NED, shifted by the offset of its own origin (GPS_GLOBAL_ORIGIN, else
  HOME_POSITION less its local position) from the mission frame's. With ATTITUDE (the
  latest): ``vehicle`` events on the vehicle's clock (``time_boot_ms``);
- STATUSTEXT (long texts' chunks joined, protocol/statustext.py): ``event`` lines;
- NAMED_VALUE_FLOAT named as the gas readings (ours: ``PLUME``): ``samples``;
- a vehicle's truth frames (component 200, sitl/truth_log.py: SIM_STATE, then
  LOCAL_POSITION_NED with the sim time): its true state, drawn instead of its telemetry;
- the ground station's own frames (gcs/flight_log.py, system 255 component 190):
  NAMED_VALUE_FLOAT ``pf_iter``, ``pf_spread``, ``pf_gbest``, ``pf_minsep`` and DEBUG_VECT
  ``pf_gbest`` of one PSO iteration become an ``iteration`` event, STATUSTEXT the mission's
  ``event`` lines (they carry no time: they go at the latest time any frame told).

The mission frame's origin (the ``origin`` event, first of all) is the log's first
GPS_GLOBAL_ORIGIN, else its first HOME_POSITION's local origin, else its first
GLOBAL_POSITION_INT with a fix, else its first truth SIM_STATE: a survey of the frames'
headers finds them before the replay starts. Everything else is skipped and counted.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.flight_log import GCS_COMPONENT, GCS_SYSID
from gcs.replay.log_source import ReplayError, Step, vehicle_state
from protocol.frames import geodetic_from_ned, ned_from_geodetic
from protocol.mavlink import mavlink as mav
from protocol.mavlink import new_codec
from protocol.statustext import StatusTextAssembler
from protocol.tlog import STAMP, TRUTH_COMPONENT_ID, TlogError, read_records

__all__ = ["TlogSource"]

Origin = tuple[float, float, float]
_HEARTBEAT = mav.MAVLINK_MSG_ID_HEARTBEAT
_ATTITUDE = mav.MAVLINK_MSG_ID_ATTITUDE
_GLOBAL = mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
_LOCAL = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_TEXT = mav.MAVLINK_MSG_ID_STATUSTEXT
_NAMED = mav.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT
_VECT = mav.MAVLINK_MSG_ID_DEBUG_VECT
_HOME = mav.MAVLINK_MSG_ID_HOME_POSITION
_EKF_ORIGIN = mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
_SIM_STATE = mav.MAVLINK_MSG_ID_SIM_STATE
_USED = frozenset(
    {_HEARTBEAT, _ATTITUDE, _GLOBAL, _LOCAL, _TEXT, _NAMED, _VECT, _HOME, _EKF_ORIGIN, _SIM_STATE}
)
# the ground station's per-iteration figures (gcs/flight_log.py) -> iteration payload keys
_ITERATION_FIGURES = {
    "pf_iter": "iteration",
    "pf_spread": "spread_m",
    "pf_gbest": "gbest_concentration",
    "pf_minsep": "min_separation_m",
}


def _header(data: bytes, start: int) -> tuple[int, int, int]:
    """(system id, component id, message id) of the MAVLink 1 or 2 frame at ``start``."""
    if data[start] == 0xFD:
        msgid = data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16
        return data[start + 5], data[start + 6], msgid
    return data[start + 3], data[start + 4], data[start + 5]


def _name(msg: Any) -> str:
    """A decoded NAMED_VALUE_FLOAT's or DEBUG_VECT's name without its NUL padding."""
    name = msg.name.decode("ascii", "replace") if isinstance(msg.name, bytes) else msg.name
    return name.rstrip("\x00")


def _message_name(msgid: int) -> str:
    """The ardupilotmega dialect's name of a message id (``msgid N`` when it has none)."""
    cls = mav.mavlink_map.get(msgid)
    return cls.msgname if cls is not None else f"msgid {msgid}"


@dataclass
class _Survey:
    """What the frames' headers (and a few decoded frames) tell before the replay."""

    origin: Origin | None = None
    ekf_origins: dict[int, Origin] = field(default_factory=dict)  # sysid -> GPS_GLOBAL_ORIGIN
    homes: dict[int, tuple[Origin, Origin]] = field(default_factory=dict)  # geodetic, local
    first_fix: Origin | None = None  # the first GLOBAL_POSITION_INT with a fix: its home
    fixed: set[int] = field(default_factory=set)  # sysids with a GLOBAL_POSITION_INT fix
    first_truth: Origin | None = None
    truth: set[int] = field(default_factory=set)  # sysids with truth frames
    used: int = 0  # frames of the kinds this replay reads

    def vehicle_origin(self, sysid: int) -> Origin | None:
        """The geodetic origin of a vehicle's local frame, if the log tells it."""
        if sysid in self.ekf_origins:
            return self.ekf_origins[sysid]
        if sysid in self.homes:
            (lat, lon, alt), (x, y, z) = self.homes[sysid]
            return geodetic_from_ned((lat, lon, alt), -x, -y, -z)
        return None


@dataclass
class _Vehicle:
    """One vehicle's latest of everything, as the replay goes."""

    sysid: int
    source: str  # where its position comes from: "truth", "global" or "local"
    offset: tuple[float, float, float]  # its local frame's origin in the mission frame (m)
    home_alt: float  # its home's altitude (m AMSL): GLOBAL_POSITION_INT.relative_alt's zero
    t: float | None = None  # its clock (s) at its latest timed frame
    attitude: tuple[float, float, float] = (0.0, 0.0, 0.0)
    position: list[float] | None = None
    armed: bool | None = None
    mode: int = 0
    mode_name: str | None = None
    concentration: float | None = None
    truth: Any = None  # the SIM_STATE waiting for its LOCAL_POSITION_NED (the sim time)
    texts: StatusTextAssembler = field(default_factory=StatusTextAssembler)


class TlogSource:
    """A tlog's mission events (module docstring). Raises :class:`ReplayError` when the
    file is not a tlog, holds no whole record, or nothing this replay reads."""

    unit = "B"

    def __init__(self, path: Path, gas_name: str) -> None:
        try:
            self.data = path.read_bytes()
        except OSError as exc:
            raise ReplayError(f"{path}: {exc.strerror or exc}") from None
        damage = ""
        try:
            self.starts, self.lengths = read_records(self.data)
        except TlogError as exc:
            if not exc.starts:
                raise ReplayError(f"{path}: neither a ULog nor a tlog: {exc}") from None
            self.starts, self.lengths = exc.starts, exc.lengths  # replayed up to the damage
            damage = f"; damaged at byte {exc.offset}, nothing after it is read"
        if not self.starts:
            raise ReplayError(f"{path}: not one whole tlog record (cut short, or not a tlog)")
        self.gas_name = gas_name
        self.total = len(self.data)
        self.what = f"{path.name} (tlog, {len(self.starts)} messages{damage})"
        self.skipped: Counter[str] = Counter()
        self.codec = new_codec(GCS_SYSID, 0)
        self.start_wall_s = STAMP.unpack_from(self.data, self.starts[0] - STAMP.size)[0] / 1e6
        self.survey = self._survey()
        if self.survey.used == 0:
            raise ReplayError(
                f"{path}: no message this replay reads (HEARTBEAT, ATTITUDE, "
                "GLOBAL_POSITION_INT, LOCAL_POSITION_NED, STATUSTEXT, ...)"
            )
        self.vehicles: dict[int, _Vehicle] = {}
        self.mission_texts = StatusTextAssembler()
        self.now = 0.0  # the latest time any frame told (s): the mission's events are then
        self.iteration: dict[str, Any] | None = None  # figures of an iteration being read

    # -- the survey --------------------------------------------------------------------------
    def _decode(self, start: int, length: int) -> Any:
        """The message of one frame, or None when it cannot be decoded (counted)."""
        try:
            msg = self.codec.decode(bytearray(self.data[start : start + length]))
        except mav.MAVError:
            msg = None
        if msg is None or msg.get_type() == "BAD_DATA":
            self.skipped["undecodable frames"] += 1
            return None
        return msg

    def _survey(self) -> _Survey:
        """Read the headers for the kinds of frames each system sends and decode the few that
        place the frames: origins, homes, the first fix, the first truth state."""
        survey = _Survey()
        for start, length in zip(self.starts, self.lengths, strict=True):
            sysid, comp, msgid = _header(self.data, start)
            if msgid not in _USED:
                continue
            survey.used += 1
            truth = comp == TRUTH_COMPONENT_ID
            if truth and msgid == _SIM_STATE:
                survey.truth.add(sysid)
            wanted = (
                (truth and msgid == _SIM_STATE and survey.first_truth is None)
                or (not truth and msgid == _GLOBAL and sysid not in survey.fixed)
                or (msgid == _EKF_ORIGIN and sysid not in survey.ekf_origins)
                or (msgid == _HOME and sysid not in survey.homes)
            )
            msg = self._decode(start, length) if wanted else None
            if msg is None:
                continue
            if msgid == _SIM_STATE:
                survey.first_truth = (msg.lat_int * 1e-7, msg.lon_int * 1e-7, msg.alt)
            elif msgid == _GLOBAL and (msg.lat or msg.lon):
                survey.fixed.add(sysid)
                home_alt = (msg.alt - msg.relative_alt) * 1e-3
                survey.first_fix = survey.first_fix or (msg.lat * 1e-7, msg.lon * 1e-7, home_alt)
            elif msgid == _EKF_ORIGIN:
                origin = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
                survey.ekf_origins[sysid] = origin
                survey.origin = survey.origin or origin
            elif msgid == _HOME:
                home = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
                survey.homes[sysid] = (home, (msg.x, msg.y, msg.z))
        self.skipped.clear()  # the replay counts its own
        if survey.origin is None and survey.homes:
            survey.origin = survey.vehicle_origin(next(iter(survey.homes)))  # the first told
        survey.origin = survey.origin or survey.first_fix or survey.first_truth
        return survey

    # -- the replay --------------------------------------------------------------------------
    def steps(self) -> Iterator[Step]:
        """The log's events in file order (module docstring), the origin first."""
        origin = self.survey.origin
        if origin is not None:
            yield 0, 0.0, "origin", {"lat": origin[0], "lon": origin[1], "alt": origin[2]}
        t0 = self.start_wall_s
        log_t = 0.0
        for start, length in zip(self.starts, self.lengths, strict=True):
            done = start + length
            log_t = STAMP.unpack_from(self.data, start - STAMP.size)[0] / 1e6 - t0
            sysid, comp, msgid = _header(self.data, start)
            mission = sysid == GCS_SYSID and comp == GCS_COMPONENT
            # an iteration's figures come back to back: any other frame ends them
            events = [] if mission and msgid in (_NAMED, _VECT) else self._finish_iteration()
            if msgid not in _USED:
                self.skipped[_message_name(msgid)] += 1
            elif (msg := self._decode(start, length)) is not None:
                if mission:
                    events += self._mission_frame(msg)
                elif comp == TRUTH_COMPONENT_ID:
                    events += self._truth_frame(msg, sysid)
                else:
                    events += self._vehicle_frame(msg, sysid)
            for kind, payload in events:
                yield done, log_t, kind, payload
        for kind, payload in self._finish_iteration():
            yield self.total, log_t, kind, payload

    def _skip(self, msg: Any, why: str) -> list[tuple[str, dict[str, Any]]]:
        """Count ``msg`` as skipped, for ``why``; no events."""
        self.skipped[f"{msg.get_type()} ({why})"] += 1
        return []

    def _vehicle(self, sysid: int) -> _Vehicle:
        """The vehicle of ``sysid``, met now for the first time or not."""
        v = self.vehicles.get(sysid)
        if v is not None:
            return v
        survey = self.survey
        own = survey.vehicle_origin(sysid)
        frame = survey.origin
        offset = (0.0, 0.0, 0.0)
        if own is not None and frame is not None:
            offset = ned_from_geodetic(frame, *own)
        if sysid in survey.homes:
            home_alt = survey.homes[sysid][0][2]
        else:  # its home taken at the frame's origin's altitude
            home_alt = frame[2] if frame is not None else 0.0
        if sysid in survey.truth:
            source = "truth"
        elif sysid in survey.fixed:
            source = "global"
        else:
            source = "local"
        v = _Vehicle(sysid, source, offset, home_alt)
        self.vehicles[sysid] = v
        return v

    def _ned(self, lat: float, lon: float, alt: float) -> tuple[float, float, float]:
        """A geodetic position in the mission frame (the survey found an origin: the log
        holds a geodetic position, this one)."""
        assert self.survey.origin is not None
        return ned_from_geodetic(self.survey.origin, lat, lon, alt)

    def _clock(self, v: _Vehicle, time_boot_ms: int) -> float:
        """Note a vehicle's clock from a frame's ``time_boot_ms``; the time in seconds."""
        v.t = time_boot_ms / 1000.0
        self.now = v.t
        return v.t

    def _state(
        self,
        v: _Vehicle,
        position: list[float],
        velocity: tuple[float, ...],
        attitude: tuple[float, float, float],
    ) -> list[tuple[str, dict[str, Any]]]:
        """The vehicle's state at its clock, now at ``position``."""
        v.position = position
        state = vehicle_state(
            v.t, v.sysid, position, velocity, attitude, bool(v.armed), v.mode, v.concentration
        )
        return [("vehicle", state)]

    def _event(self, t: float | None, text: str) -> tuple[str, dict[str, Any]]:
        """An event line at ``t`` (None: the latest time any frame told)."""
        return "event", {"t": self.now if t is None else t, "text": text}

    def _vehicle_frame(self, msg: Any, sysid: int) -> list[tuple[str, dict[str, Any]]]:
        """A frame a vehicle sent (or one of its other components)."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.autopilot == mav.MAV_AUTOPILOT_INVALID:
                return self._skip(msg, "not an autopilot's")
            return self._heartbeat(self._vehicle(sysid), msg)
        if kind in ("HOME_POSITION", "GPS_GLOBAL_ORIGIN"):
            return []  # read by the survey
        if kind == "SIM_STATE" or kind == "DEBUG_VECT":
            return self._skip(msg, "not from a truth log" if kind == "SIM_STATE" else "a vehicle's")
        v = self._vehicle(sysid)
        if kind == "STATUSTEXT":
            texts = v.texts.add(msg.text, msg.id, msg.chunk_seq)
            return [self._event(v.t, f"vehicle {sysid}: {text}") for text in texts]
        if kind == "NAMED_VALUE_FLOAT":
            return self._reading(v, msg)
        if v.source == "truth":
            return self._skip(msg, "its truth log drawn instead")
        self._clock(v, msg.time_boot_ms)
        if kind == "ATTITUDE":
            v.attitude = (msg.roll, msg.pitch, msg.yaw)
            return []
        if kind == "GLOBAL_POSITION_INT":
            if not (msg.lat or msg.lon):
                return self._skip(msg, "no fix")
            alt = v.home_alt + msg.relative_alt * 1e-3
            n, e, d = self._ned(msg.lat * 1e-7, msg.lon * 1e-7, alt)
            velocity = (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01)
            return self._state(v, [n, e, d], velocity, v.attitude)
        # LOCAL_POSITION_NED
        if v.source == "global":
            return self._skip(msg, "GLOBAL_POSITION_INT drawn instead")
        position = [msg.x + v.offset[0], msg.y + v.offset[1], msg.z + v.offset[2]]
        return self._state(v, position, (msg.vx, msg.vy, msg.vz), v.attitude)

    def _heartbeat(self, v: _Vehicle, msg: Any) -> list[tuple[str, dict[str, Any]]]:
        """Mode and arming changes of a vehicle, as event lines."""
        from pymavlink import mavutil  # here: MAVLINK20 is set (protocol.mavlink) by now

        events = []
        v.mode = msg.custom_mode
        name = mavutil.mode_string_v10(msg)
        if name != v.mode_name:
            v.mode_name = name
            events.append(self._event(v.t, f"vehicle {v.sysid}: mode {name}"))
        armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        if armed != v.armed and (v.armed is not None or armed):
            events.append(
                self._event(v.t, f"vehicle {v.sysid}: {'armed' if armed else 'disarmed'}")
            )
        v.armed = armed
        return events

    def _reading(self, v: _Vehicle, msg: Any) -> list[tuple[str, dict[str, Any]]]:
        """A gas reading as a ``samples`` event at the vehicle's latest position."""
        name = _name(msg)
        if name != self.gas_name:
            return self._skip(msg, f"{name!r}, not the gas readings")
        if not math.isfinite(msg.value):
            return self._skip(msg, "not a finite reading")
        if v.position is None:
            return self._skip(msg, "a reading before any position")
        t = self._clock(v, msg.time_boot_ms)
        v.concentration = float(msg.value)
        payload = {
            "sysid": v.sysid,
            "t": [t],
            "position_ned": [v.position],
            "concentration": [v.concentration],
        }
        return [("samples", payload)]

    def _truth_frame(self, msg: Any, sysid: int) -> list[tuple[str, dict[str, Any]]]:
        """A truth log's frame: SIM_STATE waits for the LOCAL_POSITION_NED after it, which
        carries the sim time of both."""
        kind = msg.get_type()
        v = self._vehicle(sysid)
        if kind == "SIM_STATE":
            v.truth = msg
            return []
        if kind != "LOCAL_POSITION_NED" or v.truth is None:
            return self._skip(msg, "truth")
        truth, v.truth = v.truth, None
        self._clock(v, msg.time_boot_ms)
        n, e, d = self._ned(truth.lat_int * 1e-7, truth.lon_int * 1e-7, truth.alt)
        v.attitude = (truth.roll, truth.pitch, truth.yaw)
        return self._state(v, [n, e, d], (truth.vn, truth.ve, truth.vd), v.attitude)

    def _mission_frame(self, msg: Any) -> list[tuple[str, dict[str, Any]]]:
        """A frame of the ground station's own (gcs/flight_log.py), or one it sent."""
        kind = msg.get_type()
        if kind == "STATUSTEXT":
            texts = self.mission_texts.add(msg.text, msg.id, msg.chunk_seq)
            return [self._event(None, text) for text in texts]
        if kind == "NAMED_VALUE_FLOAT" and _name(msg) in _ITERATION_FIGURES:
            return self._figure(msg.time_boot_ms, _ITERATION_FIGURES[_name(msg)], msg.value)
        if kind == "DEBUG_VECT" and _name(msg) == "pf_gbest":
            return self._figure(msg.time_usec // 1000, "gbest_position_ned", [msg.x, msg.y, msg.z])
        return self._skip(msg, "the ground station's")

    def _figure(self, time_ms: int, key: str, value: Any) -> list[tuple[str, dict[str, Any]]]:
        """One figure of the iteration at mission time ``time_ms``; the iteration before it
        when this one is of another time."""
        t = time_ms / 1000.0
        self.now = t
        done = []
        if self.iteration is not None and self.iteration["t"] != t:
            done = self._finish_iteration()
        if self.iteration is None:
            self.iteration = {
                "t": t,
                "gbest_position_ned": None,
                "gbest_concentration": None,
                "spread_m": None,
                "min_separation_m": None,
                "status": None,
            }
        self.iteration[key] = value
        return done

    def _finish_iteration(self) -> list[tuple[str, dict[str, Any]]]:
        """The iteration whose figures were read, if any and if its number was among them."""
        state, self.iteration = self.iteration, None
        if state is None:
            return []
        if "iteration" not in state:
            self.skipped["iteration figures without pf_iter"] += 1
            return []
        state["iteration"] = int(state["iteration"])
        return [("iteration", state)]
