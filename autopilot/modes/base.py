"""What every flight mode is: PX4's ``NavigatorMode`` in Python.

A mode is one small class that owns its reference and its conditions:

* :meth:`FlightMode.can_enter` -- why it cannot be entered now ("" if it
  can), answered to the ground station as MAV_RESULT_TEMPORARILY_REJECTED;
* :meth:`FlightMode.on_activation` -- entered: set up the reference;
* :meth:`FlightMode.on_active` -- one armed control step in the loop: the
  demanded thrust (normalised, before the last saturation), or a switch to
  another mode through :meth:`ModeContext.switch`;
* :meth:`FlightMode.on_inactivation` -- left: keep what a return needs.

The modes share plain data through a :class:`ModeContext` (the vehicle's
state, the flight control, the navigator's reference and mission, the
pilot's and the offboard computer's inputs), and never send: they write to
the outbox.  The table that maps the wire's modes (PX4's main and sub mode
numbers, :class:`uuv_core.mavlink.modes.Mode`) to these classes is in
:mod:`autopilot.modes`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.modes import Mode

from ..configuration import RuntimeSettings
from ..flight_control import FlightControl
from ..navigator import Navigator
from ..offboard import OffboardInput
from ..pilot import PilotInput, Sticks
from ..vehicle_state import Outbox, VehicleState

#: HEARTBEAT.base_mode flags of a mode that takes the sticks, of one that
#: stabilises, of one that follows a reference of its own (PX4's
#: get_mavlink_navigation_mode)
MANUAL_INPUT = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
STABILIZE = mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
GUIDED = mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
AUTO = mavlink.MAV_MODE_FLAG_AUTO_ENABLED


@dataclass
class ModeContext:
    """What the modes read and drive.  ``switch(mode, reason, capture)``
    changes the mode (the commander's :meth:`~autopilot.commander.Commander.enter_mode`);
    ``settings()`` is the present [failsafe]/[mission]/[manual]/[offboard]
    settings (a parameter set replaces them)."""

    state: VehicleState
    flight: FlightControl
    navigator: Navigator
    outbox: Outbox
    pilot: PilotInput
    offboard: OffboardInput
    clock: Callable[[], float]
    settings: Callable[[], RuntimeSettings]
    switch: Callable[..., None]

    def status(self, severity: int, text: str) -> None:
        self.outbox.status(severity, text)

    def sticks(self) -> Sticks | None:
        """The pilot's sticks now (neutral before any input or once stale,
        COM_RC_LOSS_T).  When they have just gone stale: a WARNING, and with
        NAV_RCL_ACT hold or surface that mode is entered and None returned
        (the new mode flies this step)."""
        st = self.settings()
        was_lost = self.pilot.lost
        sticks = self.pilot.sticks(self.clock(), st.manual_timeout)
        if self.pilot.lost and not was_lost:
            self.status(mavlink.MAV_SEVERITY_WARNING, f"manual control lost: {st.manual_action}")
            if st.manual_action != "neutral":
                self.switch(Mode.HOLD if st.manual_action == "hold" else Mode.SURFACE, reason="manual control lost")
                return None
        return sticks

    @property
    def p(self) -> np.ndarray:
        """The estimated pose."""
        return self.flight.ekf.p


class FlightMode:
    """One flight mode.  Subclasses set :attr:`mode` and their HEARTBEAT
    flags, and override the hooks they need."""

    mode: Mode
    #: HEARTBEAT.base_mode flags (beyond CUSTOM_MODE_ENABLED and SAFETY_ARMED)
    flags: int = STABILIZE | GUIDED
    #: the controller tracks the navigator's reference in this mode
    tracks_reference: bool = True
    #: the MAV_RESULT of a refused entry (:meth:`can_enter`): waiting fixes it
    refusal: int = mavlink.MAV_RESULT_TEMPORARILY_REJECTED

    def __init__(self, ctx: ModeContext):
        self.ctx = ctx

    def can_enter(self) -> str:
        """Why the mode cannot be entered now ("" if it can)."""
        return ""

    def on_activation(self, capture: bool = True, restart: bool = False) -> None:
        """Entered (or re-entered by arming): set up the reference from the
        estimate.  ``capture`` False: from the last reference pose instead
        (a mission's end); ``restart``: a mission from its first item."""

    def on_active(self, dt: float) -> np.ndarray | None:
        """One armed control step in the loop, ``dt`` s of simulation time
        after the last: the demanded thrust T_bar; None if the mode has
        switched to another without a demand (the new one flies the step)."""
        raise NotImplementedError

    def on_inactivation(self) -> None:
        """Left for another mode, or disarmed."""

    def paused_reference(self) -> np.ndarray | None:
        """The pose the reference waits at while out of the loop (None: no reference)."""
        nav = self.ctx.navigator
        return None if nav.trajectory is None else nav.trajectory.sample(nav.t_path()).p

    def track(self) -> np.ndarray:
        """The controller's demand for the navigator's reference at its time."""
        nav, flight = self.ctx.navigator, self.ctx.flight
        if flight.controller is None:
            flight.restart_controller()
        return flight.track(nav.t_ref(), nav.trajectory)
