"""Telemetry: MAVLink messages built from one plain snapshot of the autopilot.

Every builder is a pure function of a :class:`Snapshot`; the program decides
when to send (:class:`autopilot.streams.StreamScheduler`, rates in *simulation* seconds, so a
log holds the same messages per simulated second at any lockstep speed) and
over which links.  Timestamps (time_boot_ms, time_usec) are simulation time.

The controller's internals travel as one DEBUG_FLOAT_ARRAY named ``CTRL``
per control step, laid out as :data:`uuv_core.mavlink.ctrl.CTRL_LAYOUT`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uuv_core import dynamics as kernel
from uuv_core.gnc import ssa
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink

from uuv_core.mavlink.ctrl import CTRL_ARRAY_ID, CTRL_LAYOUT, CTRL_LENGTH, CTRL_NAME
from uuv_core.mavlink.modes import Mode
from uuv_core.mavlink.protocol import AUTOPILOT_TYPE, FLIGHT_SW_VERSION, PROTOCOL_VERSION, VEHICLE_TYPE

from .version import custom_version

_S = mavlink
#: SYS_STATUS sensors: the acoustic position fix is reported as the global
#: position (GPS bit: a position on the Earth, from the fix and the origin)
#: and as vision position; PREARM_CHECK is healthy when arming would pass
SENSORS = (_S.MAV_SYS_STATUS_SENSOR_3D_GYRO | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL | _S.MAV_SYS_STATUS_SENSOR_3D_MAG
           | _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | _S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
           | _S.MAV_SYS_STATUS_SENSOR_GPS | _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | _S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | _S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | _S.MAV_SYS_STATUS_SENSOR_YAW_POSITION | _S.MAV_SYS_STATUS_PREARM_CHECK)
#: unhealthy while the sensor stream is lost
_STREAMED = (_S.MAV_SYS_STATUS_SENSOR_VISION_POSITION | _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
             | _S.MAV_SYS_STATUS_SENSOR_3D_GYRO | _S.MAV_SYS_STATUS_SENSOR_3D_MAG | _S.MAV_SYS_STATUS_SENSOR_GPS)

#: MISSION_ITEM_INT and legacy items, COMMAND_INT, MAVLink 2, byte-wise
#: parameter values (PX4's), mission fence and rally lists (stored empty),
#: MAVLink FTP (read-only: autopilot.ftp, the component metadata)
CAPABILITIES = (_S.MAV_PROTOCOL_CAPABILITY_MISSION_INT | _S.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | _S.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | _S.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | _S.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | _S.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | _S.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY | _S.MAV_PROTOCOL_CAPABILITY_FTP)


@dataclass
class Snapshot:
    """Everything telemetry reports about one instant."""

    time_usec: int
    armed: bool
    mode: Mode
    system_status: int
    p: np.ndarray  # estimated pose
    v: np.ndarray  # estimated body velocity
    P: np.ndarray  # EKF covariance 8x8
    T_applied: np.ndarray
    T_demand: np.ndarray
    v_c: np.ndarray
    p_ref: np.ndarray | None
    v_ref_world: np.ndarray | None  # reference p_dot
    mission_time: float
    controller_us: float
    sensors_healthy: bool
    estimator_us: float = float("nan")
    autopilot_us: float = float("nan")
    comm_drop_rate: float = 0.0
    #: HEARTBEAT.base_mode flags of the mode flown (MANUAL_INPUT, STABILIZE, GUIDED, AUTO)
    mode_flags: int = 0
    estimate_converged: bool = True
    #: arming would pass its checks now
    armable: bool = True
    #: the mission's pose at mission time, the path's lag behind it (s), the disturbance estimate
    p_mission: np.ndarray | None = None
    path_lag: float = float("nan")
    disturbance: np.ndarray | None = None
    #: the tether's supply voltage (V, BAT_V_TETHER; NaN: unknown)
    supply_voltage: float = float("nan")

    @property
    def time_boot_ms(self) -> int:
        return int(self.time_usec // 1000) & 0xFFFFFFFF

    def world_velocity(self) -> np.ndarray:
        u, vv, w, _ = self.v
        north, east = kernel.to_ned(math.cos(self.p[3]), math.sin(self.p[3]), u, vv)
        return np.array([north, east, w])


def quaternion_from_yaw(psi: float) -> list[float]:
    return [math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)]


def heartbeat(s: Snapshot) -> object:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if s.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    base |= s.mode_flags
    return mavlink.MAVLink_heartbeat_message(VEHICLE_TYPE, AUTOPILOT_TYPE, base, s.mode.custom_mode,
                                             s.system_status, 3)


def sys_status(s: Snapshot) -> object:
    health = SENSORS if s.sensors_healthy else SENSORS & ~_STREAMED
    if not s.estimate_converged:
        health &= ~_S.MAV_SYS_STATUS_SENSOR_GPS
    if not s.armable:
        health &= ~_S.MAV_SYS_STATUS_PREARM_CHECK
    return mavlink.MAVLink_sys_status_message(SENSORS, SENSORS, health, 0, _millivolts(s.supply_voltage), -1, -1,
                                              int(min(max(s.comm_drop_rate, 0.0), 1.0) * 10000), 0, 0, 0, 0, 0)


def _millivolts(volts: float) -> int:
    """A voltage in mV for a uint16 field: UINT16_MAX (invalid) when unknown,
    at most UINT16_MAX - 1."""
    if not math.isfinite(volts) or volts < 0.0:
        return 65535
    return min(int(round(volts * 1000.0)), 65534)


#: POWER_STATUS.Vcc: the electronics' 5 V rail (nominal: the emulator has no board to measure)
VCC_MV = 5000


def battery_status(s: Snapshot) -> object:
    """The tether's supply as BATTERY_STATUS: the whole vehicle (FUNCTION_ALL;
    common.xml has no tether or external type: TYPE_UNKNOWN), the voltage in
    cell 0 (the spec's way for a battery whose cells are not measured: cell 0
    the total, the others UINT16_MAX), current, consumption and remaining
    unknown (-1), temperature unknown (INT16_MAX), charge state OK."""
    total = _millivolts(s.supply_voltage)
    cells = [total] + [65535] * 9
    if total == 65534 and math.isfinite(s.supply_voltage):  # beyond 65.534 V: the rest in cell 1
        cells[1] = min(int(round(s.supply_voltage * 1000.0)) - 65534, 65534)
    return mavlink.MAVLink_battery_status_message(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_UNKNOWN,
                                                  32767, cells, -1, -1, -1, -1, 0,
                                                  mavlink.MAV_BATTERY_CHARGE_STATE_OK, [0] * 4, 0, 0)


def power_status(s: Snapshot) -> object:
    """POWER_STATUS: Vcc the nominal 5 V rail, Vservo the thrusters' supply
    (the tether's voltage), both valid while the supply is known."""
    volts = _millivolts(s.supply_voltage)
    flags = mavlink.MAV_POWER_STATUS_BRICK_VALID | mavlink.MAV_POWER_STATUS_SERVO_VALID if volts != 65535 else 0
    return mavlink.MAVLink_power_status_message(VCC_MV, volts if volts != 65535 else 0, flags)


def system_time(s: Snapshot, unix_usec: int) -> object:
    """SYSTEM_TIME: time_unix_usec the wall clock's Unix time, time_boot_ms
    the autopilot's own clock -- the simulation time every other message is
    stamped with (faster than the wall clock when lockstep runs faster than
    real time)."""
    return mavlink.MAVLink_system_time_message(int(unix_usec), s.time_boot_ms)


def attitude(s: Snapshot) -> object:
    return mavlink.MAVLink_attitude_message(s.time_boot_ms, 0.0, 0.0, ssa(s.p[3]), 0.0, 0.0, float(s.v[3]))


def local_position_ned(s: Snapshot) -> object:
    vn, ve, vd = s.world_velocity()
    return mavlink.MAVLink_local_position_ned_message(s.time_boot_ms, *map(float, s.p[:3]), vn, ve, vd)


def global_position_int(s: Snapshot, origin: Origin) -> object:
    lat, lon, alt = origin.to_global_int(*map(float, s.p[:3]))
    vn, ve, vd = s.world_velocity()
    hdg = int(round(math.degrees(s.p[3]) % 360.0 * 100)) % 36000
    return mavlink.MAVLink_global_position_int_message(s.time_boot_ms, lat, lon, int(round(alt * 1000)),
                                                       int(round(-s.p[2] * 1000)), int(round(vn * 100)),
                                                       int(round(ve * 100)), int(round(vd * 100)), hdg)


def vfr_hud(s: Snapshot, origin: Origin) -> object:
    vn, ve, vd = s.world_velocity()
    throttle = int(round(100 * float(np.mean(np.abs(s.T_applied)))))
    heading = int(round(math.degrees(s.p[3]))) % 360
    return mavlink.MAVLink_vfr_hud_message(0.0, math.hypot(vn, ve), heading, throttle,
                                           origin.altitude - float(s.p[2]), -vd)


def servo_output_raw(s: Snapshot) -> object:
    pwm = [int(round(1500 + 400 * float(x))) for x in s.T_applied] + [0] * 11
    return mavlink.MAVLink_servo_output_raw_message(int(s.time_usec) & 0xFFFFFFFF, 0, *pwm)


def position_target_local_ned(s: Snapshot) -> object | None:
    if s.p_ref is None:
        return None
    vel = s.v_ref_world if s.v_ref_world is not None else np.zeros(4)
    ignore_accel = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
                    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
    return mavlink.MAVLink_position_target_local_ned_message(
        s.time_boot_ms, mavlink.MAV_FRAME_LOCAL_NED, ignore_accel, *map(float, s.p_ref[:3]),
        float(vel[0]), float(vel[1]), float(vel[2]), 0.0, 0.0, 0.0, ssa(float(s.p_ref[3])), float(vel[3]))


def _upper_triangle(P: np.ndarray, index: tuple) -> list[float]:
    """Row-major upper triangle of the 6x6 matrix P[index][:, index] (MAVLink's
    covariance layout); a state we do not estimate (None) has NaN variance and
    zero covariances."""
    out = []
    for i in range(6):
        for j in range(i, 6):
            a, b = index[i], index[j]
            if a is not None and b is not None:
                out.append(float(P[a, b]))
            else:
                out.append(float("nan") if i == j else 0.0)
    return out


def odometry(s: Snapshot) -> object:
    """The EKF's estimate with its covariance (docs/paper.md)."""
    # upper triangles of the 6x6 covariances over (x, y, z, roll, pitch, yaw)
    # and (u, v, w, p, q, r); roll and pitch are not estimated: NaN variance
    pose_cov = _upper_triangle(s.P, (0, 1, 2, None, None, 3))
    vel_cov = _upper_triangle(s.P, (4, 5, 6, None, None, 7))
    return mavlink.MAVLink_odometry_message(
        int(s.time_usec), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, *map(float, s.p[:3]),
        quaternion_from_yaw(float(s.p[3])), *map(float, s.v[:3]), 0.0, 0.0, float(s.v[3]), pose_cov, vel_cov,
        0, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100 if s.sensors_healthy else 0)


def ctrl_array(s: Snapshot) -> object:
    """CTRL: the control step's internals in :data:`CTRL_LAYOUT` order, the
    unused slots NaN (built every control step: plain floats, in one pass)."""
    P, nan = s.P, float("nan")
    std = [math.sqrt(max(float(P[i, i]), 0.0)) for i in range(3)]
    if s.p_ref is not None:
        p_ref, p = _floats(s.p_ref), _floats(s.p)
        error = [p_ref[i] - p[i] for i in range(4)]
        error[3] = ssa(error[3])
    else:
        p_ref = error = [nan] * 4
    data = (_floats(s.T_demand) + _floats(s.T_applied) + _floats(s.v_c) + error + p_ref
            + [float(s.mission_time), float(s.controller_us)] + std + [float(s.estimator_us), float(s.autopilot_us)]
            + [float(s.path_lag)] + (_floats(s.p_mission) if s.p_mission is not None else [nan] * 4)
            + (_floats(s.disturbance) if s.disturbance is not None else [nan] * 4))
    data += [nan] * (CTRL_LENGTH - len(data))
    return mavlink.MAVLink_debug_float_array_message(int(s.time_usec), CTRL_NAME.encode(), CTRL_ARRAY_ID, data)


def _floats(values) -> list[float]:
    return [float(x) for x in (values.tolist() if isinstance(values, np.ndarray) else values)]


def statustext(severity: int, text: str) -> object:
    return mavlink.MAVLink_statustext_message(severity, text[:50].encode("ascii", "replace"), 0, 0)


#: AUTOPILOT_VERSION.vendor_id and product_id: the project's own ("FA", 1), registered nowhere
VENDOR_ID = 0x4641
PRODUCT_ID = 1


def autopilot_version(uid: int, git_hash: str | None = None, software: int = 0) -> object:
    """AUTOPILOT_VERSION: flight_sw_version PX4's numbering (what
    QGroundControl's PX4 plugin checks), middleware_sw_version this
    software's own version, flight_custom_version the git commit's first 8
    bytes as PX4 sends them (:func:`autopilot.version.custom_version`), the
    vendor, product and uid."""
    return mavlink.MAVLink_autopilot_version_message(CAPABILITIES, FLIGHT_SW_VERSION, software, 0, 0,
                                                     custom_version(git_hash), [0] * 8, [0] * 8, VENDOR_ID,
                                                     PRODUCT_ID, uid, [0] * 18)


def attitude_quaternion(s: Snapshot) -> object:
    return mavlink.MAVLink_attitude_quaternion_message(s.time_boot_ms, *quaternion_from_yaw(ssa(float(s.p[3]))),
                                                       0.0, 0.0, float(s.v[3]), [0.0] * 4)


def extended_sys_state(s: Snapshot) -> object:
    """The landed state of a submarine: ON_GROUND (disarmed, or surfaced in
    SURFACE mode: QGroundControl offers Disarm only then), IN_AIR (armed:
    under way in the water), LANDING (armed, surfacing)."""
    if not s.armed:
        landed = mavlink.MAV_LANDED_STATE_ON_GROUND
    elif s.mode is Mode.SURFACE:
        landed = mavlink.MAV_LANDED_STATE_ON_GROUND if s.p[2] < SURFACED_DEPTH else mavlink.MAV_LANDED_STATE_LANDING
    else:
        landed = mavlink.MAV_LANDED_STATE_IN_AIR
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)


#: estimated depth (m) under which a surfacing vehicle counts as surfaced
SURFACED_DEPTH = 0.2


def protocol_version() -> object:
    return mavlink.MAVLink_protocol_version_message(PROTOCOL_VERSION, 100, PROTOCOL_VERSION, [0] * 8, [0] * 8)


def home_position(origin: Origin, time_usec: int) -> object:
    return mavlink.MAVLink_home_position_message(int(round(origin.latitude * 1e7)), int(round(origin.longitude * 1e7)),
                                                 int(round(origin.altitude * 1000)), 0.0, 0.0, 0.0,
                                                 [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(time_usec))


def gps_global_origin(origin: Origin, time_usec: int) -> object:
    return mavlink.MAVLink_gps_global_origin_message(int(round(origin.latitude * 1e7)),
                                                     int(round(origin.longitude * 1e7)),
                                                     int(round(origin.altitude * 1000)), int(time_usec))
