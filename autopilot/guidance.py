"""Waypoint guidance: a smooth, time-parameterised reference through waypoints.

A mission (docs/architecture.md) is an ordinary list of waypoints plus
MAV_CMD_DO_CHANGE_SPEED items.  :class:`WaypointTrajectory` turns it into a
:class:`~autopilot.reference.Trajectory` for trajectory tracking, as in the
paper: the reference starts at the first waypoint when the mission starts and
moves along a C2 path through every waypoint with the commanded speed.

Speed semantics (docs/architecture.md)
-------------------------------------
* The commanded speed is the *ground speed*: the speed along the horizontal
  projection of the path (MAV_CMD_DO_CHANGE_SPEED, speed type 1).  Depth
  follows the path geometry, so on a helix of radius R climbing c metres per
  radian-of-arc the reference has u_d = speed and w_d = speed * dz/ds.
* Purely vertical legs (horizontal length below ``vertical_tol``) are flown
  as straight lines at the vertical speed (speed types 2/3: climb/descent),
  heading held.
* A speed change at waypoint k applies to the legs k -> k+1 and later.

Construction
------------
Consecutive non-vertical legs form a *run*.  Each run is an interpolating
cubic spline X(sigma) = [x, y, z](sigma) (scipy ``CubicSpline``: C2, the
minimum-bending interpolant) with 3-D chord-length knots sigma_i.  Its ends
are not-a-knot (exact to O(h^4) on a smoothly sampled curve such as the
helix) unless the path turns by more than 45 degrees at the waypoint next to
an end, where not-a-knot would loop and that end is free (natural).

Chord length is not arc length, so timing by sigma would lag (by 1 % on
the helix sampled every 5 s: 1 m behind after 100 s).  Instead each run is
reparameterised by its true horizontal arc length q: X is sampled at nodes
sigma_j (the knots plus subdivisions), q_j is integrated by Gauss-Legendre
quadrature of |dX_h/dsigma|, and Y(q_j) = X(sigma_j) is interpolated again
by a C2 cubic spline in q, clamped with the exact unit tangents at the run
ends.  Pieces are subdivided where needed until, at the quarter points of
every piece, |Y - X| <= 1 mm, |dY_h/dq| = 1 to 1e-4 and the heading turns
less than 0.5 rad per piece.  The reference is

    p(t) = Y(q(t)),   q(t) = q_k + U_k (t - t_k)  on leg k,

C2 within a run and through every waypoint (the knots are nodes), with
horizontal speed U_k.  Heading psi = atan2(dy/dt, dx/dt), unwrapped over
the whole mission (per-piece reference headings); r = horizontal curvature
* U_k; v_dot analytic from the derivatives of Y up to the third.

Between runs the reference has a corner (velocity and heading step): at
vertical legs, at waypoints where the spline would have a cusp (the path
reverses: out and back, hairpins) and, optionally, at turns sharper than
``corner_angle``.  A speed change steps u_d at its waypoint.  An
interpolating spline overshoots sharp corners between legs of very
different length (a lawnmower with 50 m lanes 10 m apart bulges about 4 m
on inner lanes, 9 m on the first and last); ``corner_angle`` trades that
for heading steps.

References
----------
T. I. Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*,
Wiley 2011, ch. 10 (path generation by cubic spline interpolation, path
parameterisation and speed assignment).
"""
from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.interpolate import CubicSpline, PPoly

from uuv_core.mavlink.mission import MAX_SPEED

from .reference import Reference, body_velocity

__all__ = ["WaypointTrajectory", "MIN_LEG_LENGTH", "VERTICAL_TOL", "MAX_SPEED", "MAX_COORD"]

#: Consecutive waypoints closer than this (m, 3-D) are duplicates (zero-length
#: leg).  MISSION_ITEM_INT's latitude/longitude resolution is about 1.1 cm.
MIN_LEG_LENGTH = 1e-3
#: A leg whose horizontal length is below this (m) is purely vertical.
VERTICAL_TOL = 1e-3
#: Waypoints must lie within this distance (m) of the local origin per axis.
MAX_COORD = 1e7

