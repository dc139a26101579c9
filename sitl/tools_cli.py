"""``plumefleet simulate`` and ``plumefleet plume``: one vehicle offline, and the field."""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

from protocol.cli_args import bounded_int, fail, finite_float, positive_float, vec3

__all__ = ["add_plume_parser", "add_simulate_parser"]


def add_simulate_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``simulate``."""
    p = sub.add_parser(
        "simulate",
        help="fly one vehicle offline to a target and write its trajectory",
        description="Fly one simulated quadrotor (full model, synergetic + PD control) from rest "
        "to a target, with optional disturbances; no networking.",
    )
    p.add_argument(
        "--target",
        type=vec3,
        required=True,
        metavar="N,E,D",
        help="target position, NED metres (altitude 20 m is D = -20)",
    )
    p.add_argument("--yaw", type=finite_float, default=0.0, metavar="RAD", help="target yaw")
    p.add_argument(
        "--duration", type=positive_float, required=True, metavar="S", help="sim seconds to fly"
    )
    p.add_argument(
        "--start",
        type=vec3,
        default=(0.0, 0.0, 0.0),
        metavar="N,E,D",
        help="start position (default: on the ground at the origin)",
    )
    p.add_argument(
        "--disturbance",
        action="append",
        default=[],
        metavar="SPEC",
        help="KIND:AXIS:key=value,...; kinds constant, square, gust; axes fn fe fd "
        "(N, NED) tx ty tz (N m, body); e.g. square:fd:amplitude=2,period=10,start=5",
    )
    p.add_argument(
        "--ki",
        type=finite_float,
        default=0.0,
        help="integral gain of the position loop (0: the thesis' pure PD)",
    )
    p.add_argument("--csv", type=Path, metavar="FILE", help="write every sample to a CSV file")
    p.add_argument(
        "--sample-every",
        type=positive_float,
        default=0.01,
        metavar="S",
        help="CSV sample period, s (default 0.01)",
    )
    p.add_argument(
        "--plot",
        type=Path,
        metavar="FILE.png",
        help="draw the thesis' Fig. 4.1/4.2-style plots (needs matplotlib)",
    )
    p.set_defaults(func=_run_simulate)


def _run_simulate(args: argparse.Namespace) -> int:
    from sitl.control import ControllerGains, Setpoint
    from sitl.environment import DisturbanceError, parse_disturbance
    from sitl.simulation import CSV_COLUMNS, Simulation

    try:
        disturbances = [parse_disturbance(s) for s in args.disturbance]
        gains = ControllerGains(ki=args.ki)
    except (DisturbanceError, ValueError) as exc:
        return fail("simulate", exc)
    if args.plot is not None:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            return fail("simulate", "--plot needs matplotlib (pip install 'plumefleet[plot]')")
    start = (*args.start, *(0.0,) * 9)
    sim = Simulation(gains=gains, disturbances=disturbances, initial_state=start)
    setpoint = Setpoint(position_ned=args.target, yaw_rad=args.yaw)
    rows: list[tuple[float, ...]] = []
    out = args.csv.open("w", newline="") if args.csv else None
    try:
        writer = csv.writer(out) if out else None
        if writer:
            writer.writerow(CSV_COLUMNS)
        for i, sample in enumerate(sim.run(setpoint, args.duration, args.sample_every)):
            row = sample.row()
            rows.append(row)
            if writer:
                writer.writerow(f"{v:.9g}" for v in row)
                if i % 100 == 0:
                    out.flush()  # type: ignore[union-attr]
    finally:
        if out:
            out.close()
    final = rows[-1]
    err = math.dist(final[1:4], args.target)
    yaw_err = abs((final[9] - args.yaw + math.pi) % (2 * math.pi) - math.pi)
    print(
        f"t={final[0]:.2f} s  position {final[1]:.3f},{final[2]:.3f},{final[3]:.3f}  "
        f"error {err:.4f} m  yaw error {yaw_err:.4f} rad"
    )
    if args.plot is not None:
        from sitl.plots import plot_flight

        plot_flight(rows, args.target, args.yaw, args.plot)
        print(f"plot written to {args.plot}")
    return 0


def add_plume_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``plume``."""
    p = sub.add_parser(
        "plume",
        help="print the plume's concentration at a point or over the search volume",
        description="Evaluate a scenario's plume: the Gaussian (3.6), or a filament plume's "
        "time average (at --time S: its field at that sim time).",
    )
    p.add_argument("--scenario", default="paper", metavar="FILE|paper")
    p.add_argument("--time", type=finite_float, metavar="S", help="sim time, s (unsteady plume)")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--at", type=vec3, metavar="N,E,D", help="one NED point, m")
    where.add_argument(
        "--grid",
        type=bounded_int(2, 1000),
        metavar="K",
        help="a K x K slice through the middle of the search volume "
        "(the search plane when the volume is flat), printed as CSV",
    )
    p.add_argument("--plot", type=Path, metavar="FILE.png", help="with --grid: draw the slice")
    p.set_defaults(func=_run_plume)


def _run_plume(args: argparse.Namespace) -> int:
    import numpy as np

    from protocol.plume import plume_from_section
    from protocol.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        return fail("plume", exc)
    plume = plume_from_section(scenario.plume)
    if args.time is not None and args.time < 0.0:
        return fail("plume", f"--time: must be >= 0 s, got {args.time}")

    def field(points):
        if args.time is None:
            return plume.mean_concentration(points)
        return plume.concentration_at(points, args.time)

    if args.at is not None:
        print(f"{float(field(np.array(args.at))):.9g}")
        return 0
    lo, hi = np.array(scenario.search.min_ned), np.array(scenario.search.max_ned)
    flat = int(np.argmin(hi - lo))
    axes = [i for i in range(3) if i != flat]
    a = np.linspace(lo[axes[0]], hi[axes[0]], args.grid)
    b = np.linspace(lo[axes[1]], hi[axes[1]], args.grid)
    pts = np.zeros((args.grid, args.grid, 3))
    pts[..., flat] = 0.5 * (lo[flat] + hi[flat])
    pts[..., axes[0]], pts[..., axes[1]] = np.meshgrid(a, b, indexing="ij")
    values = field(pts)
    writer = csv.writer(sys.stdout)
    writer.writerow(("n", "e", "d", "concentration"))
    for p_ned, c in zip(pts.reshape(-1, 3), values.reshape(-1), strict=True):
        writer.writerow((f"{p_ned[0]:.6g}", f"{p_ned[1]:.6g}", f"{p_ned[2]:.6g}", f"{c:.9g}"))
    if args.plot is not None:
        from sitl.plots import plot_plume_slice

        plot_plume_slice(pts, values, axes, args.plot)
    return 0
