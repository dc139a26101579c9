"""One case of a sweep as a real mission: ``plumefleet run`` (its six sitl processes and the
ground station, MAVLink on 127.0.0.1) in lockstep at ``--speedup max``, with the case's
scenario written to a TOML file, no Rerun view and no fleet bus (the lockstep clock then has
a loopback session of its own on a free port, so missions side by side never meet)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import tomli_w

from protocol.scenario import Scenario, scenario_to_dict

__all__ = ["MISSION_TIMEOUT_WALL_S", "MissionRunError", "fly_mission"]

MISSION_TIMEOUT_WALL_S = 1800.0  # a mission that takes longer is written off as failed


class MissionRunError(RuntimeError):
    """The mission did not end with a summary; the message is its last line of stderr."""


def fly_mission(s: Scenario, planner: str, seed: int) -> dict[str, Any]:
    """``plumefleet run`` of scenario ``s`` with ``planner`` and ``--seed SEED``; the figures of
    :func:`plumefleet.sweep.fleet_model.fly_fleet_model` from its summary.json (separation by
    the vehicles' own truth logs; close_t_s, close_samples and trace are not known: None,
    None, []). Raises MissionRunError."""
    with tempfile.TemporaryDirectory(prefix="plumefleet-sweep-") as tmp:
        scenario = Path(tmp) / "scenario.toml"
        scenario.write_bytes(tomli_w.dumps(scenario_to_dict(s)).encode("utf-8"))
        out = Path(tmp) / "out"
        cmd = [sys.executable, "-m", "gcs.cli", "run", "--scenario", str(scenario),
               "--planner", planner, "--seed", str(seed), "--speedup", "max",
               "--rerun", "off", "--zenoh", "off", "--out", str(out)]  # fmt: skip
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, stdin=subprocess.DEVNULL,
                                  timeout=MISSION_TIMEOUT_WALL_S)  # fmt: skip
        except subprocess.TimeoutExpired:
            raise MissionRunError(f"no end after {MISSION_TIMEOUT_WALL_S:g} s wall") from None
        try:
            summary = json.loads((out / "summary.json").read_text("utf-8"))
        except (OSError, ValueError):
            lines = done.stderr.strip().splitlines() or [f"exit {done.returncode}"]
            raise MissionRunError(f"no summary.json: {lines[-1]}") from None
    return _figures(summary)


def _figures(summary: dict[str, Any]) -> dict[str, Any]:
    """A case's figures from a run's summary.json."""
    truth = summary.get("true_max_position_ned")
    fit = (summary.get("source_estimate") or {}).get("max_position_ned")
    separation = (summary.get("truth_separation") or {}).get("min_separation_m")
    return {
        "converged": bool(summary.get("converged")),
        "iterations": summary.get("iterations"),
        "sim_time_s": summary.get("sim_time_s"),
        "samples": sum(v.get("samples", 0) for v in summary.get("vehicles", {}).values()),
        "estimate_error_m": summary.get("planner_estimate_error_m"),
        "gbest_error_m": summary.get("error_m"),
        "fit_error_m": math.dist(fit, truth) if fit and truth else None,
        "close_t_s": None,
        "close_samples": None,
        "min_separation_m": separation
        if separation is not None
        else summary.get("min_separation_m"),
        "failure": summary.get("failure"),
        "trace": [],
    }
