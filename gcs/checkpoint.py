"""The mission's checkpoint (``checkpoint.json`` in ``--out``) and ``plumefleet gcs --resume``.

At the end of every search iteration the ground station writes everything the search needs to
go on: the scenario itself (so a resumed run flies the same one), the vehicle URLs and the
run's options, the planner's state (:meth:`state_dict` of gcs/planners: personal and global
bests, velocities, random generator state, iteration), the sensor-health verdicts, every
particle's start, target, sample count and loss history, the best-concentration history the
convergence test reads, and the size of samples.csv at that moment. It is written to a
temporary file, fsynced and renamed over the old one, so a reader (or a resume after a kill -9)
sees either the previous iteration's checkpoint or this one, never half a file. The file is
JSON as Python writes it (a best not known yet is ``-Infinity``). When the search ends
(converged or out of iterations) the last checkpoint says ``finished``: nothing is left to
resume. A new mission removes an old checkpoint from its ``--out`` before it starts.

:func:`load_checkpoint` reads and checks it: not there, not JSON, not ours, another version or
a field missing is one line of :class:`CheckpointError`. A resumed mission (gcs/mission.py)
calls :meth:`Checkpoint.restore` once the vehicles answered; samples.csv is cut back to the
checkpoint's size (rows of an iteration the checkpoint does not know, at most one) and
appended to, and its rows are read back for the source fit.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import errno
import hashlib
import io
import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from gcs.disk_worker import Disk, InlineDisk
from gcs.link.clock import MissionClock
from gcs.link.vehicle_link import GasSample
from protocol.scenario import Scenario, ScenarioError, parse_scenario, scenario_to_dict

if TYPE_CHECKING:
    from gcs.flight.members import Particle
    from gcs.flight.targets import TargetSender
    from gcs.link.fleet import Fleet
    from gcs.outputs import SamplesWriter
    from gcs.search.record import SearchRecord
    from gcs.search.search_loop import SearchLoop

__all__ = [
    "CHECKPOINT_NAME",
    "Checkpoint",
    "CheckpointError",
    "CheckpointWriter",
    "load_checkpoint",
    "scenario_fingerprint",
]

CHECKPOINT_NAME = "checkpoint.json"
FORMAT = "plumefleet-checkpoint"
VERSION = 1
# What a resumed run takes from the checkpoint (given on its command line, they must agree).
RUN_OPTIONS = ("speedup", "sensor", "seed", "gas_name")
_REQUIRED = ("fingerprint", "sim_time_s", "saved_at_unix_s", "samples_bytes", "fit_excluded_rows",
             "history", "min_separation_m", "planner", "sensor_health", "sensor_faults",
             "particles")  # fmt: skip


class CheckpointError(Exception):
    """A checkpoint that cannot be resumed from; the message is one line."""


def scenario_fingerprint(scenario: Scenario) -> str:
    """SHA-256 (hex, first 16 digits) of the scenario's every setting; two scenarios with the
    same fingerprint fly the same mission."""
    text = json.dumps(scenario_to_dict(scenario), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class Checkpointed(Protocol):
    """What a checkpoint saves of a mission, and restores into it (gcs/mission.py)."""

    scenario: Scenario
    fleet: Fleet
    clock: MissionClock
    sensor: str
    seed: int
    out_dir: Path
    particles: list[Particle]
    record: SearchRecord
    search: SearchLoop
    targets: TargetSender
    samples_writer: SamplesWriter | None


def capture(mission: Checkpointed) -> dict[str, Any]:
    """The checkpoint of ``mission`` as it stands after a search iteration (see the module
    docstring for what it holds)."""
    m = mission
    return {
        "format": FORMAT,
        "version": VERSION,
        "scenario": scenario_to_dict(m.scenario),
        "scenario_source": m.scenario.source,
        "fingerprint": scenario_fingerprint(m.scenario),
        "vehicle_urls": [t.url for t in m.fleet.transports],
        "speedup": m.clock.speedup,
        "sensor": m.sensor,
        "seed": m.seed,
        "gas_name": m.fleet.gas_name,
        "iteration": m.record.iteration,
        "sim_time_s": m.clock.now(),
        "saved_at_unix_s": time.time(),
        "samples_bytes": m.samples_writer.bytes_written if m.samples_writer else 0,
        "fit_excluded_rows": m.record.fit_excluded_rows,
        "history": m.record.history,
        "min_separation_m": m.targets.min_separation_m,
        "planner": {"kind": m.record.swarm.name, "state": m.record.swarm.state_dict()},
        "sensor_health": m.record.health.state_dict() if m.record.health is not None else None,
        "sensor_faults": {str(k): v for k, v in m.record.sensor_faults.items()},
        "particles": [
            {
                "sysid": p.vehicle.sysid,
                "start_ned": list(p.start_ned),
                "target_ned": [float(x) for x in p.target],
                "samples": p.samples,
                "best_iterations": p.best_iterations,
                "lost_at_s": p.lost_at_s,
                "rejoined_at_s": p.rejoined_at_s,
            }
            for p in m.particles
        ],
    }


class CheckpointWriter:
    """Writes ``path`` atomically (temporary file, fsync, rename, fsync of the directory) on
    ``disk`` (gcs/disk_worker.py; default: at once), after the samples.csv flushes handed to
    it before. The first failure (a full disk) is given to ``on_error`` once (on the disk's
    thread) as ``checkpoint.json: REASON; later checkpoints are not written`` and kept in
    :attr:`error`; the mission flies on and the last checkpoint written stays as it was."""

    def __init__(
        self,
        path: Path,
        on_error: Callable[[str], None] | None = None,
        disk: Disk | None = None,
    ) -> None:
        self.path = path
        self.error: str | None = None
        self._disk = disk or InlineDisk()
        self._on_error = on_error

    def discard(self) -> None:
        """A new mission: an old checkpoint in its --out is removed (it belongs to another)."""
        with contextlib.suppress(OSError):
            self.path.unlink()

    def save(self, mission: Checkpointed, finished: bool = False) -> None:
        """Write ``mission``'s checkpoint; ``finished``: its search is over (converged or out
        of iterations), so there is nothing left to resume."""
        if self.error is not None:
            return
        data = capture(mission)
        data["finished"] = finished
        text = json.dumps(data)  # here: the mission's state moves on while the disk works
        samples = mission.samples_writer
        self._disk.submit(lambda: self._write(text, data["samples_bytes"], samples))

    def _write(self, text: str, samples_bytes: int, samples: SamplesWriter | None) -> None:
        if self.error is not None:
            return
        if samples is not None and samples.durable_bytes < samples_bytes:  # its flush failed
            data = json.loads(text)
            data["samples_bytes"] = samples.durable_bytes  # only the rows that are there
            text = json.dumps(data)
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            with tmp.open("w", encoding="utf-8") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
            _fsync_dir(self.path.parent)
        except OSError as exc:
            with contextlib.suppress(OSError):
                tmp.unlink()
            reason = "disk full" if exc.errno == errno.ENOSPC else (exc.strerror or str(exc))
            self.error = f"{self.path.name}: {reason}; later checkpoints are not written"
            if self._on_error is not None:
                self._on_error(self.error)
            return


def _fsync_dir(path: Path) -> None:
    """Make a rename in ``path`` durable (best effort: not every file system allows it)."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@dataclasses.dataclass
