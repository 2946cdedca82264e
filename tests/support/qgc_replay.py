"""QGroundControl's side of the wire for a PX4 vehicle, replayed with pymavlink.

Each method does what a QGroundControl routine sends and checks, read from
its source (mavlink/qgroundcontrol, PX4 firmware plugin):

* :meth:`QgcReplay.request_message` -- ``Vehicle::requestMessage``:
  COMMAND_LONG MAV_CMD_REQUEST_MESSAGE(id, param2..7 = 0); the message
  counts only after an ACCEPTED COMMAND_ACK; any other result is silent.
* :meth:`QgcReplay.load_parameters` -- ``ParameterManager``:
  PARAM_REQUEST_LIST to MAV_COMP_ID_ALL, missing indices re-read one by one
  with PARAM_REQUEST_READ; every value read through ``mavlink_param_union_t``
  (:func:`param_union_value`: byte-wise, the PX4 plugin translates nothing).
* :meth:`QgcReplay.set_parameter` -- ``ParameterManager::_mavlinkParamSet``:
  PARAM_SET written byte-wise, confirmed by a PARAM_VALUE with the same name,
  type and value; sent at most 3 times.
* :meth:`QgcReplay.download` / :meth:`QgcReplay.upload` -- ``PlanManager``:
  MISSION_REQUEST_LIST, MISSION_COUNT, MISSION_REQUEST_INT per item,
  MISSION_ACK; MISSION_COUNT, answering MISSION_REQUEST(_INT) with
  MISSION_ITEM_INT (current = seq 0), done on MISSION_ACK ACCEPTED after
  every item was requested.
* :func:`plan_mission_items` -- ``MissionController`` loading a .plan file
  and ``PlanManager::writeMissionItems`` for PX4
  (``sendHomePositionToVehicle()`` false): the planned home position is not
  sent, the items are numbered from 0.
* :meth:`QgcReplay.set_flight_mode` -- ``Vehicle::setFlightMode`` and
  ``FirmwarePlugin::_setFlightModeAndValidate``: SET_MODE with the last
  HEARTBEAT's base_mode plus CUSTOM_MODE_ENABLED, confirmed only by a
  HEARTBEAT showing the mode, polled 13 x 100 ms per try, 3 tries.
* :meth:`QgcReplay.select_flight_mode` -- the Fly view's flight-mode menu
  (``FlightModeIndicator.qml``: ``activeVehicle.flightMode = modelData``),
  which is ``Vehicle::setFlightMode`` once: ``PX4FirmwarePlugin::setFlightMode``
  gives base_mode CUSTOM_MODE_ENABLED and the whole custom_mode (main << 16 |
  sub << 24) of the name; ``Vehicle::setFlightMode`` keeps the rest of the
  last HEARTBEAT's base_mode (SAFETY_ARMED when armed) and, since the PX4
  plugin does not override ``MAV_CMD_DO_SET_MODE_is_supported()`` (false),
  sends SET_MODE, not COMMAND_LONG DO_SET_MODE.  No retry, no timeout: the
  menu shows the new mode when a HEARTBEAT carries it (``_handleHeartbeat``
  -> ``flightModeChanged``).  PX4 turns a SET_MODE into
  VEHICLE_CMD_DO_SET_MODE with ``from_external`` (mavlink_receiver.cpp
  ``handle_message_set_mode``), so it answers with COMMAND_ACK(DO_SET_MODE);
  QGroundControl has no command pending for it and only logs it.
  :data:`PX4_MENU_MODES` is the menu ``PX4FirmwarePlugin::flightModes`` shows
  a vehicle that is neither fixed wing nor multirotor (a submarine): every
  mode with canBeSet.
* :meth:`QgcReplay.joystick` -- an enabled, calibrated joystick
  (:class:`QgcJoystick`): ``Joystick::run`` polls every 2 ms
  (``min(1000 / _maxAxisFrequencyHz 200, 1000 / _maxButtonFrequencyHz 50) / 2``,
  integer ms) and ``Joystick::_handleAxis`` sends once more than
  ``1000 / _axisFrequencyHz`` = 40 ms (integer) have elapsed, with
  ``_axisFrequencyHz`` = ``_defaultAxisFrequencyHz`` = 25 Hz (Joystick.cc;
  the "Message frequency" setting): about 24 MANUAL_CONTROL a second
  (every 41-43 ms), whatever the sticks do, armed or not.  The sticks are
  the calibrated axes ``_adjustRange`` returns, each in [-1, 1] (pitch
  forward, roll right, yaw right, throttle up positive: the default
  gamepad calibration reverses SDL's axes 1 and 3); with the default
  settings (no exponential, accumulator or circle correction,
  ThrottleModeDownZero) the throttle becomes ``(throttle + 1) / 2`` in
  [0, 1] (:func:`manual_control_axes`), and
  ``Vehicle::sendJoystickDataThreadSafe`` sends MANUAL_CONTROL(target =
  the vehicle's id, x = pitch * 1000, y = roll * 1000, z = thrust * 1000,
  r = yaw * 1000, each ``static_cast<int16_t>`` of a float product,
  buttons = the pressed bits (none), buttons2 = 0, enabled_extensions = 0:
  the gimbal and aux axes are NaN with manual-control extensions off).
* :meth:`QgcReplay.arm_and_validate` -- ``FirmwarePlugin::_armVehicleAndValidate``:
  COMPONENT_ARM_DISARM(1, params 2-7 = 0) once, then 10 x 100 ms for an
  armed HEARTBEAT.
* :meth:`QgcReplay.start_mission` -- ``PX4FirmwarePlugin::startMission``:
  Mission mode, then arm; no MAV_CMD_MISSION_START.
* :class:`QgcComponentInformation` -- ``ComponentInformationManager`` and
  ``FTPManager::download``: COMPONENT_METADATA (else COMPONENT_INFORMATION),
  the general metadata and the files it lists over MAVLink FTP (OpenFileRO,
  BurstReadFile, ReadFile for the holes, ResetSessions).
"""
from __future__ import annotations

