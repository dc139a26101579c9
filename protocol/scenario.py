"""Scenario files: the TOML a user writes to describe a mission (DESIGN.md "Scenarios").

Every section is a frozen dataclass; the loader checks every key's name and type against
the dataclass and each section's own checks, and reports a bad file as
``ScenarioError("FILE: [section] key: reason")``. ``paper`` names the built-in scenario
that reproduces the thesis' Tables 4.1-4.6, ``unsteady`` one with a filament plume.
"""

from __future__ import annotations

import math
import tomllib
import types
import typing
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = [
    "BUILT_IN_SCENARIOS",
    "CHANGE_KEYS",
    "ESTIMATE_UNKNOWNS",
    "FILAMENT_DEFAULTS",
    "GCS_FAILSAFE_ACTIONS",
    "PLANNER_NAMES",
    "PLUME_MODELS",
    "ConvergenceSection",
    "EstimateSection",
    "FleetSection",
    "LinkSection",
    "MissionSection",
    "OriginSection",
    "PlannerSection",
    "PlumeSection",
    "PsoSection",
    "Scenario",
    "ScenarioError",
    "SearchSection",
    "SensorSection",
    "change_problems",
    "filament_problems",
    "load_scenario",
    "parse_scenario",
    "scenario_to_dict",
]

Vec3 = tuple[float, float, float]
# protocol/scenarios/NAME.toml: the thesis' scenario, an unsteady (filament) plume, and three
# Gaussian plumes that change during the flight (a second source, a strength, the wind)
BUILT_IN_SCENARIOS = ("paper", "unsteady", "two-sources", "strength-change", "wind-turn")


class ScenarioError(ValueError):
    """A scenario file is unreadable or holds a bad key or value; the message says where."""


@dataclass(frozen=True, slots=True)
class OriginSection:
    """The mission frame's origin (WGS-84 degrees, metres above mean sea level)."""

    lat: float = -35.363261
    lon: float = 149.165230
    alt: float = 584.0

    def check(self) -> dict[str, str]:
        problems = {}
        if not -90.0 <= self.lat <= 90.0:
            problems["lat"] = "must lie in [-90, 90] degrees"
        if not -180.0 <= self.lon <= 180.0:
            problems["lon"] = "must lie in [-180, 180] degrees"
        return problems


PLUME_MODELS = ("gaussian", "filament")
# the filament model's [plume] keys (sitl/environment/filament.py) and their values when unset
FILAMENT_DEFAULTS: dict[str, float | int] = {
    "release_rate_hz": 2.0,  # filaments per second
    "filament_sigma_m": 1.0,  # a filament's kernel sigma at release, m
    "diffusivity_m2_s": 3.0,  # K: the kernel's variance grows 2 K per second, m^2/s
    "meander_sigma_deg": 20.0,  # the wind direction's standard deviation, degrees
    "meander_tau_s": 1.0,  # its time constant, s
    "lifetime_s": 20.0,  # filaments older than this are dropped, s
    "step_s": 0.1,  # the internal step, s
    "seed": 0,  # seeds the meander
}
MAX_FILAMENTS = 20_000  # release_rate_hz x lifetime_s may not exceed this (evaluation cost)


def filament_problems(p: Any) -> dict[str, str]:
    """What is wrong with a filament plume's settings ``p`` (an object with the
    :data:`FILAMENT_DEFAULTS` names as attributes; None: unset), as {key: reason}."""
    v = {k: d if getattr(p, k) is None else getattr(p, k) for k, d in FILAMENT_DEFAULTS.items()}
    problems = {}
    for name in ("release_rate_hz", "filament_sigma_m", "meander_tau_s", "lifetime_s", "step_s"):
        if not (math.isfinite(v[name]) and v[name] > 0.0):
            problems[name] = "must be positive"
    if not (math.isfinite(v["diffusivity_m2_s"]) and v["diffusivity_m2_s"] >= 0.0):
        problems["diffusivity_m2_s"] = "must be >= 0"
    if not 0.0 <= v["meander_sigma_deg"] <= 45.0:
        problems["meander_sigma_deg"] = "must lie in [0, 45] degrees"
    if v["seed"] < 0:
        problems["seed"] = "must be >= 0"
    alive = v["release_rate_hz"] * v["lifetime_s"]
    if not problems and alive > MAX_FILAMENTS:
        problems["lifetime_s"] = (f"release_rate_hz x lifetime_s is {alive:g} filaments alive; "
                                  f"at most {MAX_FILAMENTS}")  # fmt: skip
    if not problems and v["step_s"] > min(1.0, v["lifetime_s"] / 2.0):
        problems["step_s"] = "must be at most 1 s and at most half of lifetime_s"
    return problems


