"""The control step: estimator, then the trajectory controller on the estimate.

:class:`FlightControl` owns the estimator (EKF) on the autopilot's model and
the running trajectory controller.  Each step it predicts the estimate over
the elapsed time with the thrust that was applied, fuses the step's
measurements, and computes the demanded thrust for a reference; the caller
(the core) decides which reference, and saturates the demand before it goes
to the thrusters.
"""
from __future__ import annotations

import time

import numpy as np

from .configuration import AutopilotConfig
from .trajectory_controller import WaterEstimate
from .vehicle_state import VehicleState


class FlightControl:
    def __init__(self, config: AutopilotConfig, state: VehicleState, controller: str | None = None):
        self.config = config
        self.state = state
        self.model = config.model()
        self.ekf = config.build_estimator(self.model)
        #: the controller's kind (None: the configured CTL_TYPE, followed when it changes)
        self.controller_name = controller
        self.controller = None

    def build_controller(self):
        """A fresh controller of the configured kind on the autopilot's model."""
        return self.config.build_controller(self.controller_name or self.config.controller, self.model)

    def restart_controller(self) -> None:
        self.controller = self.build_controller()

    def estimate(self, dt: float, measurements) -> None:
        """EKF predict over ``dt`` with the thrust applied over it, then the updates."""
        start = time.perf_counter()
        if dt > 0:
            self.ekf.predict(dt, self.model.thrusters.forces(self.state.T_applied))
        self.ekf.handle_all(measurements)
        self.state.estimator_us = (time.perf_counter() - start) * 1e6

    def predict_ahead(self, dt: float) -> None:
        """The next step's EKF prediction over ``dt`` with the thrust just
        applied, computed now (:meth:`FalconEKF.predict_ahead`): in lockstep,
        after the reply, while the simulator integrates that very thrust."""
        self.ekf.predict_ahead(dt, self.model.thrusters.forces(self.state.T_applied))

    def accepted(self) -> dict[str, int]:
        """Accepted updates so far per sensor the estimator needs to converge."""
        counters = self.ekf.counters
        return {name: int(counters[name]["accepted"]) for name in self.ekf.settings.converged_sensors}

    def track(self, t_ref: float, trajectory) -> np.ndarray:
        """The demanded thrust for ``trajectory`` at its time ``t_ref`` (non-finite -> 0)."""
        s = self.state
        start = time.perf_counter()
        self.controller.observe(WaterEstimate(self.ekf.current, self.ekf.disturbance))
        out = self.controller.update(t_ref, self.ekf.p, self.ekf.v, trajectory)
        s.controller_us = (time.perf_counter() - start) * 1e6
        s.v_c = out.v_c
        s.p_ref = out.reference.p
        s.t_path = out.reference.t
        s.path_lag = t_ref - out.reference.t
        s.p_mission = out.reference.p if s.path_lag == 0.0 else trajectory.sample(t_ref).p
        s.v_ref_world = out.reference.p_dot
        T_bar = out.T_bar
        return T_bar if np.isfinite(T_bar).all() else np.where(np.isfinite(T_bar), T_bar, 0.0)
