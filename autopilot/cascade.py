"""The FBSTT and BSTT cascades (paper Fig. 3).

estimated pose & velocity -> kinematic control (eq. 11-14) -> v_c ->
sliding-mode control (eq. 17-24) -> tau -> thrust allocation (eq. 8) -> T_bar.

FBSTT and BSTT differ only in the error shaping of the kinematic law
(fuzzy v_e versus raw e); every other part, anti-windup included, is the same
object type with the same settings.
"""
from __future__ import annotations

import numpy as np

from .kinematic_control import KinematicController
from .reference import Trajectory
from .sliding_mode import SlidingModeController
from .thrust_allocation import ThrustAllocator
from .trajectory_controller import ControlOutput, WaterEstimate


class CascadeController:
    """Kinematic law + sliding-mode law + allocation; FBSTT or BSTT by its shaping."""

    def __init__(self, name: str, kinematic: KinematicController, dynamic: SlidingModeController,
                 allocator: ThrustAllocator):
        self.name = name
        self.kinematic = kinematic
        self.dynamic = dynamic
        self.allocator = allocator
        self.dt = dynamic.dt
        self.last_terms = None

    def reset(self) -> None:
        self.dynamic.reset()
        self.last_terms = None

    def observe(self, water: WaterEstimate) -> None:
        """The paper's laws model neither a current nor a disturbance: ignored."""

    def update(self, t: float, p: np.ndarray, v: np.ndarray, trajectory: Trajectory) -> ControlOutput:
        ref = trajectory.sample(t)
        v_c, v_c_dot, _ = self.kinematic.command(p, v, ref)
        terms = self.dynamic.force(v, v_c, v_c_dot)
        T_bar = self.allocator.allocate(terms.tau)
        self.dynamic.advance(terms, saturated=_saturated(T_bar.tolist()))
        self.last_terms = terms
        return ControlOutput(T_bar=T_bar, tau=terms.tau, v_c=v_c, reference=ref)


def _saturated(T_bar: list[float]) -> bool:
    """max |T_bar_i| > 1 (False when any T_bar_i is NaN, as numpy's max)."""
    peak = 0.0
    for x in T_bar:
        if x != x:
            return False
        peak = max(peak, abs(x))
    return peak > 1.0