_GAUSS3_X, _GAUSS3_W = np.polynomial.legendre.leggauss(3)
#: At a run end, not-a-knot (exact to O(h^4) on a smooth path such as the
#: helix) unless the path turns by more than this at the waypoint next to
#: that end: there not-a-knot doubles the end curvature and loops, so the
#: end is free ("natural", zero curvature).
_END_TURN = math.radians(45.0)
#: A knot interval whose parameter speed |dX_h/dsigma| drops below this
#: fraction of its mean is (near) a cusp: the run is split at a waypoint.
_MIN_PARAM_SPEED = 0.25
#: The arc-length re-interpolation Y(q) is refined until, at the quarter
#: points of every piece, its horizontal speed is 1 to _SPEED_RTOL, it stays
#: within _POS_TOL (m) of the spline X, and the heading turns at most
#: _MAX_PIECE_TURN (rad) within the piece (so sample() can unwrap atan2
#: against the heading stored for the piece start).
_SPEED_RTOL = 1e-4
_POS_TOL = 1e-3
_CHECK_X = np.linspace(-1.0, 1.0, 17)  # cusp check points per knot interval (of [-1, 1])
_MAX_PIECE_TURN = 0.5
_TARGET_PIECE_TURN = 0.25
_MIN_SUB = 2
_MAX_REFINE = 10


@dataclass
class _Run:
    """One fitted run of non-vertical legs (internal): the path Y(q) as a
    function of its horizontal arc length q (from 0)."""

    j0: int  # first waypoint index
    j1: int  # last waypoint index
    c: np.ndarray  # Y(q) cubic coefficients (4, n_pieces, 3)
    breaks: np.ndarray  # q at the piece breaks (n_pieces + 1)
    psi: np.ndarray  # unwrapped heading at the piece breaks (run-local branch)
    knot_index: np.ndarray  # break index of each waypoint j0..j1


def _check_speed(name: str, value) -> float:
    try:
        speed = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not (math.isfinite(speed) and 0.0 < speed <= MAX_SPEED):
        raise ValueError(f"{name} must be finite and in (0, {MAX_SPEED:g}] m/s, got {value!r}")
    return speed


def _leg_speeds(name: str, base: float, changes, n_wp: int) -> np.ndarray:
    """Per-leg speeds from a base speed and (waypoint_index, speed) changes."""
    per_wp: dict[int, float] = {}
    try:
        items = list(changes)
    except TypeError:
        raise ValueError(f"{name} must be a sequence of (waypoint_index, speed) pairs") from None
    for item in items:
        try:
            index, speed = item
        except (TypeError, ValueError):
            raise ValueError(f"{name}: each entry must be a (waypoint_index, speed) pair, got {item!r}") from None
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
            raise ValueError(f"{name}: waypoint index must be an integer, got {index!r}")
        if not 0 <= index < n_wp:
            raise ValueError(f"{name}: waypoint index {index} out of range 0..{n_wp - 1}")
        per_wp[int(index)] = _check_speed(f"{name}[{index}] speed", speed)  # later entries win
    speeds = np.empty(n_wp - 1)
    current = base
    for k in range(n_wp - 1):
        current = per_wp.get(k, current)
        speeds[k] = current
    return speeds


def _turn_angles(P: np.ndarray) -> np.ndarray:
    """Horizontal turn angle (rad, 0..pi) at each interior waypoint of P."""
    d = np.diff(P[:, :2], axis=0)
    cross = d[:-1, 0] * d[1:, 1] - d[:-1, 1] * d[1:, 0]
    dot = np.einsum("ij,ij->i", d[:-1], d[1:])
    return np.abs(np.arctan2(cross, dot))


def _straight_run(P: np.ndarray, j0: int) -> _Run:
    """A single non-vertical leg: a straight line."""
    a, b = P[j0], P[j0 + 1]
    length = math.hypot(b[0] - a[0], b[1] - a[1])
    d = (b - a) / length
    c = np.zeros((4, 1, 3))
    c[2, 0], c[3, 0] = d, a
    psi = math.atan2(d[1], d[0])
    return _Run(j0, j0 + 1, c, np.array([0.0, length]), np.array([psi, psi]), np.array([0, 1]))


