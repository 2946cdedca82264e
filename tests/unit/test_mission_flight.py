"""Missions flown by the autopilot's core on the simulator library, in
lockstep (studies.closed_loop.AutopilotLoop: the same core and vehicle model
the programs run): a survey from where the vehicle is, every mission
command to its end, a gate that waits for the vehicle, and the helix from
its first point.  Scored on the true pose."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.reference import Helix
from studies.closed_loop import DT, AutopilotLoop
from uuv_core.mavlink.link import mavlink as M
from uuv_core.mavlink.mission import MissionItem
from uuv_core.mavlink.modes import Mode

from tests.support.missions import off_legs

LOCAL, MISSION = M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_MISSION
#: the issue's lawnmower: legs of 20 m and 5 m at 5 m depth, 90 degree
#: corners, its first waypoint 10 m from the vehicle (which starts at (0, -10, 0))
SURVEY = [(0, 0, 5), (20, 0, 5), (20, 5, 5), (0, 5, 5), (0, 10, 5), (20, 10, 5)]
RADIUS = 1.0  # MIS_ACC_RAD


def at(seq, command, n=0.0, e=0.0, d=0.0, p1=0.0, p2=0.0):
    return MissionItem(seq, LOCAL, command, 0, 1, p1, p2, 0.0, math.nan, round(n * 1e4), round(e * 1e4), d)


def do(seq, command, p1=0.0, p2=0.0, p3=0.0):
    return MissionItem(seq, MISSION, command, 0, 1, p1, p2, p3, 0.0, 0, 0, 0.0)


def fly(items, controller="fbstt", noise=True, limit=400.0, overrides=(), sim_overrides=()):
    loop = AutopilotLoop(noise=noise, overrides=(f"control.controller={controller}",) + tuple(overrides),
                         sim_overrides=sim_overrides)
    core = loop.core
    result, reason = core.upload_mission(items)
    assert result == M.MAV_MISSION_ACCEPTED, reason
    loop.run(25)
    assert core.commander.arm(True)[0] == M.MAV_RESULT_ACCEPTED
    core.commander.enter_mode(Mode.MISSION)
    rows, gated = [], 0
    for _ in range(int(limit / DT)):
        loop.run(1)
        rows.append((core.navigator.mission_time(), loop.vehicle.p.copy(), core.state.T_demand.copy()))
        trajectory = core.navigator.mission.trajectory
        gated += trajectory is not None and trajectory.gate is not None
        if core.navigator.mission.complete:
            break
    assert core.navigator.mission.complete, loop.texts[-6:]
    return loop, rows, gated


def reached(loop):
    return [(t, m.seq, truth) for t, m, truth, _ in loop.mission_events if m.get_type() == "MISSION_ITEM_REACHED"]


@pytest.mark.parametrize("controller, water", [
    ("fbstt", ()),
    # in a current fbstt leaves the lines by 1.4-1.8 m (docs/missions.md); fbstt_robust holds them
    ("fbstt_robust", ("current.speed=0.3", "current.direction=225.0")),
])
def test_a_survey_is_flown_from_the_vehicle_along_its_legs(controller, water):
    P = np.array(SURVEY, dtype=float)
    loop, rows, gated = fly([at(i, M.MAV_CMD_NAV_WAYPOINT, *p) for i, p in enumerate(SURVEY)], controller,
                            sim_overrides=water)
    legs = list(zip(P[:-1], P[1:]))
    scored = [(t, p) for t, p, _ in rows if math.isfinite(t)]
    # mission time starts once the vehicle is on the first waypoint and faces the first leg
    assert np.linalg.norm(scored[0][1][:3] - P[0]) < 0.2
    away = [p for _, p in scored if min(np.linalg.norm(p[:2] - w[:2]) for w in P[:-1]) > 2.0]
    cross = max(off_legs(p, legs) for p in away)
    depth = max(abs(p[2] - 5.0) for p in away)
    assert cross < 0.2 and depth < 0.2, (cross, depth)  # measured 0.03-0.04 m and 0.02-0.03 m
    near = [p for _, p in scored if min(np.linalg.norm(p[:2] - w[:2]) for w in P[1:-1]) <= 2.0]
    assert max(off_legs(p, legs) for p in near) < RADIUS  # corners within the acceptance radius
    # each waypoint reported once, in order, with the vehicle (its true pose) inside its radius
    events = reached(loop)
    assert [seq for _, seq, _ in events] == list(range(len(SURVEY)))
    assert max(np.linalg.norm(truth[:3] - P[seq]) for _, seq, truth in events) < RADIUS
    assert max(float(np.max(np.abs(T))) for _, _, T in rows) <= 1.0  # measured 0.89 fbstt, 1.00 fbstt_robust


#: a plan with each command the vehicle flies (docs/missions.md)
ALL_COMMANDS = [
    at(0, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 3.0),  # dive to 3 m where it is
    at(1, M.MAV_CMD_NAV_WAYPOINT, 0, -6, 3.0, p1=4.0, p2=0.5),  # hold 4 s within 0.5 m
    do(2, M.MAV_CMD_DO_SET_CAM_TRIGG_DIST, 5.0, 0.0, 1.0),  # no camera: skipped
    do(3, M.MAV_CMD_NAV_DELAY, 3.0),
    do(4, M.MAV_CMD_CONDITION_DELAY, 2.0),
    at(5, M.MAV_CMD_DO_SET_ROI_LOCATION, 10, -6, 0.0),
    at(6, M.MAV_CMD_NAV_LOITER_TIME, 4, -6, 3.0, p1=5.0),  # fly there facing the ROI, hold 5 s
    do(7, M.MAV_CMD_DO_SET_ROI_NONE),
    do(8, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, 0.5, -1.0),
    at(9, M.MAV_CMD_NAV_WAYPOINT, 4, -2, 3.0),
    at(10, M.MAV_CMD_NAV_WAYPOINT, 0, -2, 3.0),
    do(11, M.MAV_CMD_DO_JUMP, 9, 3),  # the block 9-10 flown 4 times
    do(12, M.MAV_CMD_NAV_RETURN_TO_LAUNCH),
]


def test_every_mission_command_flies_as_px4_flies_it():
    items = ALL_COMMANDS
    loop, rows, _ = fly(items, sim_overrides=("initial.pose=[0.0, -10.0, 0.0, 0.0]",))
    core = loop.core
    assert "no camera/servo: skip 2" in loop.texts
    assert core.state.mode is Mode.SURFACE and "mission complete: return" in loop.texts
    events = reached(loop)
    seqs = [seq for _, seq, _ in events]
    assert seqs == [0, 1, 3, 4, 6] + [9, 10] * 4 + [12]
    times = {seq: t for t, seq, _ in events}
    # the dive reached 3 m deep where the vehicle was
    t0, _, truth0 = events[0]
    assert abs(truth0[2] - 3.0) < RADIUS and np.hypot(truth0[0], truth0[1] + 10.0) < 0.3
    # MISSION_ITEM_REACHED after the hold, as PX4 sends it, within the waypoint's own 0.5 m
    truth1 = next(truth for _, seq, truth in events if seq == 1)
    assert np.linalg.norm(truth1[:3] - [0, -6, 3]) < 0.5
    # the delays follow the hold: 3 s, then 2 s
    assert times[3] - times[1] == pytest.approx(3.0, abs=0.05) and times[4] - times[3] == pytest.approx(2.0, abs=0.05)
    # MISSION_CURRENT followed the items, the jump's block repeated
    current = [m.seq for _, m, _, _ in loop.mission_events if m.get_type() == "MISSION_CURRENT"]
    order = [c for i, c in enumerate(current) if i == 0 or c != current[i - 1]]
    assert order[:8] == [0, 1, 3, 4, 6, 9, 10, 9] and order.count(9) == 4
    # after the mission: Return surfaces where the vehicle is
    loop.run(int(25.0 / DT))
    assert loop.vehicle.p[2] < 0.5, loop.vehicle.p  # measured 0.29 m after 25 s


def test_the_reference_waits_at_a_gate_for_a_vehicle_that_cannot_keep_up():
    # 2.5 m/s asked for: faster than the Falcon goes, so the reference gets to each waypoint first
    items = [do(0, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, 2.5), at(1, M.MAV_CMD_NAV_WAYPOINT, 0, -10, 2.0),
             at(2, M.MAV_CMD_NAV_WAYPOINT, 25, -10, 2.0), at(3, M.MAV_CMD_NAV_WAYPOINT, 25, 15, 2.0)]
    loop, rows, gated = fly(items, sim_overrides=("initial.pose=[0.0, -10.0, 2.0, 0.0]",))
    assert gated > 50  # steps spent waiting at a gate
    P = {2: np.array([25, -10, 2.0]), 3: np.array([25, 15, 2.0])}
    events = reached(loop)
    assert [seq for _, seq, _ in events] == [1, 2, 3]
    assert all(np.linalg.norm(truth[:3] - P[seq]) < RADIUS for _, seq, truth in events if seq in P)


def test_the_helix_from_its_first_point_holds_on_the_mission_clock():
    """The paper's helix with the vehicle on its first point, flown from the vehicle."""
    from gcs_tools.vehicle_link import helix_mission_items

    loop = AutopilotLoop(overrides=(), sim_overrides=("initial.pose=[0.0, 0.0, 0.0, 0.0]",))
    core = loop.core
    items = [MissionItem.from_message(m) for m in helix_mission_items(core.origin)]
    assert core.upload_mission(items)[0] == M.MAV_MISSION_ACCEPTED
    loop.run(25)
    core.commander.arm(True)
    core.commander.enter_mode(Mode.MISSION)
    loop.until_mission_complete()
    rows = [(t, p) for t, p, _, out in loop.log if math.isfinite(t) and not out]
    helix = Helix()
    t = np.array([r[0] for r in rows])
    e = np.array([np.linalg.norm(helix.sample(ti).p[:3] - p[:3]) for ti, p in rows])
    last = t >= t[-1] - 50.0
    rms, final = float(np.sqrt(np.mean(e[last] ** 2))), float(e[-1])
    assert t[0] == pytest.approx(0.0, abs=DT) and t[-1] == pytest.approx(100.0, abs=0.05)
    assert rms < 0.05 and final < 0.05, (rms, final)  # measured 0.016 m and 0.007 m (10 m off on the clock: 0.043 m)


