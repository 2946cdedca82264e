"""Mission items -> the steps a submarine flies, in PX4's order of execution.

:func:`mission_steps` reads a validated mission (MISSION_ITEM_INT-encoded
items, :mod:`autopilot.mission_protocol`) into plain :class:`Step` data:
the navigation items as PX4's navigator executes them, with the DO items
applied where they stand and DO_JUMP unrolled.  Where the vehicle starts is
not known yet; :mod:`autopilot.mission_trajectory` turns the steps into the
reference when the mission starts.

Navigation items (PX4's semantics for a vehicle that hovers)
------------------------------------------------------------
* NAV_WAYPOINT (16): fly to the point; param1 hold time (s) once reached,
  param2 acceptance radius (m; 0 or NaN: MIS_ACC_RAD).  param3 (pass
  radius) and param4 (yaw) are not used: the heading follows the path, or
  points at the region of interest.
* NAV_LOITER_UNLIM (17): fly to the point and hold there until another mode
  or mission is chosen; the mission never completes.
* NAV_LOITER_TIME (19): fly to the point, hold param1 seconds.
* NAV_LOITER_* with latitude and longitude both 0: hold where the vehicle is
  (PX4's "current position").
* NAV_RETURN_TO_LAUNCH (20): the mission ends and the vehicle switches to
  Return, which surfaces where it is (this vehicle's RTL).
* NAV_LAND (21): fly to the item's latitude/longitude at the present depth
  (both 0: stay), then surface; the mission ends there, holding at the surface.
* NAV_TAKEOFF (22): dive (or rise) to the item's depth where the vehicle is.
* NAV_DELAY (93): hold where the vehicle is for param1 seconds (param1 -1,
  a time of day in param2-4, is refused: the vehicle keeps no calendar).
  CONDITION_DELAY (112) is flown as NAV_DELAY, as PX4 maps it.

DO items
--------
* DO_CHANGE_SPEED (178): param1 speed type 0 (water speed) and 1 (ground
  speed) set the horizontal speed, 2 (climb) and 3 (descent) the vertical
  speeds; param2 the speed in m/s, -1 no change, -2 the default (MIS_SPEED,
  MIS_VSPEED).  It applies from the next leg on (the paper's helix is
  DO_CHANGE_SPEED(1, 1 m/s) after its first waypoint).
* DO_JUMP (177): param1 the seq to jump back to, param2 the repeat count:
  the jump is taken that many times (so the block is flown repeat + 1 times,
  as PX4 and ArduPilot count), then the mission goes on after the jump.
  Jumps go backwards (a forward jump and an infinite repeat are refused);
  the unrolled mission is limited to :data:`MAX_STEPS`.
* DO_SET_ROI_LOCATION (195), DO_SET_ROI (201) with MAV_ROI_LOCATION: the
  heading points at the location from the next leg on; DO_SET_ROI_NONE
  (197) or DO_SET_ROI with MAV_ROI_NONE: the heading follows the path again.
* Camera, gimbal, servo and relay commands (:data:`SKIPPED`): the vehicle has
  none; they are accepted, kept (a download gives them back) and skipped.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.mission import GLOBAL_FRAMES, RELATIVE_ALT_FRAMES

from .mission_plan import item_position, waypoint_positions

__all__ = ["Step", "MissionSteps", "mission_steps", "SKIPPED", "NAVIGATION", "MAX_STEPS"]

_M = mavlink
#: navigation commands the vehicle flies
NAVIGATION = frozenset({_M.MAV_CMD_NAV_WAYPOINT, _M.MAV_CMD_NAV_LOITER_UNLIM, _M.MAV_CMD_NAV_LOITER_TIME,
                        _M.MAV_CMD_NAV_RETURN_TO_LAUNCH, _M.MAV_CMD_NAV_LAND, _M.MAV_CMD_NAV_TAKEOFF,
                        _M.MAV_CMD_NAV_DELAY, _M.MAV_CMD_CONDITION_DELAY})
#: DO commands for payloads this vehicle does not carry: accepted and skipped
SKIPPED = frozenset({
    _M.MAV_CMD_DO_SET_CAM_TRIGG_DIST, _M.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL, _M.MAV_CMD_DO_DIGICAM_CONTROL,
    _M.MAV_CMD_DO_DIGICAM_CONFIGURE, _M.MAV_CMD_DO_TRIGGER_CONTROL, _M.MAV_CMD_IMAGE_START_CAPTURE,
    _M.MAV_CMD_IMAGE_STOP_CAPTURE, _M.MAV_CMD_VIDEO_START_CAPTURE, _M.MAV_CMD_VIDEO_STOP_CAPTURE,
    _M.MAV_CMD_SET_CAMERA_MODE, _M.MAV_CMD_SET_CAMERA_ZOOM, _M.MAV_CMD_SET_CAMERA_FOCUS,
    _M.MAV_CMD_DO_CONTROL_VIDEO, _M.MAV_CMD_DO_MOUNT_CONTROL, _M.MAV_CMD_DO_MOUNT_CONFIGURE,
    _M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, _M.MAV_CMD_DO_SET_SERVO, _M.MAV_CMD_DO_REPEAT_SERVO,
    _M.MAV_CMD_DO_SET_RELAY, _M.MAV_CMD_DO_REPEAT_RELAY,
})
#: the longest mission after DO_JUMP unrolling, in navigation steps
MAX_STEPS = 100_000


@dataclass(frozen=True)
class Step:
    """One navigation step.

    ``kind``: "waypoint" (fly to ``p``), "hold" (hold ``hold`` s at ``p``,
    or where the vehicle is when ``p`` is None; inf: unlimited), "depth"
    (to depth ``p[2]`` where the vehicle is), "surface" (fly to ``p``'s
    latitude/longitude if given, then surface; the mission ends) or
    "return" (the mission ends in Return).  ``radius`` the acceptance
    radius (m); ``speed`` (horizontal, climb, descent) m/s; ``roi`` the
    point the heading faces (None: along the path).
    """

    seq: int
    kind: str
    p: np.ndarray | None
    radius: float
    hold: float
    speed: tuple[float, float, float]
    roi: np.ndarray | None


@dataclass(frozen=True)
class MissionSteps:
    steps: tuple[Step, ...]
    #: seqs of the DO items skipped (no camera, gimbal, servo or relay)
    skipped: tuple[int, ...]


def _here_if_zero(item, origin: Origin) -> np.ndarray | None:
    """The item's position, or None for latitude = longitude = 0 in a global frame ("where it is")."""
    if int(item.frame) in GLOBAL_FRAMES and int(item.x) == 0 and int(item.y) == 0:
        return None
    return item_position(item, origin)


