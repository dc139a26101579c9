"""A PX4 ULog (pyulog) as mission events for ``plumefleet replay``: one vehicle.

Read (instance 0 of each topic):

- vehicle_local_position: the position (x, y, z NED about its reference ``ref_lat``,
  ``ref_lon``, ``ref_alt``, shifted into the mission frame where the reference is valid) and
  velocity, one ``vehicle`` event per sample; a log without it has vehicle_global_position
  (lat, lon, alt) drawn instead;
- vehicle_attitude: the quaternion ``q`` (w, x, y, z, body to NED) as roll, pitch, yaw, the
  latest one at each position;
- vehicle_status: ``nav_state`` changes as ``event`` lines with PX4's mode names (as
  pymavlink's mavutil names the main and sub modes of a PX4 HEARTBEAT), ``arming_state``
  changes as armed and disarmed; ``system_id`` names the vehicle (else the MAV_SYS_ID
  parameter, else 1);
- logged messages (tagged too): ``event`` lines.

The mission frame's origin is the first valid local-position reference, else the first
global position. Times: ``t`` (sim_time) is the vehicle's clock, the ULog ``timestamp``;
``log_time`` counts from the log's earliest timestamp. Every other topic is left unread (pyulog
parses only these); other instances of these are skipped and counted.
"""

from __future__ import annotations

import contextlib
import re
import sys
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from gcs.replay.log_source import ReplayError, Step, vehicle_state
from protocol.frames import ned_from_geodetic

__all__ = ["PX4_MODE_NAMES", "UlogSource"]

_TOPICS = [
    "vehicle_local_position",
    "vehicle_global_position",
    "vehicle_attitude",
    "vehicle_status",
]
# vehicle_status.nav_state (PX4 msg/VehicleStatus.msg) -> the name of the same mode in a PX4
# HEARTBEAT (pymavlink mavutil.interpret_px4_mode), so a ULog and a tlog read alike
PX4_MODE_NAMES = {
    0: "MANUAL",
    1: "ALTCTL",
    2: "POSCTL",
    3: "MISSION",
    4: "LOITER",
    5: "RTL",
    6: "POSITION_SLOW",
    10: "ACRO",
    12: "DESCEND",
    13: "TERMINATION",
    14: "OFFBOARD",
    15: "STABILIZED",
    17: "TAKEOFF",
    18: "LAND",
    19: "FOLLOWME",
    20: "PRECLAND",
    21: "ORBIT",
    22: "VTOL_TAKEOFF",
}
_ARMED = 2  # vehicle_status.ARMING_STATE_ARMED
_ESCAPES = re.compile(r"\x1b\[[0-9;]*m")  # the colours of PX4's console messages


def _mode_name(nav_state: int) -> str:
    """PX4's name of a ``nav_state``."""
    return PX4_MODE_NAMES.get(nav_state, f"NAV_STATE {nav_state}")


def _rpy(q: np.ndarray) -> np.ndarray:
    """(n, 3) roll, pitch, yaw (rad) of (n, 4) w, x, y, z quaternions (body to NED,
    R_Z(yaw) R_Y(pitch) R_X(roll))."""
    w, x, y, z = q.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def _latest(times: np.ndarray, at: np.ndarray) -> np.ndarray:
    """For each of ``at``, the index of the latest of ``times`` (sorted) at or before it
    (the first one for those before any)."""
    return np.clip(np.searchsorted(times, at, side="right") - 1, 0, None)


