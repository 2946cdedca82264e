"""Mission files (gcs_tools.mission_files): QGroundControl .plan and QGC WPL 110.

Round trips (items -> file -> items identical, file -> items -> file
byte-identical) for the paper's helix and for generated items, pymavlink's
MAVWPLoader (what MAVProxy's ``wp load`` uses) reading our WPL, the upload
MAVProxy makes of it reaching the autopilot's MissionServer unchanged, a
hand-written QGroundControl plan, and the errors for malformed files."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from autopilot.mission_protocol import MissionServer, check_item
from uuv_core.mavlink.mission import MissionItem
from gcs_tools.mission_files import read_plan, read_plan_home, read_wpl, write_plan, write_wpl
from gcs_tools.vehicle_link import change_speed_item, helix_mission_items, waypoint_item
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink as M
from uuv_core.mavlink.link import mavutil

# after uuv_core.mavlink.link, which selects MAVLink 2 before pymavlink loads its dialect (as in MAVProxy)
from pymavlink import mavwp  # noqa: E402,I001

ORIGIN = Origin(44.60, -63.50, 0.0)  # configs/site.toml
NAN = float("nan")
REL_INT, REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT


def as_items(msgs):
    return [m if isinstance(m, MissionItem) else MissionItem.from_message(m) for m in msgs]


def assert_same(got, want):
    got, want = as_items(got), as_items(want)
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert g.same_as(w), (g, w)


def with_frame(item: MissionItem, frame: int) -> MissionItem:
    return MissionItem(item.seq, frame, item.command, item.current, item.autocontinue, item.param1, item.param2,
                       item.param3, item.param4, item.x, item.y, item.z, item.mission_type)


def file_frame_to_int(item: MissionItem) -> MissionItem:
    return with_frame(item, {M.MAV_FRAME_GLOBAL: M.MAV_FRAME_GLOBAL_INT, REL: REL_INT,
                             M.MAV_FRAME_GLOBAL_TERRAIN_ALT: M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
                      .get(item.frame, item.frame))


@pytest.fixture(scope="module")
def helix():
    return helix_mission_items(ORIGIN)


# -- round trips ---------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["plan", "wpl"])
def test_helix_round_trip(tmp_path, helix, fmt):
    assert len(helix) == 102 and helix[1].command == M.MAV_CMD_DO_CHANGE_SPEED
    first, second = tmp_path / f"a.{fmt}", tmp_path / f"b.{fmt}"
    if fmt == "plan":
        write_plan(first, helix, ORIGIN)
        back = read_plan(first)
        write_plan(second, back, read_plan_home(first))
        assert read_plan_home(first) == ORIGIN
    else:
        write_wpl(first, helix)
        back = read_wpl(first)
        write_wpl(second, back)
    assert_same(back, helix)
    assert first.read_bytes() == second.read_bytes()
    assert all(m.get_type() == "MISSION_ITEM_INT" and (m.target_system, m.target_component) == (1, 1)
               for m in back)
    assert all(check_item(item) is None for item in as_items(back))  # the autopilot flies it


def test_helix_files_agree(tmp_path, helix):
    write_plan(tmp_path / "h.plan", helix, ORIGIN)
    write_wpl(tmp_path / "h.waypoints", helix)
    assert_same(read_plan(tmp_path / "h.plan"), read_wpl(tmp_path / "h.waypoints"))


def test_file_layout(tmp_path):
    items = [waypoint_item(0, 446000123, -635000001, -2.5), change_speed_item(1, 1.0),
             waypoint_item(2, -1, 0, -3.0)]
    write_wpl(tmp_path / "m.waypoints", items)
    lines = (tmp_path / "m.waypoints").read_text().split("\n")
    assert lines[0] == "QGC WPL 110" and lines[-1] == ""
    assert lines[1].split("\t") == ["0", "1", "3", "16", "0.0", "0.0", "0.0", "nan",
                                    "44.600012305", "-63.500000105", "-2.5", "1"]
    assert lines[2].split("\t") == ["1", "0", "2", "178", "1.0", "1.0", "-1.0", "0.0", "0", "0", "0.0", "1"]
    assert lines[3].split("\t")[8:10] == ["-0.000000105", "0.000000000"]

    write_plan(tmp_path / "m.plan", items, ORIGIN, cruise_speed=1.5, hover_speed=0.5)
    plan = json.loads((tmp_path / "m.plan").read_text())
    assert plan["fileType"] == "Plan" and plan["version"] == 1 and plan["groundStation"] == "uuv-gcs"
    assert plan["geoFence"] == {"circles": [], "polygons": [], "version": 2}
    assert plan["rallyPoints"] == {"points": [], "version": 2}
    mission = plan["mission"]
    assert (mission["version"], mission["firmwareType"], mission["vehicleType"]) == (2, 0, 12)
    assert (mission["cruiseSpeed"], mission["hoverSpeed"]) == (1.5, 0.5)
    assert mission["plannedHomePosition"] == [44.6, -63.5, 0.0]
    wp, speed = mission["items"][:2]
    assert wp == {"AMSLAltAboveTerrain": None, "Altitude": -2.5, "AltitudeMode": 1, "autoContinue": True,
                  "command": 16, "doJumpId": 1, "frame": 3,
                  "params": [0.0, 0.0, 0.0, None, 44.600012305, -63.500000105, -2.5], "type": "SimpleItem"}
    assert speed == {"autoContinue": True, "command": 178, "doJumpId": 2, "frame": 2,
                     "params": [1.0, 1.0, -1.0, 0.0, 0, 0, 0.0], "type": "SimpleItem"}
    text = (tmp_path / "m.plan").read_text()
    assert text.endswith("}\n") and '\n    "mission": {\n' in text  # QGC's layout: 4-space indent


def test_frames_and_jumps_round_trip(tmp_path):
    items = [
        MissionItem(0, M.MAV_FRAME_GLOBAL_INT, 16, 1, 1, 0.0, 2.0, 0.0, 90.0, 446000000, -635000000, 5.0),
        MissionItem(1, M.MAV_FRAME_LOCAL_NED, 16, 0, 1, 0.0, 0.0, 0.0, NAN, 123456, -7, 3.25),
        MissionItem(2, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, 16, 0, 0, 0.0, 0.0, 0.0, 0.0, 1, -1, 10.0),
        MissionItem(3, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_JUMP, 0, 1, 1.0, 3.0, 0.0, 0.0, 0, 0, 0.0),
        MissionItem(4, M.MAV_FRAME_MISSION, 178, 0, 1, 1.0, 0.10000000149011612, -1.0, 0.0, 0, 0, NAN),
    ]
    write_plan(tmp_path / "f.plan", items, ORIGIN)
    write_wpl(tmp_path / "f.waypoints", items)
    assert_same(read_plan(tmp_path / "f.plan"), items)
    assert_same(read_wpl(tmp_path / "f.waypoints"), items)
    plan = json.loads((tmp_path / "f.plan").read_text())
    assert plan["mission"]["items"][3]["params"][0] == 2  # DO_JUMP to item 1 = its doJumpId 2
    assert plan["mission"]["items"][1]["params"][4:6] == [12.345605, -0.000705]  # metres
    wpl = (tmp_path / "f.waypoints").read_text().split("\n")
    assert wpl[1].split("\t")[2] == "0" and wpl[3].split("\t")[2] == "10"


def test_non_int_frames_read_back_as_int_frames(tmp_path):
    item = MissionItem(0, REL, 16, 1, 1, 0.0, 0.0, 0.0, NAN, 446000000, -635000000, -1.0)
    write_wpl(tmp_path / "x.waypoints", [item])
    assert_same(read_wpl(tmp_path / "x.waypoints"), [with_frame(item, REL_INT)])


coordinates = st.tuples(st.integers(-900_000_000, 900_000_000), st.integers(-1_800_000_000, 1_800_000_000))
params = st.one_of(st.just(NAN), st.floats(allow_nan=False, allow_infinity=False, width=32),
                   st.floats(allow_nan=False, allow_infinity=False))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(coordinates, params, params, params, params, params, st.booleans()),
                min_size=1, max_size=8))
def test_random_items_round_trip(tmp_path, rows):
    items = [MissionItem(i, REL_INT, 16, int(i == 0), int(ac), p1, p2, p3, p4, lat, lon, z)
             for i, ((lat, lon), p1, p2, p3, p4, z, ac) in enumerate(rows)]
    for write, read, name in ((lambda p, it: write_plan(p, it, ORIGIN), read_plan, "r.plan"),
                              (write_wpl, read_wpl, "r.waypoints")):
        path, again = tmp_path / name, tmp_path / ("2" + name)
        write(path, items)
        back = read(path)
        assert_same(back, items)
        write(again, back)
        assert path.read_bytes() == again.read_bytes()


@settings(max_examples=3000, deadline=None)
@given(coordinates)
def test_truncating_readers_get_our_degE7(latlon):
    """QGroundControl and MAVProxy truncate degrees * 1e7 to an integer."""
    from gcs_tools.mission_files import _format_xy
    for value in latlon:
        text = _format_xy(value, 7)
        assert int(float(text) * 1e7) == value          # MAVProxy: int(wp.x*1.0e7)
        assert int(float(text) * 10.0 ** 7) == value     # QGC: param5 * qPow(10.0, 7.0) -> int32
        assert round(float(text) * 1e7) == value        # rounding readers
        assert repr(float(text)) in (text, "0.0") or "e" in repr(float(text))


# -- pymavlink / MAVProxy --------------------------------------------------------
def mavproxy_item_int(wp):
    """MAVProxy's MissionItemProtocolModule.wp_to_mission_item_int (how ``wp load`` sends)."""
    if getattr(mavutil.mavlink.enums["MAV_CMD"][wp.command], "has_location", True):
        x, y = int(wp.x * 1.0e7), int(wp.y * 1.0e7)
    else:
        x, y = int(wp.x), int(wp.y)
    return M.MAVLink_mission_item_int_message(wp.target_system, wp.target_component, wp.seq, wp.frame, wp.command,
                                              wp.current, wp.autocontinue, wp.param1, wp.param2, wp.param3,
                                              wp.param4, x, y, wp.z, wp.mission_type)


