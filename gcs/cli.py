"""The ground station's sub-commands of ``plumefleet`` (plumefleet/cli.py adds the vehicle's).

Sub-commands import their implementation only when run, so ``plumefleet --help`` is fast.
Exit codes of ``gcs`` and ``run``: 0 the mission converged; 1 it did not, or failed (also
on Ctrl-C and SIGTERM), with summary.json's ``failure`` saying why and one line
``plumefleet gcs: mission failed: REASON`` on stderr, or when summary.json could not be
written (one line ``plumefleet gcs: error: summary.json: ...``); 2 bad arguments or files,
also an ``--out`` that cannot be written (checked before anything starts). ``run`` flies
lockstep unless ``--free-running`` (``--lockstep`` is accepted and changes nothing); ``gcs``
flies free-running unless ``--lockstep``, and only free-running can ``--resume``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from gcs.replay.cli import add_replay_parser
from protocol.bus import DEFAULT_ENDPOINT
from protocol.cli_args import (
    EXIT_USAGE,
    OneLineArgumentParser,
    bounded_int,
    fail,
    finite_float,
    positive_float,
    run_command,
    speedup,
)
from protocol.scenario import BUILT_IN_SCENARIOS, PLANNER_NAMES, PlannerSection

__all__ = ["add_commands", "build_parser", "main"]


def _add_scenario_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "scenario",
        help="print a built-in scenario as TOML to copy and edit",
        description="Print a built-in scenario as TOML.",
    )
    p.add_argument("name", choices=BUILT_IN_SCENARIOS, help="the built-in scenario")
    p.set_defaults(func=_run_scenario)


def _run_scenario(args: argparse.Namespace) -> int:
    from importlib import resources

    text = resources.files("protocol").joinpath(f"scenarios/{args.name}.toml").read_text("utf-8")
    sys.stdout.write(text)
    return 0


def _mission_options(p: argparse.ArgumentParser, command: str) -> None:
    """The options ``gcs`` and ``run`` share (DESIGN.md "Command line"); ``run`` flies
    lockstep unless ``--free-running``, ``gcs`` free-running unless ``--lockstep``."""
    p.add_argument("--scenario", default="paper", metavar="FILE|paper")
    _clock_options(p, command)
    p.add_argument(
        "--out",
        type=Path,
        default=Path("out"),
        metavar="DIR",
        help="summary.json, samples.csv and logs go here (default ./out)",
    )
    p.add_argument(
        "--sensor",
        choices=["vehicle", "model"],
        default="vehicle",
        help="vehicle: the drones' gas readings (NAMED_VALUE_FLOAT, see --gas-name); "
        "model: the scenario's plume at their reported positions (autopilots without a "
        "gas sensor; no gas stream is asked for)",
    )
    p.add_argument(
        "--gas-name",
        type=_gas_name,
        default="PLUME",
        metavar="NAME",
        help="the NAMED_VALUE_FLOAT name that carries the gas readings with --sensor "
        "vehicle (default PLUME; e.g. what an ArduPilot Lua script sends)",
    )
    p.add_argument("--seed", type=int, default=0, help="seeds the PSO and extra start points")
    p.add_argument(
        "--planner",
        choices=PLANNER_NAMES,
        default=None,
        help="the search strategy (gcs/planners/; default: the scenario's [planner] name, "
        f"else {PlannerSection().name})",
    )
    _live_options(p, zenoh_role="listens on", fleet="default", replace_taken=command == "run")
    p.add_argument(
        "--bus-rate",
        type=positive_float,
        default=10.0,
        metavar="HZ",
        help="at most this many state messages per vehicle and sim second on the bus",
    )


_LOCKSTEP = (
    "one clock for the fleet: the ground station grants every vehicle each step of "
    "sim time over zenoh, so none runs ahead, a stall of any process only pauses the "
    "simulation, and a run with one --seed repeats exactly"
)


def _clock_options(p: argparse.ArgumentParser, command: str) -> None:
    """``--speedup`` and the clock: ``--lockstep`` for ``gcs``; ``--free-running`` (and the
    no-op ``--lockstep`` of older command lines) for ``run``."""
    if command == "gcs":
        p.add_argument(
            "--speedup",
            type=speedup,
            default=1.0,
            metavar="K|max",
            help="sim seconds per wall second the vehicles run at; with --lockstep "
            "the pace of the clock, max: as fast as the slowest vehicle allows",
        )
        p.add_argument(
            "--lockstep",
            action="store_true",
            help=f"{_LOCKSTEP} (over the bus, --zenoh; the vehicles' sitl --lockstep)",
        )
        return
    p.add_argument(
        "--speedup",
        type=speedup,
        default=1.0,
        metavar="K|max",
        help="sim seconds per wall second: the pace of the lockstep clock, from when the "
        "vehicles start (max: as fast as the slowest vehicle allows), or with "
        "--free-running the speed the vehicles run at",
    )
    clock = p.add_mutually_exclusive_group()
    clock.add_argument(
        "--free-running",
        action="store_true",
        help="no lockstep: the vehicles run on their own clocks at --speedup "
        "(real-time demos, timing work); a stalled ground station is then "
        "silence, and their GCS failsafe acts",
    )
    clock.add_argument(
        "--lockstep",
        action="store_true",
        help=f"the default, so this does nothing (kept for older command lines): "
        f"{_LOCKSTEP}; the clock rides the bus, or with --zenoh off or a config "
        "file a private loopback session",
    )


def _live_options(
    p: argparse.ArgumentParser, zenoh_role: str, fleet: str | None, replace_taken: bool = False
) -> None:
    """``--rerun``, ``--zenoh`` and ``--fleet`` (DESIGN.md "Command line"); with
    ``replace_taken`` (``run``) ``--zenoh`` defaults to None: the default endpoint, or a free
    port when that one is taken (gcs/live/run_endpoints.py)."""
    p.add_argument(
        "--rerun",
        type=_rerun_mode,
        default="auto",
        metavar="MODE",
        help="auto (viewer if a display exists, else save), spawn, connect[:URL], "
        "serve[:PORT], save:FILE, off; all but off also write DIR/recording.rrd",
    )
    taken = "; a free port when that one is taken, printed" if replace_taken else ""
    p.add_argument(
        "--zenoh",
        default=None if replace_taken else DEFAULT_ENDPOINT,
        metavar="off|tcp/HOST:PORT|connect:tcp/HOST:PORT|CONFIG.json5",
        help=f"the fleet bus: off, the endpoint it {zenoh_role} (default {DEFAULT_ENDPOINT}"
        f"{taken}; peer mode, no multicast scouting), connect:ENDPOINT (a client of the zenoh "
        "router there, e.g. plumefleet router), or a zenoh config file of yours",
    )
    p.add_argument(
        "--fleet",
        type=_fleet_name,
        default=fleet,
        metavar="NAME",
        help="the bus's key prefix is plumefleet/NAME/ (default: "
        + (f"{fleet})" if fleet else "the first fleet heard)"),
    )


def _rerun_mode(text: str):
    from gcs.live.rerun_output import RerunModeError, parse_rerun_mode

    try:
        return parse_rerun_mode(text)
    except RerunModeError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _gas_name(text: str) -> str:
    """A NAMED_VALUE_FLOAT name: 1 to 10 printable ASCII characters, no spaces."""
    if not 1 <= len(text) <= 10 or not all(33 <= ord(c) < 127 for c in text):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a NAMED_VALUE_FLOAT name (1 to 10 printable ASCII characters)"
        )
    return text


def _fleet_name(text: str) -> str:
    from protocol.bus import check_fleet_name

    try:
        return check_fleet_name(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _add_gcs_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "gcs",
        help="the ground station: fly the mission with vehicles you run",
        description="Fly the source-seeking mission with MAVLink vehicles.",
    )
    p.add_argument(
        "--vehicle",
        action="append",
        default=None,
        metavar="URL",
        help="udpout:HOST:PORT (a vehicle listening there), udpin:HOST:PORT "
        "(listen; many vehicles may send here), tcp:HOST:PORT (e.g. ArduCopter SITL's "
        "5760) or serial:DEVICE:BAUD (USB or a telemetry radio; the stream rates are sized "
        "to BAUD); repeatable; required unless --resume",
    )
    p.add_argument(
        "--vehicles",
        type=bounded_int(1, 254),
        default=None,
        metavar="N",
        help="how many vehicles to wait for (default: one per URL, or the "
        "scenario's fleet size when listening)",
    )
    _mission_options(p, "gcs")
    p.add_argument(
        "--signing-key",
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing key (32 bytes, as the vehicles' --signing-key): sign what the "
        "ground station sends, refuse unsigned, wrongly signed and replayed frames",
    )
    p.add_argument(
        "--resume",
        type=Path,
        default=None,
        metavar="DIR",
        help="go on with the mission whose checkpoint.json is in DIR (e.g. after the ground "
        "station was killed): the same vehicles (taken back into GUIDED, re-armed and taken "
        "off if their failsafe landed them), scenario and options, the search from its last "
        "iteration; samples.csv and summary.json stay in DIR; free-running only (plumefleet "
        "run has no --resume: its vehicles stop with it)",
    )
    # options a resumed run takes from its checkpoint: None here tells "not given"
    p.set_defaults(func=_run_gcs, resume_defaults={k: p.get_default(k) for k in _RESUMED},
                   **dict.fromkeys(_RESUMED))  # fmt: skip


_RESUMED = ("scenario", "speedup", "sensor", "seed", "gas_name", "out")


def _resume(args: argparse.Namespace):
    """--resume DIR: its checkpoint (gcs/checkpoint.py), with the options it fixes put into
    ``args`` (a differing one given is an error); None after a one-line error."""
    from gcs.checkpoint import CheckpointError, load_checkpoint
    from protocol.scenario import ScenarioError, load_scenario

    try:
        checkpoint = load_checkpoint(args.resume)
        if args.scenario is not None:
            checkpoint.check_scenario(load_scenario(args.scenario))
        for key, value in checkpoint.options.items():
            given = getattr(args, key)
            if given is not None and given != value:
                raise CheckpointError(f"--{key.replace('_', '-')} {given}: the checkpoint's "
                                      f"mission flies with {value}")  # fmt: skip
            setattr(args, key, value)
        if args.out is not None and args.out.resolve() != args.resume.resolve():
            raise CheckpointError(f"--out {args.out}: a resumed mission writes to {args.resume}")
    except (CheckpointError, ScenarioError) as exc:
        fail("gcs", exc)
        return None
    args.out = args.resume
    args.vehicle = args.vehicle or checkpoint.vehicle_urls
    return checkpoint


def _add_run_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="the main job: start N simulated drones and the GCS, fly",
        description="Start N sitl processes and the GCS, fly the mission, stop "
        "everything; exit 0 when the mission converged, 1 when it did not. Lockstep "
        "unless --free-running.",
    )
    p.add_argument(
        "--drones",
        type=bounded_int(2, 254),  # system ids 1..N; 255 is the ground station's
        default=None,
        metavar="N",
        help="how many drones (default: the scenario's; extras start at seeded "
        "random points in the search volume)",
    )
    p.add_argument(
        "--signing",
        action="store_true",
        help="MAVLink 2 signing: a new key in OUT/signing.key (mode 0600) for the vehicles "
        "and the ground station, which refuse unsigned, wrongly signed and replayed frames",
    )
    _mission_options(p, "run")
    p.set_defaults(func=_run_run)


def _load(args: argparse.Namespace, prog: str):
    from protocol.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        fail(prog, exc)
        return None
    if getattr(args, "planner", None) is not None:  # --planner over [planner] name
        planner = dataclasses.replace(scenario.planner, name=args.planner)
        scenario = dataclasses.replace(scenario, planner=planner)
    return scenario


def _out_writable(out: Path, prog: str) -> bool:
    """Whether ``--out`` can be written (made if needed), else False after a one-line error."""
    from gcs.outputs import OutputError, check_out_dir

    try:
        check_out_dir(out)
    except OutputError as exc:
        fail(prog, exc)
        return False
    return True


def _configure_logging() -> None:
    import logging

    logging.basicConfig(
        level=logging.WARNING, stream=sys.stderr, format="%(asctime)s %(name)s %(message)s"
    )


def _open_live(args: argparse.Namespace, prog: str, note: str = "", bus_session=None):
    """The bus and Rerun outputs the arguments ask for, or None after a one-line error;
    ``note`` ends the bus's line; ``bus_session``: the bus's session, opened already (it is
    the outputs' to close, also when they fail to open)."""
    from gcs.live.live_outputs import open_live_outputs
    from gcs.live.rerun_output import RerunModeError, viewer_url
    from gcs.live.zenoh_session import BusError

    try:
        live = open_live_outputs(args.rerun, args.zenoh, args.fleet, args.out, args.bus_rate,
                                 bus_session)  # fmt: skip
    except (BusError, RerunModeError) as exc:
        fail(prog, exc)
        return None
    if args.zenoh != "off":
        print(f"-- bus: plumefleet/{args.fleet}/** on {args.zenoh}{note}", file=sys.stderr)
    if live.rrd_path is not None:
        where = {"serve": f"; viewers: rerun --connect {viewer_url(args.rerun.port)}",
                 "connect": f"; to {args.rerun.url}"}.get(args.rerun.kind, "")  # fmt: skip
        print(f"-- rerun: {args.rerun.kind}, recording to {live.rrd_path}{where}", file=sys.stderr)
    return live


def _lockstep_problem(args: argparse.Namespace) -> str | None:
    """Why the clock cannot be had as asked (None: fine). ``run``'s lockstep works with
    every ``--zenoh`` (gcs/live/run_endpoints.py); ``gcs --lockstep`` needs the bus (its
    vehicles are told the endpoint) and cannot resume (a checkpoint's vehicles ran free)."""
    if not args.lockstep:
        if not math.isinf(args.speedup or 1.0):
            return None
        return (
            "--speedup max needs --lockstep"
            if args.command == "gcs"
            else "--speedup max needs the lockstep clock: leave out --free-running"
        )
    if args.command == "run":
        return None
    if args.zenoh == "off":
        return "--lockstep runs its clock over the zenoh bus: give --zenoh tcp/HOST:PORT"
    if args.resume is not None:
        return "--lockstep cannot resume a checkpoint (its vehicles ran free)"
    return None


def _lockstep_settings(args: argparse.Namespace, session, paced_from_wall: float | None = None):
    """The lockstep clock's settings on zenoh ``session`` (paced from ``paced_from_wall``,
    see gcs/link/lockstep.py LockstepSettings), or None when free-running."""
    if not args.lockstep:
        return None
    from gcs.link.lockstep import LockstepSettings

    return LockstepSettings(session, args.fleet, pace=args.speedup,
                            paced_from_wall=paced_from_wall)  # fmt: skip


def _clock_line(args: argparse.Namespace, ends) -> str:
    """``run``'s progress line saying how sim time is kept."""
    pace = "as fast as the vehicles go" if math.isinf(args.speedup) else f"{args.speedup:g}x"
    if not args.lockstep:
        return f"-- clock: free-running, the vehicles' own at {pace}"
    where = (f"a zenoh session of its own on {ends.clock} (--zenoh {args.zenoh})"
             if ends.private_clock else "the bus")  # fmt: skip
    return f"-- clock: lockstep, {pace}, over {where}"


def _outputs_line(out: Path, vehicle_logs: bool) -> str:
    """Where a mission's files go, said at its start."""
    logs = "; the vehicles' logs/vehicle-N.tlog, sitl-N.log" if vehicle_logs else ""
    return f"-- outputs: {out}/ (summary.json, samples.csv, flight.tlog{logs})"


def _run_gcs(args: argparse.Namespace) -> int:
    from gcs.link.event_loop import run
    from gcs.link.transport import TransportError
    from gcs.runner import fly

    resume = None
    if args.resume is not None and (resume := _resume(args)) is None:
        return EXIT_USAGE
    for key, value in args.resume_defaults.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    if not args.vehicle:
        return fail("gcs", "give the vehicles (--vehicle URL, repeatable) or --resume DIR")
    if problem := _lockstep_problem(args):
        return fail("gcs", problem)
    scenario = resume.scenario if resume is not None else _load(args, "gcs")
    if scenario is None or not _out_writable(args.out, "gcs"):
        return EXIT_USAGE
    signing_key = _signing_key(args.signing_key)
    if signing_key is False:
        return EXIT_USAGE
    _configure_logging()
    listening = any(url.startswith("udpin:") for url in args.vehicle)
    fleet_size = len(resume.data["particles"]) if resume else len(scenario.fleet.start_ned)
    expected = args.vehicles or (fleet_size if listening or resume else len(args.vehicle))
    live = _open_live(args, "gcs")
    if live is None:
        return EXIT_USAGE
    print(_outputs_line(args.out, vehicle_logs=False), file=sys.stderr)
    try:
        lockstep = _lockstep_settings(args, live.bus.session if args.lockstep else None)
        summary = run(fly(scenario, args.vehicle, args.out, args.speedup, args.sensor,
                          expected, args.seed, signing_key=signing_key,
                          listeners=live.listeners, gas_name=args.gas_name, resume=resume,
                          lockstep=lockstep))  # fmt: skip
    except TransportError as exc:
        return fail("gcs", exc)
    except KeyboardInterrupt:  # before the mission's own handlers were in place
        summary = _interrupted_summary(scenario, args)
    finally:
        live.close()
    return _report(summary, args.out, "gcs")


def _run_run(args: argparse.Namespace) -> int:
    from gcs.launcher import LaunchError, started_vehicles
    from gcs.live.run_endpoints import run_endpoints
    from gcs.live.zenoh_session import BusError

    args.lockstep = not args.free_running  # --lockstep: the default anyway
    if problem := _lockstep_problem(args):
        return fail("run", problem)
    scenario = _load(args, "run")
    if scenario is None or not _out_writable(args.out, "run"):
        return EXIT_USAGE
    drones = args.drones if args.drones is not None else len(scenario.fleet.start_ned)
    if drones < 2:  # a scenario file without [fleet] start_ned rows
        return fail("run", f"{args.scenario}: [fleet] start_ned gives {drones} drone(s) and a "
                           "swarm needs 2: add start rows or give --drones N")  # fmt: skip
    key_file = _new_signing_key(args.out) if args.signing else None
    if key_file is False:
        return EXIT_USAGE
    _configure_logging()
    scenario_arg = (args.scenario if args.scenario in BUILT_IN_SCENARIOS
                    else str(Path(args.scenario).resolve()))  # fmt: skip
    try:
        ends = run_endpoints(args.zenoh, args.lockstep)
    except BusError as exc:
        return fail("run", exc)  # before any vehicle starts: nothing flies
    args.zenoh = ends.bus
    lockstep_bus = (ends.clock, args.fleet) if args.lockstep else None
    try:  # the vehicles first: the ground station's own start (live outputs) runs beside theirs
        with started_vehicles(scenario, scenario_arg, drones, args.out, args.speedup,
                              args.seed, lockstep_bus, key_file) as vehicles:  # fmt: skip
            summary = _fly_run(args, scenario, vehicles, ends)
            if summary is None:
                return EXIT_USAGE
        _add_truth_separation(summary, args.out)  # the vehicles have stopped: logs closed
    except LaunchError as exc:
        fail("run", exc)
        return 1  # the arguments were fine; the machine could not start a vehicle
    except KeyboardInterrupt:  # while the vehicles were starting, before the mission
        summary = _interrupted_summary(scenario, args)
    finally:
        ends.close()
    return _report(summary, args.out, "run")


def _fly_run(args: argparse.Namespace, scenario, vehicles, ends) -> dict | None:
    """``run`` once its vehicles are starting: the live outputs opened (the bus on the
    session ``ends`` opened), the mission flown; its summary, or None after a one-line
    error."""
    from gcs.launcher import run_mission

    note = f" ({ends.replaced} is taken)" if ends.replaced else ""
    live = _open_live(args, "run", note, ends.take_bus())
    if live is None:
        return None
    print(_clock_line(args, ends), file=sys.stderr)
    print(_outputs_line(args.out, vehicle_logs=True), file=sys.stderr)
    try:
        vehicles.check_interrupt()  # a Ctrl-C while the live outputs opened
        session = ends.clock_session or (live.bus.session if args.lockstep else None)
        lockstep = _lockstep_settings(args, session, vehicles.started_wall)
        return run_mission(vehicles, scenario, args.speedup, args.sensor, live.listeners,
                           args.gas_name, lockstep)  # fmt: skip
    finally:
        live.close()


def _add_truth_separation(summary: dict, out: Path) -> None:
    """summary.json's ``truth_separation``: the closest approach of two airborne vehicles
    by their own truth logs (gcs/truth_separation.py), beside the ground station's own
    ``min_separation_m``; rewritten in place, and said on stderr."""
    from gcs.outputs import OutputError, write_summary
    from gcs.truth_separation import SeparationError, closest_approach, describe

    try:
        truth = closest_approach(out, summary=summary)
    except SeparationError as exc:
        print(f"-- no truth separation: {exc}", file=sys.stderr)
        return
    summary["truth_separation"] = truth
    print(f"-- truth logs: {describe(truth)}", file=sys.stderr)
    try:
        write_summary(out / "summary.json", summary)
    except OutputError as exc:
        summary["summary_error"] = str(exc)


def _signing_key(path: str | None):
    """``gcs --signing-key FILE``'s key, None without one, False after a one-line error."""
    from protocol.mavlink import load_signing_key

    if path is None:
        return None
    try:
        return load_signing_key(path)
    except ValueError as exc:
        fail("gcs", exc)
        return False


def _new_signing_key(out: Path):
    """``run --signing``: a new key in OUT/signing.key (mode 0600); its path, or False
    after a one-line error."""
    from protocol.signing import create_signing_key

    path = out / "signing.key"
    try:
        create_signing_key(path)
    except OSError as exc:
        fail("run", f"{path}: cannot write the signing key: {exc.strerror}")
        return False
    print(f"-- signing: key in {path} (mode 0600), given to the vehicles and the ground "
          "station", file=sys.stderr)  # fmt: skip
    return path.resolve()


def _interrupted_summary(scenario, args: argparse.Namespace) -> dict:
    from gcs.outputs import OutputError, failure_summary, write_summary

    summary = failure_summary("interrupted (before the mission started)", scenario.source,
                              args.sensor)  # fmt: skip
    try:
        write_summary(args.out / "summary.json", summary)
    except OutputError as exc:
        summary["summary_error"] = str(exc)
    return summary


def _report(summary: dict, out: Path, command: str) -> int:
    """The result line on stdout (and the failure as one line on stderr); the exit code."""
    err = summary.get("error_m")
    est = summary.get("source_estimate") or {}
    print(f"converged: {summary['converged']}  iterations {summary['iterations']}  "
          f"error {err if err is None else round(err, 3)} m  fit max error "
          f"{round(est['max_error_m'], 3) if est else None} m  min separation "
          f"{summary['min_separation_m'] and round(summary['min_separation_m'], 2)} m  "
          f"wall {summary['wall_time_s']:.0f} s  -> {out / 'summary.json'}")  # fmt: skip
    if summary.get("failure"):
        print(f"plumefleet {command}: mission failed: {summary['failure']}", file=sys.stderr)
        return 1
    if summary.get("summary_error"):
        print(f"plumefleet {command}: error: {summary['summary_error']}", file=sys.stderr)
        return 1
    return 0 if summary["converged"] else 1


def _add_view_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "view",
        help="follow a ground station's bus into Rerun (the viewer on another machine)",
        description="Subscribe to the fleet bus and produce the same Rerun stream as the "
        "ground station; ends after the mission's summary or on Ctrl-C.",
    )
    _live_options(p, zenoh_role="connects to", fleet=None)
    p.add_argument(
        "--out",
        type=Path,
        default=Path("view"),
        metavar="DIR",
        help="recording.rrd goes here (default ./view)",
    )
    p.set_defaults(func=_run_view)


