"""Links and fleet: everything between the ground station and its vehicles' MAVLink.

Owns the transports (UDP, TCP, serial), one vehicle's awaitable API (``vehicle_link``: state,
commands, parameters, streams), the fleet that tells vehicles apart by system id, the decoding
statistics of each link, the telemetry budget of a shared radio, parameter value decoding and the
GCS's sim clock. Nothing here knows about plumes, swarms or outputs.
"""
