"""COMMAND_LONG and COMMAND_INT: each command executed once and answered
with COMMAND_ACK, refusals with their reason (STATUSTEXT).

Results as common.xml defines them: UNSUPPORTED for an unknown command;
DENIED for invalid parameters (non-finite, not a whole number where one is
meant, out of range, or a value this vehicle does not support);
TEMPORARILY_REJECTED when waiting fixes it (arming before the estimator
converged); FAILED when something else must be done first (no mission
uploaded, not armed).  A retransmission (``confirmation`` > 0) of the
command just executed is answered again, not executed twice: a lost
COMMAND_ACK must not restart a mission.
"""
from __future__ import annotations

import math
import struct

from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.modes import ARDUSUB_MODES, Mode
from uuv_core.mavlink.protocol import MAX_MESSAGE_ID

from . import telemetry
from .commander import Commander
from .navigator import Navigator
from .streams import Telemetry
from .vehicle_state import Outbox

#: wall seconds within which a COMMAND_LONG retransmission is answered, not re-executed
COMMAND_REPEAT_WINDOW = 5.0

A, D, T, U, F = (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                 mavlink.MAV_RESULT_UNSUPPORTED, mavlink.MAV_RESULT_FAILED)


class Commands:
    def __init__(self, commander: Commander, navigator: Navigator, telemetry_: Telemetry, outbox: Outbox, clock,
                 system_id: int, component_id: int):
        self.commander = commander
        self.navigator = navigator
        self.telemetry = telemetry_
        self.outbox = outbox
        self.clock = clock
        self.system_id, self.component_id = system_id, component_id
        self.count = 0
        self._last: tuple | None = None  # (key, result, wall time) of the last command executed

    def handle(self, msg) -> None:
        """One COMMAND_LONG / COMMAND_INT addressed to us (or broadcast)."""
        if msg.target_system not in (0, self.system_id) or msg.target_component not in (0, self.component_id):
            return  # not ours: the addressed component answers
        self.count += 1
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_LONG":
            p += [msg.param5, msg.param6, msg.param7]
        else:
            p += [msg.x, msg.y, msg.z]
        # NaN != NaN: compare the parameters' bit patterns, so that a
        # retransmission with NaN in its unused parameters is recognised too
        key = (msg.get_srcSystem(), msg.get_srcComponent(), msg.command, struct.pack("<7d", *p))
        last = self._last
        now = self.clock()
        if (getattr(msg, "confirmation", 0) > 0 and last is not None and last[0] == key
                and now - last[2] < COMMAND_REPEAT_WINDOW):
            self._ack(msg, last[1])
            return
        result, text = self.execute(msg.command, p)
        self._last = (key, result, now)
        self._ack(msg, result)
        if text:
            self.outbox.status(mavlink.MAV_SEVERITY_WARNING if result != A else mavlink.MAV_SEVERITY_INFO, text)

    def _ack(self, msg, result: int) -> None:
        self.outbox.to_gcs(mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                               msg.get_srcComponent()))

    def execute(self, command: int, p: list) -> tuple[int, str]:
        """(MAV_RESULT, reason) of one command."""
        finite = all(isinstance(x, (int, float)) and math.isfinite(x) for x in p[:2])
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if not finite or p[0] not in (0.0, 1.0):
                return D, "arm: param1 must be 0 or 1"
            return self.commander.arm(p[0] == 1.0)
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            base, main, sub = whole(p[0], 0, 255), whole(p[1], 0, 2**32 - 1), whole(p[2], 0, 255)
            if base is None or main is None or sub is None:
                return D, "mode: parameters must be whole mode numbers"
            return self.commander.set_mode_request(base, do_set_mode_custom(main, sub))
        if command == mavlink.MAV_CMD_MISSION_START:
            mission = self.navigator.mission
            if mission.trajectory is None:
                return F, "mission start: no mission uploaded"
            if not finite:
                return D, "mission start: non-finite parameters"
            if p[0] != 0.0 or (p[1] not in (0.0, -1.0) and p[1] < len(mission.items) - 1):
                return D, "mission start: only the whole mission (first item 0) is supported"
            self.commander.enter_mode(Mode.MISSION, reason="mission start")
            return A, ""
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if not self.commander.state.armed:
                return F, "surface: not armed"
            self.commander.enter_mode(Mode.SURFACE, reason="return to launch")
            return A, ""
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = whole(p[0], 0, MAX_MESSAGE_ID)
            if msg_id is None or not math.isfinite(p[1]):
                return D, "message interval: bad message id or interval"
            return self.telemetry.set_interval(msg_id, p[1])
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            msg_id = whole(p[0], 0, MAX_MESSAGE_ID)
            if msg_id is None:
                return D, "request message: bad message id"
            return self.telemetry.request(msg_id)
        if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.outbox.to_gcs(telemetry.autopilot_version(self.telemetry.uid))
            return A, ""
        return U, ""


def whole(value: float, lo: int, hi: int) -> int | None:
    """A command parameter that carries an integer (a mode number, a message
    id) as that integer; None if it is not a whole number within [lo, hi]."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value == math.floor(value)
            and lo <= value <= hi):
        return None
    return int(value)


def do_set_mode_custom(param2: int, param3: int) -> int:
    """The custom_mode meant by MAV_CMD_DO_SET_MODE's param2/param3.

    PX4 tools (MAVSDK) send the main mode in param2 and the sub mode in
    param3; ArduPilot-style tools send the whole custom mode in param2, and
    MAVProxy, seeing MAV_TYPE_SUBMARINE, uses ArduSub's numbers ("mode AUTO"
    = 3).  An ArduSub number with param3 = 0 is read as ArduSub's: the one
    clash is 3, PX4's POSCTL (sub mode 0), which a submarine ground station
    does not send -- MAVSDK's missions use AUTO (4) / MISSION (4).
    """
    if param3 == 0 and param2 in ARDUSUB_MODES:
        return param2
    if param2 >= 1 << 16:
        return param2  # a whole custom_mode
    return (param2 << 16) | (param3 << 24)
