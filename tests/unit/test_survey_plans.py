"""QGroundControl Survey complex items: expanded from the Items QGC stores,
computed by QGC's rules without them, refused when they cannot be flown;
and `uuv-gcs mission survey`, which writes them."""
import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest

from gcs_tools.__main__ import main
from gcs_tools.mission_files import read_plan, read_wpl
from gcs_tools.survey import SurveySpec, distance_outside, survey_transects
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink as M

FIXTURE = Path(__file__).parent / "data" / "qgc_survey.plan"
WP, CAM = M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_DO_SET_CAM_TRIGG_DIST


def _plan():
    return json.loads(FIXTURE.read_text())


def _write(tmp_path, plan, name="s.plan"):
    path = tmp_path / name
    path.write_text(json.dumps(plan))
    return path


def _survey(plan):
    return plan["mission"]["items"][1]


def _local(items, polygon):
    plane = Origin(polygon[0][0], polygon[0][1], 0.0)
    return np.array([plane.to_local(it.x * 1e-7, it.y * 1e-7, 0.0)[:2] for it in items])


def _legs(waypoints_ne, heading_deg):
    """Cross-track offsets and headings of the legs that run along the transect direction."""
    u = np.array([math.cos(math.radians(heading_deg)), math.sin(math.radians(heading_deg))])  # (n, e)
    normal = np.array([-u[1], u[0]])
    legs = []
    for a, b in zip(waypoints_ne, waypoints_ne[1:]):
        d = b - a
        if np.linalg.norm(d) > 20.0 and abs(np.dot(d, u)) / np.linalg.norm(d) > 0.999:
            legs.append((float(np.dot(a, normal)), math.degrees(math.atan2(d[1], d[0])) % 360.0))
    return legs


def test_qgc_survey_with_items_expands_to_its_items(tmp_path):
    plan = _plan()
    survey = _survey(plan)
    stored = survey["TransectStyleComplexItem"]["Items"]
    items = read_plan(FIXTURE)
    assert len(items) == 1 + len(stored) == 48
    assert [it.seq for it in items] == list(range(48))
    assert [it.command for it in items[1:]] == [e["command"] for e in stored]
    # camera triggers are kept as items: start at the first point and at each entry, stop at the end
    cams = [it for it in items if it.command == CAM]
    assert len(cams) == 11 and [c.param1 for c in cams[:2]] == [8.0, 8.0] and cams[-1].param1 == 0.0
    waypoints = [it for it in items[1:] if it.command == WP]
    # the SimpleItem convention: frame 3 -> GLOBAL_RELATIVE_ALT_INT, z as written (-4: 4 m deep)
    assert {it.frame for it in waypoints} == {M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT} and {it.z for it in waypoints} == {-4.0}
    assert (items[1].x, items[1].y) == (round(stored[0]["params"][4] * 1e7), round(stored[0]["params"][5] * 1e7))

    polygon = survey["polygon"]
    ne = _local(waypoints, polygon)
    legs = _legs(ne, 75.0)
    assert len(legs) == 9  # nine transects, flown back and forth
    offsets = sorted(o for o, _ in legs)
    assert np.allclose(np.diff(offsets), 12.0, rtol=0.01)
    assert [round(h) for _, h in legs] == [255, 75] * 4 + [255]
    # entry/exit points on the polygon's boundary, turnarounds 5 m outside it
    inside = [distance_outside(polygon, it.x * 1e-7, it.y * 1e-7) for it in waypoints]
    on_hull = [d for i, d in enumerate(inside) if i % 4 in (1, 2)]
    assert max(on_hull) < 0.05
    turn = [np.linalg.norm(ne[i] - ne[i + 1 if i % 4 == 0 else i - 1]) for i in range(len(ne)) if i % 4 in (0, 3)]
    assert np.allclose(turn, 5.0, atol=0.02) and sum(d > 4.0 for i, d in enumerate(inside) if i % 4 in (0, 3)) >= 16


def test_survey_without_items_is_computed_as_qgc_stored_it(tmp_path):
    plan = _plan()
    del _survey(plan)["TransectStyleComplexItem"]["Items"]
    computed = read_plan(_write(tmp_path, plan))
    stored = read_plan(FIXTURE)
    assert [it.command for it in computed] == [it.command for it in stored]
    assert max(abs(a.x - b.x) + abs(a.y - b.y) for a, b in zip(computed, stored)) <= 2  # degE7
    assert [(a.frame, a.z, a.param1) for a in computed] == [(b.frame, b.z, b.param1) for b in stored]


