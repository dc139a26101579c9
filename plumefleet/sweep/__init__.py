"""``plumefleet sweep``: a grid of searches (scenarios x planners x seeds x noise) run on Dask.

- :mod:`plumefleet.sweep.grid`: the grid's cases and the scenario each one flies;
- :mod:`plumefleet.sweep.fleet_model`: one search on the fast fleet model (in process);
- :mod:`plumefleet.sweep.mission_run`: one search as a real ``plumefleet run`` mission
  (six sitl processes and the ground station, lockstep);
- :mod:`plumefleet.sweep.cases`: what a Dask worker runs for one case;
- :mod:`plumefleet.sweep.table`: the results' table, a CSV row per case as it ends
  (Parquet at the end on request);
- :mod:`plumefleet.sweep.runner`: the Dask client (local worker processes, or a scheduler a
  user runs) and the loop that streams results into the table under a progress bar;
- :mod:`plumefleet.sweep.cli`: the sub-command.
"""