def test_mavwploader_reads_our_wpl(tmp_path, helix):
    path = tmp_path / "helix.waypoints"
    write_wpl(path, helix)
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    assert loader.load(str(path)) == len(helix)
    loaded = [loader.wp(i) for i in range(loader.count())]
    assert all(w.get_type() == "MISSION_ITEM" for w in loaded)
    assert math.isnan(loaded[0].param4) and loaded[1].param2 == 1.0
    # legacy float items converted the way the autopilot converts MISSION_ITEM (rounding) ...
    assert_same([file_frame_to_int(MissionItem.from_message(w)) for w in loaded], helix)
    # ... and as MAVProxy uploads them, MISSION_ITEM_INT by truncation
    assert_same([file_frame_to_int(MissionItem.from_message(mavproxy_item_int(w))) for w in loaded], helix)


def test_we_read_mavwploader_files(tmp_path, helix):
    """MAVWPLoader.save writes %f (6 decimals): we read it, to its precision."""
    ours, theirs = tmp_path / "ours.waypoints", tmp_path / "theirs.waypoints"
    write_wpl(ours, helix)
    loader = mavwp.MAVWPLoader()
    loader.load(str(ours))
    loader.save(str(theirs))
    back = as_items(read_wpl(theirs))
    for got, want in zip(back, as_items(helix), strict=True):
        assert (got.seq, got.frame, got.command, got.current) == (want.seq, want.frame, want.command, want.current)
        assert abs(got.x - want.x) <= 5 and abs(got.y - want.y) <= 5 and got.z == pytest.approx(want.z, abs=1e-6)
        assert math.isnan(got.param4) == math.isnan(want.param4)