def test_computed_survey_geometry():
    """A square 60 m x 60 m, heading 0, 10 m apart: transects north-south."""
    origin = Origin(44.6, -63.5, 0.0)
    square = tuple(origin.to_global(n, e, 0.0)[:2] for n, e in [(0.3, 0.7), (0.3, 60.7), (60.3, 60.7), (60.3, 0.7)])
    transects = survey_transects(SurveySpec(polygon=square, angle=0.0, spacing=10.0))
    east = [t.points[0][1] for t in transects]
    assert len(transects) == 6 and np.allclose(np.diff(east), 10.0, rtol=0.01)
    headings = [math.degrees(math.atan2(t.points[1][1] - t.points[0][1], t.points[1][0] - t.points[0][0])) % 360
                for t in transects]
    assert np.allclose(headings, [0, 180, 0, 180, 0, 180], atol=0.01)
    assert all(abs(abs(t.points[1][0] - t.points[0][0]) - 60.0) < 0.01 for t in transects)


def test_items_that_contradict_the_polygon_are_refused(tmp_path):
    plan = _plan()
    stored = _survey(plan)["TransectStyleComplexItem"]["Items"]
    stored[4]["params"][4] += 0.01  # about 1.1 km north
    with pytest.raises(ValueError, match=r"mission.items\[1\] \(seq 1, ComplexItem 'survey'\): Items\[4\]: "
                                         r"waypoint .* m outside the polygon"):
        read_plan(_write(tmp_path, plan))
    plan = _plan()
    _survey(plan)["TransectStyleComplexItem"]["Items"][0]["params"][6] = 30
    with pytest.raises(ValueError, match=r"Items\[0\]: waypoint altitude 30 m, but DistanceToSurface is -4 m"):
        read_plan(_write(tmp_path, plan))


STRUCTURE_SCAN = {
    "Altitude": 50, "CameraCalc": {"AdjustedFootprintFrontal": 25, "AdjustedFootprintSide": 25,
                                   "CameraName": "Manual (no camera specs)", "DistanceToSurface": 10,
                                   "DistanceToSurfaceRelative": True, "version": 1},
    "Layers": 1, "StructureHeight": 25, "altitudeRelative": True, "complexItemType": "StructureScan",
    "polygon": [[-37.7531843, 144.9887937], [-37.7531843, 144.9898], [-37.7540836, 144.9898]],
    "type": "ComplexItem", "version": 2}


@pytest.mark.parametrize("change, match", [
    (lambda s: STRUCTURE_SCAN, r"mission.items\[1\] \(seq 1, ComplexItem 'StructureScan'\): Structure Scan is not "
                               r"supported"),
    (lambda s: {**s, "complexItemType": "spiral"}, r"\(seq 1, ComplexItem 'spiral'\): complexItemType 'spiral' is "
                                                   r"not supported"),
    (lambda s: {**s, "polygon": s["polygon"][:2]}, r"\(seq 1, ComplexItem 'survey'\): polygon has 2 vertices, a "
                                                   r"survey needs at least 3"),
    (lambda s: {**s, "polygon": [s["polygon"][0], s["polygon"][2], s["polygon"][1], s["polygon"][3]]},
     r"'survey'\): polygon edges 0-1 and 2-3 cross"),
    (lambda s: {**s, "polygon": [s["polygon"][0], "x", s["polygon"][2]]}, r"polygon vertex 1 is not \[latitude, "
                                                                          r"longitude\]"),
    (lambda s: {**s, "polygon": [s["polygon"][0], s["polygon"][0], s["polygon"][2]]},
     r"polygon vertices 0 and 1 are the same point"),
    (lambda s: {**s, "polygon": [[95.0, 8.5], [47.4, 8.55], [47.39, 8.55]]}, r"polygon vertex 0 \(95.0, 8.5\) is not "
                                                                            r"a latitude, longitude"),
])
def test_complex_items_that_cannot_be_expanded_are_refused(tmp_path, change, match):
    plan = _plan()
    plan["mission"]["items"][1] = change(copy.deepcopy(_survey(plan)))
    with pytest.raises(ValueError, match=match):
        read_plan(_write(tmp_path, plan))


