"""Every planner on the same scenarios, noises and seeds: how often, how fast, how close.

Fleet model (in process, NOT the sitl vehicles): each drone flies toward its guarded target
as first-order kinematics with the vehicles' limits (velocity ``Kp/Kd`` times the position
error, as the PD loop of Table 4.2 settles to, capped at 5 m/s horizontally, 5 m/s up and
3 m/s down, acceleration capped at g tan 30 deg horizontally and 4 m/s^2 vertically),
integrated at 20 Hz. The mission's own code does the rest: the planner
(:func:`gcs.planners.make_planner`) once per ``[pso] period_s`` from the same
:class:`~gcs.planners.Observation` the mission builds, the separation guard
(:class:`gcs.flight.separation.SeparationGuard`, with the planner's leader) at
``[mission] guard_rate_hz``, the stopping rule (:mod:`gcs.planners.stopping`) and the source
fit (:func:`gcs.search.source_fit.fit_source`, with the scenario's ``[estimate]``, on the
plume's steady equivalent, as the mission fits). Readings at ``[sensor] rate_hz`` from the
vehicles' own sensor model (:class:`sitl.environment.GasSensor`: the plume at the drone's
position and sim time, the sensor's lag, noise and threshold).

Cases: the thesis' plume (paper), a moved 3D source (scenarios/elsewhere-3d.toml) and the
unsteady filament plume (the built-in ``unsteady``), each with relative noise 0, 1 % and 5 %,
10 seeds (planner seeds and sensor noise; the scenarios' own start positions, as
``plumefleet run --seed``; for the unsteady plume also the plume's ``[plume] seed``, so each
seed is another realisation of the meandering wind). Per planner and case: success rate
(the planner's estimate of the maximum within 1 m of the true maximum at the end), median
samples and sim time until that estimate came within 0.5 m and stayed, median final error
of the global best (best reading) and of the source fit's maximum, the smallest separation.

``--check-real N``: also N real ``plumefleet run`` missions per planner (paper scenario),
beside the model's figure for the same seeds. ``--first-seed S`` flies seeds S..S+9 instead
(a second, disjoint set: a method tuned to seeds 0-9 shows there); ``--planners`` and
``--scenarios`` fly a part. Unless ``--no-write`` or another first seed: writes the table
into docs/planners.md between the markers (rows of cases this run did not fly are kept)
and docs/planners.png (error against sim time; only from a run of every case and planner).
Prints one JSON object (per cell also each seed's final error of the estimate).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing
import re
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs.flight.separation import SeparationGuard  # noqa: E402
from gcs.planners import PLANNERS, Observation, make_planner  # noqa: E402
from gcs.planners.stopping import search_converged  # noqa: E402
from gcs.search.source_fit import average_by_location, fit_source  # noqa: E402
from gcs.search.starts import start_positions  # noqa: E402
from protocol.plume import plume_from_section  # noqa: E402
from protocol.scenario import Scenario, load_scenario  # noqa: E402
from sitl.environment import GasSensor  # noqa: E402

DT = 0.05  # s, fleet model step
GAIN = 2.0  # Kp / Kd, 1/s: the PD loop's speed per metre of error
SPEED_XY, SPEED_UP, SPEED_DOWN = 5.0, 5.0, 3.0  # m/s
ACCEL_XY, ACCEL_Z = 9.81 * math.tan(math.radians(30.0)), 4.0  # m/s^2
NOISES = (0.0, 0.01, 0.05)
SEEDS = range(10)
RUN_ALL_ARGS = ["--check-real", "2"]  # benchmarks/run_all.py: the real missions too
# benchmarks/run_all.py: RESULTS.md's figures, (label, path into the JSON)
HEADLINE = [
    ("paper, no noise, samples to 0.5 m: pso-gc", "cells.paper | 0.0 | pso-gc.close_samples"),
    ("paper, no noise, samples to 0.5 m: gradient", "cells.paper | 0.0 | gradient.close_samples"),
    ("paper, no noise, samples to 0.5 m: infotaxis", "cells.paper | 0.0 | infotaxis.close_samples"),
    ("paper, 1 % noise, runs that found it (of 10): pso-gc", "cells.paper | 0.01 | pso-gc.success"),
    (
        "paper, 1 % noise, runs that found it (of 10): gradient",
        "cells.paper | 0.01 | gradient.success",
    ),
    (
        "paper, 1 % noise, final error, m: gradient",
        "cells.paper | 0.01 | gradient.estimate_error_m",
    ),
    (
        "moved 3D, no noise, runs that found it (of 10): pso-gc",
        "cells.moved 3D | 0.0 | pso-gc.success",
    ),
    (
        "moved 3D, no noise, runs that found it (of 10): gradient",
        "cells.moved 3D | 0.0 | gradient.success",
    ),
    (
        "unsteady, 1 % noise, runs that found it (of 10): pso-gc",
        "cells.unsteady | 0.01 | pso-gc.success",
    ),
    (
        "unsteady, 1 % noise, runs that found it (of 10): gradient",
        "cells.unsteady | 0.01 | gradient.success",
    ),
    (
        "unsteady, 1 % noise, runs that found it (of 10): infotaxis",
        "cells.unsteady | 0.01 | infotaxis.success",
    ),
    (
        "real mission, pso-gc, seed 0: error of the estimate, m",
        "real_check.pso-gc.real.0.estimate_error_m",
    ),
]
RUN_ALL_PLOT = "docs/planners.png"  # the plot it writes (benchmarks/run_all.py shows it)
FOUND_M, CLOSE_M = 1.0, 0.5
TABLE_PAGE = "docs/planners.md"  # its table lies between these markers there
MARKERS = ("<!-- planners-benchmark:start -->", "<!-- planners-benchmark:end -->")
SCENARIOS = {
    "paper": "paper",
    "moved 3D": str(ROOT / "scenarios/elsewhere-3d.toml"),
    "unsteady": "unsteady",
}


class KinematicFleet:
    """N drones as first-order kinematics with speed and acceleration limits (NED m, m/s)."""

    def __init__(self, positions: np.ndarray) -> None:
        self.pos = np.array(positions, float)
        self.vel = np.zeros_like(self.pos)

    def advance(self, targets: np.ndarray, dt: float) -> None:
        want = GAIN * (targets - self.pos)
        xy = np.linalg.norm(want[:, :2], axis=1, keepdims=True)
        want[:, :2] *= np.minimum(1.0, SPEED_XY / np.maximum(xy, 1e-12))
        want[:, 2] = np.clip(want[:, 2], -SPEED_UP, SPEED_DOWN)
        dv = want - self.vel
        dxy = np.linalg.norm(dv[:, :2], axis=1, keepdims=True)
        dv[:, :2] *= np.minimum(1.0, ACCEL_XY * dt / np.maximum(dxy, 1e-12))
        dv[:, 2] = np.clip(dv[:, 2], -ACCEL_Z * dt, ACCEL_Z * dt)
        self.vel += dv
        self.pos += self.vel * dt


def fly(scenario: Scenario, planner: str, seed: int) -> dict:
    """One search on the fleet model; the figures of one table cell's run."""
    s = scenario
    if s.plume.model == "filament":  # another realisation of the meander per seed
        s = dataclasses.replace(s, plume=dataclasses.replace(s.plume, seed=seed))
    n = len(s.fleet.start_ned)
    plume = plume_from_section(s.plume)
    truth = np.array(plume.true_maximum(s.search.min_ned, s.search.max_ned)[0])
    sensors = [
        GasSensor(
            plume,
            s.sensor.noise_rel,
            s.sensor.noise_abs,
            seed=1000 * seed + i,
            response_s=s.sensor.response_s,
            threshold=s.sensor.threshold,
        )
        for i in range(n)
    ]
    fleet = KinematicFleet(np.array(start_positions(s, n, seed)))
    plan = make_planner(planner, s, n, s.pso.seed + seed)
    guard = SeparationGuard(s.mission.separation_m, s.search.min_ned, s.search.max_ned)
    active = np.ones(n, bool)
    targets = fleet.pos.copy()
    leader = None
    t, last_pos = 0.0, fleet.pos.copy()
    steps = round(s.pso.period_s / DT)
    guard_every = max(1, round(1.0 / (s.mission.guard_rate_hz * DT)))
    sample_every = max(1, round(1.0 / (s.sensor.rate_hz * DT)))
    all_pts, all_vals, history, trace = [], [], [], []
    min_sep, samples, converged = math.inf, 0, False
    safe = targets
    for _ in range(s.pso.max_iterations):
        pts, vals, drones = [], [], []
        for k in range(steps):
            if k % guard_every == 0:
                safe, _ = guard.apply(targets, fleet.pos, leader)
            fleet.advance(safe, DT)
            t += DT
            gaps = np.linalg.norm(fleet.pos[:, None] - fleet.pos[None], axis=2)
            min_sep = min(min_sep, float(gaps[np.triu_indices(n, 1)].min()))
            if (k + 1) % sample_every == 0:
                pts.append(fleet.pos.copy())
                vals.append(
                    np.array([g.read(*p, t) for g, p in zip(sensors, fleet.pos, strict=True)])
                )
                drones.append(np.arange(n))
        pts_a, vals_a, drones_a = np.concatenate(pts), np.concatenate(vals), np.concatenate(drones)
        samples += vals_a.size
        all_pts.append(pts_a)
        all_vals.append(vals_a)
        best = np.full(n, -np.inf)
        best_pos = fleet.pos.copy()
        for i in range(n):
            mine = drones_a == i
            j = int(np.argmax(vals_a[mine]))
            best[i], best_pos[i] = vals_a[mine][j], pts_a[mine][j]
        obs = Observation(
            t,
            fleet.pos.copy(),
            fleet.pos - last_pos,
            best,
            best_pos,
            active,
            pts_a,
            vals_a,
            drones_a,
        )
        last_pos = fleet.pos.copy()
        targets = plan.step(obs)
        leader = plan.leader
        gbest_pos, gbest_val = plan.gbest
        estimate = plan.estimate
        history.append(gbest_val)
        err = float(np.linalg.norm(estimate - truth))
        trace.append((t, samples, err, float(np.linalg.norm(gbest_pos - truth))))
        spread = float(np.max(np.linalg.norm(fleet.pos - estimate, axis=1)))
        if search_converged(
            s.convergence, s.mission.separation_m, history, spread, n, plan.settled
        ):
            converged = True
            break
    close_t = close_samples = None
    for t_k, samples_k, err_k, _ in trace:
        if err_k > CLOSE_M:
            close_t = close_samples = None
        elif close_t is None:
            close_t, close_samples = t_k, samples_k
    prior = plume.steady_equivalent(s.search.min_ned, s.search.max_ned)
    fit_err = _fit_error(s, prior, np.concatenate(all_pts), np.concatenate(all_vals), truth)
    return {
        "converged": converged,
        "iterations": len(trace),
        "sim_time_s": t,
        "samples": samples,
        "estimate_error_m": trace[-1][2],
        "gbest_error_m": trace[-1][3],
        "fit_error_m": fit_err,
        "close_t_s": close_t,
        "close_samples": close_samples,
        "min_separation_m": min_sep,
        "trace": [(round(a, 2), round(c, 4)) for a, _, c, _ in trace],
    }