# the [plume] keys of a changing field, each None when not set (then nothing changes so)
CHANGE_KEYS = ("second_source_ned", "second_q", "q_after", "q_change_at_s", "q_change_s",
               "wind_turn_deg", "wind_turn_at_s", "wind_turn_s")  # fmt: skip


def change_problems(p: Any) -> dict[str, str]:
    """What is wrong with the change keys of ``p`` (a [plume] section, or a
    protocol.plume.changing.ChangingPlume): key -> why; empty when they are fine."""
    problems: dict[str, str] = {}
    for name in ("second_q", "q_after"):
        value = getattr(p, name)
        if value is not None and not (math.isfinite(value) and value > 0.0):
            problems[name] = "must be a positive number"
    for name in ("q_change_at_s", "q_change_s", "wind_turn_at_s", "wind_turn_s"):
        value = getattr(p, name)
        if value is not None and not (math.isfinite(value) and value >= 0.0):
            problems[name] = "must be a number of seconds >= 0"
    turn = p.wind_turn_deg
    if turn is not None and not (math.isfinite(turn) and abs(turn) <= 180.0):
        problems["wind_turn_deg"] = "must be a number of degrees in -180..180"
    pairs = (("second_source_ned", "second_q"), ("q_after", "q_change_at_s"),
             ("wind_turn_deg", "wind_turn_at_s"))  # fmt: skip
    for a, b in pairs:
        given = [name for name in (a, b) if getattr(p, name) is not None]
        if len(given) == 1:
            problems[given[0]] = f"needs {b if given == [a] else a}"
    for duration, start in (("q_change_s", "q_change_at_s"), ("wind_turn_s", "wind_turn_at_s")):
        if getattr(p, duration) is not None and getattr(p, start) is None:
            problems[duration] = f"needs {start}"
    return problems


@dataclass(frozen=True, slots=True)
class PlumeSection:
    """The plume: ``model`` "gaussian" (3.6; field names match
    :class:`sitl.environment.GaussianPlume`) or "filament" (unsteady; the keys of
    :data:`FILAMENT_DEFAULTS`, see :class:`sitl.environment.FilamentPlume`, with q,
    wind_speed, stack_height, source_ned, wind_to_deg and reflection; its spread comes from
    diffusion and the meander, not from sigma_y, sigma_z or a stability class). A Gaussian
    plume may change during the flight (protocol/plume/changing.py, the keys of
    :data:`CHANGE_KEYS`): a second source, a strength that changes,
    a wind that turns."""

    model: str = "gaussian"
    q: float = 20.0
    wind_speed: float = 3.0
    stack_height: float = 20.0
    sigma_y: float = 30.0
    sigma_z: float = 20.0
    stability_class: str | None = None
    initial_sigma_y: float = 1.0
    initial_sigma_z: float = 1.0
    source_ned: Vec3 = (0.0, 0.0, 0.0)
    wind_to_deg: float = 0.0
    reflection: bool = False
    release_rate_hz: float | None = None
    filament_sigma_m: float | None = None
    diffusivity_m2_s: float | None = None
    meander_sigma_deg: float | None = None
    meander_tau_s: float | None = None
    lifetime_s: float | None = None
    step_s: float | None = None
    seed: int | None = None
    second_source_ned: Vec3 | None = None
    second_q: float | None = None
    q_after: float | None = None
    q_change_at_s: float | None = None
    q_change_s: float | None = None
    wind_turn_deg: float | None = None
    wind_turn_at_s: float | None = None
    wind_turn_s: float | None = None

    def check(self) -> dict[str, str]:
        problems = {}
        if self.model not in PLUME_MODELS:
            problems["model"] = "must be " + " or ".join(f'"{m}"' for m in PLUME_MODELS)
        for name in ("q", "wind_speed", "sigma_y", "sigma_z", "initial_sigma_y", "initial_sigma_z"):
            if getattr(self, name) <= 0.0:
                problems[name] = "must be positive"
        if self.stack_height < 0.0:
            problems["stack_height"] = "must be >= 0"
        if self.stability_class is not None and self.stability_class not in "ABCDEF":
            problems["stability_class"] = "must be one of A, B, C, D, E, F"
        if self.model == "filament":
            if self.stability_class is not None:
                problems["stability_class"] = (
                    'not for model = "filament" (diffusivity_m2_s and the meander spread it)'
                )
            problems.update(filament_problems(self))
            for name in CHANGE_KEYS:
                if getattr(self, name) is not None:
                    problems[name] = 'applies only to model = "gaussian"'
        else:
            for name in FILAMENT_DEFAULTS:
                if getattr(self, name) is not None:
                    problems[name] = 'applies only to model = "filament"'
            problems.update(change_problems(self))
        return problems


