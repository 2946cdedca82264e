"""The mission's steps -> one reference on one clock, built when the mission starts.

:func:`build_mission` turns the :class:`~autopilot.mission_items.Step` list
into a :class:`MissionTrajectory`: pieces laid end to end on the mission's
time axis (paths through waypoints, holds, dives and rises, turns on the
spot), the *checkpoints* the vehicle has to reach, and the item that is
current at each time (MISSION_CURRENT).  One trajectory for the whole
mission lets the controller (and a reference governor looking ahead) run
across the items without a restart.

Where the mission starts (MIS_START)
------------------------------------
* ``from_vehicle`` (PX4's way, the default): the first leg goes from the
  vehicle's estimated position at mission start to the first waypoint, at
  the mission's speeds, from rest to rest; there the vehicle turns to the
  path's heading and the planned legs begin, as a mission starts in the
  paper (at rest, on heading), but on the path.  Mission time for scoring
  (:attr:`MissionTrajectory.t_start`) starts with the first planned leg.
* on the clock (the paper's set-up): a mission that begins with a waypoint
  has its reference start on that waypoint at t = 0, wherever the vehicle
  is; mission time starts at t = 0.

Reached means reached
---------------------
A waypoint counts as reached when the reference has got there and the
vehicle's estimate is within its acceptance radius (3-D): never before its
planned time, and never without the vehicle.  Flown from
the vehicle, every waypoint is a *gate*: a reference that gets to a waypoint
the vehicle has not reached waits there (zero velocity; the mission clock
stands still) until it does, so a hold time counts from the vehicle's
arrival, and the reference never leaves without the vehicle.  On the clock
the reference is a function of time, as in the paper: no gates, and a
waypoint the reference has passed by the next one without the vehicle is
skipped unreported.

Shape of the path
-----------------
* Runs of waypoints are :class:`~autopilot.guidance.WaypointTrajectory`
  paths, their sharp corners circular arcs within the acceptance radius
  (:mod:`autopilot.path_corners`), flown at most at ARC_YAW_RATE rho (a
  turn rate the vehicle follows), the legs ramping down to that speed and
  back at ACCELERATION.
* Into a stop (a hold, a dive or rise, a Return) the speed ramps down to
  rest, and out of a hold or a dive up from rest, at ACCELERATION.  The
  first planned leg and the mission's end keep their speed steps: the
  paper's helix is its speed from t = 0 to its end.
* The planned legs keep the plan's geometry: depth follows the path, at
  the horizontal speed.
* The leg from the vehicle, which nobody drew, is slowed where its depth
  change would ask for more than the climb or descent speed (|dz| / h U <=
  W); nearly vertical (under :data:`NEAR_VERTICAL` m horizontally) it is one
  straight line at the vertical speed, heading held.
* Where a piece starts on another heading than the last one ended with
  (the vehicle's heading at the start, after a hold, a dive, a new region of
  interest) the vehicle first turns on the spot (:class:`Turn`), at most
  :data:`TURN_RATE`.
* A region of interest turns the heading towards it (:class:`Pointing`).
"""
from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from uuv_core.gnc import ssa

from .guidance import MIN_LEG_LENGTH, WaypointTrajectory
from .mission_items import MissionSteps, Step
from .path_corners import round_corners
from .reference import HoldPose, Reference, VerticalLine, body_velocity

__all__ = ["MissionTrajectory", "Checkpoint", "Turn", "Pointing", "build_mission", "build_goto", "TURN_RATE",
           "NEAR_VERTICAL"]

#: peak yaw rate (rad/s) of a turn on the spot
TURN_RATE = 0.3
#: yaw rate (rad/s) of the path on a corner's arc: the arc's speed is at most ARC_YAW_RATE rho
ARC_YAW_RATE = 0.2
#: along-path acceleration (m/s^2) of the ramps into and out of an arc
ACCELERATION = 0.2
#: headings closer than this (rad) need no turn on the spot
_TURN_TOL = 0.05
#: an approach with less horizontal travel than this (m) is flown as a vertical line
NEAR_VERTICAL = 0.5


