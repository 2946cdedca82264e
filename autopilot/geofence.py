"""The geofence's geometry (no I/O): the fence items of a MISSION_TYPE_FENCE
upload read into zones, and where a pose is against them.

Zones (https://mavlink.io/en/services/geofence.html), in the local NED frame
of the origin:

* MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION: ``param1``
  consecutive vertex items (the vertex count, the same on each) form one
  polygon;
* MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION: ``param1`` the radius (m).

As PX4's Geofence::isInsidePolygonOrCircle: a position is inside the fence
when it is inside at least one inclusion zone (or there is none) and inside
no exclusion zone.  The maximum depth (GF_MAX_DEPTH, 0 = off) is a parameter,
as PX4's GF_MAX_VER_DIST; deeper than it is FENCE_BREACH_MINALT (the
vehicle is below the lowest altitude allowed).  Item positions in a global
frame (degE7) go through the origin; MAV_FRAME_LOCAL_NED is metres.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from uuv_core.geodesy import Origin, valid_latitude_e7, valid_longitude_e7
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.mission import GLOBAL_FRAMES, LOCAL_FRAMES, MissionItem

__all__ = ["Circle", "Fence", "FenceError", "Polygon", "check_fence_item", "read_fence"]

_M = mavlink
POLYGON_COMMANDS = {_M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: True,
                    _M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: False}
CIRCLE_COMMANDS = {_M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: True, _M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: False}
#: the largest vertex count of one polygon
MAX_VERTICES = 1000


class FenceError(ValueError):
    """A fence that cannot be flown: ``result`` (MAV_MISSION_RESULT) and the reason."""

    def __init__(self, result: int, reason: str):
        super().__init__(reason)
        self.result = result


@dataclass(frozen=True)
class Polygon:
    """A polygon's vertices (north, east) in metres, in order."""

    vertices: np.ndarray
    inclusion: bool

    def contains(self, north: np.ndarray, east: np.ndarray) -> np.ndarray:
        """Even-odd rule on arrays of points (a point on an edge may go either way)."""
        inside = np.zeros(np.shape(north), dtype=bool)
        vx, vy = self.vertices[:, 0], self.vertices[:, 1]
        jx, jy = np.roll(vx, 1), np.roll(vy, 1)
        for ax, ay, bx, by in zip(vx, vy, jx, jy):
            crosses = (ay > east) != (by > east)
            with np.errstate(divide="ignore", invalid="ignore"):
                at = ax + (east - ay) * (bx - ax) / (by - ay)
            inside ^= crosses & (north < at)
        return inside


@dataclass(frozen=True)
class Circle:
    north: float
    east: float
    radius: float
    inclusion: bool

    def contains(self, north: np.ndarray, east: np.ndarray) -> np.ndarray:
        return np.hypot(np.asarray(north) - self.north, np.asarray(east) - self.east) <= self.radius


@dataclass(frozen=True)
class Fence:
    """The zones of one fence upload (empty: no horizontal fence)."""

    zones: tuple = field(default_factory=tuple)

    def horizontal_breach(self, north, east) -> np.ndarray:
        """True where (north, east) (arrays or scalars) is outside the horizontal fence."""
        north, east = np.asarray(north, dtype=float), np.asarray(east, dtype=float)
        inclusions = [z for z in self.zones if z.inclusion]
        if inclusions:
            inside = np.zeros(north.shape, dtype=bool)
            for zone in inclusions:
                inside |= zone.contains(north, east)
        else:
            inside = np.ones(north.shape, dtype=bool)
        for zone in self.zones:
            if not zone.inclusion:
                inside &= ~zone.contains(north, east)
        return ~inside

    def breach(self, north: float, east: float, depth: float, max_depth: float = 0.0) -> int:
        """FENCE_BREACH of one position: BOUNDARY (horizontal), MINALT (deeper
        than ``max_depth`` > 0), else NONE; a non-finite position breaches."""
        if not (math.isfinite(north) and math.isfinite(east) and math.isfinite(depth)):
            return _M.FENCE_BREACH_BOUNDARY
        if self.zones and bool(self.horizontal_breach(north, east)):
            return _M.FENCE_BREACH_BOUNDARY
        if max_depth > 0.0 and depth > max_depth:
            return _M.FENCE_BREACH_MINALT
        return _M.FENCE_BREACH_NONE

    def first_breach(self, points: np.ndarray, max_depth: float = 0.0) -> int | None:
        """The index of the first row (north, east, down, ...) of ``points``
        outside the fence, or None."""
        points = np.asarray(points, dtype=float)
        bad = ~np.all(np.isfinite(points[:, :3]), axis=1)
        if self.zones:
            bad |= self.horizontal_breach(points[:, 0], points[:, 1])
        if max_depth > 0.0:
            bad |= points[:, 2] > max_depth
        hits = np.flatnonzero(bad)
        return int(hits[0]) if hits.size else None