import json
import math
import socket
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uuv_core.mavlink.fields import decode_text
from uuv_core.mavlink.link import mavlink, mavutil

#: QGroundControl's own identity on the wire (MAVLinkProtocol defaults)
QGC_SYSTEM_ID = 255
QGC_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER

#: PX4FirmwarePlugin's mode names by the whole custom_mode (main << 16 | sub << 24)
PX4_MODES = {
    0x00010000: "Manual", 0x00020000: "Altitude", 0x00030000: "Position", 0x01030000: "Orbit",
    0x00050000: "Acro", 0x00060000: "Offboard", 0x00070000: "Stabilized", 0x00080000: "Rattitude",
    0x01040000: "Ready", 0x02040000: "Takeoff", 0x03040000: "Hold", 0x04040000: "Mission",
    0x05040000: "Return", 0x06040000: "Land", 0x07040000: "Return to Groundstation",
    0x08040000: "Follow Me", 0x09040000: "Precision Land",
}
PX4_MODE_VALUES = {name: value for value, name in PX4_MODES.items()}
#: the flight-mode menu of the PX4 plugin for a submarine (PX4FirmwarePlugin's
#: list, canBeSet true, in its order; fixed-wing and multirotor filters off)
PX4_MENU_MODES = ("Manual", "Stabilized", "Acro", "Rattitude", "Altitude", "Offboard", "Position", "Hold",
                  "Mission", "Return", "Precision Land")

#: Joystick.cc: _defaultAxisFrequencyHz (the "Message frequency" setting's
#: default), _maxAxisFrequencyHz, _maxButtonFrequencyHz
JOYSTICK_AXIS_FREQUENCY_HZ = 25.0
JOYSTICK_MAX_AXIS_FREQUENCY_HZ = 200.0
JOYSTICK_MAX_BUTTON_FREQUENCY_HZ = 50.0

#: message ids QGroundControl requests at connect that pymavlink's dialect lacks
COMPONENT_INFORMATION = 395
COMPONENT_METADATA = 397
AVAILABLE_MODES = 435

#: QGroundControl's timeouts: a command's ACK, a requested message, an item of a transfer
ACK_TIMEOUT = 3.0
MESSAGE_TIMEOUT = 3.0
TRANSFER_TIMEOUT = 3.0

#: mavlink_param_union_t members by MAV_PARAM_TYPE
_UNION = {mavlink.MAV_PARAM_TYPE_UINT8: "<B", mavlink.MAV_PARAM_TYPE_INT8: "<b",
          mavlink.MAV_PARAM_TYPE_UINT16: "<H", mavlink.MAV_PARAM_TYPE_INT16: "<h",
          mavlink.MAV_PARAM_TYPE_UINT32: "<I", mavlink.MAV_PARAM_TYPE_INT32: "<i"}


def param_union_value(param_value: float, param_type: int) -> float | int:
    """What QGroundControl reads from a PARAM_VALUE: the float field's bytes
    as the member ``param_type`` names (REAL32: the float itself)."""
    raw = struct.pack("<f", param_value)
    fmt = _UNION.get(param_type)
    if fmt is None:
        return struct.unpack("<f", raw)[0]
    return struct.unpack_from(fmt, raw)[0]


