"""The in-process closed loop: simulator library + autopilot library, no sockets.

The studies are the one place that composes the two (docs/architecture.md).
Each control period it does what the HIL programs do over MAVLink, in the
same order, with the autopilot's own control step
(:class:`autopilot.flight_control.FlightControl`, which the core runs too):

1. the simulator's sensors sample the true state (those due now);
2. the autopilot's EKF predicts over the last period with the generalised
   force applied over it, then takes the measurements (one batched update);
3. the controller computes the demanded thrust from the estimate;
4. the autopilot's actuator stage saturates it, the simulator applies it
   (and saturates again) and integrates the physics over the period.

:class:`AutopilotLoop` does the same one level up, with the autopilot's
core (:class:`autopilot.core.AutopilotCore`: mission, modes, failsafes,
re-engagement after a freewheel) in place of the bare estimator and
controller.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from autopilot.configuration import AutopilotConfig
from autopilot.core import AutopilotCore
from autopilot.flight_control import FlightControl
from autopilot.guidance import WaypointTrajectory
from autopilot.reference import Helix, Trajectory
from autopilot.vehicle_state import VehicleState
from gcs_tools.run_record import RunRecord
from gcs_tools.vehicle_link import helix_mission_items
from sim_vehicle.configuration import SimConfig
from uuv_core.config import Section
from uuv_core.geodesy import Origin
from uuv_core.helix import helix_waypoints
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.mission import MissionItem
from uuv_core.mavlink.modes import Mode
from uuv_core.thrusters import saturate

SCENARIOS = ("constrained", "noise")
#: AutopilotLoop's step (s, us): the simulator's and the autopilot's default dt
DT, DT_US = 0.02, 20_000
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
    # the autopilot's own control step: estimate, then track (autopilot/flight_control.py)
    state = VehicleState()
    flight = FlightControl(autopilot, state, controller_name)
    flight.restart_controller()

    n = steps + 1
    t_log = np.arange(n) * dt
    p_true = np.empty((n, 4))
    v_true = np.empty((n, 4))
    p_est = np.empty((n, 4))
    p_meas = np.full((n, 4), np.nan)
    v_c = np.empty((n, 4))
    T_dem = np.empty((n, 5))
    T_app = np.empty((n, 5))
    t_path = np.empty(n)
    p_ref = np.empty((n, 4))
    step_time = np.empty(n)

    for k in range(n):
        t = k * dt
        fresh = sensors.sample(t, vehicle.p, vehicle.v, vehicle.v_dot)
        # the prediction over the last period with the thrust applied over it, then the updates
        flight.estimate(dt if k else 0.0, fresh)
        for m in fresh:
            columns = _POSE_COLUMNS.get(m.kind)
            if columns is not None:
                p_meas[k, columns] = m.value
        p_est[k] = flight.ekf.p
        T_dem[k] = flight.track(t, trajectory)
        state.T_applied = applied = saturate(T_dem[k])
        step_time[k] = state.controller_us * 1e-6
        p_true[k] = vehicle.p
        v_true[k] = vehicle.v
        # the path time the controller tracked (behind t by a reference
        # governor's lag, autopilot/reference_governor.py)
        t_path[k] = state.t_path
        p_ref[k] = state.p_ref
        v_c[k] = state.v_c
        T_app[k] = applied
        if k == steps:
            break
        vehicle.step(applied, dt)
        if progress is not None and k % 50 == 0:
            progress(t)
    # what the mission asks for at each mission time, and the path the
    # controller tracked (late by a governor's lag)
    p_desired = desired_positions(desired, t_log)
    p_path = p_desired if np.array_equal(t_path, t_log) else p_ref
    lag = t_log - t_path
    extra = {"path_lag_final_s": float(lag[-1]), "path_lag_max_s": float(np.max(lag))}
    diagnostics = getattr(flight.controller, "diagnostics", None)
    if diagnostics is not None:
        extra.update(diagnostics())
    extra["estimator_counters"] = flight.ekf.counters
    return RunRecord(controller_name, scenario, t_log, p_true, p_desired, p_est, p_meas, v_c, v_true,
                     T_dem, T_app, step_time, extra, p_path=p_path)


def desired_positions(desired: Trajectory, t: np.ndarray) -> np.ndarray:
    """The desired pose p_d at each path time of ``t``, as rows: at once where
    the trajectory evaluates arrays (``positions``, the analytic helix), else
    sample by sample."""
    positions = getattr(desired, "positions", None)
    if positions is not None:
        return positions(t)
    return np.array([desired.sample(float(ti)).p for ti in t]).reshape(len(t), 4)


class AutopilotLoop:
    """The autopilot's core driven by the simulator library, as the lockstep
    link drives the program: one sensor batch per step, the reply applied
    over the next dt -- or, on a freewheel step, zero thrust and the step
    marked, as uuv-sim does (docs/hil_protocol.md).  The core's clock is the
    simulation's.  Its STATUSTEXTs are collected in ``texts``; ``log``: per
    step (mission time, true pose, demanded thrust, out of the loop or
    realigning)."""

    def __init__(self, noise: bool = False, seed: int = 7, overrides: tuple[str, ...] = ("mission.start=clock",),
                 sim_overrides: tuple[str, ...] = ()):
        self.k = 0
        # by default the paper's set-up: the helix on the clock from t = 0, the vehicle 10 m off it
        config = AutopilotConfig.from_section(Section.load("autopilot.toml").with_overrides(overrides))
        self.core = AutopilotCore(config, Origin.load(), clock=lambda: self.k * DT)
        self.texts: list[str] = []
        #: (simulation time, message, true pose, estimated pose) of each MISSION_ITEM_REACHED and MISSION_CURRENT
        self.mission_events: list[tuple] = []
        sim = SimConfig.load("sim.toml", sim_overrides)
        self.vehicle = sim.build_vehicle()
        self.sensors = sim.build_sensors(noise=noise, seed=seed)
        self.log: list[tuple] = []
        self.step()  # step 0: the simulator's first batch

    def step(self, freewheel: bool = False) -> None:
        """Deliver step k (``freewheel``: reached at zero thrust without the
        autopilot); the core's reply is what the next step applies."""
        core, v = self.core, self.vehicle
        fresh = self.sensors.sample(self.k * DT, v.p, v.v, v.v_dot)
        out = core.step(self.k * DT_US, DT if self.k else 0.0, fresh, freewheel)
        self.texts += out.statustexts
        for m in out.gcs:
            if m.get_type() in ("MISSION_ITEM_REACHED", "MISSION_CURRENT"):
                self.mission_events.append((self.k * DT, m, v.p.copy(), core.flight.ekf.p.copy()))
        self.reply = core.state.T_applied.copy()
        self.log.append((core.navigator.mission_time(), v.p.copy(), core.state.T_demand.copy(),
                         core.engagement.interrupted or core.navigator.realignment is not None))

    def advance(self, T_bar) -> None:
        self.vehicle.step(np.asarray(T_bar, dtype=float), DT)
        self.k += 1

    def run(self, steps: int) -> None:
        """Lockstep: each step integrated with the reply to the one before."""
        for _ in range(steps):
            self.advance(self.reply)
            self.step()

    def freewheel(self, steps: int) -> None:
        """The simulator went on without us for ``steps`` steps (our replies
        lost or late): zero thrust, each step marked.  Our (zero) reply to the
        last one is what the simulator resumes lockstep with."""
        for _ in range(steps):
            self.advance(np.zeros(5))
            self.step(freewheel=True)

    def freewheel_during_helix(self, at: float, steps: int) -> tuple[float, int]:
        """Fly the helix to mission time ``at``, then freewheel ``steps``
        steps: (mission time when the freewheel began, its first log row)."""
        self.start_helix()
        self.run(int(at / DT))
        paused_at, k0 = self.mission_time(), len(self.log)
        self.freewheel(steps)
        return paused_at, k0

    def peak_demand(self, since: int = 0) -> float:
        """The largest demanded |T_bar| in the log from row ``since`` on."""
        return max(float(np.max(np.abs(T))) for _, _, T, _ in self.log[since:])

    def start_helix(self) -> None:
        """Upload the helix as a ground station does, let the estimator
        converge, arm and start the mission."""
        core = self.core
        items = [MissionItem.from_message(m) for m in helix_mission_items(core.origin)]
        result, reason = core.upload_mission(items)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            raise RuntimeError(f"helix refused: {reason}")
        self.run(25)
        result, reason = core.commander.arm(True)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"arming refused: {reason}")
        core.commander.enter_mode(Mode.MISSION)

    def mission_time(self) -> float:
        return self.core.navigator.mission_time()

    def until_mission_complete(self, limit_s: float = 200.0) -> None:
        for _ in range(int(limit_s / DT)):
            if self.core.navigator.mission.complete:
                return
            self.run(1)
        raise RuntimeError(f"the mission did not complete; {self.texts[-8:]}")

    def tracking(self) -> float:
        """RMS 3-D error of the truth against the analytic helix over the
        last 50 s of the mission (steps in the loop only)."""
        helix = Helix()
        rows = [(t, p, T) for t, p, T, out in self.log if math.isfinite(t) and not out]
        t = np.array([r[0] for r in rows])
        e = np.array([helix.sample(ti).p[:3] - r[1][:3] for ti, r in zip(t, rows)])
        last = t >= t[-1] - 50.0
        return float(np.sqrt(np.mean(np.sum(e[last] ** 2, axis=1))))
