"""The MCAP log as a Foxglove 3-D scene (gcs_tools.foxglove_scene).

uuv-sim and uuv-autopilot fly the start of the paper's helix while the real
`uuv-gcs log` records it; the log is read back with mcap's reader and the
protobuf decoder (mcap-protobuf-support; every channel is protobuf), as
Foxglove reads it, and the
scene is checked against the logged MAVLink messages: the box's size,
position and orientation (the quaternion of the logged roll, pitch and
heading), the paths point for point, the timestamps.  The current arrow is
checked with pymavlink messages through a builder given a current.  The
shipped layout (configs/foxglove_layout.json) names only channels and
fields the log has.
"""
from __future__ import annotations

import json
import math
import re
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from uuv_core.mavlink.modes import Mode
from gcs_tools.foxglove_scene import (
    ENTITY_CURRENT, ENTITY_REFERENCE_PATH, ENTITY_TRAVELLED_PATH, ENTITY_TRUTH, ENTITY_VEHICLE, FRAME_NED,
    TOPIC_SCENE_CURRENT, TOPIC_SCENE_PATHS, TOPIC_SCENE_TRUTH, TOPIC_SCENE_VEHICLE, SceneBuilder, vehicle_size,
)
from gcs_tools.mcap_log import read_log
from gcs_tools.vehicle_link import helix_mission_items
from uuv_core.mavlink.link import mavlink

from tests.support.hil_harness import HilSession, _env, free_udp_port, program

REPO = Path(__file__).resolve().parents[2]
LAYOUT = REPO / "configs" / "foxglove_layout.json"
FALCON_BOX = (1.0, 0.6, 0.5)


def quaternion_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(x, y, z, w) of Rz(yaw) Ry(pitch) Rx(roll), written out from the half angles."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy])


def same_rotation(q, expected) -> bool:
    q, expected = np.asarray(q, float), np.asarray(expected, float)
    return bool(min(np.abs(q - expected).max(), np.abs(q + expected).max()) < 1e-9)


def xyzw(q) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w])


# ----------------------------------------------------------------------------------------------
# A flight logged by the real `uuv-gcs log`
# ----------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """(log path, file-order records: (topic, log_time, decoded), HilSession origin)."""
    workdir = tmp_path_factory.mktemp("scene")
    cli_port = free_udp_port()
    path = workdir / "flight.mcap"
    session = HilSession(workdir, autopilot_args=["--gcs", f"127.0.0.1:{cli_port}"]).start()
    try:
        logger = subprocess.Popen(program("uuv-gcs", "gcs_tools") + ["--connect", f"udpin:127.0.0.1:{cli_port}",
                                                                       "log", str(path), "--duration", "12"],
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env())
        _wait_until_logging(path, logger)
        assert session.link.upload_mission(helix_mission_items(session.origin)) == 0
        session.arm_when_ready()
        assert session.link.set_mode(Mode.MISSION) == 0
        out, _ = logger.communicate(timeout=60)
        assert logger.returncode == 0, out
    finally:
        session.stop()
    records = []
    factory = DecoderFactory()
    decoders = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "protobuf"
            if channel.id not in decoders:
                decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
            decoded = decoders[channel.id](message.data)
            if channel.topic.startswith("/mavlink/"):  # the MAVLink fields by name, arrays as lists
                decoded = {f.name: list(getattr(decoded, f.name)) if f.is_repeated else getattr(decoded, f.name)
                           for f in decoded.DESCRIPTOR.fields}
            records.append((channel.topic, message.log_time, decoded))
    return path, records, session.origin


