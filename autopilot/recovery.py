"""Out of the loop and back: what the vehicle does about an interruption.

:mod:`autopilot.engagement` keeps the books (when the autopilot is out of
the loop, when the estimate is fresh again); this module acts on them.  Out
of the loop the thrust is zero, no controller runs and the reference waits.
Back in the loop the controller starts fresh, and the mission goes on at
once if flying it ahead on the model stays clear of the thrust limit, is
realigned first (stop, face the path) otherwise, and is given up for a hold
after more than FS_RESUME_T out of the loop, as PX4 and ArduSub leave a
vehicle in its failsafe mode until the operator re-engages the mission.
"""
from __future__ import annotations

import numpy as np

from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.modes import Mode

from .commander import Commander
from .configuration import AutopilotConfig
from .engagement import (PREDICTED_PEAK_LIMIT, REALIGN_TIMEOUT, Engagement, Interruption, Realignment,
                         predicted_peak, realigned, rest_point)
from .flight_control import FlightControl
from .navigator import Navigator
from .reference import HoldPose
from .vehicle_state import Outbox, VehicleState


class Recovery:
    def __init__(self, config: AutopilotConfig, state: VehicleState, outbox: Outbox, engagement: Engagement,
                 flight: FlightControl, navigator: Navigator, commander: Commander, clock):
        self.config = config
        self.state = state
        self.outbox = outbox
        self.engagement = engagement
        self.flight = flight
        self.navigator = navigator
        self.commander = commander
        self.clock = clock

    def interrupt(self, reason: str, restart: bool = False) -> bool:
        """Out of the loop from this step; True if a new episode starts.  A
        realignment in progress is dropped: the re-engagement decides afresh."""
        self.state.T_applied = np.zeros(5)
        self.navigator.realignment = None
        return self.engagement.interrupt(reason, self.clock(), self.state.sim_time, self.flight.accepted(), restart)

    def supervise(self, dt: float, freewheel: bool) -> None:
        """A step while out of the loop: pause the reference by it, or re-engage."""
        pause, engage = self.engagement.step(dt, freewheel, self.flight.accepted(), self.flight.ekf.converged)
        self.navigator.pause(pause)
        if engage:
            self.re_engage(self.engagement.end())
            if self.navigator.realignment is not None:
                self.navigator.pause(max(0.0, dt) - pause)  # a realigning step does not run the mission

    def re_engage(self, it: Interruption) -> None:
        """Back in the loop with a fresh estimate and a fresh controller (the
        integral sliding surface on s = 0, no adaptive term)."""
        s, nav, flight = self.state, self.navigator, self.flight
        out = f"{it.paused:.1f} s"
        controlled = s.armed and self.commander.active.tracks_reference
        if it.restart:
            if controlled:
                # a new vehicle: the old reference means nothing to it
                self.commander.enter_mode(Mode.HOLD, reason="simulator restart")
            self.outbox.status(mavlink.MAV_SEVERITY_NOTICE, "estimator converged: control back")
            return
        if not controlled:
            self.outbox.status(mavlink.MAV_SEVERITY_NOTICE, f"in the loop again after {out}")
            return
        mission = nav.in_mission
        if mission and it.paused > self.config.runtime.resume_limit:
            self.commander.enter_mode(Mode.HOLD, reason=f"{out} out of the loop")
            self.outbox.status(mavlink.MAV_SEVERITY_WARNING, f"mission paused {out}: holding")
            return
        nav.rebase()
        flight.restart_controller()
        if mission and self.config.controller != "mpc":
            t_ref = nav.t_ref()
            peak = predicted_peak(flight.build_controller(), flight.model, flight.ekf.p, flight.ekf.v,
                                  nav.trajectory, t_ref, self.config.dt)
            if not peak <= PREDICTED_PEAK_LIMIT:
                # resuming from this state would take the thrusters to their
                # limit: stop and face the path first, the reference paused
                psi_d = float(nav.trajectory.sample(t_ref).p[3])
                x, y, z = rest_point(flight.ekf.p, flight.ekf.v, self.config.sliding_mode.lam)
                nav.realignment = Realignment((x, y, z, psi_d), s.sim_time)
                self.outbox.status(mavlink.MAV_SEVERITY_NOTICE, f"control back after {out}: realigning")
                return
        what = "mission" if mission else s.mode.label
        self.outbox.status(mavlink.MAV_SEVERITY_NOTICE, f"control back after {out}: {what} resumed")

    def realign_demand(self) -> np.ndarray | None:
        """The demand while a mission realigns (None: realigned, or given up
        for a hold; the caller goes on with the mode's own reference)."""
        s, nav, flight = self.state, self.navigator, self.flight
        r = nav.realignment
        if realigned(flight.ekf.v, float(flight.ekf.p[3]), r.hold[3]):
            nav.realignment = None
            nav.rebase()
            flight.restart_controller()  # from rest, on heading: a mission start
            self.outbox.status(mavlink.MAV_SEVERITY_NOTICE,
                               f"realigned in {s.sim_time - r.since_sim:.1f} s: mission resumed")
            return None
        if s.sim_time - r.since_sim > REALIGN_TIMEOUT:
            nav.realignment = None
            self.commander.enter_mode(Mode.HOLD, reason="realignment timed out")
            self.outbox.status(mavlink.MAV_SEVERITY_WARNING, "mission paused: not realigned, holding")
            return None
        return flight.track(s.sim_time - r.since_sim, HoldPose(r.hold))
