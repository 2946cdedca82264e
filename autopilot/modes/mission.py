"""MISSION (PX4 AUTO.MISSION, ArduSub AUTO): fly the uploaded mission.

Its reference is built at the first armed control step in the mode, from
where the vehicle is then (MIS_START); a mission left before its end resumes
where it was left (:meth:`~autopilot.navigator.Navigator.enter_mission`).
Its progress (items reached, gates) is the navigator's; at the end it holds
or, after a NAV_RETURN_TO_LAUNCH, surfaces.
"""
from __future__ import annotations

import numpy as np

from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.modes import Mode

from .base import AUTO, GUIDED, STABILIZE, FlightMode


class Mission(FlightMode):
    mode = Mode.MISSION
    flags = STABILIZE | GUIDED | AUTO
    refusal = mavlink.MAV_RESULT_FAILED  # something else (an upload) must come first

    def can_enter(self) -> str:
        return "" if self.ctx.navigator.mission.uploaded else "mission mode: no mission uploaded"

    def on_activation(self, capture: bool = True, restart: bool = False) -> None:
        if self.ctx.navigator.enter_mission(restart):
            self.ctx.flight.restart_controller()

    def on_inactivation(self) -> None:
        self.ctx.navigator.suspend()

    def on_active(self, dt: float) -> np.ndarray:
        nav, flight = self.ctx.navigator, self.ctx.flight
        if nav.mission.t0 is None:
            nav.start_mission_clock(flight.ekf.p)
            flight.restart_controller()
        demand = self.track()
        # reached only with the vehicle surely inside: the estimate 3 sigma within the radius
        margin = 3.0 * float(np.max(flight.ekf.position_std))
        after = nav.progress(nav.follow(self.ctx.state.t_path), flight.ekf.p, margin)
        if after == "return":
            self.ctx.switch(Mode.SURFACE, reason="mission complete")
        elif after is not None:
            self.ctx.switch(Mode.HOLD, reason="mission complete", capture=False)
        return demand

    def paused_reference(self) -> np.ndarray | None:
        return None if self.ctx.navigator.mission.t0 is None else super().paused_reference()