def test_go_to_flies_a_limited_path_and_holds_there():
    """MAV_CMD_DO_REPOSITION (QGroundControl's "Go to location", MAVSDK's
    goto_location) as COMMAND_INT: from rest to rest along a limited path,
    then held at the point and heading; QGroundControl's Pause (all NaN)
    still holds where the vehicle is."""
    loop = AutopilotLoop(noise=True, overrides=(), sim_overrides=("initial.pose=[0.0, 0.0, 2.0, 0.0]",))
    core = loop.core
    loop.run(25)
    core.commander.arm(True)
    core.commander.enter_mode(Mode.HOLD)
    loop.run(100)
    lat, lon, _ = core.origin.to_global_int(8.0, 12.0, 0.0)
    goto = M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0,
                                         -1.0, 1.0, 0.0, math.radians(90.0), lat, lon, -4.0)
    acks = [m for m in core.handle_gcs(goto).gcs if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED] and core.state.mode is Mode.HOLD
    peak, track = 0.0, []
    for _ in range(int(60.0 / DT)):
        loop.run(1)
        peak = max(peak, float(np.max(np.abs(core.state.T_demand))))
        track.append(loop.vehicle.p.copy())
    track = np.array(track)
    assert peak <= 1.0  # measured 0.51: no step of the hold point
    # the straight line from the start (0, 0, 2) to the target: the vehicle stays near it
    a, b = np.array([0.0, 0.0, 2.0]), np.array([8.0, 12.0, 4.0])
    s = np.clip((track[:, :3] - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    assert np.max(np.linalg.norm(a + s[:, None] * (b - a) - track[:, :3], axis=1)) < 0.3
    end = track[-1]
    assert np.linalg.norm(end[:3] - b) < 0.15 and abs(math.degrees(end[3]) - 90.0) < 3.0  # measured 0.02 m, 0.04 deg
    # Pause: every position NaN -> hold where it is, at once
    pause = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_REPOSITION, 0, -1.0, 1.0, 0.0, math.nan, math.nan,
                                           math.nan, math.nan)
    core.handle_gcs(pause)
    here = loop.vehicle.p.copy()
    loop.run(int(10.0 / DT))
    assert np.linalg.norm(loop.vehicle.p[:3] - here[:3]) < 0.15
    # a speed beyond any the mission takes is refused, saying why (0, -1 and NaN: the default, as PX4)
    bad = M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0,
                                        5e3, 1.0, 0.0, math.radians(90.0), lat, lon, -4.0)
    out = core.handle_gcs(bad)
    assert [m.result for m in out.gcs if m.get_type() == "COMMAND_ACK"] == [M.MAV_RESULT_DENIED]
    assert any("speed" in text for text in out.statustexts)