@dataclass(frozen=True)
class Checkpoint:
    """A point of the mission the vehicle must reach.  ``t`` the mission
    time the reference gets there; ``p`` (3,) the point (None: reached when
    the reference gets there, a timed item); ``gated``: the reference waits
    there for the vehicle; ``report``: MISSION_ITEM_REACHED is sent (not for
    the arrival at a waypoint with a hold time: PX4 reports it after the hold)."""

    t: float
    seq: int
    p: np.ndarray | None
    radius: float
    gated: bool
    report: bool = True


@dataclass(frozen=True)
class Turn:
    """Turn on the spot at ``p`` from heading ``psi0`` to ``psi1`` with a
    cosine profile: psi = psi0 + (psi1 - psi0) (1 - cos(pi t / T)) / 2, so
    r starts and ends at 0 and peaks at :data:`TURN_RATE`."""

    p: tuple[float, float, float]
    psi0: float
    psi1: float

    @property
    def duration(self) -> float:
        return math.pi * abs(self.psi1 - self.psi0) / (2.0 * TURN_RATE)

    def sample(self, t: float) -> Reference:
        T = self.duration
        s = min(max(t, 0.0), T) / T if T > 0 else 1.0
        d = self.psi1 - self.psi0
        w = math.pi / T if T > 0 else 0.0
        psi = self.psi0 + 0.5 * d * (1.0 - math.cos(math.pi * s))
        r = 0.5 * d * w * math.sin(math.pi * s) if s < 1.0 else 0.0
        r_dot = 0.5 * d * w * w * math.cos(math.pi * s) if s < 1.0 else 0.0
        p_dot = np.array([0.0, 0.0, 0.0, r])
        return Reference(t, np.array([*self.p, psi]), p_dot, p_dot.copy(), np.array([0.0, 0.0, 0.0, r_dot]))


@dataclass(frozen=True)
class Pointing:
    """``path`` with the heading towards ``roi`` (the region of interest):
    psi = atan2(roi_e - y, roi_n - x), unwrapped near ``psi_near``; the body
    velocity follows from eq. (1) and its derivative by central differences."""

    path: object
    roi: tuple[float, float, float]
    psi_near: float

    @property
    def duration(self) -> float:
        return self.path.duration

    def _pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        ref = self.path.sample(t)
        dx, dy = self.roi[0] - ref.p[0], self.roi[1] - ref.p[1]
        rho2 = dx * dx + dy * dy
        psi = math.atan2(dy, dx)
        psi = self.psi_near + ssa(psi - self.psi_near)
        # d/dt atan2(dy, dx) with d(dx)/dt = -x_dot, d(dy)/dt = -y_dot
        r = (dy * ref.p_dot[0] - dx * ref.p_dot[1]) / rho2 if rho2 > 1e-6 else 0.0
        p = np.array([ref.p[0], ref.p[1], ref.p[2], psi])
        p_dot = np.array([ref.p_dot[0], ref.p_dot[1], ref.p_dot[2], r])
        return p, p_dot

    def sample(self, t: float) -> Reference:
        p, p_dot = self._pose(t)
        h = 1e-3
        v = body_velocity(p[3], p_dot)
        ahead, behind = self._pose(min(t + h, self.duration)), self._pose(max(t - h, 0.0))
        span = min(t + h, self.duration) - max(t - h, 0.0)
        v_dot = ((body_velocity(ahead[0][3], ahead[1]) - body_velocity(behind[0][3], behind[1])) / span
                 if span > 0 else np.zeros(4))
        return Reference(t, p, p_dot, v, v_dot)


