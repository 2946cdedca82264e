"""`uuv-gcs view`: the vehicle's telemetry live in Foxglove, over the Foxglove WebSocket protocol.

:class:`LiveView` is a ground-station message sink (a ``VehicleLink``
``on_message``) that serves, through foxglove-sdk's WebSocket server
(``foxglove.start_server``, subprotocol ``foxglove.sdk.v1``), the channels
the MCAP log has, so the shipped layout (configs/foxglove_layout.json)
works on a running flight as on a log:

* ``/mavlink/{sysid}/{compid}/{TYPE}``: every MAVLink message as protobuf
  with the log's descriptor (:mod:`uuv_core.mavlink.protobuf`: the same bytes
  and schema as the log's channel);
* ``/scene/...``: the 3-D scene of :class:`gcs_tools.foxglove_scene.SceneBuilder`,
  the same builder the logger runs;
* ``/vehicle/pose_truth``, ``/vehicle/pose_estimate``, ``/vehicle/pose_reference``,
  ``/tf`` and ``/log``: the derived channels of
  :class:`gcs_tools.foxglove_derived.DerivedBuilder`, the same builder the
  logger runs (``world`` -> ``ned`` once a second, ``ned`` -> ``base_link``
  from the truth with an origin, STATUSTEXT as ``foxglove.Log``).

All but the MAVLink channels are foxglove-sdk messages (its protobuf and
schemas), as in the log.  Every message's log time is its receive time (wall clock, ns), as in the
log.  The server binds to loopback unless told otherwise: the telemetry of
a vehicle is not for the whole network by default.

Each channel carries at most ``max_rate`` messages a second of wall time
(50 by default): lockstep runs many times faster than real time, and a
person, and Foxglove's panels, need 10-50 Hz, while a flood at 25x the
real-time rates fills the server's per-client backlog until it drops what
waited longest (the scene's paths among it).  The scene builder still sees
every message, so the paths gain every sample.  What is not a stream of
state is never thinned: STATUSTEXT (and ``/log``), ``world`` -> ``ned``
(once a second), the answers and events of the parameter, command and
mission protocols (:func:`_event`: a PARAM_VALUE burst is a parameter list,
each one needed), and the paths (their own period).  The MCAP log keeps everything.
"""
from __future__ import annotations

import math
import sys
import time
from typing import Callable

import foxglove
from foxglove.channels import FrameTransformChannel, LogChannel, PoseInFrameChannel, SceneUpdateChannel
from foxglove.messages import FrameTransform, Log, PoseInFrame

from uuv_core.geodesy import Origin
from uuv_core.mavlink.protobuf import MESSAGE_ENCODING, SCHEMA_ENCODING, is_mavlink_class, message_type

from .foxglove_derived import DerivedBuilder
from .foxglove_scene import TOPIC_SCENE_PATHS, SceneBuilder

__all__ = ["LiveView", "DEFAULT_HOST", "DEFAULT_PORT", "DEFAULT_MAX_RATE", "run_view"]

DEFAULT_HOST = "127.0.0.1"
#: Foxglove's usual WebSocket port
DEFAULT_PORT = 8765
#: messages a second of wall time per channel (module docstring)
DEFAULT_MAX_RATE = 50.0
#: the SDK's typed channel of each derived message class
_SDK_CHANNELS = {PoseInFrame: PoseInFrameChannel, FrameTransform: FrameTransformChannel, Log: LogChannel}


#: the answers and events among the messages a vehicle sends (and MISSION_*): never thinned
_EVENTS = frozenset({"STATUSTEXT", "PARAM_VALUE", "COMMAND_ACK", "AUTOPILOT_VERSION", "PROTOCOL_VERSION",
                     "GPS_GLOBAL_ORIGIN"})
#: the smallest rate cap (a message a quarter of an hour); 0 is no cap
MIN_RATE = 1e-3


def _event(msgname: str) -> bool:
    """A message that is an event or a protocol answer, not a stream of state: never thinned."""
    return msgname in _EVENTS or msgname.startswith("MISSION_")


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
        self.derived = DerivedBuilder(origin)
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        self.host = host
        self.port = self.server.port
        self.count = 0
        self.skipped = 0
        self._channels: dict[object, object] = {}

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
        cls = type(msg)
        if not is_mavlink_class(cls):  # BAD_DATA, an unknown message
            self.skipped += 1
            return
        mtype = message_type(cls)
        topic = f"/mavlink/{msg.get_srcSystem()}/{msg.get_srcComponent()}/{cls.msgname}"
        if _event(cls.msgname) or self._due(topic, now):
            channel = self._channel(topic, lambda: foxglove.Channel(
                topic, message_encoding=MESSAGE_ENCODING, context=self.context,
                schema=foxglove.Schema(name=mtype.name, encoding=SCHEMA_ENCODING, data=mtype.descriptor)))
            channel.log(mtype.encode(msg)[0], log_time=now)
            self.count += 1
        else:
            self.thinned += 1
        for scene_topic, scene_msg in self.scene.update(msg, now):  # every message: the paths gain every sample
            if scene_topic == TOPIC_SCENE_PATHS or self._due(scene_topic, now):
                self._channel(scene_topic, lambda: SceneUpdateChannel(scene_topic, context=self.context)).log(
                    scene_msg, log_time=now)
        for derived_topic, derived_msg, stream in self.derived.update(msg, now):
            if stream is None or self._due(stream, now):
                make = _SDK_CHANNELS[type(derived_msg)]
                self._channel(derived_topic, lambda: make(derived_topic, context=self.context)).log(
                    derived_msg, log_time=now)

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
