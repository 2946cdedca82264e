"""The geofence at work: the stored fence, its check at every control step,
the breach's report (STATUSTEXT, FENCE_STATUS) and which mode the breach
action asks for; the geometry is :mod:`autopilot.geofence`'s.

As PX4's navigator: the navigator owns the fence (PX4's Geofence), the
commander carries out the action (:meth:`FenceMonitor.check` returns the
mode, the core enters it through the commander's ``enter_mode`` in the same
control step, before the step's demand).  The action is taken when a breach
begins (the estimate leaves the fence) and the vehicle is armed; a pilot who
then takes another mode flies it (the action comes again with the next
breach, after the vehicle was back inside).  The check runs on the estimate
once it has converged.  docs/missions.md says what each GF_ parameter does.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.modes import Mode

from .geofence import Fence, trajectory_breach
from .vehicle_state import Outbox, VehicleState

_M = mavlink
_KIND = {_M.FENCE_BREACH_BOUNDARY: "boundary", _M.FENCE_BREACH_MINALT: "max depth"}
_ACTION_MODES = {"hold": Mode.HOLD, "surface": Mode.SURFACE}


class FenceMonitor:
    """The fence (``fence``; empty: none), the breach status FENCE_STATUS
    reports, and the per-step check.  ``settings()`` gives the present
    fence_enable, fence_action and fence_max_depth (GF_ENABLE, GF_ACTION,
    GF_MAX_DEPTH)."""

    def __init__(self, settings: Callable, state: VehicleState, outbox: Outbox):
        self.settings = settings
        self.state = state
        self.outbox = outbox
        self.fence = Fence()
        self.breach_type = _M.FENCE_BREACH_NONE
        self.breach_count = 0
        self.breach_time_ms = 0
        #: the last breach's type (FENCE_STATUS.breach_type keeps it once back inside)
        self.last_type = _M.FENCE_BREACH_NONE

    @property
    def active(self) -> bool:
        """A fence to check: enabled, and zones or a maximum depth."""
        st = self.settings()
        return bool(st.fence_enable) and (bool(self.fence.zones) or st.fence_max_depth > 0.0)

    def refusal(self, trajectory, fence: Fence | None = None) -> str:
        """Why ``trajectory`` (a mission's reference) leaves ``fence`` (the
        stored one if None) or goes below GF_MAX_DEPTH; "" if it stays inside."""
        fence = self.fence if fence is None else fence
        max_depth = self.settings().fence_max_depth
        if not fence.zones and max_depth <= 0.0:
            return ""
        hit = trajectory_breach(fence, trajectory, max_depth)
        if hit is None:
            return ""
        t, p = hit
        where = "goes below GF_MAX_DEPTH" if max_depth > 0.0 and p[2] > max_depth and not (
            fence.zones and fence.horizontal_breach(p[0], p[1])) else "leaves the geofence"
        return f"item {trajectory.current_seq(t)} {where}"

    def check(self, p: np.ndarray, converged: bool) -> Mode | None:
        """One control step on the estimated pose ``p``: the breach status
        updated (a change reported at once); the mode the breach action
        asks for when a breach begins armed, else None."""
        st = self.settings()
        breach = _M.FENCE_BREACH_NONE
        if st.fence_enable and converged:
            breach = self.fence.breach(float(p[0]), float(p[1]), float(p[2]), st.fence_max_depth)
        if breach == self.breach_type:
            return None
        began = self.breach_type == _M.FENCE_BREACH_NONE
        self.breach_type = breach
        mode = None
        if breach != _M.FENCE_BREACH_NONE:
            if began:
                self.breach_count += 1
            self.breach_time_ms = self._now_ms()
            self.last_type = breach
            action = st.fence_action
            if action != "none":
                self.outbox.status(_M.MAV_SEVERITY_CRITICAL, f"geofence breach: {_KIND[breach]}, {action}")
            if began and self.state.armed:
                mode = _ACTION_MODES.get(action)
        elif st.fence_action != "none":
            self.outbox.status(_M.MAV_SEVERITY_NOTICE, "geofence: back inside")
        self.outbox.to_gcs(self.status_message())
        return mode

    def clear_status(self) -> None:
        """A new fence: nothing breached so far (the count stays, as PX4's)."""
        if self.breach_type != _M.FENCE_BREACH_NONE:
            self.breach_type = _M.FENCE_BREACH_NONE
            self.outbox.to_gcs(self.status_message())

    def status_message(self):
        """FENCE_STATUS: breached now (1) or not, the breaches so far, the
        last one's type and time (ms of the autopilot's time since boot, the
        simulation time), the mitigation (none for none/report; the mode
        change is no velocity limit: unknown)."""
        mitigation = (_M.FENCE_MITIGATE_NONE if self.settings().fence_action in ("none", "report")
                      else _M.FENCE_MITIGATE_UNKNOWN)
        return _M.MAVLink_fence_status_message(int(self.breach_type != _M.FENCE_BREACH_NONE), self.breach_count,
                                               self.last_type, self.breach_time_ms, mitigation)

    def _now_ms(self) -> int:
        return int(self.state.time_usec // 1000) & 0xFFFFFFFF
