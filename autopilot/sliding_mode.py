"""Sliding-mode dynamic (inner-loop) control of the cascade, eq. (17)-(24).

With the velocity error e_v = v_c - v (eq. 17) the sliding variable is

    eq. (17)  s = e_v_dot + 2 lambda e_v + lambda^2 int(e_v) dt

and the control law

    eq. (21)  tau_hat = M_hat (v_c_dot - k_e e_v_dot / (2 lambda) + lambda/2 e_v)
                        + C_hat(v) v + D_hat(v) v + g_hat
    eq. (24)  tau = tau_hat + tau_est + K1 s + K2 |s|^r sign(s),
              tau_est_dot = Gamma s

**Sign of the switching term.**  Eq. (22) and (24) print
tau_c = -K1 s - K2 |s|^r sign(s).  The paper's own proof needs the opposite:
eq. (29) gives V_dot = s^T (M v_r_dot + C v_r + D v + g - tau) + ..., and
eq. (30)-(33) conclude V_dot = -s^T (K1 s + K2 |s|^r sign(s)) + ..., which
holds only for tau_c = +K1 s + K2 |s|^r sign(s) with e_v = v_c - v.  With the
printed sign the switching term pushes v away from v_c
(tests/unit/test_control_laws.py shows the printed sign diverging).  This module
implements the sign the proof needs.

**The k of e_v_ddot ~ -k e_v_dot** (eq. 21) is not given.  On the sliding
surface s = 0 the error obeys (d/dt + lambda)^2 int(e_v) = 0, a double pole
at -lambda, whose slowest mode makes e_v_ddot / e_v_dot -> -lambda; hence
k_e = lambda.  (k_e = 2 lambda would cancel M_hat v_c_dot entirely and feed
the measured acceleration back with gain M_hat, which a model error on M can
destabilise.)

**e_v_dot and the implicit law.**  s contains e_v_dot = v_c_dot - v_dot, and
v_dot is itself the response to tau: eq. (24) defines tau *implicitly*.
Evaluating it with a measured or previous-step acceleration closes a loop of
gain ~ (K1 + dK2|s|^r/ds) / M per step -- for yaw K1 / (I_z + N_rdot) ~ 6 --
which limit-cycles at the sample rate (and a finite difference of noisy v
explodes, docs/paper.md).  Instead the law is solved exactly, per axis,
with v_dot = a = M_hat^-1 (tau - C_hat v - D_hat v - g_hat), the acceleration
that tau produces on the autopilot's model (the implicit discretisation of
sliding-mode control, Acary & Brogliato 2010).  With c = k_e / (2 lambda) = 1/2
and sigma = 2 lambda e_v + lambda^2 int(e_v), eq. (17), (21) and (24) reduce to

    ((1 - c) m_j + K1) s_j + K2 |s_j|^r sign(s_j)
        = (1 - c) m_j sigma_j - m_j lambda/2 e_v,j - tau_est,j

a strictly increasing scalar equation with one root, then
a = v_c_dot + sigma - s and tau = M_hat a + C_hat v + D_hat v + g_hat -- the
paper's tau, with no derivative of a measured signal anywhere.

**The integral's initial value** (not given): at engagement (the first
step after ``reset``, i.e. mission start) int(e_v) = -e_v / lambda, which
makes b = 0 and so s(0) = 0: the system starts *on* the sliding surface, as
in integral sliding-mode control (Utkin & Shi, 1996), with no reaching phase.
On the surface the response to the start-up speed jump (the reference moves
at full speed while the vehicle is at rest) is then e_v(t) = e_v(0)
exp(-lambda t).  A zero initial integral gives instead the critically damped
int(e_v) ~ t exp(-lambda t), whose e_v overshoots by e^-2 = 13.5 % of the
jump after t = 2/lambda: the vehicle runs 13.5 % faster than commanded to win
back the start-up lag, which on the Falcon's heave axis (0.5 m/s of a 0.61
m/s top speed) takes the thruster to its limit.  The lag left over is the
kinematic law's to remove.

**Anti-windup** (docs/paper.md): conditional integration.  On a step
whose demanded thrust saturates any thruster, an axis' integrators (int e_v
and tau_est) are frozen when integrating would grow them further; they may
always unwind.  FBSTT and BSTT share this class, so the comparison is fair.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uuv_core.config import Section
from uuv_core.params import Param, ParamGroup
from uuv_core.falcon import Falcon


#: [sliding_mode]: the sliding surface (eq. 17), the reaching law (eq. 22) and the adaptive term (eq. 24)
PARAMS = ParamGroup("sliding_mode", (
    # s (eq. 17) is an acceleration (m/s^2, rad/s^2 on yaw) and K1 s, K2 |s|^r, tau_est forces (N, N m on yaw)
    Param("K1", "SMC_K1", 50.0, 0.0, 1000.0, "kg", "Sliding mode linear gain K1 (eq. 22; paper 50). A force per "
          "acceleration of the sliding surface s: kg on x, y, z, kg m^2 on yaw"),
    Param("K2", "SMC_K2", 50.0, 0.0, 1000.0, "N/(m/s^2)^r", "Sliding mode power-rate gain K2 (eq. 22; paper 50). "
          "K2 |s|^r is a force: N/(m/s^2)^r on x, y, z, N m/(rad/s^2)^r on yaw"),
    Param("lambda", "SMC_LAMBDA", 0.8, 0.0, 10.0, "1/s", "Sliding surface bandwidth lambda (eq. 17)", min_open=True),
    Param("r", "SMC_R", 0.5, 0.0, 1.0, "", "Power-rate exponent r, 0 < r < 1 (eq. 22)", min_open=True,
          max_open=True),
    Param("Gamma", "SMC_GAMMA", 1.0, 0.0, 100.0, "kg/s", "Adaptation gain Gamma of tau_est_dot = Gamma s. "
          "kg/s on x, y, z, kg m^2/s on yaw"),
    Param("tau_est_limit", "SMC_TAUEST_LIM", 0.2, 0.0, 1.0, "",
          "Projection of the adaptive term: at most this share of each axis' tau_m", min_open=True),
))


@dataclass(frozen=True)
class SlidingModeSettings:
    lam: float  #: lambda of eq. (17), 1/s
    K1: float  #: eq. (22), linear switching gain
    K2: float  #: eq. (22), power-rate switching gain
    r: float  #: exponent 0 < r < 1 of eq. (22)
    Gamma: float  #: adaptation gain of tau_est_dot = Gamma s
    tau_est_limit: float  #: |tau_est| bound as a fraction of tau_m (projection)

    @classmethod
    def from_config(cls, section: Section) -> "SlidingModeSettings":
        g = PARAMS.read(section)
        return cls(lam=g["lambda"], K1=g["K1"], K2=g["K2"], r=g["r"], Gamma=g["Gamma"],
                   tau_est_limit=g["tau_est_limit"])


@dataclass(frozen=True)
class SlidingModeTerms:
    """One step's intermediate values, kept for logging and for ``advance``."""

    e_v: np.ndarray
    e_v_dot: np.ndarray
    s: np.ndarray
    tau: np.ndarray