def wire(msg, src):
    return M.MAVLink(None).decode(bytearray(msg.pack(M.MAVLink(None, srcSystem=src[0], srcComponent=src[1]))))


def test_mavproxy_wp_load_uploads_exactly_our_mission(tmp_path, helix):
    """MAVProxy's ``wp load``: MAVWPLoader.load, MISSION_COUNT of every line, each
    request answered with wp_to_mission_item_int of that line; into the
    autopilot's MissionServer, over the wire (float32 params and z)."""
    path = tmp_path / "helix.waypoints"
    write_wpl(path, helix)
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    loader.load(str(path))
    out, uploads, gcs = [], [], (255, 190)
    server = MissionServer(lambda m: out.append(wire(m, (1, 1))), lambda: 0.0,
                           lambda items: (uploads.append(list(items)) or (M.MAV_MISSION_ACCEPTED, "")), 1, 1)
    server.handle(wire(M.MAVLink_mission_count_message(1, 1, loader.count(), 0), gcs))
    ack = None
    for _ in range(loader.count() + 2):
        msgs, out[:] = list(out), []
        acks = [m for m in msgs if m.get_type() == "MISSION_ACK"]
        if acks:
            ack = acks[-1]
            break
        (request,) = msgs
        server.handle(wire(mavproxy_item_int(loader.wp(request.seq)), gcs))
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    (stored,) = uploads
    f32 = lambda v: float(np.float32(v))  # noqa: E731
    want = [MissionItem(i.seq, REL if i.frame == REL_INT else i.frame, i.command, i.current, i.autocontinue,
                        f32(i.param1), f32(i.param2), f32(i.param3), f32(i.param4), i.x, i.y, f32(i.z))
            for i in as_items(helix)]
    assert_same(stored, want)  # MAVProxy keeps the file's frame 3 (the autopilot reads it as 6)
    assert all(check_item(item) is None for item in stored)