class Checkpoint:
    """A checkpoint read back by :func:`load_checkpoint`: the scenario it flew, the run's
    options (``vehicle_urls``, ``speedup``, ``sensor``, ``seed``, ``gas_name``), the
    iteration it was written after and the raw data for :meth:`restore`."""

    path: Path
    scenario: Scenario
    vehicle_urls: list[str]
    options: dict[str, Any]
    iteration: int
    data: dict[str, Any]

    @property
    def samples_bytes(self) -> int:
        """samples.csv's size when the checkpoint was written, bytes."""
        return int(self.data["samples_bytes"])

    def check_scenario(self, scenario: Scenario) -> None:
        """CheckpointError unless ``scenario`` is the one the checkpoint flew."""
        if scenario_fingerprint(scenario) != self.data["fingerprint"]:
            raise CheckpointError(
                f"{self.path}: the checkpoint is of scenario {self.data['scenario_source']} "
                f"(fingerprint {self.data['fingerprint']}), not of {scenario.source} "
                f"(fingerprint {scenario_fingerprint(scenario)}); resume with its own scenario"
            )

    def clock(self) -> MissionClock:
        """A mission clock that goes on from the checkpoint's sim time plus the wall time
        since it was written times the speedup (the vehicles kept flying meanwhile)."""
        speedup = float(self.options["speedup"])
        gap_wall_s = max(0.0, time.time() - float(self.data["saved_at_unix_s"]))
        since_start_wall_s = float(self.data["sim_time_s"]) / speedup + gap_wall_s
        return MissionClock(speedup, time.monotonic() - since_start_wall_s)

    def restore(self, mission: Checkpointed) -> None:
        """Put the checkpoint's search state into ``mission``, whose vehicles have answered:
        its particles (in the checkpoint's order), planner, sensor health, history, counters
        and the source fit's samples (read back from samples.csv). CheckpointError (one line)
        when a vehicle of the checkpoint is missing or the state does not fit."""
        m, d = mission, self.data
        by_sysid = {p.vehicle.sysid: p for p in m.particles}
        saved = d["particles"]
        missing = [s["sysid"] for s in saved if s["sysid"] not in by_sysid]
        if missing:
            raise CheckpointError(f"vehicle(s) {missing} of the checkpoint did not answer")
        try:
            m.particles = [by_sysid[x["sysid"]] for x in saved]
            for p, x in zip(m.particles, saved, strict=True):
                p.start_ned = tuple(float(v) for v in x["start_ned"])
                p.target = np.array(x["target_ned"], float).reshape(3)
                p.samples = int(x["samples"])
                p.best_iterations = int(x["best_iterations"])
                p.lost_at_s = [float(t) for t in x["lost_at_s"]]
                p.rejoined_at_s = [float(t) for t in x["rejoined_at_s"]]
            m.record.swarm = m.search.make_planner(len(saved))
            m.record.swarm.load_state(d["planner"]["state"])
            if d["sensor_health"] is not None:
                sysids = [p.vehicle.sysid for p in m.particles]
                m.record.health = m.search.make_sensor_health(sysids)
                m.record.health.load_state(d["sensor_health"])
            m.record.sensor_faults = {int(k): v for k, v in d["sensor_faults"].items()}
            m.record.iteration = int(d["iteration"])
            m.record.history = [float(x) for x in d["history"]]
            m.targets.min_separation_m = float(d["min_separation_m"])
            m.record.fit_excluded_rows = [[int(a), int(b)] for a, b in d["fit_excluded_rows"]]
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{self.path}: damaged checkpoint: {exc}") from None
        m.record.all_samples, rows = read_samples(m.out_dir / "samples.csv", self.samples_bytes,
                                           m.record.fit_excluded_rows)  # fmt: skip
        if m.samples_writer is not None:
            m.samples_writer.rows = rows  # row numbers go on from the file's
        m.record.resumed_from = self.iteration


