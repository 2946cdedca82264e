"""gcs_tools.mcap_log: MAVLink to MCAP that Foxglove opens, and back.

A realistic telemetry stream (two source systems, a dozen message types,
NaNs and infinities where the autopilot sends them) is packed and parsed
through pymavlink as a ground station receives it, logged, and read back
with mcap's own readers, protobuf's own decoder (``mcap-protobuf-support``,
``google.protobuf``) and :func:`read_log`: channels and schemas, every field
of every message against what was received, the Foxglove channels as the
SDK's types, recovery after SIGKILL, the clean close on SIGTERM/SIGINT, the
JSON logs written before protobuf, and the logging throughput.

Run as a script (``python tests/hil/test_mcap_log.py child|signal PATH``) it is
the logging process the crash and signal tests start.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:  # run as a script by the subprocess tests
    sys.path.insert(0, str(REPO))

from foxglove.messages import FrameTransform, Log, PoseInFrame  # noqa: E402
from google.protobuf import descriptor_pb2  # noqa: E402
from hypothesis import given, settings, strategies as st, HealthCheck  # noqa: E402
from mcap.reader import NonSeekingReader, make_reader  # noqa: E402
from mcap.records import Chunk, Message, Schema  # noqa: E402
from mcap.stream_reader import StreamReader, breakup_chunk  # noqa: E402
from mcap.writer import CompressionType, Writer  # noqa: E402
from mcap_protobuf.decoder import DecoderFactory  # noqa: E402

from uuv_core.mavlink.ctrl import CTRL_LAYOUT  # noqa: E402
from uuv_core.mavlink.protobuf import DescriptorSet, message_type  # noqa: E402
from gcs_tools.flight_record import record_from_messages  # noqa: E402
from gcs_tools.mcap_json import dumps, mavlink_json_schema, mavlink_record  # noqa: E402
from gcs_tools.mcap_log import McapLogger, read_log  # noqa: E402
from uuv_core.geodesy import Origin  # noqa: E402
from uuv_core.mavlink.link import mavlink  # noqa: E402

ORIGIN = Origin(43.1, 5.9, 2.0)
NAN = math.nan
INF = math.inf
STEP_S = 0.02  # 50 Hz control steps
AP, SIM = (1, 1), (2, 1)  # the autopilot, and a second system (a second vehicle's autopilot)
#: the derived channels and the foxglove-sdk class whose schema each carries
DERIVED = {"/vehicle/pose_truth": PoseInFrame, "/vehicle/pose_estimate": PoseInFrame,
           "/vehicle/pose_reference": PoseInFrame, "/log": Log, "/tf": FrameTransform}


# ----------------------------------------------------------------------------------------------
# The stream
# ----------------------------------------------------------------------------------------------

class Link:
    """Messages from one source, packed and parsed as a ground station receives them."""

    def __init__(self, source):
        self.mav = mavlink.MAVLink(None, srcSystem=source[0], srcComponent=source[1])
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True

    def __call__(self, msg):
        sent = {name: _copy(getattr(msg, name)) for name in msg.fieldnames}
        (rx,) = self.parser.parse_buffer(bytes(msg.pack(self.mav)))
        assert rx.get_type() == msg.get_type()
        return rx, sent


def _copy(value):
    return list(value) if isinstance(value, (list, tuple)) else value


def truth_at(t: float):
    psi = math.atan2(math.sin(0.1 * t + math.pi / 2), math.cos(0.1 * t + math.pi / 2))
    return 10 * math.cos(0.1 * t), 10 * math.sin(0.1 * t), 2.0 + 0.05 * t, psi


def step_messages(k: int) -> list:
    """(source, message) of control step k, as the autopilot (and a second system) send them."""
    m = mavlink
    t = k * STEP_S
    t_us = 1_000_000 + k * 20_000
    x, y, z, psi = truth_at(t)
    q = [math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)]
    out = []
    lat, lon, _ = ORIGIN.to_global_int(x, y, z)
    out.append((AP, m.MAVLink_attitude_message(t_us // 1000, 0.01, -0.02, psi, 1e-3, -2e-3, 0.1)))
    out.append((AP, m.MAVLink_hil_state_quaternion_message(
        t_us, q, 0.0, 0.0, 0.1, lat, lon, int(round((ORIGIN.altitude - z) * 1000)),
        int(-100 * math.sin(0.1 * t)), int(100 * math.cos(0.1 * t)), 5, 100, 100, 3, -4, -1000)))
    data = [NAN] * 58
    p_ref = truth_at(t + 0.1)
    values = {"T_demand": [0.1 * k % 1.3 - 0.6, 0.2, -0.3, 0.4, 1.5], "T_applied": [0.1, 0.2, -0.3, 0.4, 1.0],
              "v_c": [1.0, 0.01, 0.05, 0.1], "error": [p_ref[i] - v for i, v in enumerate((x, y, z, psi))],
              "p_ref": list(p_ref), "mission_time": [t - 0.2 if k >= 10 else NAN], "controller_us": [120.0 + k],
              "position_std": [0.05, 0.05, 0.02]}
    for name, vals in values.items():
        data[CTRL_LAYOUT[name]] = vals
    out.append((AP, m.MAVLink_debug_float_array_message(t_us, b"CTRL", 1, data)))
    cov = [0.0] * 21
    for i, d in enumerate((0, 6, 11, 15, 18, 20)):
        cov[d] = NAN if i in (3, 4) else 0.01 * (i + 1)
    out.append((AP, m.MAVLink_odometry_message(
        t_us, m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_BODY_FRD, x + 0.05, y - 0.05, z, q, 1.0, 0.0, 0.05,
        0.0, 0.0, 0.1, cov, cov, 0, m.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)))
    ignore_accel = (m.POSITION_TARGET_TYPEMASK_AX_IGNORE | m.POSITION_TARGET_TYPEMASK_AY_IGNORE
                    | m.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
    out.append((AP, m.MAVLink_position_target_local_ned_message(
        t_us // 1000, m.MAV_FRAME_LOCAL_NED, ignore_accel, *p_ref[:3], -1.0, 0.0, 0.05, 0, 0, 0, p_ref[3], 0.1)))
    out.append((AP, m.MAVLink_servo_output_raw_message(
        t_us & 0xFFFFFFFF, 0, *[1500 + 10 * i + k % 50 for i in range(5)], 0, 0, 65535, *[0] * 8)))
    if k % 5 == 0:
        out.append((AP, m.MAVLink_global_position_int_message(
            t_us // 1000, lat, lon, int((ORIGIN.altitude - z) * 1000), int(-z * 1000), -100, 100, 5,
            int(math.degrees(psi) % 360 * 100))))
        out.append((SIM, m.MAVLink_global_position_int_message(
            t_us // 1000, lat + 1000, lon - 1000, -5000, -7000, 0, 0, 0, 65535)))
    if k % 25 == 0:
        out.append((AP, m.MAVLink_heartbeat_message(m.MAV_TYPE_SUBMARINE, m.MAV_AUTOPILOT_GENERIC, 217, 4,
                                                    m.MAV_STATE_ACTIVE, 3)))
        out.append((SIM, m.MAVLink_heartbeat_message(m.MAV_TYPE_SUBMARINE, m.MAV_AUTOPILOT_GENERIC, 81, 0,
                                                     m.MAV_STATE_STANDBY, 3)))
    if k % 10 == 0:  # a velocity-only ODOMETRY: NaN position and attitude (no derived pose)
        out.append((SIM, m.MAVLink_odometry_message(
            t_us, m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_BODY_FRD, NAN, NAN, NAN, [NAN] * 4, 0.5, 0.0, 0.0,
            NAN, NAN, NAN, [NAN] * 21, cov, 0, m.MAV_ESTIMATOR_TYPE_VISION, 0)))
    if k % 7 == 0:
        severity = (k // 7) % 8
        text = ("x" * 50) if k == 14 else f"step {k}: severity {severity}"
        out.append((AP, m.MAVLink_statustext_message(severity, text.encode(), 0, 0)))
    if k < 6:
        names = ["KIN_K", "KIN_K_Z", "MPC_HORIZON_LEN1", "EKF_NAN", "EKF_INF", "SIM_RATE"]
        value = [2.5, 1.0, 20.0, NAN, math.inf, 50.0][k]
        out.append((AP, m.MAVLink_param_value_message(names[k].encode(), value, m.MAV_PARAM_TYPE_REAL32, 6, k)))
    if 6 <= k < 10:
        out.append((AP, m.MAVLink_mission_item_int_message(
            255, 190, k - 6, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m.MAV_CMD_NAV_WAYPOINT, int(k == 6), 1,
            0.0, 0.5, 0.0, -INF if k == 7 else NAN, lat, lon, -z, m.MAV_MISSION_TYPE_MISSION)))
    return out


def stream(steps: int, start: int = 0):
    """Per step, the list of (rx message, sent field values) in send order."""
    links = {AP: Link(AP), SIM: Link(SIM)}
    for k in range(start, start + steps):
        yield [links[source](msg) for source, msg in step_messages(k)]


def same(a, b) -> bool:
    """Equal, NaN equal to NaN (at any depth), floats exactly."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


