"""The flight modes, one small class each (PX4's navigator modes, ArduSub's
``mode_*.cpp``), and the one table that maps the wire's modes to them.

:data:`MODES` is keyed by :class:`uuv_core.mavlink.modes.Mode`, whose
values are PX4's (main mode, sub mode) numbers, and the ArduSub numbers in
that module name the same members.  A new mode is one new file here and one
line in this table (and a member of ``Mode`` if PX4 numbers it anew):
docs/architecture.md, "Flight modes".
"""
from __future__ import annotations

from uuv_core.mavlink.modes import Mode

from .altitude import Altitude
from .base import FlightMode, ModeContext
from .hold import Hold
from .manual import Manual
from .mission import Mission
from .offboard import Offboard
from .position import Position
from .stabilized import Stabilized
from .surface import Surface

MODES: dict[Mode, type[FlightMode]] = {
    Mode.MANUAL: Manual,
    Mode.STABILIZED: Stabilized,
    Mode.ALTITUDE: Altitude,
    Mode.POSITION: Position,
    Mode.HOLD: Hold,
    Mode.MISSION: Mission,
    Mode.SURFACE: Surface,
    Mode.OFFBOARD: Offboard,
}

__all__ = ["MODES", "FlightMode", "ModeContext"]
