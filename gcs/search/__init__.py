"""The search: the mission's search loop and the maths around the planner.

Owns the loop itself (``search_loop``: one planner step per period, the separation guard in
between, the stop rules, a checkpoint per iteration) and the source estimate it ends with
(``source_estimate``), both parts of :class:`gcs.mission.Mission` on its clock; and, as pure
code with arrays in and arrays out (no MAVLink, no clock), where the drones start (``starts``),
how the GCS keeps them apart between planner steps (``separation``, the Morse term of thesis
(3.4)), whose gas sensor is trusted (``sensor_health``) and the source estimate fitted to the
samples (``source_fit``, thesis (3.6)).
"""
