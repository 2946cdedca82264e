"""The geofence's geometry (autopilot.geofence): zones read from fence items,
inside/outside as PX4 decides it, the maximum depth, a trajectory's first
breach, and the refusals of bad fences with their MAV_MISSION results."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.geofence import Fence, FenceError, check_fence_item, read_fence, trajectory_breach
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink as M
from uuv_core.mavlink.mission import FENCE, MissionItem

ORIGIN = Origin(44.60, -63.50, 0.0)
INC, EXC = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CINC, CEXC = M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION


def item(seq, command, param1, north, east, frame=M.MAV_FRAME_GLOBAL_INT):
    if frame == M.MAV_FRAME_LOCAL_NED:
        x, y = int(round(north * 1e4)), int(round(east * 1e4))
    else:
        lat, lon, _ = ORIGIN.to_global_int(north, east, 0.0)
        x, y = lat, lon
    return MissionItem(seq, frame, command, 0, 1, float(param1), 0.0, 0.0, 0.0, x, y, 0.0, FENCE)


def polygon(vertices, command=INC, start=0, frame=M.MAV_FRAME_GLOBAL_INT):
    return [item(start + k, command, len(vertices), n, e, frame) for k, (n, e) in enumerate(vertices)]


SQUARE = [(-10.0, -10.0), (-10.0, 10.0), (10.0, 10.0), (10.0, -10.0)]


def test_an_inclusion_polygon_in_a_global_frame_holds_its_inside():
    fence = read_fence(polygon(SQUARE), ORIGIN)
    assert fence.breach(0.0, 0.0, 5.0) == M.FENCE_BREACH_NONE
    assert fence.breach(9.9, -9.9, 5.0) == M.FENCE_BREACH_NONE
    assert fence.breach(10.2, 0.0, 5.0) == M.FENCE_BREACH_BOUNDARY
    assert fence.breach(0.0, -30.0, 5.0) == M.FENCE_BREACH_BOUNDARY


def test_a_concave_polygon_and_local_frame_vertices():
    ell = [(0, 0), (0, 20), (10, 20), (10, 10), (20, 10), (20, 0)]  # an L: the corner (15, 15) is out
    fence = read_fence(polygon(ell, frame=M.MAV_FRAME_LOCAL_NED), ORIGIN)
    assert fence.breach(5.0, 15.0, 0.0) == M.FENCE_BREACH_NONE
    assert fence.breach(15.0, 5.0, 0.0) == M.FENCE_BREACH_NONE
    assert fence.breach(15.0, 15.0, 0.0) == M.FENCE_BREACH_BOUNDARY


def test_exclusions_inside_inclusions_and_circles_as_px4_combines_them():
    items = polygon(SQUARE) + polygon([(-2, -2), (-2, 2), (2, 2), (2, -2)], EXC, start=4)
    items += [item(8, CINC, 5.0, 40.0, 0.0), item(9, CEXC, 1.0, 40.0, 0.0)]
    fence = read_fence(items, ORIGIN)
    assert fence.breach(5.0, 5.0, 0.0) == M.FENCE_BREACH_NONE      # in the square
    assert fence.breach(0.0, 0.0, 0.0) == M.FENCE_BREACH_BOUNDARY  # in the hole
    assert fence.breach(43.0, 0.0, 0.0) == M.FENCE_BREACH_NONE     # in the second inclusion, the circle
    assert fence.breach(40.3, 0.0, 0.0) == M.FENCE_BREACH_BOUNDARY  # in the circle's hole
    assert fence.breach(25.0, 0.0, 0.0) == M.FENCE_BREACH_BOUNDARY  # between them
    # exclusions only: everywhere but them
    only = read_fence([item(0, CEXC, 3.0, 0.0, 0.0)], ORIGIN)
    assert only.breach(100.0, 100.0, 0.0) == M.FENCE_BREACH_NONE
    assert only.breach(1.0, 1.0, 0.0) == M.FENCE_BREACH_BOUNDARY


def test_max_depth_is_minalt_and_off_at_zero():
    fence = Fence()
    assert fence.breach(0.0, 0.0, 50.0, 0.0) == M.FENCE_BREACH_NONE
    assert fence.breach(0.0, 0.0, 10.1, 10.0) == M.FENCE_BREACH_MINALT
    assert fence.breach(0.0, 0.0, 9.9, 10.0) == M.FENCE_BREACH_NONE
    assert fence.breach(math.nan, 0.0, 0.0, 0.0) == M.FENCE_BREACH_BOUNDARY


@pytest.mark.parametrize("items, result, words", [
    (polygon(SQUARE[:2]), M.MAV_MISSION_INVALID_PARAM1, "vertex count 2 not 3"),
    (polygon(SQUARE)[:3], M.MAV_MISSION_INVALID_PARAM1, "not 4 vertices"),
    (polygon(SQUARE)[:2] + polygon(SQUARE[:3], start=2), M.MAV_MISSION_INVALID_PARAM1, "not 4 vertices"),
    ([item(0, CINC, 0.0, 0, 0)], M.MAV_MISSION_INVALID_PARAM1, "radius 0 m not > 0"),
    ([item(0, CINC, -5.0, 0, 0)], M.MAV_MISSION_INVALID_PARAM1, "radius -5 m"),
    ([item(0, CINC, math.nan, 0, 0)], M.MAV_MISSION_INVALID_PARAM1, "radius nan m"),
    ([item(0, INC, math.inf, 0, 0)], M.MAV_MISSION_INVALID_PARAM1, "vertex count inf"),
    ([item(0, M.MAV_CMD_NAV_WAYPOINT, 0.0, 0, 0)], M.MAV_MISSION_UNSUPPORTED, "not a fence item"),
    ([MissionItem(0, M.MAV_FRAME_GLOBAL_INT, CINC, 0, 1, 5.0, 0, 0, 0, 950_000_000, 0, 0.0, FENCE)],
     M.MAV_MISSION_INVALID_PARAM5_X, "latitude"),
    ([MissionItem(0, M.MAV_FRAME_MISSION, CINC, 0, 1, 5.0, 0, 0, 0, 0, 0, 0.0, FENCE)],
     M.MAV_MISSION_UNSUPPORTED_FRAME, "frame"),
])
def test_bad_fences_are_refused_with_a_result_and_a_reason(items, result, words):
    with pytest.raises(FenceError) as info:
        read_fence(items, ORIGIN)
    assert info.value.result == result
    assert words in str(info.value)
    assert len(str(info.value)) <= 50  # one STATUSTEXT


def test_check_fence_item_passes_good_items():
    assert check_fence_item(item(0, INC, 4, 1.0, 1.0)) is None
    assert check_fence_item(item(0, CEXC, 2.5, 1.0, 1.0, M.MAV_FRAME_LOCAL_NED)) is None


class Line:
    """A straight reference from (0, 0, 0) to (40, 0, 20) over 40 s."""

    duration = 40.0

    def sample(self, t):
        class Ref:
            p = np.array([t, 0.0, t / 2, 0.0])
        return Ref()


def test_a_trajectory_first_breach_time_and_place():
    fence = read_fence(polygon([(-5, -5), (-5, 5), (20, 5), (20, -5)]), ORIGIN)
    t, p = trajectory_breach(fence, Line(), 0.0)
    assert 20.0 <= t <= 20.2 and p[0] == pytest.approx(t)
    t, p = trajectory_breach(Fence(), Line(), 5.0)  # max depth 5 m: at 10 s
    assert 10.0 <= t <= 10.2
    assert trajectory_breach(Fence(), Line(), 0.0) is None
    assert trajectory_breach(read_fence(polygon([(-5, -5), (-5, 5), (50, 5), (50, -5)]), ORIGIN),
                             Line(), 30.0) is None
