"""MAVLink telemetry as a Foxglove 3-D scene (``foxglove.SceneUpdate``).

One stateful function object, :class:`SceneBuilder`, turns the stream of
MAVLink messages a ground station receives into Foxglove scene messages;
the MCAP logger (:class:`gcs_tools.mcap_log.McapLogger`, ``scene=``) writes
them to the log and the live view (:mod:`gcs_tools.live_view`) serves them
over the Foxglove WebSocket protocol.  The messages are the foxglove-sdk
classes (:mod:`foxglove.messages`), encoded by the SDK as protobuf with the
SDK's schemas, so Foxglove reads them as its own well-known types.

Topics
------
=====================  ====================================================================
topic                  content (all ``foxglove.SceneUpdate``)
=====================  ====================================================================
``/scene/vehicle``     the estimated vehicle: a box ``length x width x height`` of
                       configs/falcon.toml at LOCAL_POSITION_NED x, y, z, turned by ATTITUDE
                       roll, pitch, yaw; one update per LOCAL_POSITION_NED once an ATTITUDE
                       has been received
``/scene/truth``       the simulator's truth, when the stream has HIL_STATE_QUATERNION and
                       the builder an origin: the same box, translucent, one update per message
``/scene/paths``       the reference path (a line strip through every POSITION_TARGET_LOCAL_NED
                       x, y, z received) and the travelled path (a line strip through every
                       LOCAL_POSITION_NED x, y, z received; thinned beyond
                       ``max_path_points``); published at most once per ``path_period`` of
                       log time, each update with the whole paths
``/scene/current``     the ocean current at the vehicle: an arrow along the current's
                       direction, ``arrow_seconds`` of drift long; only when
                       ``current`` gives one (default :func:`wind_cov_current`)
=====================  ====================================================================

Frames: every entity is in frame ``ned`` (local NED metres from the
mission origin, z down), with orientations body FRD -> NED as MAVLink gives
them.  The MCAP log's ``/tf`` (and the live view's) carries the constant
``world`` (ENU, z up, Foxglove's default view) -> ``ned`` transform: the
rotation of 180 deg about (1, 1, 0)/sqrt(2), which maps north to world y and
down to world -z.  So nothing is converted: the numbers in the scene are the
numbers on the wire, and Foxglove draws the vehicle below the surface.

Timestamps are the messages' log times (the ground station's receive
time, ns since the Unix epoch): the playback clock of the MCAP log and of
the live view alike.

A builder is fed from one thread (the link's receive thread); it is not
thread-safe.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from foxglove.messages import (
    ArrowPrimitive, Color, CubePrimitive, LinePrimitive, LinePrimitiveLineType, Point3, Pose, Quaternion,
    SceneEntity, SceneUpdate, Timestamp, Vector3,
)
from scipy.spatial.transform import Rotation

from uuv_core.config import Section
from uuv_core.geodesy import Origin
from uuv_core.mavlink.fields import finite
from uuv_core.mavlink.link import mavlink

__all__ = [
    "SceneBuilder", "VehicleSize", "vehicle_size", "no_current", "wind_cov_current", "current_arrow",
    "quaternion_from_euler",
    "SCENE_TOPICS", "TOPIC_SCENE_VEHICLE", "TOPIC_SCENE_TRUTH", "TOPIC_SCENE_PATHS", "TOPIC_SCENE_CURRENT",
    "FRAME_NED", "ENTITY_VEHICLE", "ENTITY_TRUTH", "ENTITY_REFERENCE_PATH", "ENTITY_TRAVELLED_PATH",
    "ENTITY_CURRENT",
]

TOPIC_SCENE_VEHICLE = "/scene/vehicle"
TOPIC_SCENE_TRUTH = "/scene/truth"
TOPIC_SCENE_PATHS = "/scene/paths"
TOPIC_SCENE_CURRENT = "/scene/current"
#: every scene topic -> its foxglove-sdk message class (whose get_schema() the channel carries)
SCENE_TOPICS = {TOPIC_SCENE_VEHICLE: SceneUpdate, TOPIC_SCENE_TRUTH: SceneUpdate,
                TOPIC_SCENE_PATHS: SceneUpdate, TOPIC_SCENE_CURRENT: SceneUpdate}

FRAME_NED = "ned"
ENTITY_VEHICLE = "vehicle/estimate"
ENTITY_TRUTH = "vehicle/truth"
ENTITY_REFERENCE_PATH = "path/reference"
ENTITY_TRAVELLED_PATH = "path/travelled"
ENTITY_CURRENT = "current"

# colours (r, g, b, a)
_VEHICLE_COLOR = (1.0, 0.55, 0.0, 1.0)
_TRUTH_COLOR = (0.2, 0.6, 1.0, 0.35)
_REFERENCE_COLOR = (0.1, 0.85, 0.3, 1.0)
_TRAVELLED_COLOR = (1.0, 0.55, 0.0, 1.0)
_CURRENT_COLOR = (0.3, 0.9, 1.0, 0.9)

#: line thickness of the paths, m
PATH_THICKNESS = 0.05


@dataclass(frozen=True)
class VehicleSize:
    """The vehicle's box: extents along body x (length), y (width), z (height), m."""

    length: float
    width: float
    height: float