class UlogSource:
    """A ULog's mission events (module docstring). Raises :class:`ReplayError` when pyulog
    cannot read the file or it holds no vehicle position."""

    unit = "msg"
    start_wall_s = None  # a ULog's timestamps count from boot

    def __init__(self, path: Path) -> None:
        from pyulog import ULog

        try:
            with contextlib.redirect_stdout(sys.stderr):  # pyulog prints its complaints
                ulog = ULog(str(path), message_name_filter_list=_TOPICS)
        except Exception as exc:  # pyulog raises whatever a bad file makes it raise
            raise ReplayError(f"{path}: not a readable ULog: {exc}") from None
        self.skipped: Counter[str] = Counter()
        self.topics = {
            d.name: d.data for d in ulog.data_list if d.multi_id == 0 and len(d.data["timestamp"])
        }
        if not {"vehicle_local_position", "vehicle_global_position"} & self.topics.keys():
            cut = " (cut short?)" if ulog.file_corruption or not ulog.data_list else ""
            raise ReplayError(f"{path}: a ULog without vehicle positions{cut}")
        self.sysid = self._sysid(ulog)
        self.messages = [
            *ulog.logged_messages,
            *(m for ms in ulog.logged_messages_tagged.values() for m in ms),
        ]
        firsts = [int(data["timestamp"][0]) for data in self.topics.values()]
        self.t0 = min([ulog.start_timestamp, *firsts, *(m.timestamp for m in self.messages)])
        self._steps = self._collect()
        self.total = len(self._steps)
        corrupt = ", damaged in places" if ulog.file_corruption else ""
        self.what = f"{path.name} (ULog, {self.total} events{corrupt})"
        for d in ulog.data_list:
            if d.multi_id != 0:
                self.skipped[f"{d.name} instance {d.multi_id}"] += len(d.data["timestamp"])

    def _sysid(self, ulog: Any) -> int:
        """The vehicle's MAVLink system id: vehicle_status's, else MAV_SYS_ID, else 1."""
        status = self.topics.get("vehicle_status")
        if status is not None and "system_id" in status and int(status["system_id"][0]) > 0:
            return int(status["system_id"][0])
        return int(ulog.initial_parameters.get("MAV_SYS_ID", 1)) or 1

    def _origin(self) -> tuple[float, float, float] | None:
        """The first valid local-position reference, else the first global position."""
        local = self.topics.get("vehicle_local_position")
        if local is not None and "ref_lat" in local:
            valid = np.flatnonzero(self._reference_valid(local))
            if valid.size:
                i = valid[0]
                alt = local["ref_alt"][i]
                return float(local["ref_lat"][i]), float(local["ref_lon"][i]), float(alt)
        glob = self.topics.get("vehicle_global_position")
        if glob is not None:
            return float(glob["lat"][0]), float(glob["lon"][0]), float(glob["alt"][0])
        return None

    @staticmethod
    def _reference_valid(local: dict[str, np.ndarray]) -> np.ndarray:
        """Where vehicle_local_position's reference is a geodetic position."""
        lat, lon = local["ref_lat"], local["ref_lon"]
        valid = np.isfinite(lat) & np.isfinite(lon) & ((lat != 0) | (lon != 0))
        if "xy_global" in local:
            valid &= local["xy_global"].astype(bool)
        return valid

    def _positions(self, origin: tuple[float, float, float] | None):
        """(timestamps, (n, 3) NED positions in the mission frame, (n, 3) velocities)."""
        local = self.topics.get("vehicle_local_position")
        if local is None:
            glob = self.topics["vehicle_global_position"]
            assert origin is not None  # the first global position
            n, e, d = ned_from_geodetic(origin, glob["lat"], glob["lon"], glob["alt"])
            pos = np.stack([n, e, d], axis=-1)
            return glob["timestamp"], pos, np.zeros_like(pos)
        pos = np.stack([local["x"], local["y"], local["z"]], axis=-1).astype(float)
        valid = self._reference_valid(local) if "ref_lat" in local else np.zeros(len(pos), bool)
        if origin is not None and valid.any():
            alt = np.where(np.isfinite(local["ref_alt"]), local["ref_alt"], origin[2])
            shift = np.stack(
                ned_from_geodetic(origin, local["ref_lat"], local["ref_lon"], alt), axis=-1
            )
            # a sample without a reference is in the frame of the nearest one before it (or,
            # before the first, after it)
            index = np.flatnonzero(valid)
            nearest = index[
                np.clip(np.searchsorted(index, np.arange(len(pos)), "right") - 1, 0, None)
            ]
            pos += shift[nearest]
        vel = np.stack([local["vx"], local["vy"], local["vz"]], axis=-1).astype(float)
        return local["timestamp"], pos, vel

    def _collect(self) -> list[tuple[int, int, str, dict[str, Any]]]:
        """Every event as (timestamp us, order within it, kind, payload), sorted by time."""
        events: list[tuple[int, int, str, dict[str, Any]]] = []
        origin = self._origin()
        if origin is not None:
            lat, lon, alt = origin
            events.append((self.t0, 0, "origin", {"lat": lat, "lon": lon, "alt": alt}))
        times, pos, vel = self._positions(origin)
        attitude = self.topics.get("vehicle_attitude")
        if attitude is not None:
            q = np.stack([attitude[f"q[{i}]"] for i in range(4)], axis=-1)
            rpy = _rpy(q.astype(float))[_latest(attitude["timestamp"], times)]
        else:
            rpy = np.zeros_like(pos)
        status = self.topics.get("vehicle_status")
        if status is not None:
            at = _latest(status["timestamp"], times)
            armed = status["arming_state"][at] == _ARMED
            mode = status["nav_state"][at].astype(int)
            events += self._status_events(status)
        else:
            armed, mode = np.zeros(len(times), bool), np.zeros(len(times), int)
        for i, ts in enumerate(times.tolist()):
            state = vehicle_state(
                ts / 1e6, self.sysid, pos[i], vel[i], rpy[i], bool(armed[i]), int(mode[i]), None
            )
            events.append((ts, 2, "vehicle", state))
        for m in self.messages:
            text = _ESCAPES.sub("", m.message).strip()
            events.append((m.timestamp, 1, "event", self._event(m.timestamp, text)))
        events.sort(key=lambda e: (e[0], e[1]))
        return events

    def _event(self, timestamp: int, text: str) -> dict[str, Any]:
        """An event line of the vehicle at ``timestamp`` (us)."""
        return {"t": timestamp / 1e6, "text": f"vehicle {self.sysid}: {text}"}

    def _status_events(self, status: dict[str, np.ndarray]) -> list[tuple[int, int, str, dict]]:
        """Mode and arming changes (the first mode too) as event lines."""
        events = []
        ts = status["timestamp"]
        for field, say in (
            ("nav_state", lambda v: f"mode {_mode_name(v)}"),
            ("arming_state", lambda v: "armed" if v == _ARMED else "disarmed"),
        ):
            values = status[field].astype(int)
            changes = np.flatnonzero(np.diff(values)) + 1
            first = [0] if field == "nav_state" or values[0] == _ARMED else []
            for i in [*first, *changes.tolist()]:
                events.append((int(ts[i]), 1, "event", self._event(int(ts[i]), say(values[i]))))
        return events

    def steps(self) -> Iterator[Step]:
        """The events in time order; how far: the count of events so far."""
        for done, (ts, _, kind, payload) in enumerate(self._steps, start=1):
            yield done, (ts - self.t0) / 1e6, kind, payload
