"""The navigator: the stored mission, the reference each mode tracks, and
the mission's progress.

The reference is a trajectory (:mod:`autopilot.reference`,
:mod:`autopilot.guidance`) with its own clock: ``t_ref = sim_time - t_ref0``.
HOLD holds a pose, SURFACE rises on a vertical line, MISSION flies the
uploaded mission from its first waypoint, its clock starting at the first
armed control step in the mode.  Pausing the reference (out of the loop, a
realignment) moves ``t_ref0`` on, so a mission resumes where it stopped, as
PX4 resumes a mission at its current item and ArduPilot's missions resume
(MIS_RESTART = 0).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.modes import Mode

from .configuration import RuntimeSettings
from .engagement import Engagement, Realignment
from .mission_plan import mission_to_trajectory
from .mission_protocol import MissionServer
from .reference import HoldPose, VerticalLine
from .vehicle_state import Outbox, VehicleState


@dataclass
class MissionState:
    items: list = field(default_factory=list)
    trajectory: object | None = None
    waypoint_seqs: list[int] = field(default_factory=list)
    waypoint_times: np.ndarray | None = None
    t0: float | None = None  #: simulation time the mission started
    next_waypoint: int = 0
    complete: bool = False
    #: the mission time at which a started mission was left (another mode, disarmed); None: not left
    paused_at: float | None = None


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
                                      max_items=settings.max_mission_items, on_error=self._refused)
        #: what the controller tracks, and the simulation time of its t = 0
        self.trajectory = None
        self.t_ref0 = 0.0
        #: a mission waiting, paused, for the vehicle to stop and face its path (autopilot/engagement.py)
        self.realignment: Realignment | None = None
        #: how far the path the controller tracks is behind t_ref (a reference governor's lag), s
        self.lag = 0.0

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

    def set_reference(self, mode: Mode, p: np.ndarray, capture: bool = True, restart: bool = False) -> bool:
        """The reference of ``mode`` from the estimated pose ``p``; True if
        the mode needs a fresh controller now.  HOLD holds ``p`` (or, with
        ``capture`` False, the last reference pose: a mission's end).
        MISSION resumes a mission left before its end at the mission time it
        was left (PX4 resumes at the current item; QGroundControl's
        *Continue Mission* is the same request as *Start Mission*), or
        starts it from the first item: a new or completed mission, or
        ``restart``."""
        s = self.state
        self.realignment = None  # a new reference: nothing left to resume
        self.lag = 0.0
        if mode is Mode.HOLD:
            hold = s.p_ref if (not capture and s.p_ref is not None) else p
            self.trajectory = HoldPose(tuple(float(x) for x in hold))
            self.t_ref0 = s.sim_time
            return True
        if mode is Mode.SURFACE:
            self.trajectory = VerticalLine(tuple(float(x) for x in p), 0.0, self.settings.default_vertical_speed)
            self.t_ref0 = s.sim_time
            return True
        if mode is Mode.MISSION:
            m = self.mission
            self.trajectory = m.trajectory
            if m.paused_at is not None and not m.complete and not restart and m.trajectory is not None:
                self.t_ref0 = m.t0 = s.sim_time - m.paused_at
                m.paused_at = None
                self.send_current()
                return True
            m.t0 = None  # starts at the next armed control step
            m.complete = False
            m.next_waypoint = 0
            m.paused_at = None
            return False
        self.trajectory = None  # MANUAL
        return False

    def hold_at(self, pose: tuple[float, float, float, float]) -> None:
        """The HOLD reference moved to ``pose``."""
        self.trajectory = HoldPose(tuple(float(x) for x in pose))
        self.t_ref0 = self.state.sim_time
        self.lag = 0.0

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

    def paused_reference(self) -> np.ndarray | None:
        """The pose the reference waits at while out of the loop (None: no reference)."""
        mode = self.state.mode
        if self.trajectory is None or mode is Mode.MANUAL or (mode is Mode.MISSION and self.mission.t0 is None):
            return None
        return self.trajectory.sample(self.t_path()).p

    # -- the mission -----------------------------------------------------------
    @property
    def in_mission(self) -> bool:
        """MISSION mode with the mission's clock running."""
        return self.state.mode is Mode.MISSION and self.mission.t0 is not None

    def mission_time(self) -> float:
        return self.state.sim_time - self.mission.t0 if self.in_mission else float("nan")

    def start_mission_clock(self) -> None:
        m = self.mission
        m.t0 = self.state.sim_time
        self.t_ref0 = self.state.sim_time
        self.lag = 0.0
        self.trajectory = m.trajectory
        self.send_current(m.waypoint_seqs[0] if m.waypoint_seqs else 0)
        self.outbox.status(mavlink.MAV_SEVERITY_INFO, "mission started")

    def progress(self, t_ref: float) -> bool:
        """MISSION_ITEM_REACHED and MISSION_CURRENT for the waypoints passed by
        ``t_ref``; True when the mission has just completed."""
        m = self.mission
        times = m.waypoint_times
        while m.next_waypoint < len(times) and t_ref >= times[m.next_waypoint] - 1e-9:
            self.missions.reached(m.waypoint_seqs[m.next_waypoint])
            m.next_waypoint += 1
            if m.next_waypoint < len(times):
                self.send_current(m.waypoint_seqs[m.next_waypoint])
        if t_ref >= m.trajectory.duration and not m.complete:
            m.complete = True
            self.send_current()
            self.outbox.status(mavlink.MAV_SEVERITY_INFO, "mission complete: holding")
            return True
        return False

    def mission_state(self) -> int:
        """MISSION_CURRENT.mission_state: NO_MISSION, NOT_STARTED (uploaded, not
        flown), ACTIVE (flying it), PAUSED (started, now out of MISSION mode,
        disarmed, out of the loop or realigning), COMPLETE."""
        m, s = self.mission, self.state
        if m.trajectory is None:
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
        m = self.mission
        if not m.waypoint_seqs:
            return 0
        return m.waypoint_seqs[min(m.next_waypoint, len(m.waypoint_seqs) - 1)]

    def plan(self, items, heading: float):
        """(trajectory, waypoint seqs) of a mission; ValueError if it cannot be flown.
        ``heading``: the vehicle's, from which the reference heading starts."""
        return mission_to_trajectory(items, self.origin, self.settings.default_speed,
                                     self.settings.default_vertical_speed, initial_heading=heading)

    def store(self, items, trajectory, seqs) -> None:
        self.mission = MissionState(list(items), trajectory, list(seqs), np.asarray(trajectory.waypoint_times))
        self.outbox.status(mavlink.MAV_SEVERITY_INFO, f"mission: {len(seqs)} waypoints, {trajectory.duration:.1f} s")

    def clear(self) -> None:
        self.mission = MissionState()

    def _refused(self, reason: str) -> None:
        """The mission server's refusals (a bad item, no space, another upload
        in progress, a timeout, a rejected whole mission) with their reasons."""
        self.outbox.status(mavlink.MAV_SEVERITY_WARNING, reason)
