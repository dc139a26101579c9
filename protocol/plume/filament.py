"""An unsteady plume: filaments (puffs) in a meandering wind, in the manner of Farrell et al.
(2002), "Filament-based atmospheric dispersion model to achieve short time-scale structure of
odor plumes", Environmental Fluid Mechanics 2, 143-169.

The model, in the NED mission frame (the stack's base at ``source_ned``, its outlet H above):

- Filaments leave the outlet at ``release_rate_hz`` (filament j at ``tau_j = j / rate`` s of
  sim time, from t = 0), each carrying the mass ``Q / rate``, so the source still emits Q per
  second and Q keeps its meaning.
- The wind is uniform in space, of speed U (``wind_speed``), blowing toward
  ``wind_to_deg + theta(t)``: the direction meanders as a first-order Gauss-Markov
  (Ornstein-Uhlenbeck) process of stationary standard deviation ``meander_sigma_deg`` and time
  constant ``meander_tau_s``, drawn in the exact discrete form
  ``theta_{k+1} = phi theta_k + sigma sqrt(1 - phi^2) xi_k``, ``phi = exp(-step/tau)``, once per
  internal step ``step_s`` from its own generator seeded by ``seed``. Every filament moves with
  that wind; its centre is the outlet plus the wind's displacement since its release.
- A filament's kernel is an isotropic Gaussian whose variance grows by diffusion,
  ``s^2(a) = filament_sigma_m^2 + 2 K a`` at age a (K = ``diffusivity_m2_s``), normalised to
  the filament's mass: ``m / ((2 pi)^(3/2) s^3) exp(-r^2 / 2 s^2)``; with ``reflection`` an image
  filament below the ground (at d = the stack base's level) adds the reflected part, so the
  mass above ground stays m. Filaments older than ``lifetime_s`` are dropped, which bounds
  their number to ``rate x lifetime``.
- The concentration is the sum of the kernels. At sim time t the field is that of the state
  at the step at or before t (step k = floor(t / step)), so it is a function of (scenario,
  seed, t) alone: every vehicle process and the ground station get the same value at the same
  sim time, however often and in whatever order they sample it.

The time-averaged field (:meth:`FilamentPlume.mean_concentration`) is the expectation over the
meander: Q times the integral over age of each filament's kernel convolved with the Gaussian
(moment-matched) distribution of its displacement. With the OU correlation
``rho(tau) = exp(-tau/T)`` and ``theta ~ N(0, sigma^2)``, ``E cos theta = exp(-sigma^2/2)`` and

  ``Var_crosswind(a) = 2 U^2 int_0^a (a - tau) exp(-sigma^2) sinh(sigma^2 rho(tau)) dtau``
  ``Var_downwind(a)  = 2 U^2 int_0^a (a - tau) exp(-sigma^2) (cosh(sigma^2 rho(tau)) - 1) dtau``

(for small sigma the first is Taylor's ``2 U^2 sigma^2 T^2 (a/T - 1 + exp(-a/T))``). Far enough
downwind for the plume to be slender this is the Gaussian plume (3.6) with
``sigma_y^2 = s^2(a) + Var_crosswind(a)``, ``sigma_z = s(a)`` and U replaced by the mean
downwind speed ``U exp(-sigma^2/2)``, at the age ``a = x / (U exp(-sigma^2/2))``
(:meth:`FilamentPlume.gaussian_at`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from protocol.plume.field import box_maximum, plume_frame
from protocol.plume.gaussian import GaussianPlume
from protocol.scenario import FILAMENT_DEFAULTS, filament_problems

__all__ = ["FilamentPlume"]

_CHUNK_STEPS = 4096  # the meander is drawn in chunks of this many steps, whoever asks
_PAIR_BUDGET = 2_000_000  # point x filament (or age node) pairs evaluated at once
_INV_2PI_3_2 = (2.0 * math.pi) ** -1.5


@dataclass(eq=False)
class FilamentPlume:
    """The filament plume (module docstring); attributes as the scenario's ``[plume]`` keys.

    Units: Q (any mass unit per s; concentrations in that unit per m^3), ``wind_speed`` m/s,
    ``stack_height`` m, ``source_ned`` m, ``wind_to_deg`` degrees clockwise from north (toward),
    ``release_rate_hz`` 1/s, ``filament_sigma_m`` m, ``diffusivity_m2_s`` m^2/s,
    ``meander_sigma_deg`` degrees, ``meander_tau_s`` s, ``lifetime_s`` s, ``step_s`` s.
    """

    model = "filament"
    truth = "time-averaged field"  # true_maximum is of mean_concentration (summary true_max_of)

    q: float = 20.0
    wind_speed: float = 3.0
    stack_height: float = 20.0
    source_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wind_to_deg: float = 0.0
    reflection: bool = False
    release_rate_hz: float = float(FILAMENT_DEFAULTS["release_rate_hz"])
    filament_sigma_m: float = float(FILAMENT_DEFAULTS["filament_sigma_m"])
    diffusivity_m2_s: float = float(FILAMENT_DEFAULTS["diffusivity_m2_s"])
    meander_sigma_deg: float = float(FILAMENT_DEFAULTS["meander_sigma_deg"])
    meander_tau_s: float = float(FILAMENT_DEFAULTS["meander_tau_s"])
    lifetime_s: float = float(FILAMENT_DEFAULTS["lifetime_s"])
    step_s: float = float(FILAMENT_DEFAULTS["step_s"])
    seed: int = int(FILAMENT_DEFAULTS["seed"])
    # the wind's displacement W_k (n, e) from t = 0 to step k, and the direction per step
    _w: np.ndarray = field(init=False, repr=False)
    _theta: np.ndarray = field(init=False, repr=False)
    _rng: np.random.Generator = field(init=False, repr=False)
    _ages: np.ndarray | None = field(default=None, init=False, repr=False)
    _last: tuple[int, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = field(
        default=None, init=False, repr=False
    )  # the latest step's state, for the many readings that fall in one step

    def __post_init__(self) -> None:
        problems = filament_problems(self)
        for name in ("q", "wind_speed"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0.0):
                problems[name] = "must be positive"
        if not (math.isfinite(self.stack_height) and self.stack_height >= 0.0):
            problems["stack_height"] = "must be >= 0"
        if problems:
            name, reason = next(iter(problems.items()))
            raise ValueError(f"plume {name}: {reason}")
        self._rng = np.random.default_rng(self.seed)
        sigma = math.radians(self.meander_sigma_deg)
        self._theta = np.array([sigma * self._rng.standard_normal()])  # stationary start
        self._w = np.zeros((1, 2))

    @classmethod
    def from_section(cls, section: Any) -> FilamentPlume:
        """From a scenario's ``[plume]`` section; filament keys it leaves unset (None) take
        :data:`FILAMENT_DEFAULTS`."""
        names = {f.name for f in fields(cls) if f.init}
        values = {n: getattr(section, n) for n in names if getattr(section, n, None) is not None}
        return cls(**values)

    # -- the meander ---------------------------------------------------------------------------
    def _extend(self, k: int) -> None:
        """Draw the meander up to step ``k`` (whole chunks, so the draws never depend on who
        asked for which time)."""
        while len(self._w) <= k:
            sigma = math.radians(self.meander_sigma_deg)
            phi = math.exp(-self.step_s / self.meander_tau_s)
            xi = self._rng.standard_normal(_CHUNK_STEPS)
            theta = np.empty(_CHUNK_STEPS + 1)
            theta[0] = self._theta[-1]
            kick = sigma * math.sqrt(1.0 - phi * phi)
            for i in range(_CHUNK_STEPS):
                theta[i + 1] = phi * theta[i] + kick * xi[i]
            heading = math.radians(self.wind_to_deg) + theta[:-1]
            moves = self.wind_speed * self.step_s * np.stack([np.cos(heading), np.sin(heading)], 1)
            self._w = np.concatenate([self._w, self._w[-1] + np.cumsum(moves, axis=0)])
            self._theta = np.concatenate([self._theta, theta[1:]])

    def _step_of(self, t_s: float) -> int:
        if not (math.isfinite(t_s) and t_s >= 0.0):
            raise ValueError(f"filament plume: sim time must be finite and >= 0, got {t_s!r}")
        return math.floor(t_s / self.step_s + 1e-9)

    def wind_direction_deg(self, t_s: float) -> float:
        """The direction the wind blows toward at sim time ``t_s`` (degrees from north)."""
        k = self._step_of(t_s)
        self._extend(k)
        return self.wind_to_deg + math.degrees(float(self._theta[k]))

    def filaments(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The filaments alive at sim time ``t_s`` (the state at the step at or before it):
        their centres (N, 3), NED m, and kernel sigmas (N,), m, oldest first."""
        centres, sigmas, _ = self._state(t_s)
        return centres.copy(), sigmas.copy()

    def _state(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = self._step_of(t_s)
        if self._last is None or self._last[0] != k:
            self._last = (k, self._state_at_step(k))
        return self._last[1]

    def _state_at_step(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self._extend(k)
        t_k = k * self.step_s
        rate = self.release_rate_hz
        first = max(0, math.floor((t_k - self.lifetime_s) * rate + 1e-9) + 1)
        last = math.floor(t_k * rate + 1e-9)
        tau = np.arange(first, last + 1) / rate
        age = np.maximum(t_k - tau, 0.0)
        m = np.clip(np.floor(tau / self.step_s + 1e-9).astype(np.int64), 0, k)
        heading = math.radians(self.wind_to_deg) + self._theta[m]
        w_release = self._w[m] + (tau - m * self.step_s)[:, None] * self.wind_speed * np.stack(
            [np.cos(heading), np.sin(heading)], 1
        )
        centres = np.empty((len(tau), 3))
        centres[:, :2] = np.asarray(self.source_ned[:2]) + self._w[k] - w_release
        centres[:, 2] = self.source_ned[2] - self.stack_height
        sigmas = np.sqrt(self.filament_sigma_m**2 + 2.0 * self.diffusivity_m2_s * age)
        return centres, sigmas, age

    # -- the field -----------------------------------------------------------------------------
    def concentration_at(self, points_ned: np.ndarray, t_s: float) -> np.ndarray:
        """The concentration (unit of Q per m^3) at (..., 3) NED points, m, at sim time
        ``t_s`` (s): the sum of the filaments' kernels (plus their images with reflection)."""
        pts = np.asarray(points_ned, dtype=float)
        flat = pts.reshape(-1, 3)
        centres, sigmas, _ = self._state(t_s)
        out = np.zeros(len(flat))
        if len(centres):
            mass = self.q / self.release_rate_hz
            amp = mass * _INV_2PI_3_2 / sigmas**3
            inv2s2 = 0.5 / sigmas**2
            image_d = 2.0 * self.source_ned[2] - centres[:, 2]  # mirrored in the ground
            rows = max(1, _PAIR_BUDGET // len(centres))
            for i in range(0, len(flat), rows):
                p = flat[i : i + rows]
                h2 = (p[:, None, 0] - centres[:, 0]) ** 2 + (p[:, None, 1] - centres[:, 1]) ** 2
                kern = np.exp(-(h2 + (p[:, None, 2] - centres[:, 2]) ** 2) * inv2s2)
                if self.reflection:
                    kern += np.exp(-(h2 + (p[:, None, 2] - image_d) ** 2) * inv2s2)
                out[i : i + rows] = kern @ amp
        return out.reshape(pts.shape[:-1])

    def concentration(self, n: float, e: float, d: float, t_s: float) -> float:
        """:meth:`concentration_at` at one NED point (m) at sim time ``t_s`` (s)."""
        return float(self.concentration_at(np.array([n, e, d]), t_s))

    # -- the time-averaged field ---------------------------------------------------------------
    @property
    def mean_downwind_speed(self) -> float:
        """U E[cos theta] = U exp(-sigma^2 / 2), m/s: how fast filaments move downwind."""
        return self.wind_speed * math.exp(-0.5 * math.radians(self.meander_sigma_deg) ** 2)

    def _age_nodes(self) -> np.ndarray:
        """Ages (s) for the quadrature over [0, lifetime]: fine against a filament's passage
        (s0 / U) and the meander's time constant."""
        h = min(
            self.filament_sigma_m / (2.0 * self.wind_speed),
            self.meander_tau_s / 20.0,
            self.lifetime_s / 50.0,
        )
        return np.linspace(0.0, self.lifetime_s, min(20_000, math.ceil(self.lifetime_s / h)) + 1)

    def displacement_variances(self, ages_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(downwind, crosswind) variances (m^2) of a filament's displacement at the ages
        ``ages_s`` (s), from the meander (module docstring; exact moments of the OU
        direction, integrated by the trapezoid rule on a grid fine against its time constant)."""
        ages = np.asarray(ages_s, dtype=float)
        s2 = math.radians(self.meander_sigma_deg) ** 2
        oldest = float(ages.max(initial=0.0))
        nodes = min(200_001, max(4001, math.ceil(20.0 * oldest / self.meander_tau_s) + 1))
        grid = np.linspace(0.0, oldest, nodes)
        rho = np.exp(-grid / self.meander_tau_s)
        out = []
        for f in (np.exp(-s2) * (np.cosh(s2 * rho) - 1.0), np.exp(-s2) * np.sinh(s2 * rho)):
            f0 = _cumulative_trapezoid(f, grid)
            f1 = _cumulative_trapezoid(grid * f, grid)
            v = 2.0 * self.wind_speed**2 * (grid * f0 - f1)
            out.append(np.interp(ages, grid, v))
        return out[0], out[1]

    def _mean_kernel_terms(self) -> tuple[np.ndarray, ...]:
        if self._ages is None:
            self._ages = self._age_nodes()
        a = self._ages
        s2 = self.filament_sigma_m**2 + 2.0 * self.diffusivity_m2_s * a
        var_x, var_y = self.displacement_variances(a)
        sx, sy, sz = np.sqrt(s2 + var_x), np.sqrt(s2 + var_y), np.sqrt(s2)
        weights = np.full(len(a), a[1] - a[0])
        weights[[0, -1]] *= 0.5
        amp = self.q * weights * _INV_2PI_3_2 / (sx * sy * sz)
        return self.mean_downwind_speed * a, sx, sy, sz, amp

    def mean_concentration(self, points_ned: np.ndarray) -> np.ndarray:
        """The time-averaged concentration (unit of Q per m^3) at (..., 3) NED points, m:
        Q times the integral over age of the meander-averaged kernel (module docstring)."""
        pts = np.asarray(points_ned, dtype=float)
        x, y, z = (c.reshape(-1) for c in plume_frame(pts, self.source_ned, self.wind_to_deg))
        mu, sx, sy, sz, amp = self._mean_kernel_terms()
        out = np.zeros(len(x))
        rows = max(1, _PAIR_BUDGET // len(mu))
        h = self.stack_height
        for i in range(0, len(x), rows):
            xs, ys, zs = x[i : i + rows, None], y[i : i + rows, None], z[i : i + rows, None]
            horiz = ((xs - mu) / sx) ** 2 + (ys / sy) ** 2
            kern = np.exp(-0.5 * (horiz + ((zs - h) / sz) ** 2))
            if self.reflection:
                kern += np.exp(-0.5 * (horiz + ((zs + h) / sz) ** 2))
            out[i : i + rows] = kern @ amp
        return out.reshape(pts.shape[:-1])

    def gaussian_at(self, x_m: float) -> GaussianPlume:
        """The Gaussian plume (3.6) that the time-averaged field approaches in the plane
        ``x_m`` (m) downwind of the stack (slender-plume limit): constant sigmas
        ``sigma_y^2 = s^2(a) + Var_crosswind(a)``, ``sigma_z = s(a)`` at the age
        ``a = x / U_mean``, and U the mean downwind speed."""
        age = max(x_m, 0.0) / self.mean_downwind_speed
        s2 = self.filament_sigma_m**2 + 2.0 * self.diffusivity_m2_s * age
        _, var_y = self.displacement_variances(np.array([age]))
        return GaussianPlume(
            q=self.q,
            wind_speed=self.mean_downwind_speed,
            stack_height=self.stack_height,
            sigma_y=math.sqrt(s2 + float(var_y[0])),
            sigma_z=math.sqrt(s2),
            source_ned=self.source_ned,
            wind_to_deg=self.wind_to_deg,
            reflection=self.reflection,
        )

    def steady_equivalent(
        self, min_ned: tuple[float, float, float], max_ned: tuple[float, float, float]
    ) -> GaussianPlume:
        """:meth:`gaussian_at` the downwind distance of the box's centre (at least one
        filament sigma): the steady plume a fit of (3.6) to time-averaged readings starts from."""
        centre = 0.5 * (np.asarray(min_ned, float) + np.asarray(max_ned, float))
        x, _, _ = plume_frame(centre, self.source_ned, self.wind_to_deg)
        return self.gaussian_at(max(float(x), self.filament_sigma_m))

    def true_maximum(
        self, min_ned: tuple[float, float, float], max_ned: tuple[float, float, float]
    ) -> tuple[tuple[float, float, float], float]:
        """The strongest point of the time-averaged field inside the box and its value: the
        truth a search of this plume is judged by (:func:`~protocol.plume.field.box_maximum`)."""
        return box_maximum(self.mean_concentration, min_ned, max_ned)


def _cumulative_trapezoid(f: np.ndarray, x: np.ndarray) -> np.ndarray:
    out = np.zeros_like(f)
    out[1:] = np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(x))
    return out