def f32(value: float) -> float:
    """The float32 the wire carries, NaN and +-inf kept."""
    return struct.unpack("<f", struct.pack("<f", value))[0]


def pb_dict(msg) -> dict:
    """A google.protobuf message as the dict :class:`DescriptorSet` gives:
    every field, nested messages as dicts (None when unset), enums as ints."""
    out = {}
    for f in msg.DESCRIPTOR.fields:
        value = getattr(msg, f.name)
        if f.is_repeated:
            value = [pb_dict(v) if f.type == f.TYPE_MESSAGE else v for v in value]
        elif f.type == f.TYPE_MESSAGE:
            value = pb_dict(value) if msg.HasField(f.name) else None
        out[f.name] = value
    return out


def decoded_by_protobuf(path: Path):
    """(schema, channel, message, google.protobuf object) of every message, by mcap-protobuf-support."""
    with open(path, "rb") as f:
        for schema, channel, message, decoded in make_reader(f, decoder_factories=[DecoderFactory()]) \
                .iter_decoded_messages(log_time_order=False):
            yield schema, channel, message, decoded


# ----------------------------------------------------------------------------------------------
# A log of the realistic stream
# ----------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    path = tmp_path_factory.mktemp("mcap") / "flight.mcap"
    t0 = 1_700_000_000_000_000_000
    sent = []
    with McapLogger(path, origin=ORIGIN, chunk_size=8 * 1024) as log:
        for k, step in enumerate(stream(240)):
            for i, (rx, values) in enumerate(step):
                receive_ns = t0 + k * 20_000_000 + i * 1000
                assert log.write(rx, receive_ns)
                sent.append((rx, values, receive_ns))
    stats = log.stats()  # after close: everything queued is written
    assert stats["complete"] and stats["queued"] == 0 and stats["mavlink"] == len(sent)
    return path, sent, stats