def check_fence_item(item: MissionItem) -> tuple[int, str] | None:
    """None if ``item`` can be part of a fence, else (MAV_MISSION_RESULT, reason)."""
    where = f"fence item {item.seq}"
    if item.command not in POLYGON_COMMANDS and item.command not in CIRCLE_COMMANDS:
        return _M.MAV_MISSION_UNSUPPORTED, f"{where}: command {item.command} not a fence item"
    if item.frame not in GLOBAL_FRAMES and item.frame not in LOCAL_FRAMES:
        return _M.MAV_MISSION_UNSUPPORTED_FRAME, f"{where}: frame {item.frame} not supported"
    if item.frame in GLOBAL_FRAMES:
        if not valid_latitude_e7(item.x):
            return _M.MAV_MISSION_INVALID_PARAM5_X, f"{where}: latitude {item.x} degE7 invalid"
        if not valid_longitude_e7(item.y):
            return _M.MAV_MISSION_INVALID_PARAM6_Y, f"{where}: longitude {item.y} degE7 invalid"
    elif not (math.isfinite(item.x) and math.isfinite(item.y)):
        return _M.MAV_MISSION_INVALID_PARAM5_X, f"{where}: x/y not finite"
    p1 = item.param1
    if item.command in POLYGON_COMMANDS:
        if not (math.isfinite(p1) and p1 == int(p1) and 3 <= p1 <= MAX_VERTICES):
            return _M.MAV_MISSION_INVALID_PARAM1, f"{where}: vertex count {p1:g} not 3-{MAX_VERTICES}"
    elif not (math.isfinite(p1) and p1 > 0.0):
        return _M.MAV_MISSION_INVALID_PARAM1, f"{where}: radius {p1:g} m not > 0"
    return None


def _north_east(item: MissionItem, origin: Origin) -> tuple[float, float]:
    if item.frame in GLOBAL_FRAMES:
        north, east, _ = origin.to_local(item.x * 1e-7, item.y * 1e-7, origin.altitude)
        return float(north), float(east)
    return float(item.x) * 1e-4, float(item.y) * 1e-4


def read_fence(items, origin: Origin) -> Fence:
    """The fence of a complete upload; :class:`FenceError` if it is bad (each
    item passes :func:`check_fence_item`, a polygon's vertices are
    consecutive and agree on their count)."""
    zones = []
    items = list(items)
    k = 0
    while k < len(items):
        item = items[k]
        problem = check_fence_item(item)
        if problem is not None:
            raise FenceError(*problem)
        if item.command in CIRCLE_COMMANDS:
            north, east = _north_east(item, origin)
            zones.append(Circle(north, east, float(item.param1), CIRCLE_COMMANDS[item.command]))
            k += 1
            continue
        count = int(item.param1)
        run = items[k:k + count]
        if len(run) < count or any(v.command != item.command or v.param1 != item.param1 for v in run):
            # (the spec: every vertex of a polygon gives the polygon's vertex count)
            raise FenceError(_M.MAV_MISSION_INVALID_PARAM1, f"fence item {item.seq}: not {count} vertices")
        vertices = np.array([_north_east(v, origin) for v in run])
        if not np.all(np.isfinite(vertices)):
            raise FenceError(_M.MAV_MISSION_INVALID_PARAM5_X, f"fence item {item.seq}: a vertex is not finite")
        zones.append(Polygon(vertices, POLYGON_COMMANDS[item.command]))
        k += count
    return Fence(tuple(zones))


def trajectory_breach(fence: Fence, trajectory, max_depth: float, step: float = 0.1,
                      max_samples: int = 200_000) -> tuple[float, np.ndarray] | None:
    """The first (mission time, pose) of ``trajectory`` (``duration``,
    ``sample(t).p``) outside the fence, sampled every ``step`` s (coarser
    for a long one), or None."""
    duration = float(trajectory.duration)
    n = max(2, min(max_samples, int(math.ceil(duration / step)) + 1))
    times = np.linspace(0.0, duration, n)
    points = np.array([trajectory.sample(t).p for t in times])
    k = fence.first_breach(points, max_depth)
    return None if k is None else (float(times[k]), points[k])
