"""The commander: arming, flight modes and the failsafes.

As PX4's commander, it owns the vehicle's status: whether it is armed, its
mode (one object per mode, :mod:`autopilot.modes`, the active one flying
each control step), and the failsafes that change them -- the sensor stream falling silent
(FS_SENS_TOUT: zero thrust) and the ground station's heartbeat lost
(FS_GCS_TOUT: FS_GCS_ACT continue, hold or surface).  Requests come as MAVLink
results: ACCEPTED, DENIED for what this vehicle cannot do, TEMPORARILY_REJECTED
for what waiting fixes, FAILED for what something else must come first for.
"""
from __future__ import annotations

import numpy as np

from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.modes import Mode

from .configuration import RuntimeSettings
from .engagement import Engagement
from .flight_control import FlightControl
from .modes import MODES, ModeContext
from .navigator import Navigator
from .offboard import OffboardInput
from .pilot import PilotInput
from .vehicle_state import Outbox, VehicleState


class Commander:
    def __init__(self, settings: RuntimeSettings, state: VehicleState, outbox: Outbox, flight: FlightControl,
                 navigator: Navigator, engagement: Engagement, clock, pilot: PilotInput, offboard: OffboardInput):
        self.settings = settings
        self.state = state
        self.outbox = outbox
        self.flight = flight
        self.navigator = navigator
        self.engagement = engagement
        self.clock = clock
        self.gcs_seen = False
        self.last_gcs_heartbeat: float | None = None
        self.gcs_lost = False
        context = ModeContext(state, flight, navigator, outbox, pilot, offboard, clock, lambda: self.settings,
                              self.enter_mode)
        #: one object per mode (autopilot/modes), and the one flown
        self.modes = {mode: cls(context) for mode, cls in MODES.items()}
        self.active = self.modes[state.mode]
        state.mode_flags = self.active.flags

    # -- modes -----------------------------------------------------------------
    def enter_mode(self, mode: Mode, reason: str = "", capture: bool = True, restart: bool = False) -> None:
        """Leave the active mode and enter ``mode`` (its reference from the
        current estimate; ``capture`` and ``restart`` as
        :meth:`FlightMode.on_activation`).  Re-entering the active mode
        (arming) refreshes its reference."""
        s = self.state
        previous = s.mode
        self.active.on_inactivation()
        self.active = self.modes[mode]
        s.mode, s.mode_flags = mode, self.active.flags
        self.active.on_activation(capture, restart)
        if previous is not mode:
            self.outbox.status(mavlink.MAV_SEVERITY_INFO, f"mode {mode.label}" + (f" ({reason})" if reason else ""))

    def set_mode_request(self, base_mode: int, custom_mode: int) -> tuple[int, str]:
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_DENIED, "mode: only custom modes (PX4 numbering) are supported"
        mode = Mode.from_custom(custom_mode)
        if mode is None:
            return mavlink.MAV_RESULT_DENIED, f"mode: unknown custom mode {custom_mode:#x}"
        if mode is not self.state.mode:
            target = self.modes[mode]
            reason = target.can_enter()
            if reason:
                return target.refusal, reason
            self.enter_mode(mode)
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def hold_at(self, pose: tuple[float, float, float, float], reason: str, speed: float | None = None) -> str:
        """HOLD at ``pose`` (a reposition) rather than where the vehicle is:
        flown there from the estimate along a limited path, at ``speed``
        (None: MIS_SPEED).  Returns why the path cannot be flown ("" when
        it is: then nothing changes)."""
        try:
            path = self.navigator.goto(pose, self.flight.ekf.p, speed)
        except ValueError as exc:
            return str(exc)
        self.enter_mode(Mode.HOLD, reason=reason)
        self.active.go_to(path)
        return ""

    # -- arming ----------------------------------------------------------------
    def arm(self, arm: bool, force: bool = False) -> tuple[int, str]:
        """Arm or disarm.  Disarming is always allowed; ``force`` arms
        without waiting for the estimator to converge (never without sensor
        data or out of the loop: no controller could run)."""
        s = self.state
        if not arm:
            self.active.on_inactivation()
            s.armed = False
            self.outbox.status(mavlink.MAV_SEVERITY_INFO, "disarmed")
            return mavlink.MAV_RESULT_ACCEPTED, ""
        if s.armed:
            return mavlink.MAV_RESULT_ACCEPTED, ""
        reason = self.arming_check(force)
        if reason:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, f"arming refused: {reason}"
        s.armed = True
        self.outbox.status(mavlink.MAV_SEVERITY_INFO, "armed")
        self.enter_mode(s.mode, reason="armed")  # a fresh reference from the current pose
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def arming_check(self, force: bool = False) -> str:
        """Why the vehicle cannot arm now ("" if it can)."""
        s = self.state
        if s.last_tick_wall is None or s.sensors_lost:
            return "no sensor data"
        if not self.flight.ekf.converged and not force:
            return "estimator not converged"
        if self.engagement.interrupted:
            return "simulator freewheeling without us"
        return self.active.can_enter()

    # -- failsafes ---------------------------------------------------------------
    def on_gcs_heartbeat(self) -> None:
        self.gcs_seen = True
        self.last_gcs_heartbeat = self.clock()
        if self.gcs_lost:
            self.gcs_lost = False
            self.outbox.status(mavlink.MAV_SEVERITY_NOTICE, "ground station link back")

    def sensors_timed_out(self, now: float) -> bool:
        """True once when the sensor stream has been silent for FS_SENS_TOUT:
        thrust zero, CRITICAL (the caller takes the vehicle out of the loop)."""
        s = self.state
        if s.last_tick_wall is None or s.sensors_lost or now - s.last_tick_wall <= self.settings.sensor_timeout:
            return False
        s.sensors_lost = True
        s.T_applied = np.zeros(5)
        s.T_demand = np.zeros(5)
        self.outbox.status(mavlink.MAV_SEVERITY_CRITICAL, "sensor stream lost: thrust zero")
        return True

    def check_gcs(self, now: float) -> None:
        """The ground-station failsafe: FS_GCS_ACT once the heartbeat is lost."""
        if not (self.gcs_seen and not self.gcs_lost and self.last_gcs_heartbeat is not None
                and now - self.last_gcs_heartbeat > self.settings.gcs_timeout):
            return
        self.gcs_lost = True
        action = self.settings.gcs_action
        self.outbox.status(mavlink.MAV_SEVERITY_CRITICAL, f"ground station lost: {action}")
        s = self.state
        if s.armed and action == "hold" and s.mode is not Mode.HOLD:
            self.enter_mode(Mode.HOLD, reason="ground station lost")
        elif s.armed and action == "surface" and s.mode is not Mode.SURFACE:
            self.enter_mode(Mode.SURFACE, reason="ground station lost")

    def system_status(self) -> int:
        s = self.state
        if s.sensors_lost or (s.armed and self.engagement.interrupted):
            return mavlink.MAV_STATE_CRITICAL
        if s.last_tick_wall is None:
            return mavlink.MAV_STATE_BOOT
        return mavlink.MAV_STATE_ACTIVE if s.armed else mavlink.MAV_STATE_STANDBY