def test_mcap_reader_opens_it_and_the_summary_lists_every_channel_with_its_protobuf_schema(logged):
    path, sent, stats = logged
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {}
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "protobuf" and schema.encoding == "protobuf"
            topics[channel.topic] = schema.name
            if channel.topic.startswith("/mavlink/"):  # the descriptor generated from the pymavlink class
                cls = mavlink.mavlink_map[getattr(mavlink, "MAVLINK_MSG_ID_" + channel.topic.rsplit("/", 1)[1])]
                assert schema.data == message_type(cls).descriptor
            else:  # the foxglove-sdk's own schema, byte for byte
                assert schema.data == bytes(DERIVED[channel.topic].get_schema().data)
        assert summary.statistics.message_count == stats["messages"]
        assert len(summary.chunk_indexes) > 5  # small chunks
        counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    assert counts == stats["by_topic"]
    expected = {f"/mavlink/{s}/{c}/{rx.get_type()}" for rx, _, _ in sent
                for s, c in [(rx.get_srcSystem(), rx.get_srcComponent())]}
    assert {t for t in topics if t.startswith("/mavlink/")} == expected
    assert {"/mavlink/1/1/GLOBAL_POSITION_INT", "/mavlink/2/1/GLOBAL_POSITION_INT"} <= expected
    assert all(topics[t] == "mavlink." + t.rsplit("/", 1)[1] for t in expected)
    assert {t: n for t, n in topics.items() if not t.startswith("/mavlink/")} == {
        "/vehicle/pose_truth": "foxglove.PoseInFrame", "/vehicle/pose_estimate": "foxglove.PoseInFrame",
        "/vehicle/pose_reference": "foxglove.PoseInFrame", "/log": "foxglove.Log",
        "/tf": "foxglove.FrameTransform"}
    # the derived channels: one message per source message that has a pose (the velocity-only
    # ODOMETRY of system 2 has none)
    n = {kind: sum(1 for rx, _, _ in sent if rx.get_type() == kind and rx.get_srcSystem() == 1)
         for kind in ("HIL_STATE_QUATERNION", "ODOMETRY", "POSITION_TARGET_LOCAL_NED", "STATUSTEXT")}
    assert counts["/vehicle/pose_truth"] == n["HIL_STATE_QUATERNION"]
    assert counts["/vehicle/pose_estimate"] == n["ODOMETRY"]
    assert counts["/vehicle/pose_reference"] == n["POSITION_TARGET_LOCAL_NED"]
    assert counts["/log"] == n["STATUSTEXT"]
    span_s = (sent[-1][2] - sent[0][2]) * 1e-9
    assert counts["/tf"] == n["HIL_STATE_QUATERNION"] + math.floor(span_s) + 1  # + world->ned each second
    # the non-seeking (streaming) reader reads the same messages
    with open(path, "rb") as f:
        streamed = sum(1 for _ in NonSeekingReader(f).iter_messages(log_time_order=False))
    assert streamed == stats["messages"]


def test_protobufs_own_decoder_reads_every_message_as_received(logged):
    """mcap-protobuf-support (google.protobuf, from the file's descriptors)
    decodes every message; the MAVLink fields are the received ones, floats
    as the wire's float32 with NaN and +-inf kept; the module's own reader
    gives the same dict for every message, the Foxglove channels' too."""
    path, sent, stats = logged
    positions, pools, checked, fields = {}, {}, 0, 0
    by_topic = {}
    for rx, _, receive_ns in sent:
        by_topic.setdefault(f"/mavlink/{rx.get_srcSystem()}/{rx.get_srcComponent()}/{rx.get_type()}", []).append(rx)
    for schema, channel, message, decoded in decoded_by_protobuf(path):
        pool = pools.get(schema.id) or pools.setdefault(schema.id, DescriptorSet(schema.data))
        assert same(pool.decoder(schema.name)(message.data), pb_dict(decoded)), channel.topic
        checked += 1
        if not channel.topic.startswith("/mavlink/"):
            continue
        i = positions.get(channel.topic, 0)
        positions[channel.topic] = i + 1
        rx = by_topic[channel.topic][i]
        assert (decoded._seq, decoded._sysid, decoded._compid) == (
            rx.get_seq(), rx.get_srcSystem(), rx.get_srcComponent())
        for name, ctype in zip(rx.fieldnames, rx.fieldtypes):
            got, wire = getattr(decoded, name), getattr(rx, name)
            if ctype == "char":
                assert got == wire
            elif ctype == "uint8_t" and isinstance(wire, list):  # uint8_t[N]: bytes
                assert isinstance(got, bytes) and list(got) == wire
            elif ctype in ("float", "double"):
                assert same(list(got) if isinstance(wire, list) else got, wire), name  # NaN and +-inf kept
            else:
                assert (list(got) if isinstance(wire, list) else got) == wire, name
            fields += 1
    assert checked == stats["messages"]
    assert sum(positions.values()) == len(sent) and fields > 10 * len(sent)


def test_descriptors_derive_from_the_pymavlink_definitions():
    """Field names, numbers and types from the pymavlink class; the XML's
    descriptions, units and enums as the descriptor's comments."""
    def load(cls):
        fds = descriptor_pb2.FileDescriptorSet.FromString(message_type(cls).descriptor)
        (file,) = fds.file
        assert (file.package, file.syntax, file.name) == ("mavlink", "proto3", f"mavlink/{cls.msgname}.proto")
        (msg,) = file.message_type
        assert msg.name == cls.msgname
        comments = {tuple(loc.path): loc.leading_comments for loc in file.source_code_info.location}
        return {f.name: (f.number, f.type, f.label, comments[(4, 0, 2, i)]) for i, f in enumerate(msg.field)}, \
            comments[(4, 0)]

    F = descriptor_pb2.FieldDescriptorProto
    d, doc = load(mavlink.MAVLink_debug_float_array_message)
    assert "DEBUG_FLOAT_ARRAY (id 350)" in doc and "Large debug/prototyping array" in doc
    # XML order (pymavlink's array_lengths is in wire order: name is char[10], data float[58])
    assert [(n, v[0]) for n, v in d.items()] == [("time_usec", 1), ("name", 2), ("array_id", 3), ("data", 4),
                                                  ("_seq", 1001), ("_sysid", 1002), ("_compid", 1003)]
    assert d["name"][1:3] == (F.TYPE_STRING, F.LABEL_OPTIONAL) and "char[10]" in d["name"][3]
    assert d["data"][1:3] == (F.TYPE_FLOAT, F.LABEL_REPEATED) and "float[58]" in d["data"][3]
    assert d["time_usec"][1] == F.TYPE_FIXED64 and "Units: us." in d["time_usec"][3]
    assert d["array_id"][1] == F.TYPE_FIXED32
    h, _ = load(mavlink.MAVLink_hil_state_quaternion_message)
    assert h["lat"][1] == F.TYPE_SFIXED32 and "degE7" in h["lat"][3] and "Latitude" in h["lat"][3]
    assert h["xacc"][1] == F.TYPE_SFIXED32 and h["ind_airspeed"][1] == F.TYPE_FIXED32
    assert h["attitude_quaternion"][1:3] == (F.TYPE_FLOAT, F.LABEL_REPEATED)
    o, _ = load(mavlink.MAVLink_odometry_message)
    assert o["quality"][1] == F.TYPE_SFIXED32 and "MAV_FRAME" in o["frame_id"][3] and "Enum:" in o["frame_id"][3]
    g, _ = load(mavlink.MAVLink_gps_rtcm_data_message)
    assert g["data"][1:3] == (F.TYPE_BYTES, F.LABEL_OPTIONAL) and "uint8_t[180]" in g["data"][3]
    s, _ = load(mavlink.MAVLink_setup_signing_message)
    assert "Never logged" in s["secret_key"][3]
    hb, _ = load(mavlink.MAVLink_heartbeat_message)
    assert hb["mavlink_version"][1] == F.TYPE_FIXED32 and "_vehicle_time_us" not in hb
    # the .proto text the spans point at: each field's line declares it, after its comment
    mt = message_type(mavlink.MAVLink_attitude_message)
    lines = mt.source.splitlines()
    file = descriptor_pb2.FileDescriptorSet.FromString(mt.descriptor).file[0]
    for loc in file.source_code_info.location:
        if len(loc.path) == 4:
            field = file.message_type[0].field[loc.path[3]]
            assert lines[loc.span[0]].strip() == f"{'fixed32' if field.type == F.TYPE_FIXED32 else 'float'} " \
                                                  f"{field.name} = {field.number};"
            assert lines[loc.span[0] - 1].strip() == "//" + loc.leading_comments.rstrip("\n")


