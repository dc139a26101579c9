"""Every planner on the same scenarios, noises and seeds: how often, how fast, how close.

A thin use of ``plumefleet sweep`` (plumefleet/sweep/): the grid of every planner on six
scenarios x three noises x 10 seeds runs on the fleet model (plumefleet/sweep/fleet_model.py:
the mission's own planner, guard, stopping rule and source fit over first-order kinematic
drones, NOT the sitl vehicles) on a local Dask cluster, a row per run in the sweep's table;
the docs' table and plot are made from that table.

Cases: the thesis' plume (paper), a moved 3D source (scenarios/elsewhere-3d.toml), the
unsteady filament plume (the built-in ``unsteady``) and the three that change during the
flight (``two-sources``, ``strength-change``, ``wind-turn``), each with relative noise 0,
1 % and 5 %, 10 seeds (planner seeds and sensor noise; the scenarios' own start positions, as
``plumefleet run --seed``; for the unsteady plume also the plume's ``[plume] seed``, so each
seed is another realisation of the meandering wind). Per planner and case: success rate
(the planner's estimate of the maximum within 1 m of the true maximum at the end), median
samples and sim time until that estimate came within 0.5 m and stayed, median final error
of the global best (best reading) and of the source fit's maximum, the smallest separation.

``--check-real N``: also N real ``plumefleet run`` missions per planner (paper scenario, no
noise: the sweep's ``mission`` kind), beside the model's figure for the same seeds.
``--first-seed S`` flies seeds S..S+9 instead (a second, disjoint set: a method tuned to
seeds 0-9 shows there); ``--planners`` and ``--scenarios`` fly a part; ``--table FILE``
keeps the sweep's table (default: a temporary one); ``--from-table FILE`` runs nothing and
makes the figures from a table a sweep wrote. Unless ``--no-write`` or another first seed:
writes the table into docs/planners.md between the markers (rows of cases this run did not
fly are kept) and docs/planners.png (error against sim time; only from a run of every case
and planner). Prints one JSON object (per cell also each seed's final error of the estimate).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs.planners import PLANNERS  # noqa: E402
from gcs.progress import Progress  # noqa: E402
from plumefleet.sweep.grid import build_grid  # noqa: E402
from plumefleet.sweep.runner import dask_client, run_sweep  # noqa: E402
from plumefleet.sweep.table import SweepTable, latest_rows, read_table  # noqa: E402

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
    "two sources": "two-sources",  # the plumes that change during the flight
    "strength change": "strength-change",
    "wind turn": "wind-turn",
}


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


def _sweep(args: argparse.Namespace, planners: list[str], scenarios: list[str],
           table_path: Path) -> list[dict]:  # fmt: skip
    """Run the grid (and the real missions of ``--check-real``) into the table at
    ``table_path``; its rows."""
    specs = [(label, SCENARIOS[label]) for label in scenarios]
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    cases = build_grid(specs, list(NOISES), planners, seeds)
    if args.check_real:
        cases += build_grid([("paper", "paper")], [0.0], planners,
                            list(range(args.check_real)), kind="mission")  # fmt: skip
    table = SweepTable(table_path, resume=table_path.exists())
    progress = Progress("runs", len(cases), "run", command="planners")
    try:
        with dask_client(None, args.workers) as client:
            run_sweep(cases, client, table, progress)
    finally:
        progress.close()
        table.close()
    return latest_rows(read_table(table_path))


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
    parser.add_argument("--table", type=Path, default=None, help="keep the sweep's table here")
    parser.add_argument("--from-table", type=Path, default=None, help="run nothing: use this")
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args()
    planners = args.planners.split(",")
    scenarios = args.scenarios.split(",")
    unknown = set(scenarios) - set(SCENARIOS)
    if unknown:
        parser.error(f"unknown scenario {sorted(unknown)[0]!r} (known: {', '.join(SCENARIOS)})")
    if args.from_table is not None:
        rows = latest_rows(read_table(args.from_table))
    else:
        with tempfile.TemporaryDirectory() as tmp:
            rows = _sweep(args, planners, scenarios, args.table or Path(tmp) / "planners.csv")
    ok = [r for r in rows if r["status"] == "ok"]
    results: dict[tuple[str, float, str], list[dict]] = {}
    for r in ok:
        if r["kind"] == "model" and r["scenario"] in scenarios and r["planner"] in planners:
            results.setdefault((r["scenario"], r["noise"], r["planner"]), []).append(r)
    order = sorted(results, key=lambda k: (list(SCENARIOS).index(k[0]), k[1],
                                           list(PLANNERS).index(k[2])))  # fmt: skip
    cells = {k: summarise(results[k]) for k in order}
    out = {
        "fleet_model": "first-order kinematics (plumefleet/sweep/fleet_model.py)",
        "runs": len(rows),
        "failed": [
            {k: r[k] for k in ("scenario", "noise", "planner", "seed", "kind", "reason")}
            for r in rows
            if r["status"] != "ok"
        ],
        "cells": {f"{k[0]} | {k[1]} | {k[2]}": v for k, v in cells.items()},
    }
    real = [r for r in ok if r["kind"] == "mission"]
    if real:
        keys = ("seed", "converged", "estimate_error_m", "gbest_error_m", "iterations",
                "samples", "min_separation_m")  # fmt: skip
        out["real_check"] = {}
        for planner in planners:
            mine = sorted((r for r in real if r["planner"] == planner), key=lambda r: r["seed"])
            model = sorted(results.get(("paper", 0.0, planner), []), key=lambda r: r["seed"])
            out["real_check"][planner] = {
                "real": [{k: r[k] for k in keys} for r in mine],
                "model": [{k: r[k] for k in keys} for r in model[: len(mine)]],
            }
    if not args.no_write and args.first_seed == 0:
        write_table(table(cells))
        if len(order) == len(SCENARIOS) * len(NOISES) * len(PLANNERS):  # every case
            plot(results, ROOT / RUN_ALL_PLOT)
    print(json.dumps(out, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
