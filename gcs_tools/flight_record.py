"""A flight's MAVLink telemetry turned back into a :class:`RunRecord`.

The autopilot streams, every control step, its own internals
(DEBUG_FLOAT_ARRAY "CTRL", laid out as
:data:`autopilot.telemetry.CTRL_LAYOUT`) and the simulator's truth of the
step (HIL_STATE_QUATERNION, relayed when it arrives, with the next step),
both stamped with the step's simulation time.  Joining the two on ``time_usec`` over the
mission gives the same time series the in-process study records, so the
same figures of merit and plots apply to a HIL flight or its log.
"""
from __future__ import annotations

import math
from typing import Iterable

import numpy as np

from uuv_core import dynamics as kernel
from uuv_core.gnc import ssa
from uuv_core.mavlink.ctrl import CTRL_LAYOUT, CTRL_NAME
from uuv_core.mavlink.fields import decode_text
from uuv_core.geodesy import Origin

from .run_record import RunRecord


def truth_pose(msg, origin: Origin) -> tuple[np.ndarray, np.ndarray]:
    """(pose [x, y, z, psi], body velocity [u, v, w, r]) from HIL_STATE_QUATERNION."""
    n, e, d = origin.to_local(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
    q0, q1, q2, q3 = msg.attitude_quaternion
    psi = math.atan2(2.0 * (q0 * q3 + q1 * q2), 1.0 - 2.0 * (q2 * q2 + q3 * q3))
    vn, ve, vd = msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01
    u, v = kernel.to_body(math.cos(psi), math.sin(psi), vn, ve)
    return np.array([n, e, d, psi]), np.array([u, v, vd, msg.yawspeed])


def record_from_messages(messages: Iterable, origin: Origin, controller: str = "fbstt",
                         scenario: str = "hil") -> RunRecord:
    """The mission part of a flight (the steps with a finite mission time)."""
    truth: dict[int, object] = {}
    ctrl: dict[int, list[float]] = {}
    for msg in messages:
        kind = msg.get_type()
        if kind == "HIL_STATE_QUATERNION":
            truth[int(msg.time_usec)] = msg
        elif kind == "DEBUG_FLOAT_ARRAY" and decode_text(msg.name) == CTRL_NAME:
            data = list(msg.data)
            if math.isfinite(data[CTRL_LAYOUT["mission_time"].start]):
                ctrl[int(msg.time_usec)] = data
    times = sorted(t for t in ctrl if t in truth)
    if not times:
        raise ValueError("no mission steps with both truth and controller telemetry in the log")
    # one mission: keep the last contiguous run of mission time starting near 0
    mission_time = np.array([ctrl[t][CTRL_LAYOUT["mission_time"].start] for t in times])
    starts = np.flatnonzero(np.diff(mission_time) < 0) + 1
    first = int(starts[-1]) if len(starts) else 0
    times = times[first:]

    def column(name: str) -> np.ndarray:
        sl = CTRL_LAYOUT[name]
        return np.array([ctrl[t][sl] for t in times], dtype=float)

    # a path flown late (a reference governor's lag) ends after the mission's
    # clock: the mission's steps are those up to the path's last time
    mission_time, lag = column("mission_time")[:, 0], column("path_lag")[:, 0]
    path_time = mission_time - np.where(np.isfinite(lag), lag, 0.0)
    times = [t for t, m in zip(times, mission_time) if m <= path_time[-1] + 1e-6]

    poses, vels = zip(*(truth_pose(truth[t], origin) for t in times))
    p_ref = column("p_ref")
    error = column("error")
    p_est = p_ref - error
    p_est[:, 3] = p_ref[:, 3] - error[:, 3]
    # the mission's pose at mission time (a log without it: the tracked reference)
    p_mission = column("p_mission")
    p_mission = np.where(np.isfinite(p_mission), p_mission, p_ref)
    p_true = np.array(poses)
    # unwrap the true heading onto the reference's branch for the errors
    p_true[:, 3] = p_mission[:, 3] - ssa(p_mission[:, 3] - p_true[:, 3])
    lag = column("path_lag")[:, 0]
    extra = {"steps_in_log": len(ctrl), "sim_time_start_s": times[0] * 1e-6}
    if np.any(np.isfinite(lag)):
        extra |= {"path_lag_final_s": float(lag[-1]), "path_lag_max_s": float(np.nanmax(lag))}
    return RunRecord(
        controller=controller, scenario=scenario, t=column("mission_time")[:, 0],
        p_true=p_true, p_desired=p_mission, p_estimate=p_est, p_measured=None, v_c=column("v_c"),
        v_true=np.array(vels), T_demand=column("T_demand"), T_applied=column("T_applied"),
        step_time_s=column("controller_us")[:, 0] * 1e-6, extra=extra, p_path=p_ref,
    )