def test_values_round_trip(logged):
    path, sent, _ = logged
    log = read_log(path)
    assert log.complete and log.stop_reason is None
    by_topic = {}
    for topic, log_ns, publish_ns, record in log.messages():
        by_topic.setdefault(topic, []).append((log_ns, publish_ns, record))
    positions = {}
    for rx, values, receive_ns in sent:
        topic = f"/mavlink/{rx.get_srcSystem()}/{rx.get_srcComponent()}/{rx.get_type()}"
        i = positions.get(topic, 0)
        positions[topic] = i + 1
        log_ns, publish_ns, record = by_topic[topic][i]
        assert log_ns == receive_ns
        assert (record["_seq"], record["_sysid"], record["_compid"]) == (
            rx.get_seq(), rx.get_srcSystem(), rx.get_srcComponent())
        vehicle_us = next((getattr(rx, n) * s for n, s in (("time_usec", 1), ("time_boot_ms", 1000))
                           if n in rx.fieldnames), None)
        assert publish_ns == (vehicle_us * 1000 if vehicle_us is not None else receive_ns)
        ctypes = dict(zip(rx.fieldnames, rx.fieldtypes))
        assert list(record) == rx.fieldnames + ["_seq", "_sysid", "_compid"]
        for name in rx.fieldnames:
            got, wire, orig = record[name], getattr(rx, name), values[name]
            if ctypes[name] == "char":
                assert got == wire
            elif ctypes[name] in ("float", "double") and isinstance(orig, list):
                assert len(got) == len(orig)
                for g, w, o in zip(got, wire, orig):
                    assert same(g, w) and same(g, f32(o))  # float32 of the wire, exactly; NaN and +-inf kept
            elif ctypes[name] in ("float", "double"):
                assert same(got, wire) and same(got, f32(orig))
            else:
                assert got == wire == orig and all(type(v) is int for v in np.atleast_1d(got).tolist())
    assert sum(positions.values()) == len(sent)
    infinite = [(rx.get_type(), name) for rx, _, _ in sent for name in rx.fieldnames
                if isinstance(getattr(rx, name), float) and math.isinf(getattr(rx, name))]
    assert ("PARAM_VALUE", "param_value") in infinite and ("MISSION_ITEM_INT", "param4") in infinite
    # derived channels carry the source's values
    truth = [rx for rx, _, _ in sent if rx.get_type() == "HIL_STATE_QUATERNION"]
    assert len(by_topic["/vehicle/pose_truth"]) == len(truth) == 240
    for rx, (log_ns, _, pose) in zip(truth, by_topic["/vehicle/pose_truth"]):
        n, e, d = ORIGIN.to_local(rx.lat * 1e-7, rx.lon * 1e-7, rx.alt * 1e-3)
        p, q = pose["pose"]["position"], pose["pose"]["orientation"]
        assert (p["x"], p["y"], p["z"]) == pytest.approx((n, e, d), abs=1e-9)
        assert [q["w"], q["x"], q["y"], q["z"]] == list(rx.attitude_quaternion)
        assert pose["frame_id"] == "ned"
        assert pose["timestamp"]["seconds"] * 10**9 + pose["timestamp"]["nanos"] == log_ns
    base_link = [tf for _, _, tf in by_topic["/tf"] if tf["child_frame_id"] == "base_link"]
    world = [tf for _, _, tf in by_topic["/tf"] if tf["child_frame_id"] == "ned"]
    assert len(base_link) == len(by_topic["/vehicle/pose_truth"]) and len(world) == 5  # 4.8 s: one a second
    assert all(tf["parent_frame_id"] == "world" for tf in world)
    q = world[0]["rotation"]  # 180 deg about (1, 1, 0)/sqrt(2): north -> world y, down -> world -z
    assert (q["x"], q["y"], q["z"], q["w"]) == pytest.approx((math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0), abs=1e-15)
    for tf, (_, _, pose) in zip(base_link, by_topic["/vehicle/pose_truth"]):
        assert tf["translation"] == pose["pose"]["position"] and tf["rotation"] == pose["pose"]["orientation"]
    targets = [rx for rx, _, _ in sent if rx.get_type() == "POSITION_TARGET_LOCAL_NED"]
    for rx, (_, _, pose) in zip(targets, by_topic["/vehicle/pose_reference"]):
        q = pose["pose"]["orientation"]
        assert math.atan2(2 * q["w"] * q["z"], 1 - 2 * q["z"] ** 2) == pytest.approx(rx.yaw, abs=1e-9)
    levels = {0: 5, 1: 5, 2: 5, 3: 4, 4: 3, 5: 2, 6: 2, 7: 1}
    texts = [rx for rx, _, _ in sent if rx.get_type() == "STATUSTEXT"]
    assert {rx.severity for rx in texts} == set(range(8))
    for rx, (log_ns, _, entry) in zip(texts, by_topic["/log"]):
        assert entry["level"] == levels[rx.severity] and entry["message"] == rx.text
        assert entry["name"] == "mavlink/1/1" and entry["timestamp"]["seconds"] * 10**9 + \
            entry["timestamp"]["nanos"] == log_ns
    assert any(len(rx.text) == 50 for rx in texts)