def test_ardupilot_style_wpl_with_home_row(tmp_path):
    path = tmp_path / "ap.waypoints"
    path.write_text("QGC WPL 110\r\n"
                    "0\t1\t0\t16\t0\t0\t0\t0\t44.600000\t-63.500000\t12.000000\t1\r\n"
                    "1\t0\t3\t16\t0.00000000\t0.00000000\t0.00000000\t0.00000000\t44.60010000\t-63.50010000"
                    "\t-5.000000\t1\r\n"
                    "2\t0\t3\t178\t1.0\t1.5\t-1.0\t0.0\t0.0\t0.0\t0.0\t1\r\n"
                    "# jump back to the first waypoint\r\n"
                    "3\t0\t3\t177\t1\t2\t0\t0\t0\t0\t0\t1\r\n", newline="")
    as_is = as_items(read_wpl(path))
    assert [i.command for i in as_is] == [16, 16, 178, 177] and as_is[0].z == 12.0
    items = as_items(read_wpl(path, home_row=True))
    assert [(i.seq, i.command, i.frame) for i in items] == [(0, 16, REL_INT), (1, 178, REL_INT),
                                                            (2, 177, REL_INT)]
    assert (items[0].x, items[0].y, items[0].z) == (446001000, -635001000, -5.0)
    assert items[2].param1 == 0.0  # DO_JUMP target renumbered with the rows


# -- a QGroundControl plan -------------------------------------------------------
QGC_PLAN = """{
    "fileType": "Plan",
    "geoFence": {
        "circles": [
            {
                "circle": {
                    "center": [47.39756763610029, 8.544649762407738],
                    "radius": 319.85
                },
                "inclusion": true,
                "version": 1
            }
        ],
        "polygons": [],
        "version": 2
    },
    "groundStation": "QGroundControl",
    "mission": {
        "cruiseSpeed": 15,
        "firmwareType": 12,
        "globalPlanAltitudeMode": 1,
        "hoverSpeed": 5,
        "items": [
            {
                "AMSLAltAboveTerrain": null,
                "Altitude": 50,
                "AltitudeMode": 1,
                "autoContinue": true,
                "command": 22,
                "doJumpId": 1,
                "frame": 3,
                "params": [15, 0, 0, null, 47.3985099, 8.5451002, 50],
                "type": "SimpleItem"
            },
            {
                "autoContinue": true,
                "command": 178,
                "doJumpId": 2,
                "frame": 2,
                "params": [1, 3.5, -1, 0, 0, 0, 0],
                "type": "SimpleItem"
            },
            {
                "AMSLAltAboveTerrain": null,
                "Altitude": 50,
                "AltitudeMode": 1,
                "autoContinue": true,
                "command": 16,
                "doJumpId": 3,
                "frame": 3,
                "params": [0, 0, 0, null, 47.3990622, 8.5459861, 50],
                "type": "SimpleItem"
            },
            {
                "AMSLAltAboveTerrain": 537.9,
                "Altitude": 537.9,
                "AltitudeMode": 2,
                "autoContinue": true,
                "command": 16,
                "doJumpId": 4,
                "frame": 0,
                "params": [0, 0, 0, null, -0.0000001, -179.9999999, 537.9],
                "type": "SimpleItem"
            },
            {
                "autoContinue": true,
                "command": 20,
                "doJumpId": 5,
                "frame": 2,
                "params": [0, 0, 0, 0, 0, 0, 0],
                "type": "SimpleItem"
            }
        ],
        "plannedHomePosition": [47.3977419, 8.545594, 487.989],
        "vehicleType": 2,
        "version": 2
    },
    "rallyPoints": {
        "points": [[47.39760401, 8.5509154, 50]],
        "version": 2
    },
    "version": 1
}
"""


