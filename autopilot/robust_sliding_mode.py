"""A sliding-mode law whose robust terms act under model error (fbstt_robust).

The paper's law (:mod:`autopilot.sliding_mode`) is solved implicitly on the
autopilot's own model, with v_dot the acceleration tau produces *on that
model*: s then stays at its initial 0 by construction, whatever the true
vehicle does, and the switching and adaptive terms never act.  Here s is
evaluated from what the autopilot knows of the true motion instead:

    a_hat = M_hat^-1 (tau_{k-1} - C_hat(v) v - D_hat(v) v - g_hat)
    e_v = v_c - v,  e_v_dot = v_c_dot - a_hat                       eq. (17)
    s = e_v_dot + 2 lambda e_v + lambda^2 int(e_v) dt               eq. (17)
    tau = M_hat (v_c_dot - e_v_dot / 2 + lambda/2 e_v)              eq. (21), k_e = lambda
          + C_hat v + D_hat v + g_hat
          + tau_est + K1 s + K2 sat(s / phi)                        eq. (24), boundary layer
    tau_est_dot = Gamma s

with v the estimated velocity and tau_{k-1} the force the previous step's
thrusts produce (the algebraic loop of the implicit law, tau in s in tau,
broken by one sample).  A model error or a disturbance now shows in e_v and
int(e_v), hence in s, and the terms of eq. (24) answer it.

**lambda per axis.**  Lambda = diag(lambda_u, lambda_v, lambda_w, lambda_r)
(eq. 17 holds axis by axis).  A current is a force error that turns with
the heading in the body frame; the surface's double integrator follows it
with a velocity error ~ 1/lambda^2, and the position loop (k v_m, slow
for small errors) turns that into a position error, so surge and sway are
stiff.  Yaw needs the stiffest velocity loop: its
inertia is small (m_r ~ 8 kg m^2 against tau_m,r ~ 180 N m), and the Munk
moment (X_u_dot - Y_v_dot) u v, which an inertia error leaves partly
uncancelled, grows with the sway that a heading error causes, so a slow yaw
loop lets the heading run away while the position is still held.  The
other axes' lambda sets how fast a velocity error from model error decays;
the reference governor keeps the start-up demand that a stiffer loop asks
for within the thrusters.

**The water current.**  With ``current_model`` the model's forces are
those in the current the EKF estimates (its current states,
:mod:`autopilot.estimator`): b_hat = C_RB(v) v + C_A(v_r) v_r + D(v_r) v_r
+ g - M_A v_c_dot with v_r = v - [R(psi)^T v_c^n; 0]
(:meth:`uuv_core.falcon.Falcon.derivatives_in_current`) in place of
C_hat(v) v + D_hat(v) v + g_hat, so the current's force is cancelled by
the model rather than learned by the integrators; what is left for them
is the estimate's error.

**The disturbance force.**  With ``disturbance`` the model forces are
b_hat - d_hat, d_hat the force the estimator's disturbance observer finds
the model lacking (:mod:`autopilot.disturbance_observer`): a constant
force error is cancelled by feed-forward, so the governor's demand
prediction holds it before the integrators have learned it, and tau_est
and the integral are left the observer's error.

**Start.**  The integral starts at 0, so s(0) = e_v_dot(0) + 2 lambda
e_v(0) is not 0: a reaching phase, which the switching terms and the
governor's demand prediction handle.  Starting on the surface instead (the
integral preloaded to -(e_v_dot + 2 lambda e_v) / lambda^2, as the paper's
law does) holds a preload against the start-up error that takes
~1 / lambda_w s to unwind, and the depth falls behind by ~1 m at the start.

**Gains, per axis j, from the model.**  The previous step's force enters
tau_k with gain 1/2 (through -M_hat e_v_dot / 2) minus (K1 + K2/phi) / m_j
(through s): the sampled loop has the pole 1/2 - kappa_1 - kappa_2 with
K1 = kappa_1 m_j and K2 / phi = kappa_2 m_j.  It must lie inside the unit
circle, kappa_1 + kappa_2 < 3/2, or the law limit-cycles at the sample rate;
kappa_1 + kappa_2 = 1/2 puts it at 0 (dead-beat).  Hence:

- K1_j = kappa_1 m_j (``K1_share``);
- K2_j = eta tau_m,j (``K2_share``: the switching force at the edge of the
  layer, a share of the axis' largest force);
- phi_j = b tau_m,j / m_j (``boundary_layer``: a share of the axis' largest
  acceleration), so kappa_2 = eta / b;
- Gamma_j = m_j / T_a (``adaptation_time``): a constant force error d shows
  as an acceleration error s ~ d / m_j, which tau_est then follows with time
  constant ~ T_a.

**Limits.**
- A constant disturbance is shared between tau_est and the surface's
  integral lambda^2 int(e_v) (both integrate s); their sum is what cancels
  it, so tau_est alone is not the disturbance.
- tau_est is held within ``tau_est_limit`` tau_m (projection), so a
  disturbance beyond that is left to the integral and the position loop.
- The acceleration a_hat is the model's, not measured: inertia errors show
  only through their effect on the velocity one sample later, so K1 and K2
  act on velocity and integral error, not on a true acceleration error.
- A time-varying disturbance faster than 1/T_a (waves, a current that
  turns with the heading of the vehicle) is only partly learned; the
  boundary layer trades the switching term's robustness for no chattering:
  inside it the law is linear, and s is held within phi, not at 0.
- On a saturated step (the allocation could not deliver tau), the
  integrators freeze where they would grow (conditional integration, as in
  :mod:`autopilot.sliding_mode`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uuv_core.config import Section
from uuv_core.falcon import Falcon
from uuv_core.params import Param, ParamGroup

from .sliding_mode import SlidingModeTerms

#: [robust]: fbstt_robust's sliding-mode law
PARAMS = ParamGroup("robust", (
    Param("smc", "RB_SMC", 1, 0, 1, "", "fbstt_robust sliding mode: 1 s from the estimated motion (robust "
          "terms act), 0 the paper's implicit law", integer=True),
    Param("switching", "RB_SWITCH", 1, 0, 1, "", "fbstt_robust: 1 the switching terms K1 s + K2 sat(s/phi) on",
          integer=True),
    Param("adaptation", "RB_ADAPT", 1, 0, 1, "", "fbstt_robust: 1 the adaptive term tau_est on", integer=True),
    Param("lambda[0]", "RB_LAM_U", 3.0, 0.0, 20.0, "1/s", "lambda of eq. (17) on surge for fbstt_robust",
          min_open=True),
    Param("lambda[1]", "RB_LAM_V", 3.0, 0.0, 20.0, "1/s", "lambda of eq. (17) on sway for fbstt_robust",
          min_open=True),
    Param("lambda[2]", "RB_LAM_W", 1.5, 0.0, 20.0, "1/s", "lambda of eq. (17) on heave for fbstt_robust",
          min_open=True),
    Param("lambda[3]", "RB_LAM_R", 4.0, 0.0, 20.0, "1/s", "lambda of eq. (17) on yaw for fbstt_robust",
          min_open=True),
    Param("current_model", "RB_CURRENT", 0, 0, 1, "", "fbstt_robust: 1 the model forces in the EKF's current "
          "estimate (needs estimator.current_states), 0 in still water", integer=True),
    Param("disturbance", "RB_DIST", 1, 0, 1, "", "fbstt_robust: 1 the estimator's disturbance force d "
          "cancelled in the model forces (needs EKF_DIST); 0 left to tau_est and the integral", integer=True),
    Param("K1_share", "RB_K1", 0.25, 0.0, 1.4, "", "K1 = this x each axis' inertia m_j (sampled-loop pole "
          "1/2 - K1/m - K2/(phi m))"),
    Param("K2_share", "RB_K2", 0.05, 0.0, 1.0, "", "K2 = this share of each axis' tau_m (switching force at "
          "the layer's edge)"),
    Param("boundary_layer", "RB_PHI", 0.2, 0.0, 10.0, "", "Boundary layer phi = this share of each axis' "
          "largest acceleration tau_m/m", min_open=True),
    Param("adaptation_time", "RB_ADAPT_T", 2.0, 0.0, 600.0, "s", "Time constant T_a of tau_est: Gamma = m / T_a",
          min_open=True),
    Param("tau_est_limit", "RB_TAUEST_LIM", 0.3, 0.0, 1.0, "", "Projection of tau_est: at most this share of each "
          "axis' tau_m", min_open=True),
))


@dataclass(frozen=True)
class RobustSlidingModeSettings:
    lam: np.ndarray  #: (4,) lambda of eq. (17) per axis, 1/s
    switching: bool
    adaptation: bool
    K1_share: float
    K2_share: float
    boundary_layer: float
    adaptation_time: float  #: s
    tau_est_limit: float
    current_model: bool = False
    disturbance: bool = False

    def __post_init__(self):
        pole = 0.5 - self.K1_share - self.K2_share / self.boundary_layer
        if not abs(pole) < 1.0:
            raise ValueError(f"robust: K1_share + K2_share / boundary_layer must be < 1.5 (the sampled loop's "
                             f"pole 1/2 - K1_share - K2_share/boundary_layer = {pole:g} must lie inside the unit "
                             f"circle), got K1_share = {self.K1_share:g}, K2_share = {self.K2_share:g}, "
                             f"boundary_layer = {self.boundary_layer:g}")

    @classmethod
    def from_config(cls, section: Section) -> "RobustSlidingModeSettings":
        g = PARAMS.read(section)
        try:
            return cls(lam=np.asarray(g["lambda"], dtype=float), switching=bool(g["switching"]), adaptation=bool(g["adaptation"]),
                       K1_share=g["K1_share"], K2_share=g["K2_share"], boundary_layer=g["boundary_layer"],
                       adaptation_time=g["adaptation_time"], tau_est_limit=g["tau_est_limit"],
                       current_model=bool(g["current_model"]), disturbance=bool(g["disturbance"]))
        except ValueError as exc:
            raise section.error("boundary_layer", str(exc)) from exc


class RobustSlidingModeController:
    """The law of the module docstring; the interface of
    :class:`autopilot.sliding_mode.SlidingModeController` plus
    :meth:`applied`, which tells it the force the allocated thrusts produce."""

    def __init__(self, model: Falcon, settings: RobustSlidingModeSettings, dt: float):
        self.model = model
        self.settings = settings
        self.dt = dt
        m, tau_m = model.m, model.tau_m
        self.K1 = settings.K1_share * m if settings.switching else np.zeros(4)
        self.K2 = settings.K2_share * tau_m if settings.switching else np.zeros(4)
        self.phi = settings.boundary_layer * tau_m / m
        self.Gamma = m / settings.adaptation_time if settings.adaptation else np.zeros(4)
        self._tau_est_max = settings.tau_est_limit * tau_m
        self.reset()

    def reset(self) -> None:
        self.int_e_v = np.zeros(4)
        self.tau_est = np.zeros(4)
        self._tau_prev = np.zeros(4)
        self._water: tuple[float, np.ndarray] | None = None  # (psi, v_c^n) with current_model
        self.d_hat = np.zeros(4)  #: the estimator's disturbance force, with ``disturbance``
        self.last_switching = np.zeros(4)  #: K1 s + K2 sat(s/phi) of the last step (for logs and tests)

    def in_water(self, psi: float, current_ne: np.ndarray) -> None:
        """This step's heading and estimated current [V_n, V_e] (used with ``current_model``)."""
        if self.settings.current_model:
            self._water = (float(psi), np.array([current_ne[0], current_ne[1], 0.0]))

    def observe_disturbance(self, d: np.ndarray) -> None:
        """The estimator's disturbance force d (:mod:`autopilot.disturbance_observer`), used with ``disturbance``."""
        if self.settings.disturbance:
            d = np.asarray(d, dtype=float)
            self.d_hat = np.where(np.isfinite(d), d, 0.0)

    def _model_forces(self, v: np.ndarray) -> np.ndarray:
        """b_hat of M_hat v_dot = tau - b_hat: in still water, or in the
        estimated current; less the estimated disturbance d."""
        if self._water is None:
            return self.model.nonlinear_forces(v) - self.d_hat
        psi, v_c_ned = self._water
        _, free = self.model.derivatives_in_current(np.array([0.0, 0.0, 0.0, psi]), v, np.zeros(4), v_c_ned)
        return -self.model.m * free - self.d_hat

    def applied(self, tau: np.ndarray) -> None:
        """The generalised force this step's thrusts produce (the next step's tau_{k-1})."""
        self._tau_prev = np.asarray(tau, dtype=float).copy()

    def force(self, v: np.ndarray, v_c: np.ndarray, v_c_dot: np.ndarray) -> SlidingModeTerms:
        """This step's demanded generalised force (module docstring)."""
        lam = self.settings.lam
        model = self.model
        n_hat = self._model_forces(v)
        a_hat = model.M_inv_diag * (self._tau_prev - n_hat)
        e_v = v_c - v
        e_v_dot = v_c_dot - a_hat
        s = e_v_dot + 2.0 * lam * e_v + lam * lam * self.int_e_v
        switching = self.K1 * s + self.K2 * np.clip(s / self.phi, -1.0, 1.0)
        self.last_switching = switching
        tau = model.m * (v_c_dot - 0.5 * e_v_dot + 0.5 * lam * e_v) + n_hat + self.tau_est + switching
        return SlidingModeTerms(e_v, e_v_dot, s, tau)

    def advance(self, terms: SlidingModeTerms, saturated: bool) -> None:
        """Integrate int(e_v) and tau_est over one period; on a saturated
        step an axis' integrator is frozen if it would grow."""
        dt = self.dt
        e, s = terms.e_v, terms.s
        grow_int = saturated & (e * self.int_e_v > 0.0)
        self.int_e_v = np.where(grow_int, self.int_e_v, self.int_e_v + e * dt)
        est = self.tau_est + self.Gamma * s * dt
        grow_est = saturated & (s * self.tau_est > 0.0)
        self.tau_est = np.clip(np.where(grow_est, self.tau_est, est), -self._tau_est_max, self._tau_est_max)
