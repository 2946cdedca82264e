"""The simulator's noisy underwater sensors (they see the truth).

Each sensor samples the true state at its own rate and adds noise from its own
model, both configured in ``configs/sensors.toml`` (every value justified
there).  The sensors and what they measure (NED world frame, FRD body frame,
4 DOF: roll = pitch = 0):

============  ===========================  =====================================
kind          value                        real instrument
============  ===========================  =====================================
position      [x, y] (m, NED)              acoustic fix (USBL / LBL)
depth         [z] (m, positive down)       pressure sensor; see :meth:`DepthSensor.pressure_pa`
heading       [psi] (rad, in [-pi, pi))    compass / AHRS heading
velocity      [u, v, w] (m/s, body)        DVL bottom-track velocity
yaw_rate      [r] (rad/s, body)            gyro z axis
accel         [f_x, f_y, f_z] (m/s^2)      accelerometer, body specific force
============  ===========================  =====================================

Accelerometer.  An accelerometer measures the specific force f = a - g
(inertial acceleration of the sensor minus gravity) in body axes.  With the
sensor at the body origin and roll = pitch = 0, the body angular velocity is
omega = [0, 0, r], the inertial acceleration in body axes is
a = v_dot + omega x v = [u_dot - v r, v_dot + u r, w_dot] and gravity in body
axes is [0, 0, +g] (NED: down), so::

    f = [u_dot - v r,  v_dot + u r,  w_dot - g]

At rest this reads [0, 0, -g], the convention of PX4's HIL_SENSOR
(zacc = -9.81 m/s^2 for a level vehicle at rest).

Pressure.  The depth sensor's noise is applied in depth; the matching
absolute pressure for MAVLink's HIL_SENSOR.abs_pressure (hPa) is the
hydrostatic p = p_atm + rho g z of the *measured* depth, so depth and pressure
always agree (:mod:`uuv_core.underwater`, the constants the autopilot decodes with).  Readings
above the surface (z < 0, only ever from noise) are not clamped.

Timing.  Sensor ``i`` with rate f fires at the nominal times k / f,
k = 0, 1, 2, ...: :meth:`SensorSuite.sample` called at time t returns every
sensor whose next nominal time is <= t (within a tolerance of 1 us, or 0.1 %
of the period if that is smaller, so that float time accumulated as
``t += 0.02`` never loses or doubles a sample).  The nominal times are
computed from the integer k, so no error accumulates.  A sensor fires at most
once per call: if calls are sparser than its rate it fires once and skips the
missed times (a sensor can never report more often than it is asked).  The
measurement is stamped with the call time t, at which the truth is given.

Beyond the paper's noise.  The acoustic fix may have ``noise =
"gaussian_range"``: N(0, sigma(R)^2) per axis with sigma(R) = sigma_0 + k R,
R the slant range from the vehicle to the acoustic beacon (a USBL's
transducer or an LBL array's centre; USBL accuracy is quoted as a fraction
of the slant range), and the fix's ``variance`` is sigma(R)^2.  Any sensor may
have a ``dropout`` probability: a due sample is then lost with that
probability (a fix drowned by multipath, a DVL losing bottom lock); a lost
sample is not returned and its schedule moves on.  Both are off by default.

Determinism: all noise is drawn from the one ``numpy.random.Generator`` given
to :meth:`SensorSuite.from_config`, in a fixed order (the order of the table
above), and only for the sensors that fire (a dropout draw, when the sensor
has a dropout probability, before its noise), so a seeded generator
reproduces a run exactly.  ``noise=False`` gives the exact truth (the paper's
noise-free scenario): no noise, no dropouts, and the measurements'
``variance`` is zero.
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

from uuv_core.config import Section
from uuv_core.gnc import ssa
from uuv_core.underwater import depth_to_pressure_hpa

#: The measurement kinds, in the order in which a suite samples them.
KINDS: tuple[str, ...] = ("position", "depth", "heading", "velocity", "yaw_rate", "accel")


# -- measurements -----------------------------------------------------------
class Measurement(NamedTuple):
    """One sensor reading (immutable plain data; ``value`` and ``variance``
    are read-only arrays).

    ``variance`` is the sensor's nominal noise variance per component (the
    variance of the noise actually added; zeros with ``noise=False``).  It is
    informative only: the autopilot's estimator uses its own R.
    """

    kind: str
    t: float
    value: np.ndarray
    variance: np.ndarray


# -- noise models -------------------------------------------------------------
class NoiseModel(ABC):
    """Additive, zero-mean, independent noise per component."""

    name: ClassVar[str]
    #: whether the spread depends on the pose (:class:`RangeGaussianNoise`)
    ranged: ClassVar[bool] = False

    @abstractmethod
    def sample(self, rng: np.random.Generator, shape: int | tuple[int, ...]) -> np.ndarray:
        """Draw noise of the given shape."""

    def draw(self, rng: np.random.Generator, size: int) -> list[float]:
        """``size`` draws of :meth:`sample` as Python floats (the same numbers
        from the same generator state)."""
        return self.sample(rng, size).tolist()

    def add(self, rng: np.random.Generator, value: list[float]) -> list[float]:
        """``value`` plus one :meth:`draw` per component, x + n."""
        return [x + n for x, n in zip(value, self.draw(rng, len(value)))]

    @property
    @abstractmethod
    def variance(self) -> float:
        """Variance of one component."""

    @property
    def std(self) -> float:
        return math.sqrt(self.variance)


@dataclass(frozen=True)
class NoNoise(NoiseModel):
    name: ClassVar[str] = "none"

    def sample(self, rng: np.random.Generator, shape: int | tuple[int, ...]) -> np.ndarray:
        return np.zeros(shape)

    def draw(self, rng: np.random.Generator, size: int) -> list[float]:
        return [0.0] * size

    def add(self, rng: np.random.Generator, value: list[float]) -> list[float]:
        return [x + 0.0 for x in value]

    @property
    def variance(self) -> float:
        return 0.0


@dataclass(frozen=True)
class UniformNoise(NoiseModel):
    """U[-half_width, +half_width] (the paper's rand[-0.1, 0.1]); variance h^2 / 3."""

    half_width: float
    name: ClassVar[str] = "uniform"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.half_width) and self.half_width >= 0.0):
            raise ValueError(f"half_width must be finite and >= 0, got {self.half_width}")

    def sample(self, rng: np.random.Generator, shape: int | tuple[int, ...]) -> np.ndarray:
        return rng.uniform(-self.half_width, self.half_width, shape)

    def draw(self, rng: np.random.Generator, size: int) -> list[float]:
        # Generator.uniform(low, high) is low + (high - low) * random()
        low, width = -self.half_width, self.half_width - -self.half_width
        if size == 1:
            return [low + width * rng.random()]
        return [low + width * u for u in rng.random(size).tolist()]

    def add(self, rng: np.random.Generator, value: list[float]) -> list[float]:
        low, width = -self.half_width, self.half_width - -self.half_width
        if len(value) == 1:
            return [value[0] + (low + width * rng.random())]
        return [x + (low + width * u) for x, u in zip(value, rng.random(len(value)).tolist())]

    @property
    def variance(self) -> float:
        return self.half_width ** 2 / 3.0