def _run_view(args: argparse.Namespace) -> int:
    from gcs.live.bus_view import view
    from gcs.live.rerun_output import RerunModeError
    from gcs.live.zenoh_session import BusError

    if args.zenoh == "off":
        return fail("view", "--zenoh off: the view reads the bus; name its endpoint or config")
    if args.rerun.kind == "off":
        return fail("view", "--rerun off: the view's only output is Rerun")
    if not _out_writable(args.out, "view"):
        return EXIT_USAGE
    _configure_logging()
    try:
        return view(args.zenoh, args.fleet, args.rerun, args.out)
    except (BusError, RerunModeError) as exc:
        return fail("view", exc)


def _add_router_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "router",
        help="a zenoh router for the bus: the ground station and vehicles on other hosts "
        "connect to it",
        description="Route the fleet bus (zenoh router mode, no multicast scouting) until "
        "Ctrl-C; the ground station joins with --zenoh connect:ENDPOINT, vehicles and "
        'viewers with --zenoh ENDPOINT (docs/design.md "Two hosts").',
    )
    p.add_argument(
        "--listen",
        action="append",
        metavar="tcp/HOST:PORT",
        help=f"an endpoint to listen on, repeatable (default {DEFAULT_ENDPOINT}); on two "
        "hosts the address the other host reaches",
    )
    p.set_defaults(func=_run_router)