def test_reads_a_qgroundcontrol_plan(tmp_path):
    path = tmp_path / "qgc.plan"
    path.write_text(QGC_PLAN)
    msgs = read_plan(path, target=(7, 3))
    assert [(m.target_system, m.target_component) for m in msgs] == [(7, 3)] * 5
    items = as_items(msgs)
    assert [(i.seq, i.command, i.frame, i.current) for i in items] == [
        (0, M.MAV_CMD_NAV_TAKEOFF, REL_INT, 1), (1, 178, M.MAV_FRAME_MISSION, 0), (2, 16, REL_INT, 0),
        (3, 16, M.MAV_FRAME_GLOBAL_INT, 0), (4, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_FRAME_MISSION, 0)]
    takeoff, speed, wp, wp_abs, _ = items
    assert (takeoff.x, takeoff.y, takeoff.z, takeoff.param1) == (473985099, 85451002, 50.0, 15.0)
    assert math.isnan(takeoff.param4) and math.isnan(wp.param4)
    assert (speed.param1, speed.param2, speed.param3) == (1.0, 3.5, -1.0)
    assert (wp.x, wp.y) == (473990622, 85459861)
    assert (wp_abs.x, wp_abs.y, wp_abs.z) == (-1, -1799999999, 537.9)
    assert all(i.autocontinue == 1 for i in items)
    assert read_plan_home(path) == Origin(47.3977419, 8.545594, 487.989)
    # kept as items; each is one the autopilot flies (a takeoff 50 m *above*
    # the surface is refused when the whole mission is judged)
    assert all(check_item(item) is None for item in items)
    # and ours says the same as QGC's
    write_plan(tmp_path / "ours.plan", msgs, read_plan_home(path))
    assert_same(read_plan(tmp_path / "ours.plan"), items)


# -- malformed files ---------------------------------------------------------------
GOOD_LINE = "0\t1\t3\t16\t0\t0\t0\tnan\t44.6\t-63.5\t-2\t1"


