"""The in-process closed loop: simulator library + autopilot library, no sockets.

Only this study harness composes the two (DESIGN.md section 1).  Each control
period it does what the HIL programs do over MAVLink, in the same order:

1. the simulator's sensors sample the true state (those due now);
2. the autopilot's EKF takes the measurements (one batched update);
3. the controller computes the demanded thrust from the estimate;
4. the autopilot's actuator stage saturates it, the simulator applies it
   (and saturates again) and integrates the physics over the period;
5. the EKF predicts over the period with the applied generalised force.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from autopilot.configuration import AutopilotConfig
from autopilot.guidance import WaypointTrajectory, helix_waypoints
from autopilot.reference import Helix, Trajectory
from sim_vehicle.configuration import SimConfig
from uuv_core.config import Section
from uuv_core.thrusters import saturate

from .run_record import RunRecord

SCENARIOS = ("constrained", "noise")
#: where the raw pose measurements go in RunRecord.p_measured
_POSE_COLUMNS = {"position": slice(0, 2), "depth": slice(2, 3), "heading": slice(3, 4)}


@dataclass(frozen=True)
class HelixMission:
    """The helix as a waypoint mission plus its analytic definition."""

    helix: Helix
    waypoint_spacing: float

    @classmethod
    def from_config(cls, section: Section, duration: float) -> "HelixMission":
        start = section.vector("start", 4)
        helix = Helix(radius=section.number("radius", gt=0.0), omega=section.number("omega", gt=0.0),
                      climb_rate=section.number("climb_rate"), duration=duration, start=tuple(start))
        return cls(helix, section.number("waypoint_spacing", gt=0.0))

    def waypoint_trajectory(self) -> WaypointTrajectory:
        h = self.helix
        waypoints, speed = helix_waypoints(h.radius, h.omega, h.climb_rate, h.duration,
                                           spacing_s=self.waypoint_spacing, start=h.start)
        return WaypointTrajectory(waypoints, speed, initial_heading=h.start[3])


def fly_in_process(controller_name: str, scenario: str, autopilot: AutopilotConfig, sim: SimConfig,
                   trajectory: Trajectory, desired: Trajectory, duration: float,
                   progress: Callable[[float], None] | None = None, seed: int | None = None) -> RunRecord:
    """Fly one controller through one scenario; return the recorded time series."""
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; choose one of {', '.join(SCENARIOS)}")
    dt = autopilot.dt
    steps = int(round(duration / dt))
    vehicle = sim.build_vehicle()
    sensors = sim.build_sensors(noise=(scenario == "noise"), seed=seed)
    model = autopilot.model()
    controller = autopilot.build_controller(controller_name, model)
    ekf = autopilot.build_estimator(model)
    thrusters = model.thrusters

    n = steps + 1
    t_log = np.arange(n) * dt
    p_true = np.empty((n, 4))
    v_true = np.empty((n, 4))
    p_desired = np.empty((n, 4))
    p_est = np.empty((n, 4))
    p_meas = np.full((n, 4), np.nan)
    v_c = np.empty((n, 4))
    T_dem = np.empty((n, 5))
    T_app = np.empty((n, 5))
    step_time = np.empty(n)
    clock = time.perf_counter

    for k in range(n):
        t = k * dt
        fresh = sensors.sample(t, vehicle.p, vehicle.v, vehicle.v_dot)
        ekf.handle_all(fresh)
        for m in fresh:
            if m.kind in _POSE_COLUMNS:
                p_meas[k, _POSE_COLUMNS[m.kind]] = m.value
        p_hat, v_hat = ekf.p, ekf.v
        start = clock()
        out = controller.update(t, p_hat, v_hat, trajectory)
        step_time[k] = clock() - start
        applied = saturate(out.T_bar)
        p_true[k] = vehicle.p
        v_true[k] = vehicle.v
        p_desired[k] = desired.sample(t).p
        p_est[k] = p_hat
        v_c[k] = out.v_c
        T_dem[k] = out.T_bar
        T_app[k] = applied
        if k == steps:
            break
        vehicle.step(applied, dt)
        ekf.predict(dt, thrusters.forces(applied))
        if progress is not None and k % 50 == 0:
            progress(t)
    extra = {}
    counters = getattr(ekf, "counters", None)
    if counters is not None:
        extra["estimator_counters"] = counters
    return RunRecord(controller_name, scenario, t_log, p_true, p_desired, p_est, p_meas, v_c, v_true,
                     T_dem, T_app, step_time, extra)