def _run_router(args: argparse.Namespace) -> int:
    from gcs.live.zenoh_router import serve
    from gcs.live.zenoh_session import BusError

    try:
        serve(args.listen or [DEFAULT_ENDPOINT])
    except BusError as exc:
        return fail("router", exc)
    return 0


def _add_screenshot_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "screenshot",
        help="render a recording to a PNG with a headless Rerun viewer",
        description="Render an .rrd in a headless Rerun viewer (needs a Vulkan driver, "
        "e.g. Debian's mesa-vulkan-drivers) and save a PNG.",
    )
    p.add_argument("recording", type=Path, nargs="?", default=Path("out/recording.rrd"))
    p.add_argument("--to", type=Path, default=Path("docs/screenshot.png"), metavar="PNG")
    p.add_argument("--size", default="1400x900", metavar="WxH")
    p.add_argument(
        "--at",
        type=finite_float,
        default=None,
        metavar="S",
        help="sim seconds to show (default: the last PSO iteration)",
    )
    p.set_defaults(func=_run_screenshot)


def _run_screenshot(args: argparse.Namespace) -> int:
    from gcs.live.screenshot import ScreenshotError, ScreenshotInputError, screenshot

    try:
        print(screenshot(args.recording, args.to, args.size, args.at))
    except ScreenshotInputError as exc:
        return fail("screenshot", exc)
    except ScreenshotError as exc:  # the machine cannot render: not the user's arguments
        fail("screenshot", exc)
        return 1
    return 0


