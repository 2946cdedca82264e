"""What the pilot-assisted modes share: the sticks move a shaped reference
(:mod:`autopilot.setpoint_shaper`) that the trajectory controller tracks.

Full stick is MAN_VEL_XY horizontally (body frame: x forward, y right),
MAN_VEL_Z vertically (z up) and MAN_YAW_MAX in yaw (r clockwise), reached at
MAN_ACC; within MAN_DZ of centre a stick is centred.  On entry the reference
starts at the estimated pose with the estimated velocity, so a switch from
a moving mode slows the vehicle down rather than stepping it.
"""
from __future__ import annotations

import math

import numpy as np

from uuv_core import dynamics as kernel

from ..pilot import Sticks
from ..setpoint_shaper import YAW_ACCELERATION, Limits, SetpointShaper, world_from_body
from .base import MANUAL_INPUT, STABILIZE, FlightMode


def estimated_rate(ekf) -> np.ndarray:
    """The estimate's p_dot = J(psi) v (eq. 1, the kernel's)."""
    psi = float(ekf.p[3])
    return np.array(kernel.pose_rate(math.cos(psi), math.sin(psi), *ekf.v.tolist()))


def start_shaper(ctx) -> SetpointShaper:
    """A shaped reference from the estimated pose and rate, tracked from now
    by a fresh controller (a switch from a moving mode slows down, never steps)."""
    ekf = ctx.flight.ekf
    shaper = SetpointShaper(ekf.p, estimated_rate(ekf))
    ctx.navigator.set_trajectory(shaper.reference(0.0))
    ctx.flight.restart_controller()
    return shaper


class Assisted(FlightMode):
    """A mode whose reference the sticks drive; subclasses say how
    (:meth:`shape`)."""

    flags = MANUAL_INPUT | STABILIZE

    def limits(self) -> Limits:
        st = self.ctx.settings()
        return Limits(st.manual_speed, st.manual_vertical_speed, st.manual_yaw_rate, st.manual_acceleration,
                      YAW_ACCELERATION)

    def on_activation(self, capture: bool = True, restart: bool = False) -> None:
        self.shaper = start_shaper(self.ctx)

    def command(self, sticks: Sticks) -> np.ndarray:
        """The sticks as the reference's rate, world frame: body velocity
        about the reference's heading, vertical speed (up is -z), yaw rate."""
        lim = self.limits()
        north, east = world_from_body(float(self.shaper.p[3]), sticks.forward * lim.speed, sticks.right * lim.speed)
        return np.array([north, east, -sticks.up * lim.vertical_speed, sticks.yaw * lim.yaw_rate])

    def on_active(self, dt: float) -> np.ndarray | None:
        sticks = self.ctx.sticks()
        if sticks is None:
            return None  # manual control lost: another mode flies
        sticks = sticks.without_deadzone(self.ctx.settings().manual_deadzone)
        self.shape(dt, sticks)
        nav = self.ctx.navigator
        nav.trajectory = self.shaper.reference(nav.t_ref())
        return self.demand(sticks)

    def shape(self, dt: float, sticks: Sticks) -> None:
        """Step the reference by the sticks (Position: all four axes)."""
        self.shaper.step(dt, self.command(sticks), self.limits())

    def demand(self, sticks: Sticks) -> np.ndarray:
        """The thrust for the reference (Stabilized mixes in the sticks)."""
        return self.track()