def _fit_run(P: np.ndarray, j0: int, j1: int) -> _Run | list[int]:
    """Fit the run of waypoints P[j0..j1] (all legs non-vertical).

    Returns the fitted run, or the local indices of the interior waypoints
    where it has to be split because its spline would have a cusp there.
    """
    if j1 - j0 == 1:
        return _straight_run(P, j0)
    Q = P[j0:j1 + 1]
    n_int = len(Q) - 1
    # 1. the path: C2 cubic spline X(sigma) through the waypoints, chord-length knots
    knots = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(Q, axis=0), axis=1))))
    turns = _turn_angles(Q)
    bc = tuple("not-a-knot" if turn <= _END_TURN else "natural" for turn in (turns[0], turns[-1]))
    spline = CubicSpline(knots, Q, axis=0, bc_type=bc)
    d1 = spline.derivative(1)
    widths = np.diff(knots)

    # 2. near-cusps (parameter speed collapsing somewhere) split the run
    pre = (knots[:-1] + 0.5 * widths)[:, None] + 0.5 * widths[:, None] * _CHECK_X
    dp = d1(pre.ravel()).reshape(n_int, -1, 3)
    hp = np.hypot(dp[..., 0], dp[..., 1])
    bad = ~(hp.min(axis=1) >= _MIN_PARAM_SPEED * hp.mean(axis=1))
    if np.any(bad):
        return _split_points(bad, turns)

    # 3. reparameterise by horizontal arc length q: sample X at nodes sigma_j,
    #    integrate q_j by quadrature, interpolate Y(q_j) = X(sigma_j) by a C2
    #    cubic spline clamped with the exact unit tangents; refine the pieces
    #    until Y matches X and |dY_h/dq| = 1 at check points inside each piece
    turn = np.sum(np.abs(np.diff(np.unwrap(np.arctan2(dp[..., 1], dp[..., 0]), axis=1), axis=1)), axis=1)
    nodes = _subdivide(knots, np.clip(np.ceil(turn / _TARGET_PIECE_TURN), _MIN_SUB, 64).astype(int))
    for _ in range(_MAX_REFINE):
        a, b = nodes[:-1], nodes[1:]
        n_pc = len(a)
        # arc length of each quarter of each piece (3-point Gauss-Legendre)
        quarter = 0.25 * (b - a)
        starts = a[:, None] + quarter[:, None] * np.arange(4.0)
        pts = (starts + 0.5 * quarter[:, None])[..., None] + (0.5 * quarter)[:, None, None] * _GAUSS3_X
        d = d1(pts.ravel()).reshape(pts.shape + (3,))
        q_cum = np.cumsum((0.5 * quarter)[:, None] * (np.hypot(d[..., 0], d[..., 1]) @ _GAUSS3_W), axis=1)
        q = np.concatenate(([0.0], np.cumsum(q_cum[:, -1])))
        if not (np.all(np.isfinite(q)) and np.all(np.diff(q) > 0.0)):
            refine = ~(np.diff(q) > 0.0)  # pieces too short to resolve
            break
        tangent = d1(nodes[[0, -1]])
        tangent /= np.hypot(tangent[:, 0], tangent[:, 1])[:, None]
        Y = CubicSpline(q, spline(nodes), axis=0, bc_type=((1, tangent[0]), (1, tangent[1])))
        # check at the quarter points of each piece: Y against X, |dY_h/dq| = 1
        q_chk = np.concatenate(((q[:-1, None] + np.concatenate((np.zeros((n_pc, 1)), q_cum[:, :3]), axis=1)).ravel(),
                                q[-1:]))  # [q_j, three quarter points] per piece, then q_end
        chk = np.arange(len(q_chk) - 1) % 4 != 0
        pos_err = np.linalg.norm(Y(q_chk[:-1][chk]) - spline(starts[:, 1:].ravel()), axis=1)
        dy = Y(q_chk, 1)
        spd_err = np.abs(np.hypot(dy[:-1, 0], dy[:-1, 1]) - 1.0)
        # heading turn within each piece (sample() unwraps atan2 against its start)
        psi = np.unwrap(np.arctan2(dy[:, 1], dy[:, 0]))
        seq = np.concatenate((psi[:-1].reshape(n_pc, 4), psi[4::4, None]), axis=1)
        piece_turn = np.max(np.abs(seq - seq[:, :1]), axis=1)
        factor = np.nanmax(np.stack((
            (pos_err.reshape(n_pc, 3).max(axis=1) / _POS_TOL) ** 0.25,
            np.cbrt(spd_err.reshape(n_pc, 4).max(axis=1) / _SPEED_RTOL),
            piece_turn / _MAX_PIECE_TURN)), axis=0)
        refine = ~(factor <= 1.0)
        if not np.any(refine):
            return _Run(j0, j1, Y.c, q, psi[::4], np.searchsorted(nodes, knots))
        parts = np.clip(np.ceil(1.5 * np.nan_to_num(factor, nan=64.0, posinf=64.0)), 2, 64)
        nodes = _subdivide(nodes, np.where(refine, parts, 1).astype(int))
    # the reparameterisation did not resolve (pathological interval): split there
    owner = np.searchsorted(knots, a, side="right") - 1
    bad = np.bincount(owner, weights=refine, minlength=n_int) > 0
    return _split_points(bad, turns)