class SlidingModeController:
    """Eq. (17)-(24) on the autopilot's (estimated) model.

    Evaluated on Python floats, axis by axis (4-vectors: numpy's per-call
    overhead would dominate the control step); ``int_e_v`` and ``tau_est``
    are exposed as arrays.
    """

    #: Newton iterations at most for the scalar switching equation; from the
    #: starting point used it converges to machine precision in a handful
    newton_iterations = 30

    def __init__(self, model: Falcon, settings: SlidingModeSettings, dt: float):
        self.model = model
        self.settings = settings
        self.dt = dt
        self._tau_est_max = (settings.tau_est_limit * model.tau_m).tolist()
        # c = k_e / (2 lambda) with k_e = lambda (module docstring)
        self._c = 0.5
        self._m = model.m.tolist()
        self._alpha = [(1.0 - self._c) * m_j + settings.K1 for m_j in self._m]
        self.reset()

    def reset(self) -> None:
        self._int = [0.0, 0.0, 0.0, 0.0]
        self._est = [0.0, 0.0, 0.0, 0.0]
        self._engaged = False

    @property
    def int_e_v(self) -> np.ndarray:
        return np.array(self._int)

    @int_e_v.setter
    def int_e_v(self, value) -> None:
        self._int = [float(x) for x in value]

    @property
    def tau_est(self) -> np.ndarray:
        return np.array(self._est)

    @tau_est.setter
    def tau_est(self, value) -> None:
        self._est = [float(x) for x in value]

    def _switching_root(self, alpha: float, b: float) -> float:
        """Root s of alpha s + K2 |s|^r sign(s) = b.

        With y = |s|^r the equation reads alpha y^(1/r) + K2 y = |b|: convex and
        increasing in y with slope >= K2.  Each term alone bounds the root from
        above, so Newton starts at the smaller bound, right of the root, and
        converges monotonically from there.
        """
        st = self.settings
        K2, magnitude = st.K2, abs(b)
        if K2 == 0.0 or magnitude == 0.0:
            return b / alpha
        if st.r == 0.5:
            # alpha y^2 + K2 y = |b|: the root in its cancellation-free form
            y = 2.0 * magnitude / (K2 + math.sqrt(K2 * K2 + 4.0 * alpha * magnitude))
            return math.copysign(y * y, b)
        q = 1.0 / st.r
        y = min(magnitude / K2, (magnitude / alpha) ** st.r)
        for _ in range(self.newton_iterations):
            y_q1 = y ** (q - 1.0)
            step = (alpha * y_q1 * y + K2 * y - magnitude) / (alpha * q * y_q1 + K2)
            y -= step
            if abs(step) <= 1e-13 * (1.0 + y):
                break
        return math.copysign(y ** q, b)

    def force(self, v: np.ndarray, v_c: np.ndarray, v_c_dot: np.ndarray) -> SlidingModeTerms:
        """Eq. (17), (21), (24) solved for this step's demanded generalised force."""
        lam = self.settings.lam
        v_l = v.tolist()
        e_v = [c - x for c, x in zip(v_c.tolist(), v_l)]
        if not self._engaged:
            # integral sliding mode: start on the surface (module docstring)
            self._engaged = True
            self._int = [-e / lam for e in e_v]
        one_c = 1.0 - self._c
        n = self.model.nonlinear_forces_of(v_l)  # C_hat(v) v + D_hat(v) v + g_hat
        s_list, e_v_dot, tau = [], [], []
        for e, integral, m_j, est, alpha, vcd, n_j in zip(e_v, self._int, self._m, self._est, self._alpha,
                                                           v_c_dot.tolist(), n):
            sigma = 2.0 * lam * e + lam * lam * integral  # eq. (17) without e_v_dot
            b = one_c * m_j * sigma - 0.5 * lam * m_j * e - est
            s = self._switching_root(alpha, b)
            s_list.append(s)
            e_v_dot.append(s - sigma)
            # tau = M_hat a + n with a the acceleration tau produces on the model
            tau.append(m_j * (vcd + sigma - s) + n_j)
        return SlidingModeTerms(np.array(e_v), np.array(e_v_dot), np.array(s_list), np.array(tau))

    def advance(self, terms: SlidingModeTerms, saturated: bool) -> None:
        """Integrate int(e_v) and tau_est over one period, with anti-windup:
        on a saturated step an axis' integrator is frozen if it would grow."""
        dt, gamma = self.dt, self.settings.Gamma
        new_int, new_est = [], []
        for integral, est, e, s, limit in zip(self._int, self._est, terms.e_v.tolist(), terms.s.tolist(),
                                              self._tau_est_max):
            if not (saturated and e * integral > 0.0):
                integral += e * dt
            if not (saturated and s * est > 0.0):
                est += gamma * s * dt
            new_int.append(integral)
            # projection: the adaptive estimate of a model error never exceeds
            # what the thrusters could deliver anyway
            new_est.append(min(max(est, -limit), limit))
        self._int, self._est = new_int, new_est
