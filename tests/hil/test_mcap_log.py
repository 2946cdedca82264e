"""gcs_tools.mcap_log: MAVLink to MCAP that Foxglove opens, and back.

A realistic telemetry stream (two source systems, a dozen message types,
NaNs where the autopilot sends them) is packed and parsed through pymavlink
as a ground station receives it, logged, and read back with mcap's own
readers and with :func:`read_log`: channels and schemas, JSON Schema
validation of every message, value round trips, recovery after SIGKILL, the
clean close on SIGTERM/SIGINT, and the logging throughput.

Run as a script (``python tests/hil/test_mcap_log.py child|signal PATH``) it is
the logging process the crash and signal tests start.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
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

import jsonschema  # noqa: E402
from hypothesis import given, settings, strategies as st, HealthCheck  # noqa: E402
from mcap.reader import NonSeekingReader, make_reader  # noqa: E402
from mcap.records import Chunk, Message  # noqa: E402
from mcap.stream_reader import StreamReader, breakup_chunk  # noqa: E402

from uuv_core.mavlink.ctrl import CTRL_LAYOUT  # noqa: E402
from gcs_tools.flight_record import record_from_messages  # noqa: E402
from gcs_tools.mcap_log import (  # noqa: E402
    FOXGLOVE_SCHEMAS, McapLogger, mavlink_json_schema, read_log,
)
from uuv_core.geodesy import Origin  # noqa: E402
from uuv_core.mavlink.link import mavlink  # noqa: E402

ORIGIN = Origin(43.1, 5.9, 2.0)
NAN = math.nan
STEP_S = 0.02  # 50 Hz control steps
AP, SIM = (1, 1), (2, 1)  # the autopilot, and a second system (a second vehicle's autopilot)

# ----------------------------------------------------------------------------------------------
# Foxglove's published JSON schemas (foxglove-sdk schemas/jsonschema), the parts a message must
# satisfy: written out here independently of the module's own copies.
# ----------------------------------------------------------------------------------------------
_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}, "required": ["x", "y", "z"]}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}, "required": ["x", "y", "z", "w"]}
PUBLISHED = {
    "foxglove.PoseInFrame": {
        "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"},
                       "pose": {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT},
                                "required": ["position", "orientation"]}},
        "required": ["timestamp", "frame_id", "pose"]},
    "foxglove.Log": {
        "type": "object",
        "properties": {"timestamp": _TIME, "level": {"oneOf": [{"const": i} for i in range(6)]},
                       "message": {"type": "string"}, "name": {"type": "string"}, "file": {"type": "string"},
                       "line": {"type": "integer", "minimum": 0}},
        "required": ["timestamp", "level", "message", "name", "file", "line"]},
    "foxglove.FrameTransform": {
        "type": "object",
        "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"},
                       "child_frame_id": {"type": "string"}, "translation": _VEC3, "rotation": _QUAT},
        "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"]},
}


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
            0.0, 0.5, 0.0, NAN, lat, lon, -z, m.MAV_MISSION_TYPE_MISSION)))
    return out


def stream(steps: int, start: int = 0):
    """Per step, the list of (rx message, sent field values) in send order."""
    links = {AP: Link(AP), SIM: Link(SIM)}
    for k in range(start, start + steps):
        yield [links[source](msg) for source, msg in step_messages(k)]


def foxglove_parse(schema: dict, path: str = "") -> None:
    """The rules of Foxglove's JSON Schema parser (@foxglove/mcap-support
    parseJsonSchema, which builds the topic's datatypes and refuses the channel
    otherwise): an object root; per property one ``"type"`` string, or a
    ``oneOf`` of numeric ``const`` (an enum); array items likewise."""
    simple = ("boolean", "string", "number", "integer")
    assert schema.get("type") == "object", path
    for name, prop in schema["properties"].items():
        where = f"{path}.{name}"
        if isinstance(prop.get("oneOf"), list):
            assert all(isinstance(a.get("const"), (int, float)) for a in prop["oneOf"]), where
        elif prop.get("type") == "object":
            foxglove_parse(prop, where)
        elif prop.get("type") == "array":
            item = prop["items"]
            if item.get("type") == "object":
                foxglove_parse(item, where)
            else:
                assert item.get("type") in simple, where
        else:
            assert prop.get("type") in simple and prop.get("contentEncoding") is None, where


def validator(schema: dict):
    cls = jsonschema.validators.validator_for(schema, default=jsonschema.Draft202012Validator)
    cls.check_schema(schema)
    return cls(schema)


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


def test_mcap_reader_opens_it_and_the_summary_lists_every_channel_with_a_schema(logged):
    path, sent, stats = logged
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {}
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            topics[channel.topic] = schema.name
            assert json.loads(schema.data)["title"] == schema.name
            foxglove_parse(json.loads(schema.data), channel.topic)  # Foxglove can decode the channel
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


def test_every_message_validates_against_its_channel_schema_and_foxglove_ones_against_the_published(logged):
    path, _, stats = logged
    validators, published, checked = {}, {}, 0
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.id not in validators:
                validators[channel.id] = validator(json.loads(schema.data))
                if schema.name in PUBLISHED:
                    published[channel.id] = validator(PUBLISHED[schema.name])
            record = json.loads(message.data)
            validators[channel.id].validate(record)
            if channel.id in published:
                published[channel.id].validate(record)
            checked += 1
    assert checked == stats["messages"]
    assert len(published) == 5
    for name, schema in PUBLISHED.items():  # the module's copies keep what the published ones require
        assert set(schema["required"]) <= set(FOXGLOVE_SCHEMAS[name]["required"])
        assert FOXGLOVE_SCHEMAS[name]["title"] == name
    # the schemas are strict: a NaN, a wrong type, an out-of-range int or a missing field fails
    schema = mavlink_json_schema(mavlink.MAVLink_global_position_int_message)
    good = {name: 0 for name in mavlink.MAVLink_global_position_int_message.fieldnames}
    good.update(_seq=0, _sysid=1, _compid=1, _vehicle_time_us=0)
    jsonschema.validate(good, schema)
    for bad in ({"hdg": 65536}, {"lat": 2**31}, {"vx": 1.5}, {"_seq": 256}):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate({**good, **bad}, schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({k: v for k, v in good.items() if k != "lat"}, schema)
    # a non-finite float: an absent scalar or a null array element, nothing else
    att = mavlink_json_schema(mavlink.MAVLink_attitude_message)
    record = {"time_boot_ms": 1, "roll": 0.5, "_seq": 0, "_sysid": 1, "_compid": 1, "_vehicle_time_us": 1000}
    jsonschema.validate(record, att)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**record, "pitch": None}, att)
    dfa = mavlink_json_schema(mavlink.MAVLink_debug_float_array_message)
    record = {"time_usec": 0, "name": "CTRL", "array_id": 1, "data": [None] * 57 + [1.5], "_seq": 0,
              "_sysid": 1, "_compid": 1, "_vehicle_time_us": 0}
    jsonschema.validate(record, dfa)
    for bad in ([None] * 57, [None] * 59, [None] * 57 + ["x"]):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate({**record, "data": bad}, dfa)


def test_schemas_derive_from_the_pymavlink_definitions():
    s = mavlink_json_schema(mavlink.MAVLink_debug_float_array_message)["properties"]
    # array_lengths is in wire order in pymavlink: name is char[10], data float[58]
    assert s["name"]["type"] == "string" and s["name"]["maxLength"] == 10
    assert s["data"]["type"] == "array" and s["data"]["minItems"] == s["data"]["maxItems"] == 58
    assert s["data"]["items"] == {"type": "number"}  # what Foxglove reads
    assert s["data"]["prefixItems"] == [{"type": ["number", "null"]}] * 58  # what validates the nulls
    assert (s["time_usec"]["minimum"], s["time_usec"]["maximum"]) == (0, 2**64 - 1)
    assert (s["array_id"]["minimum"], s["array_id"]["maximum"]) == (0, 65535)
    h = mavlink_json_schema(mavlink.MAVLink_hil_state_quaternion_message)["properties"]
    assert (h["lat"]["minimum"], h["lat"]["maximum"]) == (-2**31, 2**31 - 1)
    assert (h["xacc"]["minimum"], h["xacc"]["maximum"]) == (-32768, 32767)
    assert "degE7" in h["lat"]["description"] and "Latitude" in h["lat"]["description"]
    assert h["attitude_quaternion"]["maxItems"] == 4
    o = mavlink_json_schema(mavlink.MAVLink_odometry_message)["properties"]
    assert (o["quality"]["minimum"], o["quality"]["maximum"]) == (-128, 127)
    assert "MAV_FRAME" in o["frame_id"]["description"] and "absent" in o["x"]["description"]
    assert o["x"] == {"type": "number", "description": o["x"]["description"]}
    assert "x" not in mavlink_json_schema(mavlink.MAVLink_odometry_message)["required"]
    hb = mavlink_json_schema(mavlink.MAVLink_heartbeat_message)
    assert hb["properties"]["mavlink_version"]["maximum"] == 255
    assert hb["additionalProperties"] is False and set(hb["required"]) == set(hb["properties"])
    assert {"_seq", "_sysid", "_compid"} <= set(hb["properties"]) and "_vehicle_time_us" not in hb["properties"]
    assert "_vehicle_time_us" in mavlink_json_schema(mavlink.MAVLink_attitude_message)["required"]
    for cls in (mavlink.MAVLink_odometry_message, mavlink.MAVLink_heartbeat_message,
                mavlink.MAVLink_statustext_message, mavlink.MAVLink_debug_float_array_message):
        foxglove_parse(mavlink_json_schema(cls))
    for schema in FOXGLOVE_SCHEMAS.values():
        foxglove_parse(schema)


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
        assert record.get("_vehicle_time_us") == vehicle_us  # absent for types without a time field
        assert publish_ns == (vehicle_us * 1000 if vehicle_us is not None else receive_ns)
        ctypes = dict(zip(rx.fieldnames, rx.fieldtypes))
        for name in rx.fieldnames:
            got, wire, orig = record.get(name), getattr(rx, name), values[name]
            if ctypes[name] == "char":
                assert got == wire
            elif ctypes[name] in ("float", "double") and isinstance(orig, list):
                assert len(got) == len(orig)
                for g, w, o in zip(got, wire, orig):
                    if math.isfinite(o):
                        assert g == w == float(np.float32(o))  # float32 of the wire, exactly
                    else:
                        assert g is None and not math.isfinite(w)  # NaN and inf -> null
            elif ctypes[name] in ("float", "double"):
                if math.isfinite(orig):
                    assert got == wire == float(np.float32(orig))
                else:
                    assert name not in record and not math.isfinite(wire)  # NaN and inf -> absent
            else:
                assert got == wire == orig and all(type(v) is int for v in np.atleast_1d(got).tolist())
    assert sum(positions.values()) == len(sent)
    # derived channels carry the source's values
    truth = [rx for rx, _, _ in sent if rx.get_type() == "HIL_STATE_QUATERNION"]
    for rx, (_, _, pose) in zip(truth, by_topic["/vehicle/pose_truth"]):
        n, e, d = ORIGIN.to_local(rx.lat * 1e-7, rx.lon * 1e-7, rx.alt * 1e-3)
        p, q = pose["pose"]["position"], pose["pose"]["orientation"]
        assert (p["x"], p["y"], p["z"]) == pytest.approx((n, e, d), abs=1e-9)
        assert [q["w"], q["x"], q["y"], q["z"]] == list(rx.attitude_quaternion)
        assert pose["frame_id"] == "ned"
    targets = [rx for rx, _, _ in sent if rx.get_type() == "POSITION_TARGET_LOCAL_NED"]
    for rx, (_, _, pose) in zip(targets, by_topic["/vehicle/pose_reference"]):
        q = pose["pose"]["orientation"]
        assert math.atan2(2 * q["w"] * q["z"], 1 - 2 * q["z"] ** 2) == pytest.approx(rx.yaw, abs=1e-9)
    levels = {0: 5, 1: 5, 2: 5, 3: 4, 4: 3, 5: 2, 6: 2, 7: 1}
    texts = [rx for rx, _, _ in sent if rx.get_type() == "STATUSTEXT"]
    assert {rx.severity for rx in texts} == set(range(8))
    for rx, (log_ns, _, entry) in zip(texts, by_topic["/log"]):
        assert entry["level"] == levels[rx.severity] and entry["message"] == rx.text
        assert entry["timestamp"]["sec"] * 10**9 + entry["timestamp"]["nsec"] == log_ns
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
                assert isinstance(a, list)
                b = [x if not isinstance(x, float) or math.isfinite(x) else NAN for x in b]
                np.testing.assert_array_equal(np.array(a, dtype=float), np.array(b, dtype=float))
            elif isinstance(b, float) and not math.isfinite(b):
                assert math.isnan(a)  # NaN and +-inf were logged as null: NaN again
            else:
                assert a == b
        assert set(msg.to_dict()) == {"mavpackettype", *rx.fieldnames}
        assert msg.get_msgId() == rx.get_msgId()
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
        assert got == full[:len(got)]  # a prefix, nothing garbled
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
    for x, y in zip(got[0].data, data):
        assert (x == y) if math.isfinite(y) else math.isnan(x)
    assert got[0].name == name.rstrip("\x00") and got[0].time_usec == 2**63
    assert (got[1].lat, got[1].lon, got[1].vx, got[1].hdg, got[1].time_boot_ms) == (*ints, 2**32 - 1)
    validate = validator(mavlink_json_schema(mavlink.MAVLink_debug_float_array_message))
    for _, _, _, record in read_log(path).messages("/mavlink/1/1/DEBUG_FLOAT_ARRAY"):
        validate.validate(record)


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
