"""``plumefleet replay LOG [--to FILE.rrd]``: the sub-command's parser and handler.

Exit codes: 0 the recording is written (its path on stdout, the report on stderr); 2 a log
that cannot be replayed or an output that cannot be written (one line on stderr).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from protocol.cli_args import fail

__all__ = ["add_replay_parser"]


def add_replay_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``replay`` to the sub-commands ``sub``."""
    p = sub.add_parser(
        "replay",
        help="draw a flight log (tlog or PX4 ULog) as a run's Rerun view, in an .rrd file",
        description="Turn a tlog (a run's flight.tlog or logs/vehicle-N.tlog, MAVProxy's or "
        "QGroundControl's of an ArduPilot or PX4 flight) or a PX4 ULog into the Rerun view a "
        "live run gives, on the log's time line (timeline log_time, beside sim_time); the "
        "format is told by the file's content.",
    )
    p.add_argument("log", type=Path, metavar="LOG", help="the tlog or ULog file")
    p.add_argument(
        "--to",
        type=Path,
        default=None,
        metavar="FILE.rrd",
        help="the recording to write (default: LOG with suffix .rrd, beside it)",
    )
    p.add_argument(
        "--gas-name",
        default="PLUME",
        metavar="NAME",
        help="the NAMED_VALUE_FLOAT name of a tlog's gas readings (default PLUME)",
    )
    p.set_defaults(func=_run_replay)


def _run_replay(args: argparse.Namespace) -> int:
    """Replay ``args.log`` into ``--to``; the exit code."""
    import sys

    from gcs.replay.log_source import ReplayError
    from gcs.replay.replay import default_output, replay

    output = args.to or default_output(args.log)
    try:
        report = replay(args.log, output, args.gas_name)
    except ReplayError as exc:
        return fail("replay", " ".join(str(exc).split()))
    for line in report.lines():
        print(line, file=sys.stderr)
    print(output)
    return 0
