"""The simulated Falcon: true parameters, actuator saturation, RK4 physics.

This is the only place where the thrusters' physical limit |T_bar_i| <= 1 is
applied to the physics: whatever the controller demands, the vehicle gets the
clipped thrust.  Non-finite demands are treated as zero thrust, so a faulty
autopilot can never put NaN into the state.  The water surface (z = 0) is a
boundary: the trimmed-buoyant Falcon floats there when its thrusters are off.

The true vehicle may differ from the model the autopilot has (sim.toml
``[true_vehicle]``): scaled inertia, added mass, damping and buoyancy
(:meth:`FalconParameters.scaled`), thrusters that produce only a fraction of
their thrust and answer a command with a first-order lag
(:class:`ThrusterResponse`), and an ocean current (sim_vehicle/current.py)
that enters through the velocity relative to the water.  With all of them off
the vehicle is integrated exactly as the model (Falcon.rk4_step).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from uuv_core.config import Section
from uuv_core.falcon import Falcon, FalconParameters, relative_velocity
from uuv_core.thrusters import saturate

from .current import OceanCurrent


@dataclass(frozen=True)
class PhysicsSettings:
    """Integration step of the physics.  RK4 at 10 ms resolves the fastest
    open-loop time constant of the Falcon (yaw: (I_z + N_rdot) / N_r ~ 1.9 s;
    surge ~ 3.7 s at rest) with a large margin, and divides the 20 ms control
    period of the study exactly."""

    dt: float

    @classmethod
    def from_config(cls, section: Section) -> "PhysicsSettings":
        return cls(dt=section.number("dt", gt=0.0, le=0.1))


@dataclass(frozen=True)
class ThrusterResponse:
    """The true thrusters' departure from the commanded normalised thrust.

    Each thruster i produces eta_i T_i, where its thrust T_i follows the
    saturated command T_cmd,i with a first-order lag,
    T_dot = (T_cmd - T) / tau_T (tau_T = 0: at once), and eta_i is its
    efficiency (1: the rated thrust).  Over a step h with the command held,
    T is advanced exactly, T(h) = T_cmd + (T(0) - T_cmd) exp(-h / tau_T), and
    the physics gets the mean of T over the step, so the impulse is exact.
    """

    efficiency: np.ndarray  #: (5,) eta_i
    time_constant: float  #: tau_T, s

    @cached_property
    def ideal(self) -> bool:
        return self.time_constant == 0.0 and bool(np.all(self.efficiency == 1.0))

    def advance(self, T: np.ndarray, T_cmd: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        """(T after h, mean of T over h) from T with the command T_cmd held."""
        if self.time_constant == 0.0:
            return T_cmd, T_cmd
        decay = math.exp(-h / self.time_constant)
        mean_decay = -math.expm1(-h / self.time_constant) * self.time_constant / h
        return T_cmd + (T - T_cmd) * decay, T_cmd + (T - T_cmd) * mean_decay


IDEAL_THRUSTERS = ThrusterResponse(np.ones(5), 0.0)


class SimulatedFalcon:
    """True state of the vehicle and its time stepping.

    ``current``: the ocean current's process (None: still water);
    ``thrusters``: the true thrusters' response (None: ideal, as the model).
    """

    def __init__(self, params: FalconParameters, p0: np.ndarray, v0: np.ndarray | None = None,
                 physics_dt: float = 0.01, current: OceanCurrent | None = None,
                 thrusters: ThrusterResponse | None = None):
        p0 = np.asarray(p0, dtype=float)
        if p0.shape != (4,) or not np.all(np.isfinite(p0)):
            raise ValueError(f"initial pose must be 4 finite numbers, got {p0!r}")
        self.model = Falcon(params)
        self.p = np.asarray(p0, dtype=float).copy()
        self.v = np.zeros(4) if v0 is None else np.asarray(v0, dtype=float).copy()
        self.physics_dt = physics_dt
        self.t = 0.0
        self.T_bar_applied = np.zeros(5)
        self.tau_applied = np.zeros(4)
        self.v_dot = np.zeros(4)
        self.current = current
        self.thrusters = IDEAL_THRUSTERS if thrusters is None else thrusters
        #: the thrusters' own (lagged) normalised thrust T, before efficiency
        self.T_bar_thrust = np.zeros(5)

    @property
    def ideal(self) -> bool:
        """Still water and ideal thrusters: the vehicle is the model."""
        return self.current is None and self.thrusters.ideal

    @property
    def current_ned(self) -> np.ndarray:
        """The ocean current at the vehicle now, v_c^n (NED, m/s; zeros in still water)."""
        return np.zeros(3) if self.current is None else self.current.velocity_ned

    @property
    def v_relative(self) -> np.ndarray:
        """Body velocity through the water, v_r = v - v_c (= v in still water)."""
        if self.current is None:
            return self.v.copy()
        return relative_velocity(float(self.p[3]), self.v, self.current.velocity_ned)

    def step(self, T_bar_demand: np.ndarray, duration: float) -> None:
        """Advance the physics by ``duration`` seconds with the demand held."""
        self.T_bar_applied = saturate(T_bar_demand)
        if not self.ideal:
            self._step_true(duration)
            return
        self.T_bar_thrust = self.T_bar_applied
        self.tau_applied = self.model.thrusters.forces(self.T_bar_applied)
        n = max(1, int(round(duration / self.physics_dt)))
        h = duration / n
        # the state as floats over the substeps (Falcon.rk4_state)
        tau = self.tau_applied.tolist()
        v_before = self.v.tolist()
        x = self.p.tolist() + v_before
        rk4_state = self.model.rk4_state
        for _ in range(n):
            x = rk4_state(x, tau, h)
            if x[2] < 0.0:
                _surface_state(x)
        v_after = x[4:]
        self.p, self.v = np.array(x[:4]), np.array(v_after)
        self.v_dot = np.array([(a - b) / duration for a, b in zip(v_after, v_before)])
        self.t += duration

    def _step_true(self, duration: float) -> None:
        """:meth:`step` for a vehicle that is not the model: per physics step,
        the thrusters' response, then RK4 in the current held over the step,
        then the current's process.  ``tau_applied`` is the mean force."""
        n = max(1, int(round(duration / self.physics_dt)))
        h = duration / n
        v_before = self.v
        impulse = np.zeros(4)
        for _ in range(n):
            self.T_bar_thrust, T_mean = self.thrusters.advance(self.T_bar_thrust, self.T_bar_applied, h)
            tau = self.model.thrusters.forces(self.thrusters.efficiency * T_mean)
            if self.current is None:
                self.p, self.v = self.model.rk4_step(self.p, self.v, tau, h)
            else:
                self.p, self.v = self.model.rk4_step_in_current(self.p, self.v, tau, h,
                                                                self.current.velocity_ned)
                self.current.advance(h)
            self._surface()
            impulse += tau * h
        self.tau_applied = impulse / duration
        self.v_dot = (self.v - v_before) / duration
        self.t += duration

    def _surface(self) -> None:
        if self.p[2] < 0.0:
            # the water surface: a positively buoyant vehicle floats there
            # (z = 0, no upward heave) instead of flying out of the water
            self.p[2] = 0.0
            self.v[2] = max(self.v[2], 0.0)


def _surface_state(x: list[float]) -> None:
    """:meth:`SimulatedFalcon._surface` on the 8-state [p, v] as floats."""
    x[2] = 0.0
    x[6] = max(x[6], 0.0)