@dataclass(frozen=True)
class GaussianNoise(NoiseModel):
    """N(0, sigma^2)."""

    sigma: float
    name: ClassVar[str] = "gaussian"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.sigma) and self.sigma >= 0.0):
            raise ValueError(f"sigma must be finite and >= 0, got {self.sigma}")

    def sample(self, rng: np.random.Generator, shape: int | tuple[int, ...]) -> np.ndarray:
        return rng.normal(0.0, self.sigma, shape)

    def draw(self, rng: np.random.Generator, size: int) -> list[float]:
        # Generator.normal(0, sigma) is 0 + sigma * standard_normal()
        sigma = self.sigma
        if size == 1:
            return [sigma * rng.standard_normal()]
        return [sigma * z for z in rng.standard_normal(size).tolist()]

    def add(self, rng: np.random.Generator, value: list[float]) -> list[float]:
        sigma = self.sigma
        if len(value) == 1:
            return [value[0] + sigma * rng.standard_normal()]
        return [x + sigma * z for x, z in zip(value, rng.standard_normal(len(value)).tolist())]

    @property
    def variance(self) -> float:
        return self.sigma ** 2


@dataclass(frozen=True)
class RangeGaussianNoise(NoiseModel):
    """N(0, sigma(R)^2), sigma(R) = sigma_0 + k R with R the slant range from
    the vehicle to ``beacon`` (NED, m): an acoustic fix (module docstring).
    :attr:`variance` is the variance at the beacon; :meth:`sigma_at` the
    spread at a pose."""

    sigma_0: float
    per_metre: float  #: k, m of sigma per m of range
    beacon: tuple[float, float, float]
    name: ClassVar[str] = "gaussian_range"
    ranged: ClassVar[bool] = True

    def __post_init__(self) -> None:
        if not all(math.isfinite(x) and x >= 0.0 for x in (self.sigma_0, self.per_metre)):
            raise ValueError(f"sigma and sigma_per_m must be finite and >= 0, got {self.sigma_0}, {self.per_metre}")

    def sigma_at(self, p: np.ndarray) -> float:
        """sigma_0 + k R at the pose p = [x, y, z, psi]."""
        return self.sigma_0 + self.per_metre * math.dist(self.beacon, [float(a) for a in p[:3]])

    def sample(self, rng: np.random.Generator, shape: int | tuple[int, ...]) -> np.ndarray:
        return rng.normal(0.0, self.sigma_0, shape)

    @property
    def variance(self) -> float:
        return self.sigma_0 ** 2


