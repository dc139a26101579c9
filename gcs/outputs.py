"""What a mission leaves behind: samples.csv (flushed every iteration), summary.json
(written atomically), and a progress line per iteration on the terminal."""

from __future__ import annotations

import csv
import json
import os
import sys
from pathlib import Path
from typing import Any, TextIO

from gcs.vehicle_link import GasSample

__all__ = ["ProgressDisplay", "SamplesWriter", "failure_summary", "write_summary"]


class SamplesWriter:
    """``samples.csv``: t, sysid, n, e, d, concentration (sim s, mission NED m, Q's unit)."""

    COLUMNS = ("t", "sysid", "n", "e", "d", "concentration")

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file = path.open("w", newline="")
        self._writer = csv.writer(self._file)
        self._writer.writerow(self.COLUMNS)
        self._file.flush()
        self.rows = 0

    def write(self, sysid: int, samples: list[GasSample]) -> None:
        for s in samples:
            n, e, d = s.position_ned
            self._writer.writerow(
                (f"{s.t:.3f}", sysid, f"{n:.4f}", f"{e:.4f}", f"{d:.4f}", f"{s.concentration:.9g}")
            )
        self.rows += len(samples)

    def flush(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    """Write ``summary.json`` so that a reader never sees half a file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(summary, indent=2, sort_keys=False) + "\n", "utf-8")
    os.replace(tmp, path)


def failure_summary(failure: str, scenario_source: str, sensor: str) -> dict[str, Any]:
    """The summary of a mission that ended before it flew (every result key empty)."""
    return {
        "converged": False,
        "iterations": 0,
        "sim_time_s": 0.0,
        "wall_time_s": 0.0,
        "scenario": scenario_source,
        "sensor": sensor,
        "failure": failure,
        "best_position_ned": None,
        "best_concentration": None,
        "error_m": None,
        "min_separation_m": None,
        "source_estimate": None,
        "vehicles": {},
    }


class ProgressDisplay:
    """One line per PSO iteration: iteration, best concentration, spread, separation."""

    def __init__(self, stream: TextIO = sys.stderr, max_iterations: int = 0) -> None:
        self.stream = stream
        self.max_iterations = max_iterations

    def iteration(self, k: int, best: float, spread_m: float, min_sep_m: float, active: int,
                  t_sim: float) -> None:  # fmt: skip
        self.stream.write(
            f"iteration {k:4d}/{self.max_iterations}  t {t_sim:7.1f} s  best {best:.6e}  "
            f"spread {spread_m:6.2f} m  min separation {min_sep_m:5.2f} m  drones {active}\n"
        )
        self.stream.flush()

    def event(self, text: str) -> None:
        self.stream.write(f"-- {text}\n")
        self.stream.flush()
