"""OFFBOARD (PX4 OFFBOARD, ArduPilot GUIDED): follow the offboard
computer's setpoints (:mod:`autopilot.offboard`).

Entered only while setpoints come at more than 2 Hz; the reference moves
toward the last setpoint's position (stopping on it) or at its velocity,
with its heading to the setpoint's yaw or at its yaw rate, no faster than
MIS_SPEED (surge), SWAY_SPEED, MIS_VSPEED and the missions' turn rate and
acceleration (:mod:`autopilot.mission_trajectory`), so an unreachable
setpoint is approached, not stepped to.  An axis the setpoint leaves free is held.
COM_OF_LOSS_T after the last setpoint the mode of COM_OBL_RC_ACT is entered.
"""
from __future__ import annotations

import numpy as np

from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.modes import Mode

from ..mission_trajectory import ACCELERATION, TURN_RATE
from ..setpoint_shaper import SWAY_SPEED, YAW_ACCELERATION, Limits
from .assisted import start_shaper
from .base import AUTO, GUIDED, STABILIZE, FlightMode

#: COM_OBL_RC_ACT: the mode entered when the setpoints stop
LOSS_MODES = {"position": Mode.POSITION, "altitude": Mode.ALTITUDE, "manual": Mode.MANUAL,
              "return": Mode.SURFACE, "land": Mode.SURFACE, "hold": Mode.HOLD}


class Offboard(FlightMode):
    mode = Mode.OFFBOARD
    flags = STABILIZE | GUIDED | AUTO

    def can_enter(self) -> str:
        if self.ctx.offboard.streaming(self.ctx.clock()):
            return ""
        return "offboard: no setpoint stream above 2 Hz"

    def limits(self) -> Limits:
        st = self.ctx.settings()
        return Limits(st.default_speed, st.default_vertical_speed, TURN_RATE, ACCELERATION, YAW_ACCELERATION,
                      min(SWAY_SPEED, st.default_speed))

    def on_activation(self, capture: bool = True, restart: bool = False) -> None:
        self.shaper = start_shaper(self.ctx)

    def on_active(self, dt: float) -> np.ndarray | None:
        ctx, st = self.ctx, self.ctx.settings()
        stream = ctx.offboard
        if stream.timed_out(ctx.clock(), st.offboard_timeout):
            stream.lost = True
            ctx.status(mavlink.MAV_SEVERITY_WARNING, f"offboard setpoints lost: {st.offboard_action}")
            ctx.switch(LOSS_MODES[st.offboard_action], reason="offboard lost")
            return None
        setpoint = stream.setpoint
        limits = self.limits()
        self.shaper.step(dt, self.shaper.rate_toward(setpoint.target, limits, feedforward=setpoint.rate), limits)
        nav = ctx.navigator
        nav.trajectory = self.shaper.reference(nav.t_ref())
        return self.track()
