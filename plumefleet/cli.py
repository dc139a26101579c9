"""The ``plumefleet`` command: one entry point, one sub-command per job.

The ground station's sub-commands come from gcs/cli.py (run, gcs, scenario, view, router,
screenshot, separation), the vehicle's from sitl/ (sitl, simulate, plume), ``sweep`` from
plumefleet/sweep/ (it runs both sides); each imports its
implementation only when run, so ``plumefleet --help`` is fast. Exit codes: see gcs/cli.py.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from gcs.cli import add_commands
from plumefleet.sweep.cli import add_sweep_parser
from protocol.cli_args import OneLineArgumentParser, run_command
from sitl.cli import add_sitl_parser
from sitl.tools_cli import add_plume_parser, add_simulate_parser

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The whole command line."""
    parser = OneLineArgumentParser(
        prog="plumefleet",
        description="A simulated quadrotor fleet that finds the source of an air-pollution "
        "plume over MAVLink.",
    )
    sub = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=OneLineArgumentParser
    )
    add_commands(sub, vehicle_commands=_add_vehicle_commands)
    add_sweep_parser(sub)  # it flies both sides (the fleet model, real missions)
    return parser


def _add_vehicle_commands(sub: argparse._SubParsersAction) -> None:
    """sitl/'s sub-commands: one vehicle, one offline flight, the plume's value."""
    add_sitl_parser(sub)
    add_simulate_parser(sub)
    add_plume_parser(sub)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the process exit code."""
    return run_command(build_parser().parse_args(argv))
