"""The search's maths around the planner: pure code, arrays in and arrays out.

Owns where the drones start (``starts``), how the GCS keeps them apart between planner steps
(``separation``, the Morse term of thesis (3.4)), whose gas sensor is trusted (``sensor_health``)
and the source estimate fitted to the samples (``source_fit``, thesis (3.6)). No MAVLink, no clock.
"""
