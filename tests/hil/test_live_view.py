"""`uuv-gcs view`: the flight live in Foxglove over the Foxglove WebSocket protocol.

uuv-sim and uuv-autopilot run as processes; the real `uuv-gcs view` listens
for the autopilot's telemetry on loopback UDP and serves it with
foxglove-sdk's WebSocket server.  A websocket client (the `websockets`
package) connects as Foxglove does, with the SDK's subprotocol
``foxglove.sdk.v1``, reads serverInfo and the advertised channels,
subscribes to the scene, the derived channels and the CTRL array, and
decodes the binary message frames with protobuf's own decoder from the
advertised schemas: the scene and ``/tf`` as the foxglove-sdk's types, the
MAVLink channels by the descriptors generated from pymavlink (the log's).
"""
from __future__ import annotations

import base64
import json
import math
import signal
import socket
import struct
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from websockets.sync.client import connect

from foxglove.messages import FrameTransform, PoseInFrame

from uuv_core.mavlink.ctrl import CTRL_LAYOUT
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.protobuf import message_type
from gcs_tools.foxglove_scene import ENTITY_VEHICLE, FRAME_NED, TOPIC_SCENE_PATHS, TOPIC_SCENE_VEHICLE

from tests.support.hil_harness import HilSession, _env, free_udp_port, program

pytestmark = pytest.mark.hil

SUBPROTOCOL = "foxglove.sdk.v1"  # foxglove-sdk's WebSocket protocol (the server refuses foxglove.websocket.v1)
OP_MESSAGE_DATA = 0x01


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening_addresses(port: int) -> set[str]:
    """The local addresses of the TCP sockets listening on ``port`` (from /proc/net/tcp*)."""
    out = set()
    for name, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        try:
            lines = Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            address, hex_port = fields[1].split(":")
            if int(hex_port, 16) == port and fields[3] == "0A":  # TCP_LISTEN
                if width == 8:
                    out.add(socket.inet_ntop(socket.AF_INET, bytes.fromhex(address)[::-1]))
                else:
                    words = bytes.fromhex(address)
                    raw = b"".join(words[i:i + 4][::-1] for i in range(0, 16, 4))
                    out.add(socket.inet_ntop(socket.AF_INET6, raw))
    return out


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """(session, view process, ws port): the vehicle flying its helix, watched live."""
    workdir = tmp_path_factory.mktemp("live")
    cli_port, ws_port = free_udp_port(), free_tcp_port()
    # paced to at most 2x real time, as a person watches: unpaced, a fast
    # machine's lockstep floods the view (and its client) with 25x the
    # real-time rates, and the server drops the oldest messages
    session = HilSession(workdir, sim_args=["--max-speed", "2"],
                         autopilot_args=["--gcs", f"127.0.0.1:{cli_port}"]).start()
    view_out = open(workdir / "view.log", "w")
    view = subprocess.Popen(program("uuv-gcs", "gcs_tools") + ["--connect", f"udpin:127.0.0.1:{cli_port}", "view",
                                                                 "--port", str(ws_port), "--duration", "120"],
                            stdout=view_out, stderr=subprocess.STDOUT, text=True, env=_env())
    try:
        from uuv_core.mavlink.modes import Mode
        from gcs_tools.vehicle_link import helix_mission_items

        session.link.param_set("MIS_START", 1)  # the paper's helix on the clock: mission time from t = 0
        assert session.link.upload_mission(helix_mission_items(session.origin)) == 0
        session.arm_when_ready()
        assert session.link.set_mode(Mode.MISSION) == 0
        yield session, view, ws_port, workdir / "view.log"
    finally:
        if view.poll() is None:
            view.terminate()
            try:
                view.wait(10)
            except subprocess.TimeoutExpired:
                view.kill()
        view_out.close()
        session.stop()