class MissionTrajectory:
    """The whole mission on one clock (a Trajectory; module docstring).

    ``pieces`` (start time, trajectory) in order; ``checkpoints`` in order;
    ``current`` (time, seq) of the item current from that time on;
    ``t_start`` the mission time scoring starts at; ``end`` what follows the
    last piece: "hold" (hold the end pose), "return" (the Return mode) or
    "loiter" (an unlimited hold: the mission does not end).
    """

    def __init__(self, pieces, checkpoints: Sequence[Checkpoint], current, t_start: float, end: str):
        self.pieces = list(pieces)
        self._starts = [t0 for t0, _ in self.pieces]
        last_t0, last = self.pieces[-1]
        self.duration = last_t0 + last.duration
        self.checkpoints = list(checkpoints)
        self.current = list(current)
        self._current_t = [t for t, _ in self.current]
        self.t_start = float(t_start)
        self.end = end
        #: while the vehicle has not reached a gate the reference waits at that mission time (None: open)
        self.gate: float | None = None

    def sample(self, t: float) -> Reference:
        t = float(t)
        if t != t:
            raise ValueError("t is NaN")
        if self.gate is not None and t > self.gate:
            ref = self._sample(self.gate)
            zero = np.zeros(4)
            return Reference(t, ref.p, zero, zero.copy(), zero.copy())
        return self._sample(t)

    def _sample(self, t: float) -> Reference:
        t = min(max(t, 0.0), self.duration)
        k = max(bisect_right(self._starts, t) - 1, 0)
        t0, piece = self.pieces[k]
        ref = piece.sample(t - t0)
        return Reference(t, ref.p, ref.p_dot, ref.v, ref.v_dot)

    def current_seq(self, t: float) -> int:
        """The seq of the item current at mission time ``t``."""
        k = max(bisect_right(self._current_t, t) - 1, 0)
        return self.current[k][1]