def test_mavlink_view_reads_like_pymavlink_and_feeds_flight_record(logged):
    path, sent, _ = logged
    log = read_log(path)
    view = list(log.mavlink())
    assert len(view) == len(sent)
    for msg, (rx, _, receive_ns) in zip(view, sent):
        assert msg.get_type() == rx.get_type()
        assert (msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq()) == (
            rx.get_srcSystem(), rx.get_srcComponent(), rx.get_seq())
        assert msg.log_time_ns == receive_ns
        for name in rx.fieldnames:
            a, b = getattr(msg, name), getattr(rx, name)
            if isinstance(b, str):
                assert isinstance(a, str) and a == b
            elif isinstance(b, (list, tuple)):
                assert isinstance(a, list) and same(a, list(b))
            else:
                assert same(a, b)  # NaN and +-inf as received
        assert set(msg.to_dict()) == {"mavpackettype", *rx.fieldnames}
        assert msg.get_msgId() == rx.get_msgId()
        vehicle_us = next((getattr(rx, n) * s for n, s in (("time_usec", 1), ("time_boot_ms", 1000))
                           if n in rx.fieldnames), None)
        assert msg.vehicle_time_us == vehicle_us
    ctrl = next(m for m in view if m.get_type() == "DEBUG_FLOAT_ARRAY")
    assert ctrl.name == "CTRL" and math.isnan(ctrl.data[CTRL_LAYOUT["mission_time"].start])
    only = list(log.mavlink(types=["HEARTBEAT", "STATUSTEXT"]))
    assert {m.get_type() for m in only} == {"HEARTBEAT", "STATUSTEXT"}
    assert len(only) == sum(1 for rx, _, _ in sent if rx.get_type() in ("HEARTBEAT", "STATUSTEXT"))
    # the flight record from the log is the one from the messages as received
    from_log = record_from_messages(log.mavlink(), ORIGIN)
    from_rx = record_from_messages([rx for rx, _, _ in sent], ORIGIN)
    assert len(from_log.t) == len(from_rx.t) == 240 - 10
    for name in ("t", "p_true", "p_desired", "p_estimate", "v_c", "v_true", "T_demand", "T_applied",
                 "step_time_s"):
        np.testing.assert_array_equal(getattr(from_log, name), getattr(from_rx, name))
    assert log.origin() == ORIGIN


def _key(number: int, wire: int) -> bytes:
    value, out = number << 3 | wire, bytearray()
    while value > 0x7F:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    return bytes(out + bytes([value]))


@settings(max_examples=40, deadline=None)
@given(data=st.lists(st.floats(width=32), min_size=58, max_size=58), time_usec=st.integers(0, 2**64 - 1),
       name=st.text(st.characters(min_codepoint=32, max_codepoint=0x2FFF), max_size=3),
       array_id=st.integers(0, 65535), order=st.permutations(range(4)), packed=st.booleans())
def test_the_reader_reads_any_valid_encoding_as_protobuf_does(data, time_usec, name, array_id, order, packed):
    """Fields in any order, a repeated field packed or element by element,
    zeros omitted or written, an unknown field, a scalar given twice (the
    last wins): read_log's decoder gives what google.protobuf gives, after
    the fast path has learned the logger's own layout."""
    mtype = message_type(mavlink.MAVLink_debug_float_array_message)
    decode = DescriptorSet(mtype.descriptor).decoder(mtype.name)
    link = Link(AP)
    own, _ = mtype.encode(link(mavlink.MAVLink_debug_float_array_message(1, b"CTRL", 2, [0.5] * 58))[0])
    assert decode(own)["array_id"] == 2  # the fast path learned from the logger's layout
    name_bytes = name.encode()
    fields = [
        _key(1, 1) + struct.pack("<Q", time_usec),
        _key(2, 2) + bytes([len(name_bytes)]) + name_bytes,
        _key(3, 5) + struct.pack("<I", 12345) + _key(3, 5) + struct.pack("<I", array_id),  # twice: the last wins
        (_key(4, 2) + bytes([0xE8, 0x01]) + struct.pack("<58f", *data)) if packed  # 232 bytes
        else b"".join(_key(4, 5) + struct.pack("<f", x) for x in data),
    ]
    raw = b"".join(fields[i] for i in order) + _key(999, 0) + b"\x05" + _key(1001, 5) + struct.pack("<I", 7)
    schema = Schema(id=1, name=mtype.name, encoding="protobuf", data=mtype.descriptor)
    expected = pb_dict(DecoderFactory().decoder_for("protobuf", schema)(raw))
    got = decode(raw)
    assert same(got, expected)
    assert got["time_usec"] == time_usec and got["array_id"] == array_id and got["_seq"] == 7
    assert same(got["data"], [f32(x) for x in data]) and got["name"] == name
    assert same(decode(own), decode.generic(own))  # the fast path and the generic one agree


def test_a_hand_built_message_is_logged_as_the_wire_would_carry_it(tmp_path):
    """Values the wire cannot carry (a short array, an int out of its C
    type, a float beyond float32): arrays padded, ints wrapped, floats to
    +-inf, as documented; the message is logged, not dropped."""
    msg = mavlink.MAVLink_debug_float_array_message(2**64 + 5, b"X" * 12, -1, [1.5, 1e39, -1e39])
    msg._header = mavlink.MAVLink_header(msg.id, seq=300, srcSystem=7, srcComponent=9)
    path = tmp_path / "odd.mcap"
    with McapLogger(path, derived=False) as log:
        assert log.write(msg, 1)
    (got,) = read_log(path).mavlink()
    assert got.data == [1.5, INF, -INF] + [0.0] * 55
    assert (got.time_usec, got.array_id, got.name) == (5, 65535, "X" * 10)
    assert (got.get_seq(), got.get_srcSystem(), got.get_srcComponent()) == (300 % 256, 7, 9)


