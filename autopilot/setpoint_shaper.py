"""The reference a pilot or an offboard computer drives: a pose moved by
commanded rates, with limited speed and acceleration.

The pilot-assisted modes (Altitude, Position, Stabilized's heading) and
Offboard do not hand their commands to the thrusters: they move a reference
pose p_d = [x_d, y_d, z_d, psi_d] (NED) and the trajectory controller tracks
it, as missions are tracked.  :class:`SetpointShaper` integrates that pose
each control step,

    p_ddot_d = sat_a((p_dot_cmd - p_dot_d) / dt),   p_dot_d += p_ddot_d dt,   p_d += p_dot_d dt,

with the acceleration bounded per channel (horizontal as a vector, vertical,
yaw), so that no command, however abrupt, asks the controller for a step it
cannot fly (the missions' ramps, :mod:`autopilot.mission_trajectory`, bound
theirs the same way).  A position target is reached with the speed the
remaining distance allows a stop in (:func:`approach_speed`).  Between steps
the reference is the straight line through the last pose at its rate
(:class:`ShapedReference`), a :class:`~autopilot.reference.Trajectory` like
any other.  No I/O.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uuv_core import dynamics as kernel
from uuv_core.gnc import ssa

from .reference import Reference

#: time constant of the final approach to a position target, s: inside the
#: distance a stop needs, the speed is distance / APPROACH_TIME
APPROACH_TIME = 1.0
#: the largest yaw acceleration of a shaped heading, rad/s^2
YAW_ACCELERATION = 0.5
#: the largest sway speed of an offboard reference, m/s: the Falcon at 0.93 m/s
#: sideways demands 1.31 of its thrust, at 0.5 m/s well inside it
SWAY_SPEED = 0.5


@dataclass(frozen=True)
class Limits:
    """Speed and acceleration bounds of the shaped reference."""

    speed: float  #: surge, m/s
    vertical_speed: float  #: m/s
    yaw_rate: float  #: rad/s
    acceleration: float  #: horizontal and vertical, m/s^2
    yaw_acceleration: float  #: rad/s^2
    sway_speed: float | None = None  #: m/s (None: ``speed``)


@dataclass(frozen=True)
class ShapedReference:
    """The shaped reference about its last pose ``p`` at time ``t0``: the
    line p + p_dot (t - t0), with ``p_ddot`` the acceleration just applied."""

    t0: float
    p: np.ndarray
    p_dot: np.ndarray
    p_ddot: np.ndarray
    duration: float = math.inf

    def sample(self, t: float) -> Reference:
        p = self.p + self.p_dot * (t - self.t0)
        return Reference(t, p, self.p_dot.copy(), *body_rates(float(p[3]), self.p_dot, self.p_ddot))


def body_rates(psi: float, p_dot: np.ndarray, p_ddot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """v = J(psi)^T p_dot (eq. 1 inverted) and its derivative
    v_dot = J^T p_ddot + (dJ^T/dt) p_dot, with dJ^T/dt = r S^T J^T."""
    c, s = math.cos(psi), math.sin(psi)
    u, v = kernel.to_body(c, s, p_dot[0], p_dot[1])
    r = p_dot[3]
    u_dot = c * p_ddot[0] + s * p_ddot[1] + r * v
    v_dot = -s * p_ddot[0] + c * p_ddot[1] - r * u
    return np.array([u, v, p_dot[2], r]), np.array([u_dot, v_dot, p_ddot[2], p_ddot[3]])


def approach_speed(distance: float, speed: float, acceleration: float) -> float:
    """The speed toward a target ``distance`` away: no more than ``speed``,
    sqrt(a d) -- a stop planned at half the ``acceleration`` bound, so that
    the bound itself is never what stops it late -- and distance /
    APPROACH_TIME at the end, where the two meet at d = a T^2 and the
    deceleration d / T^2 stays within the bound (a smooth arrival, no
    overshoot)."""
    return min(speed, math.sqrt(acceleration * distance), distance / APPROACH_TIME)


def world_from_body(psi: float, forward: float, right: float) -> tuple[float, float]:
    """A horizontal body-frame vector (forward, right) in NED: R(psi) of eq. (1)."""
    return kernel.to_ned(math.cos(psi), math.sin(psi), forward, right)


class SetpointShaper:
    """The shaped reference's state, stepped by commanded rates or targets."""

    def __init__(self, p: np.ndarray, p_dot: np.ndarray | None = None):
        self.p = np.array(p, dtype=float)
        self.p_dot = np.zeros(4) if p_dot is None else np.array(p_dot, dtype=float)
        self.p_ddot = np.zeros(4)

    def step(self, dt: float, p_dot_cmd: np.ndarray, limits: Limits) -> None:
        """Move toward the commanded rate ``p_dot_cmd`` (world frame, NED;
        scaled into the speed limits, :func:`clip_rates`) by at most the
        acceleration bounds over ``dt``, then integrate the pose."""
        if dt <= 0.0:
            return
        a = (clip_rates(p_dot_cmd, limits, float(self.p[3])) - self.p_dot) / dt
        horizontal = math.hypot(a[0], a[1])
        if horizontal > limits.acceleration:
            a[:2] *= limits.acceleration / horizontal
        a[2] = min(max(a[2], -limits.acceleration), limits.acceleration)
        a[3] = min(max(a[3], -limits.yaw_acceleration), limits.yaw_acceleration)
        self.p_ddot = a
        self.p_dot = self.p_dot + a * dt
        self.p = self.p + self.p_dot * dt

    def rate_toward(self, target: np.ndarray, limits: Limits, feedforward: np.ndarray | None = None) -> np.ndarray:
        """The commanded rate that brings the pose to ``target`` (a NaN
        entry: that axis free, rate 0) and stops there: horizontally along the
        line to it, vertically and in yaw (the shorter way round) each on its
        own, with the speeds of :func:`approach_speed`, plus ``feedforward``
        (a moving target's rate); :meth:`step` scales it into the limits."""
        cmd = np.zeros(4) if feedforward is None else np.nan_to_num(np.asarray(feedforward, dtype=float))
        if np.isfinite(target[0]) and np.isfinite(target[1]):
            e = np.array([target[0] - self.p[0], target[1] - self.p[1]])
            d = float(np.hypot(*e))
            if d > 0.0:
                cmd[:2] += e / d * approach_speed(d, limits.speed, limits.acceleration)
        if np.isfinite(target[2]):
            e = float(target[2] - self.p[2])
            cmd[2] += math.copysign(approach_speed(abs(e), limits.vertical_speed, limits.acceleration), e)
        if np.isfinite(target[3]):
            e = float(ssa(target[3] - self.p[3]))
            cmd[3] += math.copysign(approach_speed(abs(e), limits.yaw_rate, limits.yaw_acceleration), e)
        return cmd

    def reference(self, t: float) -> ShapedReference:
        """The reference about the present pose, at reference time ``t``."""
        return ShapedReference(t, self.p.copy(), self.p_dot.copy(), self.p_ddot.copy())


def clip_rates(p_dot: np.ndarray, limits: Limits, psi: float) -> np.ndarray:
    """``p_dot`` scaled into the body-frame speed ellipsoid (u / U)^2 +
    (v / V)^2 + (w / W)^2 <= 1 about the heading ``psi`` (U the surge, V the
    sway, W the vertical speed limit), and its yaw rate clipped.  The
    ellipsoid keeps a combination within what each axis alone may use: the
    Falcon's thrusters serve surge, sway and heave together, and at full
    surge and full sway at once they saturate."""
    out = np.array(p_dot, dtype=float)
    u, v = kernel.to_body(math.cos(psi), math.sin(psi), out[0], out[1])
    sway = limits.speed if limits.sway_speed is None else limits.sway_speed
    share = math.sqrt((u / limits.speed) ** 2 + (v / sway) ** 2 + (out[2] / limits.vertical_speed) ** 2)
    if share > 1.0:
        out[:3] /= share
    out[3] = min(max(out[3], -limits.yaw_rate), limits.yaw_rate)
    return out
