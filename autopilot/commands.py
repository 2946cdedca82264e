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
from uuv_core.mavlink.mission import MAX_SPEED
from uuv_core.mavlink.modes import ARDUSUB_MODES, Mode
from uuv_core.mavlink.protocol import MAX_MESSAGE_ID

from . import telemetry
from .commander import Commander
from .navigator import Navigator
from .streams import Telemetry
from .vehicle_state import Outbox

#: wall seconds within which a COMMAND_LONG retransmission is answered, not re-executed
COMMAND_REPEAT_WINDOW = 5.0
#: ARM_DISARM param2 that forces arming or disarming (common.xml)
FORCE_MAGIC = 21196.0
INT32_MAX = 2**31 - 1
NAN = float("nan")
#: commands a ground station sends to find out what the vehicle has: their refusals are not warnings
PROBES = frozenset({mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE,
                    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION})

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
        #: (command, params) -> (MAV_RESULT, reason), or None when it is not one of its commands: the
        #: commands of the core's own (storage and reboot, autopilot.persistence.Persistence.command)
        self.on_command = None

    def handle(self, msg) -> None:
        """One COMMAND_LONG / COMMAND_INT addressed to us (or broadcast)."""
        if msg.target_system not in (0, self.system_id) or msg.target_component not in (0, self.component_id):
            return  # not ours: the addressed component answers
        self.count += 1
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_LONG":
            p += [msg.param5, msg.param6, msg.param7]
            frame = mavlink.MAV_FRAME_GLOBAL
        else:
            # x, y: degE7 in a global frame, INT32_MAX for "not given"
            frame = msg.frame
            p += [NAN if msg.x == INT32_MAX else msg.x * 1e-7, NAN if msg.y == INT32_MAX else msg.y * 1e-7, msg.z]
        # NaN != NaN: compare the parameters' bit patterns, so that a
        # retransmission with NaN in its unused parameters is recognised too
        key = (msg.get_srcSystem(), msg.get_srcComponent(), msg.command, struct.pack("<7d", *p))
        last = self._last
        now = self.clock()
        if (getattr(msg, "confirmation", 0) > 0 and last is not None and last[0] == key
                and now - last[2] < COMMAND_REPEAT_WINDOW):
            self._ack(msg, last[1])
            return
        result, text = self.execute(msg.command, p, frame)
        self._last = (key, result, now)
        self._ack(msg, result)
        if text:
            # a probe's refusal (a message this vehicle does not have) is for
            # the log: ground stations probe at connect and speak warnings
            quiet = result == A or msg.command in PROBES
            self.outbox.status(mavlink.MAV_SEVERITY_INFO if quiet else mavlink.MAV_SEVERITY_WARNING, text)

    def _ack(self, msg, result: int) -> None:
        self.outbox.to_gcs(mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                               msg.get_srcComponent()))

    def execute(self, command: int, p: list, frame: int = mavlink.MAV_FRAME_GLOBAL) -> tuple[int, str]:
        """(MAV_RESULT, reason) of one command.  Each command reads only the
        parameters common.xml defines for it; what it leaves undefined or
        reserved may hold anything (MAVSDK sends NaN, QGroundControl 0)."""
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            # param1: 0 disarm, 1 arm; param2: 21196 forces it, anything else (0, NaN) does not
            arm = whole(p[0], 0, 1)
            if arm is None:
                return D, "arm: param1 must be 0 (disarm) or 1 (arm)"
            return self.commander.arm(bool(arm), force=p[1] == FORCE_MAGIC)
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            # param1: MAV_MODE flags; param2: custom mode (PX4: main mode); param3: custom sub mode (NaN: 0)
            base, main = whole(p[0], 0, 255), whole(p[1], 0, 2**32 - 1)
            sub = 0 if _unset(p[2]) else whole(p[2], 0, 255)
            if base is None or main is None or sub is None:
                return D, "mode: parameters must be whole mode numbers"
            return self.commander.set_mode_request(base, do_set_mode_custom(main, sub))
        if command == mavlink.MAV_CMD_MISSION_START:
            # param1: first item, param2: last item (NaN: the defaults, 0 and the last)
            mission = self.navigator.mission
            if not mission.uploaded:
                return F, "mission start: no mission uploaded"
            first = 0.0 if _unset(p[0]) else p[0]
            last = -1.0 if _unset(p[1]) else p[1]
            if not (math.isfinite(first) and math.isfinite(last)):
                return D, "mission start: non-finite parameters"
            if first != 0.0 or (last not in (0.0, -1.0) and last < len(mission.items) - 1):
                return D, "mission start: only the whole mission (first item 0) is supported"
            self.commander.enter_mode(Mode.MISSION, reason="mission start", restart=True)
            return A, ""
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:  # no parameters
            if not self.commander.state.armed:
                return F, "surface: not armed"
            self.commander.enter_mode(Mode.SURFACE, reason="return to launch")
            return A, ""
        if command == mavlink.MAV_CMD_DO_REPOSITION:
            return self.reposition(p, frame)
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            # param1: message id; param2: interval (us, -1 off, 0 default); param3-7 not used here
            msg_id = whole(p[0], 0, MAX_MESSAGE_ID)
            if msg_id is None or not math.isfinite(p[1]):
                return D, "message interval: bad message id or interval"
            return self.telemetry.set_interval(msg_id, p[1])
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            # param1: message id; param2-7 message-specific (none of ours takes any)
            msg_id = whole(p[0], 0, MAX_MESSAGE_ID)
            if msg_id is None:
                return D, "request message: bad message id"
            return self.telemetry.request(msg_id)
        if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self.telemetry.request(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        if command == mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            self.outbox.to_gcs(telemetry.protocol_version())
            return A, ""
        answer = self.on_command(command, p) if self.on_command is not None else None
        return answer if answer is not None else (U, "")

    def reposition(self, p: list, frame: int) -> tuple[int, str]:
        """MAV_CMD_DO_REPOSITION: go to a position (param5-7: latitude,
        longitude, altitude; NaN keeps the current one) and hold there with a
        heading (param4, rad; NaN keeps the current one), along a limited path
        (from rest to rest, no faster than param1 m/s when it is above 0,
        else MIS_SPEED, as PX4 reads it).  QGroundControl's "Pause" is a reposition with every
        position NaN: hold where the vehicle is.  param3 (loiter radius) has
        no meaning for a vehicle that holds a pose; param2 (flags) is
        accepted as given."""
        if not self.commander.state.armed:
            return F, "reposition: not armed"
        if frame not in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                         mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            return D, f"reposition: frame {frame} not supported (use a global frame)"
        values = p[3:7]
        if any(not _unset(v) and not math.isfinite(v) for v in values):
            return D, "reposition: non-finite yaw or position"
        # param1 > 0 sets the speed; -1, 0 (QGroundControl's unused parameters) and NaN keep the default, as PX4
        speed = p[0] if (math.isfinite(p[0]) and p[0] > 0.0) else None
        if speed is not None and speed > MAX_SPEED:
            return D, f"reposition: speed {speed:g} m/s out of range (-1: the default)"
        lat, lon, alt = p[4], p[5], p[6]
        if not _unset(lat) and not -90.0 <= lat <= 90.0 or not _unset(lon) and not -180.0 <= lon <= 180.0:
            return D, "reposition: latitude or longitude out of range"
        pose = [float(x) for x in self.commander.flight.ekf.p]
        origin = self.navigator.origin
        if not (_unset(lat) or _unset(lon)):
            north, east, _ = origin.to_local(lat, lon, origin.altitude)
            pose[0], pose[1] = north, east
        if not _unset(alt):
            relative = frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            pose[2] = max(0.0, -alt if relative else origin.altitude - alt)
        if not _unset(p[3]):
            # radians, as PX4's navigator reads it and MAVSDK's goto_location sends it
            # (common.xml's text says degrees; QGroundControl sends NaN)
            pose[3] = float(p[3])
        error = self.commander.hold_at(tuple(pose), reason="reposition", speed=speed)
        return (D, f"reposition: {error}") if error else (A, "")


def _unset(value) -> bool:
    """A parameter left at its default: NaN (common.xml: NaN for optional parameters)."""
    return isinstance(value, float) and math.isnan(value)


def whole(value: float, lo: int, hi: int) -> int | None:
    """A command parameter that carries an integer (a mode number, a message
    id) as that integer; None if it is not a whole number within [lo, hi]."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value == math.floor(value)
            and lo <= value <= hi):
        return None
    return int(value)


def do_set_mode_custom(param2: int, param3: int) -> int:
    """The custom_mode meant by MAV_CMD_DO_SET_MODE's param2/param3.

    PX4 tools (MAVSDK, MAVProxy for a PX4 vehicle) send the main mode in
    param2 and the sub mode in param3; ArduPilot-style tools send the whole
    custom mode in param2, and tools that number a submarine's modes as
    ArduSub does send ArduSub's number with param3 = 0.  A PX4 main mode of
    ours is read as PX4's (3 is POSCTL, not ArduSub's AUTO); other numbers
    with param3 = 0 as ArduSub's.
    """
    if param2 >= 1 << 16:
        return param2  # a whole custom_mode
    if Mode.from_px4(param2, param3) is not None or not (param3 == 0 and param2 in ARDUSUB_MODES):
        return (param2 << 16) | (param3 << 24)
    return param2