# ----------------------------------------------------------------------------------------------
# The JSON logs written before protobuf
# ----------------------------------------------------------------------------------------------

def write_json_log(path: Path, sent, chunk_size: int = 8 * 1024) -> None:
    """The stream as the logger wrote it before protobuf: MAVLink channels of
    JSON records with their JSON Schemas (gcs_tools.mcap_json), the metadata
    record with the origin, mcap's own writer."""
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        writer.start(profile="", library="falcon-uuv-hil gcs_tools.mcap_log")
        writer.add_metadata("falcon_uuv", {"dialect": "common", "nan_encoding": "scalar absent, array element null",
                                           "origin_latitude": repr(ORIGIN.latitude),
                                           "origin_longitude": repr(ORIGIN.longitude),
                                           "origin_altitude": repr(ORIGIN.altitude)})
        schemas, channels, counts = {}, {}, {}
        for rx, _, receive_ns in sent:
            cls = type(rx)
            if cls not in schemas:
                schemas[cls] = writer.register_schema(f"mavlink.{cls.msgname}", "jsonschema",
                                                      dumps(mavlink_json_schema(cls)))
            key = (rx.get_srcSystem(), rx.get_srcComponent(), cls.msgname)
            if key not in channels:
                channels[key] = writer.register_channel("/mavlink/%d/%d/%s" % key, "json", schemas[cls])
            record, vehicle_us = mavlink_record(rx)
            count = counts[key] = counts.get(key, -1) + 1
            writer.add_message(channels[key], log_time=receive_ns, data=dumps(record), sequence=count,
                               publish_time=vehicle_us * 1000 if vehicle_us is not None else receive_ns)
        writer.finish()


@pytest.fixture(scope="module")
def json_logged(logged, tmp_path_factory):
    path = tmp_path_factory.mktemp("json") / "old.mcap"
    write_json_log(path, logged[1])
    return path, logged[1]


def test_an_old_json_log_reads_with_nan_for_what_json_could_not_hold(json_logged):
    path, sent = json_logged
    log = read_log(path)
    assert log.complete and log.origin() == ORIGIN
    assert all(c.message_encoding == "json" and c.schema_encoding == "jsonschema" and c.schema["title"] == c.schema_name
               for c in log.channels.values())
    view = list(log.mavlink())
    assert len(view) == len(sent)
    nonfinite = 0
    for msg, (rx, _, receive_ns) in zip(view, sent):
        assert (msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq(), msg.log_time_ns) == (
            rx.get_type(), rx.get_srcSystem(), rx.get_srcComponent(), rx.get_seq(), receive_ns)
        for name in rx.fieldnames:
            a, b = getattr(msg, name), getattr(rx, name)
            if isinstance(b, float) and not math.isfinite(b):
                assert math.isnan(a)  # absent in the JSON: NaN (an infinity's sign is lost)
                nonfinite += 1
            elif isinstance(b, list) and any(isinstance(x, float) and not math.isfinite(x) for x in b):
                assert same(a, [x if math.isfinite(x) else NAN for x in b])  # null elements: NaN
                nonfinite += 1
            elif rx.get_type() == "SETUP_SIGNING" and name == "secret_key":
                assert a == [0] * 32
            else:
                assert same(a, list(b) if isinstance(b, list) else b), name
        assert msg.vehicle_time_us == next((getattr(rx, n) * s for n, s in (("time_usec", 1), ("time_boot_ms", 1000))
                                            if n in rx.fieldnames), None)
    assert nonfinite > 500
    # the report's flight record is the same from the JSON log, the protobuf log and the messages
    from_json = record_from_messages(log.mavlink(), ORIGIN)
    from_rx = record_from_messages([rx for rx, _, _ in sent], ORIGIN)
    assert len(from_json.t) == 240 - 10
    for name in ("t", "p_true", "p_desired", "p_estimate", "v_c", "v_true", "T_demand", "T_applied"):
        np.testing.assert_array_equal(getattr(from_json, name), getattr(from_rx, name))
    # messages() gives the JSON records as written
    records = list(log.messages("/mavlink/1/1/ATTITUDE"))
    assert len(records) == 240 and records[0][3]["_sysid"] == 1 and "roll" in records[0][3]


def test_a_hand_written_old_record_reads(tmp_path):
    """One record per kind of field, written byte for byte as the JSON logger
    did, independent of gcs_tools.mcap_json's encoder: an absent float is
    NaN, a null array element NaN, char fields str."""
    path = tmp_path / "hand.mcap"
    schema = mavlink_json_schema(mavlink.MAVLink_debug_float_array_message)
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.NONE)
        writer.start()
        sid = writer.register_schema("mavlink.DEBUG_FLOAT_ARRAY", "jsonschema", json.dumps(schema).encode())
        cid = writer.register_channel("/mavlink/1/1/DEBUG_FLOAT_ARRAY", "json", sid)
        data = [None] * 56 + [2.5, -0.125]
        writer.add_message(cid, log_time=7, publish_time=8000, data=json.dumps(
            {"time_usec": 8, "name": "CTRL", "array_id": 3, "data": data, "_seq": 250, "_sysid": 1,
             "_compid": 1, "_vehicle_time_us": 8}).encode())
        sid = writer.register_schema("mavlink.ATTITUDE", "jsonschema",
                                     json.dumps(mavlink_json_schema(mavlink.MAVLink_attitude_message)).encode())
        cid = writer.register_channel("/mavlink/1/1/ATTITUDE", "json", sid)
        writer.add_message(cid, log_time=9, publish_time=5_000_000, data=b'{"time_boot_ms":5,"roll":0.5,"yaw":-1.0,'
                           b'"rollspeed":0.0,"pitchspeed":0.0,"yawspeed":0.25,"_seq":251,"_sysid":1,"_compid":1,'
                           b'"_vehicle_time_us":5000}')
        writer.finish()
    cut = tmp_path / "hand_cut.mcap"
    cut.write_bytes(path.read_bytes()[:-40])  # no footer: recovered by streaming
    for p in (path, cut):
        dfa, att = read_log(p).mavlink()
        assert (dfa.name, dfa.array_id, dfa.time_usec, dfa.get_seq(), dfa.vehicle_time_us) == ("CTRL", 3, 8, 250, 8)
        assert same(dfa.data, [NAN] * 56 + [2.5, -0.125]) and dfa.log_time_ns == 7 and dfa.publish_time_ns == 8000
        assert math.isnan(att.pitch) and (att.roll, att.yaw, att.yawspeed) == (0.5, -1.0, 0.25)
        assert att.get_fieldnames() == mavlink.MAVLink_attitude_message.fieldnames and att.vehicle_time_us == 5000


