"""Thruster geometry and the allocation matrix of the Falcon (paper eq. 4-8).

The paper gives the thrust-to-force map twice and the two disagree on the yaw
row: eq. (4) has (A, -A, A, -A), eq. (5)/(7) has (A, -A, -A, A).  With eq. (4)
the yaw row is a multiple of the sway row, so B would have rank 3 and sway and
yaw could not be commanded independently -- it cannot be the vehicle's matrix.
Here B is *derived* from each thruster's position and direction, and one
layout, drawn below, is used by the simulator (T -> tau) and the autopilot
(tau -> T) alike.  It reproduces eq. (5) exactly.

Top view, x forward (north at psi = 0), y to starboard, z down; arrows are
the direction of positive thrust (force on the vehicle)::

            bow (+x)
      T1 ↗ ........ ↖ T2          T1 (+b/2, -a/2)  direction ( cos a, +sin a)
         :          :             T2 (+b/2, +a/2)  direction ( cos a, -sin a)
   port  :    T5 ⊗  :  starboard  T3 (-b/2, +a/2)  direction ( cos a, +sin a)
   (-y)  :  (down)  :   (+y)      T4 (-b/2, -a/2)  direction ( cos a, -sin a)
      T4 ↖ ........ ↗ T3          T5 ( 0,    0  )  direction +z (down)
            stern

Each horizontal thruster i at (x_i, y_i) pushing along (cos th_i, sin th_i)
contributes the column [cos th_i, sin th_i, 0, x_i sin th_i - y_i cos th_i]
to B (the yaw moment N = x F_y - y F_x), so thrusters 1 and 4 turn the bow to
starboard with moment arm A = (a/2) cos(alpha) + (b/2) sin(alpha) and 2 and 3
to port: the signs (A, -A, -A, A) of eq. (5).  ``a`` is the lateral and ``b``
the longitudinal spacing of the horizontal thrusters, as in the paper's A.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .config import Section


@dataclass(frozen=True)
class ThrusterLayout:
    """Positions, directions and limits of the five thrusters (immutable;
    the derived matrices are computed once).

    ``B`` (4x5) maps thrusts T (N) to tau = [X, Y, Z, N] (N, N, N, N m), eq. (5).
    ``T_m`` (5,) is each thruster's maximum thrust; ``tau_m`` (4,) the largest
    generalised force each DOF can get with all thrusters at full thrust of the
    helpful sign, eq. (6); ``B_bar = diag(tau_m)^-1 B diag(T_m)``, eq. (7), maps
    normalised thrusts T_bar = T / T_m to normalised forces tau_bar = tau / tau_m,
    and ``B_bar_pinv`` is its Moore-Penrose inverse, eq. (8).
    """

    positions: np.ndarray  # (5, 3) x, y, z of each thruster (m, body frame)
    directions: np.ndarray  # (5, 3) unit vectors of positive thrust
    T_m: np.ndarray  # (5,) maximum thrust of each thruster (N)
    alpha: float  # horizontal thruster angle from the x axis (rad)
    a: float  # lateral spacing of the horizontal thrusters (m)
    b: float  # longitudinal spacing of the horizontal thrusters (m)

    @classmethod
    def vectored_falcon(cls, alpha: float, a: float, b: float, T_m_horizontal: float,
                        T_m_vertical: float) -> "ThrusterLayout":
        """The layout drawn in the module docstring."""
        ca, sa = math.cos(alpha), math.sin(alpha)
        positions = np.array([
            [+b / 2, -a / 2, 0.0],
            [+b / 2, +a / 2, 0.0],
            [-b / 2, +a / 2, 0.0],
            [-b / 2, -a / 2, 0.0],
            [0.0, 0.0, 0.0],
        ])
        directions = np.array([
            [ca, +sa, 0.0],
            [ca, -sa, 0.0],
            [ca, +sa, 0.0],
            [ca, -sa, 0.0],
            [0.0, 0.0, 1.0],
        ])
        T_m = np.array([T_m_horizontal] * 4 + [T_m_vertical])
        return cls(positions, directions, T_m, alpha, a, b)

    @classmethod
    def from_config(cls, section: Section) -> "ThrusterLayout":
        return cls.vectored_falcon(
            alpha=math.radians(section.number("alpha_deg", gt=0.0, lt=90.0)),
            a=section.number("a", gt=0.0),
            b=section.number("b", gt=0.0),
            T_m_horizontal=section.number("T_m_horizontal", gt=0.0),
            T_m_vertical=section.number("T_m_vertical", gt=0.0),
        )

    # -- eq. (5): B from geometry ----------------------------------------
    @cached_property
    def B(self) -> np.ndarray:
        """4x5 map T -> tau, one column per thruster: [F_x, F_y, F_z, x F_y - y F_x]."""
        F = self.directions
        r = self.positions
        yaw = r[:, 0] * F[:, 1] - r[:, 1] * F[:, 0]
        return np.vstack([F[:, 0], F[:, 1], F[:, 2], yaw])

    @property
    def A(self) -> float:
        """Yaw moment arm of a horizontal thruster, A = (a/2) cos(alpha) + (b/2) sin(alpha)."""
        return self.a / 2 * math.cos(self.alpha) + self.b / 2 * math.sin(self.alpha)

    # -- eq. (6)-(8) ------------------------------------------------------
    @cached_property
    def tau_m(self) -> np.ndarray:
        """Eq. (6): tau_m,j = sum_i |B_ji| T_m,i, e.g. [4 T_m cos a, 4 T_m sin a, T_m, 4 T_m A]."""
        return np.abs(self.B) @ self.T_m

    @cached_property
    def B_bar(self) -> np.ndarray:
        """Eq. (7): normalised allocation, tau_bar = B_bar T_bar."""
        return (self.B * self.T_m[None, :]) / self.tau_m[:, None]

    @cached_property
    def B_bar_pinv(self) -> np.ndarray:
        """Eq. (8): T_bar = B_bar^+ tau_bar (minimum-norm allocation)."""
        return np.linalg.pinv(self.B_bar)

    @cached_property
    def _force_map(self) -> np.ndarray:
        return self.tau_m[:, None] * self.B_bar  # = B diag(T_m)

    def forces(self, T_bar: np.ndarray) -> np.ndarray:
        """Generalised force tau (N, N m) produced by normalised thrusts T_bar:
        tau = diag(tau_m) B_bar T_bar = B diag(T_m) T_bar (eq. 5-7)."""
        return self._force_map @ T_bar


def saturate(T_bar: np.ndarray) -> np.ndarray:
    """The thrusters' physical limit |T_bar_i| <= 1, with non-finite -> 0.

    Applied by the simulator to whatever it is sent (it trusts no autopilot)
    and by the autopilot as the last line before its actuator output, so no
    non-finite or out-of-range value ever reaches a thruster.
    """
    demand = np.asarray(T_bar, dtype=float)
    if demand.ndim == 1:
        # one command: on a handful of floats Python is faster than numpy's calls
        return np.array([(1.0 if x > 1.0 else -1.0 if x < -1.0 else x) if math.isfinite(x) else 0.0
                         for x in demand.tolist()])
    return np.clip(np.where(np.isfinite(demand), demand, 0.0), -1.0, 1.0)