NOISE_KINDS = ("uniform", "gaussian", "gaussian_range", "none")


def noise_from_config(section: Section) -> NoiseModel:
    """``noise = "uniform"`` + ``half_width``, ``"gaussian"`` + ``sigma``,
    ``"gaussian_range"`` + ``sigma``, ``sigma_per_m``, ``beacon``, or ``"none"``."""
    kind = section.string("noise", choices=NOISE_KINDS)
    if kind == "uniform":
        return UniformNoise(section.number("half_width", ge=0.0))
    if kind == "gaussian":
        return GaussianNoise(section.number("sigma", ge=0.0))
    if kind == "gaussian_range":
        return RangeGaussianNoise(section.number("sigma", ge=0.0), section.number("sigma_per_m", ge=0.0),
                                  tuple(float(x) for x in section.vector("beacon", 3)))
    return NoNoise()


# -- depth <-> pressure -------------------------------------------------------
# -- sensors ------------------------------------------------------------------
class Sensor(ABC):
    """A sensor with a rate and a noise model; subclasses say what it measures."""

    kind: ClassVar[str]
    size: ClassVar[int]

    def __init__(self, rate_hz: float, noise: NoiseModel, dropout: float = 0.0):
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"{self.kind}: rate_hz must be > 0, got {rate_hz}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"{self.kind}: dropout must be in [0, 1), got {dropout}")
        #: probability that a due sample is lost
        self.dropout = float(dropout)
        self.dropped = 0
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.noise = noise
        self._tolerance = min(1e-6, 1e-3 * self.period)
        variance = np.full(self.size, noise.variance)
        variance.setflags(write=False)
        self._variance = variance
        self._no_variance = np.zeros(self.size)
        self._no_variance.setflags(write=False)
        #: the post-processing step, None where :meth:`finish` is the identity
        self._finish = None if type(self).finish is Sensor.finish else self.finish
        self._next_index = 0
        self._next_time = 0.0

    @property
    def variance(self) -> np.ndarray:
        return self._variance

    def reset(self) -> None:
        """Start again at t = 0 (the next sample is due at t = 0)."""
        self._next_index = 0
        self._next_time = 0.0

    def due(self, t: float) -> bool:
        return t + self._tolerance >= self._next_time

    def _advance(self, t: float) -> None:
        self._next_index = max(self._next_index + 1, math.floor((t + self._tolerance) * self.rate_hz) + 1)
        self._next_time = self._next_index * self.period

    @abstractmethod
    def values(self, p: list[float], v: list[float], v_dot: list[float]) -> list[float]:
        """The exact quantity this sensor measures, from the true state as
        Python floats (a sensor reads a handful of numbers; numpy's per-call
        overhead would dominate)."""

    def truth(self, p: np.ndarray, v: np.ndarray, v_dot: np.ndarray) -> np.ndarray:
        """:meth:`values` as an array, from arrays."""
        return np.array(self.values(*(np.asarray(a, dtype=float).tolist() for a in (p, v, v_dot))))

    def finish(self, value: list[float]) -> list[float]:
        """Post-processing of the noisy value (e.g. angle wrapping)."""
        return value

    def measure(self, t: float, p: list[float], v: list[float], v_dot: list[float],
                rng: np.random.Generator, noise: bool) -> Measurement:
        """One reading of the true state ``p``, ``v``, ``v_dot`` (floats)."""
        value = self.values(p, v, v_dot)
        if not noise:
            variance = self._no_variance
        elif self.noise.ranged:
            sigma = self.noise.sigma_at(p)
            # Generator.normal(0, sigma) is 0 + sigma * standard_normal()
            value = [x + sigma * z for x, z in zip(value, rng.standard_normal(self.size).tolist())]
            variance = np.full(self.size, sigma * sigma)
            variance.setflags(write=False)
        else:
            value = self.noise.add(rng, value)
            variance = self._variance
        if self._finish is not None:
            value = self._finish(value)
        value = np.array(value)
        value.setflags(write=False)
        return Measurement(self.kind, float(t), value, variance)