def _depth_of(item, origin: Origin) -> float:
    z = float(item.z)
    if int(item.frame) in RELATIVE_ALT_FRAMES:
        return -z
    if int(item.frame) in GLOBAL_FRAMES:
        return origin.altitude - z
    return z


def _speed_change(item, speed: list[float], defaults: tuple[float, float, float]) -> None:
    speed_type, value = float(item.param1), float(item.param2)
    kinds = {0.0: (0,), 1.0: (0,), 2.0: (1,), 3.0: (2,)}.get(speed_type)
    if kinds is None:
        raise ValueError(f"mission item {item.seq}: DO_CHANGE_SPEED speed type {speed_type:g} is not 0-3")
    if value == -1.0:
        return
    for k in kinds:
        new = defaults[k] if value == -2.0 else value
        if not (math.isfinite(new) and new > 0.0):
            raise ValueError(f"mission item {item.seq}: DO_CHANGE_SPEED speed {value:g} must be > 0 m/s, "
                             f"-1 (no change) or -2 (default)")
        speed[k] = new


def mission_steps(items: Sequence, origin: Origin, speeds: tuple[float, float, float],
                  acceptance_radius: float, max_height_above_surface: float | None = 0.1,
                  dequantise: bool = True) -> MissionSteps:
    """The steps of a mission (module docstring).  ``speeds`` the default
    (horizontal, climb, descent) speeds; ``acceptance_radius`` for waypoints
    without one; ``dequantise`` smooths the degE7 rounding of the waypoints
    (:func:`autopilot.mission_plan.dequantise_waypoints`).  ValueError with a
    reason naming the item."""
    items = list(items)
    waypoints = waypoint_positions(items, origin, dequantise)
    by_seq = {int(item.seq): i for i, item in enumerate(items)}
    speed = list(speeds)
    roi: list[np.ndarray | None] = [None]
    steps: list[Step] = []
    skipped: list[int] = []
    jumps_left: dict[int, int] = {}
    i = 0
    while i < len(items):
        item = items[i]
        seq, command = int(item.seq), int(item.command)
        i += 1
        if command in SKIPPED:
            if seq not in skipped:
                skipped.append(seq)
            continue
        if command == _M.MAV_CMD_DO_CHANGE_SPEED:
            _speed_change(item, speed, speeds)
            continue
        if command in (_M.MAV_CMD_DO_SET_ROI_LOCATION, _M.MAV_CMD_DO_SET_ROI_NONE, _M.MAV_CMD_DO_SET_ROI):
            mode = _M.MAV_ROI_LOCATION if command == _M.MAV_CMD_DO_SET_ROI_LOCATION else (
                _M.MAV_ROI_NONE if command == _M.MAV_CMD_DO_SET_ROI_NONE else int(item.param1))
            if mode == _M.MAV_ROI_LOCATION:
                roi[0] = item_position(item, origin)
            elif mode == _M.MAV_ROI_NONE:
                roi[0] = None
            else:
                raise ValueError(f"mission item {seq}: DO_SET_ROI mode {mode} not supported (location or none)")
            continue
        if command == _M.MAV_CMD_DO_JUMP:
            target, repeat = float(item.param1), float(item.param2)
            if not (math.isfinite(target) and target == int(target) and int(target) in by_seq):
                raise ValueError(f"mission item {seq}: DO_JUMP target {target:g} is not a mission item")
            if not (math.isfinite(repeat) and repeat == int(repeat) and repeat >= 0):
                raise ValueError(f"mission item {seq}: DO_JUMP repeat count {repeat:g} must be 0 or more "
                                 f"(an endless repeat is not supported)")
            if int(target) >= seq:
                raise ValueError(f"mission item {seq}: DO_JUMP to item {int(target)} jumps forward "
                                 f"(only backward jumps are supported)")
            # jumps still to take; passed at zero, the count starts afresh
            # (a jump nested in an outer repeated block repeats each time)
            left = jumps_left.setdefault(i - 1, int(repeat))
            if left > 0:
                jumps_left[i - 1] = left - 1
                i = by_seq[int(target)]
            else:
                del jumps_left[i - 1]
            continue
        if command not in NAVIGATION:
            raise ValueError(f"mission item {seq}: command {command} not supported")
        step = _navigation_step(item, origin, tuple(speed), roi[0], acceptance_radius, waypoints)
        if (step.p is not None and max_height_above_surface is not None
                and step.p[2] < -max_height_above_surface):
            raise ValueError(f"mission item {seq}: {-step.p[2]:.2f} m above the water surface "
                             f"(altitude is minus the depth: use altitude <= 0)")
        steps.append(step)
        if len(steps) > MAX_STEPS:
            raise ValueError(f"mission longer than {MAX_STEPS} navigation steps once its DO_JUMPs are unrolled")
        if step.kind in ("surface", "return") or math.isinf(step.hold):
            break  # the mission ends here: later items are never flown
    if not steps:
        raise ValueError("mission has no navigation item (waypoint, loiter, takeoff, land, delay or return)")
    return MissionSteps(tuple(steps), tuple(skipped))