def test_the_protobuf_log_of_the_stream_is_smaller_than_its_json_log(logged, json_logged, tmp_path):
    """The same MAVLink messages, the same chunking: the sizes, no timing
    (bench/bench_logger.py measures a whole flight and the speeds)."""
    path = tmp_path / "pb.mcap"
    with McapLogger(path, chunk_size=8 * 1024, derived=False, flush_interval=None) as log:
        for rx, _, receive_ns in logged[1]:
            log.write(rx, receive_ns)
    pb, js = path.stat().st_size, json_logged[0].stat().st_size
    print(f"\nthe test stream's MAVLink channels: JSON {js} bytes, protobuf {pb} bytes ({js / pb:.2f}x smaller)")
    assert pb < js / 1.5


# ----------------------------------------------------------------------------------------------
# Truncation anywhere, SIGKILL, SIGTERM
# ----------------------------------------------------------------------------------------------

def _chunk_ends_and_counts(path: Path) -> list[tuple[int, int]]:
    """(end offset, messages) of each chunk, from the summary's chunk index."""
    out = []
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        for index in summary.chunk_indexes:
            f.seek(index.chunk_start_offset)
            chunk = next(StreamReader(f, skip_magic=True, emit_chunks=True).records)
            assert isinstance(chunk, Chunk)
            n = sum(isinstance(r, Message) for r in breakup_chunk(chunk))
            out.append((index.chunk_start_offset + index.chunk_length, n))
    return out


def test_a_file_truncated_anywhere_keeps_every_message_of_every_complete_chunk(logged, tmp_path):
    path, _, stats = logged
    data = path.read_bytes()
    chunks = _chunk_ends_and_counts(path)
    full = list(read_log(path).messages())
    rng = np.random.default_rng(7)
    cuts = sorted(set(rng.integers(0, len(data), 60).tolist()) | {0, 3, 8, 30, len(data) - 1}
                  | {end for end, _ in chunks[:5]} | {end - 1 for end, _ in chunks[:5]})
    cut_path = tmp_path / "cut.mcap"
    last = -1
    for cut in cuts:
        cut_path.write_bytes(data[:cut])
        log = read_log(cut_path)
        assert not log.complete
        got = list(log.messages())
        expected = sum(n for end, n in chunks if end <= cut) if cut < chunks[-1][0] else stats["messages"]
        assert len(got) >= expected, cut
        assert same(got, full[:len(got)])  # a prefix, nothing garbled
        assert log.message_count == len(got) and len(got) >= last
        assert log.recovered_until_ns == (got[-1][1] if got else None)
        assert sum(c.count for c in log.channels.values()) == len(got)
        last = len(got)
    # garbage in place of the tail is not read as data either
    cut_path.write_bytes(data[:chunks[3][0]] + bytes(rng.integers(0, 256, 5000, dtype=np.uint8)))
    log = read_log(cut_path)
    assert not log.complete and log.message_count == sum(n for _, n in chunks[:4]) and log.stop_reason
    with pytest.raises(ValueError):
        cut_path.write_bytes(b"not an mcap file")
        read_log(cut_path)


def _spawn(mode: str, path: Path, *args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, __file__, mode, str(path), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)
    line = proc.stdout.readline()
    assert line.strip() == "started", (line, proc.stderr.read() if proc.poll() is not None else "")
    return proc