@dataclass(frozen=True, slots=True)
class SearchSection:
    """The box the swarm searches, NED mission frame, m (min <= max per axis)."""

    min_ned: Vec3 = (1.0, -100.0, -100.0)
    max_ned: Vec3 = (1.0, 100.0, -1.0)

    def check(self) -> dict[str, str]:
        if any(lo > hi for lo, hi in zip(self.min_ned, self.max_ned, strict=True)):
            return {"min_ned": "must not exceed max_ned on any axis"}
        if self.max_ned[2] > 0.0:
            return {"max_ned": "the search volume must stay above the ground (d <= 0)"}
        return {}

    def contains(self, p: Vec3, tol: float = 1e-9) -> bool:
        """True when ``p`` lies inside the box."""
        return all(
            lo - tol <= x <= hi + tol
            for x, lo, hi in zip(p, self.min_ned, self.max_ned, strict=False)
        )


@dataclass(frozen=True, slots=True)
class FleetSection:
    """Start positions, one row [n, e, d] per drone, m."""

    start_ned: tuple[Vec3, ...] = ()

    def check(self) -> dict[str, str]:
        if len(self.start_ned) < 2:
            return {"start_ned": "needs at least 2 drones"}
        return {}


@dataclass(frozen=True, slots=True)
class SensorSection:
    """Gas sensor noise (one sigma), reporting rate (Hz), first-order response time constant
    ``response_s`` (s, 0: none) and detection ``threshold`` (unit of Q per m^3: readings below
    it report 0); see :class:`sitl.environment.GasSensor`."""

    noise_rel: float = 0.0
    noise_abs: float = 0.0
    rate_hz: float = 5.0
    response_s: float = 0.0
    threshold: float = 0.0

    def check(self) -> dict[str, str]:
        problems = {}
        if not 0.0 <= self.response_s <= 60.0:
            problems["response_s"] = "must lie in [0, 60] s (0: no lag)"
        for name in ("noise_rel", "noise_abs", "threshold"):
            if getattr(self, name) < 0.0:
                problems[name] = "must be >= 0"
        if not 0.0 < self.rate_hz <= 50.0:
            problems["rate_hz"] = "must lie in (0, 50] Hz"
        return problems


@dataclass(frozen=True, slots=True)
class PsoSection:
    """Particle swarm settings (Table 4.5 defaults; the planner is :mod:`gcs.planners.pso`).

    ``inertia_kp`` and ``inertia_kc`` are Table 4.5's undefined k_p and k_c, read as the
    decaying inertia ``a_k = k_p k_c^(k-1)`` of (3.7). ``b1``, ``b2`` are c = [1.5 1.5];
    ``morse_alpha``, ``morse_beta``, ``rs`` (m) the Morse repulsion (3.4).
    ``period_s``: sim seconds per iteration. ``velocity_max``: the largest step a particle
    takes per iteration, m. ``neighbourhood``: "global" (P2 = the swarm's best) or "local"
    (the best personal best within ``scope_l`` m, the neighbourhood (3.2)).
    ``leader_search_m``: starting radius of the global-best particle's own random search
    (guaranteed-convergence PSO, van den Bergh and Engelbrecht 2002), m; 0 gives plain
    (3.7), in which the particle on the global best feels no pull at all, so that once the
    separation guard keeps the others away nobody samples the last metre around the best
    point. The radius doubles after 3 improvements in a row and halves after 3 failures.
    """

    period_s: float = 1.0
    max_iterations: int = 200
    inertia_kp: float = 1.1
    inertia_kc: float = 0.85
    b1: float = 1.5
    b2: float = 1.5
    morse_alpha: float = 4.0
    morse_beta: float = 0.3
    rs: float = 1.0
    velocity_max: float = 4.0
    neighbourhood: str = "global"
    scope_l: float = 20.0
    leader_search_m: float = 1.0
    seed: int = 0

    def check(self) -> dict[str, str]:
        problems = {}
        if self.neighbourhood not in ("global", "local"):
            problems["neighbourhood"] = "must be 'global' or 'local'"
        for name in ("period_s", "inertia_kp", "morse_beta", "rs", "velocity_max", "scope_l"):
            if getattr(self, name) <= 0.0:
                problems[name] = "must be positive"
        for name in ("inertia_kc", "b1", "b2", "morse_alpha", "leader_search_m"):
            if getattr(self, name) < 0.0:
                problems[name] = "must be >= 0"
        if self.max_iterations < 1:
            problems["max_iterations"] = "must be at least 1"
        return problems


