"""A generalised-force disturbance observer: what the autopilot's model lacks, as a force.

The autopilot's model of eq. (2) is M v_dot = tau - n(v) with n(v) = C(v) v
+ D(v) v + g.  The true vehicle differs by a force the model does not hold:

    M v_dot = tau - n(v) + d                                            (1)

with d = [X_d, Y_d, Z_d, N_d] in the body frame (N, N m): a net buoyancy
error (Z_d), a drag error (-Delta D(v) v), a thrust loss ((eta - 1) tau), a
current's force, an added-mass error on a steady path.  Modelled as a
constant, d_dot = 0, d is observed from the estimator's body velocity and
the applied force (a nonlinear disturbance observer, Chen et al. 2000, in
its sampled form):

    r_k = M (v_k - v_{k-1}) / dt - tau_{k-1} + n(v_{k-1})               (2)
    d_k = d_{k-1} + (dt / T_d) (r_k - d_{k-1})                          (3)

r_k is eq. (1) solved for d over the last period; eq. (3) low-passes it
with time constant T_d (``disturbance_time``), which sets both how fast a
new disturbance is learned (63 % in T_d) and how much of the velocity
estimate's noise, amplified by the difference in (2), reaches d.  The
estimate is held within ``disturbance_limit`` of each axis' largest force.

Why a force and not a current: a current is one of the things d holds,
but a damping error is another, and an estimator that can only explain a
force error as a current (:mod:`autopilot.estimator`'s current states)
reads a 15 % damping error as a current of a quarter of the true speed.
A force has no such bias: whatever the model lacks at the vehicle's
motion, d is it.  Its limits: d is constant in the body frame, so a
current's force, which turns with the heading, is followed with a lag of
about T_d (the helix turns at 0.1 rad/s: 0.2 rad of phase at T_d = 2 s);
an error that depends on the acceleration (added mass) shows only while
the vehicle accelerates.

The observer reads the estimator and nothing else; it never feeds back
into the EKF, so a controller that does not use d (the paper's ``fbstt``)
flies exactly as without it.
"""
from __future__ import annotations

import math

import numpy as np

from uuv_core.falcon import Falcon
from uuv_core.params import Param, ParamGroup

#: [estimator]: the disturbance observer
PARAMS = ParamGroup("estimator", (
    Param("disturbance", "EKF_DIST", 1, 0, 1, "", "1: observe the generalised-force disturbance d the "
          "model lacks (for the controllers that use it: fbstt_robust RB_DIST, mpc MPC_DIST)", integer=True),
    Param("disturbance_time", "EKF_DIST_T", 2.0, 0.0, 600.0, "s", "Time constant T_d of the disturbance "
          "observer: a new constant force is 63 % learned in T_d", min_open=True),
    Param("disturbance_limit", "EKF_DIST_LIM", 0.5, 0.0, 1.0, "", "The disturbance estimate is held within "
          "this share of each axis' largest force tau_m"),
))


class DisturbanceObserver:
    """Eq. (2)-(3) on the autopilot's model; :meth:`update` once per control
    period (plain floats: it runs in every control step's estimate)."""

    def __init__(self, model: Falcon, time_constant: float, limit: float):
        if not time_constant > 0.0:
            raise ValueError(f"disturbance_time must be > 0, got {time_constant}")
        self.model = model
        self.time_constant = float(time_constant)
        self._m = model.m.tolist()
        self._limit = (float(limit) * model.tau_m).tolist()
        self.reset()

    def reset(self) -> None:
        self.d = np.zeros(4)  #: the estimate of eq. (1), body frame [X, Y, Z, N] (N, N m)
        self.restart()

    def restart(self) -> None:
        """Start the difference of eq. (2) afresh at the next update (the estimate is kept)."""
        self._last: tuple[list[float], list[float], float] | None = None  # (v_{k-1}, tau_{k-1}, dt)

    def update(self, v, dt: float, tau) -> None:
        """Eq. (2)-(3): ``v`` the body velocity estimate now, ``tau`` the force
        applied from now over the next ``dt``.  A non-finite input skips the
        period and restarts the difference (the estimate is kept)."""
        v, tau = [float(x) for x in v], [float(x) for x in tau]
        if not (all(map(math.isfinite, v)) and all(map(math.isfinite, tau)) and math.isfinite(dt) and dt > 0.0):
            self.restart()
            return
        last, self._last = self._last, (v, tau, float(dt))
        if last is None:
            return
        v_prev, tau_prev, h = last
        n = self.model.nonlinear_forces_of(v_prev)
        gain = min(1.0, h / self.time_constant)
        d = self.d.tolist()
        for j in range(4):
            r = self._m[j] * (v[j] - v_prev[j]) / h - tau_prev[j] + n[j]  # eq. (2)
            d[j] = min(max(d[j] + gain * (r - d[j]), -self._limit[j]), self._limit[j])  # eq. (3), held
        self.d = np.array(d)
