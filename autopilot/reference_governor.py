"""A reference governor: the path's clock slowed when the thrusters cannot follow it.

The mission gives a path p_d(tau) in its own time tau.  The governor flies
it on a scaled clock (time scaling of the path, Dahl and Nielsen's
trajectory time scaling; Fossen 2011, sec. 10.3, for the path-speed degree
of freedom of maneuvering control):

    tau_dot = sigma,   0 <= sigma <= sigma_max                      (1)

so the reference the controller tracks at mission time t is

    p_r(t) = p_d(tau),  p_r_dot = sigma p_d'(tau),
    v_r = sigma v_d(tau),  v_r_dot = sigma_dot v_d(tau) + sigma^2 v_d'(tau)   (2)

(' the derivative in tau; v_d the body velocity of eq. 1 of the paper, so
its scaling follows from p_d's).  Each control period the governor
*predicts* the thrust the controller would demand for a few candidate
sigma, with the controller's own law on the current estimate, and keeps the
fastest candidate whose demand stays within ``limit`` (|T_bar_i| <= limit
on every thruster): the path is kept, late, instead of being cut by
saturation.  While it is late (tau < t) it may run faster than the path,
up to ``catch_up``, when the demand leaves margin (it stays within
``catch_up_limit``: catching up spends spare thrust, not the reserve that
holds the path), and it never runs ahead (tau <= t).  The clock starts at rest (sigma = 0): a mission starts with
the vehicle at rest, and the path's own start, at full speed, would ask
for the thrusters' whole acceleration at once.  sigma changes by at most ``rate`` dt per period, so that the
feed-forward term sigma_dot v_d of eq. (2) stays small against the
thrusters' acceleration.

The prediction is the demand this very step then makes: the candidate's
reference goes through the same law with the same state, so a step whose
candidate met the limit demands exactly what was predicted.

The prediction is one evaluation of the cascade per candidate (no model of
the future), so the governor guarantees the *next* step's demand only: a
demand that grows faster than sigma can respond (a step in the reference,
a sudden current) can still exceed the limit for a few periods, which the
allocation below it (:mod:`autopilot.constrained_allocation`) then handles.
If no candidate is within the limit, the one of least demand is taken.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from uuv_core.config import Section
from uuv_core.params import Param, ParamGroup

from .reference import Reference, Trajectory

#: [robust]: the reference governor of fbstt_robust
PARAMS = ParamGroup("robust", (
    Param("governor", "RB_GOVERNOR", 1, 0, 1, "", "fbstt_robust: 1 the reference governor slows the path's "
          "clock when the predicted thrust demand nears the limit", integer=True),
    Param("governor_limit", "RB_GOV_LIM", 1.0, 0.1, 1.0, "", "Largest predicted |T_bar| the governor accepts "
          "at clock rates sigma <= 1"),
    Param("governor_rate", "RB_GOV_RATE", 0.5, 0.0, 10.0, "1/s", "Largest change of the path's clock rate "
          "sigma per second", min_open=True),
    Param("catch_up", "RB_GOV_CATCH", 1.5, 1.0, 3.0, "", "Largest clock rate sigma while the path is late"),
    Param("catch_up_limit", "RB_GOV_CLIM", 1.0, 0.1, 1.0, "", "Largest predicted |T_bar| at which the late "
          "path may run faster than sigma = 1"),
    Param("governor_candidates", "RB_GOV_CAND", 7, 2, 21, "", "Candidate clock rates predicted per period",
          integer=True),
    Param("governor_geometric", "RB_GOV_GEOM", 1, 0, 1, "", "1: candidate clock-rate rises halve towards the "
          "present rate (small rises are tried); 0: evenly spaced between the fastest and slowest",
          integer=True),
    Param("governor_depth_clock", "RB_GOV_ZCLK", 1, 0, 1, "", "1: the depth reference stays on the mission "
          "clock (the heave thruster is its own, so a slowed horizontal path does not hold back the dive); "
          "0: the whole pose on the governed clock", integer=True),
    Param("governor_lead", "RB_GOV_LEAD", 0, 0, 1, "", "1: the path's clock starts ahead of the mission "
          "clock by the time its start from rest loses, so that it is on time when it reaches full rate",
          integer=True),
))


def time_scaled(ref: Reference, tau: float, sigma: float, sigma_dot: float) -> Reference:
    """Eq. (2): the reference ``ref`` (sampled at path time ``tau``) flown at clock rate ``sigma``."""
    return Reference(tau, ref.p, sigma * ref.p_dot, sigma * ref.v, sigma_dot * ref.v + sigma * sigma * ref.v_dot)


def depth_on_clock(ref: Reference, clock: Reference) -> Reference:
    """``ref`` with its depth, heave rate and heave acceleration from
    ``clock``, the trajectory at mission time: in eq. (1) of the 4-DOF
    vehicle w = z_dot, so the depth row is independent of the horizontal
    path and its heading."""
    p, p_dot, v, v_dot = ref.p.copy(), ref.p_dot.copy(), ref.v.copy(), ref.v_dot.copy()
    p[2], p_dot[2], v[2], v_dot[2] = clock.p[2], clock.p_dot[2], clock.v[2], clock.v_dot[2]
    return Reference(ref.t, p, p_dot, v, v_dot)


@dataclass(frozen=True)
class GovernorSettings:
    limit: float
    rate: float  #: 1/s
    catch_up: float
    candidates: int
    catch_up_limit: float
    lead: bool = False
    geometric: bool = False
    depth_on_clock: bool = False

    @classmethod
    def from_config(cls, section: Section) -> "GovernorSettings":
        g = PARAMS.read(section)
        return cls(g["governor_limit"], g["governor_rate"], g["catch_up"], int(g["governor_candidates"]),
                   g["catch_up_limit"], bool(g["governor_lead"]), bool(g["governor_geometric"]),
                   bool(g["governor_depth_clock"]))


class ReferenceGovernor:
    """Eq. (1)-(2) on a trajectory; :meth:`reference` once per control period."""

    def __init__(self, settings: GovernorSettings):
        self.settings = settings
        self.reset()

    def reset(self) -> None:
        self.tau: float | None = None  #: path time of the last reference
        #: clock rate of the last reference: the path starts from rest, as the vehicle does
        self.sigma = 0.0
        self._t: float | None = None

    @property
    def lag(self) -> float:
        """How late the path is, s: mission time minus path time."""
        return 0.0 if self._t is None else self._t - self.tau

    def reference(self, t: float, trajectory: Trajectory, peak_demand: Callable[[Reference], float]) -> Reference:
        """The governed reference at mission time ``t``; ``peak_demand(ref)``
        predicts max_i |T_bar_i| the controller would demand for ``ref``
        (with ``depth_on_clock``, over the thrusters the clock acts on: those
        that do not act on heave alone)."""
        if self._t is None:
            self._t, self.tau = t, t + self._allowed_lead(self.sigma)
        h = t - self._t  # the mission clock's advance (0 while the mission's clock is paused)
        self._t = t
        clock = trajectory.sample(t) if self.settings.depth_on_clock else None
        if h <= 0.0:
            return self._with_depth(time_scaled(trajectory.sample(self.tau), self.tau, self.sigma, 0.0), clock)
        sigma, ref = self._choose(h, trajectory, peak_demand, clock)
        self.tau = ref.t
        self.sigma = sigma
        return ref

    def _allowed_lead(self, sigma: float) -> float:
        """How far the path may run ahead of the mission clock at clock rate
        ``sigma`` < 1: the time the clock still loses reaching sigma = 1 at
        ``rate``, (1 - sigma)^2 / (2 rate), so that a path started ahead by
        it is on time when it reaches full rate (0 without ``lead``)."""
        if not self.settings.lead or sigma >= 1.0:
            return 0.0
        return (1.0 - sigma) ** 2 / (2.0 * self.settings.rate)

    def _candidates(self, h: float) -> np.ndarray:
        """Clock rates reachable this period, fastest first.  While late, the
        rate may rise to ``catch_up`` but no faster than it can come back to 1
        at ``rate`` by the time the lag is gone (sigma <= 1 + sqrt(2 rate
        lag)); no candidate runs ahead of the mission clock (tau + sigma h <= t)."""
        s = self.settings
        step = s.rate * h
        # the clock rate that brings tau to t now (the mission clock has moved
        # on), plus the lead the path may still hold
        room = (self.lag + self._allowed_lead(self.sigma + step)) / h
        late = max(0.0, self.lag - h)
        top = min(s.catch_up, 1.0 + math.sqrt(2.0 * s.rate * late), self.sigma + step)
        low = min(max(0.0, self.sigma - step), room)
        top = min(max(top, low), room)
        if not s.geometric:
            return np.linspace(top, low, s.candidates)
        # fastest first, the rises halving towards the present rate: a change
        # of rate costs the acceleration sigma_dot v_d of eq. (2), so a small
        # rise is often within the limit where a full one is not
        rises = self.sigma + step * 0.5 ** np.arange(s.candidates - 2)
        grid = np.concatenate([np.clip(rises, low, top), [min(max(self.sigma, low), top), low]])
        return np.array(list(dict.fromkeys(grid.tolist())))  # each rate once, in order

    @staticmethod
    def _with_depth(ref: Reference, clock: Reference | None) -> Reference:
        return ref if clock is None else depth_on_clock(ref, clock)

    def _choose(self, h: float, trajectory: Trajectory, peak_demand, clock: Reference | None
                ) -> tuple[float, Reference]:
        best = None
        for sigma in self._candidates(h):
            sigma = float(sigma)
            tau = self.tau + sigma * h
            ref = self._with_depth(time_scaled(trajectory.sample(tau), tau, sigma, (sigma - self.sigma) / h), clock)
            peak = peak_demand(ref)
            if peak <= (self.settings.limit if sigma <= 1.0 else self.settings.catch_up_limit):
                return sigma, ref
            if best is None or peak < best[0]:
                best = (peak, sigma, ref)
        return best[1], best[2]
