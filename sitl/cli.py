"""``plumefleet sitl`` (and ``python -m sitl``): one simulated vehicle."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from protocol.bus import DEFAULT_ENDPOINT, check_fleet_name
from protocol.cli_args import OneLineArgumentParser, bounded_int, fail, positive_float, vec3

__all__ = ["add_sitl_parser", "main"]


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--sysid", type=bounded_int(1, 254), required=True, help="MAVLink system id, 1..254"
    )
    p.add_argument(
        "--mavlink",
        metavar="URL",
        help="udpin:127.0.0.1:PORT (default, PORT = 14540 + sysid), udpout:HOST:PORT, "
        "tcpin:HOST:PORT (a TCP server, as ArduCopter SITL's 5760) or serial:DEVICE:BAUD",
    )
    p.add_argument("--scenario", default="paper", metavar="FILE|paper")
    p.add_argument(
        "--spawn",
        type=vec3,
        default=None,
        metavar="N,E,D",
        help="boot position, NED m (default: on the ground at the origin)",
    )
    p.add_argument(
        "--speedup",
        type=positive_float,
        default=1.0,
        metavar="K",
        help="sim seconds per wall second",
    )
    p.add_argument(
        "--params",
        type=Path,
        default=None,
        metavar="FILE",
        help="parameter file (default plumefleet-sitl-SYSID.json here)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise and gusts")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key (32 bytes)")
    p.add_argument(
        "--tlog",
        type=Path,
        default=None,
        metavar="FILE",
        help="truth log: every frame sent and received and the true state at 25 Hz of sim "
        "time, in MAVProxy's tlog layout (its directory is made)",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="step only when the ground station's lockstep clock grants it (over zenoh, "
        "see --zenoh; --speedup is then the clock's business)",
    )
    p.add_argument(
        "--zenoh",
        default=DEFAULT_ENDPOINT,
        metavar="tcp/HOST:PORT|CONFIG.json5",
        help=f"with --lockstep: the ground station's bus endpoint (default {DEFAULT_ENDPOINT}; "
        "joined as a zenoh peer that talks only to it) or a zenoh config file",
    )
    p.add_argument(
        "--fleet",
        type=_fleet_name,
        default="default",
        metavar="NAME",
        help="with --lockstep: the bus's key prefix is plumefleet/NAME/ (default: default)",
    )
    stock = p.add_mutually_exclusive_group()
    stock.add_argument(
        "--stock-arducopter",
        action="store_true",
        help="behave like stock ArduCopter SITL: no PLUME gas sensor (NAMED_VALUE_FLOAT is "
        "'No ap_message for mavlink id (251)'), 'Arm: Need Position Estimate' for the first "
        "25 sim s, no streams until asked, EKF origin at the spawn point",
    )
    stock.add_argument(
        "--stock-px4",
        action="store_true",
        help="behave like stock PX4 SITL: autopilot PX4 in the heartbeat, PX4's modes "
        "(AUTO.LOITER at boot, OFFBOARD only under a setpoint stream, AUTO.TAKEOFF to an "
        "altitude above mean sea level), PX4's parameters (bytewise) and failsafes, no PLUME "
        "gas sensor, EKF origin at the spawn point",
    )
    p.set_defaults(func=run)


def _fleet_name(text: str) -> str:
    try:
        return check_fleet_name(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_sitl_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``sitl``."""
    p = sub.add_parser(
        "sitl",
        help="one simulated vehicle speaking MAVLink 2 over UDP, TCP or serial",
        description="One simulated quadrotor that flies like an ArduCopter in "
        "GUIDED mode (or, with --stock-px4, like PX4 in OFFBOARD) over MAVLink 2.",
    )
    configure(p)


def run(args: argparse.Namespace) -> int:
    """Open the link first, then import and build the vehicle: a ground station already
    heart-beating this port is queued in the socket meanwhile, so the vehicle's first
    HEARTBEAT (at boot) already goes to it rather than a heartbeat period later."""
    from protocol.mavlink import load_signing_key
    from sitl.link import LinkError, open_link

    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(name)s %(message)s", stream=sys.stderr
    )
    url = args.mavlink or f"udpin:127.0.0.1:{14540 + args.sysid}"
    try:
        key = load_signing_key(args.signing_key) if args.signing_key else None
        link = open_link(url, args.sysid, key)
    except (LinkError, ValueError) as exc:
        return fail("sitl", exc)
    from protocol.scenario import ScenarioError, load_scenario
    from sitl.profile import DEFAULT, STOCK_ARDUCOPTER, STOCK_PX4
    from sitl.vehicle import Vehicle

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        link.close()
        return fail("sitl", exc)
    spawn = args.spawn or (0.0, 0.0, 0.0)
    if spawn[2] > 0.0:
        link.close()
        return fail("sitl", "--spawn must not be below the ground (D <= 0)")
    truth_log = None
    if args.tlog is not None:
        from protocol.tlog import TlogError
        from sitl.truth_log import TruthLog

        try:
            truth_log = TruthLog(args.tlog, args.sysid)
        except TlogError as exc:
            link.close()
            return fail("sitl", exc)
    params = args.params or Path(f"plumefleet-sitl-{args.sysid}.json")
    profile = DEFAULT
    if args.stock_arducopter or args.stock_px4:
        profile = STOCK_ARDUCOPTER if args.stock_arducopter else STOCK_PX4
    vehicle = Vehicle(args.sysid, link, scenario, spawn, params, args.speedup, args.seed, key,
                      profile, truth_log)  # fmt: skip
    clock = None
    if args.lockstep:
        from sitl.lockstep import LockstepClient, LockstepError

        try:
            clock = LockstepClient(args.zenoh, args.fleet, args.sysid)
        except LockstepError as exc:
            link.close()
            if truth_log is not None:
                truth_log.close()
            return fail("sitl", exc)
    vehicle.run(clock)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = OneLineArgumentParser(prog="python -m sitl")
    configure(parser)
    args = parser.parse_args(argv)
    return int(args.func(args))
