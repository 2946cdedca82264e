"""`uuv-gcs view`: the vehicle's telemetry live in Foxglove, over the Foxglove WebSocket protocol.

:class:`LiveView` is a ground-station message sink (a ``VehicleLink``
``on_message``) that serves, through foxglove-sdk's WebSocket server
(``foxglove.start_server``, subprotocol ``foxglove.sdk.v1``), the channels
the MCAP log has, so the shipped layout (configs/foxglove_layout.json)
works on a running flight as on a log:

* ``/mavlink/{sysid}/{compid}/{TYPE}``: every MAVLink message as JSON with the
  log's JSON Schema (:func:`gcs_tools.mcap_log.mavlink_record`,
  :func:`gcs_tools.mcap_log.mavlink_json_schema`);
* ``/scene/...``: the 3-D scene of :class:`gcs_tools.foxglove_scene.SceneBuilder`,
  the same builder the logger runs;
* ``/tf``: ``world`` (ENU) -> ``ned``, once a second (the log's constant
  transform), and ``ned`` -> ``base_link`` from the truth
  (HIL_STATE_QUATERNION, with an origin), as the log has them;
* ``/log``: STATUSTEXT as ``foxglove.Log``.

Every message's log time is its receive time (wall clock, ns), as in the
log.  The server binds to loopback unless told otherwise: the telemetry of
a vehicle is not for the whole network by default.

Each channel carries at most ``max_rate`` messages a second of wall time
(50 by default): lockstep runs many times faster than real time, and a
person, and Foxglove's panels, need 10-50 Hz, while a flood at 25x the
real-time rates fills the server's per-client backlog until it drops what
waited longest (the scene's paths among it).  The scene builder still sees
every message, so the paths gain every sample.  What is not a stream of
state is never thinned: STATUSTEXT (and ``/log``), the answers and events of
the parameter, command and mission protocols (:func:`_event`: a
PARAM_VALUE burst is a parameter list, each one needed), and the paths
(their own period).  The MCAP log keeps everything.
"""
from __future__ import annotations

import json
import math
import sys
import time
from typing import Callable

import foxglove
from foxglove.channels import FrameTransformChannel, LogChannel, SceneUpdateChannel
from foxglove.messages import FrameTransform, Log, LogLevel, Quaternion, Timestamp, Vector3

from uuv_core.geodesy import Origin

from .foxglove_scene import FRAME_NED, TOPIC_SCENE_PATHS, SceneBuilder
from .mcap_log import (
    FRAME_BASE_LINK, FRAME_WORLD, SEVERITY_TO_FOXGLOVE_LEVEL, TOPIC_LOG, TOPIC_TF, mavlink_json_schema,
    mavlink_record,
)

__all__ = ["LiveView", "DEFAULT_HOST", "DEFAULT_PORT", "DEFAULT_MAX_RATE", "run_view"]

DEFAULT_HOST = "127.0.0.1"
#: Foxglove's usual WebSocket port
DEFAULT_PORT = 8765
#: messages a second of wall time per channel (module docstring)
DEFAULT_MAX_RATE = 50.0
#: the rotation of ``ned`` in ``world`` (ENU): 180 deg about (1, 1, 0)/sqrt(2), as in the log
_NED_IN_WORLD = (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)
_WORLD_TF_PERIOD_NS = 1_000_000_000
_LEVELS = {int(level.value): level for level in (LogLevel.Unknown, LogLevel.Debug, LogLevel.Info, LogLevel.Warning,
                                                   LogLevel.Error, LogLevel.Fatal)}


#: the answers and events among the messages a vehicle sends (and MISSION_*): never thinned
_EVENTS = frozenset({"STATUSTEXT", "PARAM_VALUE", "COMMAND_ACK", "AUTOPILOT_VERSION", "PROTOCOL_VERSION",
                     "GPS_GLOBAL_ORIGIN"})
#: the smallest rate cap (a message a quarter of an hour); 0 is no cap
MIN_RATE = 1e-3


def _event(msgname: str) -> bool:
    """A message that is an event or a protocol answer, not a stream of state: never thinned."""
    return msgname in _EVENTS or msgname.startswith("MISSION_")


def _stamp(ns: int) -> Timestamp:
    sec, nsec = divmod(max(int(ns), 0), 1_000_000_000)
    return Timestamp(sec, nsec)


def _text(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).decode("utf-8", errors="replace")
    return str(raw).rstrip("\x00")


