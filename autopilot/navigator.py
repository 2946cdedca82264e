"""The navigator: the stored mission, the reference each mode tracks, and
the mission's progress.

The reference is a trajectory (:mod:`autopilot.reference`,
:mod:`autopilot.mission_trajectory`) with its own clock: ``t_ref = sim_time -
t_ref0``.  Each mode (:mod:`autopilot.modes`) sets the reference it flies
(:meth:`Navigator.set_trajectory`); MISSION's is the uploaded mission.  The mission's reference is built when it starts, at
the first armed control step in the mode, from where the vehicle is then
(MIS_START).  The mission is checked whole at upload, built from a start on
its first waypoint.  Pausing the reference (out of the loop, a realignment,
a gate the vehicle has not reached) moves ``t_ref0`` on, so a mission
resumes where it stopped, as PX4 resumes a mission at its current item and
ArduPilot's missions resume (MIS_RESTART = 0).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.modes import Mode

from .configuration import RuntimeSettings
from .engagement import Engagement, Realignment
from .fence_monitor import FenceMonitor
from .geofence import FenceError, read_fence
from .mission_items import MissionSteps, mission_steps
from .mission_trajectory import MissionTrajectory, build_goto, build_mission
from .mission_protocol import MissionServer
from .vehicle_state import Outbox, VehicleState


@dataclass
class MissionState:
    items: list = field(default_factory=list)
    #: the uploaded mission as steps (None: no mission)
    steps: MissionSteps | None = None
    #: the reference of the mission being flown (built at its start)
    trajectory: MissionTrajectory | None = None
    t0: float | None = None  #: simulation time the mission started
    next_checkpoint: int = 0
    current: int = 0  #: the seq MISSION_CURRENT reports
    complete: bool = False
    #: the mission time at which a started mission was left (another mode, disarmed); None: not left
    paused_at: float | None = None

    @property
    def uploaded(self) -> bool:
        return self.steps is not None


class Navigator:
    def __init__(self, settings: RuntimeSettings, origin: Origin, state: VehicleState, outbox: Outbox,
                 engagement: Engagement, clock, on_upload, system_id: int, component_id: int):
        self.settings = settings
        self.origin = origin
        self.state = state
        self.outbox = outbox
        self.engagement = engagement
        self.mission = MissionState()
        #: the mission protocol; ``on_upload(items) -> (MAV_MISSION_RESULT, reason)`` decides on a complete upload
        self.missions = MissionServer(outbox.to_gcs, clock, on_upload, system_id, component_id,
                                      max_items=settings.max_mission_items, on_error=self._refused,
                                      on_fence=self.upload_fence)
        #: the geofence (PX4's navigator owns it; the commander takes its action)
        self.fence = FenceMonitor(lambda: self.settings, state, outbox)
        #: what the controller tracks, and the simulation time of its t = 0
        self.trajectory = None
        self.t_ref0 = 0.0
        #: a mission waiting, paused, for the vehicle to stop and face its path (autopilot/engagement.py)
        self.realignment: Realignment | None = None
        #: how far the path the controller tracks is behind t_ref (a reference governor's lag), s
        self.lag = 0.0
        self._last_progress = 0.0  #: simulation time of the last progress()

    # -- the reference -------------------------------------------------------
    def t_ref(self) -> float:
        return self.state.sim_time - self.t_ref0

    def t_path(self) -> float:
        """The path time: t_ref less the lag of the last tracked step."""
        return self.t_ref() - self.lag

    def follow(self, t_path: float) -> float:
        """The controller tracked the path at ``t_path`` (its reference
        governor may run the path late); returns it."""
        self.lag = max(0.0, self.t_ref() - t_path)
        return t_path

    def rebase(self) -> None:
        """A fresh controller resumes the path where the old one was: the
        reference clock is moved back by the lag."""
        self.t_ref0 += self.lag
        if self.mission.t0 is not None:
            self.mission.t0 += self.lag
        self.lag = 0.0

    def set_trajectory(self, trajectory) -> None:
        """Track ``trajectory`` from now on its own clock (a mode's new
        reference: nothing is left to resume or realign)."""
        self.realignment = None
        self.lag = 0.0
        self.trajectory = trajectory
        self.t_ref0 = self.state.sim_time

    def enter_mission(self, restart: bool = False) -> bool:
        """MISSION's reference: True if a mission left before its end
        resumes now at the mission time it was left (PX4 resumes at the
        current item; QGroundControl's *Continue Mission* is the same request
        as *Start Mission*); False if it starts from the first item at the
        next armed control step (a new or completed mission, or ``restart``)."""
        m = self.mission
        self.realignment = None
        self.lag = 0.0
        if m.paused_at is not None and not m.complete and not restart and m.trajectory is not None:
            self.trajectory = m.trajectory
            self.t_ref0 = m.t0 = self.state.sim_time - m.paused_at
            m.paused_at = None
            self.send_current()
            return True
        m.t0 = None
        m.trajectory = self.trajectory = None
        m.complete = False
        m.next_checkpoint = 0
        m.paused_at = None
        return False

    def goto(self, pose: tuple[float, float, float, float], start: np.ndarray,
             speed: float | None = None) -> MissionTrajectory:
        """The path to ``pose`` from the estimated pose ``start``, limited
        (:func:`~autopilot.mission_trajectory.build_goto`, at ``speed`` or
        MIS_SPEED), then held there; ValueError if it cannot be flown."""
        st = self.settings
        return build_goto([float(x) for x in start], [float(x) for x in pose], speed or st.default_speed,
                          st.default_vertical_speed, st.acceptance_radius)

    def suspend(self) -> None:
        """The mission flown is being left (a mode change, disarming): keep
        its mission time for a resumption."""
        m = self.mission
        if self.in_mission and not m.complete and m.paused_at is None:
            m.paused_at = self.t_path()

    def pause(self, seconds: float) -> None:
        """Stop the reference clock for ``seconds`` of simulation time."""
        self.t_ref0 += seconds
        if self.mission.t0 is not None:
            self.mission.t0 += seconds

    # -- the mission -----------------------------------------------------------
    @property
    def in_mission(self) -> bool:
        """MISSION mode with the mission's clock running."""
        return self.state.mode is Mode.MISSION and self.mission.t0 is not None

    def mission_time(self) -> float:
        """Mission time for scoring: from the start of the first planned leg
        (NaN before it, e.g. on the leg from the vehicle to the first waypoint)."""
        if not self.in_mission:
            return float("nan")
        t = self.state.sim_time - self.mission.t0 - self.mission.trajectory.t_start
        return t if t >= 0.0 else float("nan")

    def start_mission_clock(self, pose: np.ndarray) -> None:
        """Build the mission's reference from the vehicle's estimated ``pose`` and start its clock."""
        m = self.mission
        m.trajectory = build_mission(m.steps, [float(x) for x in pose], self.settings.mission_start == "vehicle")
        m.t0 = self.state.sim_time
        m.next_checkpoint = 0
        m.current = m.trajectory.current_seq(0.0)
        self.t_ref0 = self.state.sim_time
        self.lag = 0.0
        self.trajectory = m.trajectory
        self._last_progress = self.state.sim_time
        self.send_current()
        self.outbox.status(mavlink.MAV_SEVERITY_INFO, "mission started"
                           + (" from the vehicle" if self.settings.mission_start == "vehicle" else " on the clock"))

    def progress(self, t_path: float, p: np.ndarray, margin: float = 0.0) -> str | None:
        """The mission's progress at path time ``t_path`` with the vehicle's
        estimated pose ``p``: MISSION_ITEM_REACHED for each checkpoint once
        the path has got there with the vehicle inside its radius (the
        estimate ``margin`` inside -- the estimate's uncertainty, so that the
        vehicle itself is inside; a timed one: once the path has got there), MISSION_CURRENT when the item changes, the
        reference held at a gate the vehicle has not reached
        (:mod:`autopilot.mission_trajectory`).  Returns what follows a
        mission that has just completed ("hold" or "return"), else None."""
        m, traj = self.mission, self.mission.trajectory
        cps = traj.checkpoints
        waited = self.state.sim_time - self._last_progress
        self._last_progress = self.state.sim_time
        if traj.gate is not None:
            self.pause(max(0.0, waited))  # the clock stood still at the gate
        self._update_current(t_path)
        while m.next_checkpoint < len(cps):
            k = m.next_checkpoint
            cp = cps[k]
            # the reference has got there and the vehicle is inside the radius (a timed item: the reference only)
            reached = t_path >= cp.t - 1e-9 and (
                cp.p is None or float(np.linalg.norm(p[:3] - cp.p)) + margin <= cp.radius)
            if reached:
                if cp.report:
                    self.missions.reached(cp.seq)
                m.next_checkpoint += 1
                traj.gate = None
                self._update_current(t_path)  # the next item is current before it can be reached
                continue
            if cp.gated:
                if t_path >= cp.t - 1e-9:
                    traj.gate = cp.t  # wait here for the vehicle
            elif k + 1 < len(cps) and t_path >= cps[k + 1].t - 1e-9:
                m.next_checkpoint += 1  # on the clock: passed without the vehicle
                self._update_current(t_path)
                continue
            break
        if m.next_checkpoint >= len(cps) and t_path >= traj.duration and not m.complete and traj.end != "loiter":
            m.complete = True
            self.send_current()
            self.outbox.status(mavlink.MAV_SEVERITY_INFO, "mission complete: " +
                               ("return" if traj.end == "return" else "holding"))
            return traj.end
        return None

    def _update_current(self, t_path: float) -> None:
        """MISSION_CURRENT when the item being flown changes: the next one to
        reach (PX4's current item); after the last, the mission's timeline."""
        m, traj = self.mission, self.mission.trajectory
        cps = traj.checkpoints
        seq = (cps[m.next_checkpoint].seq if m.next_checkpoint < len(cps)
               else traj.current_seq(min(t_path, traj.gate) if traj.gate is not None else t_path))
        if seq != m.current:
            m.current = seq
            self.send_current()

    def mission_state(self) -> int:
        """MISSION_CURRENT.mission_state: NO_MISSION, NOT_STARTED (uploaded, not
        flown), ACTIVE (flying it), PAUSED (started, now out of MISSION mode,
        disarmed, out of the loop or realigning), COMPLETE."""
        m, s = self.mission, self.state
        if not m.uploaded:
            return mavlink.MISSION_STATE_NO_MISSION
        if m.complete:
            return mavlink.MISSION_STATE_COMPLETE
        if m.t0 is None:
            return mavlink.MISSION_STATE_NOT_STARTED
        if s.mode is Mode.MISSION and s.armed and self.realignment is None and not self.engagement.interrupted:
            return mavlink.MISSION_STATE_ACTIVE
        return mavlink.MISSION_STATE_PAUSED

    def send_current(self, seq: int | None = None) -> None:
        """MISSION_CURRENT with the mission's state; mission_mode 1 in MISSION mode, 2 otherwise."""
        if seq is None:
            seq = self.current_seq()
        mode = 1 if self.state.mode is Mode.MISSION else 2
        self.missions.send_current(seq, self.mission_state(), mode)

    def current_seq(self) -> int:
        return self.mission.current

    def plan(self, items) -> MissionSteps:
        """The steps of a mission, checked by building its reference from a
        start on its first waypoint; ValueError if it cannot be flown or
        leaves the geofence (PX4's feasibility check)."""
        st = self.settings
        steps = mission_steps(items, self.origin, (st.default_speed, st.default_vertical_speed,
                                                   st.default_vertical_speed), st.acceptance_radius)
        outside = self.fence.refusal(self.reference_of(steps))
        if outside:
            raise ValueError(outside)
        return steps

    def reference_of(self, steps: MissionSteps) -> MissionTrajectory:
        """The reference :meth:`plan` checks a mission by: built from a start on its first waypoint."""
        first = next((s.p for s in steps.steps if s.p is not None and np.all(np.isfinite(s.p))), np.zeros(3))
        try:
            return build_mission(steps, [*first, 0.0], from_vehicle=True)
        except ValueError as exc:
            raise ValueError(f"mission cannot be flown: {exc}") from None

    def upload_fence(self, items) -> tuple[int, str]:
        """A complete fence upload (the mission server's ``on_fence``; empty:
        clear): read, and the stored mission checked against it."""
        try:
            fence = read_fence(items, self.origin)
        except FenceError as exc:
            return exc.result, str(exc)
        if self.mission.steps is not None:
            outside = self.fence.refusal(self.reference_of(self.mission.steps), fence)
            if outside:
                return mavlink.MAV_MISSION_ERROR, f"fence: mission {outside}"
        self.fence.fence = fence
        self.fence.clear_status()
        self.outbox.status(mavlink.MAV_SEVERITY_INFO, f"geofence: {len(fence.zones)} zones" if items
                           else "geofence cleared")
        return mavlink.MAV_MISSION_ACCEPTED, ""

    def store(self, items, steps: MissionSteps) -> None:
        self.mission = MissionState(list(items), steps)
        self.mission.current = steps.steps[0].seq
        navigation = len(steps.steps)
        self.outbox.status(mavlink.MAV_SEVERITY_INFO, f"mission: {len(items)} items, {navigation} steps")
        if steps.skipped:
            listed = ", ".join(str(q) for q in steps.skipped[:6]) + (" ..." if len(steps.skipped) > 6 else "")
            self.outbox.status(mavlink.MAV_SEVERITY_NOTICE, f"no camera/servo: skip {listed}"[:50])

    def clear(self) -> None:
        self.mission = MissionState()

    def _refused(self, reason: str) -> None:
        """The mission server's refusals (a bad item, no space, another upload
        in progress, a timeout, a rejected whole mission) with their reasons."""
        self.outbox.status(mavlink.MAV_SEVERITY_WARNING, reason)