PLANNER_NAMES = ("pso", "pso-gc", "gradient", "infotaxis")  # gcs/planners/__init__.py PLANNERS


@dataclass(frozen=True, slots=True)
class PlannerSection:
    """Which planner flies the search (gcs/planners/; ``plumefleet run --planner`` overrides
    ``name``) and the settings of the planners beyond PSO (PSO's are ``[pso]``; every
    planner moves a drone at most ``[pso] velocity_max`` m per ``[pso] period_s``).

    ``formation_m``: ring radius of the formations that gradient and infotaxis fly, m
    (widened to keep ``[mission] separation_m``). ``window``: periods of readings the
    gradient fit uses; ``fit_radius_m``: how far from the formation's centre, m.
    ``model_rel``: the smallest relative misfit infotaxis allows its bump model;
    ``settle_m``: the one-sigma (m) of the estimated maximum below which gradient and
    infotaxis call the search settled (infotaxis then gathers on it)."""

    name: str = "pso-gc"
    formation_m: float = 3.0
    window: int = 200
    fit_radius_m: float = 15.0
    model_rel: float = 0.05
    settle_m: float = 0.25

    def check(self) -> dict[str, str]:
        problems = {}
        if self.name not in PLANNER_NAMES:
            problems["name"] = "must be one of " + ", ".join(PLANNER_NAMES)
        for key in ("formation_m", "fit_radius_m", "settle_m"):
            if getattr(self, key) <= 0.0:
                problems[key] = "must be positive"
        if self.model_rel < 0.0:
            problems["model_rel"] = "must be >= 0"
        if self.window < 1:
            problems["window"] = "must be at least 1"
        return problems


@dataclass(frozen=True, slots=True)
class ConvergenceSection:
    """When the search is over: the global best has stopped improving (by more than
    ``stall_rel_tol`` of itself over ``stall_iterations`` iterations) and the swarm has
    gathered (every drone within the gathering radius of the global best), after at least
    ``min_iterations``. The gathering radius is ``gather_radius_m`` plus what the separation
    guard needs: n drones kept ``separation_m`` apart fill a disc of radius about
    ``0.75 separation_m sqrt(n)``."""

    stall_iterations: int = 15
    stall_rel_tol: float = 1e-6
    gather_radius_m: float = 1.0
    min_iterations: int = 10

    def check(self) -> dict[str, str]:
        problems = {}
        if self.stall_iterations < 1:
            problems["stall_iterations"] = "must be at least 1"
        if self.min_iterations < 1:
            problems["min_iterations"] = "must be at least 1"
        for name in ("stall_rel_tol", "gather_radius_m"):
            if getattr(self, name) <= 0.0:
                problems[name] = "must be positive"
        return problems


# [mission] gcs_failsafe -> ArduCopter's FS_GCS_ENABLE value ("keep": not set)
GCS_FAILSAFE_ACTIONS = {"brake": 7, "land": 5, "rtl": 1, "off": 0, "keep": None}


