"""The autopilot's end of the simulator link (docs/hil_protocol.md).

Turns the simulator's messages into the estimator's measurements and the
applied thrust into HIL_ACTUATOR_CONTROLS.  Pure decoding and bookkeeping;
the socket belongs to the program (autopilot/app.py).

A step's messages arrive in order, HIL_SENSOR the last of its sensors, then
the truth of the step before (kept for the relay, never for control); :meth:`SimLink.accept`
buffers the navigation messages of the step and returns a :class:`SensorTick`
when the HIL_SENSOR closes it.  Each ``time_usec`` is processed once: a
repeated HIL_SENSOR (the simulator resends after losing our reply) is flagged
``duplicate`` so the caller resends its last actuator message instead of
running the step again; time going backwards by more than a second means the
simulator restarted.  A HIL_SENSOR with ``HIL_SENSOR_UPDATED_RESET`` (bit 31)
in ``fields_updated`` is a freewheel step (docs/hil_protocol.md): the
simulator reached it at zero thrust without waiting for us, so the tick says
so (``freewheel``) and the program keeps the controller out of the loop.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from uuv_core.mavlink.fields import finite
from uuv_core.mavlink.hil import ABS_PRESSURE, FREEWHEEL, GYRO_Z, LOCKSTEP_FLAG, MAG_XY, RESTART_JUMP_US
from uuv_core.mavlink.link import mavlink
from uuv_core.thrusters import saturate
from uuv_core.underwater import mag_to_heading, pressure_hpa_to_depth

class Measurement(NamedTuple):
    """What the estimator's ``handle`` takes (duck-typed: kind, t, value);
    a tuple, as three or four are made every step."""

    kind: str
    t: float
    value: np.ndarray


@dataclass
class SensorTick:
    time_usec: int
    measurements: list[Measurement] = field(default_factory=list)
    duplicate: bool = False
    restarted: bool = False
    #: the simulator reached this step at zero thrust without us (FREEWHEEL bit)
    freewheel: bool = False


@dataclass
class Truth:
    """The simulator's ground truth (HIL_STATE_QUATERNION), for relay and logs only."""

    message: object
    time_usec: int


class SimLink:
    def __init__(self):
        self.last_time_usec: int | None = None
        self._pending: list[Measurement] = []
        self._pending_time: int | None = None
        self.truth: Truth | None = None
        #: the simulator's true ocean current (WIND_COV), relayed with the truth
        self.current: Truth | None = None
        self.ticks = 0
        self.duplicates = 0
        self.restarts = 0
        self.freewheel_ticks = 0
        self.rejected = 0
        self.last_actuator = None

    # -- simulator -> autopilot ------------------------------------------
    def accept(self, msg) -> SensorTick | None:
        kind = msg.get_type()
        if kind == "VISION_POSITION_ESTIMATE":
            self._buffer(msg.usec, self._position(msg))
        elif kind == "ODOMETRY":
            self._buffer(msg.time_usec, self._velocity(msg))
        elif kind == "HIL_STATE_QUATERNION":
            self.truth = Truth(msg, int(msg.time_usec))
        elif kind == "WIND_COV":
            self.current = Truth(msg, int(msg.time_usec))
        elif kind == "HIL_SENSOR":
            return self._tick(msg)
        return None

    def _buffer(self, time_usec: int, measurement: Measurement | None) -> None:
        if measurement is None:
            self.rejected += 1
            return
        if self._pending_time != time_usec:
            self._pending = []
            self._pending_time = int(time_usec)
        self._pending.append(measurement)

    @staticmethod
    def _position(msg) -> Measurement | None:
        if not finite(msg.x, msg.y):
            return None
        return Measurement("position", msg.usec * 1e-6, np.array([msg.x, msg.y]))

    @staticmethod
    def _velocity(msg) -> Measurement | None:
        if msg.child_frame_id != mavlink.MAV_FRAME_BODY_FRD or not finite(msg.vx, msg.vy, msg.vz):
            return None
        return Measurement("velocity", msg.time_usec * 1e-6, np.array([msg.vx, msg.vy, msg.vz]))

    def _tick(self, msg) -> SensorTick:
        time_usec = int(msg.time_usec)
        t = time_usec * 1e-6
        last = self.last_time_usec
        restarted = last is not None and time_usec < last - RESTART_JUMP_US
        if last is not None and not restarted and time_usec <= last:
            self.duplicates += 1
            return SensorTick(time_usec, duplicate=True)
        if restarted:
            self.restarts += 1
        measurements = self._pending if self._pending_time == time_usec else []
        self._pending, self._pending_time = [], None
        updated = int(msg.fields_updated)
        if updated & ABS_PRESSURE and finite(msg.abs_pressure):
            measurements.append(Measurement("depth", t, np.array([pressure_hpa_to_depth(msg.abs_pressure)])))
        if updated & MAG_XY == MAG_XY and finite(msg.xmag, msg.ymag) and (msg.xmag or msg.ymag):
            measurements.append(Measurement("heading", t, np.array([mag_to_heading(msg.xmag, msg.ymag)])))
        if updated & GYRO_Z and finite(msg.zgyro):
            measurements.append(Measurement("yaw_rate", t, np.array([msg.zgyro])))
        freewheel = bool(updated & FREEWHEEL)
        self.freewheel_ticks += freewheel
        self.last_time_usec = time_usec
        self.ticks += 1
        return SensorTick(time_usec, measurements, restarted=restarted, freewheel=freewheel)

    # -- autopilot -> simulator ------------------------------------------
    def actuator_message(self, time_usec: int, T_bar_applied: np.ndarray, armed: bool, lockstep: bool):
        """HIL_ACTUATOR_CONTROLS for the step; the thrust is saturated here
        once more (the last line before the wire: finite and in [-1, 1])."""
        controls = [0.0] * 16
        safe = saturate(T_bar_applied) if armed else np.zeros(5)
        controls[:5] = [float(x) for x in safe]
        mode = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        msg = mavlink.MAVLink_hil_actuator_controls_message(int(time_usec), controls, mode, LOCKSTEP_FLAG if lockstep else 0)
        self.last_actuator = msg
        return msg
