"""Particle swarm optimisation with Morse-potential collision avoidance (thesis 3.4).

Pure code: arrays in, arrays out, a seeded random generator; no MAVLink, no clock.

Reading of Table 4.5 (ERRATA.md): ``k_p`` and ``k_c`` are not defined by the thesis. We read
them as a decaying inertia ``a_k = k_p * k_c^(k-1)`` for iteration k = 1, 2, ... (1.1 at
the first iteration, below 0.1 after 16): the swarm explores first and then settles, which a
constant inertia of 0.6 or more does not do with drones that overshoot their targets.
``c = [1.5 1.5]`` are b1, b2 of (3.7); alpha, beta and rs belong to the Morse term (3.4).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from gcs.planners.base import BestReadings, Observation, Planner
from protocol.scenario import PsoSection

__all__ = ["LEADER_SEARCH_FLOOR_M", "ParticleSwarm", "PsoPlanner", "inertia", "morse_repulsion"]

# The leader's search radius never shrinks below this (m): about how far a drone flown by the
# PD loop, one period per target, among neighbours the guard holds off, lands from where it
# was sent. A radius far below it searches only the drone's own placement error, always on
# the side the drone came from: the best stops improving a metre or more from the maximum
# of a broad plume (the paper's sigma_y 30 m) and the stall rule ends the search there.
LEADER_SEARCH_FLOOR_M = 0.25


def inertia(settings: PsoSection, iteration: int) -> float:
    """a of (3.7) at iteration k >= 1: ``k_p * k_c^(k-1)``."""
    return settings.inertia_kp * settings.inertia_kc ** (iteration - 1)


def morse_repulsion(positions: np.ndarray, alpha: float, beta: float, rs: float) -> np.ndarray:
    """Repulsion on every particle from all others closer than ``rs``, (3.4)-(3.5).

    (3.4) prints the Morse *potential* ``U_ij = alpha (exp(-beta r) - exp(-beta rs))`` for
    r < rs (0 beyond). The repulsion is its negative gradient with respect to particle i:
    ``-dU/dr * (x_i - x_j)/r = alpha beta exp(-beta r) (x_i - x_j)/r``, pointing away from j;
    (3.5) sums it over j. Coincident particles push apart along a fixed axis.

    Parameters
    ----------
    positions : (N, 3) NED positions, m.

    Returns
    -------
    (N, 3) displacement to add to each particle's next position, m.
    """
    n = positions.shape[0]
    out = np.zeros_like(positions, dtype=float)
    for i in range(n):
        diff = positions[i] - positions
        dist = np.linalg.norm(diff, axis=1)
        close = (dist < rs) & (np.arange(n) != i)
        if not close.any():
            continue
        d = dist[close]
        direction = np.where(
            d[:, None] > 1e-9, diff[close] / np.maximum(d, 1e-9)[:, None], [[0.0, 1.0, 0.0]]
        )
        out[i] = (alpha * beta * np.exp(-beta * d)[:, None] * direction).sum(axis=0)
    return out


class ParticleSwarm:
    """The swarm's memory (personal and global bests) and its update rule.

    Each particle is a drone; its position is where the drone really is and its fitness the
    concentration it measured there, both supplied by the caller every iteration.
    """

    def __init__(
        self,
        settings: PsoSection,
        min_ned: tuple[float, float, float],
        max_ned: tuple[float, float, float],
        n: int,
        seed: int = 0,
    ) -> None:
        """``settings``: the scenario's [pso] section (Table 4.5 and ours, documented
        there); ``min_ned``, ``max_ned``: the search box (NED, m); ``n`` particles."""
        self.settings = settings
        self.rng = np.random.default_rng(seed)
        self.iteration = 0
        self.memory = BestReadings(n)
        self.velocity = np.zeros((n, 3))
        self._lo = np.asarray(min_ned, float)
        self._hi = np.asarray(max_ned, float)
        self.search_radius = settings.leader_search_m
        self._leader_best = -np.inf
        self._successes = 0
        self._failures = 0

    @property
    def best_pos(self) -> np.ndarray:
        """(N, 3) each particle's personal best position (P1 of (3.7))."""
        return self.memory.best_pos

    @property
    def best_val(self) -> np.ndarray:
        """(N,) each particle's personal best fitness."""
        return self.memory.best_val

    @property
    def gbest(self) -> tuple[np.ndarray, float]:
        """The best position ever measured and its fitness."""
        return self.memory.gbest

    def observe(self, positions: np.ndarray, fitness: np.ndarray, active: np.ndarray) -> None:
        """Update personal bests from this iteration's measurements (Algorithm 1, lines 5-9).
        A particle with no finite fitness yet has its personal best where it is (no pull)."""
        self.memory.observe(positions, fitness, active)

    def forget(self, index: int) -> None:
        """Drop particle ``index``'s personal best (its sensor was found faulty: what it
        measured may be false); it is known again from its next finite fitness."""
        self.memory.forget(index)

    def state_dict(self) -> dict[str, Any]:
        """Everything that changes while the swarm runs, as plain lists, floats and ints
        (-inf for a best not known yet): iteration, personal bests (NED m, Q's unit),
        velocities (m per period), the leader's search radius and its counters, and the
        random generator's state. :meth:`load_state` of a swarm made with the same settings
        and size continues exactly where this one is (gcs/checkpoint.py)."""
        return {
            "iteration": self.iteration,
            "best_pos": self.best_pos.tolist(),
            "best_val": self.best_val.tolist(),
            "velocity": self.velocity.tolist(),
            "search_radius": self.search_radius,
            "leader_best": self._leader_best,
            "successes": self._successes,
            "failures": self._failures,
            "rng": self.rng.bit_generator.state,
        }

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output; ValueError (one line) when a key is missing
        or the arrays do not fit this swarm's size."""
        n = len(self.best_val)
        try:
            best_pos = np.array(state["best_pos"], float).reshape(n, 3)
            best_val = np.array(state["best_val"], float).reshape(n)
            velocity = np.array(state["velocity"], float).reshape(n, 3)
            self.rng.bit_generator.state = state["rng"]
            self.iteration = int(state["iteration"])
            self.search_radius = float(state["search_radius"])
            self._leader_best = float(state["leader_best"])
            self._successes, self._failures = int(state["successes"]), int(state["failures"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"PSO state does not fit a swarm of {n}: {exc!r}") from None
        self.memory.best_pos, self.memory.best_val, self.velocity = best_pos, best_val, velocity

    def _adapt_search_radius(self, leader_best: float) -> None:
        if leader_best > self._leader_best:
            self._successes, self._failures = self._successes + 1, 0
        else:
            self._successes, self._failures = 0, self._failures + 1
        self._leader_best = max(self._leader_best, leader_best)
        if self._successes >= 3:
            self.search_radius = min(2.0 * self.search_radius, 4.0 * self.settings.leader_search_m)
            self._successes = 0
        elif self._failures >= 3:
            self.search_radius = max(0.5 * self.search_radius, LEADER_SEARCH_FLOOR_M)
            self._failures = 0

    def neighbourhood_best(self, positions: np.ndarray, active: np.ndarray) -> np.ndarray:
        """P2 of (3.7) for every particle: the global best, or the local best within l."""
        known = active & np.isfinite(self.best_val)
        if self.settings.neighbourhood == "global" or not known.any():
            return np.repeat(self.gbest[0][None, :], len(positions), axis=0)
        out = np.empty_like(positions)
        for i in range(len(positions)):
            near = known & (
                np.linalg.norm(positions - positions[i], axis=1) <= self.settings.scope_l
            )
            near[i] = near[i] or known[i]
            candidates = np.flatnonzero(near) if near.any() else np.flatnonzero(known)
            out[i] = self.best_pos[candidates[np.argmax(self.best_val[candidates])]]
        return out

    def step(
        self,
        positions: np.ndarray,
        fitness: np.ndarray,
        active: np.ndarray,
        realised_velocity: np.ndarray | None = None,
        sample_positions: np.ndarray | None = None,
    ) -> np.ndarray:
        """One iteration: (3.7), the velocity limit, (3.8), Morse repulsion, clamping.

        Parameters
        ----------
        positions : (N, 3) where each drone is now, NED m.
        fitness : (N,) each drone's fitness: its best gas reading of the last period.
        active : (N,) bool; inactive particles keep their memory and get no new target.
        sample_positions : (N, 3) where each of those readings was taken (default:
            ``positions``); personal bests remember these points.
        realised_velocity : (N, 3) each drone's displacement over the last period, used as
            V(t) of (3.7) (a drone rarely lands exactly on its last target); None uses the
            last planned velocity.

        Returns
        -------
        (N, 3) new target positions, NED m (rows of inactive particles are their positions).
        """
        s = self.settings
        self.iteration += 1
        self.observe(positions if sample_positions is None else sample_positions, fitness, active)
        p2 = self.neighbourhood_best(positions, active)
        v_prev = self.velocity if realised_velocity is None else realised_velocity
        r1 = self.rng.random(positions.shape)
        r2 = self.rng.random(positions.shape)
        v = (
            inertia(s, self.iteration) * v_prev
            + s.b1 * r1 * (self.best_pos - positions)
            + s.b2 * r2 * (p2 - positions)
        )
        if s.leader_search_m > 0.0 and np.isfinite(self.best_val).any():
            leader = int(np.argmax(np.where(active, self.best_val, -np.inf)))
            self._adapt_search_radius(float(self.best_val[leader]))
            free = (self._hi - self._lo > 1e-9).astype(float)
            jitter = self.search_radius * (1.0 - 2.0 * self.rng.random(3)) * free
            v[leader] = self.best_pos[leader] - positions[leader] + jitter
        speed = np.linalg.norm(v, axis=1)
        too_fast = speed > s.velocity_max
        v[too_fast] *= (s.velocity_max / speed[too_fast])[:, None]
        targets = positions + v
        targets[active] += morse_repulsion(positions[active], s.morse_alpha, s.morse_beta, s.rs)
        targets = np.clip(targets, self._lo, self._hi)
        self.velocity = np.where(active[:, None], targets - positions, 0.0)
        return np.where(active[:, None], targets, positions)


class PsoPlanner(Planner):
    """:class:`ParticleSwarm` behind the planner interface: ``pso`` is the thesis' (3.7)-(3.8)
    with Morse repulsion (``leader_search_m`` forced to 0), ``pso-gc`` the same with the
    global-best particle's own search (guaranteed-convergence PSO) from the settings."""

    def __init__(
        self,
        settings: PsoSection,
        min_ned: tuple[float, float, float],
        max_ned: tuple[float, float, float],
        n: int,
        seed: int = 0,
        guaranteed_convergence: bool = True,
    ) -> None:
        super().__init__(min_ned, max_ned, n, seed)
        if not guaranteed_convergence:
            settings = dataclasses.replace(settings, leader_search_m=0.0)
        self.name = "pso-gc" if guaranteed_convergence else "pso"
        self.swarm = ParticleSwarm(settings, min_ned, max_ned, n, seed)
        self.memory = self.swarm.memory

    def _state(self) -> dict[str, Any]:
        return self.swarm.state_dict()

    def _load(self, own: dict[str, Any]) -> None:
        self.swarm.load_state(own)
        self.memory = self.swarm.memory

    def plan(self, obs: Observation) -> np.ndarray:
        """:meth:`ParticleSwarm.step` (the personal bests it updates are ``self.memory``)."""
        return self.swarm.step(obs.positions, obs.readings, obs.active, obs.velocities,
                               obs.reading_positions)  # fmt: skip
