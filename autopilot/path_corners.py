"""Corners of a waypoint path as circular arcs held within the acceptance radius.

A cubic spline through the waypoints of a survey (long legs, sharp turns)
bulges off its legs: between a 20 m leg and a 5 m one at a right angle it
leaves the legs by metres.  A survey is meant to be flown along its legs, so
the path turns the way Fossen builds paths from *straight lines and circular
arcs* (Handbook, 2011, sec. 10.3.1): at a corner that a spline would not
follow closely, the two legs are joined by the arc of radius rho tangent to
both.  For a horizontal turn by alpha the arc starts and ends

    T = rho tan(alpha / 2)                                           (10.65)

from the corner along the legs, and passes the corner at

    d = rho (1 / cos(alpha / 2) - 1)

rho is the largest radius that keeps d within :data:`RADIUS_SHARE` of the
waypoint's acceptance radius (so that a vehicle tracking the arc to a few
centimetres is inside the radius at the corner, with room for its error) and
T within :data:`LEG_SHARE` of each adjacent leg (arcs of neighbouring corners
never overlap).  Depth is linear along each leg and along the arc.

The arc is handed to :class:`autopilot.guidance.WaypointTrajectory` as
points on the circle, joined to the legs (``joins``) so that the legs stay
straight lines: the path is G1 (heading continuous) and its curvature steps
between 0 and 1 / rho at the arc's ends, as every lines-and-arcs path does.
The turn is bounded by its speed (:mod:`autopilot.mission_trajectory`): the
arc is flown at most at ARC_YAW_RATE rho, so that r = U / rho stays within
ARC_YAW_RATE, and the legs ramp down to that speed before it and back up
after it at a bounded acceleration.

Corners the spline follows closely stay spline knots: a smoothly sampled
curve (the paper's helix every metre) turns a little at every waypoint, and
there the spline is exact to millimetres.  The spline's bulge at a corner
between legs of length L turning by alpha is about L alpha / 8 (the chord
sagitta of the curve it fits); corners with a larger bulge than
:data:`SPLINE_TOLERANCE` become arcs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["RoundedPath", "round_corners", "SPLINE_TOLERANCE", "RADIUS_SHARE", "LEG_SHARE", "ARC_STEP"]

#: largest spline bulge (m) at a corner kept as a spline knot
SPLINE_TOLERANCE = 0.05
#: the arc passes the corner within this share of its acceptance radius
RADIUS_SHARE = 0.5
#: the arc's tangent length is at most this share of each adjacent leg
LEG_SHARE = 0.45
#: angle (rad) between the points that carry an arc to the spline
ARC_STEP = 0.15
#: a turn sharper than this (rad) reverses the path: a cusp, no arc
_CUSP = math.radians(170.0)
#: legs shorter than this horizontally (m) do not take part in arcs
_MIN_LEG = 0.25


@dataclass(frozen=True)
class RoundedPath:
    """Waypoints with their corners as arcs.

    ``points`` (M, 3) the path's points; ``joins`` the indices into
    ``points`` where runs meet (arc ends); ``index_of`` (N,) for each input
    waypoint the index of the point that stands for it (the waypoint itself,
    or its arc's midpoint); ``corner_offset`` (N,) how far (m) the path
    passes from each waypoint; ``arc_radius`` (M - 1,) the radius of the arc
    each leg between points belongs to (NaN: a straight leg or a spline).
    """

    points: np.ndarray
    joins: tuple[int, ...]
    index_of: np.ndarray
    corner_offset: np.ndarray
    arc_radius: np.ndarray


def _arc(P: np.ndarray, i: int, radius: float,
         tangents: tuple[float, float]) -> tuple[np.ndarray, float, float] | None:
    """Points of the arc replacing corner i (odd count, the midpoint in the
    middle), its distance from the corner and its radius; None to keep the corner."""
    a, b = P[i] - P[i - 1], P[i + 1] - P[i]
    la, lb = math.hypot(a[0], a[1]), math.hypot(b[0], b[1])
    if la < _MIN_LEG or lb < _MIN_LEG:
        return None
    ua, ub = a[:2] / la, b[:2] / lb
    cross = ua[0] * ub[1] - ua[1] * ub[0]
    alpha = abs(math.atan2(cross, float(ua @ ub)))
    if alpha > _CUSP or min(la, lb) * alpha / 8.0 <= SPLINE_TOLERANCE:
        return None
    half = 0.5 * alpha
    rho = min(RADIUS_SHARE * radius / (1.0 / math.cos(half) - 1.0),
              min(tangents[0], tangents[1]) / math.tan(half))
    T = rho * math.tan(half)
    start = P[i] - T * np.append(ua, a[2] / la)  # on the legs, depth linear along them
    end = P[i] + T * np.append(ub, b[2] / lb)
    side = 1.0 if cross > 0 else -1.0  # turning right (clockwise seen from above, NED) or left
    centre = start[:2] + rho * side * np.array([-ua[1], ua[0]])
    n = 2 * max(1, math.ceil(alpha / ARC_STEP / 2.0))
    theta0 = math.atan2(start[1] - centre[1], start[0] - centre[0])
    theta = theta0 + side * alpha * np.linspace(0.0, 1.0, n + 1)
    pts = np.column_stack([centre[0] + rho * np.cos(theta), centre[1] + rho * np.sin(theta),
                           np.linspace(start[2], end[2], n + 1)])
    pts[0], pts[-1] = start, end
    return pts, rho * (1.0 / math.cos(half) - 1.0), rho


def round_corners(P, radii) -> RoundedPath:
    """The path through waypoints ``P`` (N, 3) with its sharp corners as
    arcs within ``radii`` (N,) (module docstring)."""
    P = np.asarray(P, dtype=float)
    radii = np.broadcast_to(np.asarray(radii, dtype=float), (len(P),))
    n = len(P)
    horizontal = np.hypot(*np.diff(P[:, :2], axis=0).T) if n > 1 else np.zeros(0)
    points: list[np.ndarray] = [P[0]]
    joins: list[int] = []
    index_of = np.zeros(n, dtype=int)
    offset = np.zeros(n)
    arcs: dict[int, float] = {}  # first point index of an arc -> its radius
    for i in range(1, n):
        arc = None
        if i < n - 1:
            arc = _arc(P, i, float(radii[i]), (LEG_SHARE * horizontal[i - 1], LEG_SHARE * horizontal[i]))
        if arc is None:
            index_of[i] = len(points)
            points.append(P[i])
            continue
        pts, offset[i], rho = arc
        joins.append(len(points))
        arcs[len(points)] = rho
        index_of[i] = len(points) + len(pts) // 2
        points.extend(pts)
        joins.append(len(points) - 1)
    arc_radius = np.full(len(points) - 1, np.nan)
    for j0, rho in arcs.items():
        end = joins[joins.index(j0) + 1]
        arc_radius[j0:end] = rho
    return RoundedPath(np.array(points), tuple(joins), index_of, offset, arc_radius)
