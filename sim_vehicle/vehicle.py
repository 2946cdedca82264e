"""The simulated Falcon: true parameters, actuator saturation, RK4 physics.

This is the only place where the thrusters' physical limit |T_bar_i| <= 1 is
applied to the physics: whatever the controller demands, the vehicle gets the
clipped thrust.  Non-finite demands are treated as zero thrust, so a faulty
autopilot can never put NaN into the state.  The water surface (z = 0) is a
boundary: the trimmed-buoyant Falcon floats there when its thrusters are off.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uuv_core.config import Section
from uuv_core.falcon import Falcon, FalconParameters
from uuv_core.thrusters import saturate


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


class SimulatedFalcon:
    """True state of the vehicle and its time stepping."""

    def __init__(self, params: FalconParameters, p0: np.ndarray, v0: np.ndarray | None = None,
                 physics_dt: float = 0.01):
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

    def step(self, T_bar_demand: np.ndarray, duration: float) -> None:
        """Advance the physics by ``duration`` seconds with the demand held."""
        self.T_bar_applied = saturate(T_bar_demand)
        self.tau_applied = self.model.thrusters.forces(self.T_bar_applied)
        n = max(1, int(round(duration / self.physics_dt)))
        h = duration / n
        v_before = self.v
        for _ in range(n):
            self.p, self.v = self.model.rk4_step(self.p, self.v, self.tau_applied, h)
            if self.p[2] < 0.0:
                # the water surface: a positively buoyant vehicle floats there
                # (z = 0, no upward heave) instead of flying out of the water
                self.p[2] = 0.0
                self.v[2] = max(self.v[2], 0.0)
        self.v_dot = (self.v - v_before) / duration
        self.t += duration
