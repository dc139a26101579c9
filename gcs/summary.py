"""summary.json's content: what a mission found, how it flew, what each vehicle did.

Read off a mission (:class:`Summarised`, gcs/mission.py) once it has ended (gcs/outputs.py
writes it): the result (global best, planner estimate, source fit of thesis (3.6), their
errors against the true maximum), the run (iterations, times, failure, how sim time was kept,
the search loop's tick lateness, its phases, the closest approach of any two airborne
vehicles), the links (what their decoders dropped, strangers heard) and per vehicle (samples,
losses and take-backs, final mode and phase, GCS failsafe, sensor fault, retries).
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    from gcs.flight.members import Particle
    from gcs.flight.targets import TargetSender
    from gcs.link.clock import MissionClock
    from gcs.link.fleet import Fleet
    from gcs.loop_stall import LoopStallMeter
    from gcs.search.record import SearchRecord
    from gcs.search.source_fit import SourceEstimate
    from protocol.plume import Plume
    from protocol.scenario import Scenario

__all__ = ["mission_summary"]


class Summarised(Protocol):
    """What summary.json reads of a mission that has ended (gcs/mission.py)."""

    scenario: Scenario
    plume: Plume
    fleet: Fleet
    clock: MissionClock
    sensor: str
    wall_start: float
    failure: str | None
    lockstep: bool
    phases: list[dict[str, Any]]
    particles: list[Particle]
    record: SearchRecord
    targets: TargetSender
    loop_stalls: LoopStallMeter


def mission_summary(mission: Summarised, estimate: SourceEstimate | None) -> dict[str, Any]:
    """summary.json of ``mission`` as it ended (DESIGN.md "The GCS mission"), with ``estimate``
    the source fit (None: no fit)."""
    m = mission
    s = m.scenario
    truth_pos, truth_val = m.plume.true_maximum(s.search.min_ned, s.search.max_ned)
    summary: dict[str, Any] = {
        "converged": m.record.converged and m.failure is None,
        "iterations": m.record.iteration,
        "sim_time_s": round(m.clock.now(), 3),
        "wall_time_s": round(time.monotonic() - m.wall_start, 3),
        "scenario": s.source,
        "sensor": m.sensor,
        "signed": m.fleet.signing_key is not None,
        "separation_m": s.mission.separation_m,
        "failure": m.failure,
        "true_max_position_ned": list(truth_pos),
        "true_max_concentration": truth_val,
        "true_max_of": m.plume.truth,  # the steady field, or an unsteady one's time average
        # every airborne vehicle the GCS knew of, every phase (gcs/flight/targets.py); the
        # vehicles' own truth logs give `truth_separation` (added by `plumefleet run`)
        "min_separation_m": sep if math.isfinite(sep := m.targets.min_separation_m) else None,
        "min_separation_pair": list(m.targets.closest_pair or []) or None,
        "lockstep": m.lockstep,
        "phases": m.phases,
        "gcs_failsafe": {str(p.vehicle.sysid): p.gcs_failsafe for p in m.particles},
        "gcs_tick_late_ms": _lateness_ms(m.record.tick_late_s),
        "gcs_loop_stall_max_ms": round(1000.0 * m.loop_stalls.max_s, 1),  # gcs/loop_stall.py
        "gcs_loop_stall_p99_ms": round(1000.0 * m.loop_stalls.p99_s(), 1),
        # the longest wall time between two heartbeats of any vehicle (outages included)
        "heartbeat_gap_max_wall_s": round(
            max((p.vehicle.state.heartbeat_gap_max_wall_s for p in m.particles), default=0.0), 3
        ),
        "sim_wall_ratio": m.clock.sim_wall_ratio(),  # measured from the vehicles' clocks
        "clock": m.clock.report(),  # how sim time was kept (gcs/link/clock.py)
    }
    if m.record.resumed_from is not None:
        summary["resumed_from_iteration"] = m.record.resumed_from
    # what each link's decoders dropped (gcs/link/decode_stats.py), and systems heard that
    # are not in the mission (a heartbeat makes a vehicle; they are never flown)
    summary["link_decode"] = {t.url: t.stats.to_json() for t in m.fleet.transports}
    flown = {p.vehicle.sysid for p in m.particles}
    summary["strangers"] = sorted(s for s in m.fleet.vehicles if s not in flown)
    summary["planner"] = m.scenario.planner.name
    if m.record.swarm is not None:  # where the planner believes the maximum is
        planned = [float(x) for x in m.record.swarm.estimate]
        summary["planner_estimate_ned"] = planned
        summary["planner_estimate_error_m"] = math.dist(planned, truth_pos)
    if m.record.swarm is not None and np.isfinite(m.record.swarm.gbest[1]):
        best_pos, best_val = m.record.swarm.gbest
        summary["best_position_ned"] = [float(x) for x in best_pos]
        summary["best_concentration"] = best_val
        summary["error_m"] = float(np.linalg.norm(best_pos - np.array(truth_pos)))
    else:
        summary["best_position_ned"] = None
        summary["best_concentration"] = None
        summary["error_m"] = None
    if estimate is not None:
        est = estimate.to_json()
        est["max_error_m"] = math.dist(estimate.max_position_ned, truth_pos)
        src = s.plume.source_ned
        true_outlet = (src[0], src[1], src[2] - s.plume.stack_height)
        est["source_error_m"] = math.dist(estimate.position_ned, true_outlet)
        summary["source_estimate"] = est
    else:
        summary["source_estimate"] = None
    summary["vehicles"] = {
        str(p.vehicle.sysid): {
            "samples": p.samples,
            "lost": len(p.lost_at_s),
            "lost_at_s": p.lost_at_s,
            "rejoined_at_s": p.rejoined_at_s,
            "in_swarm": p.active,
            "final_mode": p.vehicle.mode_name(),
            "autopilot": p.vehicle.dialect.name,
            "final_phase": p.phase,
            "armed": p.vehicle.state.armed,
            "start_ned": list(p.start_ned),
            "sensor_fault": m.record.sensor_faults.get(p.vehicle.sysid),
            "best_iterations": p.best_iterations,
            "command_retries": p.vehicle.command_retries,
            "duplicates_ignored": p.vehicle.duplicates,
            "acks_not_answering": p.vehicle.acks.to_json(),  # gcs/link/command_acks.py
            "clock": m.clock.vehicle_report(p.vehicle.sysid),
            "heartbeat_gap_max_wall_s": round(p.vehicle.state.heartbeat_gap_max_wall_s, 3),
        }
        for p in m.particles
    }
    return summary


def _lateness_ms(late_s: list[float]) -> dict[str, float | int] | None:
    """How late the search loop's ticks woke (ms of wall time): count, mean, p99, max."""
    if not late_s:
        return None
    ms = np.asarray(late_s) * 1000.0
    return {
        "ticks": int(ms.size),
        "mean": round(float(ms.mean()), 3),
        "p99": round(float(np.percentile(ms, 99)), 3),
        "max": round(float(ms.max()), 3),
    }
