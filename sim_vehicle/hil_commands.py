"""What the simulator reads from the HIL link (docs/hil_protocol.md).

:func:`interpret` turns a message into a thruster :class:`Command`
(HIL_ACTUATOR_CONTROLS, SERVO_OUTPUT_RAW from port 0, RC_CHANNELS_OVERRIDE
for us), :data:`CONTACT` (a HEARTBEAT that is not a ground station's) or None
(of no concern, or our own identity: an echo or an impostor);
:func:`answers` says whether a command is the reply for a step;
:class:`LatestCommand` is real time's most recent command and whether it is
stale.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uuv_core.mavlink.hil import NUM_THRUSTERS, PWM_HALF_RANGE, PWM_NEUTRAL, PWM_UNUSED
from uuv_core.mavlink.link import mavlink
from uuv_core.thrusters import saturate

__all__ = ["CONTACT", "Command", "LatestCommand", "answers", "interpret", "pwm_to_thrust"]

#: what a HEARTBEAT from an autopilot means: someone to step for
CONTACT = "contact"


@dataclass(frozen=True)
class Command:
    """A thruster command from the wire, already saturated (finite, |T| <= 1)."""

    source: str  #: "hil", "servo" or "rc"
    T_bar: np.ndarray
    time_usec: int | None  #: the step it answers (None for RC_CHANNELS_OVERRIDE)


def pwm_to_thrust(values) -> np.ndarray:
    """ArduSub-style PWM (us) to T_bar; 0 and 65535 (unused) -> 0."""
    out = np.zeros(NUM_THRUSTERS)
    for i, raw in enumerate(list(values)[:NUM_THRUSTERS]):
        pwm = int(raw)
        if pwm in PWM_UNUSED:
            continue
        out[i] = (pwm - PWM_NEUTRAL) / PWM_HALF_RANGE
    return saturate(out)


def interpret(msg, system_id: int, component_id: int) -> Command | str | None:
    """What a message means to the simulator ``system_id``/``component_id``:
    a :class:`Command`, :data:`CONTACT`, or None (ignored)."""
    if (msg.get_srcSystem(), msg.get_srcComponent()) == (system_id, component_id):
        return None  # our own identity: an echo or an impostor
    kind = msg.get_type()
    if kind == "HIL_ACTUATOR_CONTROLS":
        controls = np.zeros(NUM_THRUSTERS)
        given = [float(c) for c in list(msg.controls)[:NUM_THRUSTERS]]
        controls[:len(given)] = given
        armed = bool(int(msg.mode) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        T_bar = saturate(controls) if armed else np.zeros(NUM_THRUSTERS)
        return Command("hil", T_bar, int(msg.time_usec))
    if kind == "SERVO_OUTPUT_RAW":
        if int(msg.port) != 0:
            return None
        T_bar = pwm_to_thrust([msg.servo1_raw, msg.servo2_raw, msg.servo3_raw, msg.servo4_raw, msg.servo5_raw])
        return Command("servo", T_bar, int(msg.time_usec))
    if kind == "RC_CHANNELS_OVERRIDE":
        if int(msg.target_system) not in (0, system_id):
            return None
        T_bar = pwm_to_thrust([msg.chan1_raw, msg.chan2_raw, msg.chan3_raw, msg.chan4_raw, msg.chan5_raw])
        return Command("rc", T_bar, None)
    if kind == "HEARTBEAT":
        return None if int(msg.type) == mavlink.MAV_TYPE_GCS else CONTACT
    return None


def answers(cmd: Command, usec: int) -> bool:
    """``cmd`` is the reply for the step stamped ``usec`` (SERVO_OUTPUT_RAW
    carries its low 32 bits)."""
    if cmd.source == "servo":
        return cmd.time_usec == (usec & 0xFFFFFFFF)
    return cmd.time_usec == usec


class LatestCommand:
    """Real time: the most recent command, taken while it is at most
    ``timeout`` (wall s) old; after that zero thrust, said once per silence."""

    def __init__(self, timeout: float):
        self.timeout = timeout
        self._latest: tuple[np.ndarray, float] | None = None  # (T_bar, wall)
        self.silent = False

    def take(self, cmd: Command, now: float) -> bool:
        """Hold ``cmd`` from ``now``; True if it ends a silence."""
        self._latest = (cmd.T_bar, now)
        ended, self.silent = self.silent, False
        return ended

    def fresh(self, now: float) -> bool:
        return self._latest is not None and now - self._latest[1] <= self.timeout

    def thrust(self, now: float, alive_since: float) -> tuple[np.ndarray, float | None]:
        """The thrust to step with now, and the length of the silence (s) if
        one starts now (None otherwise); ``alive_since``: when the autopilot
        was last heard, if no command came yet."""
        if self.fresh(now):
            return self._latest[0], None
        since = self._latest[1] if self._latest is not None else alive_since
        if not self.silent and now - since > self.timeout:
            self.silent = True
            return np.zeros(NUM_THRUSTERS), now - since
        return np.zeros(NUM_THRUSTERS), None
