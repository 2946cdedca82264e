"""Thrust allocation, eq. (8): T_bar = B_bar^+ (tau / tau_m).

The allocator returns the *demanded* normalised thrusts, which may exceed the
physical limit |T_bar_i| <= 1: Tables II and III of the paper report exactly
these demands.  Clipping is the actuator stage's job (the simulator, and the
autopilot's last line before HIL_ACTUATOR_CONTROLS).
"""
from __future__ import annotations

import numpy as np

from uuv_core.thrusters import ThrusterLayout


class ThrustAllocator:
    """Minimum-norm allocation through the pseudo-inverse of B_bar (eq. 7-8)."""

    def __init__(self, thrusters: ThrusterLayout):
        self.thrusters = thrusters
        self.tau_m = thrusters.tau_m
        self.B_bar_pinv = thrusters.B_bar_pinv
        # fold the normalisation into one matrix: T_bar = B_bar^+ diag(1/tau_m) tau
        self._allocation = self.B_bar_pinv / self.tau_m[None, :]

    def allocate(self, tau: np.ndarray) -> np.ndarray:
        """Demanded normalised thrusts (5,) for the generalised force tau (4,)."""
        return self._allocation @ tau

    def forces(self, T_bar: np.ndarray) -> np.ndarray:
        """tau produced by T_bar (eq. 5-7)."""
        return self.thrusters.forces(T_bar)
