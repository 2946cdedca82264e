"""The ocean current of the simulated world (Fossen 2011, sec. 8.3).

The current is irrotational and horizontal in NED: its speed V_c and the
direction beta_c it flows *to* (from north, clockwise) give

    v_c^n = [V_c cos(beta_c), V_c sin(beta_c), 0].

Each of V_c and beta_c is a constant mean plus a first-order Gauss-Markov
process, Fossen's ocean-current model (sec. 8.3) and the one of UUV Simulator
and DAVE (mean, bounds, noise, mu):

    x_dot + mu x = w,    V_c = clip(mean + x, V_min, V_max),

with w zero-mean Gaussian white noise of intensity ``noise``^2 (E[w(t) w(s)]
= noise^2 delta(t - s)).  Its stationary standard deviation is
noise / sqrt(2 mu) and its autocorrelation exp(-mu |tau|): 1 / mu is the
correlation time.  The process is advanced with its exact discretisation
over a step h, x_{k+1} = exp(-mu h) x_k + noise sqrt((1 - exp(-2 mu h)) /
(2 mu)) n_k, n_k ~ N(0, 1) (a random walk, noise sqrt(h) n_k, for mu = 0),
so its statistics do not depend on the step; x is then held inside the
bounds.  With noise = 0 the current is the constant mean.

The current enters the dynamics through the velocity relative to the water
(uuv_core.falcon.Falcon.rk4_step_in_current).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uuv_core.config import Section


@dataclass(frozen=True)
class GaussMarkov:
    """A bounded first-order Gauss-Markov process about a mean (module docstring)."""

    mean: float
    minimum: float
    maximum: float
    noise: float  #: intensity of w, unit / sqrt(s)
    mu: float  #: 1 / correlation time, 1/s

    def __post_init__(self) -> None:
        if not self.minimum <= self.mean <= self.maximum:
            raise ValueError(f"mean {self.mean} must be within [{self.minimum}, {self.maximum}]")
        if self.noise < 0.0 or self.mu < 0.0:
            raise ValueError(f"noise and mu must be >= 0, got {self.noise}, {self.mu}")

    @property
    def constant(self) -> bool:
        return self.noise == 0.0

    def step_std(self, h: float) -> float:
        """Standard deviation of the noise added over one step h."""
        if self.mu == 0.0:
            return self.noise * math.sqrt(h)
        return self.noise * math.sqrt(-math.expm1(-2.0 * self.mu * h) / (2.0 * self.mu))

    def advance(self, x: float, h: float, rng: np.random.Generator) -> float:
        """The deviation x from the mean one step h later, kept within the bounds."""
        if self.constant:
            return x
        x = math.exp(-self.mu * h) * x + self.step_std(h) * float(rng.standard_normal())
        return min(max(x, self.minimum - self.mean), self.maximum - self.mean)

    @classmethod
    def from_config(cls, section: Section, name: str, scale: float = 1.0) -> "GaussMarkov":
        """Keys ``name``, ``name_min``, ``name_max``, ``name_noise``, ``name_mu``
        (values multiplied by ``scale``, e.g. degrees to radians; mu is not)."""
        mean = section.number(name)
        low = section.number(f"{name}_min")
        high = section.number(f"{name}_max")
        if not low <= mean:
            raise section.error(name, f"must be >= {name}_min = {low:g}, got {mean:g}")
        if not mean <= high:
            raise section.error(name, f"must be <= {name}_max = {high:g}, got {mean:g}")
        noise = section.number(f"{name}_noise", ge=0.0)
        mu = section.number(f"{name}_mu", ge=0.0)
        return cls(mean * scale, low * scale, high * scale, noise * scale, mu)


@dataclass(frozen=True)
class CurrentSettings:
    """The ``[current]`` table of configs/sim.toml."""

    speed: GaussMarkov  #: V_c, m/s
    direction: GaussMarkov  #: beta_c, rad (where the water flows to, from north, clockwise)
    seed: int

    @property
    def active(self) -> bool:
        """Whether there is any current at all (otherwise the vehicle moves in still water)."""
        return self.speed.maximum > 0.0 and (self.speed.mean > 0.0 or not self.speed.constant)

    @classmethod
    def from_config(cls, section: Section) -> "CurrentSettings":
        speed = GaussMarkov.from_config(section, "speed")
        if speed.minimum < 0.0:
            raise section.error("speed_min", f"must be >= 0 (a speed), got {speed.minimum}")
        return cls(speed=speed,
                   direction=GaussMarkov.from_config(section, "direction", math.pi / 180.0),
                   seed=section.integer("seed", ge=0))

    def build(self) -> "OceanCurrent | None":
        """The current's process, or None when there is no current."""
        return OceanCurrent(self, np.random.default_rng(self.seed)) if self.active else None


class OceanCurrent:
    """The current's state (V_c, beta_c) and its time stepping."""

    def __init__(self, settings: CurrentSettings, rng: np.random.Generator):
        self.settings = settings
        self.rng = rng
        self._x_speed = 0.0  # deviations from the means
        self._x_direction = 0.0

    @property
    def speed(self) -> float:
        """V_c, m/s."""
        return self.settings.speed.mean + self._x_speed

    @property
    def direction(self) -> float:
        """beta_c, rad: where the water flows to, from north, clockwise."""
        return self.settings.direction.mean + self._x_direction

    @property
    def velocity_ned(self) -> np.ndarray:
        """v_c^n = [V_c cos beta_c, V_c sin beta_c, 0], m/s."""
        V, beta = self.speed, self.direction
        return np.array([V * math.cos(beta), V * math.sin(beta), 0.0])

    def advance(self, h: float) -> None:
        """Advance both processes by h seconds (speed first, then direction)."""
        s = self.settings
        self._x_speed = s.speed.advance(self._x_speed, h, self.rng)
        self._x_direction = s.direction.advance(self._x_direction, h, self.rng)
