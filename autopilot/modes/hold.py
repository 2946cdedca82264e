"""HOLD (PX4 AUTO.LOITER): hold the pose captured on entry; a go-to
(DO_REPOSITION) flies to its pose along a limited path and holds there."""
from __future__ import annotations

import numpy as np

from uuv_core.mavlink.modes import Mode

from ..reference import HoldPose
from .base import FlightMode


class Hold(FlightMode):
    mode = Mode.HOLD

    def on_activation(self, capture: bool = True, restart: bool = False) -> None:
        s = self.ctx.state
        pose = s.p_ref if (not capture and s.p_ref is not None) else self.ctx.p
        self.ctx.navigator.set_trajectory(HoldPose(tuple(float(x) for x in pose)))
        self.ctx.flight.restart_controller()

    def go_to(self, path) -> None:
        """Fly ``path`` (:meth:`~autopilot.navigator.Navigator.goto`) and hold at its end."""
        self.ctx.navigator.set_trajectory(path)
        self.ctx.flight.restart_controller()

    def on_active(self, dt: float) -> np.ndarray:
        return self.track()