class _Builder:
    def __init__(self, start, from_vehicle: bool):
        self.here = np.array(start, dtype=float)  # x, y, z, psi where the last piece ends
        self.t = 0.0
        self.pieces: list = []
        self.checkpoints: list[Checkpoint] = []
        self.current: list = []
        self.from_vehicle = from_vehicle
        self.first_path = True
        #: mission time at which the first planned leg (after the leg from the vehicle) begins
        self.planned_start: float | None = None
        #: the last piece left the vehicle at rest on purpose (a hold, a dive or rise)
        self.at_rest = False

    def add(self, piece, seq: int | None = None, turn: bool = True) -> None:
        """Append ``piece``, turning on the spot first if it starts on another heading."""
        psi = float(piece.sample(0.0).p[3])
        target = float(self.here[3] + ssa(psi - self.here[3]))  # the piece's start heading on our 2 pi branch
        if abs(psi - target) > math.pi:
            piece = _Shifted(piece, target - psi)
        if turn and abs(target - self.here[3]) > _TURN_TOL:
            spin = Turn(tuple(self.here[:3]), float(self.here[3]), target)
            self.pieces.append((self.t, spin))
            self.t += spin.duration
        if seq is not None:
            self.mark(seq)
        self.pieces.append((self.t, piece))
        self.t += piece.duration
        self.here = piece.sample(piece.duration).p.astype(float)

    def mark(self, seq: int, t: float | None = None) -> None:
        t = self.t if t is None else t
        if not self.current or self.current[-1][1] != seq:
            self.current.append((t, seq))

    def reach(self, t: float, seq: int, p, radius: float) -> None:
        self.checkpoints.append(Checkpoint(t, seq, None if p is None else np.array(p, dtype=float)[:3],
                                           radius, self.from_vehicle and p is not None))

    def path(self, run: list[Step], stop: bool = False) -> None:
        """A path through the waypoints of ``run`` (one region of interest);
        ``stop``: the vehicle stops at its end (a hold, a dive, a rise follows)."""
        on_clock = self.first_path and not self.from_vehicle and not self.pieces
        approach = self.first_path and self.from_vehicle
        self.first_path = False
        if on_clock:
            self.here[:3] = run[0].p
        # waypoints where the vehicle already is (or a repeated point) are reached at once
        while run and np.linalg.norm(run[0].p - self.here[:3]) < MIN_LEG_LENGTH:
            self.mark(run[0].seq)
            self.reach(self.t, run[0].seq, None if on_clock else run[0].p, run[0].radius)
            run = run[1:]
            approach = False  # the vehicle is on the first waypoint: the planned legs start here
        if run and approach:
            self._approach(run[0])
            run = run[1:]
        if not run:
            return
        P = np.vstack([self.here[:3]] + [s.p for s in run])
        keep = np.concatenate(([True], np.linalg.norm(np.diff(P, axis=0), axis=1) >= MIN_LEG_LENGTH))
        steps = [None] + run
        rounded = round_corners(P[keep], [0.0] + [s.radius for s, k in zip(run, keep[1:]) if k])
        index = np.full(len(P), -1)
        index[keep] = rounded.index_of
        for j in range(1, len(P)):  # a repeated point stands where its twin does
            if index[j] < 0:
                index[j] = index[j - 1]
        # per point-to-point leg: the cruise speed of its mission leg, on an arc at most ARC_YAW_RATE rho
        n_leg = len(rounded.points) - 1
        cruise, climb_descent = np.empty(n_leg), np.empty(n_leg)
        owner = np.searchsorted(index[1:], np.arange(n_leg), side="right")  # mission leg of each leg
        for k in range(n_leg):
            j = min(int(owner[k]), len(P) - 2) + 1
            u, climb, descent = steps[j].speed
            dz, h = P[j, 2] - P[j - 1, 2], math.hypot(*(P[j, :2] - P[j - 1, :2]))
            w = climb if dz < 0 else descent
            rho = rounded.arc_radius[k]
            cruise[k] = min(u, ARC_YAW_RATE * rho) if np.isfinite(rho) else u
            climb_descent[k] = w
        arc = np.isfinite(rounded.arc_radius)
        ramps = [(cruise[k - 1] if k > 0 and arc[k - 1] and not arc[k] else cruise[k],
                  cruise[k + 1] if k + 1 < n_leg and arc[k + 1] and not arc[k] else cruise[k]) for k in range(n_leg)]
        # out of a stop (a hold, a dive) and into one, the speed ramps from and to rest; a
        # mission's first planned leg and its end keep their speed steps (the paper's helix is
        # flown at its speed from t = 0 to its end)
        start_rest = self.at_rest and not arc[0]
        end_rest = stop and not arc[-1]
        if start_rest:
            ramps[0] = (0.0, ramps[0][1])
        if end_rest:
            ramps[-1] = (ramps[-1][0], 0.0)
        self.at_rest = False
        changes = [(k, float(cruise[k])) for k in range(1, n_leg) if cruise[k] != cruise[k - 1]]
        vchanges = [(k, float(climb_descent[k])) for k in range(1, n_leg) if climb_descent[k] != climb_descent[k - 1]]
        traj = WaypointTrajectory(rounded.points, float(cruise[0]), float(climb_descent[0]), speed_changes=changes,
                                  vertical_speed_changes=vchanges, initial_heading=float(self.here[3]),
                                  joins=rounded.joins, ramps=ramps if (arc.any() or start_rest or end_rest) else None,
                                  acceleration=ACCELERATION)
        piece = traj if run[0].roi is None else Pointing(traj, tuple(run[0].roi), float(self.here[3]))
        t_before = self.t
        self.add(piece, turn=not on_clock)  # on the clock the reference starts at t = 0, as it is
        if self.planned_start is None:
            self.planned_start = self.t - piece.duration
        t0 = self.t - piece.duration
        for j in range(1, len(P)):
            s = steps[j]
            prior = t0 + float(traj.waypoint_times[index[j - 1]]) if j > 1 else (t_before if j == 1 else t0)
            self.mark(s.seq, prior)
            self.reach(t0 + float(traj.waypoint_times[index[j]]), s.seq, s.p, s.radius)

    def _approach(self, step: Step) -> None:
        """The leg from where the vehicle is to the first waypoint: from rest
        to rest (ramps at ACCELERATION), its depth at most at the vertical
        speed; nearly vertical, a straight line at the vertical speed."""
        dz = step.p[2] - self.here[2]
        u, climb, descent = step.speed
        w = climb if dz < 0 else descent
        h = math.hypot(*(step.p[:2] - self.here[:2]))
        if h < NEAR_VERTICAL:
            traj = WaypointTrajectory([self.here[:3], step.p], w, w, initial_heading=float(self.here[3]),
                                      vertical_tol=NEAR_VERTICAL)
        else:
            if abs(dz) > 0:
                u = min(u, w * h / abs(dz))
            traj = WaypointTrajectory([self.here[:3], step.p], u, w, initial_heading=float(self.here[3]),
                                      ramps=[(0.0, 0.0)], acceleration=ACCELERATION)
        piece = traj if step.roi is None else Pointing(traj, tuple(step.roi), float(self.here[3]))
        self.add(piece, step.seq)
        self.reach(self.t, step.seq, step.p, step.radius)

    def hold(self, step: Step) -> None:
        pose = tuple(float(x) for x in self.here)
        if step.roi is not None:
            pose = pose[:3] + (float(self.here[3] + ssa(math.atan2(step.roi[1] - pose[1], step.roi[0] - pose[0])
                                                        - self.here[3])),)
        self.add(HoldPose(pose, step.hold), step.seq)
        self.at_rest = True
        if math.isfinite(step.hold):
            self.reach(self.t, step.seq, None, step.radius)

    def vertical(self, step: Step, z: float) -> None:
        w = step.speed[1] if z < self.here[2] else step.speed[2]
        if abs(z - self.here[2]) < MIN_LEG_LENGTH:
            self.mark(step.seq)
        else:
            self.add(VerticalLine(tuple(float(x) for x in self.here), float(z), w), step.seq)
        self.at_rest = True
        self.reach(self.t, step.seq, [self.here[0], self.here[1], z], step.radius)


