"""The default Rerun layout: the whole mission on one screen (DESIGN.md "Rerun")."""

from __future__ import annotations

import numpy as np
import rerun.blueprint as rrb

from protocol.scenario import Scenario

__all__ = ["MAP_ZOOM", "default_blueprint", "world_eye"]

MAP_ZOOM = 17.0  # web-map zoom level: about 300 m across, a mission's area and its approach


def _series(name: str, origin: str) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name=name, origin=origin)


def world_eye(scenario: Scenario) -> rrb.EyeControls3D:
    """A camera on the search volume: facing a flat search plane from the south, a little to
    the west and above; a 3D volume from the south-west, above. NED, so up is -d."""
    lo, hi = np.array(scenario.search.min_ned), np.array(scenario.search.max_ned)
    centre = (lo + hi) / 2
    reach = 0.8 * float(np.max(hi - lo))
    flat = hi[0] - lo[0] <= 1e-9
    direction = np.array([-0.9, -0.3, -0.3]) if flat else np.array([-0.7, -0.5, -0.6])
    return rrb.EyeControls3D(position=centre + reach * direction / np.linalg.norm(direction),
                             look_target=centre, eye_up=(0.0, 0.0, -1.0))  # fmt: skip


def default_blueprint(scenario: Scenario | None = None) -> rrb.Blueprint:
    """3D world on the left (its camera on the search volume when the scenario is known), the
    fleet on a map below it (``map/``, gcs/live/rerun_map.py); on the right the concentration
    (with attitude and rotor tabs), altitude, the three swarm plots side by side, and the
    event log."""
    right = rrb.Vertical(
        rrb.Tabs(
            _series("concentration", "/metrics/concentration"),
            _series("roll (deg)", "/metrics/roll"),
            _series("pitch (deg)", "/metrics/pitch"),
            _series("yaw (deg)", "/metrics/yaw"),
            _series("rotor speeds (rad/s)", "/metrics/rotor_speeds"),
        ),
        _series("altitude (m)", "/metrics/altitude"),
        rrb.Horizontal(
            _series("swarm spread (m)", "/metrics/swarm/spread"),
            _series("global best", "/metrics/swarm/gbest"),
            _series("min separation (m)", "/metrics/swarm/min_separation"),
        ),
        rrb.TextLogView(name="events", origin="/events"),
        row_shares=[3, 2, 2, 2],
    )
    world = rrb.Spatial3DView(name="world (NED, altitude up)", origin="/world",
                              eye_controls=world_eye(scenario) if scenario else None)  # fmt: skip
    fleet_map = rrb.MapView(name="map", origin="/map", zoom=MAP_ZOOM)
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(world, fleet_map, row_shares=[3, 2]), right, column_shares=[3, 2]
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="sim_time", state="collapsed"),
    )
