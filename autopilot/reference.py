"""The desired trajectory as plain data, and the paper's analytic helix.

A :class:`Reference` is what guidance hands to a trajectory controller at one
instant: the desired pose p_d = [x_d, y_d, z_d, psi_d] (NED, psi unwrapped),
its time derivative, the desired *body* velocity v_d = [u_d, v_d, w_d, r_d]
and its time derivative.  Any trajectory source (the analytic helix of the
paper, a waypoint mission) is a :class:`Trajectory`: ``sample(t)`` for
``0 <= t <= duration`` (clamped outside).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from uuv_core import dynamics as kernel
from uuv_core.helix import HelixPath


@dataclass(frozen=True)
class Reference:
    """Desired motion at time ``t`` (seconds since mission start)."""

    t: float
    p: np.ndarray  #: desired pose [x, y, z, psi] (m, m, m, rad), NED
    p_dot: np.ndarray  #: d/dt of ``p`` (world frame)
    v: np.ndarray  #: desired body velocity [u, v, w, r]
    v_dot: np.ndarray  #: d/dt of ``v``


class Trajectory(Protocol):
    duration: float

    def sample(self, t: float) -> Reference: ...


def body_velocity(psi: float, p_dot: np.ndarray) -> np.ndarray:
    """Invert eq. (1): v = J(psi)^T p_dot (J is orthogonal)."""
    u, v = kernel.to_body(math.cos(psi), math.sin(psi), p_dot[0], p_dot[1])
    return np.array([u, v, p_dot[2], p_dot[3]])


@dataclass(frozen=True)
class Helix(HelixPath):
    """The paper's helix (:class:`uuv_core.helix.HelixPath`) as a reference."""

    def sample(self, t: float) -> Reference:
        t = min(max(t, 0.0), self.duration)
        p, p_dot = self.pose(t)
        return Reference(t, p, p_dot, self.body_velocity, np.zeros(4))


@dataclass(frozen=True)
class HoldPose:
    """A stationary reference: hold pose ``p`` (HOLD mode, mission end)."""

    p_hold: tuple[float, float, float, float]
    duration: float = math.inf

    def sample(self, t: float) -> Reference:
        zero = np.zeros(4)
        return Reference(t, np.array(self.p_hold, dtype=float), zero, zero, zero)


@dataclass(frozen=True)
class VerticalLine:
    """Rise (or sink) from ``start`` to depth ``z_end`` at ``speed`` m/s,
    holding x, y and heading, then hold (SURFACE mode)."""

    start: tuple[float, float, float, float]
    z_end: float
    speed: float

    @property
    def duration(self) -> float:
        return abs(self.start[2] - self.z_end) / self.speed

    def sample(self, t: float) -> Reference:
        x, y, z0, psi = self.start
        direction = 1.0 if self.z_end > z0 else -1.0
        if t >= self.duration:
            return HoldPose((x, y, self.z_end, psi)).sample(t)
        t = max(t, 0.0)
        w = direction * self.speed
        zero = np.zeros(4)
        return Reference(t, np.array([x, y, z0 + w * t, psi]), np.array([0.0, 0.0, w, 0.0]),
                         np.array([0.0, 0.0, w, 0.0]), zero)
