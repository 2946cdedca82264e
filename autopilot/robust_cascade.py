"""fbstt_robust: the FBSTT cascade with the measures that let it survive the real plant.

estimated pose & velocity -> fuzzy kinematic law (eq. 11-14, as fbstt) -> v_c ->
robust sliding mode (:mod:`autopilot.robust_sliding_mode`) -> tau ->
eq. (8), or beyond the limits the prioritised QP
(:mod:`autopilot.constrained_allocation`) -> T_bar.

With ``governor`` on, the reference is the mission's path on the clock of
:mod:`autopilot.reference_governor`, which slows where the thrust this
cascade would demand nears the limit (predicted by this cascade's own law,
without advancing it) and catches up where there is margin; the
reference's ``t`` is then the path time, behind the mission clock by the
governor's lag.

Each measure is its own switch in ``[robust]`` (``qp_allocation``, ``smc``,
``switching``, ``adaptation``, ``governor``), so a sweep can take it out;
with all five off the cascade is fbstt's with eq. (8) and per-thruster
clipping.  ``fuzzy`` = 0 replaces the fuzzy rule with a plain clip of the
error, to measure what the rule adds.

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
from uuv_core.params import Param, ParamGroup

from .cascade import CascadeController
from .constrained_allocation import PARAMS as ALLOCATION_PARAMS, PrioritisedAllocator
from .kinematic_control import KinematicController
from .reference import Reference, Trajectory
from .reference_governor import PARAMS as GOVERNOR_PARAMS, ReferenceGovernor
from .robust_sliding_mode import PARAMS as SMC_PARAMS, RobustSlidingModeController
from .thrust_allocation import ThrustAllocator
from .trajectory_controller import ControlOutput, WaterEstimate


#: [robust]: fbstt_robust's error shaping
PARAMS = ParamGroup("robust", (
    Param("fuzzy", "RB_FUZZY", 1, 0, 1, "", "fbstt_robust error shaping: 1 the fuzzy rule of eq. (11)-(13), "
          "0 a plain clip v_m clip(e, -1, 1) (its ablation)", integer=True),
))


def read_robust(section: Section) -> dict:
    """The [robust] table (every group's keys), validated."""
    return (PARAMS.read(section) | ALLOCATION_PARAMS.read(section) | SMC_PARAMS.read(section)
            | GOVERNOR_PARAMS.read(section))


class RobustCascadeController(CascadeController):
    """Fuzzy kinematic law + robust (or the paper's) sliding mode + prioritised (or eq. 8) allocation."""

    def __init__(self, name: str, kinematic: KinematicController, dynamic, allocator: ThrustAllocator,
                 prioritised: PrioritisedAllocator | None, governor: ReferenceGovernor | None = None):
        super().__init__(name, kinematic, dynamic, allocator)
        self.prioritised = prioritised
        self.governor = governor
        self.peak_unconstrained = 0.0
        self.allocation_active_steps = 0
        self.steps = 0
        #: the estimated water current [V_n, V_e] (m/s), from the estimator before each step
        self.current = np.zeros(2)
        self._evaluated = None
        # the thrusters the governor's clock acts on: with the depth on the
        # mission clock, those that act on more than heave alone (eq. 7's B)
        B = allocator.thrusters.B_bar
        self._governed = slice(None)
        if governor is not None and governor.settings.depth_on_clock:
            self._governed = np.flatnonzero(np.any(np.delete(B, 2, axis=0) != 0.0, axis=0))

    def observe(self, water: WaterEstimate) -> None:
        """The current for the kinematic law's feed-forward and the
        disturbance for the robust sliding-mode law's model forces."""
        self.current = np.asarray(water.current, dtype=float)
        if isinstance(self.dynamic, RobustSlidingModeController):  # the paper's law (RB_SMC off) reads no d
            self.dynamic.observe_disturbance(water.disturbance)

    def reset(self) -> None:
        super().reset()
        self.peak_unconstrained = 0.0
        self.allocation_active_steps = 0
        self.steps = 0
        if self.governor is not None:
            self.governor.reset()

    def diagnostics(self) -> dict[str, float]:
        """Since the last reset: the largest demand eq. (8) would have made, and
        the share of steps that went to the prioritised allocation."""
        return {"unconstrained_peak": self.peak_unconstrained,
                "qp_active_fraction": self.allocation_active_steps / max(1, self.steps)}

    def _evaluate(self, p: np.ndarray, v: np.ndarray, ref: Reference):
        """(v_c, sliding-mode terms, eq. (8) demand) for ``ref``: the laws
        evaluated, nothing advanced.  The last evaluation is kept, so the step
        reuses the governor's prediction of the reference it chose."""
        v_c, v_c_dot, _ = self.kinematic.command(p, v, ref)
        terms = self.dynamic.force(v, v_c, v_c_dot)
        self._evaluated = (ref, v_c, terms, self.allocator.allocate(terms.tau))
        return self._evaluated[1:]

    def predicted_peak(self, p: np.ndarray, v: np.ndarray, ref: Reference) -> float:
        """max_i |T_bar_i| of eq. (8) that this step would demand for ``ref``,
        over the thrusters the governor's clock acts on."""
        return float(np.max(np.abs(self._evaluate(p, v, ref)[2][self._governed])))

    def update(self, t: float, p: np.ndarray, v: np.ndarray, trajectory: Trajectory) -> ControlOutput:
        water = getattr(self.dynamic, "in_water", None)
        if water is not None:
            water(float(p[3]), self.current)
        if self.governor is None:
            ref = trajectory.sample(t)
        else:
            ref = self.governor.reference(t, trajectory, lambda r: self.predicted_peak(p, v, r))
        if self._evaluated is not None and self._evaluated[0] is ref:
            _, v_c, terms, demand = self._evaluated  # the governor's prediction of this very step
        else:
            v_c, terms, demand = self._evaluate(p, v, ref)  # eq. (8)
        self._evaluated = None
        self.steps += 1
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
