"""Flight modes, numbered as PX4 numbers its custom modes.

Ground stations that see a generic (non-ArduPilot) autopilot decode
HEARTBEAT.custom_mode the PX4 way: main mode in bits 16-23, sub mode in bits
24-31 (docs/architecture.md).  Our modes take the PX4 numbers whose meaning
they have, so that "AUTO / MISSION" from MAVSDK or QGroundControl starts the
mission, "AUTO / LOITER" holds position, "AUTO / RTL" surfaces, and so on.
"""
from __future__ import annotations

import enum

# PX4 main modes (px4_custom_mode.h)
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_STABILIZED = 7
# PX4 AUTO sub modes
PX4_AUTO_LOITER = 3
PX4_AUTO_MISSION = 4
PX4_AUTO_RTL = 5

#: ArduSub's custom-mode numbers (mode_mapping_sub in pymavlink).  Tools that
#: map modes by vehicle type (MAVProxy's "mode AUTO" for a MAV_TYPE_SUBMARINE)
#: send these; a PX4 encoding always has its main mode in bits 16-23, so
#: values below 2^16 are unambiguously ArduSub's.
ARDUSUB_MODES = {0: "MANUAL", 2: "HOLD", 3: "MISSION", 9: "SURFACE", 16: "HOLD", 19: "MANUAL"}


class Mode(enum.Enum):
    """What the autopilot does with the thrusters while armed."""

    MANUAL = (PX4_MAIN_MANUAL, 0)  #: pilot input (MANUAL_CONTROL) straight to the allocator
    HOLD = (PX4_MAIN_AUTO, PX4_AUTO_LOITER)  #: hold the pose captured on entry
    MISSION = (PX4_MAIN_AUTO, PX4_AUTO_MISSION)  #: track the mission's reference
    SURFACE = (PX4_MAIN_AUTO, PX4_AUTO_RTL)  #: rise vertically to the surface, holding x, y, psi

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
            name = ARDUSUB_MODES.get(custom_mode)
            return cls[name] if name else None
        main = (int(custom_mode) >> 16) & 0xFF
        sub = (int(custom_mode) >> 24) & 0xFF
        return cls.from_px4(main, sub)

    @classmethod
    def from_px4(cls, main: int, sub: int) -> "Mode | None":
        if main in (PX4_MAIN_MANUAL, PX4_MAIN_STABILIZED):
            return cls.MANUAL
        if main in (PX4_MAIN_POSCTL, PX4_MAIN_ALTCTL):
            return cls.HOLD  # position/altitude control of a sub with no pilot: hold
        if main == PX4_MAIN_AUTO:
            return {PX4_AUTO_LOITER: cls.HOLD, PX4_AUTO_MISSION: cls.MISSION, PX4_AUTO_RTL: cls.SURFACE}.get(sub)
        return None

    @classmethod
    def from_name(cls, name: str) -> "Mode | None":
        aliases = {"manual": cls.MANUAL, "hold": cls.HOLD, "loiter": cls.HOLD, "poshold": cls.HOLD,
                   "mission": cls.MISSION, "auto": cls.MISSION, "surface": cls.SURFACE, "rtl": cls.SURFACE}
        return aliases.get(name.strip().lower())
