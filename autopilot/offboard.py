"""Setpoints from an offboard computer: SET_POSITION_TARGET_LOCAL_NED and
SET_POSITION_TARGET_GLOBAL_INT, read as PX4 reads them, and the stream's
age.

A setpoint is resolved to the local NED frame when it arrives, with the
estimate of that moment (PX4's mavlink_receiver does the same): offsets
from the vehicle and body-frame vectors stay where they were meant even as
the vehicle moves on.  What each field means is set by ``type_mask``
(POSITION_TARGET_TYPEMASK: a set bit *ignores* the field):

* position x, y, z (bits 0-2): a target pose to go to and hold;
* velocity vx, vy, vz (bits 3-5): a rate, alone (a velocity setpoint) or
  as the feed-forward of a moving position target;
* yaw (bit 10) or yaw rate (bit 11), exclusive; neither: the heading held;
* acceleration or force (bits 6-8, 9): not flown -- a setpoint with only
  these is refused with a STATUSTEXT, and in a mixed one they are ignored.

Frames (PX4's and common.xml's meaning): LOCAL_NED (1) absolute, with NED
velocity; LOCAL_OFFSET_NED (7) position offset from the vehicle, NED
velocity; BODY_NED (8) absolute position, velocity in the body frame
(common.xml: "same as BODY_FRD for velocity"); BODY_OFFSET_NED (9) and
BODY_FRD (12) position offset and velocity in the body frame (forward,
right, down).  Yaw is absolute (rad, NED) in every frame.  The global
message takes LATITUDE/LONGITUDE as degE7 in GLOBAL_INT (5) or
GLOBAL_RELATIVE_ALT_INT (6) (and their float forms 0 and 3) with altitude
minus the depth, velocity in NED.

:class:`OffboardInput` keeps the last setpoint and the wall times of the
last two: PX4 enters OFFBOARD only while setpoints come at more than 2 Hz,
and leaves it COM_OF_LOSS_T after the last.  Both run on the **wall**
clock, the clock the offboard computer sends on.  No I/O.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uuv_core import dynamics as kernel
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink

_T = mavlink
IGNORE_POSITION = (_T.POSITION_TARGET_TYPEMASK_X_IGNORE | _T.POSITION_TARGET_TYPEMASK_Y_IGNORE
                   | _T.POSITION_TARGET_TYPEMASK_Z_IGNORE)
IGNORE_VELOCITY = (_T.POSITION_TARGET_TYPEMASK_VX_IGNORE | _T.POSITION_TARGET_TYPEMASK_VY_IGNORE
                   | _T.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
IGNORE_ACCELERATION = (_T.POSITION_TARGET_TYPEMASK_AX_IGNORE | _T.POSITION_TARGET_TYPEMASK_AY_IGNORE
                       | _T.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
IGNORE_YAW = _T.POSITION_TARGET_TYPEMASK_YAW_IGNORE
IGNORE_YAW_RATE = _T.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE

LOCAL_FRAMES = {_T.MAV_FRAME_LOCAL_NED: "local", _T.MAV_FRAME_LOCAL_OFFSET_NED: "local offset",
                _T.MAV_FRAME_BODY_NED: "body velocity", _T.MAV_FRAME_BODY_OFFSET_NED: "body",
                _T.MAV_FRAME_BODY_FRD: "body"}
GLOBAL_FRAMES = {_T.MAV_FRAME_GLOBAL: False, _T.MAV_FRAME_GLOBAL_INT: False,
                 _T.MAV_FRAME_GLOBAL_RELATIVE_ALT: True, _T.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: True}

#: setpoints must come at more than this rate before OFFBOARD is entered (PX4: 2 Hz)
MIN_RATE = 2.0


@dataclass(frozen=True)
class Setpoint:
    """A setpoint in local NED: ``target`` [x, y, z, psi] and ``rate``
    [vx, vy, vz, r], NaN where the setpoint leaves an axis free."""

    target: np.ndarray
    rate: np.ndarray
    type_mask: int
    frame: int


def _bits(mask: int, bits: int) -> bool:
    """All of ``bits`` set in ``mask``."""
    return mask & bits == bits


def resolve(frame: int, type_mask: int, position, velocity, yaw: float, yaw_rate: float,
            p: np.ndarray) -> Setpoint:
    """A local-frame setpoint in NED, with the estimated pose ``p`` for the
    offset and body frames; ValueError with the reason if it cannot be flown."""
    if frame not in LOCAL_FRAMES:
        raise ValueError(f"frame {frame} not supported")
    kind = LOCAL_FRAMES[frame]
    target, rate = _fields(type_mask, position, velocity, yaw, yaw_rate)
    psi = float(p[3])
    c, s = math.cos(psi), math.sin(psi)
    if kind in ("local offset", "body") and np.isfinite(target[:3]).any():
        offset = np.nan_to_num(target[:3])
        if kind == "body":
            offset[0], offset[1] = kernel.to_ned(c, s, offset[0], offset[1])
        target[:3] = np.where(np.isfinite(target[:3]), p[:3] + offset, np.nan)
    if kind in ("body velocity", "body") and np.isfinite(rate[:2]).any():
        u, v = np.nan_to_num(rate[:2])
        rate[0], rate[1] = kernel.to_ned(c, s, u, v)
    return Setpoint(target, rate, type_mask, frame)


def resolve_global(frame: int, type_mask: int, lat: float, lon: float, alt: float, velocity, yaw: float,
                   yaw_rate: float, origin: Origin) -> Setpoint:
    """A global setpoint (degrees, altitude m: minus the depth) in local NED."""
    if frame not in GLOBAL_FRAMES:
        raise ValueError(f"frame {frame} not supported")
    position = [math.nan] * 3
    if not type_mask & (_T.POSITION_TARGET_TYPEMASK_X_IGNORE | _T.POSITION_TARGET_TYPEMASK_Y_IGNORE):
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise ValueError("latitude or longitude out of range")
        position[0], position[1], _ = origin.to_local(lat, lon, origin.altitude)
    if not type_mask & _T.POSITION_TARGET_TYPEMASK_Z_IGNORE:
        position[2] = -alt if GLOBAL_FRAMES[frame] else origin.altitude - alt
    target, rate = _fields(type_mask, position, velocity, yaw, yaw_rate)
    return Setpoint(target, rate, type_mask, frame)


def _fields(type_mask: int, position, velocity, yaw: float, yaw_rate: float) -> tuple[np.ndarray, np.ndarray]:
    """The used fields as a target and a rate (NaN: free), checked."""
    values = [*position, *velocity, yaw, yaw_rate]
    used = [not type_mask & bit for bit in (
        _T.POSITION_TARGET_TYPEMASK_X_IGNORE, _T.POSITION_TARGET_TYPEMASK_Y_IGNORE,
        _T.POSITION_TARGET_TYPEMASK_Z_IGNORE, _T.POSITION_TARGET_TYPEMASK_VX_IGNORE,
        _T.POSITION_TARGET_TYPEMASK_VY_IGNORE, _T.POSITION_TARGET_TYPEMASK_VZ_IGNORE, IGNORE_YAW, IGNORE_YAW_RATE)]
    if any(u and not math.isfinite(v) for u, v in zip(used, values)):
        raise ValueError("a used field is not finite")
    if _bits(type_mask, IGNORE_POSITION | IGNORE_VELOCITY):
        raise ValueError("only acceleration: not flown")
    if used[0] != used[1]:
        raise ValueError("x and y must be used together")
    if used[6] and used[7]:
        raise ValueError("yaw and yaw rate are exclusive")
    target = np.array([values[k] if used[k] else math.nan for k in (0, 1, 2, 6)], dtype=float)
    rate = np.array([values[k] if used[k] else math.nan for k in (3, 4, 5, 7)], dtype=float)
    return target, rate


class OffboardInput:
    """The last setpoint and the stream's wall times."""

    def __init__(self):
        self.setpoint: Setpoint | None = None
        self.wall: float | None = None
        self._previous_wall: float | None = None
        #: the stream timed out while in OFFBOARD (cleared by the next setpoint)
        self.lost = False
        #: wall time of the last STATUSTEXT about a refused setpoint (at most one a second)
        self._warned_wall: float | None = None

    def handle(self, msg, p: np.ndarray, origin: Origin, wall: float) -> str | None:
        """One SET_POSITION_TARGET_LOCAL_NED or _GLOBAL_INT, resolved with the
        estimated pose ``p``; the WARNING to send if it is refused (at most
        one a second), else None.  A refused setpoint is not taken: the last
        good one stays, and it does not count toward the stream's rate."""
        kind = msg.get_type()
        velocity = (msg.vx, msg.vy, msg.vz)
        try:
            if kind == "SET_POSITION_TARGET_LOCAL_NED":
                setpoint = resolve(msg.coordinate_frame, msg.type_mask, (msg.x, msg.y, msg.z), velocity, msg.yaw,
                                   msg.yaw_rate, p)
            else:
                setpoint = resolve_global(msg.coordinate_frame, msg.type_mask, msg.lat_int * 1e-7,
                                          msg.lon_int * 1e-7, msg.alt, velocity, msg.yaw, msg.yaw_rate, origin)
        except ValueError as exc:
            if self._warned_wall is not None and wall - self._warned_wall < 1.0:
                return None
            self._warned_wall = wall
            short = "LOCAL_NED" if kind.endswith("LOCAL_NED") else "GLOBAL_INT"
            return f"{short} refused: {exc}"
        self.accept(setpoint, wall)
        return None

    def accept(self, setpoint: Setpoint, wall: float) -> None:
        self.setpoint = setpoint
        self._previous_wall, self.wall = self.wall, wall
        self.lost = False

    def streaming(self, wall: float) -> bool:
        """Setpoints come at more than :data:`MIN_RATE`: the last two within
        1 / MIN_RATE of each other, the last within 1 / MIN_RATE of ``wall``."""
        if self.wall is None or self._previous_wall is None:
            return False
        period = 1.0 / MIN_RATE
        return self.wall - self._previous_wall < period and wall - self.wall < period

    def timed_out(self, wall: float, timeout: float) -> bool:
        """No setpoint for more than ``timeout`` s of the wall clock (COM_OF_LOSS_T)."""
        return self.wall is None or wall - self.wall > timeout