def _wait_until_logging(path: Path, logger: subprocess.Popen, timeout: float = 30.0) -> None:
    """Until the logger's file holds received messages (its first flushed chunk)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and logger.poll() is None:
        if path.exists() and path.stat().st_size > 4096:
            return
        time.sleep(0.05)
    raise AssertionError(f"uuv-gcs log wrote nothing within {timeout} s")


def of(records, topic):
    return [(t, m) for top, t, m in records if top == topic]


@pytest.mark.hil
def test_the_log_reads_back_with_the_scene_channels_in_foxglove_schemas(flight):
    path, records, _ = flight
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    channels = {c.topic: (c.message_encoding, summary.schemas[c.schema_id]) for c in summary.channels.values()}
    for topic in (TOPIC_SCENE_VEHICLE, TOPIC_SCENE_TRUTH, TOPIC_SCENE_PATHS):
        encoding, schema = channels[topic]
        assert (encoding, schema.name, schema.encoding) == ("protobuf", "foxglove.SceneUpdate", "protobuf")
    assert TOPIC_SCENE_CURRENT not in channels  # the stream carries no current: no arrow
    assert channels["/tf"][1].name == "foxglove.FrameTransform" and channels["/log"][1].name == "foxglove.Log"
    counts = {c.topic: n for c, n in ((summary.channels[i], n)
                                      for i, n in summary.statistics.channel_message_counts.items())}
    assert counts[TOPIC_SCENE_VEHICLE] > 50 and counts[TOPIC_SCENE_PATHS] >= 5
    # the gcs reader reads every channel, the scene's too, by the file's own descriptors
    log = read_log(path)
    assert log.complete
    decoded = {}
    for topic, _, _, message in log.messages():
        decoded.setdefault(topic, message)
    assert {"/mavlink/1/1/LOCAL_POSITION_NED", TOPIC_SCENE_VEHICLE, TOPIC_SCENE_PATHS} <= set(decoded)
    (entity,) = decoded[TOPIC_SCENE_VEHICLE]["entities"]
    assert entity["id"] == ENTITY_VEHICLE and entity["cubes"][0]["size"] == dict(zip("xyz", FALCON_BOX))


@pytest.mark.hil
def test_the_vehicle_is_a_falcon_box_at_the_logged_position_turned_to_the_logged_heading(flight):
    _, records, _ = flight
    attitude = None
    position_at = {}
    checked, yaws = 0, []
    for topic, t, m in records:  # file order: the order received
        if topic == "/mavlink/1/1/ATTITUDE":
            attitude = (m["roll"], m["pitch"], m["yaw"])
        elif topic == "/mavlink/1/1/LOCAL_POSITION_NED":
            position_at[t] = (m["x"], m["y"], m["z"])
        elif topic == TOPIC_SCENE_VEHICLE:
            (entity,) = m.entities
            assert entity.id == ENTITY_VEHICLE and entity.frame_id == FRAME_NED
            assert entity.timestamp.seconds * 10**9 + entity.timestamp.nanos == t  # the log time
            (cube,) = entity.cubes
            assert (cube.size.x, cube.size.y, cube.size.z) == pytest.approx(FALCON_BOX, abs=1e-12)
            assert cube.color.a == 1.0
            p = cube.pose.position
            assert (p.x, p.y, p.z) == pytest.approx(position_at[t], abs=1e-6)  # the sample of the same instant
            assert same_rotation(xyzw(cube.pose.orientation), quaternion_zyx(*attitude)), (attitude, cube.pose)
            checked += 1
            yaws.append(attitude[2])
    assert checked > 50
    assert max(yaws) - min(yaws) > 0.3  # the helix turned the vehicle: the check saw many headings


@pytest.mark.hil
def test_the_truth_is_a_translucent_box_at_the_simulators_pose(flight):
    _, records, origin = flight
    truth = {t: m for t, m in of(records, "/mavlink/1/1/HIL_STATE_QUATERNION")}
    boxes = of(records, TOPIC_SCENE_TRUTH)
    assert len(boxes) == len(truth)
    for t, m in boxes[:: max(1, len(boxes) // 50)]:
        (entity,) = m.entities
        (cube,) = entity.cubes
        assert entity.id == ENTITY_TRUTH and 0.0 < cube.color.a < 1.0
        assert (cube.size.x, cube.size.y, cube.size.z) == pytest.approx(FALCON_BOX, abs=1e-12)
        msg = truth[t]
        ned = origin.to_local(msg["lat"] * 1e-7, msg["lon"] * 1e-7, msg["alt"] * 1e-3)
        p = cube.pose.position
        assert (p.x, p.y, p.z) == pytest.approx(ned, abs=1e-6)
        qw, qx, qy, qz = msg["attitude_quaternion"]
        assert same_rotation(xyzw(cube.pose.orientation), (qx, qy, qz, qw))


#: SceneBuilder's default bound on a path's points
MAX_PATH_POINTS = 2000


def _assert_path_of(line, samples) -> None:
    """A scene path is every sample so far, or, past MAX_PATH_POINTS (a long
    flight: lockstep runs fast), a thinned subsequence keeping the first and the newest."""
    points = [(q.x, q.y, q.z) for q in line.points]
    if len(samples) <= MAX_PATH_POINTS:
        np.testing.assert_allclose(points, samples, atol=1e-6)
        return
    assert len(points) <= MAX_PATH_POINTS
    np.testing.assert_allclose([points[0], points[-1]], [samples[0], samples[-1]], atol=1e-6)
    seen = {tuple(np.round(q, 4)) for q in samples}
    assert all(tuple(np.round(q, 4)) in seen for q in points)


@pytest.mark.hil
def test_the_paths_have_a_point_per_sample(flight):
    _, records, _ = flight
    positions, targets = [], []
    checked = 0
    for topic, t, m in records:
        if topic == "/mavlink/1/1/LOCAL_POSITION_NED":
            positions.append((m["x"], m["y"], m["z"]))
        elif topic == "/mavlink/1/1/POSITION_TARGET_LOCAL_NED":
            targets.append((m["x"], m["y"], m["z"]))
        elif topic == TOPIC_SCENE_PATHS:
            lines = {e.id: e.lines[0] for e in m.entities}
            assert all(e.frame_id == FRAME_NED for e in m.entities)
            _assert_path_of(lines[ENTITY_TRAVELLED_PATH], positions)
            if ENTITY_REFERENCE_PATH in lines:
                _assert_path_of(lines[ENTITY_REFERENCE_PATH], targets)
            checked += 1
    assert checked >= 5 and len(positions) > 50 and len(targets) > 50
    # the last update drew a path that moved: the helix has a radius of 10 m
    last = [m for _, m in of(records, TOPIC_SCENE_PATHS)][-1]
    pts = np.array([(q.x, q.y, q.z) for e in last.entities if e.id == ENTITY_TRAVELLED_PATH for q in e.lines[0].points])
    assert np.ptp(pts[:, 0]) + np.ptp(pts[:, 1]) > 1.0


# ----------------------------------------------------------------------------------------------
# The current arrow, from pymavlink messages
# ----------------------------------------------------------------------------------------------

def _wire(msg, mav=mavlink.MAVLink(None, srcSystem=1, srcComponent=1)):
    parser = mavlink.MAVLink(None)
    (rx,) = parser.parse_buffer(bytes(msg.pack(mav)))
    return rx


def test_a_current_is_an_arrow_along_it_at_the_vehicle():
    currents = {"v": None}
    builder = SceneBuilder(current=lambda msg: currents["v"], size=vehicle_size())
    t0 = 1_700_000_000_000_000_000
    out = builder.update(_wire(mavlink.MAVLink_attitude_message(0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)), t0)
    out += builder.update(_wire(mavlink.MAVLink_local_position_ned_message(0, 3.0, -2.0, 4.0, 0, 0, 0)), t0 + 1)
    assert not [topic for topic, _ in out if topic == TOPIC_SCENE_CURRENT]  # none yet: no arrow
    currents["v"] = (0.3, -0.4)  # north, east m/s: 0.5 m/s towards the north-west
    builder.update(_wire(mavlink.MAVLink_attitude_message(0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)), t0 + 2)
    out = builder.update(_wire(mavlink.MAVLink_local_position_ned_message(0, 3.0, -2.0, 4.0, 0, 0, 0)), t0 + 3)
    (arrow_msg,) = [m for topic, m in out if topic == TOPIC_SCENE_CURRENT]
    schema = type(arrow_msg).get_schema()
    decode = DecoderFactory().decoder_for("protobuf", Schema(id=1, name=schema.name, encoding=schema.encoding, data=bytes(schema.data)))
    (entity,) = decode(arrow_msg.encode()).entities
    (arrow,) = entity.arrows
    assert entity.id == ENTITY_CURRENT and entity.frame_id == FRAME_NED
    p = arrow.pose.position
    assert (p.x, p.y, p.z) == (3.0, -2.0, 4.0)
    q = xyzw(arrow.pose.orientation)
    # the arrow's +x axis, rotated by its orientation, points along the current
    x, y, z, w = q
    axis = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])
    assert axis == pytest.approx([0.6, -0.8, 0.0], abs=1e-12)
    assert arrow.shaft_length + arrow.head_length == pytest.approx(0.5 * builder.arrow_seconds)


def test_a_long_path_is_thinned_keeping_its_ends():
    builder = SceneBuilder(max_path_points=10, path_period=0.0)  # paths with every sample
    t0 = 1_700_000_000_000_000_000
    updates = []
    for k in range(25):
        out = builder.update(_wire(mavlink.MAVLink_local_position_ned_message(k, float(k), 0.0, 0.0, 0, 0, 0)), t0 + k)
        updates += [m for topic, m in out if topic == TOPIC_SCENE_PATHS]
    assert len(updates) == 24  # from the second sample on, one per sample
    lengths = [len(_decoded(u)[ENTITY_TRAVELLED_PATH]) for u in updates]
    assert lengths[:9] == list(range(2, 11)) and max(lengths) <= 10
    xs = [p.x for p in _decoded(updates[-1])[ENTITY_TRAVELLED_PATH]]
    assert xs[0] == 0.0 and xs[-1] == 24.0 and xs == sorted(xs)


def _decoded(update) -> dict:
    schema = type(update).get_schema()
    decode = DecoderFactory().decoder_for("protobuf", Schema(id=1, name=schema.name, encoding=schema.encoding,
                                                             data=bytes(schema.data)))
    return {e.id: e.lines[0].points for e in decode(update.encode()).entities}


# ----------------------------------------------------------------------------------------------
# The shipped layout
# ----------------------------------------------------------------------------------------------

def _layout_topics(layout: dict) -> tuple[set[str], list[str]]:
    """(topics the panels name, message paths the plots draw)."""
    topics, paths = set(), []
    for panel_id, config in layout["configById"].items():
        kind = panel_id.split("!", 1)[0]
        if kind == "3D":
            topics |= {t for t, settings in config["topics"].items() if settings.get("visible")}
        elif kind == "Plot":
            paths += [p["value"] for p in config["paths"]]
        elif kind == "RosOut":
            topics.add(config["topicToRender"])
    topics |= {re.match(r"^(/[^.{]+)", p).group(1) for p in paths}
    return topics, paths


def _mosaic_leaves(node) -> set[str]:
    if isinstance(node, str):
        return {node}
    return _mosaic_leaves(node["first"]) | _mosaic_leaves(node["second"])


@pytest.mark.hil
def test_the_shipped_layout_names_what_the_log_has(flight):
    _, records, _ = flight
    layout = json.loads(LAYOUT.read_text())
    assert _mosaic_leaves(layout["layout"]) == set(layout["configById"])  # every panel placed, none missing
    kinds = {panel_id.split("!", 1)[0] for panel_id in layout["configById"]}
    assert {"3D", "Plot", "RosOut"} <= kinds
    topics, paths = _layout_topics(layout)
    logged = {topic for topic, _, _ in records}
    assert {TOPIC_SCENE_VEHICLE, TOPIC_SCENE_TRUTH, TOPIC_SCENE_PATHS, "/log"} <= topics
    assert topics - {TOPIC_SCENE_CURRENT} <= logged, topics - logged
    # every plotted field exists in the logged messages: an array index within the array
    last = {}
    for topic, _, m in records:
        if topic.startswith("/mavlink/"):
            last[topic] = m
    for path in paths:
        match = re.match(r'^(/[^.{]+)(\{name=="(\w+)"\})?\.(\w+)(\[(\d+)\])?$', path)
        assert match, path
        topic, _, name, fieldname, _, index = match.groups()
        message = last[topic]
        if name is not None:
            assert message["name"] == name
        assert fieldname in message, path
        if index is not None:
            assert int(index) < len(message[fieldname]), path
    for axis, slot in zip("xyz", (14, 15, 16)):  # the CTRL array's errors are plotted
        assert any(p.endswith(f".data[{slot}]") for p in paths), axis
