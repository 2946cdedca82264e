"""The Foxglove channels derived from MAVLink that the MCAP log and the live
view both carry: the vehicle's poses, ``/tf`` and ``/log``, as foxglove-sdk
messages (:mod:`foxglove.messages`, encoded by the SDK as protobuf with the
SDK's schemas), so Foxglove's 3-D, plot and log panels read them as its own
well-known types.

===========================  ========================  ==========================================
topic                        schema                    from
===========================  ========================  ==========================================
``/vehicle/pose_truth``      foxglove.PoseInFrame      HIL_STATE_QUATERNION (lat/lon/alt -> NED by
                                                       the origin; needs ``origin``)
``/vehicle/pose_estimate``   foxglove.PoseInFrame      ODOMETRY x, y, z, q (frame MAV_FRAME_LOCAL_NED,
                                                       all finite)
``/vehicle/pose_reference``  foxglove.PoseInFrame      POSITION_TARGET_LOCAL_NED x, y, z, yaw
                                                       (identity orientation if yaw is ignored)
``/log``                     foxglove.Log              STATUSTEXT (MAV_SEVERITY -> foxglove level)
``/tf``                      foxglove.FrameTransform   ``world`` (ENU, z up) -> ``ned`` (constant,
                                                       before a pose once a second of log time)
                                                       and ``ned`` -> ``base_link`` (the truth pose)
===========================  ========================  ==========================================

All poses are in frame ``ned`` (local NED metres from the origin; quaternions
body FRD -> NED as MAVLink gives them, reordered to x, y, z, w).  Every
``timestamp`` is the receive time (the log time, the playback clock).

A builder is fed from one thread (the link's receive thread); it is not
thread-safe.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from foxglove.messages import FrameTransform, Log, LogLevel, Pose, PoseInFrame, Quaternion, Timestamp, Vector3

from uuv_core.geodesy import Origin
from uuv_core.mavlink.fields import decode_text
from uuv_core.mavlink.link import mavlink

__all__ = [
    "DerivedBuilder", "Derived", "SEVERITY_TO_FOXGLOVE_LEVEL", "DERIVED_TOPICS", "TOPIC_POSE_TRUTH",
    "TOPIC_POSE_ESTIMATE", "TOPIC_POSE_REFERENCE", "TOPIC_LOG", "TOPIC_TF", "FRAME_NED", "FRAME_WORLD",
    "FRAME_BASE_LINK", "NED_IN_WORLD", "stamp",
]

TOPIC_POSE_TRUTH = "/vehicle/pose_truth"
TOPIC_POSE_ESTIMATE = "/vehicle/pose_estimate"
TOPIC_POSE_REFERENCE = "/vehicle/pose_reference"
TOPIC_LOG = "/log"
TOPIC_TF = "/tf"
FRAME_WORLD = "world"
FRAME_NED = "ned"
FRAME_BASE_LINK = "base_link"
#: every derived topic -> its foxglove-sdk message class (whose get_schema() the channel carries)
DERIVED_TOPICS = {TOPIC_POSE_TRUTH: PoseInFrame, TOPIC_POSE_ESTIMATE: PoseInFrame,
                  TOPIC_POSE_REFERENCE: PoseInFrame, TOPIC_LOG: Log, TOPIC_TF: FrameTransform}

#: the rotation (x, y, z, w) of ``ned`` in ``world`` (ENU): 180 deg about (1, 1, 0)/sqrt(2)
NED_IN_WORLD = (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)
_WORLD_TF_PERIOD_NS = 1_000_000_000

#: MAV_SEVERITY -> foxglove.Log level (EMERGENCY/ALERT/CRITICAL are FATAL, NOTICE is INFO)
SEVERITY_TO_FOXGLOVE_LEVEL = {
    mavlink.MAV_SEVERITY_EMERGENCY: 5, mavlink.MAV_SEVERITY_ALERT: 5, mavlink.MAV_SEVERITY_CRITICAL: 5,
    mavlink.MAV_SEVERITY_ERROR: 4, mavlink.MAV_SEVERITY_WARNING: 3, mavlink.MAV_SEVERITY_NOTICE: 2,
    mavlink.MAV_SEVERITY_INFO: 2, mavlink.MAV_SEVERITY_DEBUG: 1,
}
_LEVELS = {int(level.value): level for level in (LogLevel.Unknown, LogLevel.Debug, LogLevel.Info, LogLevel.Warning,
                                                   LogLevel.Error, LogLevel.Fatal)}


class Derived(NamedTuple):
    """One derived message: its topic, the foxglove-sdk message, and the
    stream it belongs to for a rate cap (None: an event, never thinned)."""

    topic: str
    message: object
    stream: str | None


def stamp(ns: int) -> Timestamp:
    sec, nsec = divmod(max(int(ns), 0), 1_000_000_000)
    return Timestamp(sec, nsec)


def _pose(x, y, z, q_wxyz) -> tuple | None:
    """((x, y, z), (qx, qy, qz, qw)) when all finite."""
    qw, qx, qy, qz = (float(c) for c in q_wxyz)
    values = (float(x), float(y), float(z), qw, qx, qy, qz)
    if not all(math.isfinite(v) for v in values):
        return None
    return values[:3], (qx, qy, qz, qw)


class DerivedBuilder:
    """MAVLink messages in, the derived Foxglove messages out (module docstring).

    :param origin: the local NED origin; without it there is no truth pose
        (HIL_STATE_QUATERNION carries lat/lon/alt)."""

    def __init__(self, origin: Origin | None = None):
        self.origin = origin
        self._last_world_tf_ns: int | None = None

    def update(self, msg, receive_ns: int) -> list[Derived]:
        """The derived messages of ``msg`` received at ``receive_ns`` (often none)."""
        kind = msg.get_type()
        out: list[Derived] = []
        if kind == "HIL_STATE_QUATERNION":
            if self.origin is None:
                return out
            n, e, d = self.origin.to_local(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
            pose = _pose(n, e, d, msg.attitude_quaternion)
            if pose is not None:
                self._pose_out(out, TOPIC_POSE_TRUTH, pose, receive_ns)
                position, q = pose
                out.append(Derived(TOPIC_TF, FrameTransform(
                    timestamp=stamp(receive_ns), parent_frame_id=FRAME_NED, child_frame_id=FRAME_BASE_LINK,
                    translation=Vector3(x=position[0], y=position[1], z=position[2]),
                    rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])), f"{TOPIC_TF} {FRAME_BASE_LINK}"))
        elif kind == "ODOMETRY":
            if int(msg.frame_id) == mavlink.MAV_FRAME_LOCAL_NED:
                pose = _pose(msg.x, msg.y, msg.z, msg.q)
                if pose is not None:
                    self._pose_out(out, TOPIC_POSE_ESTIMATE, pose, receive_ns)
        elif kind == "POSITION_TARGET_LOCAL_NED":
            mask = int(msg.type_mask)
            ignored = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                       | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
            if int(msg.coordinate_frame) == mavlink.MAV_FRAME_LOCAL_NED and not mask & ignored:
                yaw = float(msg.yaw)
                if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE or not math.isfinite(yaw):
                    q = (1.0, 0.0, 0.0, 0.0)
                else:
                    q = (math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0))
                pose = _pose(msg.x, msg.y, msg.z, q)
                if pose is not None:
                    self._pose_out(out, TOPIC_POSE_REFERENCE, pose, receive_ns)
        elif kind == "STATUSTEXT":
            level = _LEVELS[SEVERITY_TO_FOXGLOVE_LEVEL.get(int(msg.severity), 0)]
            out.append(Derived(TOPIC_LOG, Log(
                timestamp=stamp(receive_ns), level=level, message=decode_text(msg.text),
                name=f"mavlink/{msg.get_srcSystem()}/{msg.get_srcComponent()}", file="", line=0), None))
        return out

    def _pose_out(self, out: list, topic: str, pose, receive_ns: int) -> None:
        last = self._last_world_tf_ns
        if last is None or receive_ns - last >= _WORLD_TF_PERIOD_NS or receive_ns < last:
            self._last_world_tf_ns = receive_ns
            x, y, z, w = NED_IN_WORLD
            out.append(Derived(TOPIC_TF, FrameTransform(
                timestamp=stamp(receive_ns), parent_frame_id=FRAME_WORLD, child_frame_id=FRAME_NED,
                translation=Vector3(x=0.0, y=0.0, z=0.0), rotation=Quaternion(x=x, y=y, z=z, w=w)), None))
        position, q = pose
        out.append(Derived(topic, PoseInFrame(
            timestamp=stamp(receive_ns), frame_id=FRAME_NED,
            pose=Pose(position=Vector3(x=position[0], y=position[1], z=position[2]),
                      orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))), topic))
