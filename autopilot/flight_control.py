"""The control step: estimator, then the trajectory controller on the estimate.

:class:`FlightControl` owns the estimator (EKF) on the autopilot's model and
the running trajectory controller.  Each step it predicts the estimate over
the elapsed time with the thrust that was applied, fuses the step's
measurements, and computes the demanded thrust for a reference; the caller
(the core) decides which reference, and saturates the demand before it goes
to the thrusters.
"""
from __future__ import annotations

import math
import time

import numpy as np

from .configuration import AutopilotConfig
from .vehicle_state import VehicleState


class FlightControl:
    def __init__(self, config: AutopilotConfig, state: VehicleState):
        self.config = config
        self.state = state
        self.model = config.model()
        self.ekf = config.build_estimator(self.model)
        self.controller = None
        #: the pilot's last MANUAL_CONTROL as normalised generalised forces
        #: tau_bar = [surge, sway, heave (NED, + down), yaw (+ clockwise)] in
        #: [-1, 1] (:meth:`set_manual`), and the wall time it came
        self.manual_input = np.zeros(4)
        self.manual_input_wall: float | None = None
        #: wall time of the last STATUSTEXT about a bad axis (at most one a second)
        self.manual_warned_wall: float | None = None
        #: the input timed out (set by :meth:`manual_demand`, cleared by the next input)
        self.manual_lost = False

    def build_controller(self):
        """A fresh controller of the configured kind on the autopilot's model."""
        return self.config.build_controller(self.config.controller, self.model)

    def restart_controller(self) -> None:
        self.controller = self.build_controller()

    def estimate(self, dt: float, measurements) -> None:
        """EKF predict over ``dt`` with the thrust applied over it, then the updates."""
        start = time.perf_counter()
        if dt > 0:
            self.ekf.predict(dt, self.model.thrusters.forces(self.state.T_applied))
        self.ekf.handle_all(measurements)
        self.state.estimator_us = (time.perf_counter() - start) * 1e6

    def predict_ahead(self, dt: float) -> None:
        """The next step's EKF prediction over ``dt`` with the thrust just
        applied, computed now (:meth:`FalconEKF.predict_ahead`): in lockstep,
        after the reply, while the simulator integrates that very thrust."""
        self.ekf.predict_ahead(dt, self.model.thrusters.forces(self.state.T_applied))

    def accepted(self) -> dict[str, int]:
        """Accepted updates so far per sensor the estimator needs to converge."""
        counters = self.ekf.counters
        return {name: int(counters[name]["accepted"]) for name in self.ekf.settings.converged_sensors}

    def track(self, t_ref: float, trajectory) -> np.ndarray:
        """The demanded thrust for ``trajectory`` at its time ``t_ref`` (non-finite -> 0)."""
        s = self.state
        start = time.perf_counter()
        observe = getattr(self.controller, "observe_current", None)
        if observe is not None:
            observe(self.ekf.current)
        observe = getattr(self.controller, "observe_disturbance", None)
        if observe is not None:
            observe(self.ekf.disturbance)
        out = self.controller.update(t_ref, self.ekf.p, self.ekf.v, trajectory)
        s.controller_us = (time.perf_counter() - start) * 1e6
        s.v_c = out.v_c
        s.p_ref = out.reference.p
        s.t_path = out.reference.t
        s.path_lag = t_ref - out.reference.t
        s.p_mission = out.reference.p if s.path_lag == 0.0 else trajectory.sample(t_ref).p
        s.v_ref_world = out.reference.p_dot
        return np.where(np.isfinite(out.T_bar), out.T_bar, 0.0)

    def set_manual(self, x, y, z, r, wall: float) -> str | None:
        """Take one MANUAL_CONTROL's axes as the pilot's demand; the STATUSTEXT
        to send about bad axes, if one is due, else None.

        The convention is the one ArduSub, PX4, QGroundControl and MAVSDK
        share (docs/ground_stations.md, "Joystick: MANUAL_CONTROL"):

        * ``x`` forward (+1000 full ahead), ``y`` right (+1000 full to
          starboard), each in [-1000, 1000];
        * ``z`` vertical, in [0, 1000]: 500 neutral, 1000 full **up**, 0 full
          down.  ArduSub sets its throttle channel to ``z * throttleScale +
          throttleBase`` (1500 at z = 500) and high throttle climbs
          (ArduSub/joystick.cpp ``transform_manual_control_to_rc_override``);
          PX4 reads z in [0, 1000] as throttle -1..1, +1 up
          (msg/ManualControlSetpoint.msg); MAVSDK's
          ``set_manual_control_input(x, y, z, r)`` takes z in [0, 1] and sends
          ``z * 1000`` (manual_control_impl.cpp); QGroundControl sends its
          thrust in [0, 1] times 1000 (``Vehicle::sendJoystickDataThreadSafe``).
          NED's z is down, so full up is heave force -1;
        * ``r`` yaw in [-1000, 1000], +1000 full **clockwise seen from above**
          (yaw right, heading increasing): PX4 takes ``r / 1000`` unchanged as
          its yaw stick, "positive yaw rotation, clockwise when seen top
          down" (mavlink_receiver.cpp ``handle_message_manual_control``,
          msg/ManualControlSetpoint.msg), ArduSub as its yaw channel ``r *
          rpyScale + 1500``, high = yaw right, and QGroundControl and MAVSDK
          send the stick's yaw times 1000 with no change of sign.  (common.xml's
          text, "counter-clockwise being 1000", is not what any of them does.)
          A positive yaw moment N in this body frame (z down) is clockwise.

        An axis at INT16_MAX (32767) is unused (common.xml) and neutral.  An
        axis out of its range, non-finite or not a number is neutral too, the
        other axes are still taken, and a WARNING naming it is due at most
        once a second (``wall``).  ``buttons`` is not read: the vehicle reports
        itself as PX4, so QGroundControl's PX4 plugin maps joystick buttons to
        its own actions (arm, modes) and sends those as commands; acting on
        the bits as well would do them twice.
        """
        unused = 32767
        ranges = {"x": (-1000, 1000), "y": (-1000, 1000), "z": (0, 1000), "r": (-1000, 1000)}
        neutral = {"x": 0, "y": 0, "z": 500, "r": 0}
        values, bad = {}, []
        for name, value in zip("xyzr", (x, y, z, r)):
            lo, hi = ranges[name]
            number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
            if number and value == unused:
                values[name] = neutral[name]
            elif number and math.isfinite(value) and lo <= value <= hi:
                values[name] = float(value)
            else:
                values[name] = neutral[name]
                bad.append(f"{name}={value}")
        self.manual_input = np.array([values["x"] / 1000.0, values["y"] / 1000.0,
                                      (500.0 - values["z"]) / 500.0, values["r"] / 1000.0])
        self.manual_input_wall = wall
        self.manual_lost = False
        if not bad or (self.manual_warned_wall is not None and wall - self.manual_warned_wall < 1.0):
            return None
        self.manual_warned_wall = wall
        return f"MANUAL_CONTROL bad {' '.join(bad)}: neutral"

    def manual_demand(self, wall: float, timeout: float) -> np.ndarray:
        """The pilot's input through the allocator (T_bar = B_bar^+ tau_bar,
        eq. 8); zero thrust (neutral sticks) before any input and once the
        last one is older than ``timeout`` seconds of the **wall** clock
        (COM_RC_LOSS_T): a ground station sends MANUAL_CONTROL on its own
        wall clock (QGroundControl at its joystick rate, MAVSDK when
        called), so its age is judged on that clock whatever speed lockstep
        runs at.
        Sets :attr:`manual_lost` while the input is stale."""
        if self.manual_input_wall is None:
            return np.zeros(5)
        if wall - self.manual_input_wall > timeout:
            self.manual_lost = True
            return np.zeros(5)
        return self.model.B_bar_pinv @ self.manual_input