def _fit_error(s: Scenario, prior, pts: np.ndarray, vals: np.ndarray, truth: np.ndarray):
    """The source fit's maximum's distance from the truth (m), as the mission fits."""
    counts = None
    if s.estimate.average_cell_m > 0.0:
        pts, vals, counts = average_by_location(pts, vals, s.estimate.average_cell_m)
    try:
        est = fit_source(
            pts,
            vals,
            prior,
            s.search.min_ned,
            s.search.max_ned,
            unknown=s.estimate.unknown,
            noise_rel=s.sensor.noise_rel,
            noise_abs=s.sensor.noise_abs,
            counts=counts,
        )
    except (ValueError, np.linalg.LinAlgError):
        return None
    return float(np.linalg.norm(np.array(est.max_position_ned) - truth))


def cases() -> list[tuple[str, float, Scenario]]:
    """(scenario label, noise, scenario with that noise) for every case."""
    out = []
    for label, path in SCENARIOS.items():
        base = load_scenario(path)
        for noise in NOISES:
            sensor = dataclasses.replace(base.sensor, noise_rel=noise)
            out.append((label, noise, dataclasses.replace(base, sensor=sensor)))
    return out


def _job(args: tuple[str, float, str, int]) -> tuple[str, float, str, int, dict]:
    label, noise, planner, seed = args
    scenario = next(sc for lb, nz, sc in cases() if lb == label and nz == noise)
    return label, noise, planner, seed, {"seed": seed, **fly(scenario, planner, seed)}