class LiveView:
    """Serves received MAVLink messages to Foxglove clients (see the module docstring).

    :param origin: the local NED origin (for the truth box and ``base_link``).
    :param host: the address to bind (default loopback).
    :param port: the TCP port (0: any free one; :attr:`port` tells which).
    :param scene: the scene builder (default ``SceneBuilder(origin)``).
    :param max_rate: at most this many messages a second of wall (log)
        time on each channel, the first after each 1 / max_rate s served and
        those between them not (module docstring); 0 serves every message.

    Call it with each received message (from the link's receive thread);
    :meth:`close` stops the server.  :attr:`count` is the MAVLink messages
    served, :attr:`thinned` those the rate cap dropped (the scene is thinned
    alike and not counted).
    """

    def __init__(self, origin: Origin | None = None, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 scene: SceneBuilder | None = None, name: str = "uuv-gcs", max_rate: float = DEFAULT_MAX_RATE):
        if not (math.isfinite(max_rate) and (max_rate == 0.0 or max_rate >= MIN_RATE)):
            raise ValueError(f"max_rate must be 0 (no cap) or a finite number >= {MIN_RATE:g} "
                             f"(messages a second), got {max_rate}")
        self._period_ns = int(1e9 / max_rate) if max_rate > 0.0 else 0
        self._next_ns: dict[str, int] = {}
        self.thinned = 0
        self.origin = origin
        self.scene = scene if scene is not None else SceneBuilder(origin)
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        self.host = host
        self.port = self.server.port
        self.count = 0
        self.skipped = 0
        self._channels: dict[object, object] = {}
        self._last_world_tf_ns: int | None = None

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _due(self, topic: str, now: int) -> bool:
        """Whether ``topic`` may carry a message at ``now`` (ns) under the rate cap."""
        if not self._period_ns:
            return True
        due = self._next_ns.get(topic)
        if due is not None and due - self._period_ns <= now < due:
            return False
        # on the period's grid while messages keep coming; restarted after a gap,
        # or when the wall clock was stepped back (the log time is time.time_ns)
        on_grid = due is not None and due <= now < due + self._period_ns
        self._next_ns[topic] = due + self._period_ns if on_grid else now + self._period_ns
        return True

    def _channel(self, key, make: Callable[[], object]):
        channel = self._channels.get(key)
        if channel is None:
            channel = self._channels[key] = make()
        return channel

    def __call__(self, msg, receive_time_ns: int | None = None) -> None:
        now = time.time_ns() if receive_time_ns is None else int(receive_time_ns)
        try:
            record, _ = mavlink_record(msg)
        except ValueError:  # BAD_DATA, an unknown message
            self.skipped += 1
            return
        cls = type(msg)
        topic = f"/mavlink/{record['_sysid']}/{record['_compid']}/{cls.msgname}"
        channel = self._channel(topic, lambda: foxglove.Channel(
            topic, message_encoding="json", context=self.context,
            schema=foxglove.Schema(name=f"mavlink.{cls.msgname}", encoding="jsonschema",
                                   data=json.dumps(mavlink_json_schema(cls)).encode())))
        if _event(cls.msgname) or self._due(topic, now):
            channel.log(json.dumps(record, separators=(",", ":"), allow_nan=False).encode(), log_time=now)
            self.count += 1
        else:
            self.thinned += 1
        for scene_topic, scene_msg in self.scene.update(msg, now):  # every message: the paths gain every sample
            if scene_topic == TOPIC_SCENE_PATHS or self._due(scene_topic, now):
                self._channel(scene_topic, lambda: SceneUpdateChannel(scene_topic, context=self.context)).log(
                    scene_msg, log_time=now)
        self._transforms(msg, now)
        if cls.msgname == "STATUSTEXT":
            level = _LEVELS[SEVERITY_TO_FOXGLOVE_LEVEL.get(int(msg.severity), 0)]
            self._channel(TOPIC_LOG, lambda: LogChannel(TOPIC_LOG, context=self.context)).log(
                Log(timestamp=_stamp(now), level=level, message=_text(msg.text),
                    name=f"mavlink/{record['_sysid']}/{record['_compid']}"), log_time=now)

    def _transforms(self, msg, now: int) -> None:
        tf = self._channel(TOPIC_TF, lambda: FrameTransformChannel(TOPIC_TF, context=self.context))
        if self._last_world_tf_ns is None or now - self._last_world_tf_ns >= _WORLD_TF_PERIOD_NS:
            self._last_world_tf_ns = now
            tf.log(FrameTransform(timestamp=_stamp(now), parent_frame_id=FRAME_WORLD, child_frame_id=FRAME_NED,
                                  translation=Vector3(x=0.0, y=0.0, z=0.0),
                                  rotation=Quaternion(x=_NED_IN_WORLD[0], y=_NED_IN_WORLD[1], z=_NED_IN_WORLD[2],
                                                      w=_NED_IN_WORLD[3])), log_time=now)
        if msg.get_type() == "HIL_STATE_QUATERNION" and self.origin is not None \
                and self._due(f"{TOPIC_TF} {FRAME_BASE_LINK}", now):
            n, e, d = self.origin.to_local(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
            qw, qx, qy, qz = (float(c) for c in msg.attitude_quaternion)
            if all(math.isfinite(v) for v in (n, e, d, qw, qx, qy, qz)):
                tf.log(FrameTransform(timestamp=_stamp(now), parent_frame_id=FRAME_NED,
                                      child_frame_id=FRAME_BASE_LINK, translation=Vector3(x=n, y=e, z=d),
                                      rotation=Quaternion(x=qx, y=qy, z=qz, w=qw)), log_time=now)

    def close(self) -> None:
        """Stop the server (idempotent)."""
        self.server.stop()


def run_view(open_link: Callable[[LiveView], object], origin: Origin | None, host: str, port: int,
             duration: float | None, stop: type[BaseException], max_rate: float = DEFAULT_MAX_RATE) -> int:
    """``uuv-gcs view``: serve until ``duration`` s have passed or ``stop``
    (Ctrl-C, SIGTERM) is raised; ``open_link(view)`` opens the vehicle link
    that feeds the view."""
    view = LiveView(origin, host=host, port=port, max_rate=max_rate)
    try:
        link = open_link(view)
    except BaseException:
        view.close()
        raise
    print(f"Foxglove live view on {view.url} (open connection: Foxglove WebSocket; Ctrl-C to stop)",
          file=sys.stderr, flush=True)
    start = time.monotonic()
    try:
        while duration is None or time.monotonic() - start < duration:
            time.sleep(0.2)
    except stop:
        pass
    finally:
        link.close()
        view.close()
    print(f"served {view.count} messages ({view.thinned} dropped by the cap of {max_rate:g} a second a channel)")
    return 0
