"""SURFACE (PX4 AUTO.RTL, ArduSub SURFACE): rise on the vertical line
through the vehicle at MIS_VSPEED, holding x, y and heading, and stay on the
surface."""
from __future__ import annotations

import numpy as np

from uuv_core.mavlink.modes import Mode

from ..reference import VerticalLine
from .base import FlightMode


class Surface(FlightMode):
    mode = Mode.SURFACE

    def on_activation(self, capture: bool = True, restart: bool = False) -> None:
        start = tuple(float(x) for x in self.ctx.p)
        self.ctx.navigator.set_trajectory(VerticalLine(start, 0.0, self.ctx.settings().default_vertical_speed))
        self.ctx.flight.restart_controller()

    def on_active(self, dt: float) -> np.ndarray:
        return self.track()
