"""Live outputs: the mission as others watch it while it flies.

Owns the zenoh fleet bus (session, publisher, ``plumefleet view``'s subscriber), the Rerun stream
(where it goes, the logger child process, entities, blueprint, the plume slice), reading a
recording back and the headless screenshot. It listens to mission events; it never steers.
"""