def param_union_float(value: float | int, param_type: int) -> float:
    """The float field QGroundControl writes for ``value`` (``_fillMavlinkParamUnion``)."""
    fmt = _UNION.get(param_type)
    if fmt is None:
        return float(value)
    raw = struct.pack(fmt, int(value)).ljust(4, b"\x00")
    return struct.unpack("<f", raw)[0]


def flight_mode(heartbeat) -> str:
    """``PX4FirmwarePlugin::flightMode``: a name only with CUSTOM_MODE_ENABLED."""
    if not heartbeat.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return "Unknown"
    return PX4_MODES.get(heartbeat.custom_mode, "Unknown")


def firmware_version(flight_sw_version: int) -> tuple[int, int, int, int]:
    """(major, minor, patch, FIRMWARE_VERSION_TYPE) of AUTOPILOT_VERSION.flight_sw_version."""
    v = int(flight_sw_version)
    return (v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF, v & 0xFF


def manual_control_axes(roll: float, pitch: float, yaw: float, throttle: float,
                        throttle_mode: str = "down_zero") -> tuple[int, int, int, int]:
    """(x, y, z, r) of the MANUAL_CONTROL QGroundControl sends for calibrated
    sticks, each in [-1, 1] (``Joystick::_adjustRange``'s output: pitch
    forward, roll right, yaw right, throttle up positive).

    ``Joystick::_handleAxis`` with the default settings: ThrottleModeDownZero
    (``throttle_mode`` "down_zero") maps the throttle to ``(throttle + 1) / 2``;
    ThrottleModeCenterZero ("center_zero", offered for PX4: the plugin keeps
    ``supportsThrottleModeCenterZero`` true) clips it to [0, 1], since the PX4
    plugin supports no negative thrust but on rovers.  Then
    ``Vehicle::sendJoystickDataThreadSafe``: each value times 1000 in float
    arithmetic, ``static_cast<int16_t>`` (truncation toward zero); x is the
    pitch, y the roll, z the thrust, r the yaw."""
    f32 = np.float32
    sticks = [min(max(f32(v), f32(-1.0)), f32(1.0)) for v in (roll, pitch, yaw, throttle)]
    roll_, pitch_, yaw_, throttle_ = sticks
    if throttle_mode == "down_zero":
        thrust = (throttle_ + f32(1.0)) / f32(2.0)
    elif throttle_mode == "center_zero":
        thrust = max(f32(0.0), throttle_)
    else:
        raise ValueError(f"throttle_mode {throttle_mode!r}: down_zero or center_zero")
    scale = f32(1000.0)
    return tuple(int(f32(v) * scale) for v in (pitch_, roll_, thrust, yaw_))


class QgcJoystick:
    """An enabled, calibrated joystick in QGroundControl: ``Joystick::run``'s
    thread, polling every 2 ms and sending MANUAL_CONTROL through
    ``Vehicle::sendJoystickDataThreadSafe`` whenever more than ``1000 /
    rate_hz`` whole ms have passed since the last (``_handleAxis``).
    :meth:`set` moves the sticks; :attr:`sent` is every MANUAL_CONTROL sent,
    with its wall time."""

    def __init__(self, qgc: "QgcReplay", rate_hz: float = JOYSTICK_AXIS_FREQUENCY_HZ,
                 throttle_mode: str = "down_zero"):
        self.qgc = qgc
        self.rate_hz = rate_hz
        self.throttle_mode = throttle_mode
        #: Joystick::_handleAxis: ``static_cast<int>(1000.0f / _axisFrequencyHz)``
        self.axis_delay_ms = int(1000.0 / rate_hz)
        #: Joystick::run: ``qMin(int(1000 / 200), int(1000 / 50)) / 2`` ms
        self.sleep_ms = min(int(1000.0 / JOYSTICK_MAX_AXIS_FREQUENCY_HZ),
                            int(1000.0 / JOYSTICK_MAX_BUTTON_FREQUENCY_HZ)) // 2
        self.sent: list[tuple[float, object]] = []
        self._axes = manual_control_axes(0.0, 0.0, 0.0, 0.0, throttle_mode)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="qgc-joystick")
        self._thread.start()

    def set(self, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0, throttle: float = 0.0) -> None:
        """Hold the sticks here (calibrated, each in [-1, 1]; all 0: centred,
        which with ThrottleModeDownZero is thrust 0.5, z = 500)."""
        axes = manual_control_axes(roll, pitch, yaw, throttle, self.throttle_mode)
        with self._lock:
            self._axes = axes

    def _run(self) -> None:
        axis_time = time.monotonic()  # _axisTime.start() in run()
        while not self._stop.is_set():
            now = time.monotonic()
            if int((now - axis_time) * 1000.0) > self.axis_delay_ms:  # QElapsedTimer::elapsed(), whole ms
                axis_time = now
                with self._lock:
                    x, y, z, r = self._axes
                msg = mavlink.MAVLink_manual_control_message(self.qgc.target_system, x, y, z, r, 0, 0, 0)
                self.qgc.send(msg)
                self.sent.append((now, msg))
            self._stop.wait(self.sleep_ms / 1000.0)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def __enter__(self) -> "QgcJoystick":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class Parameter:
    name: str
    value: float | int
    param_type: int
    index: int
    raw: float


