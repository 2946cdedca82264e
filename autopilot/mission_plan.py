"""Where a mission's items are: MISSION_ITEM_INT positions -> local NED.

:func:`item_position` decodes one item's position; :func:`waypoint_positions`
those of a mission's waypoints, their degE7 rounding smoothed
(:func:`dequantise_waypoints`).  :mod:`autopilot.mission_items` reads the
mission with them, :mod:`autopilot.mission_trajectory` builds the reference.

Positions
---------
* MAV_FRAME_GLOBAL(_INT): latitude, longitude in degE7, altitude above mean
  sea level -- taken as the datum of ``origin.altitude``, the water surface.
* MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT): altitude relative to home, i.e. to the
  origin's altitude (the surface); depth = -altitude.
* Both go through :meth:`uuv_core.geodesy.Origin.to_local` (WGS84 -> local NED
  tangent plane), the exact inverse of the GLOBAL_POSITION_INT the autopilot
  reports, so a position read from telemetry and sent back as a waypoint is
  the same local point (to the 1.1 cm of degE7).  On the tangent plane "down"
  exceeds the depth below the curved surface by d^2 / 2R: 0.8 mm at 100 m
  from the origin, 8 cm at 1 km.
* MAV_FRAME_LOCAL_NED: x north, y east in metres * 1e4 (the spec's encoding
  of local positions in MISSION_ITEM_INT's integer fields), z down in metres.

Quantisation (``dequantise=True``, the default)
-----------------------------------------------
degE7 latitude/longitude resolve 1.1 cm north and 0.8 cm east here, so a
waypoint read from MISSION_ITEM_INT is off its intended position by up to
half of that, independently from waypoint to waypoint.  The spline through
the waypoints interpolates that noise, and its slope turns it into heading
noise: on the paper's helix sampled every metre, 0.012 rad inside the
mission and 0.023 rad at its end.  Every point of the rounding cell of a
waypoint is an equally valid reading of what the ground station meant, so
the waypoints of global frames are moved *within their cells* (at most half
a quantum per axis) to the smoothest path: least squares of the third
divided differences of the horizontal positions over the 3-D chord length
(the path's jerk), a box-constrained QP solved with OSQP.  The helix then
comes back within 0.006 rad of heading (position within 1 cm either way:
what is left is timing by the arc length of the quantised path).
Waypoints of local frames (resolution 0.1 mm) and both ends of a purely
vertical leg (kept vertical) are not moved.

Problems raise ValueError with a reason naming the mission items (for
MISSION_ACK MAV_MISSION_ERROR plus a STATUSTEXT).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from scipy import sparse

from uuv_core.geodesy import Origin, valid_latitude_e7, valid_longitude_e7
from uuv_core.mavlink.link import mavlink


__all__ = ["waypoint_positions", "item_position", "dequantise_waypoints"]

_M = mavlink
_GLOBAL = {_M.MAV_FRAME_GLOBAL, _M.MAV_FRAME_GLOBAL_INT}
_RELATIVE = {_M.MAV_FRAME_GLOBAL_RELATIVE_ALT, _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
_LOCAL_SCALE = 1e4


def item_position(item, origin: Origin) -> np.ndarray:
    """Local NED [north, east, down] (m) of a MAV_CMD_NAV_WAYPOINT item."""
    where = f"mission item {item.seq}"
    frame = int(item.frame)
    z = float(item.z)
    if not math.isfinite(z):
        raise ValueError(f"{where}: altitude/z is not finite ({z})")
    if frame in _GLOBAL or frame in _RELATIVE:
        x, y = int(item.x), int(item.y)
        if not valid_latitude_e7(x):
            raise ValueError(f"{where}: latitude {x} degE7 out of range")
        if not valid_longitude_e7(y):
            raise ValueError(f"{where}: longitude {y} degE7 out of range")
        altitude = z + origin.altitude if frame in _RELATIVE else z
        return np.array(origin.to_local(x / 1e7, y / 1e7, altitude))
    if frame == _M.MAV_FRAME_LOCAL_NED:
        return np.array([int(item.x) / _LOCAL_SCALE, int(item.y) / _LOCAL_SCALE, z])
    raise ValueError(f"{where}: waypoint frame {frame} not supported")


def _quantum_jacobian(item, origin: Origin, p: np.ndarray) -> np.ndarray:
    """d[north, east] / d[lat, lon] (m per degE7 unit) at a global waypoint."""
    altitude = float(item.z) + origin.altitude if int(item.frame) in _RELATIVE else float(item.z)
    lat, lon = int(item.x) / 1e7, int(item.y) / 1e7
    step = -1e-7 if lat > 0 else 1e-7  # towards the equator: never past a pole
    d_lat = (np.array(origin.to_local(lat + step, lon, altitude)) - p) * (1e-7 / step)
    d_lon = np.array(origin.to_local(lat, lon + 1e-7, altitude)) - p
    return np.stack([d_lat[:2], d_lon[:2]], axis=1)


def _third_differences(P: np.ndarray) -> sparse.csr_matrix:
    """Rows 6 h^3 f[s_i..s_i+3]: third divided differences over the 3-D chord
    length s, scaled so that uniform spacing gives the plain third difference."""
    n = len(P)
    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))))
    S = np.lib.stride_tricks.sliding_window_view(s, 4)  # (n-3, 4)
    gaps = S[:, :, None] - S[:, None, :]
    gaps[:, np.arange(4), np.arange(4)] = 1.0
    weights = 6.0 * ((S[:, 3] - S[:, 0]) / 3.0)[:, None] ** 3 / np.prod(gaps, axis=2)
    rows = np.repeat(np.arange(n - 3), 4)
    cols = (np.arange(n - 3)[:, None] + np.arange(4)).ravel()
    return sparse.csr_matrix((weights.ravel(), (rows, cols)), shape=(n - 3, n))


def dequantise_waypoints(P: np.ndarray, jacobians: np.ndarray, free: np.ndarray,
                         half_quantum: float = 0.5) -> np.ndarray:
    """The smoothest waypoints within the rounding cells (module docstring).

    ``P`` (n, 3) local NED waypoints as decoded; ``jacobians`` (n, 2, 2) metres
    [north, east] per quantum of [lat, lon]; ``free`` (n,) which waypoints may
    move.  Each free waypoint moves by at most ``half_quantum`` quanta per
    axis; on a solver failure the waypoints come back unchanged.
    """
    import osqp

    P = np.asarray(P, dtype=float)
    n = len(P)
    free = np.asarray(free, dtype=bool)
    if n < 4 or not free.any():
        return P.copy()
    D = _third_differences(P)
    J = np.asarray(jacobians, dtype=float)
    # horizontal displacement = J @ [du, dv], variables x = [du (n), dv (n)]
    Jn = sparse.hstack([sparse.diags(J[:, 0, 0]), sparse.diags(J[:, 0, 1])])
    Je = sparse.hstack([sparse.diags(J[:, 1, 0]), sparse.diags(J[:, 1, 1])])
    A = sparse.vstack([D @ Jn, D @ Je]).tocsc()
    b = -np.concatenate([D @ P[:, 0], D @ P[:, 1]])
    H = (A.T @ A).tocsc()
    bound = np.where(np.concatenate([free, free]), half_quantum, 0.0)
    solver = osqp.OSQP()
    solver.setup(P=sparse.triu(H, format="csc"), q=-(A.T @ b), A=sparse.identity(2 * n, format="csc"),
                 l=-bound, u=bound, verbose=False, eps_abs=1e-7, eps_rel=1e-7, max_iter=50000,
                 polishing=False)
    result = solver.solve(raise_error=False)
    x = result.x
    if x is None or not np.all(np.isfinite(x)) or result.info.status_val not in (
            osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE):
        return P.copy()
    x = np.clip(x, -bound, bound)
    out = P.copy()
    out[:, 0] += Jn @ x
    out[:, 1] += Je @ x
    return out


def waypoint_positions(items: Sequence, origin: Origin, dequantise: bool = True) -> dict[int, np.ndarray]:
    """Local NED [north, east, down] of each NAV_WAYPOINT, by seq, in item
    order; with ``dequantise`` the global waypoints moved within their
    rounding cells to the smoothest path (module docstring)."""
    waypoints = [item for item in items if int(item.command) == _M.MAV_CMD_NAV_WAYPOINT]
    P = np.array([item_position(item, origin) for item in waypoints]).reshape(-1, 3)
    # a repeated waypoint (reached at once) takes no part: it stays its twin
    twin = np.concatenate(([False], np.linalg.norm(np.diff(P, axis=0), axis=1) < 1e-3))
    if dequantise and np.count_nonzero(~twin) >= 4:
        kept = [item for item, t in zip(waypoints, twin) if not t]
        Q = P[~twin]
        free = np.array([int(item.frame) in _GLOBAL | _RELATIVE for item in kept])
        level = np.hypot(*np.diff(Q[:, :2], axis=0).T) < 0.05  # same lat/lon: a vertical leg, keep it so
        free[:-1] &= ~level
        free[1:] &= ~level
        J = np.array([_quantum_jacobian(item, origin, q) if f else np.zeros((2, 2))
                      for item, q, f in zip(kept, Q, free)])
        P[~twin] = dequantise_waypoints(Q, J, free)
        for k in np.flatnonzero(twin):
            P[k] = P[k - 1]
    return {int(item.seq): p for item, p in zip(waypoints, P)}