def test_computing_needs_a_computable_altitude_mode(tmp_path):
    plan = _plan()
    inner = _survey(plan)["TransectStyleComplexItem"]
    del inner["Items"]
    inner["CameraCalc"]["DistanceMode"] = 3
    with pytest.raises(ValueError, match=r"'survey'\): CameraCalc.DistanceMode 3 \(calculated above terrain\) cannot"):
        read_plan(_write(tmp_path, plan))


def test_corridor_scan_uses_its_items_and_needs_them(tmp_path):
    plan = _plan()
    survey = _survey(plan)
    corridor = {"CorridorWidth": 200, "EntryPoint": 0, "TransectStyleComplexItem": survey["TransectStyleComplexItem"],
                "complexItemType": "CorridorScan", "polyline": [survey["polygon"][0], survey["polygon"][2]],
                "type": "ComplexItem", "version": 2}
    plan["mission"]["items"][1] = corridor
    assert len(read_plan(_write(tmp_path, plan))) == 48
    del corridor["TransectStyleComplexItem"]["Items"]
    with pytest.raises(ValueError, match=r"\(seq 1, ComplexItem 'CorridorScan'\): a CorridorScan without its "
                                         r"generated Items"):
        read_plan(_write(tmp_path, plan))


def test_mission_survey_writes_a_plan_that_reads_back_to_its_legs(tmp_path, capsys):
    base = tmp_path / "box"
    assert main(["mission", "survey", "--polygon", "0,0 0,50; 42,50 42,0", "--spacing", "6", "--depth", "3",
                 "--heading", "90", "--speed", "0.8", "--save", str(base), "--waypoints"]) == 0
    assert "7 transects" in capsys.readouterr().out
    items = read_plan(base.with_suffix(".plan"))
    assert [(it.command, it.param1, it.param2) for it in items[:1]] == [(M.MAV_CMD_DO_CHANGE_SPEED, 1.0, 0.8)]
    waypoints = items[1:]
    assert len(waypoints) == 14 and {it.command for it in waypoints} == {WP}
    assert {(it.frame, it.z) for it in waypoints} == {(M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, -3.0)}
    origin = Origin.load()
    ne = np.array([origin.to_local(it.x * 1e-7, it.y * 1e-7, origin.altitude)[:2] for it in waypoints])
    legs = _legs(ne, 90.0)
    assert len(legs) == 7 and [round(h) for _, h in legs] == [270, 90] * 3 + [270]  # QGC starts at the north-east
    assert np.allclose(np.diff(sorted(-o for o, _ in legs)), 6.0, rtol=0.01)
    assert np.allclose(ne[:, 1].min(), 0.0, atol=0.02) and np.allclose(ne[:, 1].max(), 50.0, atol=0.02)
    assert ne[:, 0].min() > 0 and ne[:, 0].max() < 42
    plan = json.loads(base.with_suffix(".plan").read_text())
    survey = plan["mission"]["items"][1]
    assert survey["complexItemType"] == "survey" and survey["angle"] == 90.0 and len(survey["polygon"]) == 4
    calc = survey["TransectStyleComplexItem"]["CameraCalc"]
    assert (calc["AdjustedFootprintSide"], calc["DistanceToSurface"], calc["DistanceMode"]) == (6.0, -3.0, 1)
    # the WPL file holds the same items; without Items the .plan computes to the same waypoints
    assert [(m.command, m.x, m.y, m.z) for m in read_wpl(base.with_suffix(".waypoints"))] == \
        [(m.command, m.x, m.y, m.z) for m in items]
    del survey["TransectStyleComplexItem"]["Items"]
    again = read_plan(_write(tmp_path, plan, "again.plan"))
    assert [(m.command, m.x, m.y, m.z) for m in again] == [(m.command, m.x, m.y, m.z) for m in items]


def test_mission_survey_refuses_bad_arguments(capsys):
    with pytest.raises(SystemExit):
        main(["mission", "survey", "--polygon", "0,0 0,50", "--spacing", "6", "--depth", "3", "--save", "x"])
    assert "3 or more vertices" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="--spacing must be > 0"):
        main(["mission", "survey", "--polygon", "0,0 0,50 40,50", "--spacing", "0", "--depth", "3", "--save", "x"])
