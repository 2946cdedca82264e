"""The paper's 3-D helix (section IV-A) as plain geometry.

    x_d = R sin(omega t) + x0,  y_d = R - R cos(omega t) + y0,
    z_d = c t + z0,             psi_d = omega t + psi0,

rotated by psi0 about the start point.  The paper: R = 10 m, omega = 0.1
rad/s, c = 0.5 m/s, start at the origin, so u_d = R omega = 1 m/s, v_d = 0,
w_d = 0.5 m/s, r_d = 0.1 rad/s.  The ground station turns it into a waypoint
mission (:func:`helix_waypoints`); the autopilot's reference and the study's
desired path sample the same curve (:class:`HelixPath`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class HelixPath:
    radius: float = 10.0
    omega: float = 0.1
    climb_rate: float = 0.5
    duration: float = 100.0
    start: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def _p_d(self, t, sin, cos) -> tuple:
        """(x_d, y_d, z_d, psi_d) of the module docstring at ``t``: a float with
        math's ``sin`` and ``cos``, or an array with numpy's."""
        R, w, c = self.radius, self.omega, self.climb_rate
        x0, y0, z0, psi0 = self.start
        cs, sn = math.cos(psi0), math.sin(psi0)
        lx, ly = R * sin(w * t), R - R * cos(w * t)
        return x0 + cs * lx - sn * ly, y0 + sn * lx + cs * ly, z0 + c * t, psi0 + w * t

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(p_d, p_d_dot) at ``t``, clamped to [0, duration]."""
        t = min(max(t, 0.0), self.duration)
        R, w, c = self.radius, self.omega, self.climb_rate
        psi0 = self.start[3]
        cs, sn = math.cos(psi0), math.sin(psi0)
        ldx, ldy = R * w * math.cos(w * t), R * w * math.sin(w * t)
        p = np.array(self._p_d(t, math.sin, math.cos))
        p_dot = np.array([cs * ldx - sn * ldy, sn * ldx + cs * ldy, c, w])
        return p, p_dot

    def positions(self, t: np.ndarray) -> np.ndarray:
        """p_d at each time of ``t`` (1-D), as rows (len(t), 4), clamped as
        :meth:`pose` clamps: the whole array at once."""
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        return np.column_stack(self._p_d(t, np.sin, np.cos))

    @property
    def body_velocity(self) -> np.ndarray:
        """v_d = [R omega, 0, c, omega]: constant along the helix."""
        return np.array([self.radius * self.omega, 0.0, self.climb_rate, self.omega])


def helix_waypoints(radius: float = 10.0, omega: float = 0.1, climb_rate: float = 0.5,
                    duration: float = 100.0, spacing_s: float = 1.0,
                    start: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
                    ) -> tuple[np.ndarray, float]:
    """The helix as a mission: ``(waypoints (N, 3), horizontal_speed)``.

    Samples the helix every ``spacing_s`` seconds from 0 to ``duration`` (the
    end point always included) at the ground speed R * omega, so that a
    waypoint trajectory through them at that speed reproduces the helix.
    """
    values = (radius, omega, climb_rate, duration, spacing_s)
    if not all(math.isfinite(float(v)) for v in values):
        raise ValueError(f"helix parameters must be finite, got {values}")
    if not (radius > 0 and omega != 0 and duration > 0 and spacing_s > 0):
        raise ValueError("helix needs radius > 0, omega != 0, duration > 0, spacing_s > 0")
    helix = HelixPath(radius, omega, climb_rate, duration, tuple(float(v) for v in start))
    n = int(math.floor(duration / spacing_s + 1e-9))
    times = np.arange(n + 1) * spacing_s
    if duration - times[-1] > 1e-9 * duration:
        times = np.append(times, duration)
    waypoints = np.array([helix.pose(float(t))[0][:3] for t in times])
    return waypoints, abs(radius * omega)