def vehicle_size(config: str = "falcon.toml") -> VehicleSize:
    """The Falcon's box from the ``[vehicle]`` section of configs/falcon.toml."""
    vehicle = Section.load(config).section("vehicle")
    return VehicleSize(vehicle.number("length", gt=0.0), vehicle.number("width", gt=0.0),
                       vehicle.number("height", gt=0.0))


def no_current(msg) -> tuple[float, float] | None:
    """A current source that never gives one (a scene without the arrow)."""
    return None


def wind_cov_current(msg) -> tuple[float, float] | None:
    """The ocean current (north, east) in m/s that a message tells, or None:
    the simulator's truth carries it as WIND_COV ``wind_x``, ``wind_y``
    (docs/hil_protocol.md), relayed by the autopilot.  The builder keeps the
    latest value a message gave; an arrow is drawn once there is one."""
    if msg.get_type() != "WIND_COV":
        return None
    return float(msg.wind_x), float(msg.wind_y)


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the rotation body FRD -> NED from the Euler angles
    of the zyx convention, R = Rz(yaw) Ry(pitch) Rx(roll) (Fossen 2021,
    section 2.2), by scipy's Rotation."""
    x, y, z, w = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
    return float(x), float(y), float(z), float(w)


def _stamp(log_time_ns: int) -> Timestamp:
    sec, nsec = divmod(max(int(log_time_ns), 0), 1_000_000_000)
    return Timestamp(sec, nsec)


def _color(rgba) -> Color:
    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _pose(x: float, y: float, z: float, q_xyzw) -> Pose:
    return Pose(position=Vector3(x=float(x), y=float(y), z=float(z)),
                orientation=Quaternion(x=q_xyzw[0], y=q_xyzw[1], z=q_xyzw[2], w=q_xyzw[3]))


def _box(entity_id: str, log_time_ns: int, position, q_xyzw, size: VehicleSize, rgba) -> SceneUpdate:
    cube = CubePrimitive(pose=_pose(*position, q_xyzw), size=Vector3(x=size.length, y=size.width, z=size.height),
                         color=_color(rgba))
    return SceneUpdate(entities=[SceneEntity(timestamp=_stamp(log_time_ns), frame_id=FRAME_NED, id=entity_id,
                                             cubes=[cube])])


def _line(points: list[Point3], rgba) -> LinePrimitive:
    return LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_pose(0.0, 0.0, 0.0, (0.0, 0.0, 0.0, 1.0)),
                         thickness=PATH_THICKNESS, scale_invariant=False, points=points, color=_color(rgba))


def current_arrow(north: float, east: float, position, log_time_ns: int, arrow_seconds: float = 10.0) -> SceneUpdate:
    """An arrow at ``position`` (NED, m) along the current (``north``,
    ``east``, m/s), as long as the water drifts in ``arrow_seconds``: a
    yaw of atan2(east, north) about the NED z axis turns the arrow's +x
    (Foxglove's arrow axis) from north onto the current."""
    speed = math.hypot(north, east)
    chi = math.atan2(east, north)
    length = max(speed * arrow_seconds, 0.05)
    head = min(0.3 * length, 0.4)
    arrow = ArrowPrimitive(pose=_pose(*position, quaternion_from_euler(0.0, 0.0, chi)),
                           shaft_length=length - head, shaft_diameter=0.05, head_length=head, head_diameter=0.15,
                           color=_color(_CURRENT_COLOR))
    return SceneUpdate(entities=[SceneEntity(timestamp=_stamp(log_time_ns), frame_id=FRAME_NED, id=ENTITY_CURRENT,
                                             arrows=[arrow])])