def _median(xs: list) -> float | None:
    vals = [x for x in xs if x is not None]
    return float(np.median(vals)) if vals else None


def summarise(runs: list[dict]) -> dict:
    """One table cell from the runs of one planner on one case."""
    return {
        "success": sum(r["estimate_error_m"] <= FOUND_M for r in runs),
        "runs": len(runs),
        "close_samples": _median([r["close_samples"] for r in runs]),
        "close_t_s": _median([r["close_t_s"] for r in runs]),
        "reached_close": sum(r["close_t_s"] is not None for r in runs),
        "estimate_error_m": _median([r["estimate_error_m"] for r in runs]),
        "gbest_error_m": _median([r["gbest_error_m"] for r in runs]),
        "fit_error_m": _median([r["fit_error_m"] for r in runs]),
        "fit_success": sum(
            r["fit_error_m"] is not None and r["fit_error_m"] <= FOUND_M for r in runs
        ),
        "min_separation_m": min(r["min_separation_m"] for r in runs),
        "converged": sum(r["converged"] for r in runs),
        "estimate_error_by_seed_m": {
            r["seed"]: round(r["estimate_error_m"], 3)
            for r in sorted(runs, key=lambda r: r["seed"])
        },
    }


def _fmt(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def table(cells: dict[tuple[str, float, str], dict]) -> str:
    """The markdown table of every cell."""
    head = (
        "| scenario | noise | planner | found (1 m) | to 0.5 m: samples | sim s | "
        "final error: estimate | global best | fit | fit found | min separation |"
    )
    lines = [head, "| " + " | ".join(["---"] * 11) + " |"]
    for (label, noise, planner), c in cells.items():
        n = c["runs"]
        lines.append(
            f"| {label} | {noise:.0%} | {planner} | {c['success']}/{n} | "
            f"{_fmt(c['close_samples'], 0)} ({c['reached_close']}/{n}) | "
            f"{_fmt(c['close_t_s'], 0)} | "
            f"{_fmt(c['estimate_error_m'])} m | {_fmt(c['gbest_error_m'])} m | "
            f"{_fmt(c['fit_error_m'])} m | {c['fit_success']}/{n} | "
            f"{_fmt(c['min_separation_m'])} m |"
        )
    return "\n".join(lines)


def write_table(text: str) -> None:
    """Put the table ``text`` between the markers of TABLE_PAGE (they must exist). Rows of the
    table there whose (scenario, noise, planner) this run did not fly are kept, in place."""
    page = ROOT / TABLE_PAGE
    body = page.read_text("utf-8")
    start, end = MARKERS
    pattern = re.compile(re.escape(start) + "\n(.*?)\n?" + re.escape(end), re.S)
    found = pattern.search(body)
    if not found:
        raise SystemExit(f"{TABLE_PAGE} has no {start} ... {end} markers")
    head, rule, *rows = text.splitlines()
    new = {_row_key(r): r for r in rows}
    old = [r for r in found.group(1).splitlines()[2:] if r.startswith("| ")]
    merged = [new.pop(_row_key(r), r) for r in old] + list(new.values())
    table_text = "\n".join([head, rule, *merged])
    page.write_text(pattern.sub(lambda _: f"{start}\n{table_text}\n{end}", body), "utf-8")


def _row_key(row: str) -> tuple[str, ...]:
    """A table row's (scenario, noise, planner)."""
    return tuple(cell.strip() for cell in row.strip("|").split("|")[:3])


def plot(results: dict, path: Path) -> None:
    """Median error of each planner's estimate against sim time, per case (one panel each)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted({(lb, nz) for lb, nz, _ in results}, key=lambda k: (k[0], k[1]))
    cols = len(NOISES)
    rows = math.ceil(len(keys) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for ax, (label, noise) in zip(axes.flat, keys, strict=False):
        for planner in PLANNERS:
            runs = results.get((label, noise, planner))
            if not runs:
                continue
            grid = np.arange(0.0, max(r["trace"][-1][0] for r in runs) + 1.0, 1.0)
            curves = [np.interp(grid, *zip(*r["trace"], strict=True)) for r in runs]
            ax.semilogy(grid, np.maximum(np.median(curves, axis=0), 1e-3), label=planner)
        ax.axhline(CLOSE_M, color="grey", lw=0.6, ls=":")
        ax.set_title(f"{label}, noise {noise:.0%}", fontsize=9)
        ax.set_xlabel("sim time (s)", fontsize=8)
        ax.set_ylabel("median error of estimate (m)", fontsize=8)
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def real_runs(planner: str, seeds: range) -> list[dict]:
    """Full ``plumefleet run`` missions on the paper scenario (--rerun off): the six sitl
    processes and the GCS, ``--lockstep --speedup max`` over a loopback zenoh bus."""
    out = []
    for seed in tqdm(seeds, desc=f"{planner} missions", unit="mission"):
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [sys.executable, "-m", "gcs.cli", "run", "--planner", planner,
                   "--seed", str(seed), "--out", tmp, "--rerun", "off", "--lockstep",
                   "--speedup", "max", "--zenoh", f"tcp/127.0.0.1:{_free_tcp_port()}"]  # fmt: skip
            subprocess.run(cmd, cwd=ROOT, capture_output=True, timeout=1800)
            path = Path(tmp) / "summary.json"
            summary = json.loads(path.read_text()) if path.exists() else {}
        out.append({
            "seed": seed,
            "converged": summary.get("converged"),
            "failure": summary.get("failure", "no summary.json"),
            "estimate_error_m": summary.get("planner_estimate_error_m"),
            "gbest_error_m": summary.get("error_m"),
            "iterations": summary.get("iterations"),
            "samples": sum(v["samples"] for v in summary.get("vehicles", {}).values()),
            "min_separation_m": summary.get("min_separation_m"),
        })  # fmt: skip
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seeds", type=int, default=len(SEEDS))
    parser.add_argument(
        "--first-seed", type=int, default=0, help="seeds FIRST.. (a set disjoint from 0-9)"
    )
    parser.add_argument("--planners", default=",".join(PLANNERS))
    parser.add_argument("--scenarios", default=",".join(SCENARIOS), help="labels, comma-separated")
    parser.add_argument("--check-real", type=int, default=0, metavar="N")
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args()
    planners = args.planners.split(",")
    unknown = set(args.scenarios.split(",")) - set(SCENARIOS)
    if unknown:
        parser.error(f"unknown scenario {sorted(unknown)[0]!r} (known: {', '.join(SCENARIOS)})")
    jobs = [
        (lb, nz, pl, sd)
        for lb, nz, _ in cases()
        if lb in args.scenarios.split(",")
        for pl in planners
        for sd in range(args.first_seed, args.first_seed + args.seeds)
    ]
    results: dict[tuple[str, float, str], list[dict]] = {}
    with multiprocessing.Pool(args.workers) as pool:
        runs = tqdm(pool.imap_unordered(_job, jobs), total=len(jobs), desc="fleet-model runs",
                    unit="run")  # fmt: skip
        for label, noise, planner, _seed, r in runs:
            results.setdefault((label, noise, planner), []).append(r)
    order = {(lb, nz, pl): None for lb, nz, pl, _ in jobs}
    cells = {k: summarise(results[k]) for k in order}
    out = {
        "fleet_model": "first-order kinematics (benchmarks/planners.py)",
        "cells": {f"{k[0]} | {k[1]} | {k[2]}": v for k, v in cells.items()},
    }
    if args.check_real:
        out["real_check"] = {}
        for planner in planners:
            model = sorted(results[("paper", 0.0, planner)], key=lambda r: r["seed"])
            keys = ("seed", "converged", "estimate_error_m", "gbest_error_m", "iterations",
                    "samples", "min_separation_m")  # fmt: skip
            out["real_check"][planner] = {
                "real": real_runs(planner, range(args.check_real)),
                "model": [{k: r[k] for k in keys} for r in model[: args.check_real]],
            }
    if not args.no_write and args.first_seed == 0:  # the docs' table is of seeds 0..
        write_table(table(cells))
        if len(order) == len(cases()) * len(PLANNERS):  # the figure needs every case
            plot(results, ROOT / RUN_ALL_PLOT)
    for v in out["cells"].values():
        v.pop("trace", None)
    print(json.dumps(out, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