def _navigation_step(item, origin: Origin, speed: tuple[float, float, float], roi, acceptance_radius: float,
                     waypoints: dict) -> Step:
    seq, command = int(item.seq), int(item.command)
    p1 = float(item.param1)
    step = Step(seq, "waypoint", None, acceptance_radius, 0.0, speed, roi)
    if command == _M.MAV_CMD_NAV_WAYPOINT:
        radius = float(item.param2)
        return replace(step, p=waypoints[seq], hold=0.0 if math.isnan(p1) else p1,
                       radius=radius if math.isfinite(radius) and radius > 0.0 else acceptance_radius)
    if command in (_M.MAV_CMD_NAV_LOITER_UNLIM, _M.MAV_CMD_NAV_LOITER_TIME):
        hold = math.inf if command == _M.MAV_CMD_NAV_LOITER_UNLIM else p1
        p = _here_if_zero(item, origin)
        return replace(step, kind="hold" if p is None else "waypoint", p=p, hold=hold)
    if command in (_M.MAV_CMD_NAV_DELAY, _M.MAV_CMD_CONDITION_DELAY):
        if p1 < 0:
            raise ValueError(f"mission item {seq}: NAV_DELAY until a time of day is not supported "
                             f"(give the delay in seconds in param1)")
        return replace(step, kind="hold", hold=p1)
    if command == _M.MAV_CMD_NAV_TAKEOFF:
        return replace(step, kind="depth", p=np.array([math.nan, math.nan, _depth_of(item, origin)]))
    if command == _M.MAV_CMD_NAV_LAND:
        return replace(step, kind="surface", p=_here_if_zero(item, origin))
    return replace(step, kind="return")