def _open(port: int, timeout: float = 30.0):
    """Connect as Foxglove does, retrying while the server starts."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=5, max_size=None)
        except (ConnectionRefusedError, OSError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


class Client:
    """A Foxglove WebSocket client: the advertised channels, subscriptions, decoded message frames."""

    def __init__(self, ws):
        self.ws = ws
        self.server_info = None
        self.channels: dict[str, dict] = {}  # topic -> advertised channel
        self.subscriptions: dict[int, dict] = {}  # subscription id -> channel
        self._decoders: dict[int, object] = {}

    def pump(self, timeout: float):
        """Handle one frame: control (JSON text) or message data; yields (channel, log time, payload)."""
        frame = self.ws.recv(timeout=timeout)
        if isinstance(frame, str):
            op = json.loads(frame)
            if op["op"] == "serverInfo":
                self.server_info = op
            elif op["op"] == "advertise":
                for channel in op["channels"]:
                    self.channels[channel["topic"]] = channel
            elif op["op"] == "unadvertise":
                self.channels = {t: c for t, c in self.channels.items() if c["id"] not in op["channelIds"]}
            return None
        assert frame[0] == OP_MESSAGE_DATA, frame[:1]
        sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
        return self.subscriptions[sub_id], log_time, bytes(frame[13:])

    def wait_channels(self, topics, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while not set(topics) <= set(self.channels):
            assert time.monotonic() < deadline, f"not advertised: {set(topics) - set(self.channels)}"
            try:
                self.pump(1.0)
            except TimeoutError:
                pass

    def subscribe(self, topics) -> None:
        subs = []
        for topic in topics:
            sub_id = len(self.subscriptions) + 1
            self.subscriptions[sub_id] = self.channels[topic]
            subs.append({"id": sub_id, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def decode(self, channel: dict, payload: bytes):
        assert channel["encoding"] == "protobuf" and channel["schemaEncoding"] == "protobuf"
        decoder = self._decoders.get(channel["id"])
        if decoder is None:  # protobuf schemas are advertised base64-encoded (a FileDescriptorSet)
            schema = Schema(id=channel["id"], name=channel["schemaName"], encoding="protobuf",
                            data=base64.b64decode(channel["schema"]))
            decoder = self._decoders[channel["id"]] = DecoderFactory().decoder_for("protobuf", schema)
        return decoder(payload)

    def collect(self, wanted: dict[str, int], timeout: float = 60.0) -> dict[str, list]:
        """At least ``wanted[topic]`` decoded messages per subscribed topic."""
        got: dict[str, list] = {topic: [] for topic in wanted}
        deadline = time.monotonic() + timeout
        while any(len(got[t]) < n for t, n in wanted.items()):
            assert time.monotonic() < deadline, {t: len(v) for t, v in got.items()}
            try:
                frame = self.pump(1.0)
            except TimeoutError:
                continue
            if frame is not None and frame[0]["topic"] in got:
                channel, log_time, payload = frame
                got[channel["topic"]].append((log_time, self.decode(channel, payload)))
        return got


CTRL = "/mavlink/1/1/DEBUG_FLOAT_ARRAY"


def test_a_client_subscribes_to_the_scene_and_decodes_it(live):
    session, view, port, _ = live
    with _open(port) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        client = Client(ws)
        client.wait_channels([TOPIC_SCENE_VEHICLE, TOPIC_SCENE_PATHS, CTRL, "/tf", "/vehicle/pose_truth"])
        assert client.server_info is not None and client.server_info["name"] == "uuv-gcs"
        vehicle = client.channels[TOPIC_SCENE_VEHICLE]
        assert (vehicle["encoding"], vehicle["schemaName"]) == ("protobuf", "foxglove.SceneUpdate")
        ctrl = client.channels[CTRL]
        assert (ctrl["encoding"], ctrl["schemaName"], ctrl["schemaEncoding"]) == (
            "protobuf", "mavlink.DEBUG_FLOAT_ARRAY", "protobuf")
        # the log's descriptor, byte for byte
        assert base64.b64decode(ctrl["schema"]) == message_type(mavlink.MAVLink_debug_float_array_message).descriptor
        for topic, sdk in (("/tf", FrameTransform), ("/vehicle/pose_truth", PoseInFrame)):
            channel = client.channels[topic]
            assert (channel["encoding"], channel["schemaName"]) == ("protobuf", sdk.get_schema().name)
            assert base64.b64decode(channel["schema"]) == bytes(sdk.get_schema().data)
        client.subscribe([TOPIC_SCENE_VEHICLE, TOPIC_SCENE_PATHS, CTRL, "/tf"])
        got = client.collect({TOPIC_SCENE_VEHICLE: 20, TOPIC_SCENE_PATHS: 2, CTRL: 20, "/tf": 20})
    now = time.time_ns()
    for log_time, update in got[TOPIC_SCENE_VEHICLE]:
        (entity,) = update.entities
        assert entity.id == ENTITY_VEHICLE and entity.frame_id == FRAME_NED
        assert entity.timestamp.seconds * 10**9 + entity.timestamp.nanos == log_time  # stamped with the log time
        assert 0 < now - log_time < 600 * 10**9  # the receive time (wall clock), not the vehicle's
        (cube,) = entity.cubes
        assert (cube.size.x, cube.size.y, cube.size.z) == pytest.approx((1.0, 0.6, 0.5), abs=1e-12)
        q = cube.pose.orientation
        assert math.isclose(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2, 1.0, rel_tol=1e-9)
    # the path updates grow: the travelled path gains the samples received in between
    lengths = [len(e.lines[0].points) for _, u in got[TOPIC_SCENE_PATHS] for e in u.entities
               if e.id == "path/travelled"]
    assert len(lengths) >= 2 and lengths[-1] > lengths[0] >= 2
    # the CTRL channel is capped at 50 a second of wall time (uuv-gcs view's default
    # --max-rate; paced at 2x, the autopilot sends it at 100 a second): on the cap's
    # 20 ms grid, n messages span more than n - 2 periods
    times = [log_time for log_time, _ in got[CTRL]]
    assert times[-1] - times[0] > (len(times) - 2) * 20_000_000, np.diff(times)
    # the MAVLink channels are the log's protobuf records (NaN where the autopilot sends it)
    for _, record in got[CTRL]:
        assert record.name == "CTRL" and len(record.data) == 58
        assert record._sysid == 1 and record._compid == 1
    armed = [r for _, r in got[CTRL] if math.isfinite(r.data[CTRL_LAYOUT["mission_time"].start])]
    assert armed, "no CTRL array of the mission arrived"
    # /tf: world -> ned, and ned -> base_link from the truth, stamped with the log time
    frames = {(tf.parent_frame_id, tf.child_frame_id) for _, tf in got["/tf"]}
    assert ("ned", "base_link") in frames and frames <= {("world", "ned"), ("ned", "base_link")}
    for log_time, tf in got["/tf"]:
        assert tf.timestamp.seconds * 10**9 + tf.timestamp.nanos == log_time
        q = tf.rotation
        assert math.isclose(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2, 1.0, rel_tol=1e-6)


def test_the_server_listens_on_loopback_only(live):
    _, view, port, _ = live
    with _open(port):
        pass
    assert listening_addresses(port) == {"127.0.0.1"}


def test_ctrl_c_stops_the_view_cleanly(live):
    session, view, port, log_path = live
    with _open(port):
        pass
    view.send_signal(signal.SIGINT)
    assert view.wait(20) == 0
    text = log_path.read_text()
    assert "Foxglove live view on ws://127.0.0.1:" in text
    served = int(text.rsplit("served ", 1)[1].split()[0])
    assert served > 100
    with pytest.raises(OSError):
        connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=5).close()