def _add_separation_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "separation",
        help="the closest pair of airborne vehicles of a run, from the vehicles' truth logs",
        description="Read OUT/logs/vehicle-*.tlog (the vehicles' own truth records) and print "
        "the closest approach of two airborne vehicles over the whole run, on sim time when "
        "the run was lockstep, else on the logs' wall-clock stamps, with the pair, the time "
        "and the mission phase then.",
    )
    p.add_argument("out", type=Path, metavar="OUT", help="a run's --out directory")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(func=_run_separation)


def _run_separation(args: argparse.Namespace) -> int:
    import json

    from gcs.truth_separation import SeparationError, closest_approach, describe

    try:
        result = closest_approach(args.out)
    except SeparationError as exc:
        return fail("separation", exc)
    print(json.dumps(result) if args.json else describe(result))
    return 0


def add_commands(
    sub: argparse._SubParsersAction,
    vehicle_commands: Callable[[argparse._SubParsersAction], None] | None = None,
) -> None:
    """The ground station's sub-commands on ``sub``; ``vehicle_commands(sub)`` adds the
    vehicle's after ``run`` and ``gcs`` (plumefleet/cli.py), so that ``--help`` lists them
    in the order a user meets them."""
    _add_run_parser(sub)
    _add_gcs_parser(sub)
    if vehicle_commands is not None:
        vehicle_commands(sub)
    _add_scenario_parser(sub)
    _add_view_parser(sub)
    _add_router_parser(sub)
    _add_screenshot_parser(sub)
    _add_separation_parser(sub)
    add_replay_parser(sub)


def build_parser() -> argparse.ArgumentParser:
    """The ground station's command line (``python -m gcs.cli``; ``plumefleet`` adds the
    vehicle's sub-commands)."""
    parser = OneLineArgumentParser(
        prog="plumefleet",
        description="The plumefleet ground station: fly a fleet, watch its bus, read its logs.",
    )
    sub = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=OneLineArgumentParser
    )
    add_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ground station's command line; returns the process exit code."""
    return run_command(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