@pytest.mark.parametrize("text, match", [
    ("", r"line 1: header '' is not 'QGC WPL 110'"),
    ("QGC WPL 100\n" + GOOD_LINE + "\n", r"line 1: header 'QGC WPL 100'"),
    ("{\"fileType\": \"Plan\"}\n", r"line 1: header"),
    ("QGC WPL 110\n" + GOOD_LINE + "\n1\t0\t3\t16\t0\t0\t0\t0\t44.6\t-63.5\t-2\n",
     r"line 3: 11 columns, expected 12"),
    ("QGC WPL 110\n" + GOOD_LINE + "\t7\n", r"line 2: 13 columns"),
    ("QGC WPL 110\n0\t1\t3\t16\tzero\t0\t0\t0\t44.6\t-63.5\t-2\t1\n", r"line 2: param1 'zero' is not a number"),
    ("QGC WPL 110\n0\t1\t3\twp\t0\t0\t0\t0\t44.6\t-63.5\t-2\t1\n", r"line 2: command 'wp' is not an integer"),
    ("QGC WPL 110\n0\t1\t3\t16\t0\t0\t0\t0\tnan\t-63.5\t-2\t1\n", r"line 2: latitude nan is not finite"),
    ("QGC WPL 110\n0\t1\t3\t16\t0\t0\t0\t0\t44.6\tinf\t-2\t1\n", r"line 2: longitude inf is not finite"),
    ("QGC WPL 110\n0\t1\t3\t16\t0\t0\t0\t0\t44.6\t-63.5x\t-2\t1\n", r"line 2: longitude '-63.5x' is not a number"),
    ("QGC WPL 110\n0\t1\t3\t16\t0\t0\t0\t0\t91\t-63.5\t-2\t1\n", r"line 2: latitude 91 out of range"),
    ("QGC WPL 110\n0\t1\t3\t16\t0\t0\t0\t0\t44.6\t-63.5\tdeep\t1\n", r"line 2: z 'deep' is not a number"),
    ("QGC WPL 110\n\n# c\n" + GOOD_LINE + "\n2" + GOOD_LINE[1:] + "\n", r"line 5: seq 2, expected 1"),
    ("QGC WPL 110\n0\t2\t3\t16\t0\t0\t0\t0\t44.6\t-63.5\t-2\t1\n", r"line 2: current 2 out of range"),
    ("QGC WPL 110\n0\t1\t3\t177\t5\t0\t0\t0\t0\t0\t0\t1\n", r"item 0: DO_JUMP target 5.0 is not an item"),
])
def test_malformed_wpl(tmp_path, text, match):
    path = tmp_path / "bad.waypoints"
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as info:
        read_wpl(path)
    assert str(path) in str(info.value)


def test_wpl_tolerates_crlf_comments_and_spaces(tmp_path):
    path = tmp_path / "ok.waypoints"
    path.write_bytes(("\ufeffQGC WPL 110\r\n# made by hand\r\n\r\n" + GOOD_LINE.replace("\t", "  ") + "\r\n")
                     .encode("utf-8"))
    (item,) = as_items(read_wpl(path))
    assert (item.x, item.y, item.z, item.frame) == (446000000, -635000000, -2.0, REL_INT) and math.isnan(item.param4)


def plan_with(**changes):
    plan = json.loads(QGC_PLAN)
    for dotted, value in changes.items():
        *parents, key = dotted.split("__")
        obj = plan
        for p in parents:
            obj = obj[int(p)] if p.isdigit() else obj[p]
        if value is KeyError:
            del obj[int(key) if key.isdigit() else key]
        else:
            obj[int(key) if key.isdigit() else key] = value
    return json.dumps(plan)


@pytest.mark.parametrize("text, match", [
    ("QGC WPL 110\n", r"not valid JSON: .* line 1 column 1"),
    ("[1, 2]", r"top level is not a JSON object"),
    (plan_with(fileType="Mission"), r"fileType is 'Mission', not 'Plan'"),
    (plan_with(fileType=KeyError), r"the file lacks key\(s\) 'fileType'"),
    (plan_with(version=2), r"plan version 2 not supported"),
    (plan_with(mission=KeyError), r"lacks key\(s\) 'mission'"),
    (plan_with(mission__items=KeyError), r"'mission' lacks key\(s\) 'items'"),
    (plan_with(mission__plannedHomePosition=KeyError, mission__firmwareType=KeyError),
     r"'mission' lacks key\(s\) 'firmwareType', 'plannedHomePosition'"),
    (plan_with(mission__version=1), r"mission version 1 not supported"),
    (plan_with(mission__items={}), r"mission.items is not a list"),
    (plan_with(mission__items__2__params=[0, 0, 0, None, 47.3]), r"mission.items\[2\]: params must be a list of 7"),
    (plan_with(mission__items__2__params__4=None), r"mission.items\[2\]: latitude \(params\[4\]\) is not a finite"),
    (plan_with(mission__items__2__params__5="8.5"), r"mission.items\[2\]: longitude \(params\[5\]\) is not a fin"),
    (plan_with(mission__items__3__params__1="0"), r"mission.items\[3\]: params\[1\] is not a number or null"),
    (plan_with(mission__items__1__command=KeyError), r"mission.items\[1\] lacks key\(s\) 'command'"),
    (plan_with(mission__items__1__autoContinue=1), r"mission.items\[1\]: autoContinue is not true/false"),
    (plan_with(mission__items__1__frame=2.5), r"mission.items\[1\]: frame is not an integer"),
    (plan_with(mission__items__4__type="ComplexItem"),
     r"mission.items\[4\] \(seq 4, ComplexItem None\): complexItemType None is not supported"),
    (plan_with(mission__items__4__type="Waypoint"), r"mission.items\[4\] \(seq 4\): item type 'Waypoint' not supported"),
    (plan_with(mission__items__0__params__4=95.0), r"mission.items\[0\]: latitude 95.0 out of range"),
    (plan_with(mission__items__4__command=177, mission__items__4__params__0=9),
     r"mission.items\[4\]: DO_JUMP target doJumpId 9.0 is not in the plan"),
    (plan_with(mission__items__1__doJumpId=1), r"mission.items\[1\]: doJumpId 1 repeats mission.items\[0\]"),
])
def test_malformed_plan(tmp_path, text, match):
    path = tmp_path / "bad.plan"
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as info:
        read_plan(path)
    assert str(path) in str(info.value)