@dataclass(frozen=True, slots=True)
class MissionSection:
    """How the GCS flies the mission.

    ``separation_m``: the separation guard's safety distance (0 turns it off, to reproduce
    the thesis with its Morse term alone). ``final_action``: "land", "rtl" or "hold".
    ``guard_rate_hz``: how often the guard checks and targets are sent (sim time).
    ``start_tolerance_m``: how close to its start position a drone must come before the
    search begins. ``gcs_failsafe``: the GCS-loss action the GCS sets on every vehicle at
    configure and reads back (ArduCopter's FS_GCS_ENABLE): "brake" (7: stop and hold, LAND
    when braking is impossible; the formation-safe default), "land" (5), "rtl" (1), "off"
    (0) or "keep" (leave the vehicle's own). ``gcs_failsafe_timeout_s``: the FS_GCS_TIMEOUT
    set with it, s (ArduCopter's default 5, range 2-120)."""

    separation_m: float = 2.0
    final_action: str = "land"
    guard_rate_hz: float = 10.0
    start_tolerance_m: float = 1.0
    gcs_failsafe: str = "brake"
    gcs_failsafe_timeout_s: float = 5.0

    def check(self) -> dict[str, str]:
        problems = {}
        if self.separation_m < 0.0:
            problems["separation_m"] = "must be >= 0"
        if self.final_action not in ("land", "rtl", "hold"):
            problems["final_action"] = "must be 'land', 'rtl' or 'hold'"
        if not 0.5 <= self.guard_rate_hz <= 50.0:
            problems["guard_rate_hz"] = "must lie in [0.5, 50] Hz"
        if self.start_tolerance_m <= 0.0:
            problems["start_tolerance_m"] = "must be positive"
        if self.gcs_failsafe not in GCS_FAILSAFE_ACTIONS:
            names = ", ".join(map(repr, GCS_FAILSAFE_ACTIONS))
            problems["gcs_failsafe"] = f"must be one of {names}"
        if not 2.0 <= self.gcs_failsafe_timeout_s <= 120.0:
            problems["gcs_failsafe_timeout_s"] = "must lie in [2, 120] s (ArduCopter's range)"
        return problems


@dataclass(frozen=True, slots=True)
class LinkSection:
    """The telemetry link the GCS sizes its stream requests to (gcs/link/link_budget.py).

    ``baud``: the bit rate every vehicle link carries (e.g. 57600 for a SiK radio); vehicles
    that share one link share it. Unset: no budget, except for a ``serial:DEVICE:BAUD``
    vehicle URL, whose own baud applies. ``headroom``: the fraction of the link kept free
    for commands and acknowledgements."""

    baud: int | None = None
    headroom: float = 0.25

    def check(self) -> dict[str, str]:
        problems = {}
        if self.baud is not None and not 1200 <= self.baud <= 12_000_000:
            problems["baud"] = "must lie in [1200, 12000000] bits per second"
        if not 0.0 <= self.headroom < 1.0:
            problems["headroom"] = "must lie in [0, 1)"
        return problems


ESTIMATE_UNKNOWNS = ("sigma", "wind_direction")


@dataclass(frozen=True, slots=True)
class EstimateSection:
    """The source estimate after the search (gcs/search/source_fit.py).

    ``unknown``: what of ``[plume]`` the fit may not take as known and fits too, names from
    ``ESTIMATE_UNKNOWNS``: "sigma" (the two constant sigmas, or the stability class A-F when
    ``[plume]`` has one) and "wind_direction". ``average_cell_m``: average the readings per
    cube of this side (m) and fit the means, for an unsteady plume; 0 fits every reading."""

    unknown: tuple[str, ...] = ()
    average_cell_m: float = 0.0

    def check(self) -> dict[str, str]:
        problems = {}
        bad = [name for name in self.unknown if name not in ESTIMATE_UNKNOWNS]
        if bad:
            problems["unknown"] = (f"{bad[0]!r} is not one of "
                                   + ", ".join(repr(n) for n in ESTIMATE_UNKNOWNS))  # fmt: skip
        elif len(set(self.unknown)) != len(self.unknown):
            problems["unknown"] = "names a parameter twice"
        if self.average_cell_m < 0.0:
            problems["average_cell_m"] = "must be >= 0 (0: no averaging)"
        return problems


@dataclass(frozen=True, slots=True)
class Scenario:
    """A whole scenario; ``source`` is the file it came from (or ``paper``)."""

    origin: OriginSection = field(default_factory=OriginSection)
    plume: PlumeSection = field(default_factory=PlumeSection)
    fleet: FleetSection = field(default_factory=FleetSection)
    search: SearchSection = field(default_factory=SearchSection)
    sensor: SensorSection = field(default_factory=SensorSection)
    pso: PsoSection = field(default_factory=PsoSection)
    planner: PlannerSection = field(default_factory=PlannerSection)
    convergence: ConvergenceSection = field(default_factory=ConvergenceSection)
    mission: MissionSection = field(default_factory=MissionSection)
    link: LinkSection = field(default_factory=LinkSection)
    estimate: EstimateSection = field(default_factory=EstimateSection)
    source: str = "<defaults>"