def load_checkpoint(out_dir: Path) -> Checkpoint:
    """Read ``out_dir``/checkpoint.json; CheckpointError (one line) when it is not there,
    not JSON, not a plumefleet checkpoint of this version, or lacks a field."""
    path = out_dir / CHECKPOINT_NAME
    try:
        text = path.read_text("utf-8")
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read the checkpoint: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise CheckpointError(f"{path}: corrupt checkpoint: not text") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}: corrupt checkpoint: not JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a plumefleet checkpoint")
    if data.get("finished"):
        raise CheckpointError(f"{path}: its search ended at iteration {data.get('iteration')}; "
                              "there is nothing to resume")  # fmt: skip
    if data.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {data.get('version')!r}, "
                              f"this plumefleet reads {VERSION}")  # fmt: skip
    try:
        scenario = parse_scenario(data["scenario"], str(data["scenario_source"]))
        checkpoint = Checkpoint(
            path=path,
            scenario=scenario,
            vehicle_urls=[str(u) for u in data["vehicle_urls"]],
            options={k: data[k] for k in RUN_OPTIONS},
            iteration=int(data["iteration"]),
            data=data,
        )
        missing = [k for k in _REQUIRED if k not in data]
        if missing:
            raise KeyError(", ".join(missing))
    except ScenarioError as exc:
        raise CheckpointError(f"{path}: damaged checkpoint: its scenario: {exc}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: damaged checkpoint: missing or bad {exc}") from None
    checkpoint.check_scenario(scenario)  # edited by hand: the fingerprint no longer fits
    return checkpoint


def read_samples(
    path: Path, size: int, excluded_rows: list[list[int]]
) -> tuple[list[tuple[int, GasSample]], int]:
    """samples.csv's first ``size`` bytes as (sysid, sample) pairs, and how many data rows
    they hold; the pairs leave out the data rows
    (0-based, header not counted) in the ``[first, end)`` ranges of ``excluded_rows`` (those a
    faulty sensor took). CheckpointError when the file is shorter than ``size`` or a row is
    not t, sysid, n, e, d, concentration."""
    try:
        with path.open("rb") as f:
            head = f.read(size)
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read: {exc.strerror}") from None
    if len(head) < size:
        raise CheckpointError(f"{path}: {len(head)} bytes, the checkpoint knows {size}")
    rows = list(csv.reader(io.StringIO(head.decode("utf-8", "replace"))))[1:]
    keep = np.ones(len(rows), bool)
    for first, end in excluded_rows:
        keep[first:end] = False
    out = []
    try:
        for row, kept in zip(rows, keep, strict=True):
            if kept:
                t, sysid, n, e, d, c = row
                out.append((int(sysid), GasSample(float(t), (float(n), float(e), float(d)),
                                                  float(c))))  # fmt: skip
    except ValueError as exc:
        raise CheckpointError(f"{path}: bad row: {exc}") from None
    return out, len(rows)
