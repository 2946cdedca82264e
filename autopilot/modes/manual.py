"""MANUAL (PX4 MANUAL, ArduSub MANUAL): the sticks straight to the
allocator, T_bar = B_bar^+ tau_bar (eq. 8), no controller."""
from __future__ import annotations

import numpy as np

from uuv_core.mavlink.modes import Mode

from .base import MANUAL_INPUT, FlightMode


class Manual(FlightMode):
    mode = Mode.MANUAL
    flags = MANUAL_INPUT
    tracks_reference = False

    def on_activation(self, capture: bool = True, restart: bool = False) -> None:
        self.ctx.navigator.set_trajectory(None)
        self.ctx.flight.controller = None

    def on_active(self, dt: float) -> np.ndarray | None:
        sticks = self.ctx.sticks()
        if sticks is None:
            return None  # manual control lost: another mode flies
        self.ctx.state.p_ref = None
        return self.ctx.flight.model.B_bar_pinv @ sticks.forces()

    def paused_reference(self) -> np.ndarray | None:
        return None
