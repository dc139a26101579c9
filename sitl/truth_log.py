"""The vehicle's truth log (DESIGN.md "Truth log"; ``plumefleet sitl --tlog FILE``).

A tlog (protocol/tlog.py: MAVProxy's layout, wall-clock stamps) of every frame the vehicle
sends and every frame it receives and decodes, each as it was on the wire (signed ones with
their signature), plus its true state: the plant's, not an estimate, every 1 / TRUTH_RATE_HZ
of sim time, as three frames from component TRUTH_COMPONENT_ID (200) of the vehicle's own
system id, in this order and with one wall stamp, written to the log only and never sent:

- SIM_STATE: attitude as a quaternion (q1..q4 = w, x, y, z of the body-to-NED rotation
  R_Z(yaw) R_Y(pitch) R_X(roll), thesis (2.4) with ERRATA.md) and as roll, pitch, yaw (rad);
  body rates xgyro, ygyro, zgyro = p, q, r (rad/s); position lat, lon (deg, float32, about
  0.4 m coarse), lat_int, lon_int (degE7, about 1 cm) and alt (m above mean sea level) from
  the vehicle's geodetic origin (protocol/frames.py); velocity vn, ve, vd (m/s, NED).
  Accelerations and the standard deviations are 0 (the plant does not keep them).
- LOCAL_POSITION_NED: time_boot_ms = the sim time of the sample (ms; in lockstep the fleet's
  clock, so the logs of one run share it), x, y, z and vx, vy, vz the true position (m) and
  velocity (m/s) in the vehicle's local NED frame (about its origin).
- EXTENDED_SYS_STATE: landed_state from the plant's ground contact, as the vehicle's own
  EXTENDED_SYS_STATE reports it (sitl.telemetry.landed_state); vtol_state UNDEFINED.

The frames are encoded once each by pymavlink (MAVLink 2, never signed, a MAVLink object of
the vehicle's system id and component 200 with its own sequence) and go straight to the log's
buffer, never to the link. pymavlink's pack is most of the cost: about 30 us per sample on a
free core, 25 samples per sim second, so a vehicle hovering at full speed runs some 20-30 %
fewer sim seconds per CPU second with the log than without.
"""

from __future__ import annotations

from collections.abc import Sequence
from math import cos, sin
from pathlib import Path

from protocol.frames import geodetic_from_ned
from protocol.mavlink import frame, new_codec
from protocol.mavlink import mavlink as mav
from protocol.tlog import TRUTH_COMPONENT_ID, TlogWriter

__all__ = ["TruthLog", "quaternion_wxyz"]


def quaternion_wxyz(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """The body-to-NED rotation R_Z(yaw) R_Y(pitch) R_X(roll) (rad) as (w, x, y, z)."""
    cr, sr = cos(roll / 2), sin(roll / 2)
    cp, sp = cos(pitch / 2), sin(pitch / 2)
    cy, sy = cos(yaw / 2), sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


class TruthLog:
    """One vehicle's truth log.

    Parameters
    ----------
    path : the tlog file (made with its directory; protocol.tlog.TlogError if it cannot be).
    system_id : the vehicle's MAVLink system id (the truth frames' too).

    ``write(frame)`` logs a frame sent or received, stamped now; :meth:`sample` logs the
    true state; :meth:`tick` flushes while the vehicle idles; :meth:`close` at exit.
    """

    def __init__(self, path: Path, system_id: int) -> None:
        self.writer = TlogWriter(path)
        self.codec = new_codec(system_id, TRUTH_COMPONENT_ID)
        self.write = self.writer.write
        self.tick = self.writer.tick
        self.samples = 0

    def sample(
        self,
        time_s: float,
        state: Sequence[float],
        origin: tuple[float, float, float],
        landed_state: int,
        wall_s: float | None = None,
    ) -> None:
        """Log the true state: ``time_s`` the sim time (s), ``state`` the plant's 12-state
        (n, e, d, vn, ve, vd, roll, pitch, yaw, p, q, r; sitl/dynamics.py), ``origin`` the
        vehicle's (lat deg, lon deg, alt m AMSL), ``landed_state`` a MAV_LANDED_STATE,
        ``wall_s`` the stamp (Unix s; None: now)."""
        n, e, d, vn, ve, vd, roll, pitch, yaw, p, q, r = state
        lat, lon, alt = geodetic_from_ned(origin, n, e, d)
        w, x, y, z = quaternion_wxyz(roll, pitch, yaw)
        codec = self.codec
        ms = round(time_s * 1000.0) & 0xFFFFFFFF
        self.write(
            frame(mav.MAVLink_sim_state_message(
                w, x, y, z, roll, pitch, yaw, 0.0, 0.0, 0.0, p, q, r, lat, lon, alt, 0.0, 0.0,
                vn, ve, vd, round(lat * 1e7), round(lon * 1e7)), codec),
            frame(mav.MAVLink_local_position_ned_message(ms, n, e, d, vn, ve, vd), codec),
            frame(mav.MAVLink_extended_sys_state_message(
                mav.MAV_VTOL_STATE_UNDEFINED, landed_state), codec),
            wall_s=wall_s,
        )  # fmt: skip
        self.samples += 1

    @property
    def failure(self) -> str | None:
        """Why the log ended early (a full disk), or None."""
        return self.writer.failure

    def close(self) -> None:
        self.writer.close()