class PositionSensor(Sensor):
    """Acoustic position fix (USBL / LBL): [x, y] NED."""

    kind = "position"
    size = 2

    def values(self, p, v, v_dot):
        return p[0:2]


class DepthSensor(Sensor):
    """Pressure-derived depth [z]; also gives the matching absolute pressure."""

    kind = "depth"
    size = 1

    def values(self, p, v, v_dot):
        return p[2:3]

    @staticmethod
    def pressure_hpa(depth: float) -> float:
        """Absolute pressure (hPa, MAVLink HIL_SENSOR.abs_pressure) at ``depth``
        (m): p_atm + rho g z with the constants both ends of the link share."""
        return depth_to_pressure_hpa(depth)


class HeadingSensor(Sensor):
    """Compass heading [psi], wrapped to [-pi, pi) after the noise is added."""

    kind = "heading"
    size = 1

    def values(self, p, v, v_dot):
        return p[3:4]

    def finish(self, value):
        return [ssa(value[0])]


class VelocitySensor(Sensor):
    """DVL bottom-track body velocity [u, v, w]."""

    kind = "velocity"
    size = 3

    def values(self, p, v, v_dot):
        return v[0:3]


class YawRateSensor(Sensor):
    """Gyro z axis [r]."""

    kind = "yaw_rate"
    size = 1

    def values(self, p, v, v_dot):
        return v[3:4]


class Accelerometer(Sensor):
    """Body specific force [u_dot - v r, v_dot + u r, w_dot - g] (module docstring)."""

    kind = "accel"
    size = 3

    def __init__(self, rate_hz: float, noise: NoiseModel, gravity: float = 9.81, dropout: float = 0.0):
        super().__init__(rate_hz, noise, dropout)
        self.gravity = float(gravity)

    def values(self, p, v, v_dot):
        u, vv, r = v[0], v[1], v[3]
        return [v_dot[0] - vv * r, v_dot[1] + u * r, v_dot[2] - self.gravity]


