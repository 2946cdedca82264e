"""POSITION (PX4 POSCTL, ArduSub POSHOLD): the sticks command a body
velocity, a vertical speed and a yaw rate of the reference; centred sticks
stop it and hold the position, depth and heading -- in a current too, the
controller rejecting it."""
from __future__ import annotations

from uuv_core.mavlink.modes import Mode

from .assisted import Assisted


class Position(Assisted):
    mode = Mode.POSITION
