"""Planners: the next targets for the swarm from its positions, velocities and gas readings.

Each planner is pure code with a seeded random generator; the mission asks it for targets once
per period and knows nothing else about it. ``pso`` is the thesis' particle swarm (3.7)-(3.8)
with the Morse repulsion (3.4)-(3.5).
"""
