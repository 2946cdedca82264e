"""What one HIL step sends (docs/hil_protocol.md): :class:`StepSender` puts
step k in one datagram, the sensors at t_k (HIL_SENSOR last of them), then
the truth of step k-1 (:mod:`sim_vehicle.hil` says why a step late);
:class:`StepEncoder` makes the messages from the simulated vehicle and its
sensors; :class:`StepTiming` times the work of each step.

- the sensors at t_k: VISION_POSITION_ESTIMATE (the acoustic fix),
  ODOMETRY (the DVL), each when its sensor fires, and HIL_SENSOR (every
  step, the last of them), whose fields hold their last reading between
  their sensor's samples, flagged in ``fields_updated`` only when fresh;
- the truth: WIND_COV (the true ocean current, when there is one) and
  HIL_STATE_QUATERNION, integer fields clipped to their ranges.
"""
from __future__ import annotations

import collections
import math
import time

import numpy as np

from uuv_core import dynamics as kernel
from uuv_core.geodesy import Origin
from uuv_core.mavlink.hil import ABS_PRESSURE, ACCEL_BITS, FREEWHEEL, GYRO_BITS, MAG_BITS
from uuv_core.mavlink.link import mavlink
from uuv_core.underwater import GRAVITY, depth_to_pressure_hpa, heading_to_mag

__all__ = ["StepEncoder", "StepSender", "StepTiming"]

NAN = float("nan")
_STANDARD_G = 9.80665


def _clip_int(value: float, low: int, high: int) -> int:
    if not math.isfinite(value):
        return 0
    return int(min(max(round(value), low), high))


class StepEncoder:
    """The messages of a step: ``vehicle`` (the true state), ``sensors``
    (a :class:`sim_vehicle.sensors.SensorSuite`), positions as latitude,
    longitude and altitude about ``origin``."""

    def __init__(self, origin: Origin, vehicle, sensors):
        self.origin = origin
        self.vehicle = vehicle
        self.sensors = sensors
        # the sensors' last readings, held in HIL_SENSOR between their samples
        self._held = {"accel": np.array([0.0, 0.0, -GRAVITY]), "yaw_rate": np.zeros(1),
                      "heading": np.zeros(1), "depth": np.zeros(1)}
        self._have_heading = False

    def truth(self, usec: int) -> list:
        """The truth now, stamped ``usec``: WIND_COV (when there is a current), then HIL_STATE_QUATERNION."""
        p, v, v_dot = self.vehicle.p, self.vehicle.v, self.vehicle.v_dot
        out = [] if self.vehicle.current is None else [self._current_message(usec, p)]
        out.append(self._truth_message(usec, p, v, v_dot))
        return out

    def sensors_at(self, t: float, usec: int, freewheel: bool = False) -> list:
        """Sample the sensors at simulation time ``t`` and return their
        messages, stamped ``usec``, HIL_SENSOR last; ``freewheel``: the step
        was reached without the autopilot (FREEWHEEL)."""
        p, v, v_dot = self.vehicle.p, self.vehicle.v, self.vehicle.v_dot
        fresh = {m.kind: m for m in self.sensors.sample(t, p, v, v_dot)}
        out = []
        if "position" in fresh:
            m = fresh["position"]
            cov = [NAN] * 21
            cov[0], cov[6] = float(m.variance[0]), float(m.variance[1])
            out.append(mavlink.MAVLink_vision_position_estimate_message(
                usec, float(m.value[0]), float(m.value[1]), NAN, NAN, NAN, NAN, cov, 0))
        if "velocity" in fresh:
            m = fresh["velocity"]
            cov = [NAN] * 21
            cov[0], cov[6], cov[11] = (float(x) for x in m.variance[:3])
            out.append(mavlink.MAVLink_odometry_message(
                usec, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                NAN, NAN, NAN, [NAN] * 4,
                float(m.value[0]), float(m.value[1]), float(m.value[2]),
                NAN, NAN, NAN, [NAN] * 21, cov, 0, mavlink.MAV_ESTIMATOR_TYPE_VISION, 0))
        out.append(self._sensor_message(usec, fresh, freewheel))
        return out

    def _truth_message(self, usec: int, p: np.ndarray, v: np.ndarray, v_dot: np.ndarray):
        x, y, z, psi = (float(a) for a in p)
        u, vv, w, r = (float(a) for a in v)
        lat, lon, _ = self.origin.to_global_int(x, y, z)
        alt_mm = (self.origin.altitude - z) * 1000.0
        north, east = kernel.to_ned(math.cos(psi), math.sin(psi), u, vv)
        f = (float(v_dot[0]) - vv * r, float(v_dot[1]) + u * r, float(v_dot[2]) - GRAVITY)
        u_r, v_r, w_r = (float(a) for a in self.vehicle.v_relative[:3])
        speed = math.sqrt(u_r * u_r + v_r * v_r + w_r * w_r) * 100.0
        i16, i32 = (-32768, 32767), (-2**31, 2**31 - 1)
        return mavlink.MAVLink_hil_state_quaternion_message(
            usec, [math.cos(psi / 2.0), 0.0, 0.0, math.sin(psi / 2.0)], 0.0, 0.0, r,
            _clip_int(lat, *i32), _clip_int(lon, *i32), _clip_int(alt_mm, *i32),
            _clip_int(north * 100.0, *i16), _clip_int(east * 100.0, *i16), _clip_int(w * 100.0, *i16),
            _clip_int(speed, 0, 65535), _clip_int(speed, 0, 65535),
            *(_clip_int(a / _STANDARD_G * 1000.0, *i16) for a in f))

    def _current_message(self, usec: int, p: np.ndarray):
        """WIND_COV with the true ocean current (module docstring)."""
        north, east, down = (float(a) for a in self.vehicle.current_ned)
        return mavlink.MAVLink_wind_cov_message(usec, north, east, down, NAN, NAN,
                                                self.origin.altitude - float(p[2]), 0.0, 0.0)

    def _sensor_message(self, usec: int, fresh: dict, freewheel: bool = False):
        bits = FREEWHEEL if freewheel else 0
        if "accel" in fresh:
            self._held["accel"] = np.array(fresh["accel"].value, dtype=float)
            bits |= ACCEL_BITS
        if "yaw_rate" in fresh:
            self._held["yaw_rate"] = np.array(fresh["yaw_rate"].value, dtype=float)
            bits |= GYRO_BITS
        if "heading" in fresh:
            self._held["heading"] = np.array(fresh["heading"].value, dtype=float)
            self._have_heading = True
            bits |= MAG_BITS
        if "depth" in fresh:
            self._held["depth"] = np.array(fresh["depth"].value, dtype=float)
            bits |= ABS_PRESSURE
        ax, ay, az = (float(a) for a in self._held["accel"])
        gz = float(self._held["yaw_rate"][0])
        mag = heading_to_mag(float(self._held["heading"][0])) if self._have_heading else (0.0, 0.0, 0.0)
        z_measured = float(self._held["depth"][0])
        return mavlink.MAVLink_hil_sensor_message(
            usec, ax, ay, az, 0.0, 0.0, gz, mag[0], mag[1], mag[2],
            depth_to_pressure_hpa(z_measured), 0.0, self.origin.altitude - z_measured, 0.0, bits, 0)



