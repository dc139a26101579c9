"""``plumefleet sweep``: the sub-command's parser and handler.

Exit codes: 0 every case ran (the table's path on stdout, a line per cell on stderr); 1 some
cases failed (their rows say why); 2 a bad option, scenario, table or scheduler (one line on
stderr, nothing run).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections import defaultdict
from pathlib import Path

from protocol.cli_args import bounded_int, fail
from protocol.scenario import PLANNER_NAMES

__all__ = ["add_sweep_parser"]

FOUND_M = 1.0  # a case "found" the source: its estimate ended within this of the maximum


def add_sweep_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``sweep`` to the sub-commands ``sub``."""
    p = sub.add_parser(
        "sweep",
        help="run a grid of searches (scenarios x planners x seeds x noise) on Dask",
        description="Fly every case of a grid (scenarios x noises x planners x seeds) on the "
        "fast fleet model or as real lockstep missions, on Dask distributed (local worker "
        "processes, or --scheduler); a CSV row per case as it ends.",
    )
    p.add_argument("--scenarios", default="paper,unsteady", metavar="LIST",
                   help="built-in names or TOML files, comma-separated; LABEL=FILE names a "
                   "file's rows (default paper,unsteady)")  # fmt: skip
    p.add_argument("--planners", default=",".join(PLANNER_NAMES), metavar="LIST",
                   help=f"comma-separated (default {','.join(PLANNER_NAMES)})")  # fmt: skip
    p.add_argument("--seeds", default="0-9", metavar="LIST",
                   help="seeds and ranges, e.g. 0-9 or 10-19,42 (default 0-9)")  # fmt: skip
    p.add_argument("--noises", default="0,0.01,0.05", metavar="LIST",
                   help="the sensor's relative noise, fractions (default 0,0.01,0.05)")  # fmt: skip
    p.add_argument("--kind", choices=["model", "mission"], default="model",
                   help="model: the fleet model in process (fast); mission: real plumefleet "
                   "run missions, six sitl processes and the GCS in lockstep")  # fmt: skip
    p.add_argument("--workers", type=bounded_int(1, 256), default=None, metavar="N",
                   help="local worker processes (default: one per CPU)")  # fmt: skip
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a Dask scheduler to run on, e.g. tcp://HOST:8786 (its workers need "
                   "plumefleet installed); default: a local cluster on 127.0.0.1")  # fmt: skip
    p.add_argument("--out", type=Path, default=Path("sweep.csv"), metavar="FILE.csv",
                   help="the table: a row per case as it ends (default ./sweep.csv)")  # fmt: skip
    p.add_argument("--parquet", type=Path, default=None, metavar="FILE",
                   help="also write the whole table as Parquet at the end")  # fmt: skip
    p.add_argument("--resume", action="store_true",
                   help="go on with the table at --out: its ok cases do not run again")  # fmt: skip
    p.set_defaults(func=_run_sweep)


def _run_sweep(args: argparse.Namespace) -> int:
    """Run the grid ``args`` names; the exit code."""
    from gcs.progress import Progress
    from plumefleet.sweep.grid import (
        SweepError,
        build_grid,
        parse_noises,
        parse_planners,
        parse_scenarios,
        parse_seeds,
    )
    from plumefleet.sweep.runner import dask_client, run_sweep
    from plumefleet.sweep.table import SweepTable, latest_rows, read_table, write_parquet

    if args.scheduler is not None and args.workers is not None:
        return fail("sweep", "--workers is for the local cluster; a --scheduler has its own")
    try:
        cases = build_grid(parse_scenarios(args.scenarios), parse_noises(args.noises),
                           parse_planners(args.planners), parse_seeds(args.seeds),
                           args.kind)  # fmt: skip
        table = SweepTable(args.out, args.resume)
    except SweepError as exc:
        return fail("sweep", exc)
    workers = args.workers or os.cpu_count() or 1
    where = args.scheduler or f"a local cluster of {workers} worker process(es) on 127.0.0.1"
    print(f"-- sweep: {len(cases)} {args.kind} case(s) on {where}; table {args.out}"
          + (" (resumed)" if args.resume else ""),
          file=sys.stderr)  # fmt: skip
    progress = Progress("cases", len(cases), "case", command="sweep")
    try:
        with dask_client(args.scheduler, workers) as client:
            counts = run_sweep(cases, client, table, progress)
    except SweepError as exc:
        return fail("sweep", exc)
    finally:
        progress.close()
        table.close()
    rows = latest_rows(read_table(args.out))
    for line in _cell_lines(rows, {c.key for c in cases}):
        print(f"-- {line}", file=sys.stderr)
    print(f"-- sweep: {counts.ok} ok, {counts.failed} failed, {counts.skipped} done before",
          file=sys.stderr)  # fmt: skip
    if args.parquet is not None:
        try:
            write_parquet(rows, args.parquet)
        except SweepError as exc:
            return fail("sweep", exc)
    print(args.out)
    return 1 if counts.failed else 0


def _cell_lines(rows: list[dict], keys: set[tuple]) -> list[str]:
    """A line per (scenario, noise, planner) of this grid: how many of its cases found the
    maximum (within FOUND_M), of those that ran."""
    cells: dict[tuple, list[dict]] = defaultdict(list)
    for row in rows:
        key = (row["scenario"], row["noise"], row["planner"], row["seed"], row["kind"])
        if key in keys:
            cells[key[:3]].append(row)
    lines = []
    for (scenario, noise, planner), runs in cells.items():
        ok = [r for r in runs if r["status"] == "ok"]
        found = sum(r["estimate_error_m"] is not None and r["estimate_error_m"] <= FOUND_M
                    for r in ok)  # fmt: skip
        failed = len(runs) - len(ok)
        lines.append(f"{scenario}, noise {noise:.0%}, {planner}: found {found}/{len(ok)}"
                     + (f" ({failed} failed)" if failed else ""))  # fmt: skip
    return lines