def test_sigkill_loses_at_most_the_last_flush_interval(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = _spawn("child", path)
    time.sleep(2.6)
    kill_ns = time.time_ns()
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    log = read_log(path)
    assert not log.complete
    got = list(log.mavlink())
    expected = [rx for step in stream(len(got) // 5 + 10) for rx, _ in step][:len(got)]
    assert [(m.get_type(), m.get_srcSystem(), m.get_seq()) for m in got] == [
        (rx.get_type(), rx.get_srcSystem(), rx.get_seq()) for rx in expected]  # a gapless prefix
    newest = max(m.log_time_ns for m in got)
    lag_s = (kill_ns - newest) * 1e-9
    rate = len(got) / ((newest - got[0].log_time_ns) * 1e-9)
    print(f"\nSIGKILL: {len(got)} MAVLink messages recovered ({log.message_count} with derived) at "
          f"{rate:.0f} msg/s; newest {lag_s:.3f} s before the kill; stop: {log.stop_reason}")
    assert lag_s < 1.0  # every message older than 1 s before the kill is there
    assert len(got) > 0.8 * 2.0 * rate


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_closes_the_file_with_its_summary(tmp_path, signum):
    path = tmp_path / "closed.mcap"
    proc = _spawn("signal", path)
    time.sleep(1.0)
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    stats = json.loads(out.strip().splitlines()[-1])
    assert stats["complete"] and stats["messages"] > 1000
    log = read_log(path)
    assert log.complete and log.message_count == stats["messages"]
    assert {t: c.count for t, c in log.channels.items()} == stats["by_topic"]
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == stats["messages"] and summary.chunk_indexes
    assert sum(1 for _ in log.messages()) == stats["messages"]


def test_flush_interval_bounds_what_sits_in_memory(tmp_path):
    path = tmp_path / "idle.mcap"
    log = McapLogger(path, origin=ORIGIN, chunk_size=1 << 20, flush_interval=0.2)
    try:
        links = Link(AP)
        for k in range(5):
            log.write(links(step_messages(k)[0][1])[0])
        snapshot = tmp_path / "snapshot.mcap"
        shutil.copyfile(path, snapshot)  # what a kill now would leave: nothing past the header
        assert read_log(snapshot).message_count == 0
        time.sleep(0.5)  # no more writes: the background flush writes the chunk out
        shutil.copyfile(path, snapshot)
        recovered = read_log(snapshot)
        assert recovered.message_count == 5 and not recovered.complete
        assert log.stats()["flushes"] >= 1
    finally:
        log.close()


def test_close_is_idempotent_and_later_writes_are_dropped(tmp_path):
    path = tmp_path / "twice.mcap"
    log = McapLogger(path)
    rx, _ = Link(AP)(step_messages(0)[0][1])
    assert log.write(rx)
    assert not log.write(mavlink.MAVLink_bad_data(bytearray(b"\xfe\x00"), "bad"))
    assert log.close() and log.close() and log.closed
    assert not log.write(rx)
    stats = log.stats()
    assert (stats["mavlink"], stats["skipped"], stats["after_close"]) == (1, 1, 1)
    assert read_log(path).complete and read_log(path).message_count == 1
    # without an origin there is no truth pose, but the rest is there
    log = McapLogger(tmp_path / "no_origin.mcap")
    for step in stream(3):
        for msg, _ in step:
            log.write(msg)
    log.close()
    topics = set(read_log(tmp_path / "no_origin.mcap").channels)
    assert "/vehicle/pose_truth" not in topics and "/vehicle/pose_estimate" in topics


def test_writes_from_threads_race_close_safely(tmp_path):
    path = tmp_path / "race.mcap"
    log = McapLogger(path, origin=ORIGIN, chunk_size=4096, flush_interval=0.05)
    messages = [rx for step in stream(20) for rx, _ in step]
    written = [0, 0, 0]
    errors = []

    def receive(i):
        try:
            while True:
                for msg in messages:
                    if not log.write(msg):
                        return
                    written[i] += 1
        except Exception as exc:  # pragma: no cover - the assertion below reports it
            errors.append(exc)

    threads = [threading.Thread(target=receive, args=(i,)) for i in range(3)]
    for t in threads:
        t.start()
    time.sleep(0.3)
    assert log.close()
    for t in threads:
        t.join(timeout=5)
    assert not errors
    contents = read_log(path)
    assert contents.complete and sum(1 for _ in contents.mavlink()) == sum(written) == log.stats()["mavlink"]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.lists(st.floats(width=32), min_size=58, max_size=58),
       ints=st.tuples(st.integers(-2**31, 2**31 - 1), st.integers(-2**31, 2**31 - 1),
                      st.integers(-32768, 32767), st.integers(0, 65535)),
       name=st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=10))
def test_any_values_round_trip(tmp_path, data, ints, name):
    path = tmp_path / "prop.mcap"
    link = Link(AP)
    a, _ = link(mavlink.MAVLink_debug_float_array_message(2**63, name.encode(), 7, data))
    b, _ = link(mavlink.MAVLink_global_position_int_message(2**32 - 1, ints[0], ints[1], 0, 0, ints[2], 0, 0,
                                                            ints[3]))
    with McapLogger(path, flush_interval=None) as log:
        log.write(a, 1)
        log.write(b, 2)
    got = list(read_log(path).mavlink())
    assert [m.get_type() for m in got] == ["DEBUG_FLOAT_ARRAY", "GLOBAL_POSITION_INT"]
    assert same(got[0].data, [f32(y) for y in data])  # every float32 exactly, NaN and +-inf among them
    assert got[0].name == name.rstrip("\x00") and got[0].time_usec == 2**63
    assert (got[1].lat, got[1].lon, got[1].vx, got[1].hdg, got[1].time_boot_ms) == (*ints, 2**32 - 1)
    (_, _, _, decoded), _ = decoded_by_protobuf(path)  # protobuf's own decoder agrees
    assert same(list(decoded.data), got[0].data) and decoded.time_usec == 2**63 and decoded.name == got[0].name


def test_throughput_50k_messages(tmp_path, capsys):
    messages = [rx for step in stream(400) for rx, _ in step]
    batch = (messages * (50_000 // len(messages) + 1))[:50_000]
    path = tmp_path / "throughput.mcap"
    log = McapLogger(path, origin=ORIGIN)
    start = time.perf_counter()
    for msg in batch:
        log.write(msg)
    log.close()
    elapsed = time.perf_counter() - start
    start = time.perf_counter()
    contents = read_log(path)
    n_read = sum(1 for _ in contents.mavlink())
    read_s = time.perf_counter() - start
    assert n_read == 50_000 and contents.complete
    with capsys.disabled():
        print(f"\nthroughput: {50_000 / elapsed:,.0f} MAVLink msg/s logged "
              f"({contents.message_count:,} records with derived, {path.stat().st_size / 1e6:.1f} MB, "
              f"{log.stats()['flushes']} forced flushes); read back {n_read / read_s:,.0f} msg/s")


# ----------------------------------------------------------------------------------------------
# The logging processes of the SIGKILL and signal tests
# ----------------------------------------------------------------------------------------------

def _child(path: str) -> None:
    """Log the stream in real time (50 control steps a second) until killed."""
    log = McapLogger(path, origin=ORIGIN, flush_interval=0.5)
    start = time.monotonic()
    for k, step in enumerate(stream(100_000)):
        delay = start + k * STEP_S - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        for rx, _ in step:
            log.write(rx)  # receive time: the wall clock, now
        if k == 0:
            print("started", flush=True)


def _signal_child(path: str) -> None:
    """A receive thread and the main thread both log as fast as they can; the
    handler closes the log (as the CLI does) and reports its stats."""
    log = McapLogger(path, origin=ORIGIN, flush_interval=0.5)
    messages = [rx for step in stream(50) for rx, _ in step]

    def handler(signum, frame):
        closed = log.close()
        print(json.dumps(log.stats()), flush=True)
        sys.exit(0 if closed else 3)

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)

    def receive():
        while log.write(messages[0]):
            for msg in messages[1:]:
                log.write(msg)

    threading.Thread(target=receive, daemon=True).start()
    print("started", flush=True)
    while True:
        for msg in messages:
            log.write(msg)


if __name__ == "__main__":
    {"child": _child, "signal": _signal_child}[sys.argv[1]](sys.argv[2])