class SceneBuilder:
    """MAVLink messages in, Foxglove scene messages out (see the module docstring).

    :param origin: the local NED origin; without it the truth
        (HIL_STATE_QUATERNION carries lat/lon/alt) is not drawn.
    :param size: the vehicle's box (default: configs/falcon.toml).
    :param current: ``msg -> (north, east) m/s or None``, the current's source
        (default :func:`wind_cov_current`: the simulator's WIND_COV).
    :param path_period: the paths are published at most this often, s of log time.
    :param max_path_points: a path longer than this is thinned to every other
        point, the first and the newest kept, so that an update stays bounded
        on a long flight (2000 points are 10 Hz samples for 200 s, more than
        the paper's helix; both paths whole are then about 116 kB a second).
    :param sysid: only messages from this MAVLink system are drawn (None: any).
    """

    def __init__(self, origin: Origin | None = None, size: VehicleSize | None = None,
                 current: Callable[[object], tuple[float, float] | None] = wind_cov_current,
                 path_period: float = 1.0,
                 max_path_points: int = 2000, arrow_seconds: float = 10.0, sysid: int | None = None):
        if not (math.isfinite(path_period) and path_period >= 0.0):
            raise ValueError(f"path_period must be a finite number >= 0, got {path_period}")
        if max_path_points < 2:
            raise ValueError(f"max_path_points must be at least 2, got {max_path_points}")
        self.origin = origin
        self.size = size if size is not None else vehicle_size()
        self.current = current
        self.path_period_ns = int(path_period * 1e9)
        self.max_path_points = int(max_path_points)
        self.arrow_seconds = float(arrow_seconds)
        self.sysid = sysid
        self.reference: list[Point3] = []
        self.travelled: list[Point3] = []
        self._attitude: tuple[float, float, float] | None = None  # roll, pitch, yaw of the latest ATTITUDE
        self._position: tuple[float, float, float] | None = None  # the latest LOCAL_POSITION_NED
        self._current: tuple[float, float] | None = None
        self._paths_due_ns: int | None = None
        self._paths_changed = False

    def update(self, msg, log_time_ns: int) -> list[tuple[str, SceneUpdate]]:
        """The (topic, message) pairs that ``msg``, received at
        ``log_time_ns``, adds to the scene (often none)."""
        if self.sysid is not None and msg.get_srcSystem() != self.sysid:
            return []
        out: list[tuple[str, SceneUpdate]] = []
        kind = msg.get_type()
        if kind == "ATTITUDE":
            if finite(msg.roll, msg.pitch, msg.yaw):
                self._attitude = (float(msg.roll), float(msg.pitch), float(msg.yaw))
        elif kind == "LOCAL_POSITION_NED":
            if finite(msg.x, msg.y, msg.z):
                self._position = (float(msg.x), float(msg.y), float(msg.z))
                self._append(self.travelled, self._position)
                if self._attitude is not None:
                    out.append((TOPIC_SCENE_VEHICLE, _box(ENTITY_VEHICLE, log_time_ns, self._position,
                                                          quaternion_from_euler(*self._attitude), self.size,
                                                          _VEHICLE_COLOR)))
                if self._current is not None:
                    out.append((TOPIC_SCENE_CURRENT, current_arrow(*self._current, self._position, log_time_ns,
                                                                   self.arrow_seconds)))
        elif kind == "HIL_STATE_QUATERNION":
            if self.origin is not None:
                n, e, d = self.origin.to_local(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
                qw, qx, qy, qz = (float(c) for c in msg.attitude_quaternion)
                if finite(n, e, d, qw, qx, qy, qz):
                    out.append((TOPIC_SCENE_TRUTH, _box(ENTITY_TRUTH, log_time_ns, (n, e, d), (qx, qy, qz, qw),
                                                        self.size, _TRUTH_COLOR)))
        elif kind == "POSITION_TARGET_LOCAL_NED":
            if _is_local_position_target(msg) and finite(msg.x, msg.y, msg.z):
                self._append(self.reference, (float(msg.x), float(msg.y), float(msg.z)))
        current = self.current(msg)
        if current is not None and finite(*current):
            self._current = (float(current[0]), float(current[1]))
        paths = self._paths(log_time_ns)
        if paths is not None:
            out.append((TOPIC_SCENE_PATHS, paths))
        return out

    def _append(self, path: list[Point3], p) -> None:
        path.append(Point3(x=p[0], y=p[1], z=p[2]))
        if len(path) > self.max_path_points:
            del path[1:-1:2]  # every other point, the first and the newest kept
        self._paths_changed = True

    def _paths(self, log_time_ns: int) -> SceneUpdate | None:
        """Both paths whole, when they changed and ``path_period`` has passed."""
        if not self._paths_changed or (self._paths_due_ns is not None and log_time_ns < self._paths_due_ns):
            return None
        self._paths_due_ns = log_time_ns + self.path_period_ns
        self._paths_changed = False
        stamp = _stamp(log_time_ns)
        entities = [SceneEntity(timestamp=stamp, frame_id=FRAME_NED, id=entity_id, lines=[_line(list(points), rgba)])
                    for entity_id, points, rgba in ((ENTITY_REFERENCE_PATH, self.reference, _REFERENCE_COLOR),
                                                    (ENTITY_TRAVELLED_PATH, self.travelled, _TRAVELLED_COLOR))
                    if len(points) >= 2]
        return SceneUpdate(entities=entities) if entities else None


def _is_local_position_target(msg) -> bool:
    """A POSITION_TARGET_LOCAL_NED whose x, y, z are a position in local NED."""
    ignored = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
               | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
    return int(msg.coordinate_frame) == mavlink.MAV_FRAME_LOCAL_NED and not int(msg.type_mask) & ignored
