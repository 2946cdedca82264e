"""Mission items -> steps -> the mission's reference (autopilot/mission_items.py,
autopilot/path_corners.py, autopilot/mission_trajectory.py): what each
command does, corners within the acceptance radius, the leg from the vehicle,
gates, and DO_JUMP's count."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.guidance import WaypointTrajectory
from autopilot.mission_items import mission_steps
from autopilot.mission_trajectory import ACCELERATION, ARC_YAW_RATE, TURN_RATE, Pointing, Turn, build_mission
from autopilot.path_corners import RADIUS_SHARE, round_corners
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink as M
from uuv_core.mavlink.mission import MissionItem

ORIGIN = Origin(44.6, -63.5, 0.0)
LOCAL, MISSION = M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_MISSION
SPEEDS = (1.0, 0.5, 0.5)
LAWNMOWER = [(10, 0, 5), (30, 0, 5), (30, 5, 5), (10, 5, 5), (10, 10, 5), (30, 10, 5)]


def at(seq, command, n=0.0, e=0.0, d=0.0, p1=0.0, p2=0.0, p3=0.0, p4=math.nan, frame=LOCAL):
    return MissionItem(seq, frame, command, 0, 1, p1, p2, p3, p4, round(n * 1e4), round(e * 1e4), d)


def do(seq, command, p1=0.0, p2=0.0, p3=0.0, p4=0.0):
    return MissionItem(seq, MISSION, command, 0, 1, p1, p2, p3, p4, 0, 0, 0.0)


def steps_of(items, radius=1.0):
    return mission_steps(items, ORIGIN, SPEEDS, radius)


def test_do_jump_flies_its_block_repeat_plus_one_times_and_nested_jumps_restart():
    items = [at(0, 16, 0, 0, 2), at(1, 16, 5, 0, 2), at(2, 16, 5, 5, 2), do(3, M.MAV_CMD_DO_JUMP, 1, 1),
             at(4, 16, 0, 5, 2), do(5, M.MAV_CMD_DO_JUMP, 0, 2)]
    seqs = [s.seq for s in steps_of(items).steps]
    inner = [1, 2, 1, 2]  # the inner jump taken once: its block twice
    assert seqs == ([0] + inner + [4]) * 3  # the outer jump taken twice, the inner count afresh each time


@pytest.mark.parametrize("item, message", [
    (do(1, M.MAV_CMD_DO_JUMP, 7, 1), "target 7 is not a mission item"),
    (do(1, M.MAV_CMD_DO_JUMP, 0, -1), "repeat count -1"),
    (do(1, M.MAV_CMD_NAV_DELAY, -1), "time of day"),
    (do(1, M.MAV_CMD_DO_SET_ROI, 2), "DO_SET_ROI mode 2"),
])
def test_impossible_commands_are_refused_naming_the_item(item, message):
    with pytest.raises(ValueError, match=f"mission item 1: .*{message}"):
        steps_of([at(0, 16, 0, 0, 2), item])


def test_each_navigation_command_becomes_its_step():
    items = [at(0, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 3),
             at(1, 16, 5, 0, 3, p1=4.0, p2=0.5),  # hold 4 s, radius 0.5 m
             do(2, M.MAV_CMD_DO_SET_CAM_TRIGG_DIST, 10, 0, 1),  # no camera: skipped
             do(3, M.MAV_CMD_CONDITION_DELAY, 2.0),
             do(4, M.MAV_CMD_NAV_DELAY, 3.0),
             at(5, M.MAV_CMD_NAV_LOITER_TIME, 5, 5, 3, p1=6.0),
             at(6, M.MAV_CMD_DO_SET_ROI_LOCATION, 20, 20, 0),
             at(7, 16, 0, 5, 3),
             do(8, M.MAV_CMD_DO_SET_ROI_NONE),
             do(9, M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.4, -1),
             at(10, 16, 0, 0, 3),
             do(11, M.MAV_CMD_NAV_RETURN_TO_LAUNCH),
             at(12, 16, 9, 9, 3)]  # after the return: never flown
    got = steps_of(items)
    assert got.skipped == (2,)
    kinds = [(s.seq, s.kind, s.hold) for s in got.steps]
    assert kinds == [(0, "depth", 0.0), (1, "waypoint", 4.0), (3, "hold", 2.0), (4, "hold", 3.0),
                     (5, "waypoint", 6.0), (7, "waypoint", 0.0), (10, "waypoint", 0.0), (11, "return", 0.0)]
    by_seq = {s.seq: s for s in got.steps}
    assert by_seq[1].radius == 0.5 and by_seq[5].radius == 1.0  # param2, else MIS_ACC_RAD
    assert np.allclose(by_seq[7].roi, [20, 20, 0]) and by_seq[10].roi is None
    assert by_seq[10].speed[0] == 0.4 and by_seq[7].speed[0] == 1.0
    assert by_seq[0].p[2] == 3.0


def test_loiter_unlimited_and_land_end_the_mission():
    unlimited = steps_of([at(0, 16, 0, 0, 2), at(1, M.MAV_CMD_NAV_LOITER_UNLIM, 5, 0, 2), at(2, 16, 9, 0, 2)])
    assert [s.seq for s in unlimited.steps] == [0, 1] and math.isinf(unlimited.steps[-1].hold)
    assert build_mission(unlimited, [0, 0, 2, 0]).end == "loiter"
    land = steps_of([at(0, 16, 0, 0, 2), at(1, M.MAV_CMD_NAV_LAND, 5, 0, 0), at(2, 16, 9, 0, 2)])
    mission = build_mission(land, [0, 0, 2, 0])
    assert [s.seq for s in land.steps] == [0, 1] and mission.end == "hold"
    assert mission.sample(mission.duration).p[:3] == pytest.approx([5, 0, 0], abs=1e-6)  # surfaced there


def test_corners_are_arcs_within_the_acceptance_radius_and_legs_stay_straight():
    P = np.array(LAWNMOWER, dtype=float)
    rounded = round_corners(P, 1.0)
    assert np.all(rounded.corner_offset[1:-1] <= RADIUS_SHARE * 1.0 + 1e-9)
    assert np.all(rounded.corner_offset[1:-1] > 0.4)  # 90 degree turns: arcs, not spline knots
    path = WaypointTrajectory(rounded.points, 1.0, joins=rounded.joins)
    t = np.linspace(0, path.duration, 6001)
    p = np.array([path.sample(x).p for x in t])
    legs = list(zip(P[:-1, :2], P[1:, :2]))

    def off_legs(q):
        return min(np.linalg.norm(a + np.clip((q - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1) * (b - a) - q)
                   for a, b in legs)

    away = [q for q in p[:, :2] if min(np.linalg.norm(q - w[:2]) for w in P) > 1.5]
    assert max(off_legs(q) for q in away) < 1e-6  # straight between the arcs
    passing = [min(np.linalg.norm(p[:, :2] - w[:2], axis=1)) for w in P[1:-1]]
    assert max(passing) <= RADIUS_SHARE + 1e-3  # every corner passed within half its radius
    assert np.max(np.abs(np.diff(np.unwrap(p[:, 3])))) < 0.01  # G1: no heading step


def test_a_smooth_curve_keeps_its_spline_knots():
    theta = np.linspace(0, 2.0, 40)  # the paper's helix sampled every metre: R = 10 m
    P = np.column_stack([10 * np.sin(theta), 10 - 10 * np.cos(theta), 0.5 * theta * 10])
    rounded = round_corners(P, 1.0)
    assert rounded.joins == () and np.array_equal(rounded.points, P)


def test_arcs_are_flown_at_a_bounded_turn_rate_with_ramps():
    mission = build_mission(steps_of([at(i, 16, *p) for i, p in enumerate(LAWNMOWER)]), [10, -10, 5, 1.5708])
    t = np.arange(0.0, mission.duration, 0.02)
    refs = [mission.sample(x) for x in t]
    r = np.array([ref.v[3] for ref in refs])
    u = np.array([ref.v[0] for ref in refs])
    assert np.max(np.abs(r)) <= max(ARC_YAW_RATE, TURN_RATE) + 1e-6
    du = np.abs(np.diff(u)) / 0.02
    assert np.percentile(du, 99.9) <= ACCELERATION + 1e-6  # speed changes at the ramps' rate (one step at the start)
    assert np.max(u) == pytest.approx(1.0)


def test_from_the_vehicle_the_first_leg_goes_from_rest_to_rest_and_mission_time_starts_after_it():
    steps = steps_of([at(i, 16, *p) for i, p in enumerate(LAWNMOWER)])
    start = [0.0, -10.0, 0.0, 0.0]
    mission = build_mission(steps, start)
    first = mission.checkpoints[0]
    assert first.seq == 0 and first.gated and np.allclose(first.p, LAWNMOWER[0])
    assert np.allclose(mission.sample(0.0).p, start) and np.allclose(mission.sample(0.0).p_dot[:3], 0.0)
    arrive = mission.sample(first.t)
    assert np.allclose(arrive.p[:3], LAWNMOWER[0], atol=1e-6) and np.allclose(arrive.p_dot[:3], 0.0, atol=1e-9)
    # the leg's depth at most at the descent speed
    depth_rate = max(abs(mission.sample(x).p_dot[2]) for x in np.linspace(0, first.t, 400))
    assert depth_rate <= 0.5 + 1e-9
    # then a turn on the spot to the path's heading (north) and the planned legs: scoring starts there
    kinds = [type(piece).__name__ for _, piece in mission.pieces]
    assert kinds[:3] == ["Turn", "WaypointTrajectory", "Turn"]
    assert mission.t_start == pytest.approx(mission.pieces[3][0])
    assert mission.sample(mission.t_start).p[3] == pytest.approx(0.0, abs=1e-9)
    assert [c.seq for c in mission.checkpoints] == list(range(6))
    assert all(c.gated for c in mission.checkpoints)


def test_on_the_clock_the_reference_starts_on_the_first_waypoint_at_t0():
    steps = steps_of([at(i, 16, *p) for i, p in enumerate(LAWNMOWER)])
    mission = build_mission(steps, [0.0, -10.0, 0.0, 0.0], from_vehicle=False)
    assert np.allclose(mission.sample(0.0).p[:3], LAWNMOWER[0]) and mission.t_start == 0.0
    assert not any(c.gated for c in mission.checkpoints) and mission.checkpoints[0].p is None


def test_a_gate_holds_the_reference_at_the_waypoint():
    mission = build_mission(steps_of([at(i, 16, *p) for i, p in enumerate(LAWNMOWER)]), [10, 0, 5, 0.0])
    cp = mission.checkpoints[1]
    mission.gate = cp.t
    held = mission.sample(cp.t + 7.0)
    assert np.allclose(held.p[:3], mission.sample(cp.t).p[:3]) and not np.any(held.p_dot) and not np.any(held.v)
    mission.gate = None
    assert np.linalg.norm(mission.sample(cp.t + 7.0).p[:3] - held.p[:3]) > 1.0


def test_turn_on_the_spot_is_smooth_and_bounded():
    turn = Turn((0.0, 0.0, 2.0), 0.0, math.pi)
    assert turn.duration == pytest.approx(math.pi * math.pi / (2 * TURN_RATE))
    r = [turn.sample(t).v[3] for t in np.linspace(0, turn.duration, 201)]
    assert max(r) == pytest.approx(TURN_RATE, rel=1e-3) and abs(r[0]) < 1e-12 and abs(r[-1]) < 1e-12
    assert turn.sample(turn.duration).p[3] == pytest.approx(math.pi)


def test_pointing_faces_the_region_of_interest_with_consistent_rates():
    line = WaypointTrajectory([[0, 0, 2], [10, 0, 2]], 1.0)
    look = Pointing(line, (5.0, 5.0, 0.0), 0.0)
    for t in (1.0, 5.0, 9.0):
        ref = look.sample(t)
        assert ref.p[3] == pytest.approx(math.atan2(5.0 - 0.0, 5.0 - ref.p[0]))
        h = 1e-4
        numeric = (look.sample(t + h).p[3] - look.sample(t - h).p[3]) / (2 * h)
        assert ref.p_dot[3] == pytest.approx(numeric, rel=1e-4, abs=1e-8)
        # the body velocity turns the path's north-going speed into surge and sway
        c, s = math.cos(ref.p[3]), math.sin(ref.p[3])
        assert ref.v[:2] == pytest.approx([c * 1.0, -s * 1.0], abs=1e-9)


def test_mission_current_follows_the_item_being_flown():
    items = [at(0, 16, 0, 0, 2), at(1, 16, 6, 0, 2, p1=3.0), do(2, M.MAV_CMD_NAV_DELAY, 2.0), at(3, 16, 6, 6, 2),
             do(4, M.MAV_CMD_DO_JUMP, 1, 1), do(5, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)]
    mission = build_mission(steps_of(items), [0, 0, 2, 0.0])
    order = [seq for _, seq in mission.current]
    assert order == [0, 1, 2, 3, 1, 2, 3, 5]
    assert mission.end == "return"
    times = [t for t, _ in mission.current]
    assert times == sorted(times)
