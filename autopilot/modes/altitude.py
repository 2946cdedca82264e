"""ALTITUDE (PX4 ALTCTL, ArduSub ALT_HOLD): depth and heading held, the z
stick a vertical speed and r a yaw rate; x and y command a body velocity
with no position kept: the horizontal reference follows the estimate, so
the controller holds the commanded velocity and a push (a current, a
collision) moves the vehicle for good, as in PX4's and ArduSub's depth hold."""
from __future__ import annotations

from uuv_core.mavlink.modes import Mode

from ..pilot import Sticks
from .assisted import Assisted


class Altitude(Assisted):
    mode = Mode.ALTITUDE

    def shape(self, dt: float, sticks: Sticks) -> None:
        super().shape(dt, sticks)
        self.shaper.p[:2] = self.ctx.p[:2]