def _split_points(bad: np.ndarray, turns: np.ndarray) -> list[int]:
    """Interior waypoints (local indices) at which to split a run so that its
    bad knot intervals lose their spline coupling: for each bad interval the
    end waypoint with the sharper turn."""
    n_int = len(bad)
    split = set()
    for i in np.flatnonzero(bad):
        cands = [c for c in (i, i + 1) if 0 < c < n_int]
        split.add(max(cands, key=lambda c: turns[c - 1]))
    return sorted(split)


def _subdivide(breaks: np.ndarray, parts: np.ndarray) -> np.ndarray:
    """Split interval i of ``breaks`` into ``parts[i]`` equal pieces."""
    idx = np.repeat(np.arange(len(parts)), parts)
    start = np.cumsum(parts) - parts
    k = np.arange(len(idx)) - start[idx]
    width = np.diff(breaks)
    out = breaks[idx] + width[idx] * (k / parts[idx])
    out[start] = breaks[:-1]  # keep the existing breaks exactly
    return np.append(out, breaks[-1])


def _stacked(c: np.ndarray, breaks: np.ndarray) -> PPoly:
    """One PPoly giving [f, f', f'', f'''] (stacked on the last axis) of a
    piecewise cubic, so sample() needs a single evaluation per function."""
    base = PPoly(c, breaks, extrapolate=True)
    parts = [c]
    for nu in (1, 2, 3):
        dc = base.derivative(nu).c
        parts.append(np.concatenate((np.zeros((nu,) + dc.shape[1:]), dc), axis=0))
    return PPoly(np.concatenate(parts, axis=-1), breaks, extrapolate=True)


@dataclass(frozen=True)
class _Ramp:
    """Along-path motion over a leg of length ``length``: from speed
    ``u_in`` to ``cruise`` at ``accel``, cruise, down (or up) to ``u_out``
    at the end; a triangle whose peak is below ``cruise`` when the leg is
    too short, a single ramp when it cannot even join the two speeds."""

    length: float
    u_in: float
    cruise: float
    u_out: float
    accel: float

    def __post_init__(self):
        a, L = self.accel, self.length
        if not (math.isfinite(a) and a > 0.0):
            raise ValueError(f"acceleration must be finite and > 0 m/s^2, got {a!r}")
        u_in, u_out = self.u_in, self.u_out
        if not (math.isfinite(u_in) and 0.0 <= u_in <= MAX_SPEED and math.isfinite(u_out) and 0.0 <= u_out <= MAX_SPEED
):
            raise ValueError(f"ramp speeds must be in [0, {MAX_SPEED:g}] m/s: {u_in!r}, {u_out!r}")
        peak = min(self.cruise, math.sqrt(max(0.0, a * L + 0.5 * (u_in * u_in + u_out * u_out))))
        if peak < max(u_in, u_out):  # one ramp over the whole leg
            a1 = (u_out * u_out - u_in * u_in) / (2.0 * L)
            t = 2.0 * L / (u_in + u_out)
            phases = (t, t, t, a1, 0.0)
            peak = u_out
        else:
            t1 = (peak - u_in) / a
            d1 = (peak * peak - u_in * u_in) / (2.0 * a)
            d3 = (peak * peak - u_out * u_out) / (2.0 * a)
            t2 = t1 + max(0.0, L - d1 - d3) / peak
            phases = (t1, t2, t2 + (peak - u_out) / a, a, -a)
        object.__setattr__(self, "_phases", phases)
        object.__setattr__(self, "_peak", peak)

    @property
    def duration(self) -> float:
        return self._phases[2]

    def at(self, dt: float) -> tuple[float, float, float]:
        """(distance along the leg, speed, acceleration) ``dt`` after its start."""
        t1, t2, t3, a1, a3 = self._phases
        if dt < t1:
            return self.u_in * dt + 0.5 * a1 * dt * dt, self.u_in + a1 * dt, a1
        d1 = self.u_in * t1 + 0.5 * a1 * t1 * t1
        top = self.u_in + a1 * t1
        if dt < t2:
            return d1 + top * (dt - t1), top, 0.0
        s = min(dt, t3) - t2
        return d1 + top * (t2 - t1) + top * s + 0.5 * a3 * s * s, top + a3 * s, a3