def plan_mission_items(plan_path: Path, target=(1, 1)) -> list:
    """The MISSION_ITEM_INTs QGroundControl sends a PX4 vehicle for a .plan
    file: its SimpleItems (the planned home position, item 0 of QGC's own
    list, is not sent), numbered from 0, current = seq 0, lat/lon as
    ``param * 1e7`` converted to int32 (C++: truncation) except in
    MAV_FRAME_MISSION, JSON null params as NaN."""
    plan = json.loads(Path(plan_path).read_text())
    items = []
    for item in plan["mission"]["items"]:
        assert item["type"] == "SimpleItem", f"replay supports simple items only, got {item['type']}"
        p = [math.nan if v is None else float(v) for v in item["params"]]
        frame = int(item["frame"])
        x, y = (int(p[4]), int(p[5])) if frame == mavlink.MAV_FRAME_MISSION else (int(p[4] * 1e7), int(p[5] * 1e7))
        seq = len(items)
        items.append(mavlink.MAVLink_mission_item_int_message(
            target[0], target[1], seq, frame, int(item["command"]), 1 if seq == 0 else 0,
            1 if item["autoContinue"] else 0, p[0], p[1], p[2], p[3], x, y, p[6], mavlink.MAV_MISSION_TYPE_MISSION))
    return items