class StepTiming:
    """Per-step compute time of the simulator (physics, sensors, encoding,
    sending) and the wall period between steps, for the benchmarks; bounded
    memory (the last ``keep`` steps)."""

    def __init__(self, keep: int = 20_000):
        self.compute = collections.deque(maxlen=keep)
        self.period = collections.deque(maxlen=keep)
        self._last_start: float | None = None

    def step(self, start: float, end: float) -> None:
        self.compute.append(end - start)
        if self._last_start is not None:
            self.period.append(start - self._last_start)
        self._last_start = start

    @staticmethod
    def _stats(values) -> str:
        if not values:
            return "n/a"
        data = np.asarray(values) * 1e6
        return f"p50 {np.percentile(data, 50):.0f} us, p99 {np.percentile(data, 99):.0f} us"

    def line(self) -> str:
        return f"compute per step {self._stats(self.compute)}; step period {self._stats(self.period)}"


class StepSender:
    """Sends each step's datagram on ``link`` (``send_many``), as
    ``encoder`` makes its messages, and again when asked (a resend).

    Step k's truth is built after its datagram is sent, while the autopilot
    computes its reply (the autopilot needs no truth to answer, and answers
    before it decodes the frames after the HIL_SENSOR), and goes with step
    k+1.  A resend repeats the datagram, truth included, so a lost datagram
    loses no truth either."""

    def __init__(self, encoder: StepEncoder, link, now: float):
        self.encoder = encoder
        self.link = link
        self._batch: list = []
        #: the truth of the last step sent, which goes with the next step's sensors
        self._truth: list = []
        #: wall time the current step's datagram was first sent, and last (re)sent
        self.first = self.last = now
        self.timing = StepTiming()

    def send_step(self, t: float, usec: int, now: float, freewheel: bool = False,
                  start: float | None = None) -> None:
        """Send the step at simulation time ``t`` (stamped ``usec``);
        ``freewheel``: reached without the autopilot (FREEWHEEL); ``start``:
        when the step's work began (the timing is of what the autopilot waits
        for: physics to the datagram sent)."""
        self._batch = self.encoder.sensors_at(t, usec, freewheel) + self._truth
        self.link.send_many(self._batch)
        if start is not None:
            self.timing.step(start, time.perf_counter())
        self._truth = self.encoder.truth(usec)
        self.first = self.last = now

    def resend(self, now: float) -> None:
        self.link.send_many(self._batch)
        self.last = now

    def send_last_truth(self) -> None:
        """The run ends (``--duration``): its last step's truth, alone, as no step follows."""
        self.link.send_many(self._truth)
        self._truth = []
