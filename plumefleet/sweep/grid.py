"""The grid of a sweep: every (scenario, noise, planner, seed) case, and the scenario each
one flies.

A case's scenario is the named one (a built-in name or a TOML file) with its sensor's relative
noise replaced by the case's, and, for the unsteady (filament) plume, the plume's own seed set
to the case's seed, so that each seed is another realisation of the meandering wind (the
planner's seed, the sensors' noise and the start positions of ``plumefleet run --seed`` take
it too).
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from protocol.scenario import BUILT_IN_SCENARIOS, PLANNER_NAMES, Scenario, load_scenario

__all__ = ["KINDS", "SweepCase", "SweepError", "build_grid", "case_scenario", "parse_noises",
           "parse_planners", "parse_scenarios", "parse_seeds"]  # fmt: skip

KINDS = ("model", "mission")  # the fast fleet model, or real sitl missions in lockstep
Kind = Literal["model", "mission"]


class SweepError(ValueError):
    """A grid that cannot be run (a bad option or scenario); the message says why in a line."""


@dataclass(frozen=True, slots=True)
class SweepCase:
    """One search of the grid.

    scenario : the label the table shows (e.g. ``paper``, ``moved 3D``).
    spec : the scenario as ``load_scenario`` takes it (a built-in name or an absolute path).
    noise : the sensor's relative noise (a fraction: 0.01 is 1 %).
    planner : the planner's name (gcs/planners/).
    seed : the seed of the planner, the sensors, the starts (and an unsteady plume).
    kind : ``model`` (gcs-side code on the fleet model) or ``mission`` (a real run).
    """

    scenario: str
    spec: str
    noise: float
    planner: str
    seed: int
    kind: Kind = "model"

    @property
    def key(self) -> tuple[str, float, str, int, str]:
        """What tells two cases apart (a table's row is found again by it)."""
        return self.scenario, self.noise, self.planner, self.seed, self.kind


def case_scenario(case: SweepCase) -> Scenario:
    """The scenario ``case`` flies (its noise; an unsteady plume's seed); raises
    protocol.scenario.ScenarioError."""
    s = load_scenario(case.spec)
    s = dataclasses.replace(s, sensor=dataclasses.replace(s.sensor, noise_rel=case.noise))
    if s.plume.model == "filament":
        s = dataclasses.replace(s, plume=dataclasses.replace(s.plume, seed=case.seed))
    return s


def parse_scenarios(text: str) -> list[tuple[str, str]]:
    """``paper,unsteady,moved 3D=scenarios/elsewhere-3d.toml``: (label, spec) pairs; a file's
    label is its stem unless ``LABEL=`` names it. Raises SweepError for a scenario that
    does not load, or a label given twice."""
    out: list[tuple[str, str]] = []
    for item in _items(text, "--scenarios"):
        label, _, spec = item.rpartition("=")
        spec = spec.strip()
        if spec not in BUILT_IN_SCENARIOS:
            spec = str(Path(spec).resolve())
        label = label.strip() or (spec if spec in BUILT_IN_SCENARIOS else Path(spec).stem)
        try:
            load_scenario(spec)
        except ValueError as exc:
            raise SweepError(f"--scenarios: {exc}") from None
        if label in (lb for lb, _ in out):
            raise SweepError(f"--scenarios: the label {label!r} is given twice")
        out.append((label, spec))
    return out


def parse_planners(text: str) -> list[str]:
    """``pso-gc,gradient``: the planners' names; raises SweepError for an unknown one."""
    names = _items(text, "--planners")
    for name in names:
        if name not in PLANNER_NAMES:
            raise SweepError(f"--planners: unknown planner {name!r} "
                             f"(known: {', '.join(PLANNER_NAMES)})")  # fmt: skip
    return list(dict.fromkeys(names))


def parse_seeds(text: str) -> list[int]:
    """``0-9`` (inclusive), ``0,3,7`` or a mix: the seeds, each once; raises SweepError."""
    seeds: list[int] = []
    for item in _items(text, "--seeds"):
        found = re.fullmatch(r"(\d+)(?:-(\d+))?", item)
        if found is None:
            raise SweepError(f"--seeds: {item!r} is not a seed (N) or a range (A-B)")
        first, last = int(found[1]), int(found[2] or found[1])
        if last < first:
            raise SweepError(f"--seeds: the range {item!r} runs backwards")
        seeds += range(first, last + 1)
    return list(dict.fromkeys(seeds))


def parse_noises(text: str) -> list[float]:
    """``0,0.01,0.05``: relative noises, each in [0, 1); raises SweepError."""
    noises: list[float] = []
    for item in _items(text, "--noises"):
        try:
            noise = float(item)
        except ValueError:
            raise SweepError(f"--noises: {item!r} is not a number") from None
        if not (math.isfinite(noise) and 0.0 <= noise < 1.0):
            raise SweepError(f"--noises: {item!r} must be a fraction in [0, 1) (0.01 is 1 %)")
        noises.append(noise)
    return list(dict.fromkeys(noises))


def build_grid(scenarios: list[tuple[str, str]], noises: list[float], planners: list[str],
               seeds: list[int], kind: Kind = "model") -> list[SweepCase]:  # fmt: skip
    """Every case, scenario-major (then noise, planner, seed)."""
    return [SweepCase(label, spec, noise, planner, seed, kind)
            for label, spec in scenarios for noise in noises for planner in planners
            for seed in seeds]  # fmt: skip


def _items(text: str, option: str) -> list[str]:
    items = [item.strip() for item in text.split(",")]
    if not all(items):
        raise SweepError(f"{option}: an empty item in {text!r}")
    return items
