"""The one interface that every trajectory controller (FBSTT, BSTT, MPC) keeps.

The program that runs a controller -- the in-process study or the MAVLink
autopilot -- calls ``update`` once per control period with the estimated pose
and body velocity and the mission's trajectory, and gets back plain data: the
*demanded* normalised thrusts (before any saturation; the actuator stage
clips them), and, for logging, the demanded generalised force and the
commanded body velocity.  It does not care which controller it runs.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .reference import Reference, Trajectory


@dataclass(frozen=True)
class ControlOutput:
    """What a controller demands for one control period."""

    T_bar: np.ndarray  #: (5,) demanded normalised thrusts T / T_m, pre-saturation (Tables II/III)
    tau: np.ndarray  #: (4,) demanded generalised force [X, Y, Z, N] (N, N m)
    v_c: np.ndarray  #: (4,) commanded body velocity [u_c, v_c, w_c, r_c] (Table I)
    reference: Reference  #: the reference the controller tracked at this step

    @property
    def saturated(self) -> bool:
        """True when any demanded |T_bar_i| exceeds the physical limit of 1."""
        return bool(np.max(np.abs(self.T_bar)) > 1.0)


@dataclass(frozen=True)
class WaterEstimate:
    """The estimator's view of the water, handed to the controller before
    each step: the current [V_n, V_e] (m/s, NED; zeros when the estimator has
    no current states) and the generalised disturbance force d = [X, Y, Z, N]
    the model lacks (zeros without the disturbance observer)."""

    current: np.ndarray
    disturbance: np.ndarray


class TrajectoryController(Protocol):
    """A controller of the estimator -> controller -> actuator pipeline."""

    name: str  #: "fbstt", "bstt" or "mpc"
    dt: float  #: control period (s)

    def reset(self) -> None:
        """Forget all internal state (integrators, filters, warm starts)."""

    def observe(self, water: WaterEstimate) -> None:
        """The estimator's view of the water for the next step (a controller
        that models neither current nor disturbance ignores it)."""

    def update(self, t: float, p: np.ndarray, v: np.ndarray, trajectory: Trajectory) -> ControlOutput:
        """One control step at mission time ``t`` from the estimated pose ``p``
        = [x, y, z, psi] and body velocity ``v`` = [u, v, w, r]."""
