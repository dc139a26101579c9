"""What every planner is to the mission: an observation in, targets out.

The mission (and the benchmark's fleet model) builds one :class:`Observation` per planning
period from the swarm's reported positions, realised displacements and gas readings, calls
:meth:`Planner.step` and flies the targets it returns through the separation guard. It
knows nothing else about the planner: the few things it reads back (the best reading so far,
where the planner believes the maximum is, which drone the guard may let close in, whether
the planner's own stopping rule holds) are the properties of :class:`Planner`.

:class:`BestReadings` is the memory of the best reading each drone took, which every planner
keeps the same way (it is the personal and global best of PSO, Algorithm 1 lines 5-9).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["BestReadings", "Observation", "Planner"]


@dataclass(frozen=True, slots=True)
class Observation:
    """One planning period's view of the swarm (NED mission frame, m; sim time, s).

    Attributes
    ----------
    t : sim time of this planning step, s.
    positions : (N, 3) where each drone is now.
    velocities : (N, 3) each drone's realised displacement over the last period, m per
        period (V(t) of (3.7); zero at the first step).
    readings : (N,) each drone's best gas reading of the period (-inf: none, or its sensor
        is judged faulty).
    reading_positions : (N, 3) where each of those best readings was taken.
    active : (N,) bool, drones in the swarm; the rows of the others are kept but not flown.
    sample_points, sample_values, sample_drones : every healthy reading of the period,
        (M, 3) where, (M,) what, (M,) which drone's (index into the N rows).
    """

    t: float
    positions: np.ndarray
    velocities: np.ndarray
    readings: np.ndarray
    reading_positions: np.ndarray
    active: np.ndarray
    sample_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    sample_values: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sample_drones: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    @classmethod
    def from_readings(
        cls,
        t: float,
        positions: np.ndarray,
        velocities: np.ndarray,
        readings: np.ndarray,
        active: np.ndarray,
    ) -> Observation:
        """One reading per drone, taken where it is (the thesis' simulation)."""
        pos = np.asarray(positions, float)
        vals = np.asarray(readings, float)
        ok = np.isfinite(vals)
        return cls(
            t,
            pos,
            np.asarray(velocities, float),
            vals,
            pos,
            np.asarray(active, bool),
            pos[ok],
            vals[ok],
            np.flatnonzero(ok),
        )


class BestReadings:
    """The best reading each of ``n`` drones ever took and where (Algorithm 1, lines 5-9).

    ``best_val[i]`` is -inf until drone i reports a finite reading; its ``best_pos`` is then
    where it is (no pull)."""

    def __init__(self, n: int) -> None:
        self.best_pos = np.zeros((n, 3))
        self.best_val = np.full(n, -np.inf)

    def observe(self, positions: np.ndarray, fitness: np.ndarray, active: np.ndarray) -> None:
        """Keep each active drone's reading when it beats its best (``positions``: where
        each reading was taken)."""
        better = active & (fitness > self.best_val)
        self.best_val[better] = fitness[better]
        self.best_pos[better] = positions[better]
        unknown = ~np.isfinite(self.best_val)
        self.best_pos[unknown] = positions[unknown]

    def forget(self, index: int) -> None:
        """Drop drone ``index``'s best (its sensor was found faulty: it may have lied)."""
        self.best_val[index] = -np.inf

    @property
    def gbest(self) -> tuple[np.ndarray, float]:
        """The best position ever measured and its reading."""
        i = int(np.argmax(self.best_val))
        return self.best_pos[i].copy(), float(self.best_val[i])

    @property
    def holder(self) -> int | None:
        """Index of the drone that took the best reading (None before any)."""
        return int(np.argmax(self.best_val)) if np.isfinite(self.best_val).any() else None


class Planner(ABC):
    """A search strategy: the next target of every drone from an :class:`Observation`.

    Subclasses get ``self.memory`` (:class:`BestReadings`), the search box ``self.lo``,
    ``self.hi`` (NED m) and a seeded ``self.rng``, and implement :meth:`plan`. Targets stay
    inside the box; an inactive drone's row is its position.
    """

    name: str = ""

    def __init__(
        self,
        min_ned: tuple[float, float, float],
        max_ned: tuple[float, float, float],
        n: int,
        seed: int = 0,
    ) -> None:
        self.lo = np.asarray(min_ned, float)
        self.hi = np.asarray(max_ned, float)
        self.free = self.hi - self.lo > 1e-9  # the axes the search box lets drones move on
        self.n = n
        self.rng = np.random.default_rng(seed)
        self.memory = BestReadings(n)
        self.iteration = 0

    def step(self, obs: Observation) -> np.ndarray:
        """One planning step: remember the best readings, then :meth:`plan`; returns (N, 3)
        targets inside the search box (inactive rows: their positions)."""
        self.iteration += 1
        self.memory.observe(obs.reading_positions, obs.readings, obs.active)
        targets = np.clip(self.plan(obs), self.lo, self.hi)
        return np.where(obs.active[:, None], targets, obs.positions)

    @abstractmethod
    def plan(self, obs: Observation) -> np.ndarray:
        """(N, 3) wanted targets, NED m (clipped to the box by :meth:`step`)."""

    def forget(self, index: int) -> None:
        """Drone ``index``'s sensor was judged faulty: drop what it measured."""
        self.memory.forget(index)

    @property
    def gbest(self) -> tuple[np.ndarray, float]:
        """The best reading so far and where it was taken (NED m)."""
        return self.memory.gbest

    @property
    def gbest_holder(self) -> int | None:
        """Index of the drone that took :attr:`gbest`."""
        return self.memory.holder

    @property
    def estimate(self) -> np.ndarray:
        """Where the planner believes the maximum is (NED m): the swarm gathers here when
        it has converged. Default: :attr:`gbest`'s position."""
        return self.gbest[0]

    @property
    def leader(self) -> int | None:
        """The drone the separation guard lets come within half the separation of the
        others (it searches the last metre around the best point); default the holder."""
        return self.gbest_holder

    @property
    def settled(self) -> bool:
        """The planner's own stopping rule (the mission also asks for a stalled best and a
        gathered swarm); default: no rule of its own."""
        return True

    def state_dict(self) -> dict[str, Any]:
        """Everything that changes while the planner runs, JSON-able (lists, floats, ints;
        -inf for a best not known yet), for gcs/checkpoint.py: the name, iteration, random
        generator, best readings and the subclass's own :meth:`_state`."""
        return {
            "name": self.name,
            "iteration": self.iteration,
            "rng": self.rng.bit_generator.state,
            "best_pos": self.memory.best_pos.tolist(),
            "best_val": self.memory.best_val.tolist(),
            "own": self._state(),
        }

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output into a planner made with the same settings
        and size; ValueError (one line) on another planner's state, a missing key or a size
        that does not fit."""
        if state.get("name") != self.name:
            raise ValueError(f"planner state is {state.get('name')!r}'s, not {self.name!r}'s")
        try:
            best_pos = np.array(state["best_pos"], float).reshape(self.n, 3)
            best_val = np.array(state["best_val"], float).reshape(self.n)
            self._load(state["own"])
            self.rng.bit_generator.state = state["rng"]
            self.iteration = int(state["iteration"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{self.name} state does not fit {self.n} drones: {exc!r}") from None
        self.memory.best_pos[:], self.memory.best_val[:] = best_pos, best_val

    def _state(self) -> dict[str, Any]:
        """The subclass's own changing state (JSON-able)."""
        return {}

    def _load(self, own: dict[str, Any]) -> None:
        """Restore :meth:`_state`'s output (raise KeyError, TypeError or ValueError if bad)."""
        if own:
            raise ValueError(f"unexpected state keys {sorted(own)}")