@dataclass(frozen=True)
class _Shifted:
    """``piece`` with its heading moved by ``d_psi`` (a 2 pi branch)."""

    piece: object
    d_psi: float

    @property
    def duration(self) -> float:
        return self.piece.duration

    def sample(self, t: float) -> Reference:
        ref = self.piece.sample(t)
        p = ref.p.copy()
        p[3] += self.d_psi
        return Reference(ref.t, p, ref.p_dot, ref.v, ref.v_dot)


def build_mission(mission: MissionSteps, start, from_vehicle: bool = True) -> MissionTrajectory:
    """The reference of ``mission`` for a vehicle at pose ``start``
    [x, y, z, psi] (module docstring); ValueError if it cannot be flown."""
    b = _Builder(start, from_vehicle)
    run: list[Step] = []
    end = "hold"

    def flush(stop: bool = True) -> None:
        if run:
            b.path(list(run), stop)
            run.clear()

    for step in mission.steps:
        if step.kind == "waypoint":
            if run and (step.roi is not run[-1].roi):
                flush(stop=False)
            run.append(step)
            if step.hold > 0:
                flush()
                if b.checkpoints and b.checkpoints[-1].seq == step.seq:
                    b.checkpoints[-1] = replace(b.checkpoints[-1], report=False)  # reported after the hold
                b.hold(step)
                if math.isinf(step.hold):
                    end = "loiter"
            continue
        flush()
        if step.kind == "hold":
            b.hold(step)
            if math.isinf(step.hold):
                end = "loiter"
        elif step.kind == "depth":
            b.vertical(step, float(step.p[2]))
        elif step.kind == "surface":
            if step.p is not None:
                b.path([Step(step.seq, "waypoint", np.array([step.p[0], step.p[1], b.here[2]]), step.radius,
                             0.0, step.speed, step.roi)], stop=True)
            b.vertical(step, 0.0)
        elif step.kind == "return":
            b.mark(step.seq)
            b.reach(b.t, step.seq, None, step.radius)
            end = "return"
    flush(stop=False)
    if not b.pieces:
        b.add(HoldPose(tuple(float(x) for x in b.here), 0.0))
    t_start = 0.0
    if from_vehicle and mission.steps[0].kind == "waypoint":
        t_start = b.planned_start if b.planned_start is not None else b.checkpoints[0].t
    return MissionTrajectory(b.pieces, b.checkpoints, b.current or [(0.0, mission.steps[0].seq)], t_start, end)


def build_goto(start, target, speed: float, vertical_speed: float, radius: float) -> MissionTrajectory:
    """Go to ``target`` [x, y, z, psi] from ``start`` and hold there
    (MAV_CMD_DO_REPOSITION): the leg from the vehicle of a mission (from rest
    to rest, after a turn to face it, its depth at most at
    ``vertical_speed``), then a turn on the spot to the target's heading and
    an unlimited hold.  A target within MIN_LEG_LENGTH of the start is a turn
    and a hold where the vehicle is."""
    b = _Builder(start, from_vehicle=True)
    goal = np.asarray(target, dtype=float)
    step = Step(0, "waypoint", goal[:3].copy(), radius, math.inf, (speed, vertical_speed, vertical_speed), None)
    if np.linalg.norm(goal[:3] - b.here[:3]) >= MIN_LEG_LENGTH:
        b._approach(step)
    b.add(HoldPose((float(goal[0]), float(goal[1]), float(goal[2]), float(b.here[3] + ssa(goal[3] - b.here[3])))),
          step.seq)
    return MissionTrajectory(b.pieces, b.checkpoints, b.current, 0.0, "loiter")
