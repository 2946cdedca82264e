"""The pilot's sticks: MANUAL_CONTROL read by the convention ArduSub, PX4,
QGroundControl and MAVSDK share, and aged on the wall clock.

:class:`PilotInput` keeps the last MANUAL_CONTROL as normalised sticks and
says when they have gone stale (COM_RC_LOSS_T).  The modes that take sticks
(:mod:`autopilot.modes`) read :meth:`PilotInput.sticks`; Manual turns them
into forces, the pilot-assisted modes into rates of a reference.  No I/O.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: common.xml: an axis at INT16_MAX is unused
UNUSED = 32767
_RANGES = {"x": (-1000, 1000), "y": (-1000, 1000), "z": (0, 1000), "r": (-1000, 1000)}
_NEUTRAL = {"x": 0, "y": 0, "z": 500, "r": 0}


@dataclass(frozen=True)
class Sticks:
    """Normalised sticks, each in [-1, 1]: ``forward`` (x), ``right`` (y),
    ``up`` (z: +1 full up), ``yaw`` (r: +1 full clockwise seen from above)."""

    forward: float = 0.0
    right: float = 0.0
    up: float = 0.0
    yaw: float = 0.0

    def forces(self) -> np.ndarray:
        """The sticks as normalised generalised forces tau_bar = [surge,
        sway, heave, yaw] in the body frame (z down: full up is heave -1;
        a positive N is clockwise)."""
        return np.array([self.forward, self.right, -self.up, self.yaw])

    def without_deadzone(self, deadzone: float) -> "Sticks":
        """Each stick within ``deadzone`` of centre read as centred, the rest rescaled to reach 1."""
        def dz(s: float) -> float:
            if abs(s) <= deadzone:
                return 0.0
            return math.copysign((abs(s) - deadzone) / (1.0 - deadzone), s)
        return Sticks(dz(self.forward), dz(self.right), dz(self.up), dz(self.yaw))


NEUTRAL = Sticks()


class PilotInput:
    def __init__(self):
        self._sticks = NEUTRAL
        #: wall time of the last MANUAL_CONTROL (None: none yet)
        self.wall: float | None = None
        #: wall time of the last STATUSTEXT about a bad axis (at most one a second)
        self._warned_wall: float | None = None
        #: the input timed out (set by :meth:`sticks`, cleared by the next input)
        self.lost = False

    def set(self, x, y, z, r, wall: float) -> str | None:
        """Take one MANUAL_CONTROL's axes; the STATUSTEXT to send about bad
        axes, if one is due, else None.

        The convention (docs/ground_stations.md, "Joystick: MANUAL_CONTROL"):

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
          thrust in [0, 1] times 1000 (``Vehicle::sendJoystickDataThreadSafe``);
        * ``r`` yaw in [-1000, 1000], +1000 full **clockwise seen from above**
          (yaw right, heading increasing): PX4 takes ``r / 1000`` unchanged as
          its yaw stick, "positive yaw rotation, clockwise when seen top
          down" (mavlink_receiver.cpp ``handle_message_manual_control``,
          msg/ManualControlSetpoint.msg), ArduSub as its yaw channel ``r *
          rpyScale + 1500``, high = yaw right, and QGroundControl and MAVSDK
          send the stick's yaw times 1000 with no change of sign.  (common.xml's
          text, "counter-clockwise being 1000", is not what any of them does.)

        An axis at INT16_MAX (32767) is unused (common.xml) and neutral.  An
        axis out of its range, non-finite or not a number is neutral too, the
        other axes are still taken, and a WARNING naming it is due at most
        once a second (``wall``).  ``buttons`` is not read: the vehicle reports
        itself as PX4, so QGroundControl's PX4 plugin maps joystick buttons to
        its own actions (arm, modes) and sends those as commands; acting on
        the bits as well would do them twice.
        """
        values, bad = {}, []
        for name, value in zip("xyzr", (x, y, z, r)):
            lo, hi = _RANGES[name]
            number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
            if number and value == UNUSED:
                values[name] = _NEUTRAL[name]
            elif number and math.isfinite(value) and lo <= value <= hi:
                values[name] = float(value)
            else:
                values[name] = _NEUTRAL[name]
                bad.append(f"{name}={value}")
        self._sticks = Sticks(values["x"] / 1000.0, values["y"] / 1000.0, (values["z"] - 500.0) / 500.0,
                              values["r"] / 1000.0)
        self.wall = wall
        self.lost = False
        if not bad or (self._warned_wall is not None and wall - self._warned_wall < 1.0):
            return None
        self._warned_wall = wall
        return f"MANUAL_CONTROL bad {' '.join(bad)}: neutral"

    def sticks(self, wall: float, timeout: float) -> Sticks:
        """The sticks now: neutral before any input and once the last one is
        older than ``timeout`` seconds of the **wall** clock (COM_RC_LOSS_T;
        a ground station sends MANUAL_CONTROL on its own wall clock --
        QGroundControl at its joystick rate, MAVSDK when called -- so its age
        is judged on that clock whatever speed lockstep runs at).  Sets
        :attr:`lost` while the input is stale."""
        if self.wall is None:
            return NEUTRAL
        if wall - self.wall > timeout:
            self.lost = True
            return NEUTRAL
        return self._sticks
