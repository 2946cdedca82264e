"""STABILIZED (PX4 STABILIZED, ArduSub STABILIZE): the heading held and the
yaw stick a yaw rate, through the controller; x, y and z are forces from
the sticks, as in Manual.

The reference's heading is shaped by the r stick; its x, y, z follow the
estimate with the estimated velocity, so the controller's translational
demand is idle.  Of the controller's thrust only the yaw moment is kept:
tau_bar = [x, y, -z (up), N_ctrl], T_bar = B_bar^+ tau_bar (eq. 8).
"""
from __future__ import annotations

import numpy as np

from uuv_core.mavlink.modes import Mode

from ..pilot import Sticks
from .assisted import Assisted, estimated_rate
from .base import MANUAL_INPUT, STABILIZE


class Stabilized(Assisted):
    mode = Mode.STABILIZED
    flags = MANUAL_INPUT | STABILIZE

    def shape(self, dt: float, sticks: Sticks) -> None:
        lim = self.limits()
        ekf = self.ctx.flight.ekf
        rate = estimated_rate(ekf)
        rate[3] = sticks.yaw * lim.yaw_rate
        self.shaper.step(dt, rate, lim)
        self.shaper.p[:3] = ekf.p[:3]
        self.shaper.p_dot[:3] = rate[:3]
        self.shaper.p_ddot[:3] = 0.0

    def demand(self, sticks: Sticks) -> np.ndarray:
        model = self.ctx.flight.model
        tau = model.B_bar @ self.track()
        forces = sticks.forces()
        forces[3] = tau[3]
        return model.B_bar_pinv @ forces
