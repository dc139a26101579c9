"""The default Rerun layout: the whole mission on one screen (DESIGN.md "Rerun")."""

from __future__ import annotations

import rerun.blueprint as rrb

__all__ = ["default_blueprint"]


def _series(name: str, origin: str) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name=name, origin=origin)


def default_blueprint() -> rrb.Blueprint:
    """3D world on the left; on the right the concentration (with attitude and rotor tabs),
    altitude, the three swarm plots side by side, and the event log."""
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
    world = rrb.Spatial3DView(name="world (NED, altitude up)", origin="/world")
    return rrb.Blueprint(
        rrb.Horizontal(world, right, column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="sim_time", state="collapsed"),
    )