class _CubicTable:
    """A cubic PPoly evaluated on Python floats: ``self(q)`` is
    ``list(ppoly(q))`` (the same sums in the same order as scipy's, so the
    same numbers), without scipy's per-call overhead for one point."""

    def __init__(self, ppoly: PPoly):
        c = np.asarray(ppoly.c, dtype=float)
        if c.shape[0] != 4 or c.ndim != 3:
            raise ValueError(f"a cubic PPoly with vector values is needed, got coefficients {c.shape}")
        #: per piece, per output: (c3, c2, c1, c0) of c3 + c2 s + c1 s^2 + c0 s^3
        self._pieces = [list(zip(c[3, i].tolist(), c[2, i].tolist(), c[1, i].tolist(), c[0, i].tolist()))
                        for i in range(c.shape[1])]
        self._breaks = np.asarray(ppoly.x, dtype=float).tolist()
        self._last = len(self._pieces) - 1

    def __call__(self, q: float) -> list[float]:
        # the piece [x_i, x_i+1) holding q, the end pieces extrapolated
        i = min(max(bisect_right(self._breaks, q) - 1, 0), self._last)
        s = q - self._breaks[i]
        s2 = s * s
        s3 = s2 * s
        return [a + b * s + c * s2 + d * s3 for a, b, c, d in self._pieces[i]]


