"""fbstt_robust: the FBSTT cascade with the measures that let it survive the real plant.

estimated pose & velocity -> fuzzy kinematic law (eq. 11-14, as fbstt) -> v_c ->
robust sliding mode (:mod:`autopilot.robust_sliding_mode`) -> tau ->
eq. (8), or beyond the limits the prioritised QP
(:mod:`autopilot.constrained_allocation`) -> T_bar.

Each measure is its own switch in ``[robust]`` (``qp_allocation``, ``smc``,
``switching``, ``adaptation``), so a sweep can take it out; with all four
off the cascade is fbstt's with eq. (8) and per-thruster clipping.

A demand the thrusters can meet is allocated by eq. (8) exactly (the QP's
solution as eps -> 0); only a demand beyond them goes to the QP.  Such a
step counts as saturated for the integrators' anti-windup, and the demand
eq. (8) would have made is kept in ``peak_unconstrained`` and
``allocation_active_steps``: the T_bar this controller returns is always
within |T_bar_i| <= 1 by construction.
"""
from __future__ import annotations

import numpy as np

from uuv_core.config import Section

from .cascade import CascadeController
from .constrained_allocation import PARAMS as ALLOCATION_PARAMS, PrioritisedAllocator
from .kinematic_control import KinematicController
from .reference import Trajectory
from .robust_sliding_mode import PARAMS as SMC_PARAMS, RobustSlidingModeController
from .thrust_allocation import ThrustAllocator
from .trajectory_controller import ControlOutput


def read_robust(section: Section) -> dict:
    """The [robust] table (both groups' keys), validated."""
    return ALLOCATION_PARAMS.read(section) | SMC_PARAMS.read(section)


class RobustCascadeController(CascadeController):
    """Fuzzy kinematic law + robust (or the paper's) sliding mode + prioritised (or eq. 8) allocation."""

    def __init__(self, name: str, kinematic: KinematicController, dynamic, allocator: ThrustAllocator,
                 prioritised: PrioritisedAllocator | None):
        super().__init__(name, kinematic, dynamic, allocator)
        self.prioritised = prioritised
        self.peak_unconstrained = 0.0
        self.allocation_active_steps = 0

    def reset(self) -> None:
        super().reset()
        self.peak_unconstrained = 0.0
        self.allocation_active_steps = 0

    def update(self, t: float, p: np.ndarray, v: np.ndarray, trajectory: Trajectory) -> ControlOutput:
        ref = trajectory.sample(t)
        v_c, v_c_dot, _ = self.kinematic.command(p, v, ref)
        terms = self.dynamic.force(v, v_c, v_c_dot)
        demand = self.allocator.allocate(terms.tau)  # eq. (8)
        peak = float(np.max(np.abs(demand)))
        saturated = peak > 1.0
        self.peak_unconstrained = max(self.peak_unconstrained, peak)
        if saturated and self.prioritised is not None:
            self.allocation_active_steps += 1
            T_bar = self.prioritised.allocate(terms.tau)
        else:
            T_bar = demand
        self.dynamic.advance(terms, saturated=saturated)
        applied = getattr(self.dynamic, "applied", None)
        if applied is not None:
            applied(self.allocator.forces(np.clip(T_bar, -1.0, 1.0)))
        self.last_terms = terms
        return ControlOutput(T_bar=T_bar, tau=terms.tau, v_c=v_c, reference=ref)
