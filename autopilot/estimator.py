"""The autopilot's state estimator: an extended Kalman filter (DESIGN.md section 5).

Built on :class:`filterpy.kalman.ExtendedKalmanFilter`.  It never sees the
truth: it fuses the measurements the autopilot receives (acoustic position,
depth, compass heading, DVL velocity, gyro yaw rate), each at its own rate,
and is predicted once per control step.

State (8):  x = [x, y, z, psi, u, v, w, r]
            NED pose (m, m, m, rad) and body velocity (m/s, m/s, m/s, rad/s).

Heading convention.  ``psi`` in the state is *continuous* (unwrapped): it is
integrated from r and corrected by wrapped residuals wrap(z - psi), so it
never jumps by 2 pi when the vehicle turns through +-pi and can grow beyond
pi (the paper's helix turns psi_d = 0.1 t without bound).  The controller
compares it with its unwrapped desired heading and wraps the error itself.
:attr:`FalconEKF.heading` gives the wrapped value, for telemetry.

Prediction over a step dt (``prediction`` in the settings):

- ``kinematic``: constant body velocity, v_next = v.  The process noise is
  continuous white noise on the body acceleration with spectral densities
  ``acceleration_psd`` = [q_u, q_v, q_w, q_r].
- ``dynamic``: v_dot = model.acceleration(v, tau) (eq. 2 with the
  autopilot's own Falcon model and the applied generalised force tau),
  v_next = v + dt v_dot; the process noise (``model_error_psd``) is then the
  model's acceleration error.  A step without a usable tau (None or
  non-finite) falls back to the kinematic prediction and its noise.

In both, the pose follows eq. (1) with the midpoint rule (second order in the
turn, exact for a constant turn rate up to O(dt^3)):

    v_m   = v + dt/2 v_dot,    phi = psi + dt/2 r_m
    p_next = p + dt J(phi) v_m

and the Jacobian F = d x_next / d x is analytic (:func:`transition`, tested
against finite differences).  The discrete process noise is filterpy's
``Q_continuous_white_noise(2, dt, block_size=4, order_by_dim=False)`` (whose
ordering [x y z psi u v w r] is this state's), scaled per axis, with the
horizontal position block rotated by J(psi) because the noise acts on the
*body* acceleration: Q = T Q_body T^T, T = blockdiag(J(psi), I).  Q_body is
cached per dt.

filterpy integration: :class:`_FilterpyEKF` overrides ``predict_x`` to
compute the nonlinear transition together with F and Q at the prior state, so
filterpy's own ``predict`` then propagates P = F P F^T + Q; updates use
filterpy's ``update`` with the linear measurement function of each sensor and
``residual=`` wrapping for the heading.

Updates, innovation gating and resets.  Each ``update_*`` checks the
measurement: a non-finite value is rejected and counted ("nonfinite"); the
innovation y and S = H P H^T + R give the squared Mahalanobis distance
d^2 = y^T S^-1 y, and d^2 > chi2.ppf(gate_probability, dim z) rejects the
measurement ("gated"), leaving the state untouched.  Two exceptions, as PX4's
EKF2 does: the first measurement of a sensor after :meth:`FalconEKF.reset`
is never rejected (it initialises the estimate from whatever prior guess: an
ordinary update if it passes the gate, otherwise the components it measures
are set to it with variance R; either way it counts as "accepted"), and
after ``reset_after_rejections`` consecutive gated measurements of one sensor
the filter resets the components that sensor measures to its measurement
(variance R, cross-covariances zero) and counts a "reset" -- a filter whose
estimate has drifted away never locks itself out of its sensors.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from uuv_core.config import Section
from uuv_core.falcon import Falcon

STATE_NAMES: tuple[str, ...] = ("x", "y", "z", "psi", "u", "v", "w", "r")
DIM_X = 8
PREDICTIONS = ("kinematic", "dynamic")
#: sensor name -> (state slice it measures, is an angle)
SENSORS: dict[str, tuple[slice, bool]] = {
    "position": (slice(0, 2), False),
    "depth": (slice(2, 3), False),
    "heading": (slice(3, 4), True),
    "velocity": (slice(4, 7), False),
    "yaw_rate": (slice(7, 8), False),
}
_TWO_PI = 2.0 * math.pi


def wrap_angles(a: np.ndarray) -> np.ndarray:
    """Element-wise wrap to [-pi, pi)."""
    return (np.asarray(a, dtype=float) + math.pi) % _TWO_PI - math.pi


def angle_residual(z: np.ndarray, hx: np.ndarray) -> np.ndarray:
    """filterpy ``residual=`` for angles: wrap(z - h(x))."""
    return wrap_angles(np.subtract(z, hx))


# -- settings ------------------------------------------------------------------
@dataclass(frozen=True)
class EstimatorSettings:
    """The ``[estimator]`` table (see configs/estimator_example.toml)."""

    prediction: str  #: "kinematic" or "dynamic"
    acceleration_psd: np.ndarray  #: (4,) white body-acceleration PSD, kinematic mode (m^2/s^3, rad^2/s^3)
    model_error_psd: np.ndarray  #: (4,) PSD of the model's acceleration error, dynamic mode
    std_position: float  #: R of the acoustic x, y fix (m, standard deviation)
    std_depth: float  #: R of the depth (m)
    std_heading: float  #: R of the compass heading (rad)
    std_velocity: float  #: R of each DVL component (m/s)
    std_yaw_rate: float  #: R of the gyro yaw rate (rad/s)
    gate_probability: float  #: chi-square gate, e.g. 0.999
    reset_after_rejections: int  #: consecutive gated measurements that trigger a reset (0: never)
    converged_position_std: float  #: m, largest of the x, y, z standard deviations
    converged_heading_std: float  #: rad
    initial_std: np.ndarray  #: (8,) standard deviations of the initial covariance
    #: sensors that must have given an accepted update before ``converged``
    converged_sensors: tuple[str, ...] = ("position", "heading", "velocity")

    @classmethod
    def from_config(cls, section: Section) -> "EstimatorSettings":
        """From the ``[estimator]`` table (a file's root holding it is accepted)."""
        if not section.has("prediction") and section.has("estimator"):
            section = section.section("estimator")
        return cls(
            prediction=section.string("prediction", choices=PREDICTIONS),
            acceleration_psd=section.vector("acceleration_psd", 4, gt=0.0),
            model_error_psd=section.vector("model_error_psd", 4, gt=0.0),
            std_position=section.number("std_position", gt=0.0),
            std_depth=section.number("std_depth", gt=0.0),
            std_heading=section.number("std_heading", gt=0.0),
            std_velocity=section.number("std_velocity", gt=0.0),
            std_yaw_rate=section.number("std_yaw_rate", gt=0.0),
            gate_probability=section.number("gate_probability", gt=0.0, lt=1.0),
            reset_after_rejections=section.integer("reset_after_rejections", ge=0),
            converged_position_std=section.number("converged_position_std", gt=0.0),
            converged_heading_std=section.number("converged_heading_std", gt=0.0),
            initial_std=section.vector("initial_std", DIM_X, gt=0.0),
            converged_sensors=_sensor_list(section, "converged_sensors",
                                           ("position", "heading", "velocity")),
        )

    @classmethod
    def load(cls, name: str = "estimator_example.toml") -> "EstimatorSettings":
        return cls.from_config(Section.load(name).section("estimator"))

    def measurement_std(self, sensor: str) -> float:
        return {"position": self.std_position, "depth": self.std_depth, "heading": self.std_heading,
                "velocity": self.std_velocity, "yaw_rate": self.std_yaw_rate}[sensor]


def _sensor_list(section: Section, key: str, default: tuple[str, ...]) -> tuple[str, ...]:
    if not section.has(key):
        return default
    value = section.to_dict()[key]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise section.error(key, f"must be a list of sensor names, got {value!r}")
    for v in value:
        if v not in SENSORS:
            raise section.error(key, f"unknown sensor {v!r}; expected some of {', '.join(SENSORS)}")
    return tuple(value)


# -- process model -------------------------------------------------------------
def dynamics_jacobian(model: Falcon, v: np.ndarray) -> np.ndarray:
    """A = d v_dot / d v of ``model.acceleration`` (tau held), 4x4.

    v_dot = M^-1 (tau - C(v) v - D(v) v - g) with C(v) v = [-m22 v r, m11 u r,
    0, (m22 - m11) u v] and D(v) v = (d_l + d_q |v|) v, whose derivative is
    diag(d_l + 2 d_q |v|).
    """
    m11, m22 = model.m[0], model.m[1]
    u, vv, r = v[0], v[1], v[3]
    dC = np.array([[0.0, -m22 * r, 0.0, -m22 * vv],
                   [m11 * r, 0.0, 0.0, m11 * u],
                   [0.0, 0.0, 0.0, 0.0],
                   [(m22 - m11) * vv, (m22 - m11) * u, 0.0, 0.0]])
    dC[np.diag_indices(4)] += model.d_l + 2.0 * model.d_q * np.abs(v)
    return -model.M_inv_diag[:, None] * dC


def transition(x: np.ndarray, dt: float, model: Falcon | None = None,
               tau: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The discrete process model and its Jacobian: (x_next, F).

    Kinematic when ``model`` or ``tau`` is None, dynamic otherwise (module
    docstring).
    """
    v = x[4:8]
    F = np.eye(DIM_X)
    if model is not None and tau is not None:
        a = model.acceleration(v, tau)
        A = dynamics_jacobian(model, v)
        v_m = v + 0.5 * dt * a
        Vm = np.eye(4) + 0.5 * dt * A
        v_next = v + dt * a
        F[4:8, 4:8] += dt * A
    else:
        v_m = v
        Vm = None
        v_next = v
    phi = x[3] + 0.5 * dt * v_m[3]
    c, s = math.cos(phi), math.sin(phi)
    um, vm = v_m[0], v_m[1]
    # d/dphi of J(phi) [um, vm] over dt
    dxy_dphi = (dt * (-s * um - c * vm), dt * (c * um - s * vm))
    x_next = np.empty(DIM_X)
    x_next[0] = x[0] + dt * (c * um - s * vm)
    x_next[1] = x[1] + dt * (s * um + c * vm)
    x_next[2] = x[2] + dt * v_m[2]
    x_next[3] = x[3] + dt * v_m[3]
    x_next[4:8] = v_next
    F[0, 3] = dxy_dphi[0]
    F[1, 3] = dxy_dphi[1]
    # d p_next / d v_m (4x4), then chain through d v_m / d v
    G = np.array([[dt * c, -dt * s, 0.0, 0.5 * dt * dxy_dphi[0]],
                  [dt * s, dt * c, 0.0, 0.5 * dt * dxy_dphi[1]],
                  [0.0, 0.0, dt, 0.0],
                  [0.0, 0.0, 0.0, dt]])
    F[0:4, 4:8] = G if Vm is None else G @ Vm
    return x_next, F


class _ProcessNoise:
    """Q(dt, psi) = T Q_body(dt) T^T with Q_body cached per dt."""

    def __init__(self, psd: np.ndarray):
        self.scale = np.sqrt(np.outer(np.tile(psd, 2), np.tile(psd, 2)))
        self._cache: dict[float, np.ndarray] = {}

    def body(self, dt: float) -> np.ndarray:
        Q = self._cache.get(dt)
        if Q is None:
            if len(self._cache) > 32:
                self._cache.clear()
            Q = Q_continuous_white_noise(2, dt=dt, spectral_density=1.0, block_size=4,
                                         order_by_dim=False) * self.scale
            self._cache[dt] = Q
        return Q

    def __call__(self, dt: float, psi: float) -> np.ndarray:
        Qb = self.body(dt)
        c, s = math.cos(psi), math.sin(psi)
        Q = Qb.copy()
        R = np.array([[c, -s], [s, c]])
        # rows then columns 0:2 rotated: T Qb T^T with T = blockdiag(R, I6)
        Q[0:2, :] = R @ Qb[0:2, :]
        Q[:, 0:2] = Q[:, 0:2] @ R.T
        return Q


class _FilterpyEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear prediction of this module.

    ``predict(u=(dt, tau))``: :meth:`predict_x` sets F and Q at the prior
    state and advances x; filterpy's ``predict`` then does P = F P F^T + Q.
    """

    def __init__(self, step: Callable[[np.ndarray, Any], tuple[np.ndarray, np.ndarray, np.ndarray]]):
        super().__init__(dim_x=DIM_X, dim_z=3)
        self._step = step
        self.x = np.zeros(DIM_X)  # 1-D state: filterpy's update works with 1-D x and z

    def predict_x(self, u=0):
        self.x, self.F, self.Q = self._step(self.x, u)


# -- sensors -------------------------------------------------------------------
@dataclass
class SensorCounters:
    """Per-sensor bookkeeping (telemetry)."""

    accepted: int = 0  #: updates applied
    gated: int = 0  #: rejected by the innovation gate
    nonfinite: int = 0  #: rejected as NaN / inf
    resets: int = 0  #: resets after reset_after_rejections consecutive rejections
    consecutive_gated: int = 0
    last_nis: float = float("nan")  #: last normalised innovation squared d^2
    last_t: float = float("nan")  #: time stamp of the last measurement handled

    def as_dict(self) -> dict[str, float]:
        return {"accepted": self.accepted, "gated": self.gated, "nonfinite": self.nonfinite,
                "resets": self.resets, "consecutive_gated": self.consecutive_gated,
                "last_nis": self.last_nis, "last_t": self.last_t}


@dataclass
class _SensorModel:
    name: str
    sl: slice
    angular: bool
    R: np.ndarray
    gate: float
    H: np.ndarray = field(init=False)
    counters: SensorCounters = field(default_factory=SensorCounters)

    def __post_init__(self) -> None:
        self.size = self.sl.stop - self.sl.start
        self.H = np.zeros((self.size, DIM_X))
        self.H[:, self.sl] = np.eye(self.size)
        H, sl = self.H, self.sl
        self.HJacobian = lambda x: H
        self.Hx = lambda x: x[sl]
        self.residual = angle_residual if self.angular else np.subtract


# -- the estimator -------------------------------------------------------------
class FalconEKF:
    """The 8-state EKF of the Falcon.

    ``predict(dt, tau)`` once per control step, then the ``update_*`` of the
    measurements that arrived (or :meth:`handle` for Measurement-like
    objects).  ``model`` (the autopilot's :class:`Falcon`) is required for
    ``prediction = "dynamic"``.
    """

    def __init__(self, settings: EstimatorSettings, model: Falcon | None = None,
                 p0: np.ndarray | None = None, v0: np.ndarray | None = None):
        if settings.prediction not in PREDICTIONS:
            raise ValueError(f"prediction must be one of {PREDICTIONS}, got {settings.prediction!r}")
        if settings.prediction == "dynamic" and model is None:
            raise ValueError("prediction = 'dynamic' needs the autopilot's Falcon model")
        self.settings = settings
        self.model = model
        self.dynamic = settings.prediction == "dynamic"
        self._q_kinematic = _ProcessNoise(settings.acceleration_psd)
        self._q_dynamic = _ProcessNoise(settings.model_error_psd)
        self._P0 = np.diag(settings.initial_std ** 2)
        self._ekf = _FilterpyEKF(self._step)
        self._sensors: dict[str, _SensorModel] = {}
        for name, (sl, angular) in SENSORS.items():
            n = sl.stop - sl.start
            R = np.eye(n) * settings.measurement_std(name) ** 2
            self._sensors[name] = _SensorModel(name, sl, angular, R,
                                               float(chi2.ppf(settings.gate_probability, n)))
        self._dispatch = {
            "position": self.update_position, "depth": self.update_depth,
            "heading": self.update_heading, "velocity": self.update_velocity,
            "yaw_rate": self.update_yaw_rate,
        }
        self.ignored: dict[str, int] = {}
        self.t = 0.0
        self.reset(p0, v0)

    @classmethod
    def from_config(cls, section: Section, model: Falcon | None = None, **kwargs) -> "FalconEKF":
        return cls(EstimatorSettings.from_config(section), model, **kwargs)

    # -- state access ----------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        return self._ekf.x.copy()

    @property
    def p(self) -> np.ndarray:
        """Estimated pose [x, y, z, psi] (psi continuous, see module docstring)."""
        return self._ekf.x[0:4].copy()

    @property
    def v(self) -> np.ndarray:
        """Estimated body velocity [u, v, w, r]."""
        return self._ekf.x[4:8].copy()

    @property
    def heading(self) -> float:
        """psi wrapped to [-pi, pi)."""
        return float(wrap_angles(self._ekf.x[3]))

    @property
    def P(self) -> np.ndarray:
        """State covariance, 8x8 (a copy)."""
        return self._ekf.P.copy()

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.diag(self._ekf.P))

    @property
    def position_std(self) -> np.ndarray:
        """Standard deviations of x, y, z (m)."""
        return np.sqrt(np.diag(self._ekf.P)[0:3])

    @property
    def heading_std(self) -> float:
        return math.sqrt(self._ekf.P[3, 3])

    @property
    def velocity_std(self) -> np.ndarray:
        return np.sqrt(np.diag(self._ekf.P)[4:8])

    @property
    def converged(self) -> bool:
        """Largest x, y, z std and the heading std below their thresholds, and
        at least one accepted update since the last reset from each of
        ``converged_sensors`` (default position, heading, velocity)."""
        s, c = self.settings, self._sensors
        return (all(c[name].counters.accepted > 0 for name in s.converged_sensors)
                and float(np.max(self.position_std)) < s.converged_position_std
                and self.heading_std < s.converged_heading_std)

    @property
    def counters(self) -> dict[str, dict[str, float]]:
        """Per sensor: accepted, gated, nonfinite, resets, ... (copies)."""
        return {name: m.counters.as_dict() for name, m in self._sensors.items()}

    @property
    def filter(self) -> ExtendedKalmanFilter:
        """The underlying filterpy object (for inspection; do not mutate)."""
        return self._ekf

    # -- reset / predict -------------------------------------------------------
    def reset(self, p0: np.ndarray | None = None, v0: np.ndarray | None = None) -> None:
        """State to (p0, v0) (zeros if omitted), P to the initial covariance,
        counters cleared; the next measurement of every sensor is ungated."""
        x = np.zeros(DIM_X)
        if p0 is not None:
            x[0:4] = np.asarray(p0, dtype=float)
        if v0 is not None:
            x[4:8] = np.asarray(v0, dtype=float)
        if not np.all(np.isfinite(x)):
            raise ValueError(f"non-finite initial state {x}")
        ekf = self._ekf
        ekf.x = x
        ekf.P = self._P0.copy()
        ekf.x_prior, ekf.P_prior = x.copy(), ekf.P.copy()
        ekf.x_post, ekf.P_post = x.copy(), ekf.P.copy()
        for m in self._sensors.values():
            m.counters = SensorCounters()
        self.ignored = {}

    def _step(self, x: np.ndarray, u: tuple[float, np.ndarray | None]):
        dt, tau = u
        if tau is not None and self.dynamic:
            x_next, F = transition(x, dt, self.model, tau)
            Q = self._q_dynamic(dt, x[3])
        else:
            x_next, F = transition(x, dt)
            Q = self._q_kinematic(dt, x[3])
        return x_next, F, Q

    def predict(self, dt: float, tau: np.ndarray | None = None) -> None:
        """Propagate by ``dt`` seconds; ``tau`` is the applied generalised force
        [X, Y, Z, N] over the step (used by the dynamic prediction only)."""
        dt = float(dt)
        if not math.isfinite(dt) or dt < 0.0:
            raise ValueError(f"dt must be finite and >= 0, got {dt}")
        if dt == 0.0:
            return
        if tau is not None:
            tau = np.asarray(tau, dtype=float)
            if tau.shape != (4,) or not np.all(np.isfinite(tau)):
                tau = None
        self._ekf.predict(u=(dt, tau))
        P = self._ekf.P
        self._ekf.P = 0.5 * (P + P.T)
        self.t += dt

    # -- updates -----------------------------------------------------------------
    def _update(self, name: str, z: Any, t: float | None) -> bool:
        m = self._sensors[name]
        c = m.counters
        if t is not None:
            c.last_t = float(t)
        z = np.asarray(z, dtype=float).reshape(-1)
        if z.shape != (m.size,):
            raise ValueError(f"{name}: expected {m.size} values, got {z.shape[0]}")
        if not np.all(np.isfinite(z)):
            c.nonfinite += 1
            return False
        ekf = self._ekf
        sl = m.sl
        y = z - ekf.x[sl]
        if m.angular:
            y = wrap_angles(y)
        S = ekf.P[sl, sl] + m.R
        if m.size == 1:
            d2 = float(y[0] * y[0] / S[0, 0])
        else:
            d2 = float(y @ np.linalg.solve(S, y))
        c.last_nis = d2
        if d2 > m.gate and c.accepted == 0:
            # the first measurement contradicts the prior: the prior was a
            # guess, so take the measurement (initialisation, not a reset)
            self._reset_components(m, ekf.x[sl] + y)
            c.accepted += 1
            return True
        if d2 > m.gate:
            c.gated += 1
            c.consecutive_gated += 1
            limit = self.settings.reset_after_rejections
            if limit and c.consecutive_gated >= limit:
                self._reset_components(m, ekf.x[sl] + y)
                c.resets += 1
                c.consecutive_gated = 0
                return True
            return False
        ekf.update(z, m.HJacobian, m.Hx, R=m.R, residual=m.residual)
        c.accepted += 1
        c.consecutive_gated = 0
        return True

    def _reset_components(self, m: _SensorModel, value: np.ndarray) -> None:
        ekf = self._ekf
        x = ekf.x.copy()
        x[m.sl] = value
        P = ekf.P.copy()
        P[m.sl, :] = 0.0
        P[:, m.sl] = 0.0
        P[m.sl, m.sl] = m.R
        ekf.x, ekf.P = x, P

    def update_position(self, xy: Any, t: float | None = None) -> bool:
        """Acoustic fix [x, y] (m, NED).  Returns True if the state changed."""
        return self._update("position", xy, t)

    def update_depth(self, z: Any, t: float | None = None) -> bool:
        """Depth z (m, positive down)."""
        return self._update("depth", z, t)

    def update_heading(self, psi: Any, t: float | None = None) -> bool:
        """Compass heading (rad, any wrapping; the residual is wrapped)."""
        return self._update("heading", psi, t)

    def update_velocity(self, uvw: Any, t: float | None = None) -> bool:
        """DVL body velocity [u, v, w] (m/s)."""
        return self._update("velocity", uvw, t)

    def update_yaw_rate(self, r: Any, t: float | None = None) -> bool:
        """Gyro yaw rate r (rad/s)."""
        return self._update("yaw_rate", r, t)

    def handle(self, measurement: Any) -> bool:
        """Dispatch a Measurement-like object (attributes ``kind``, ``t``,
        ``value``) to its update.  Kinds the filter does not fuse (e.g.
        "accel") are counted in :attr:`ignored` and return False."""
        kind = measurement.kind
        update = self._dispatch.get(kind)
        if update is None:
            self.ignored[kind] = self.ignored.get(kind, 0) + 1
            return False
        return update(measurement.value, getattr(measurement, "t", None))
