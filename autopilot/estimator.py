"""The autopilot's state estimator: an extended Kalman filter (docs/paper.md).

Built on :class:`filterpy.kalman.ExtendedKalmanFilter`.  It never sees the
truth: it fuses the measurements the autopilot receives (acoustic position,
depth, compass heading, DVL velocity, gyro yaw rate), each at its own rate,
and is predicted once per control step.

State (8):  x = [x, y, z, psi, u, v, w, r]
            NED pose (m, m, m, rad) and body velocity (m/s, m/s, m/s, rad/s).

With ``current_states`` (dynamic prediction only) the state gains the
water current's NED velocity [V_n, V_e] (m/s), a random walk of density
``current_psd``: x = [x, y, z, psi, u, v, w, r, V_n, V_e].  The first eight
keep their meaning (v is over the ground, as the DVL's bottom track
measures it); v_dot is then eq. (2) in the current, the hydrodynamic terms
on the velocity through the water
(:meth:`uuv_core.falcon.Falcon.acceleration_in_current`).  With
the kinematic prediction the current would not be observable: refused.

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
cached per dt; only the entries T changes are recomputed each step.

filterpy integration: :class:`_FilterpyEKF` overrides ``predict_x`` to
compute the nonlinear transition together with F and Q at the prior state, so
filterpy's own ``predict`` then propagates P = F P F^T + Q.  Every
measurement here is linear, a selection H of state components (of a sensor
or of a stack of sensors), with a residual that wraps the heading
components; it is fused by :meth:`_FilterpyEKF.update_selection`, filterpy's
``ExtendedKalmanFilter.update`` equations (Joseph form) with H's structure
used instead of multiplied out and the gain from a Cholesky solve instead
of a general inverse of S (equal to filterpy's update up to rounding, as
tested).

Updates, innovation gating and resets.  Each measurement is checked: a
non-finite value is rejected and counted ("nonfinite"); the innovation y and
S = H P H^T + R give the squared Mahalanobis distance d^2 = y^T S^-1 y, and
d^2 > chi2.ppf(gate_probability, dim z) rejects the measurement ("gated"),
leaving the state untouched.  Two exceptions, as PX4's
EKF2 does: the first measurement of a sensor after :meth:`FalconEKF.reset`
is never rejected (it initialises the estimate from whatever prior guess: an
ordinary update if it passes the gate, otherwise the components it measures
are set to it with variance R; either way it counts as "accepted"), and
after ``reset_after_rejections`` consecutive gated measurements of one sensor
the filter resets the components that sensor measures to its measurement
(variance R, cross-covariances zero) and counts a "reset" -- a filter whose
estimate has drifted away never locks itself out of its sensors.

Batched updates.  The measurements of one control step share one time stamp.
:meth:`FalconEKF.handle_all` gates each of them individually against the
prior of that instant (its own innovation, S = H_k P H_k^T + R_k, chi-square
threshold and counters, as above), then fuses all the accepted ones in ONE
filterpy update with the stacked z = [z_1; ...; z_n], H = [H_1; ...; H_n] and
R = blockdiag(R_1, ..., R_n).  This is exact, not an approximation: every
h_k(x) = H_k x is linear, so the EKF update is the exact Gaussian
conditioning, and the sensors' noises are independent (R block-diagonal), so
conditioning on them together or one after the other gives the same
posterior -- in information form P+^-1 = P^-1 + sum_k H_k^T R_k^-1 H_k and
P+^-1 x+ = P^-1 x + sum_k H_k^T R_k^-1 z_k, whatever the grouping and order.
The heading residual is wrapped against the prior psi rather than the psi
the earlier measurements of the step moved: the same 2 pi branch unless the
residual is within that (tiny) move of +-pi.  The result equals sequential
:meth:`FalconEKF.handle` calls up to float rounding (tested to 1e-9 over
40 s of the helix with initialisation and resets).  Resets are
not Kalman updates: the accepted measurements before a reset in the batch
are fused first, so the order of the sequence is kept.  The one difference
from one-by-one handling: sequential calls gate (and report ``last_nis``)
against the posterior of the measurements handled before in the same step,
handle_all against the prediction, independently of the order in the batch.
``last_nis`` therefore differs for a sensor correlated with one fused before
it (e.g. the DVL after the compass), and a gating decision differs only when
the two values straddle the threshold.

The process model and the gating run on Python floats (numpy's per-call
overhead dominates on 4- and 8-vectors), the prediction writes into
preallocated F and Q, and the update runs once per step for the whole
batch rather than once per measurement.  The sensors due at a step follow
fixed rates, so a few sequences of kinds repeat: each is resolved once into
a plan (its sensors, offsets, stacked index and R), the gating reads its
S_k as the diagonal blocks of the batch's stacked S = P[idx, idx] + R, and
when every measurement of the batch is accepted against the prior the
update reuses that S, P H^T and the gating's residuals.  The covariance
products stay numpy's dense 8x8 ones (filterpy's F P F^T + Q and the
Joseph form on index arrays): at this size a product costs about one
numpy call whatever F's sparsity, and a blockwise form would need more
calls, not fewer.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, NamedTuple

import numpy as np
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import ExtendedKalmanFilter
from scipy.linalg.lapack import dposv
from scipy.stats import chi2

from uuv_core.gnc import ssa
from uuv_core.config import Section
from uuv_core.falcon import Falcon

from .disturbance_observer import PARAMS as DISTURBANCE_PARAMS, DisturbanceObserver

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


def angle_residual(z: np.ndarray, hx: np.ndarray) -> np.ndarray:
    """filterpy ``residual=`` for angles: wrap(z - h(x))."""
    return ssa(np.subtract(z, hx))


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
    #: estimate the water current [V_n, V_e] as two more states (dynamic prediction only)
    current_states: bool = False
    #: spectral density of the current's random walk, (m/s)^2/s
    current_psd: float = 1e-5
    #: standard deviation of the initial current estimate (zero), m/s
    current_initial_std: float = 0.3
    #: the generalised-force disturbance observer (:mod:`autopilot.disturbance_observer`)
    disturbance: bool = False
    disturbance_time: float = 2.0  #: s, its time constant T_d
    disturbance_limit: float = 0.5  #: share of each axis' tau_m

    @classmethod
    def from_config(cls, section: Section) -> "EstimatorSettings":
        """From the ``[estimator]`` table (a file's root holding it is accepted)."""
        if not section.has("prediction") and section.has("estimator"):
            section = section.section("estimator")
        prediction = section.string("prediction", choices=PREDICTIONS)
        defaults = cls.__dataclass_fields__
        current_states = section.boolean("current_states", default=defaults["current_states"].default)
        if current_states and prediction != "dynamic":
            raise section.error("current_states", "needs prediction = \"dynamic\": the current acts on the "
                                "vehicle only through the model's hydrodynamic forces, so a kinematic "
                                "prediction cannot observe it")
        dist = DISTURBANCE_PARAMS.read(section)
        return cls(
            disturbance=bool(dist["disturbance"]), disturbance_time=dist["disturbance_time"],
            disturbance_limit=dist["disturbance_limit"],
            prediction=prediction,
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
            current_states=current_states,
            current_psd=section.number("current_psd", gt=0.0, default=defaults["current_psd"].default),
            current_initial_std=section.number("current_initial_std", gt=0.0,
                                               default=defaults["current_initial_std"].default),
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
# The process model runs once per control step on 4- and 8-vectors, where
# numpy's per-call overhead dominates: it is computed on Python floats and
# written into preallocated arrays (the same equations as the matrix form in
# the docstrings; equal to it up to float rounding, as tested).

#: flat indices of F (8x8, row major) that the transition writes: the pose rows
#: 0..3 x columns 3..7 (d pose / d psi, d pose / d v) and the velocity block
_F_POSE = np.array([8 * i + j for i in range(4) for j in range(3, 8)])
_F_VEL = np.array([8 * i + j for i in range(4, 8) for j in range(4, 8)])
_I4_FLAT = np.eye(4).reshape(-1).tolist()


def dynamics_jacobian(model: Falcon, v: np.ndarray) -> np.ndarray:
    """A = d v_dot / d v of ``model.acceleration`` (tau held), 4x4
    (:meth:`uuv_core.falcon.Falcon.acceleration_jacobian_rows`)."""
    u, vv, w, r = np.asarray(v, dtype=float).tolist()
    return np.array(model.acceleration_jacobian_rows(u, vv, w, r))


def _transition(x: list[float], dt: float, a: list[float] | None, A: list[list[float]] | None
                ) -> tuple[list[float], list[float], list[float] | None]:
    """:func:`transition` on floats: (x_next, F[_F_POSE], F[_F_VEL] or None).

    ``a`` = v_dot and ``A`` = d v_dot / d v for the dynamic prediction, None
    for the kinematic one (then F's velocity block is the identity).
    """
    px, py, pz, psi, u, vv, w, r = x
    if a is None:
        um, vm, wm, rm = u, vv, w, r
        v_next = [u, vv, w, r]
    else:
        h = 0.5 * dt
        um, vm, wm, rm = u + h * a[0], vv + h * a[1], w + h * a[2], r + h * a[3]
        v_next = [u + dt * a[0], vv + dt * a[1], w + dt * a[2], r + dt * a[3]]
    phi = psi + 0.5 * dt * rm
    c, s = math.cos(phi), math.sin(phi)
    # d/dphi of dt J(phi) [um, vm]
    ex, ey = dt * (-s * um - c * vm), dt * (c * um - s * vm)
    x_next = [px + dt * (c * um - s * vm), py + dt * (s * um + c * vm), pz + dt * wm, psi + dt * rm,
              *v_next]
    # G = d p_next / d v_m; F[0:4, 4:8] = G (kinematic) or G Vm, Vm = I + dt/2 A
    g00, g01, g03 = dt * c, -dt * s, 0.5 * dt * ex
    g10, g11, g13 = dt * s, dt * c, 0.5 * dt * ey
    if A is None:
        pose = [ex, g00, g01, 0.0, g03,
                ey, g10, g11, 0.0, g13,
                0.0, 0.0, 0.0, dt, 0.0,
                1.0, 0.0, 0.0, 0.0, dt]
        return x_next, pose, None
    # Vm = I + dt/2 A and I + dt A, unrolled (4x4 on floats)
    (a00, a01, a02, a03), (a10, a11, a12, a13), (a20, a21, a22, a23), (a30, a31, a32, a33) = A
    h = 0.5 * dt
    v00, v01, v02, v03 = 1.0 + h * a00, h * a01, h * a02, h * a03
    v10, v11, v12, v13 = h * a10, 1.0 + h * a11, h * a12, h * a13
    v20, v21, v22, v23 = h * a20, h * a21, 1.0 + h * a22, h * a23
    v30, v31, v32, v33 = h * a30, h * a31, h * a32, 1.0 + h * a33
    pose = [ex, g00 * v00 + g01 * v10 + g03 * v30, g00 * v01 + g01 * v11 + g03 * v31,
            g00 * v02 + g01 * v12 + g03 * v32, g00 * v03 + g01 * v13 + g03 * v33,
            ey, g10 * v00 + g11 * v10 + g13 * v30, g10 * v01 + g11 * v11 + g13 * v31,
            g10 * v02 + g11 * v12 + g13 * v32, g10 * v03 + g11 * v13 + g13 * v33,
            0.0, dt * v20, dt * v21, dt * v22, dt * v23,
            1.0, dt * v30, dt * v31, dt * v32, dt * v33]
    vel = [1.0 + dt * a00, dt * a01, dt * a02, dt * a03,
           dt * a10, 1.0 + dt * a11, dt * a12, dt * a13,
           dt * a20, dt * a21, 1.0 + dt * a22, dt * a23,
           dt * a30, dt * a31, dt * a32, 1.0 + dt * a33]
    return x_next, pose, vel


def transition(x: np.ndarray, dt: float, model: Falcon | None = None,
               tau: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The discrete process model and its Jacobian: (x_next, F).

    Kinematic when ``model`` or ``tau`` is None, dynamic otherwise (module
    docstring).
    """
    xl = np.asarray(x, dtype=float).tolist()
    a = A = None
    if model is not None and tau is not None:
        a = model.acceleration(np.asarray(x[4:8], dtype=float), tau).tolist()
        A = model.acceleration_jacobian_rows(*xl[4:8])
    x_next, pose, vel = _transition(xl, dt, a, A)
    F = np.eye(DIM_X)
    flat = F.reshape(-1)
    flat[_F_POSE] = pose
    if vel is not None:
        flat[_F_VEL] = vel
    return np.array(x_next), F


# -- the water current ----------------------------------------------------------
# With ``current_states`` the state gains the current's NED velocity
# c = [V_n, V_e] (m/s, where the water flows to), a random walk c_dot = w_c
# (Fossen 2011, sec. 8.3 with mu = 0; the slow, irrotational current of
# sim_vehicle's world).  The position fixes and the DVL's bottom track see
# the motion over the ground only; the current enters through eq. (2) in the
# current, whose hydrodynamic terms act on the velocity through the water
# v_r = v - [R(psi)^T c; 0, 0] (uuv_core.falcon, "eq. (2) in an ocean
# current").  It is observable where the thrust the model needs for the
# motion through the water differs from what the vehicle's motion over the
# ground shows: only with the dynamic prediction.

#: flat indices of the pose rows 0..3 x columns 3..7 of a 10x10 F
_F_POSE_10 = np.array([10 * i + j for i in range(4) for j in range(3, 8)])


#: flat indices of rows 0..7 x columns 3..9 of a 10x10 F: d [p, v]_next / d [psi, v, c]
_F_BLOCK_10 = np.array([10 * i + j for i in range(8) for j in range(3, 10)])


def _transition_in_current(x: list[float], dt: float, a: list[float], Ja: list[list[float]]
                           ) -> tuple[list[float], list[float]]:
    """The 10-state dynamic transition on floats: (x_next, F[_F_BLOCK_10]).

    The midpoint rule of the module docstring with v_dot = a(psi, v, c):
    v_m = v + dt/2 a, phi = psi + dt/2 r_m, p_next = p + dt J(phi) v_m,
    v_next = v + dt a, c_next = c.  F is the identity except rows x..r
    against columns psi, v, c (the other columns of those rows and the
    current's rows are the identity's), by the chain rule through v_m and
    phi: ``Ja`` = d a / d [psi, u, v, w, r, V_n, V_e] (columns 3..9 of the
    state), D v_m = dt/2 Ja + [0 I 0], D phi = e_psi + dt/2 D r_m,
    D p_xy = dt (J(phi) D v_m,xy + d J(phi)/d phi v_m,xy D phi).
    """
    h = 0.5 * dt
    psi, u, vv, w, r = x[3], x[4], x[5], x[6], x[7]
    um, vm, wm, rm = u + h * a[0], vv + h * a[1], w + h * a[2], r + h * a[3]
    phi = psi + h * rm
    cs, sn = math.cos(phi), math.sin(phi)
    x_next = [x[0] + dt * (cs * um - sn * vm), x[1] + dt * (sn * um + cs * vm), x[2] + dt * wm, psi + dt * rm,
              u + dt * a[0], vv + dt * a[1], w + dt * a[2], r + dt * a[3], x[8], x[9]]
    # D v_m (4 x 7 over [psi, u, v, w, r, V_n, V_e])
    Dvm = [[h * e for e in row] for row in Ja]
    for k in range(4):
        Dvm[k][k + 1] += 1.0
    Dphi = [h * e for e in Dvm[3]]
    Dphi[0] += 1.0
    dRx, dRy = -sn * um - cs * vm, cs * um - sn * vm  # d J(phi) [u_m, v_m] / d phi
    d0, d1, d2, d3 = Dvm
    block = [dt * (cs * e0 - sn * e1 + dRx * ep) for e0, e1, ep in zip(d0, d1, Dphi)]
    block += [dt * (sn * e0 + cs * e1 + dRy * ep) for e0, e1, ep in zip(d0, d1, Dphi)]
    block += [dt * e for e in d2]
    row3 = [dt * e for e in d3]
    row3[0] += 1.0
    block += row3
    for k, row in enumerate(Ja):
        vel = [dt * e for e in row]
        vel[k + 1] += 1.0
        block += vel
    return x_next, block


def transition_in_current(x: np.ndarray, dt: float, model: Falcon, tau: np.ndarray | None
                          ) -> tuple[np.ndarray, np.ndarray]:
    """(x_next, F) of the 10-state filter [p, v, V_n, V_e]: dynamic in the
    current with ``tau``, kinematic (the current held) without it."""
    xl = np.asarray(x, dtype=float).tolist()
    if tau is None:
        x8, pose, _ = _transition(xl[:DIM_X], dt, None, None)
        F = np.eye(DIM_X + 2)
        F.reshape(-1)[_F_POSE_10] = pose
        return np.array(x8 + xl[DIM_X:]), F
    a, Ja = model.acceleration_in_current(xl[3], xl[4:8], xl[8:10], np.asarray(tau, dtype=float).tolist())
    x_next, block = _transition_in_current(xl, dt, a, Ja)
    F = np.eye(DIM_X + 2)
    F.reshape(-1)[_F_BLOCK_10] = block
    return np.array(x_next), F


class _ProcessNoise:
    """Q(dt, psi) = T Q_body(dt) T^T with Q_body cached per dt.

    Q_body (filterpy's ``Q_continuous_white_noise``, axis-by-axis scaled)
    couples only the components of one axis: its rows x and y are nonzero at
    (x, x), (x, u), (y, y), (y, v) only.  T = blockdiag(J(psi), I) therefore
    changes just the entries between x, y and x, y, u, v, which are written
    from their closed forms into a copy of Q_body.
    """

    #: the entries T changes: (0,0) (0,1) (1,0) (1,1) (0,4) (4,0) (0,5) (5,0) (1,4) (4,1) (1,5) (5,1)
    _ENTRIES = ((0, 0), (0, 1), (1, 0), (1, 1), (0, 4), (4, 0), (0, 5), (5, 0), (1, 4), (4, 1), (1, 5), (5, 1))

    def __init__(self, psd: np.ndarray, current_psd: float | None = None):
        """``current_psd``: with the current states, Q gets two more
        diagonal entries, the random walk's q_c dt (Fossen 2011, sec. 8.3)."""
        self.scale = np.sqrt(np.outer(np.tile(psd, 2), np.tile(psd, 2)))
        self.current_psd = current_psd
        self.dim = DIM_X if current_psd is None else DIM_X + 2
        self._IDX = np.array([i * self.dim + j for i, j in self._ENTRIES])
        self._cache: dict[float, tuple[np.ndarray, tuple[float, float, float, float]]] = {}
        self._buffer = np.zeros((self.dim, self.dim))
        self._buffer_dt = float("nan")  # the dt whose Q_body the buffer holds

    def _body(self, dt: float) -> tuple[np.ndarray, tuple[float, float, float, float]]:
        entry = self._cache.get(dt)
        if entry is None:
            if len(self._cache) > 32:
                self._cache.clear()
            Q = Q_continuous_white_noise(2, dt=dt, spectral_density=1.0, block_size=4,
                                         order_by_dim=False) * self.scale
            if self.current_psd is not None:
                Q = np.pad(Q, (0, 2))
                Q[DIM_X, DIM_X] = Q[DIM_X + 1, DIM_X + 1] = self.current_psd * dt
            Q.setflags(write=False)
            structure = np.zeros((2, self.dim), dtype=bool)
            structure[0, [0, 4]] = structure[1, [1, 5]] = True
            assert not Q[0:2][~structure].any()  # what _rotate relies on
            entry = self._cache[dt] = (Q, (float(Q[0, 0]), float(Q[1, 1]), float(Q[0, 4]), float(Q[1, 5])))
        return entry

    def body(self, dt: float) -> np.ndarray:
        """Q_body(dt) (cached, read-only)."""
        return self._body(dt)[0]

    def __call__(self, dt: float, psi: float, out: np.ndarray | None = None) -> np.ndarray:
        """Q(dt, psi) (a new array, or written into ``out``: dim x dim, C-contiguous)."""
        Qb, consts = self._body(dt)
        if out is None:
            out = Qb.copy()
        else:
            np.copyto(out, Qb)
        return self._rotate(out, consts, psi)

    def into_buffer(self, dt: float, psi: float) -> np.ndarray:
        """Q(dt, psi) in this object's own buffer, overwritten by the next call
        (Q_body is copied in only when dt changed)."""
        Qb, consts = self._body(dt)
        out = self._buffer
        if dt != self._buffer_dt:
            np.copyto(out, Qb)
            self._buffer_dt = dt
        return self._rotate(out, consts, psi)

    def _rotate(self, out: np.ndarray, consts: tuple[float, float, float, float], psi: float) -> np.ndarray:
        """Q_body in ``out`` -> T Q_body T^T (only the entries T changes)."""
        a0, a1, b0, b1 = consts
        c, s = math.cos(psi), math.sin(psi)
        xy = c * s * (a0 - a1)
        out.reshape(-1)[self._IDX] = [c * c * a0 + s * s * a1, xy, xy, s * s * a0 + c * c * a1,
                                      c * b0, c * b0, -s * b1, -s * b1, s * b0, s * b0, c * b1, c * b1]
        return out


class _FilterpyEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear prediction of this module and an
    update for selection measurements.

    ``predict(u=(dt, tau))``: :meth:`predict_x` sets F and Q at the prior
    state and advances x; filterpy's ``predict`` then does P = F P F^T + Q.

    :meth:`update_selection` is filterpy's ``update`` for the measurements
    of this filter, z = H x + noise with H a selection of state components
    (z = x[index]): the same equations (Joseph form) with H's structure
    used instead of multiplied out, and the gain from a Cholesky solve
    instead of filterpy's general inverse of S (S = H P H^T + R is small and
    symmetric positive definite; LAPACK's ``dposv``):

        P H^T = P[:, index],   S = P[index, index] + R,   K = P H^T S^-1
        x+ = x + K y,          y = residual(z, x[index])
        P+ = (I - K H) P (I - K H)^T + K R K^T = A + (K R - A H^T) K^T,
             A = (I - K H) P = P - K P[index, :],   A H^T = A[:, index]

    It leaves filterpy's attributes as its ``update`` does (x, P, K, S, y,
    z, x_post, P_post), except ``SI``, which is not formed (None).  On this
    filter's 8x8 covariance with up to 8 measured components the general
    form's products with the 0/1 matrix H, the inverse and filterpy's
    per-call argument handling are most of an update's time; an index
    array is applied with ``take`` (numpy's fancy indexing costs more per
    call on arrays this small).  filterpy's object is kept: its predict,
    attributes and tests are the reference this update is checked against.
    """

    def __init__(self, step: Callable[[np.ndarray, Any], tuple[np.ndarray, np.ndarray, np.ndarray]],
                 dim_x: int = DIM_X):
        super().__init__(dim_x=dim_x, dim_z=3)
        self._step = step
        self.x = np.zeros(dim_x)  # 1-D state: filterpy's update works with 1-D x and z

    def predict_x(self, u=0):
        self.x, self.F, self.Q = self._step(self.x, u)

    def update_selection(self, z: np.ndarray | list[float], index: slice | np.ndarray, R: np.ndarray,
                         residual: Callable[[np.ndarray, np.ndarray], np.ndarray] = np.subtract, *,
                         y: list[float] | None = None, PHT: np.ndarray | None = None,
                         S: np.ndarray | None = None) -> None:
        """The EKF update for z = x[index] + noise of covariance R (class docstring).

        ``y`` (the residual), ``PHT`` (P H^T) and ``S`` (P[index, index] + R),
        when given, are those of the current x and P, already formed by the
        caller (the gating of :meth:`FalconEKF.handle_all`); they are then
        not formed again.
        """
        P = self.P
        take = type(index) is not slice  # an index array: take() rather than fancy indexing
        if PHT is None:
            PHT = P.take(index, 1) if take else P[:, index]
            S = (PHT.take(index, 0) if take else PHT[index]) + R
        _, KT, info = dposv(S, PHT.T, lower=1)  # S K^T = (P H^T)^T
        if info != 0:
            raise np.linalg.LinAlgError(f"innovation covariance not positive definite (LAPACK dposv info {info})")
        K = KT.T
        z = np.array(z, dtype=float)
        if y is None:
            y = residual(z, self.x.take(index) if take else self.x[index])
        else:
            y = np.array(y)
        self.x = self.x + K.dot(y)
        A = P - K.dot(P.take(index, 0) if take else P[index])
        # A (I - K H)^T + K R K^T = A + (K R - A H^T) K^T
        self.P = A + (K.dot(R) - (A.take(index, 1) if take else A[:, index])).dot(KT)
        self.S, self.SI, self.K, self.y = S, None, K, y
        self._log_likelihood = self._likelihood = self._mahalanobis = None
        self.z = z
        self.x_post = self.x.copy()
        self.P_post = self.P.copy()


@dataclass
class _Prediction:
    """A prediction computed ahead (:meth:`FalconEKF.predict_ahead`): its
    input, the x and P objects it started from, and x, P and the priors
    after it.  The filter's updates and resets replace x and P, never write
    them in place, so the same objects are the same state."""

    dt: float
    tau: list[float] | None
    x_from: np.ndarray
    P_from: np.ndarray
    x: np.ndarray
    P: np.ndarray
    x_prior: np.ndarray
    P_prior: np.ndarray

    def applies(self, dt: float, tau: list[float] | None, ekf) -> bool:
        return dt == self.dt and tau == self.tau and ekf.x is self.x_from and ekf.P is self.P_from

    def install(self, ekf) -> None:
        ekf.x, ekf.P, ekf.x_prior, ekf.P_prior = self.x, self.P, self.x_prior, self.P_prior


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


def _nis(S: list[list[float]], y: list[float]) -> float:
    """y^T S^-1 y for a small S (closed forms: S^-1 = adj(S) / det(S))."""
    n = len(y)
    if n == 1:
        return y[0] * y[0] / S[0][0]
    if n == 2:
        (a, b), (c, d) = S
        y0, y1 = y
        return (d * y0 * y0 - (b + c) * y0 * y1 + a * y1 * y1) / (a * d - b * c)
    if n == 3:
        (s00, s01, s02), (s10, s11, s12), (s20, s21, s22) = S
        c00, c01, c02 = s11 * s22 - s12 * s21, s12 * s20 - s10 * s22, s10 * s21 - s11 * s20
        c10, c11, c12 = s02 * s21 - s01 * s22, s00 * s22 - s02 * s20, s01 * s20 - s00 * s21
        c20, c21, c22 = s01 * s12 - s02 * s11, s02 * s10 - s00 * s12, s00 * s11 - s01 * s10
        y0, y1, y2 = y
        q = (y0 * (c00 * y0 + c01 * y1 + c02 * y2) + y1 * (c10 * y0 + c11 * y1 + c12 * y2)
             + y2 * (c20 * y0 + c21 * y1 + c22 * y2))
        return q / (s00 * c00 + s01 * c01 + s02 * c02)
    ya = np.array(y)
    return float(ya @ np.linalg.solve(np.array(S), ya))


@dataclass(eq=False)  # hashed by identity: a key of FalconEKF._models
class _SensorModel:
    name: str
    sl: slice
    angular: bool
    R: np.ndarray
    gate: float
    counters: SensorCounters = field(default_factory=SensorCounters)

    def __post_init__(self) -> None:
        self.start = self.sl.start
        self.size = self.sl.stop - self.sl.start


class _MeasurementModel:
    """z = H x + noise for a tuple of sensors measured together, for filterpy.

    H stacks the sensors' selection rows, R is block-diagonal (independent
    sensors), and ``residual`` wraps the heading components only.  One sensor
    alone is the 1-tuple.  Built once per combination and cached.
    """

    def __init__(self, sensors: tuple[_SensorModel, ...], dim_x: int = DIM_X):
        idx = [i for m in sensors for i in range(m.sl.start, m.sl.stop)]
        n = len(idx)
        H = np.zeros((n, dim_x))
        H[np.arange(n), idx] = 1.0
        R = np.zeros((n, n))
        angles: list[int] = []
        off = 0
        for m in sensors:
            R[off:off + m.size, off:off + m.size] = m.R
            if m.angular:
                angles.extend(range(off, off + m.size))
            off += m.size
        H.setflags(write=False)
        R.setflags(write=False)
        self.H, self.R = H, R
        self.HJacobian = lambda x: H
        #: the measured components: a slice when contiguous (basic indexing, views)
        self.index: slice | np.ndarray
        if idx == list(range(idx[0], idx[0] + n)):
            self.index = slice(idx[0], idx[0] + n)
        else:
            self.index = np.array(idx)
        index = self.index
        self.Hx = lambda x: x[index]
        if angles:
            ang = tuple(angles)

            def residual(z: np.ndarray, hx: np.ndarray) -> np.ndarray:
                y = np.subtract(z, hx)
                for k in ang:
                    y[k] = ssa(y.item(k))
                return y

            self.residual = residual
        else:
            self.residual = np.subtract

    def blocks(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P H^T, S = H P H^T + R) = (P[:, index], P[index, index] + R)."""
        index = self.index
        if type(index) is slice:
            PHT = P[:, index]
            return PHT, PHT[index] + self.R
        PHT = P.take(index, 1)
        return PHT, PHT.take(index, 0) + self.R


class _BatchPlan:
    """A batch's sequence of measurement kinds, resolved once: per entry its
    sensor (None for a kind the filter does not fuse), its offset in the
    stacked vector of the batch's fused sensors (whose
    :class:`_MeasurementModel` is ``model``, None when there are none), its
    size, the first state component it measures and whether it is an angle."""

    def __init__(self, sensors: list[_SensorModel | None], model: _MeasurementModel | None):
        self.known = [m for m in sensors if m is not None]
        self.model = model
        #: per entry None or (sensor, offset, size, first state index, is an angle)
        self.entries: list[tuple[_SensorModel, int, int, int, bool] | None] = []
        off = 0
        for m in sensors:
            self.entries.append(None if m is None else (m, off, m.size, m.start, m.angular))
            if m is not None:
                off += m.size


class _Reading(NamedTuple):
    """A measurement given to an ``update_*`` method (Measurement-like)."""

    kind: str
    value: Any
    t: float | None


# -- the estimator -------------------------------------------------------------
class FalconEKF:
    """The 8-state EKF of the Falcon (10 states with the water current:
    :attr:`current`, :attr:`current_std`).

    Each control step: the measurements that arrived, through
    :meth:`handle_all` (one stacked filterpy update for all of them, the fast
    path) or one by one through :meth:`handle` / the ``update_*`` methods
    (sequential updates), then ``predict(dt, tau)``.  ``model`` (the
    autopilot's :class:`Falcon`) is required for ``prediction = "dynamic"``.
    """

    def __init__(self, settings: EstimatorSettings, model: Falcon | None = None,
                 p0: np.ndarray | None = None, v0: np.ndarray | None = None):
        if settings.prediction not in PREDICTIONS:
            raise ValueError(f"prediction must be one of {PREDICTIONS}, got {settings.prediction!r}")
        if settings.prediction == "dynamic" and model is None:
            raise ValueError("prediction = 'dynamic' needs the autopilot's Falcon model")
        if settings.current_states and settings.prediction != "dynamic":
            raise ValueError("current_states needs prediction = 'dynamic' (a kinematic prediction "
                             "cannot observe the current)")
        self.settings = settings
        self.model = model
        self.dynamic = settings.prediction == "dynamic"
        self.current_states = settings.current_states
        #: state dimension: 8, or 10 with the current states
        self.dim = DIM_X + 2 if self.current_states else DIM_X
        q_c = settings.current_psd if self.current_states else None
        self._q_kinematic = _ProcessNoise(settings.acceleration_psd, q_c)
        self._q_dynamic = _ProcessNoise(settings.model_error_psd, q_c)
        std0 = settings.initial_std
        if self.current_states:
            std0 = np.r_[std0, settings.current_initial_std, settings.current_initial_std]
        self._P0 = np.diag(std0 ** 2)
        # F (and Q, in _ProcessNoise) are rewritten in place by every prediction
        self._F = np.eye(self.dim)
        self._F_vel_identity = True
        self._ekf = _FilterpyEKF(self._step, self.dim)
        self._sensors: dict[str, _SensorModel] = {}
        for name, (sl, angular) in SENSORS.items():
            n = sl.stop - sl.start
            R = np.eye(n) * settings.measurement_std(name) ** 2
            self._sensors[name] = _SensorModel(name, sl, angular, R,
                                               float(chi2.ppf(settings.gate_probability, n)))
        self._models: dict[tuple[_SensorModel, ...], _MeasurementModel] = {}
        self._plans: dict[tuple[str, ...], _BatchPlan] = {}
        self.ignored: dict[str, int] = {}
        self.t = 0.0
        self._ahead: _Prediction | None = None
        self.observer: DisturbanceObserver | None = None
        self._observer_key: tuple | None = None
        self.configure_disturbance(settings)
        self.reset(p0, v0)

    def configure_disturbance(self, settings: EstimatorSettings) -> None:
        """The disturbance observer of ``settings`` (EKF_DIST*), built anew
        when they differ from the running one's (its estimate restarts at 0)."""
        key = (settings.disturbance, settings.disturbance_time, settings.disturbance_limit)
        if key == self._observer_key:
            return
        self._observer_key = key
        self.settings = dataclasses.replace(self.settings, disturbance=settings.disturbance,
                                            disturbance_time=settings.disturbance_time,
                                            disturbance_limit=settings.disturbance_limit)
        #: the generalised-force disturbance the model lacks (:attr:`disturbance`)
        self.observer = (DisturbanceObserver(self.model, settings.disturbance_time, settings.disturbance_limit)
                         if settings.disturbance and self.model is not None else None)

    @classmethod
    def from_config(cls, section: Section, model: Falcon | None = None, **kwargs) -> "FalconEKF":
        return cls(EstimatorSettings.from_config(section), model, **kwargs)

    # -- state access ----------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        """The state: [x, y, z, psi, u, v, w, r], then [V_n, V_e] with the
        current states (a copy)."""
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
        return ssa(self._ekf.x.item(3))

    @property
    def current(self) -> np.ndarray:
        """Estimated water current [V_n, V_e] (m/s, NED; where the water flows
        to); zeros without the current states."""
        if not self.current_states:
            return np.zeros(2)
        return self._ekf.x[DIM_X:DIM_X + 2].copy()

    @property
    def current_std(self) -> np.ndarray:
        """Standard deviations of V_n, V_e (m/s); zeros without the current states."""
        if not self.current_states:
            return np.zeros(2)
        return np.sqrt(np.diag(self._ekf.P)[DIM_X:DIM_X + 2])

    @property
    def disturbance(self) -> np.ndarray:
        """The generalised force [X, Y, Z, N] (N, N m, body frame) the model
        lacks (:mod:`autopilot.disturbance_observer`); zeros without it."""
        if self.observer is None:
            return np.zeros(4)
        return self.observer.d.copy()

    @property
    def P(self) -> np.ndarray:
        """State covariance, 8x8, or 10x10 with the current states (a copy)."""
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
        if not all(c[name].counters.accepted > 0 for name in s.converged_sensors):
            return False
        diag = self._ekf.P.diagonal().tolist()
        # std < threshold, a NaN or negative variance failing it (as NaN < x does)
        return (all(var >= 0.0 and math.sqrt(var) < s.converged_position_std for var in diag[0:3])
                and diag[3] >= 0.0 and math.sqrt(diag[3]) < s.converged_heading_std)

    @property
    def counters(self) -> dict[str, dict[str, float]]:
        """Per sensor: accepted, gated, nonfinite, resets, ... (copies)."""
        return {name: m.counters.as_dict() for name, m in self._sensors.items()}

    @property
    def filter(self) -> ExtendedKalmanFilter:
        """The underlying filterpy object (for inspection; do not mutate; its F
        and Q are rewritten in place by the next prediction)."""
        return self._ekf

    # -- reset / predict -------------------------------------------------------
    def reset(self, p0: np.ndarray | None = None, v0: np.ndarray | None = None) -> None:
        """State to (p0, v0) (zeros if omitted), P to the initial covariance,
        counters cleared; the next measurement of every sensor is ungated.
        The current estimate, with the current states, restarts at zero."""
        self._ahead = None
        x = np.zeros(self.dim)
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
        if self.observer is not None:
            self.observer.reset()

    def _step(self, x: np.ndarray, u: tuple[float, list[float] | None]):
        """(x_next, F, Q) at the prior x; F and Q are this filter's buffers."""
        dt, tau = u
        if self.current_states:
            return self._step_in_current(x, dt, tau)
        xl = x.tolist()
        if tau is not None and self.dynamic:
            a = self.model.acceleration_of(xl[4:8], tau)
            A = self.model.acceleration_jacobian_rows(xl[4], xl[5], xl[6], xl[7])
            q = self._q_dynamic
        else:
            a = A = None
            q = self._q_kinematic
        x_next, pose, vel = _transition(xl, dt, a, A)
        flat = self._F.reshape(-1)  # a view (not kept: a copied filter keeps its own F)
        flat[_F_POSE] = pose
        if vel is not None:
            flat[_F_VEL] = vel
            self._F_vel_identity = False
        elif not self._F_vel_identity:
            flat[_F_VEL] = _I4_FLAT
            self._F_vel_identity = True
        return np.array(x_next), self._F, q.into_buffer(dt, xl[3])

    def _step_in_current(self, x: np.ndarray, dt: float, tau: list[float] | None):
        """(x_next, F, Q) of the 10-state filter (:func:`transition_in_current`)."""
        xl = x.tolist()
        F = np.eye(self.dim)  # a new F each step: the block's columns differ between the two modes
        if tau is None:
            q = self._q_kinematic
            x8, pose, _ = _transition(xl[:DIM_X], dt, None, None)
            x_next = x8 + xl[DIM_X:]
            F.reshape(-1)[_F_POSE_10] = pose
        else:
            q = self._q_dynamic
            a, Ja = self.model.acceleration_in_current(xl[3], xl[4:8], xl[8:10], tau)
            x_next, block = _transition_in_current(xl, dt, a, Ja)
            F.reshape(-1)[_F_BLOCK_10] = block
        self._F = F
        return np.array(x_next), F, q.into_buffer(dt, xl[3])

    def _prediction_input(self, dt: float, tau) -> tuple[float, list[float] | None]:
        dt = float(dt)
        if not math.isfinite(dt) or dt < 0.0:
            raise ValueError(f"dt must be finite and >= 0, got {dt}")
        if tau is not None and self.dynamic:
            tau_a = np.asarray(tau, dtype=float)
            tau = tau_a.tolist() if tau_a.shape == (4,) else None
            if tau is not None and not all(map(math.isfinite, tau)):
                tau = None
        else:
            tau = None  # the kinematic prediction does not use it
        return dt, tau

    def predict(self, dt: float, tau: np.ndarray | None = None) -> None:
        """Propagate by ``dt`` seconds; ``tau`` is the applied generalised force
        [X, Y, Z, N] over the step (used by the dynamic prediction only).

        When :meth:`predict_ahead` computed this prediction (the same dt and
        tau, from the same x and P), its result is installed instead of
        computed again: the same numbers, already there.

        The disturbance observer takes this step's velocity estimate and
        ``tau`` first (once the filter has converged: before, its velocity
        is the prior's guess)."""
        if self.observer is not None:
            if tau is not None and self.converged:
                self.observer.update(self._ekf.x[4:8], float(dt), tau)
            else:
                self.observer.restart()
        dt, tau = self._prediction_input(dt, tau)
        ahead, self._ahead = self._ahead, None
        if dt == 0.0:
            return
        ekf = self._ekf
        if ahead is not None and ahead.applies(dt, tau, ekf):
            ahead.install(ekf)
        else:
            ekf.predict(u=(dt, tau))
            P = ekf.P
            ekf.P = 0.5 * (P + P.T)
        self.t += dt

    def predict_ahead(self, dt: float, tau: np.ndarray | None = None) -> None:
        """Compute now the prediction a later :meth:`predict` (``dt``, ``tau``)
        will make, and keep it: x, P and their priors stay as they are (F and
        Q, the filter's buffers, already hold the coming prediction's).

        A program in lockstep knows the next step's prediction once it has
        sent its reply (the thrust over the next dt is the one it sent), and
        computes it while the simulator integrates that step, so the next
        step's critical path holds only the updates.  Any change to x or P in
        between (an update, a reset) makes the kept prediction stale, and
        :meth:`predict` then computes it afresh."""
        dt, tau = self._prediction_input(dt, tau)
        self._ahead = None
        if dt == 0.0:
            return
        ekf = self._ekf
        x, P, x_prior, P_prior = ekf.x, ekf.P, ekf.x_prior, ekf.P_prior
        ekf.predict(u=(dt, tau))
        P_next = ekf.P
        self._ahead = _Prediction(dt, tau, x, P, ekf.x, 0.5 * (P_next + P_next.T), ekf.x_prior, ekf.P_prior)
        ekf.x, ekf.P, ekf.x_prior, ekf.P_prior = x, P, x_prior, P_prior

    # -- updates -----------------------------------------------------------------
    def _measurement_model(self, sensors: list[_SensorModel]) -> _MeasurementModel:
        """The (cached) stacked measurement model of these sensors, in this order."""
        key = tuple(sensors)
        mm = self._models.get(key)
        if mm is None:
            if len(self._models) > 64:
                self._models.clear()
            mm = self._models[key] = _MeasurementModel(key, self.dim)
        return mm

    def _plan(self, kinds: tuple[str, ...]) -> _BatchPlan:
        """The (cached) plan of a batch of these kinds, in this order."""
        plan = self._plans.get(kinds)
        if plan is None:
            if len(self._plans) > 64:
                self._plans.clear()
            entries = [self._sensors.get(kind) for kind in kinds]
            known = [m for m in entries if m is not None]
            plan = self._plans[kinds] = _BatchPlan(entries, self._measurement_model(known) if known else None)
        return plan

    def _fuse(self, measurements: Iterable[Any]) -> list[bool]:
        """Gate, count and fuse Measurement-like objects (``kind``, ``value``,
        optional ``t``) of one instant.

        1. Parse, check and gate every measurement against the prior (the
           state before this call); nothing changes yet, so a malformed
           measurement raises before any of them is used.  The innovation
           covariances are the diagonal blocks of the stacked S of all the
           batch's measurements (:class:`_BatchPlan`, cached per sequence of
           kinds: the sensors due at a step follow fixed rates, so a few
           sequences repeat).
        2. In order: count, and collect the accepted ones; a measurement that
           resets its components (first measurement, reset after rejections)
           first fuses those collected so far, so the order of the sequence
           is kept; at the end the collected ones are fused in one filterpy
           update with the stacked z, H, R -- when all of them were accepted
           against the prior, with the residuals, P H^T and S of step 1.
        """
        if type(measurements) is not list and type(measurements) is not tuple:
            measurements = list(measurements)
        plan = self._plan(tuple([meas.kind for meas in measurements]))
        ekf = self._ekf
        mm = plan.model
        if mm is not None:
            x = ekf.x.tolist()
            PHT, S = mm.blocks(ekf.P)
            Sl = S.tolist()
        parsed: list[tuple] = []
        append = parsed.append
        for meas, entry in zip(measurements, plan.entries):
            if entry is None:
                append((None, meas.kind, None, None, None))
                continue
            m, off, n, i, angular = entry
            value = meas.value
            if type(value) is np.ndarray and value.ndim == 1 and value.dtype == np.float64:
                zl = value.tolist()  # what the sensors give: skip the conversion
            else:
                zl = np.asarray(value, dtype=float).reshape(-1).tolist()
            if len(zl) != n:
                raise ValueError(f"{meas.kind}: expected {n} values, got {len(zl)}")
            if n == 1:
                z0 = zl[0]
                if not math.isfinite(z0):
                    append((m, getattr(meas, "t", None), zl, None, None))
                    continue
                e = z0 - x[i]
                if angular:
                    e = ssa(e)
                append((m, getattr(meas, "t", None), zl, e * e / Sl[off][off], [e]))
                continue
            if not all(map(math.isfinite, zl)):
                append((m, getattr(meas, "t", None), zl, None, None))
                continue
            yl = [zk - xk for zk, xk in zip(zl, x[i:i + n])]
            if angular:
                yl = [ssa(e) for e in yl]
            append((m, getattr(meas, "t", None), zl, _nis([row[off:off + n] for row in Sl[off:off + n]], yl), yl))
        limit = self.settings.reset_after_rejections
        accepted: list[_SensorModel] = []
        z_accepted: list[float] = []
        y_accepted: list[float] = []
        prior = True  # nothing fused or reset yet in this batch
        results: list[bool] = []
        for m, t, zl, d2, yl in parsed:
            if m is None:
                self.ignored[t] = self.ignored.get(t, 0) + 1  # t holds the kind here
                results.append(False)
                continue
            c = m.counters
            if t is not None:
                c.last_t = float(t)
            if d2 is None:
                c.nonfinite += 1
                results.append(False)
                continue
            c.last_nis = d2
            if not d2 > m.gate:
                accepted.append(m)
                z_accepted.extend(zl)
                y_accepted.extend(yl)
                c.accepted += 1
                c.consecutive_gated = 0
                results.append(True)
            elif c.accepted == 0:
                # the first measurement contradicts the prior: the prior was a
                # guess, so take the measurement (initialisation, not a reset)
                self._fuse_accepted(accepted, z_accepted)
                self._reset_components(m, zl)
                prior = False
                c.accepted += 1
                results.append(True)
            else:
                c.gated += 1
                c.consecutive_gated += 1
                if limit and c.consecutive_gated >= limit:
                    self._fuse_accepted(accepted, z_accepted)
                    self._reset_components(m, zl)
                    prior = False
                    c.resets += 1
                    c.consecutive_gated = 0
                    results.append(True)
                else:
                    results.append(False)
        if prior and len(accepted) == len(plan.known):
            if accepted:  # all of the batch's sensors, against the prior: step 1's y, P H^T, S
                ekf.update_selection(z_accepted, mm.index, mm.R, mm.residual, y=y_accepted, PHT=PHT, S=S)
        else:
            self._fuse_accepted(accepted, z_accepted)
        return results

    def _fuse_accepted(self, accepted: list[_SensorModel], z: list[float]) -> None:
        """One filterpy update with the stacked accepted measurements, then
        both lists are cleared."""
        if not accepted:
            return
        mm = self._measurement_model(accepted)
        self._ekf.update_selection(z, mm.index, mm.R, mm.residual)
        accepted.clear()
        z.clear()

    def _reset_components(self, m: _SensorModel, z: list[float]) -> None:
        """The components m measures to z (the heading unwrapped next to the
        estimate), their variance to R and their cross-covariances to zero."""
        ekf = self._ekf
        x = ekf.x.copy()
        y = np.subtract(z, x[m.sl])
        if m.angular:
            y = ssa(y)
        x[m.sl] += y
        P = ekf.P.copy()
        P[m.sl, :] = 0.0
        P[:, m.sl] = 0.0
        P[m.sl, m.sl] = m.R
        ekf.x, ekf.P = x, P

    def update_position(self, xy: Any, t: float | None = None) -> bool:
        """Acoustic fix [x, y] (m, NED).  Returns True if the state changed."""
        return self._fuse((_Reading("position", xy, t),))[0]

    def update_depth(self, z: Any, t: float | None = None) -> bool:
        """Depth z (m, positive down)."""
        return self._fuse((_Reading("depth", z, t),))[0]

    def update_heading(self, psi: Any, t: float | None = None) -> bool:
        """Compass heading (rad, any wrapping; the residual is wrapped)."""
        return self._fuse((_Reading("heading", psi, t),))[0]

    def update_velocity(self, uvw: Any, t: float | None = None) -> bool:
        """DVL body velocity [u, v, w] (m/s)."""
        return self._fuse((_Reading("velocity", uvw, t),))[0]

    def update_yaw_rate(self, r: Any, t: float | None = None) -> bool:
        """Gyro yaw rate r (rad/s)."""
        return self._fuse((_Reading("yaw_rate", r, t),))[0]

    def handle(self, measurement: Any) -> bool:
        """Dispatch a Measurement-like object (attributes ``kind``, ``t``,
        ``value``) to its update.  Kinds the filter does not fuse (e.g.
        "accel") are counted in :attr:`ignored` and return False."""
        return self._fuse((measurement,))[0]

    def handle_all(self, measurements: Iterable[Any]) -> list[bool]:
        """Fuse the Measurement-like objects of one instant (a control step's
        fresh measurements) in one stacked filterpy update; per measurement,
        whether the state changed (as :meth:`handle` would say).

        Each is gated individually against the prior with its own chi-square
        threshold and counted per sensor; the accepted ones are fused at once,
        which equals fusing them one after the other (module docstring,
        "Batched updates").  Ignored kinds are counted as in :meth:`handle`.
        """
        return self._fuse(measurements)
