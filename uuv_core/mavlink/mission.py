"""The mission item as it travels (MISSION_ITEM_INT encoding), and the
mission protocol's timeouts, shared by the vehicle's mission server and the
ground station's client (https://mavlink.io/en/services/mission.html).

Items are kept as :class:`MissionItem` in MISSION_ITEM_INT encoding: global
frames carry latitude/longitude in degE7 (QGroundControl sends the non-_INT
global frame numbers in MISSION_ITEM_INT with degE7 values too, and they are
read the same way), local frames metres * 1e4 (spec: "Frames & Positional
Information"), MAV_FRAME_MISSION x, y as plain integers.  A legacy
MISSION_ITEM (float degrees / metres) is converted on arrival, and back for a
legacy download.  An item uploaded with MISSION_ITEM_INT downloads
bit-identical.

Timeouts and retries (spec, "Timeouts and Retries"): a request for an item
is re-sent after :data:`ITEM_TIMEOUT` without an answer, at most
:data:`MAX_RETRIES` times (the spec's 5 raised to 20 for lossy links, as
long as PX4 re-requests an item: see docs/reliability.md);
:data:`DEFAULT_TIMEOUT` is the timeout of the other exchanges.
"""
from __future__ import annotations

import math
from dataclasses import astuple, dataclass

from .link import mavlink

__all__ = [
    "MissionItem", "ITEM_TIMEOUT", "DEFAULT_TIMEOUT", "MAX_RETRIES", "DEFAULT_MAX_ITEMS",
    "MISSION", "FENCE", "RALLY", "ALL", "GLOBAL_FRAMES", "RELATIVE_ALT_FRAMES", "LOCAL_FRAMES",
    "WAYPOINT_FRAMES", "DO_FRAMES", "MAX_ALTITUDE", "MAX_SPEED", "MISSION_STARTS",
]

#: Spec "Timeouts and Retries": timeout for mission items (s), the default
#: timeout (s), the maximum number of re-sends.
ITEM_TIMEOUT = 0.25
DEFAULT_TIMEOUT = 1.5
MAX_RETRIES = 20
#: MIS_START's values, in order (the parameter's integer is the index): a
#: mission flown from where the vehicle is (PX4's way), or on the clock from
#: its first waypoint at t = 0 (the paper's set-up).
MISSION_STARTS = ("vehicle", "clock")
#: Mission items the vehicle stores by default.
DEFAULT_MAX_ITEMS = 2000

_M = mavlink
MISSION = _M.MAV_MISSION_TYPE_MISSION
FENCE = _M.MAV_MISSION_TYPE_FENCE
RALLY = _M.MAV_MISSION_TYPE_RALLY
ALL = _M.MAV_MISSION_TYPE_ALL

#: Frames whose x, y are latitude, longitude (degE7 in MISSION_ITEM_INT).
GLOBAL_FRAMES = frozenset({_M.MAV_FRAME_GLOBAL, _M.MAV_FRAME_GLOBAL_INT,
                           _M.MAV_FRAME_GLOBAL_RELATIVE_ALT, _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
#: Global frames whose altitude is relative to the home (origin) altitude.
RELATIVE_ALT_FRAMES = frozenset({_M.MAV_FRAME_GLOBAL_RELATIVE_ALT, _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
LOCAL_FRAMES = frozenset({_M.MAV_FRAME_LOCAL_NED})
WAYPOINT_FRAMES = GLOBAL_FRAMES | LOCAL_FRAMES
#: Frames accepted on DO_ items (they carry no position).
DO_FRAMES = frozenset({_M.MAV_FRAME_MISSION}) | WAYPOINT_FRAMES
#: |altitude| (m) of a waypoint, beyond any ocean depth or sensible height.
MAX_ALTITUDE = 1e5
#: Largest speed (m/s) a mission may ask for (DO_CHANGE_SPEED, the trajectory's legs).
MAX_SPEED = 1e3
_LOCAL_SCALE = 1e4  # local frames in MISSION_ITEM_INT: metres * 1e4
_INT32 = (-(2 ** 31), 2 ** 31 - 1)


@dataclass(frozen=True)
class MissionItem:
    """One mission item in MISSION_ITEM_INT encoding (see the module docstring)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MISSION

    @classmethod
    def from_message(cls, msg) -> "MissionItem":
        """From a MISSION_ITEM_INT or a legacy MISSION_ITEM (float x, y converted:
        degrees -> degE7 in global frames, metres -> metres * 1e4 in local ones).
        Raises ValueError (with the MAV_MISSION_RESULT as ``args[1]``) for a
        legacy x/y that has no integer encoding (NaN, out of int32)."""
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            x = _legacy_to_int(x, msg.frame, _M.MAV_MISSION_INVALID_PARAM5_X, "x")
            y = _legacy_to_int(y, msg.frame, _M.MAV_MISSION_INVALID_PARAM6_Y, "y")
        return cls(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current), int(msg.autocontinue),
                   float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                   int(x), int(y), float(msg.z), int(getattr(msg, "mission_type", MISSION)))

    def to_int_message(self, target_system: int, target_component: int, current: bool | None = None):
        return _M.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command,
            self.current if current is None else int(current), self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z, self.mission_type)

    def to_float_message(self, target_system: int, target_component: int, current: bool | None = None):
        """As a legacy MISSION_ITEM (x, y in degrees or metres)."""
        if self.frame in GLOBAL_FRAMES:
            x, y = self.x / 1e7, self.y / 1e7
        elif self.frame in LOCAL_FRAMES:
            x, y = self.x / _LOCAL_SCALE, self.y / _LOCAL_SCALE
        else:
            x, y = float(self.x), float(self.y)
        return _M.MAVLink_mission_item_message(
            target_system, target_component, self.seq, self.frame, self.command,
            self.current if current is None else int(current), self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, x, y, self.z, self.mission_type)

    def same_as(self, other: "MissionItem") -> bool:
        """Field-by-field equality with NaN equal to NaN (QGroundControl sends NaN yaw)."""
        return all(a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))
                   for a, b in zip(astuple(self), astuple(other)))


def _legacy_to_int(value: float, frame: int, result: int, label: str) -> int:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{label} is not finite ({value})", result)
    if frame in GLOBAL_FRAMES:
        scaled = value * 1e7
    elif frame in LOCAL_FRAMES:
        scaled = value * _LOCAL_SCALE
    else:
        scaled = value
    scaled = round(scaled)
    if not _INT32[0] <= scaled <= _INT32[1]:
        raise ValueError(f"{label} = {value} cannot be encoded", result)
    return int(scaled)