class QgcReplay:
    """A QGroundControl UDP link listening on 127.0.0.1:``port`` (the
    autopilot sends there with --gcs), its 1 Hz GCS HEARTBEAT, and everything
    received, time-stamped, for the test to check."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=QGC_SYSTEM_ID,
                                               source_component=QGC_COMPONENT_ID, dialect="common")
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 * 1024 * 1024)
        self.target_system, self.default_component = 1, 1
        self.received: list[tuple[float, object]] = []
        self._cond = threading.Condition()
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._peer = threading.Event()
        self._joysticks: list[QgcJoystick] = []
        self._threads = [threading.Thread(target=self._receive, daemon=True, name="qgc-rx"),
                         threading.Thread(target=self._heartbeat, daemon=True, name="qgc-hb")]
        for thread in self._threads:
            thread.start()

    # -- plumbing ----------------------------------------------------------
    def _receive(self) -> None:
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            self._peer.set()
            with self._cond:
                self.received.append((time.monotonic(), msg))
                self._cond.notify_all()

    def _heartbeat(self) -> None:
        """QGroundControl's own HEARTBEAT, 1 Hz (MAVLinkProtocol::_sendHeartbeat)."""
        self._peer.wait()
        while not self._stop.is_set():
            self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                                        mavlink.MAV_MODE_MANUAL_ARMED, 0, mavlink.MAV_STATE_ACTIVE, 3))
            self._stop.wait(1.0)

    def send(self, msg) -> None:
        with self._send_lock:
            self.conn.mav.send(msg)

    def close(self) -> None:
        for joystick in self._joysticks:
            joystick.close()
        self._stop.set()
        for thread in self._threads:
            thread.join(2.0)
        self.conn.close()

    def __enter__(self) -> "QgcReplay":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def from_vehicle(self, msg) -> bool:
        return msg.get_srcSystem() == self.target_system and msg.get_srcComponent() == self.default_component

    def wait(self, kind: str, accept=lambda m: True, timeout: float = 5.0, since: float | None = None):
        """The first ``kind`` message from the vehicle's default component,
        received at or after ``since`` (default: now), that ``accept`` takes;
        None after ``timeout`` s."""
        start = time.monotonic() if since is None else since
        deadline = time.monotonic() + timeout
        index = 0
        with self._cond:
            while True:
                for index in range(index, len(self.received)):
                    t, msg = self.received[index]
                    if t >= start and msg.get_type() == kind and self.from_vehicle(msg) and accept(msg):
                        return msg
                index = len(self.received)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)

    def messages(self, kind: str, since: float = 0.0, until: float = math.inf) -> list:
        with self._cond:
            return [m for t, m in self.received if since <= t <= until and m.get_type() == kind
                    and self.from_vehicle(m)]

    def timed(self, kind: str, since: float = 0.0) -> list[tuple[float, object]]:
        with self._cond:
            return [(t, m) for t, m in self.received if t >= since and m.get_type() == kind and self.from_vehicle(m)]

    def statustexts(self, since: float = 0.0, until: float = math.inf) -> list[tuple[int, str]]:
        """(severity, text) of every STATUSTEXT from the vehicle (any component)."""
        with self._cond:
            return [(m.severity, m.text) for t, m in self.received
                    if since <= t <= until and m.get_type() == "STATUSTEXT" and m.get_srcSystem() == self.target_system]

    def heartbeat(self):
        """The vehicle's latest HEARTBEAT (QGroundControl's view of armed and mode)."""
        beats = self.messages("HEARTBEAT")
        return beats[-1] if beats else None

    # -- the connect sequence ------------------------------------------------
    def wait_vehicle(self, timeout: float = 20.0):
        """The first HEARTBEAT of an autopilot: its component becomes the
        default component (``Vehicle``'s constructor)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._cond:
                for _, msg in self.received:
                    if msg.get_type() == "HEARTBEAT" and msg.type != mavlink.MAV_TYPE_GCS \
                            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                        self.target_system, self.default_component = msg.get_srcSystem(), msg.get_srcComponent()
                        return msg
                self._cond.wait(0.1)
        return None

    def command_long(self, command: int, *params: float, target_component: int | None = None):
        """COMMAND_LONG with params 1-7 (unset = 0, sendMavCommand's default);
        the COMMAND_ACK for it (None: no answer)."""
        p = (list(params) + [0.0] * 7)[:7]
        sent = time.monotonic()
        self.send(mavlink.MAVLink_command_long_message(
            self.target_system, self.default_component if target_component is None else target_component,
            command, 0, *p))
        return self.wait("COMMAND_ACK", lambda m: m.command == command, ACK_TIMEOUT, since=sent)

    def request_message(self, msg_id: int, param2: float = 0.0) -> tuple[int | None, object | None]:
        """(COMMAND_ACK result, the message) of MAV_CMD_REQUEST_MESSAGE."""
        sent = time.monotonic()
        ack = self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, float(msg_id), param2)
        if ack is None or ack.result != mavlink.MAV_RESULT_ACCEPTED:
            return (None if ack is None else ack.result), None
        deadline = time.monotonic() + MESSAGE_TIMEOUT
        while time.monotonic() < deadline:
            for _, msg in self.timed_any(sent):
                if msg.get_msgId() == msg_id and self.from_vehicle(msg):
                    return ack.result, msg
            time.sleep(0.02)
        return ack.result, None

    def timed_any(self, since: float) -> list[tuple[float, object]]:
        with self._cond:
            return [(t, m) for t, m in self.received if t >= since]

    def load_parameters(self, rounds: int = 5) -> dict[str, Parameter]:
        """Every parameter of the default component, as ParameterManager reads them."""
        sent = time.monotonic()
        self.send(mavlink.MAVLink_param_request_list_message(self.target_system, mavlink.MAV_COMP_ID_ALL))
        params: dict[str, Parameter] = {}
        counts: set[int] = set()
        for _ in range(rounds):
            quiet_since = time.monotonic()
            seen = 0
            while time.monotonic() - quiet_since < 1.0:
                values = self.messages("PARAM_VALUE", since=sent)
                if len(values) != seen:
                    seen, quiet_since = len(values), time.monotonic()
                time.sleep(0.05)
            for m in self.messages("PARAM_VALUE", since=sent):
                counts.add(m.param_count)
                name = decode_text(m.param_id)
                params[name] = Parameter(name, param_union_value(m.param_value, m.param_type), m.param_type,
                                         m.param_index, m.param_value)
            assert len(counts) == 1, f"PARAM_VALUE.param_count varies: {sorted(counts)}"
            missing = set(range(next(iter(counts)))) - {p.index for p in params.values()}
            if not missing:
                return params
            for index in sorted(missing):
                self.send(mavlink.MAVLink_param_request_read_message(self.target_system, self.default_component,
                                                                     b"", index))
        raise AssertionError(f"parameters never complete: missing indices {sorted(missing)[:20]}")

    def set_parameter(self, name: str, value: float | int, param_type: int):
        """PARAM_SET as QGroundControl writes it; the confirming PARAM_VALUE
        (same name, type and bits) or None after 3 sends."""
        raw = param_union_float(value, param_type)
        bits = struct.pack("<f", raw)
        for _ in range(3):
            sent = time.monotonic()
            self.send(mavlink.MAVLink_param_set_message(self.target_system, self.default_component,
                                                        name.encode(), raw, param_type))
            reply = self.wait("PARAM_VALUE", lambda m: _name(m.param_id) == name, 1.0, since=sent)
            if reply is not None and reply.param_type == param_type and struct.pack("<f", reply.param_value) == bits:
                return reply
        return None

    # -- plans -----------------------------------------------------------------
    def download(self, mission_type: int) -> list:
        """PlanManager's read: the items (empty for COUNT 0), then MISSION_ACK ACCEPTED."""
        sent = time.monotonic()
        self.send(mavlink.MAVLink_mission_request_list_message(self.target_system, self.default_component,
                                                               mission_type))
        count = self.wait("MISSION_COUNT", lambda m: m.mission_type == mission_type, TRANSFER_TIMEOUT, since=sent)
        assert count is not None, f"no MISSION_COUNT for mission_type {mission_type}"
        items = []
        for seq in range(count.count):
            sent = time.monotonic()
            self.send(mavlink.MAVLink_mission_request_int_message(self.target_system, self.default_component, seq,
                                                                  mission_type))
            item = self.wait("MISSION_ITEM_INT", lambda m: m.seq == seq and m.mission_type == mission_type,
                             TRANSFER_TIMEOUT, since=sent)
            assert item is not None, f"no MISSION_ITEM_INT {seq} (mission_type {mission_type})"
            items.append(item)
        self.send(mavlink.MAVLink_mission_ack_message(self.target_system, self.default_component,
                                                      mavlink.MAV_MISSION_ACCEPTED, mission_type))
        return items

    def upload(self, items: list, mission_type: int) -> tuple[int | None, list[int]]:
        """PlanManager's write: (the final MISSION_ACK type, the seqs the
        vehicle requested).  ACCEPTED before every item was requested is a
        failure in QGroundControl (returned as MAV_MISSION_ERROR here)."""
        sent = time.monotonic()
        self.send(mavlink.MAVLink_mission_count_message(self.target_system, self.default_component, len(items),
                                                        mission_type))
        requested: list[int] = []
        to_write = set(range(len(items)))
        index = 0
        deadline = time.monotonic() + TRANSFER_TIMEOUT
        while time.monotonic() < deadline:
            fresh = self.timed_any(sent)
            for _, msg in fresh[index:]:
                index += 1
                if not self.from_vehicle(msg) or getattr(msg, "mission_type", None) != mission_type:
                    continue
                kind = msg.get_type()
                if kind in ("MISSION_REQUEST", "MISSION_REQUEST_INT") and msg.target_system == QGC_SYSTEM_ID:
                    if msg.seq >= len(items):
                        return mavlink.MAV_MISSION_ERROR, requested
                    requested.append(msg.seq)
                    to_write.discard(msg.seq)
                    self.send(items[msg.seq])
                    deadline = time.monotonic() + TRANSFER_TIMEOUT
                elif kind == "MISSION_ACK" and msg.target_system == QGC_SYSTEM_ID:
                    if msg.type == mavlink.MAV_MISSION_ACCEPTED and to_write:
                        return mavlink.MAV_MISSION_ERROR, requested
                    return msg.type, requested
            time.sleep(0.005)
        return None, requested

    # -- flying ----------------------------------------------------------------
    def _send_set_mode(self, name: str) -> float:
        """``Vehicle::setFlightMode`` for the PX4 plugin: SET_MODE(target the
        vehicle, base_mode = the last HEARTBEAT's without CUSTOM_MODE_ENABLED,
        then with it, custom_mode of the name); the wall time it was sent."""
        base = self.heartbeat().base_mode & ~mavlink.MAV_MODE_FLAG_DECODE_POSITION_CUSTOM_MODE
        sent = time.monotonic()
        self.send(mavlink.MAVLink_set_mode_message(self.target_system, base | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                   PX4_MODE_VALUES[name]))
        return sent

    def select_flight_mode(self, name: str, timeout: float = 3.0):
        """The flight-mode menu: one SET_MODE (``Vehicle::setFlightMode``);
        the first HEARTBEAT after it that shows ``name`` (what makes the menu
        show it), None if none did within ``timeout`` s (QGroundControl sets
        no timeout: the menu simply keeps showing the old mode)."""
        assert name in PX4_MENU_MODES, f"{name!r} is not in the PX4 plugin's menu"
        sent = self._send_set_mode(name)
        return self.wait("HEARTBEAT", lambda m: flight_mode(m) == name, timeout, since=sent)

    def joystick(self, rate_hz: float = JOYSTICK_AXIS_FREQUENCY_HZ, throttle_mode: str = "down_zero") -> QgcJoystick:
        """Enable a calibrated joystick: MANUAL_CONTROL from now on, sticks centred (:class:`QgcJoystick`)."""
        joystick = QgcJoystick(self, rate_hz, throttle_mode)
        self._joysticks.append(joystick)
        return joystick

    def set_flight_mode(self, name: str) -> int:
        """``_setFlightModeAndValidate``: the try (1-3) whose HEARTBEAT showed
        the mode, 0 if it was already set, -1 if no try succeeded."""
        if flight_mode(self.heartbeat()) == name:
            return 0
        for attempt in range(1, 4):
            sent = self._send_set_mode(name)
            for _ in range(13):
                time.sleep(0.1)
                if self.messages("HEARTBEAT", since=sent) and flight_mode(self.heartbeat()) == name:
                    return attempt
        return -1

    def armed(self) -> bool:
        beat = self.heartbeat()
        return bool(beat is not None and beat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def arm_and_validate(self, arm: bool = True) -> tuple[bool, int | None]:
        """``_armVehicleAndValidate`` (and its disarm twin): (armed state
        reached within 10 x 100 ms of HEARTBEATs, the COMMAND_ACK result)."""
        if self.armed() == arm:
            return True, None
        sent = time.monotonic()
        self.send(mavlink.MAVLink_command_long_message(self.target_system, self.default_component,
                                                       mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                       1.0 if arm else 0.0, 0, 0, 0, 0, 0, 0))
        reached = False
        for _ in range(10):
            time.sleep(0.1)
            if self.messages("HEARTBEAT", since=sent) and self.armed() == arm:
                reached = True
                break
        ack = self.wait("COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM, ACK_TIMEOUT,
                        since=sent)
        return reached, None if ack is None else ack.result

    def start_mission(self) -> tuple[int, bool, int | None]:
        """``PX4FirmwarePlugin::startMission``: (the Mission-mode try, armed, arm ACK result)."""
        attempt = self.set_flight_mode("Mission")
        if attempt < 0:
            return attempt, False, None
        armed, result = self.arm_and_validate(True)
        return attempt, armed, result

    def pause(self):
        """``PX4FirmwarePlugin::pauseVehicle``: DO_REPOSITION(-1, CHANGE_MODE, 0, NaN x 4); its ACK."""
        nan = math.nan
        return self.command_long(mavlink.MAV_CMD_DO_REPOSITION, -1.0,
                                 float(mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), 0.0, nan, nan, nan, nan)


def _name(param_id) -> str:
    return decode_text(param_id)


#: FTPManager: MavlinkFTP::RequestHeader (seqNumber uint16, session, opcode,
#: size, req_opcode, burstComplete, padding uint8, offset uint32), then data
_FTP_HEADER = struct.Struct("<HBBBBBBI")
_FTP_DATA = 251 - _FTP_HEADER.size
#: MavlinkFTP::OpCode_t and ErrorCode_t values FTPManager uses
FTP_OPEN_RO, FTP_READ, FTP_BURST, FTP_RESET, FTP_ACK, FTP_NAK, FTP_EOF = 4, 5, 15, 2, 128, 129, 6
#: FTPManager::_ackOrNakTimeoutMsecs, _maxRetry
FTP_TIMEOUT, FTP_RETRIES = 1.0, 3


class QgcComponentInformation:
    """QGroundControl's ComponentInformationManager for the autopilot
    (RequestMetaDataTypeStateMachine): REQUEST_MESSAGE COMPONENT_METADATA
    (COMPONENT_INFORMATION when refused), the general metadata downloaded
    from its ``mftp://`` uri, then each type's file it lists; downloads as
    FTPManager's download state machine does them: OpenFileRO, BurstReadFile
    until burst_complete at the file's end (or NAK EOF), ReadFile for each
    missing block, ResetSessions.  Requests carry seq = the expected
    incoming + 1; a reply with another seq is ignored (a burst's packets move
    the expected seq along).  The packing is written out here from
    MavlinkFTP.h, not taken from the autopilot's."""

    def __init__(self, qgc: QgcReplay):
        self.qgc = qgc
        self._expected = 0
        #: every FTP request sent (opcode, seq, offset), in order
        self.requests: list[tuple[int, int, int]] = []

    def _send(self, opcode: int, session: int = 0, offset: int = 0, data: bytes = b"", size: int | None = None):
        seq = (self._expected + 1) & 0xFFFF
        self._expected = (self._expected + 2) & 0xFFFF
        payload = _FTP_HEADER.pack(seq, session, opcode, len(data) if size is None else size, 0, 0, 0, offset) + data
        self.requests.append((opcode, seq, offset))
        sent = time.monotonic()
        self.qgc.send(mavlink.MAVLink_file_transfer_protocol_message(0, self.qgc.target_system,
                                                                     self.qgc.default_component,
                                                                     list(payload.ljust(251, b"\x00"))))
        return seq, sent

    def _replies(self, since: float, timeout: float):
        """Every FTP reply to us from ``since`` on, as (seq, session, opcode, size, req_opcode, burst, offset, data)."""
        deadline = time.monotonic() + timeout
        index = 0
        while time.monotonic() < deadline:
            msgs = self.qgc.messages("FILE_TRANSFER_PROTOCOL", since)
            for msg in msgs[index:]:
                raw = bytes(msg.payload)
                header = _FTP_HEADER.unpack_from(raw)
                yield header[:6] + header[7:] + (raw[_FTP_HEADER.size:],)  # without the padding
            index = len(msgs)
            time.sleep(0.005)

    def _request(self, opcode: int, **kwargs):
        """One request, resent on FTPManager's timeout; the reply with the expected seq."""
        for _ in range(FTP_RETRIES + 1):
            seq, sent = self._send(opcode, **kwargs)
            for reply in self._replies(sent, FTP_TIMEOUT):
                if reply[0] == (seq + 1) & 0xFFFF and reply[4] == opcode:
                    return reply
            self._expected = (self._expected - 2) & 0xFFFF  # the same seq again
            self.requests.pop()
        raise TimeoutError(f"FTP opcode {opcode}: no answer")

    def download(self, uri: str) -> bytes:
        """The file at an ``mftp://`` uri (FTPManager::download, _parseURI: an optional [;comp=N])."""
        assert uri.startswith("mftp://"), uri
        path = uri[len("mftp://"):]
        if path.startswith("[;comp="):
            path = path[path.index("]") + 1:]
        opened = self._request(FTP_OPEN_RO, data=path.encode())
        assert opened[2] == FTP_ACK, f"OpenFileRO {path}: NAK {opened[7][0]}"
        session, (size,) = opened[1], struct.unpack("<I", opened[7][:4])
        chunks: dict[int, bytes] = {}
        offset = 0
        while offset < size:
            seq, sent = self._send(FTP_BURST, session=session, offset=offset, size=_FTP_DATA)
            done = False
            for reply in self._replies(sent, FTP_TIMEOUT):
                r_seq, _, op, r_size, req, burst, r_offset, data = reply
                if req != FTP_BURST or r_seq < (seq + 1) & 0xFFFF:
                    continue
                self._expected = r_seq
                if op == FTP_NAK:
                    assert data[0] == FTP_EOF, f"burst: NAK {data[0]}"
                    done = True
                    break
                chunks[r_offset] = data[:r_size]
                offset = max(offset, r_offset + r_size)
                if burst:
                    break
            if done:
                break
        # _fillMissingBlocksBegin: ReadFile for every hole
        position = 0
        for start in sorted(chunks):
            while position < start:
                reply = self._request(FTP_READ, session=session, offset=position, size=min(_FTP_DATA, start - position))
                assert reply[2] == FTP_ACK
                chunks[position] = reply[7][:reply[3]]
                position += reply[3]
            position = max(position, start + len(chunks[start]))
        self._request(FTP_RESET)
        data = b"".join(chunks[k] for k in sorted(chunks))
        assert len(data) == size, (len(data), size)
        return data

    def run(self) -> dict:
        """The component information QGroundControl ends up with:
        {"message": COMPONENT_METADATA or COMPONENT_INFORMATION, "general": its JSON,
        "files": {type: (uri, declared CRC, bytes)}}."""
        result, message = self.qgc.request_message(COMPONENT_METADATA)
        uri_field = "uri"
        if result != mavlink.MAV_RESULT_ACCEPTED or message is None:
            result, message = self.qgc.request_message(COMPONENT_INFORMATION)
            uri_field = "general_metadata_uri"
        assert result == mavlink.MAV_RESULT_ACCEPTED and message is not None, result
        general = json.loads(self.download(getattr(message, uri_field)))
        files = {entry["type"]: (entry["uri"], entry.get("fileCrc"), self.download(entry["uri"]))
                 for entry in general["metadataTypes"]}
        return {"message": message, "general": general, "files": files}
