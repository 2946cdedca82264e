"""Is the controller in the loop?  Interruptions and re-engagement.

In lockstep the autopilot drives every simulated step.  It is *out of the
loop* when steps happen without it:

- the sensor stream fell silent for FS_SENS_TOUT (a dead simulator, a dead
  link, or the autopilot itself stalled): zero thrust;
- a step arrives marked freewheel (docs/hil_protocol.md): the simulator
  reached it at zero thrust without waiting for us -- the autopilot was too
  slow, stalled, or cut off.  A stalled autopilot reads the queued freewheel
  steps one ``dt`` apart, like lockstep steps; only the mark tells them apart;
- the simulator restarted (a new vehicle, the estimator reset).

While out of the loop the autopilot answers every step with zero thrust
(the simulator applies zero anyway), keeps fusing every step's measurements
into the estimator (predicted with the zero thrust that was applied), runs no
controller (its integrators would wind up against a vehicle it does not
drive), and holds the reference where it stopped: the reference clock is
paused by every step spent out of the loop.

It re-engages on the first step that is *not* a freewheel step (the
simulator is back in lockstep with us) once the estimate is fresh: each
sensor the estimator needs for ``converged`` has given an accepted update
since the interruption began, and the estimator reports converged.  The
controller is then rebuilt, as at a mission start: a fresh integral sliding
surface (int e_v = -e_v / lambda, s(0) = 0, autopilot/sliding_mode.py), no
adaptive term, a cold MPC.

A mission does not always pick up at once.  Unpowered, the Falcon does not
coast straight: drag slows its surge, and the Munk moment of its sideslip
turns it off the path while the reference waits.  Tracking the moving
reference from there makes the kinematic law crab (its feed-forward
R(e_psi) [u_d, v_d] puts ~sin(e_psi) of the path speed into sway), sway is
the weakest axis, the thrusters saturate and the clipped allocation can lose
the heading.  Whether that happens depends on how much thrust the mission
already takes when it is interrupted (docs/reliability.md has the figures).

So before a cascade controller (FBSTT, BSTT) takes the mission up again, the
autopilot flies the resumption ahead on its own model (:func:`predicted_peak`:
the fresh controller, the estimate as the initial state, the paused
reference, :data:`PREDICTION_HORIZON` ahead, no noise).  If the demanded
thrust stays below :data:`PREDICTED_PEAK_LIMIT`, the mission goes on at once.
Otherwise it is first *realigned*: the reference stays paused while the
controller holds the vehicle where it comes to rest, turned to the paused
reference's heading, until it has stopped and faces the path
(:func:`realigned`); the mission then resumes from rest and on heading --
the situation of a mission start, for which the controller is designed (the
paper's start: at rest, on heading, 10 m off).  The MPC is not flown ahead
(its QP per step makes that cost seconds, and it keeps |T_bar| <= 1 by
construction): it resumes at once.

This module is the bookkeeping only (plain data in, plain data out); the
core (autopilot/recovery.py) decides what the vehicle does on re-engagement.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from uuv_core import dynamics as kernel
from uuv_core.gnc import ssa
from uuv_core.thrusters import saturate

#: simulation seconds the resumption is flown ahead: a saturating resumption
#: saturates within a few seconds; 8 s also covers the slower build-up of a crab
PREDICTION_HORIZON = 8.0
#: largest predicted demanded |T_bar| for resuming at once: a margin under the
#: limit, since the prediction has no noise and starts from the estimate (the
#: flown peak comes out above the predicted one).  The steady helix needs
#: ~0.75; a realigned resumption is not asked to pass (it is the designed-for start)
PREDICTED_PEAK_LIMIT = 0.85
#: realigned: speed |[u, v, w]| (m/s), |r| (rad/s) and heading error (rad)
#: below these.  Stopped within the DVL's resolution of a hover (its noise is
#: 0.01 m/s), and within 0.1 rad (6 deg) of the path's heading: from there the
#: resumed mission's crab demand is < 10 % of its speed in sway
REALIGNED_SPEED = 0.1
REALIGNED_YAW_RATE = 0.05
REALIGNED_HEADING = 0.1
#: simulation seconds a realignment may take before the mission is given up
#: for a hold (the fuzzy heading loop turns at most v_m = 0.2 rad/s, so 60 s
#: means something else is wrong)
REALIGN_TIMEOUT = 60.0


@dataclass
class Interruption:
    """One episode out of the loop."""

    reason: str  #: what started it ("sensor stream lost", "simulator freewheeling", ...)
    since_wall: float  #: wall time it started
    since_sim: float  #: simulation time of the last step before it
    baseline: dict[str, int]  #: accepted updates per required sensor when it started
    restart: bool = False  #: the simulator restarted meanwhile (a new vehicle)
    paused: float = 0.0  #: simulation seconds the reference has been held
    ticks: int = 0  #: steps answered out of the loop
    freewheel_ticks: int = 0  #: of which marked freewheel by the simulator
    reasons: list[str] = field(default_factory=list)  #: every cause seen, in order


class Engagement:
    """Tracks the interruptions of one autopilot.

    ``control_dt``: the nominal step; a step that arrives later than that in
    simulation time after the previous one, on re-engagement, has its excess
    paused too (a simulator that does not mark its freewheel steps still
    leaves a jump in time).
    """

    def __init__(self, control_dt: float):
        self.control_dt = float(control_dt)
        self.interruption: Interruption | None = None
        self.episodes = 0

    @property
    def interrupted(self) -> bool:
        return self.interruption is not None

    def interrupt(self, reason: str, wall: float, sim_time: float, accepted: dict[str, int],
                  restart: bool = False) -> bool:
        """Out of the loop from now (``accepted``: the estimator's accepted
        updates per required sensor).  True if this starts a new episode;
        a further cause joins the current one (a restart resets its
        baseline: the estimator was reset)."""
        it = self.interruption
        if it is None:
            self.interruption = Interruption(reason, wall, sim_time, dict(accepted), restart, reasons=[reason])
            self.episodes += 1
            return True
        if reason not in it.reasons:
            it.reasons.append(reason)
        if restart:
            it.restart = True
            it.baseline = dict(accepted)
        return False

    def fresh(self, accepted: dict[str, int], converged: bool) -> bool:
        """The estimate is fresh: converged, and every required sensor has an
        accepted update since the interruption began."""
        it = self.interruption
        return converged and it is not None and all(accepted.get(name, 0) > count
                                                    for name, count in it.baseline.items())

    def step(self, dt: float, freewheel: bool, accepted: dict[str, int], converged: bool) -> tuple[float, bool]:
        """One step while interrupted: (seconds to pause the reference by,
        True if the controller re-engages at this step).

        A step spent out of the loop pauses the reference by its whole
        ``dt``; the re-engaging step by the part of ``dt`` beyond one control
        period only (its own period is the first one under control again)."""
        it = self.interruption
        if it is None:
            return 0.0, False
        dt = max(0.0, float(dt))
        if not freewheel and self.fresh(accepted, converged):
            pause = max(0.0, dt - self.control_dt) if dt > 1.5 * self.control_dt else 0.0
            it.paused += pause
            return pause, True
        it.ticks += 1
        it.freewheel_ticks += bool(freewheel)
        it.paused += dt
        return dt, False

    def end(self) -> Interruption | None:
        """Back in the loop: the episode that ended."""
        it, self.interruption = self.interruption, None
        return it


def predicted_peak(controller, model, p: np.ndarray, v: np.ndarray, trajectory, t_ref: float, dt: float,
                   horizon: float = PREDICTION_HORIZON, limit: float = PREDICTED_PEAK_LIMIT) -> float:
    """The largest demanded |T_bar| of ``controller`` (a fresh one, used up
    here) tracking ``trajectory`` from ``t_ref`` on the model ``model``
    (a :class:`uuv_core.falcon.Falcon`: RK4, the applied thrust saturated as
    the actuator stage does) from the pose ``p`` and body velocity ``v``,
    over ``horizon`` seconds.  Stops as soon as the peak exceeds ``limit``;
    a non-finite demand or state counts as infinite."""
    p, v = np.array(p, dtype=float), np.array(v, dtype=float)
    peak = 0.0
    for k in range(int(round(horizon / dt))):
        out = controller.update(t_ref + k * dt, p, v, trajectory)
        step_peak = float(np.max(np.abs(out.T_bar)))
        if not math.isfinite(step_peak):
            return math.inf
        peak = max(peak, step_peak)
        if peak > limit:
            return peak
        p, v = model.rk4_step(p, v, model.thrusters.forces(saturate(out.T_bar)), dt)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            return math.inf
    return peak


def rest_point(p: np.ndarray, v: np.ndarray, lam: float) -> tuple[float, float, float]:
    """Where a vehicle at ``p`` moving at body velocity ``v`` comes to rest
    under the sliding-mode law on a fixed target: on the sliding surface the
    velocity error decays as exp(-lambda t), which covers v / lambda (world
    frame).  Holding it there, rather than where the vehicle was, spares the
    brake-and-come-back of a vehicle still moving at mission speed."""
    x, y, z, psi = (float(a) for a in p)
    u, vv, w = (float(a) for a in v[:3])
    north, east = kernel.to_ned(math.cos(psi), math.sin(psi), u, vv)
    return x + north / lam, y + east / lam, z + w / lam


def realigned(v: np.ndarray, psi: float, psi_target: float) -> bool:
    """Stopped (speed and yaw rate) and turned to ``psi_target``."""
    u, vv, w, r = np.asarray(v, float).tolist()
    return (math.sqrt(u * u + vv * vv + w * w) < REALIGNED_SPEED and abs(r) < REALIGNED_YAW_RATE
            and abs(ssa(psi_target - psi)) < REALIGNED_HEADING)


@dataclass
class Realignment:
    """A mission waiting, paused, for the vehicle to stop and face its path."""

    hold: tuple[float, float, float, float]  #: where the vehicle is held: its position, the path's heading
    since_sim: float  #: simulation time it started
