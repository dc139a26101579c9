"""Links and fleet: everything between the ground station and its vehicles' MAVLink.

Owns the transports (UDP, TCP, serial), one vehicle's awaitable API (``vehicle_link``: state,
commands, parameters, streams), the fleet that tells vehicles apart by system id, the decoding
statistics of each link, the telemetry budget of a shared radio, parameter value decoding and the
GCS's sim clock. None of those knows about plumes, swarms or outputs.

Above them, keeping the mission's fleet flying, as parts of :class:`gcs.mission.Mission`: each
drone's record in the swarm (``members``), configure to the start positions (``takeoff``), who is
lost (``link_loss``), lost vehicles rejoining (``take_back``) and the final action
(``landing``). These know the swarm's members, never the planner, the plume or the outputs.
"""