def test_plan_nan_token_and_infinite_lat(tmp_path):
    path = tmp_path / "nan.plan"
    path.write_text(QGC_PLAN.replace("[0, 0, 0, null, 47.3990622", "[NaN, 0, 0, NaN, 47.3990622"))
    assert math.isnan(as_items(read_plan(path))[2].param1)
    path.write_text(QGC_PLAN.replace("47.3990622", "Infinity"))
    with pytest.raises(ValueError, match=r"mission.items\[2\]: latitude Infinity is not finite"):
        read_plan(path)


def test_plan_home_errors(tmp_path):
    path = tmp_path / "home.plan"
    path.write_text(plan_with(mission__plannedHomePosition=[47.0, 8.0]))
    with pytest.raises(ValueError, match=r"plannedHomePosition must be \[latitude, longitude, altitude\]"):
        read_plan_home(path)
    path.write_text(plan_with(mission__plannedHomePosition=[47.0, None, 1.0]))
    with pytest.raises(ValueError, match=r"plannedHomePosition .* is not finite"):
        read_plan_home(path)


def test_writers_refuse_what_files_cannot_hold(tmp_path):
    wp0 = waypoint_item(0, 446000000, -635000000, -1.0)
    with pytest.raises(ValueError, match=r"item 1 has seq 5"):
        write_wpl(tmp_path / "a.waypoints", [wp0, waypoint_item(5, 446000000, -635000000, -1.0)])
    fence = MissionItem(0, REL_INT, 5003, 0, 1, 4.0, 0, 0, 0, 446000000, -635000000, 0.0,
                        M.MAV_MISSION_TYPE_FENCE)
    with pytest.raises(ValueError, match=r"item 0 has mission_type 1, not MISSION"):
        write_plan(tmp_path / "a.plan", [fence], ORIGIN)
    infinite = MissionItem(0, REL_INT, 16, 1, 1, 0.0, math.inf, 0.0, 0.0, 446000000, -635000000, -1.0)
    with pytest.raises(ValueError, match=r"item 0: param2 is infinite"):
        write_plan(tmp_path / "a.plan", [infinite], ORIGIN)
    write_wpl(tmp_path / "inf.waypoints", [infinite])  # WPL can: 'inf'
    assert_same(read_wpl(tmp_path / "inf.waypoints"), [infinite])
    with pytest.raises(ValueError, match=r"home .* is not finite"):
        write_plan(tmp_path / "a.plan", [wp0], Origin(math.nan, 0.0, 0.0))
    jump = MissionItem(0, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_JUMP, 1, 1, 3.0, 1.0, 0.0, 0.0, 0, 0, 0.0)
    for write in (write_wpl, lambda p, it: write_plan(p, it, ORIGIN)):
        with pytest.raises(ValueError, match=r"item 0: DO_JUMP target 3.0 is not an item"):
            write(tmp_path / "j.x", [jump])


def test_empty_mission_round_trips(tmp_path):
    write_wpl(tmp_path / "e.waypoints", [])
    assert read_wpl(tmp_path / "e.waypoints") == []
    assert (tmp_path / "e.waypoints").read_text() == "QGC WPL 110\n"
    write_plan(tmp_path / "e.plan", [], ORIGIN)
    assert read_plan(tmp_path / "e.plan") == []
