"""Flight modes, numbered as PX4 numbers its custom modes.

Ground stations that see a generic (non-ArduPilot) autopilot decode
HEARTBEAT.custom_mode the PX4 way: main mode in bits 16-23, sub mode in bits
24-31 (docs/architecture.md).  Our modes take the PX4 numbers whose meaning
they have, so that "AUTO / MISSION" from MAVSDK or QGroundControl starts the
mission, "AUTO / LOITER" holds position, "AUTO / RTL" surfaces, "POSCTL" is
position hold with the sticks, "OFFBOARD" follows setpoints, and so on.

This is the wire's list of modes, shared by the programs; what each mode
does is the autopilot's (``autopilot/modes/``, one class per mode).
"""
from __future__ import annotations

import enum

# PX4 main modes (px4_custom_mode.h)
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7
# PX4 AUTO sub modes
PX4_AUTO_LOITER = 3
PX4_AUTO_MISSION = 4
PX4_AUTO_RTL = 5


class Mode(enum.Enum):
    """The vehicle's flight modes, valued (PX4 main mode, sub mode)."""

    MANUAL = (PX4_MAIN_MANUAL, 0)  #: the sticks straight to the allocator
    STABILIZED = (PX4_MAIN_STABILIZED, 0)  #: heading held, yaw stick a rate; the other sticks as in Manual
    ALTITUDE = (PX4_MAIN_ALTCTL, 0)  #: depth and heading held; sticks command body velocity, vertical speed, yaw rate
    POSITION = (PX4_MAIN_POSCTL, 0)  #: as ALTITUDE, and centred sticks hold the position
    HOLD = (PX4_MAIN_AUTO, PX4_AUTO_LOITER)  #: hold the pose captured on entry
    MISSION = (PX4_MAIN_AUTO, PX4_AUTO_MISSION)  #: track the mission's reference
    SURFACE = (PX4_MAIN_AUTO, PX4_AUTO_RTL)  #: rise vertically to the surface, holding x, y, psi
    OFFBOARD = (PX4_MAIN_OFFBOARD, 0)  #: follow SET_POSITION_TARGET_* setpoints

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @property
    def label(self) -> str:
        return self.name.lower()

    @classmethod
    def from_custom(cls, custom_mode: int) -> "Mode | None":
        """Decode a PX4-style (or ArduSub-style, below 2^16) custom_mode;
        None if it names no mode of ours."""
        custom_mode = int(custom_mode)
        if 0 <= custom_mode < 1 << 16:
            return ARDUSUB_MODES.get(custom_mode)
        main = (int(custom_mode) >> 16) & 0xFF
        sub = (int(custom_mode) >> 24) & 0xFF
        return cls.from_px4(main, sub)

    @classmethod
    def from_px4(cls, main: int, sub: int) -> "Mode | None":
        """The mode with PX4's (main, sub) numbers; None for one we do not fly."""
        return _BY_PX4.get((int(main), int(sub)))

    @classmethod
    def from_name(cls, name: str) -> "Mode | None":
        """A mode by its name or a common alias (PX4's and ArduSub's names)."""
        return _ALIASES.get(name.strip().lower().replace("-", "_"))


_BY_PX4 = {m.value: m for m in Mode}

#: ArduSub's custom-mode numbers (``mode_mapping_sub`` in pymavlink) for the
#: modes that mean the same here.  Tools that map modes by vehicle type
#: (MAVProxy's "mode ALT_HOLD" for a MAV_TYPE_SUBMARINE) send these; a PX4
#: encoding always has its main mode in bits 16-23, so values below 2^16 are
#: unambiguously ArduSub's.  GUIDED is ArduPilot's setpoint-following mode.
ARDUSUB_MODES = {0: Mode.STABILIZED, 2: Mode.ALTITUDE, 3: Mode.MISSION, 4: Mode.OFFBOARD, 9: Mode.SURFACE,
                 16: Mode.POSITION, 19: Mode.MANUAL}

_ALIASES = {
    **{m.name.lower(): m for m in Mode},
    "stabilize": Mode.STABILIZED, "stab": Mode.STABILIZED,
    "alt_hold": Mode.ALTITUDE, "althold": Mode.ALTITUDE, "altctl": Mode.ALTITUDE, "depth": Mode.ALTITUDE,
    "poshold": Mode.POSITION, "posctl": Mode.POSITION,
    "loiter": Mode.HOLD,
    "auto": Mode.MISSION,
    "rtl": Mode.SURFACE, "return": Mode.SURFACE,
    "guided": Mode.OFFBOARD,
}