class WaypointTrajectory:
    """Smooth time-parameterised reference through waypoints (a Trajectory).

    The reference starts at ``waypoints[0]`` at t = 0 (mission start) and
    reaches ``waypoints[-1]`` at t = ``duration``; ``sample(t)`` clamps t to
    [0, duration] and holds the last waypoint with zero velocity after the
    end.  Speeds follow docs/architecture.md (see the module docstring):
    ``horizontal_speed`` is the ground speed along the path's horizontal
    projection, depth follows the path geometry, and ``vertical_speed`` is
    used only on purely vertical legs.

    Parameters
    ----------
    waypoints : array_like, shape (N, 3)
        Local NED positions [x north, y east, z down] (m), N >= 2.
    horizontal_speed : float
        Ground speed (m/s) from the first waypoint on.
    vertical_speed : float
        Speed (m/s) on purely vertical legs.
    speed_changes : sequence of (int, float)
        (waypoint_index, horizontal_speed): from that waypoint on, the legs
        use the new speed (MAV_CMD_DO_CHANGE_SPEED, speed type 1, placed
        after waypoint ``waypoint_index``).  Later entries for the same
        index win.
    vertical_speed_changes : sequence of (int, float)
        The same for ``vertical_speed`` (speed types 2/3).
    initial_heading : float
        Heading (rad) used to choose the 2*pi branch of the unwrapped
        heading (the start heading is the one nearest it), and the heading
        held if the mission has no horizontal motion at all.  Pass the
        vehicle's heading to avoid a 2*pi wind-up.
    vertical_tol : float
        Legs with horizontal length below this (m) are vertical.
    joins : sequence of int
        Interior waypoint indices where the path is split into separately
        fitted runs that meet there with a common tangent (the ends of a
        corner's circular arc, :mod:`autopilot.path_corners`): the spline's
        coupling stops at a join, so straight legs stay straight.
    ramps : sequence of (float, float), optional
        Per leg, the speeds (m/s) at which a horizontal leg starts and ends:
        the speed ramps from the first to the leg's speed at
        ``acceleration``, and from it to the second before the leg's end
        (a trapezoid; a triangle on a short leg).  None: every leg flown at
        its speed throughout, with a speed step between legs.
    acceleration : float
        Along-path acceleration (m/s^2) of the ramps.
    corner_angle : float or None
        If given (rad), the path has a corner (no smoothing, heading step)
        at every waypoint where it turns by more than this; legs between
        corners are then straight when nothing else joins them.  None
        (default): C2 through all waypoints except where unavoidable.

    Attributes
    ----------
    duration : float
        Mission time (s).
    waypoints : ndarray (N, 3)
        The waypoints (read-only copy).
    waypoint_times : ndarray (N,)
        Time (s) at which the reference reaches each waypoint.
    leg_speeds : ndarray (N-1,)
        Horizontal speed (m/s) on each leg (vertical legs: the vertical speed).
    vertical_legs : ndarray of bool (N-1,)
        Which legs are purely vertical.
    leg_lengths : ndarray (N-1,)
        Path length (m) of each leg: horizontal arc length, or the 3-D
        length of a vertical leg.

    Raises
    ------
    ValueError
        Fewer than two waypoints, non-finite or absurd coordinates,
        consecutive duplicate waypoints, non-positive/non-finite speeds, or
        a mission whose timing cannot be represented.
    """

    def __init__(self, waypoints, horizontal_speed: float, vertical_speed: float = 0.5, *,
                 speed_changes: Sequence[tuple[int, float]] = (),
                 vertical_speed_changes: Sequence[tuple[int, float]] = (),
                 initial_heading: float = 0.0, vertical_tol: float = VERTICAL_TOL,
                 corner_angle: float | None = None, joins: Sequence[int] = (),
                 ramps: Sequence[tuple[float, float]] | None = None, acceleration: float = 0.1):
        try:
            P = np.array(waypoints, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"waypoints must be an (N, 3) array of numbers: {exc}") from None
        if P.size == 0:
            P = P.reshape(0, 3)
        if P.ndim != 2 or P.shape[1] != 3:
            raise ValueError(f"waypoints must have shape (N, 3), got {P.shape}")
        n_wp = len(P)
        if n_wp < 2:
            raise ValueError(f"need at least 2 waypoints, got {n_wp}")
        finite = np.all(np.isfinite(P), axis=1)
        if not np.all(finite):
            i = int(np.argmin(finite))
            raise ValueError(f"waypoint {i} is not finite: {P[i].tolist()}")
        big = np.any(np.abs(P) > MAX_COORD, axis=1)
        if np.any(big):
            i = int(np.argmax(big))
            raise ValueError(f"waypoint {i} is more than {MAX_COORD:g} m from the origin: {P[i].tolist()}")
        U0 = _check_speed("horizontal_speed", horizontal_speed)
        W0 = _check_speed("vertical_speed", vertical_speed)
        psi_init = float(initial_heading)
        if not math.isfinite(psi_init):
            raise ValueError(f"initial_heading must be finite, got {initial_heading!r}")
        vertical_tol = float(vertical_tol)
        if not (math.isfinite(vertical_tol) and vertical_tol >= 0.0):
            raise ValueError(f"vertical_tol must be finite and >= 0, got {vertical_tol!r}")
        if corner_angle is not None:
            corner_angle = float(corner_angle)
            if not (math.isfinite(corner_angle) and corner_angle >= 0.0):
                raise ValueError(f"corner_angle must be finite and >= 0 rad, got {corner_angle!r}")
        U = _leg_speeds("speed_changes", U0, speed_changes, n_wp)
        W = _leg_speeds("vertical_speed_changes", W0, vertical_speed_changes, n_wp)

        delta = np.diff(P, axis=0)
        length3 = np.linalg.norm(delta, axis=1)
        short = length3 < MIN_LEG_LENGTH
        if np.any(short):
            k = int(np.argmax(short))
            raise ValueError(f"waypoints {k} and {k + 1} coincide (leg length {length3[k]:.3g} m "
                             f"< {MIN_LEG_LENGTH:g} m): remove the duplicate")
        vertical = np.hypot(delta[:, 0], delta[:, 1]) < vertical_tol

        joins = [int(j) for j in joins]
        if any(not 0 < j < n_wp - 1 for j in joins):
            raise ValueError(f"joins must be interior waypoint indices 1..{n_wp - 2}, got {joins}")
        runs = self._fit_runs(P, vertical, corner_angle, joins)

        # --- assemble the runs on one global arc-length axis q ---
        n_leg = n_wp - 1
        leg_q0 = np.zeros(n_leg)  # q at the start of each horizontal leg
        leg_len = np.where(vertical, length3, 0.0)
        cs, brs, psi_ref = [], [], []
        q_off = 0.0
        psi_prev = None  # unwrapped heading at the end of the previous run
        run_psi_end: dict[int, float] = {}  # last waypoint of a run -> heading
        for run in runs:
            ref = psi_init if psi_prev is None else psi_prev
            psi = run.psi - 2.0 * math.pi * round((run.psi[0] - ref) / (2.0 * math.pi))
            psi_prev = run_psi_end[run.j1] = float(psi[-1])
            cs.append(run.c)
            brs.append(run.breaks[:-1] + q_off)
            psi_ref.append(psi[:-1])
            kq = run.breaks[run.knot_index]
            leg_q0[run.j0:run.j1] = kq[:-1] + q_off
            leg_len[run.j0:run.j1] = np.diff(kq)
            q_off += run.breaks[-1]
        first_psi = float(psi_ref[0][0]) if runs else psi_init

        speeds = np.where(vertical, W, U)
        with np.errstate(over="ignore"):
            durations = leg_len / speeds
        profiles: list[_Ramp | None] = [None] * n_leg
        if ramps is not None:
            ramps = [(float(a), float(b)) for a, b in ramps]
            if len(ramps) != n_leg:
                raise ValueError(f"ramps must give (start, end) speeds for each of the {n_leg} legs")
            for k, (u_in, u_out) in enumerate(ramps):
                if not vertical[k] and (u_in != speeds[k] or u_out != speeds[k]):
                    profiles[k] = _Ramp(float(leg_len[k]), u_in, float(speeds[k]), u_out, float(acceleration))
                    durations[k] = profiles[k].duration
        with np.errstate(over="ignore"):
            times = np.concatenate(([0.0], np.cumsum(durations)))
        if not (np.all(np.isfinite(times)) and np.all(np.diff(times) > 0.0)):
            raise ValueError("mission timing not representable (leg durations overflow or vanish "
                             "against the mission time): check speeds and waypoint spacing")

        # headings held on vertical legs: the last one, else the first coming
        hold = np.full(n_leg, psi_init)
        last = None
        for k in range(n_leg):
            if k in run_psi_end:
                last = run_psi_end[k]
            if vertical[k]:
                hold[k] = first_psi if last is None else last
        psi_end = float(psi_prev if (runs and not vertical[-1]) else hold[-1])
        # (a vertical final leg holds the heading of the run before it)

        self.duration = float(times[-1])
        self.waypoints = P
        self.waypoints.setflags(write=False)
        self.waypoint_times = times
        self.waypoint_times.setflags(write=False)
        self.leg_speeds = speeds
        self.leg_speeds.setflags(write=False)
        self.vertical_legs = vertical
        self.vertical_legs.setflags(write=False)
        self.leg_lengths = leg_len
        self.leg_lengths.setflags(write=False)

        if runs:
            breaks = np.concatenate(brs + [[q_off]])
            if not np.all(np.diff(breaks) > 0.0):
                raise ValueError("path pieces too short to represent against the mission's path "
                                 "length: check waypoint spacing")
            self._Y = _CubicTable(_stacked(np.concatenate(cs, axis=1), breaks))
            self._q_breaks = breaks[:-1].tolist()
            self._psi_ref = np.concatenate(psi_ref).tolist()
        # per-leg tables as Python lists: sample() works on floats
        self._t0 = times[:-1].tolist()
        self._vertical = vertical.tolist()
        self._q0 = leg_q0.tolist()
        self._speed = speeds.tolist()
        self._ramp = profiles
        self._p0 = P[:-1].tolist()
        self._vel = (delta / (times[1:] - times[:-1])[:, None]).tolist()
        self._hold = hold.tolist()
        self._end = P[-1].tolist() + [psi_end]

    @staticmethod
    def _fit_runs(P: np.ndarray, vertical: np.ndarray, corner_angle: float | None, joins=()) -> list[_Run]:
        """Fit every run of consecutive non-vertical legs, splitting runs at
        corners and where a spline would have a cusp."""
        cut = np.zeros(len(P), dtype=bool)  # waypoints where runs end/start
        cut[0] = cut[-1] = True
        cut[list(joins)] = True
        cut[:-1] |= vertical
        cut[1:] |= vertical
        if corner_angle is not None and len(P) > 2:
            cut[1:-1] |= _turn_angles(P) > corner_angle
        idx = np.flatnonzero(cut).tolist()
        pending = [(a, b) for a, b in zip(idx[:-1], idx[1:]) if not vertical[a]]
        runs = []
        while pending:
            j0, j1 = pending.pop()
            fit = _fit_run(P, j0, j1)
            if isinstance(fit, _Run):
                runs.append(fit)
                continue
            cuts = [j0] + [j0 + c for c in fit] + [j1]
            pending.extend(zip(cuts[:-1], cuts[1:]))
        runs.sort(key=lambda r: r.j0)
        return runs

    def sample(self, t: float) -> Reference:
        """The reference at time ``t`` (s since mission start), t clamped to
        [0, duration]; see :class:`~autopilot.reference.Reference`.  From
        t = duration on: the last waypoint, zero velocity, last heading."""
        t = float(t)
        if t != t:
            raise ValueError("t is NaN")
        t = min(max(t, 0.0), self.duration)
        if t >= self.duration:
            x, y, z, psi = self._end
            zero = np.zeros(4)
            return Reference(t, np.array([x, y, z, psi]), zero, zero.copy(), zero.copy())
        k = bisect_right(self._t0, t) - 1
        dt = t - self._t0[k]
        if self._vertical[k]:
            p0, vel, psi = self._p0[k], self._vel[k], self._hold[k]
            p = np.array([p0[0] + vel[0] * dt, p0[1] + vel[1] * dt, p0[2] + vel[2] * dt, psi])
            p_dot = np.array([vel[0], vel[1], vel[2], 0.0])
            return Reference(t, p, p_dot, body_velocity(psi, p_dot), np.zeros(4))

        ramp = self._ramp[k]
        if ramp is None:
            U, A = self._speed[k], 0.0
            q = self._q0[k] + U * dt
        else:
            dq, U, A = ramp.at(dt)
            q = self._q0[k] + dq
        # Y(q) and its derivatives with respect to horizontal arc length q
        (x, y, z, ax, ay, az, bx, by, bz, cx, cy, _) = self._Y(q)
        h2 = ax * ax + ay * ay  # = 1 to ~1e-6: the horizontal speed is U
        axb = ax * by - ay * bx
        adb = ax * bx + ay * by
        kappa = axb / h2  # d psi / d q: horizontal curvature
        kappa_q = (ax * cy - ay * cx) / h2 - 2.0 * axb * adb / (h2 * h2)
        j = bisect_right(self._q_breaks, q) - 1
        ref = self._psi_ref[j if j >= 0 else 0]
        psi = ref + math.remainder(math.atan2(ay, ax) - ref, 2.0 * math.pi)
        # q_dot = U, q_ddot = A: d/dt of [|Y_h'| U, 0, Y_z' U, kappa U]
        UU = U * U
        p_dot = [ax * U, ay * U, az * U, kappa * U]
        v_dot = [adb / math.sqrt(h2) * UU + math.sqrt(h2) * A, 0.0, bz * UU + az * A, kappa_q * UU + kappa * A]
        return Reference(t, np.array([x, y, z, psi]), np.array(p_dot), body_velocity(psi, p_dot), np.array(v_dot))