_SECTIONS: dict[str, type] = {
    "origin": OriginSection,
    "plume": PlumeSection,
    "fleet": FleetSection,
    "search": SearchSection,
    "sensor": SensorSection,
    "pso": PsoSection,
    "planner": PlannerSection,
    "convergence": ConvergenceSection,
    "mission": MissionSection,
    "link": LinkSection,
    "estimate": EstimateSection,
}


def _convert(value: Any, annotation: Any, where: str) -> Any:
    """Check ``value`` against a field's type and return it in that type."""
    hint = annotation
    origin = typing.get_origin(hint)
    if origin in (types.UnionType, typing.Union):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        return _convert(value, options[0], where)
    if hint is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{where}: must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{where}: must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{where}: must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ScenarioError(f"{where}: must be finite, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{where}: must be a string, got {value!r}")
        return value
    if hint == Vec3:
        if not isinstance(value, list) or len(value) != 3:
            raise ScenarioError(f"{where}: must be a list of three numbers [n, e, d]")
        return tuple(_convert(v, float, where) for v in value)
    if origin is tuple:  # tuple[Vec3, ...] or tuple[str, ...]
        item = typing.get_args(hint)[0]
        if not isinstance(value, list):
            rows = "[n, e, d] rows" if item == Vec3 else "strings"
            raise ScenarioError(f"{where}: must be a list of {rows}")
        return tuple(_convert(v, item, f"{where}[{i}]") for i, v in enumerate(value))
    raise TypeError(f"unsupported scenario field type {hint!r}")


def _section(name: str, cls: type, table: Any, source: str) -> Any:
    if not isinstance(table, dict):
        raise ScenarioError(f"{source}: [{name}] must be a table")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in fields(cls)}
    values = {}
    for key, value in table.items():
        if key not in known:
            raise ScenarioError(
                f"{source}: [{name}] {key}: unknown key (known: {', '.join(sorted(known))})"
            )
        values[key] = _convert(value, hints[key], f"{source}: [{name}] {key}")
    section = cls(**values)
    for key, reason in section.check().items():
        raise ScenarioError(f"{source}: [{name}] {key}: {reason}")
    return section


def parse_scenario(data: dict[str, Any], source: str) -> Scenario:
    """Build and check a :class:`Scenario` from parsed TOML."""
    sections = {}
    for name, table in data.items():
        if name not in _SECTIONS:
            raise ScenarioError(
                f"{source}: [{name}]: unknown section (known: {', '.join(_SECTIONS)})"
            )
        sections[name] = _section(name, _SECTIONS[name], table, source)
    scenario = Scenario(**sections, source=source)
    for i, start in enumerate(scenario.fleet.start_ned):
        if not scenario.search.contains(start):
            raise ScenarioError(
                f"{source}: [fleet] start_ned[{i}]: {list(start)} lies outside the search volume"
            )
    return scenario


def scenario_to_dict(scenario: Scenario) -> dict[str, dict[str, Any]]:
    """The scenario as the tables of its TOML file (unset optional keys left out), so
    that ``parse_scenario(scenario_to_dict(s), source)`` gives ``s`` back."""
    out: dict[str, dict[str, Any]] = {}
    for name in _SECTIONS:
        section = getattr(scenario, name)
        out[name] = {
            f.name: _plain(getattr(section, f.name))
            for f in fields(section)
            if getattr(section, f.name) is not None
        }
    return out


def _plain(value: Any) -> Any:
    return [_plain(v) for v in value] if isinstance(value, tuple) else value


def load_scenario(name_or_path: str) -> Scenario:
    """Load a built-in scenario (:data:`BUILT_IN_SCENARIOS`) or a TOML file; raises
    :class:`ScenarioError` if bad."""
    if name_or_path in BUILT_IN_SCENARIOS:
        path = f"scenarios/{name_or_path}.toml"
        text = resources.files("protocol").joinpath(path).read_text("utf-8")
        source = name_or_path
    else:
        path = Path(name_or_path)
        try:
            text = path.read_text("utf-8")
        except OSError as exc:
            raise ScenarioError(f"{name_or_path}: cannot read scenario: {exc.strerror}") from None
        source = str(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    return parse_scenario(data, source)