_SENSOR_CLASSES: dict[str, type[Sensor]] = {
    "position": PositionSensor,
    "depth": DepthSensor,
    "heading": HeadingSensor,
    "velocity": VelocitySensor,
    "yaw_rate": YawRateSensor,
    "accel": Accelerometer,
}


def sensor_from_config(kind: str, section: Section) -> Sensor:
    rate = section.number("rate_hz", gt=0.0, le=10000.0)
    noise = noise_from_config(section)
    if isinstance(noise, RangeGaussianNoise) and kind != "position":
        raise section.error("noise", f"gaussian_range is for the acoustic position fix, not {kind}")
    dropout = section.number("dropout", ge=0.0, lt=1.0, default=0.0)
    if kind == "accel":
        return Accelerometer(rate, noise, gravity=section.number("gravity", gt=0.0), dropout=dropout)
    return _SENSOR_CLASSES[kind](rate, noise, dropout)


# -- the suite ----------------------------------------------------------------
class SensorSuite:
    """All of the vehicle's sensors; :meth:`sample` returns those due at t."""

    def __init__(self, sensors: list[Sensor], rng: np.random.Generator, noise: bool = True):
        kinds = [s.kind for s in sensors]
        if len(set(kinds)) != len(kinds):
            raise ValueError(f"duplicate sensor kinds: {kinds}")
        order = {k: i for i, k in enumerate(KINDS)}
        self.sensors: dict[str, Sensor] = {s.kind: s for s in sorted(sensors, key=lambda s: order[s.kind])}
        self.rng = rng
        self.noise = bool(noise)

    @classmethod
    def from_config(cls, section: Section, rng: np.random.Generator, noise: bool = True) -> "SensorSuite":
        """Build from the ``[sensors]`` table of configs/sensors.toml (a
        ``[sensors.<kind>]`` sub-table per sensor; ``enabled = false`` drops
        one).  The loaded file's root is accepted too."""
        if not section.has("position") and section.has("sensors"):
            section = section.section("sensors")
        unknown = [k for k in section.keys() if k not in KINDS]
        if unknown:
            raise section.error(unknown[0], f"unknown sensor; expected one of {', '.join(KINDS)}")
        sensors = []
        for kind in KINDS:
            if not section.has(kind):
                continue
            sub = section.section(kind)
            if not sub.boolean("enabled", default=True):
                continue
            sensors.append(sensor_from_config(kind, sub))
        return cls(sensors, rng, noise)

    @classmethod
    def load(cls, rng: np.random.Generator, noise: bool = True, name: str = "sensors.toml") -> "SensorSuite":
        return cls.from_config(Section.load(name).section("sensors"), rng, noise)

    def reset(self) -> None:
        """Restart every sensor's schedule at t = 0 (the rng is not reset)."""
        for sensor in self.sensors.values():
            sensor.reset()

    @property
    def rates(self) -> dict[str, float]:
        return {kind: s.rate_hz for kind, s in self.sensors.items()}

    def sample(self, t: float, p_true: np.ndarray, v_true: np.ndarray,
               v_dot_true: np.ndarray | None = None) -> list[Measurement]:
        """The measurements due at time ``t`` from the true pose ``p_true`` =
        [x, y, z, psi], body velocity ``v_true`` = [u, v, w, r] and its time
        derivative ``v_dot_true`` (zeros if omitted; only the accelerometer
        uses it)."""
        out = []
        p = None
        rng, noise = self.rng, self.noise
        for sensor in self.sensors.values():
            if t + sensor._tolerance >= sensor._next_time:  # Sensor.due
                if p is None:  # the truth as floats, once, when a sensor fires
                    p = np.asarray(p_true, dtype=float).tolist()
                    v = np.asarray(v_true, dtype=float).tolist()
                    v_dot = [0.0] * 4 if v_dot_true is None else np.asarray(v_dot_true, dtype=float).tolist()
                if noise and sensor.dropout and rng.random() < sensor.dropout:
                    sensor.dropped += 1
                else:
                    out.append(sensor.measure(t, p, v, v_dot, rng, noise))
                sensor._advance(t)
        return out
