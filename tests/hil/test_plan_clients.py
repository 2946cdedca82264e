"""PX4's mission commands for a submarine, uploaded and flown by the real
clients against the real simulator and autopilot:

* MAVSDK's MissionRaw (mavsdk 4.x, asyncio plugins, as tests/hil/test_mavsdk.py
  uses them): a short plan with a waypoint hold time and an explicit
  acceptance radius, NAV_LOITER_TIME, a region of interest set and cleared,
  a camera trigger distance (accepted and skipped), DO_JUMP with repeat 1,
  DO_CHANGE_SPEED and NAV_RETURN_TO_LAUNCH; downloaded back item by item,
  flown from where the vehicle is (MIS_START 0) to its end in Return, which
  surfaces where the vehicle is.  And the plan with every command
  (tests/unit/test_mission_flight.py's ALL_COMMANDS: takeoff, both delays, a
  DO_JUMP repeated 3 times, ...) downloaded identical and flown to Return.
* QGroundControl's PX4 plugin, replayed on the wire (tests/support/qgc_replay.py):
  a .plan file as QGC's Plan view saves it (SimpleItems, waypoints below
  the surface: negative relative altitude, which QGC's editor would not let
  one type, written directly here), ending in the "Return" item QGC's
  MissionController::insertLandItem adds for a vehicle that is not a fixed
  wing; uploaded, flown with Start Mission, ending in PX4's Return mode
  (AUTO_RTL, HEARTBEAT custom_mode 0x05040000) at the surface.

The flights are short (waypoints 4-6 m apart, 2-3 m deep, the first about
5 m from where the vehicle starts) and run in lockstep with the logging
streams off: MAVSDK's paced as tests/hil/test_mavsdk.py paces it (at most
5x real time: its Python subscriptions drop callbacks when the streams come
much faster), the QGC replay unpaced as tests/hil/test_qgc_replay.py runs it.
The numbers asserted are of simulated time and of the vehicle's estimate,
so they do not depend on the machine's speed.
"""
from __future__ import annotations

import asyncio
import importlib.util
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from uuv_core.mavlink.link import mavlink

from tests.support.hil_harness import HilSession, free_udp_port
from tests.support.qgc_replay import PX4_MODE_VALUES, QgcReplay, flight_mode, plan_mission_items

pytestmark = pytest.mark.hil

M = mavlink
HAVE_MAVSDK = importlib.util.find_spec("mavsdk") is not None and importlib.util.find_spec("mavsdk.asyncio") is not None

#: the vehicle at rest where configs/sim.toml starts it (north, east, depth)
START = np.array([0.0, -10.0, 0.0])
#: PX4's Return (AUTO_RTL): main mode 4 (AUTO) << 16 | sub mode 5 (RTL) << 24
RETURN_CUSTOM_MODE = 0x05040000
#: at the surface: the estimated depth within this of 0 (m)
SURFACE_TOLERANCE = 0.5


def start_vehicle(workdir: Path, sim_args) -> tuple[HilSession, int]:
    """Simulator (lockstep) and autopilot, which also sends to a client
    listening on the returned port (the session's own pymavlink link
    records the wire: MISSION_CURRENT, MISSION_ITEM_REACHED, STATUSTEXT)."""
    from tests.hil.test_qgc_replay import AUTOPILOT_ARGS  # the logging streams off, a patient sensor timeout

    port = free_udp_port()
    session = HilSession(workdir, sim_args=sim_args,
                         autopilot_args=["--gcs", f"127.0.0.1:{port}", *AUTOPILOT_ARGS]).start()
    return session, port


def point(origin, north: float, east: float, depth: float) -> tuple[int, int, float]:
    """(lat degE7, lon degE7, relative altitude = -depth) of a local NED point."""
    lat, lon, _ = origin.to_global_int(north, east, depth)
    return lat, lon, -depth


def dedup(seqs) -> list[int]:
    """Consecutive repeats dropped (MISSION_CURRENT is also streamed periodically)."""
    out: list[int] = []
    for s in seqs:
        if not out or out[-1] != s:
            out.append(int(s))
    return out


def px4_current_order(items) -> list[int]:
    """The seqs PX4's navigator makes current, in order, for ``items``
    ((command, param1, param2) per seq): every item but a DO_JUMP, which
    MissionBase::getNonJumpItem follows -- to its target while it has
    repeats left (param2 jumps taken), else on to the next item; the mission
    ends with NAV_RETURN_TO_LAUNCH."""
    order: list[int] = []
    left: dict[int, int] = {}
    i = 0
    while i < len(items):
        command, p1, p2 = items[i]
        if command == M.MAV_CMD_DO_JUMP:
            n = left.setdefault(i, int(p2))
            if n > 0:
                left[i] = n - 1
                i = int(p1)
            else:
                i += 1
            continue
        order.append(i)
        if command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            break
        i += 1
    return order


class Wire:
    """Every message the session's pymavlink link receives from the vehicle,
    in arrival order (one UDP stream from the autopilot: its own order), so
    that each mission event can be set beside the latest LOCAL_POSITION_NED
    and ATTITUDE before it (the EKF estimate, stamped in simulated time)."""

    KINDS = {"LOCAL_POSITION_NED", "ATTITUDE", "POSITION_TARGET_LOCAL_NED", "MISSION_CURRENT", "MISSION_ITEM_REACHED",
             "STATUSTEXT"}

    def __init__(self, link):
        self.log: list = []
        self._chain = link.on_message
        link.on_message = self._on  # VehicleLink calls on_message for each message it parses

    def _on(self, msg) -> None:
        if self._chain is not None:
            self._chain(msg)
        if msg.get_type() in self.KINDS and msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1:
            self.log.append(msg)

    def events(self) -> list[tuple]:
        """(message, latest LOCAL_POSITION_NED, latest ATTITUDE) for each message received, in order."""
        pos = att = None
        out = []
        for msg in list(self.log):
            kind = msg.get_type()
            if kind == "LOCAL_POSITION_NED":
                pos = msg
            elif kind == "ATTITUDE":
                att = msg
            out.append((msg, pos, att))
        return out


def local(msg) -> np.ndarray:
    return np.array([msg.x, msg.y, msg.z])


def sim_time(msg) -> float:
    return msg.time_boot_ms * 1e-3


def wrap_deg(angle: float) -> float:
    return (angle + 180.0) % 360.0 - 180.0


# -- MAVSDK MissionRaw ---------------------------------------------------------------

#: (north, east, depth) of the plan's positions (m): the first waypoint 5.4 m from the start
WP0, ROI, WP2, LOITER, WP7 = (4.0, -7.0, 2.0), (2.0, -1.0, 2.5), (8.0, -7.0, 3.0), (8.0, -3.0, 3.0), \
    (4.0, -3.0, 2.5)
HOLD_WP0, LOITER_TIME, RADIUS_WP0, CAM_DIST, SPEED = 2.0, 3.0, 0.5, 5.0, 0.8
#: the default speed (MIS_SPEED, configs/autopilot.toml) and acceptance radius (MIS_ACC_RAD)
DEFAULT_SPEED, DEFAULT_RADIUS = 1.0, 1.0


def mavsdk_plan(origin) -> list[dict]:
    """The plan as MISSION_ITEM_INT fields: positions in frame 6
    (GLOBAL_RELATIVE_ALT_INT, altitude = -depth), the rest in frame 2 (MISSION)."""
    nan = math.nan
    rel, mission = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_MISSION

    def item(command, frame, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0):
        return dict(command=command, frame=frame, param1=p1, param2=p2, param3=p3, param4=p4, x=x, y=y, z=z)

    return [
        # 0: hold 2 s once within 0.5 m (param2: the item's own acceptance radius), yaw NaN: unchanged
        item(M.MAV_CMD_NAV_WAYPOINT, rel, HOLD_WP0, RADIUS_WP0, 0.0, nan, *point(origin, *WP0)),
        # 1: face a point from the next leg on
        item(M.MAV_CMD_DO_SET_ROI_LOCATION, rel, 0.0, 0.0, 0.0, 0.0, *point(origin, *ROI)),
        # 2: the DO_JUMP's target; radius 0: MIS_ACC_RAD
        item(M.MAV_CMD_NAV_WAYPOINT, rel, 0.0, 0.0, 0.0, nan, *point(origin, *WP2)),
        # 3: camera trigger distance 5 m, shutter 0, trigger once (MAV_FRAME_MISSION): no camera, skipped
        item(M.MAV_CMD_DO_SET_CAM_TRIGG_DIST, mission, CAM_DIST, 0.0, 1.0),
        # 4: fly there, hold 3 s
        item(M.MAV_CMD_NAV_LOITER_TIME, rel, LOITER_TIME, 0.0, 0.0, nan, *point(origin, *LOITER)),
        # 5: the heading follows the path again
        item(M.MAV_CMD_DO_SET_ROI_NONE, mission),
        # 6: ground speed 0.8 m/s from the next leg on (throttle -1: no change)
        item(M.MAV_CMD_DO_CHANGE_SPEED, mission, 1.0, SPEED, -1.0),
        # 7
        item(M.MAV_CMD_NAV_WAYPOINT, rel, 0.0, 0.0, 0.0, nan, *point(origin, *WP7)),
        # 8: back to item 2 once: items 2-7 flown twice
        item(M.MAV_CMD_DO_JUMP, mission, 2.0, 1.0),
        # 9: the mission ends in Return
        item(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, mission),
    ]


@pytest.mark.skipif(not HAVE_MAVSDK, reason="MAVSDK 4.x not installed (pip install '.[test]')")
def test_mavsdk_missionraw_flies_px4_mission_commands_and_returns(tmp_path):
    """MissionRaw upload and download of a plan using PX4's mission commands,
    arm, start_mission, mission_progress to the end; the items current in
    PX4's order with the DO_JUMP block flown twice, MISSION_ITEM_REACHED for
    each waypoint within its radius, the holds, the region of interest and
    the speed change flown, then Return (RETURN_TO_LAUNCH) to the surface."""
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission_raw import MissionItem
    from mavsdk.plugins.telemetry import FlightMode

    from tests.hil.test_mavsdk import FLOATS, SIM_ARGS, Recorder, assert_in_the_loop, connect, ground_station, \
        same, until

    session, port = start_vehicle(tmp_path, SIM_ARGS)
    wire = Wire(session.link)
    origin = session.origin
    plan = mavsdk_plan(origin)
    items = [MissionItem(seq=i, frame=f["frame"], command=f["command"], current=1 if i == 0 else 0, autocontinue=1,
                         param1=f["param1"], param2=f["param2"], param3=f["param3"], param4=f["param4"],
                         x=f["x"], y=f["y"], z=f["z"], mission_type=M.MAV_MISSION_TYPE_MISSION)
             for i, f in enumerate(plan)]
    commands = [f["command"] for f in plan]
    positions = {0: WP0, 2: WP2, 4: LOITER, 7: WP7}
    radius = {0: RADIUS_WP0, 2: DEFAULT_RADIUS, 4: DEFAULT_RADIUS, 7: DEFAULT_RADIUS}
    rec = Recorder()
    t: dict[str, float] = {}
    seen: dict[str, object] = {}

    async def fly():
        async with ground_station() as mavsdk:
            system = await connect(mavsdk, port)
            tel, action, mission = TelemetryAsync(system), ActionAsync(system), MissionRawAsync(system)
            await tel.set_rate_position(10.0)
            for name in ("position", "flight_mode"):
                rec.follow(name, getattr(tel, f"subscribe_{name}")())
            rec.follow("progress", mission.subscribe_mission_progress())

            await mission.upload_mission(items)
            seen["downloaded"] = await mission.download_mission()

            await until(tel.health, lambda h: h.is_armable and h.is_global_position_ok, 30.0, "armable")
            await action.arm()
            await until(tel.armed, lambda a: a is True, 3.0, "armed")
            t["start"] = time.monotonic()
            await mission.start_mission()
            await until(tel.flight_mode, lambda m: m is FlightMode.MISSION, 3.0, "MISSION")
            done = await until(mission.mission_progress, lambda p: p.total > 0 and p.current == p.total,
                               120.0, "mission progress to the end")
            t["done"] = time.monotonic()
            seen["done"] = (done.current, done.total, await mission.is_mission_finished())
            seen["mode_end"] = await until(tel.flight_mode, lambda m: m is not FlightMode.MISSION, 5.0,
                                           "a mode after the mission")
            seen["surfaced"] = await until(tel.position, lambda p: abs(p.relative_altitude_m) < SURFACE_TOLERANCE,
                                           60.0, "at the surface after Return")
            t["surfaced"] = time.monotonic()
            await asyncio.sleep(2.0)  # the vehicle at the surface for a while (~10 s simulated)
            seen["mode_surfaced"] = await tel.flight_mode()
            t["end"] = time.monotonic()
            await action.disarm()
            await until(tel.armed, lambda a: a is False, 3.0, "disarmed")
            await rec.stop()

    wall = time.monotonic()
    try:
        asyncio.run(fly())
        wall = time.monotonic() - wall
        assert_in_the_loop(session)
        events = wire.events()
        texts = session.statustexts()
    finally:
        session.stop()

    # MissionRaw's download: the upload, item by item (NaN equal to NaN)
    downloaded = seen["downloaded"]
    assert [d.seq for d in downloaded] == list(range(len(items)))
    for up, down in zip(items, downloaded):
        for name in ("command", "frame", "x", "y", "autocontinue", "mission_type"):
            assert getattr(down, name) == getattr(up, name), (up.seq, name)
        for name in FLOATS:
            assert same(getattr(down, name), getattr(up, name)), (up.seq, name, getattr(down, name))
    assert "no camera/servo: skip 3" in texts

    # the wire, in order, from the mission's start
    i0 = next(i for i, (m, *_) in enumerate(events) if m.get_type() == "STATUSTEXT"
              and "mission started" in m.text)
    flown = events[i0:]
    current = dedup(m.seq for m, *_ in flown if m.get_type() == "MISSION_CURRENT")
    reached = [(m.seq, pos, att) for m, pos, att in flown if m.get_type() == "MISSION_ITEM_REACHED"]
    i_end = next(i for i, (m, *_) in enumerate(flown) if m.get_type() == "STATUSTEXT"
                 and "mission complete" in m.text)
    t0, t_end = sim_time(flown[0][1]), sim_time(flown[i_end][1])
    # flown from where the vehicle was (MIS_START 0): at rest where it starts, the first waypoint 5.4 m away
    assert np.linalg.norm(local(flown[0][1]) - START) < 0.05 and 5.0 < np.linalg.norm(START - WP0) < 6.0
    print(f"MAVSDK: {wall:.1f} s wall in all, the mission {t['done'] - t['start']:.1f} s wall, "
          f"{t_end - t0:.1f} s simulated")
    print(f"MISSION_CURRENT {current}; MISSION_ITEM_REACHED {[s for s, *_ in reached]}")
    # current items: PX4's order, the DO_JUMP block twice; PX4 also makes each
    # DO item current for a navigator cycle, this vehicle reports the items it
    # flies (navigation items, as ArduPilot does)
    px4 = px4_current_order([(f["command"], f["param1"], f["param2"]) for f in plan])
    assert px4 == [0, 1, 2, 3, 4, 5, 6, 7, 2, 3, 4, 5, 6, 7, 9]
    flies = {M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_RETURN_TO_LAUNCH}
    assert current == [s for s in px4 if commands[s] in flies] == [0, 2, 4, 7, 2, 4, 7, 9]
    complete = [m for m, *_ in flown
                if m.get_type() == "MISSION_CURRENT" and m.mission_state == M.MISSION_STATE_COMPLETE]
    assert complete and complete[0].seq == 9 and complete[0].total == len(items)
    assert "mission complete: return" in texts

    # MAVSDK's progress: forward but for the one jump back to item 2 (its
    # current is MISSION_CURRENT.seq, or a MISSION_ITEM_REACHED's seq + 1),
    # each waypoint current in turn, at the end current == total
    progress = dedup(p.current for _, p in rec.series["progress"] if p.total == len(items))
    print(f"MAVSDK mission_progress: {progress}")
    backwards = [(a, b) for a, b in zip(progress, progress[1:]) if b < a]
    assert len(backwards) == 1 and backwards[0][0] in (7, 8) and backwards[0][1] == 2, progress
    assert [s for s in progress if s in positions] == [0, 2, 4, 7, 2, 4, 7]
    assert progress[-1] == len(items) and seen["done"] == (len(items), len(items), True)

    # MISSION_ITEM_REACHED once for each item flown (the jump block twice; a
    # hold's after the hold, as PX4), the vehicle's estimate then within the
    # item's radius (3-D; the last fix before the message, <= 0.1 s of
    # simulated time earlier, at <= 1 m/s)
    assert [s for s, *_ in reached] == [0, 2, 4, 7, 2, 4, 7, 9]
    misses = []
    for seq, pos, _ in reached:
        if seq in positions:
            miss = float(np.linalg.norm(local(pos) - positions[seq]))
            misses.append(miss)
            assert miss <= radius[seq] + 0.1, (seq, miss)
    print(f"at MISSION_ITEM_REACHED: {np.round(misses, 3)} m from the item")

    # the holds: before item 0 (2 s) and item 4 (3 s, each pass) stopped being
    # current, the estimate had been within the item's radius at least that long
    def dwell(seq: int) -> list[float]:
        out, inside, last = [], None, None
        for m, pos, _ in flown:
            kind = m.get_type()
            if kind == "LOCAL_POSITION_NED" and last == seq:
                near = np.linalg.norm(local(m) - positions[seq]) <= radius[seq]
                inside = (inside if inside is not None else sim_time(m)) if near else None
            elif kind == "MISSION_CURRENT" and m.seq != last:
                if last == seq:
                    out.append(sim_time(pos) - inside if inside is not None else 0.0)
                last, inside = m.seq, None
        return out

    dwell0, dwell4 = dwell(0), dwell(4)
    print(f"within the radius before the next item: item 0 {np.round(dwell0, 2)} s, item 4 {np.round(dwell4, 2)} s "
          f"(simulated; holds {HOLD_WP0:g} s, {LOITER_TIME:g} s)")
    assert len(dwell0) == 1 and dwell0[0] >= HOLD_WP0
    assert len(dwell4) == 2 and min(dwell4) >= LOITER_TIME

    # the region of interest: along the middle of the leg 2 -> 4 (1.5 m from
    # item 2 to 1 m before item 4) the heading points at it on the first pass, and along the
    # path (east) on the second, after DO_SET_ROI_NONE
    def headings(k_pass: int) -> list[tuple[float, float]]:
        """(heading, bearing of the ROI from the vehicle) in degrees on the k-th pass of that stretch."""
        k, last, out = -1, None, []
        for m, pos, _ in flown:
            if m.get_type() == "MISSION_CURRENT" and m.seq != last:
                last = m.seq
                k += last == 4
            elif m.get_type() == "ATTITUDE" and last == 4 and k == k_pass and pos is not None \
                    and WP2[1] + 1.5 <= pos.y <= LOITER[1] - 1.0:
                out.append((math.degrees(m.yaw), math.degrees(math.atan2(ROI[1] - pos.y, ROI[0] - pos.x))))
        return out

    roi_pass, path_pass = headings(0), headings(1)
    off_roi = max(abs(wrap_deg(yaw - bearing)) for yaw, bearing in roi_pass)
    off_path = max(abs(wrap_deg(yaw - 90.0)) for yaw, _ in path_pass)
    print(f"leg 2 -> 4: heading {roi_pass[0][0]:.1f}..{roi_pass[-1][0]:.1f} deg towards the ROI (max {off_roi:.2f} deg "
          f"off, {len(roi_pass)} fixes), then {path_pass[0][0]:.1f}..{path_pass[-1][0]:.1f} deg along the path "
          f"(max {off_path:.2f} deg off east, {len(path_pass)} fixes)")
    assert len(roi_pass) > 10 and off_roi < 5.0
    assert len(path_pass) > 10 and off_path < 5.0
    assert min(bearing for _, bearing in roi_pass) > 90.0 + 30.0  # the two are told apart

    # DO_CHANGE_SPEED: the reference (POSITION_TARGET_LOCAL_NED) and the vehicle
    # (LOCAL_POSITION_NED) at 1 m/s on the legs before item 6, 0.8 m/s after it
    def top_speed(kind: str, phases) -> float:
        k, top, last = -1, 0.0, None
        for m, *_ in flown:
            if m.get_type() == "MISSION_CURRENT" and m.seq != last:
                last, k = m.seq, k + 1
            elif m.get_type() == kind and k in phases:
                top = max(top, math.hypot(m.vx, m.vy))
        return top

    first, later = {1, 2}, {3, 4, 5, 6}  # while items 2, 4 (first pass) / 7, 2, 4, 7 are current
    ref = top_speed("POSITION_TARGET_LOCAL_NED", first), top_speed("POSITION_TARGET_LOCAL_NED", later)
    est = top_speed("LOCAL_POSITION_NED", first), top_speed("LOCAL_POSITION_NED", later)
    print(f"top horizontal speed before / after DO_CHANGE_SPEED: reference {ref[0]:.3f} / {ref[1]:.3f} m/s, "
          f"vehicle {est[0]:.3f} / {est[1]:.3f} m/s")
    # (out of the hold at item 0, into the loiter at item 4 and around the corners the speed ramps
    # below the cruise speed: on these short legs the first phase peaks under 1 m/s, never above it)
    assert ref[0] <= DEFAULT_SPEED + 1e-3 and abs(ref[1] - SPEED) < 0.02
    assert max(est) < DEFAULT_SPEED + 0.1

    # Return: the mode MAVSDK shows after the end, the vehicle risen to the surface where the mission ended
    t_done, _ = rec.first("progress", lambda p: p.total == len(items) and p.current == p.total)
    modes = {m for tm, m in rec.series["flight_mode"] if t["start"] + 0.5 < tm < t_done - 0.3}
    after_end = {m for tm, m in rec.series["flight_mode"] if t_done + 0.5 < tm < t["end"]}
    assert modes == {FlightMode.MISSION}
    assert seen["mode_end"] is FlightMode.RETURN_TO_LAUNCH and seen["mode_surfaced"] is FlightMode.RETURN_TO_LAUNCH
    assert after_end == {FlightMode.RETURN_TO_LAUNCH}
    # the rise on the wire, from the mission's end to the disarm (Return holds x, y where it began)
    i_disarm = next(i for i, (m, *_) in enumerate(flown) if m.get_type() == "STATUSTEXT" and m.text == "disarmed")
    rise = [m for m, *_ in flown[i_end:i_disarm] if m.get_type() == "LOCAL_POSITION_NED"]
    z = np.array([m.z for m in rise])
    assert np.any(z < SURFACE_TOLERANCE), f"never within {SURFACE_TOLERANCE} m of the surface: {z.min():.2f} m"
    k_top = int(np.argmax(z < SURFACE_TOLERANCE))
    k_min = int(np.argmin(z))
    excursion = max(float(np.linalg.norm(local(m)[:2] - local(rise[0])[:2])) for m in rise)
    print(f"Return: {z[0]:.2f} m deep at the end, {SURFACE_TOLERANCE} m after "
          f"{sim_time(rise[k_top]) - sim_time(rise[0]):.1f} s, {z[k_min]:.3f} m after "
          f"{sim_time(rise[k_min]) - sim_time(rise[0]):.1f} s, then back down to {z[k_min:].max():.3f} m, "
          f"{z[-1]:.3f} m after {sim_time(rise[-1]) - sim_time(rise[0]):.1f} s (simulated); "
          f"up to {excursion:.2f} m horizontally from where Return began")
    surfaced = seen["surfaced"]
    depths = [-p.relative_altitude_m for tm, p in rec.series["position"] if tm > t["surfaced"]]
    assert abs(surfaced.relative_altitude_m) < SURFACE_TOLERANCE
    assert len(depths) > 10 and all(abs(d) < SURFACE_TOLERANCE for d in depths)
    assert z[0] > 2.0 and np.all(z[k_top:] < SURFACE_TOLERANCE)
    # where the mission ended: at item 7 (within its radius), risen within that radius of it
    assert np.linalg.norm(local(rise[0]) - WP7) <= DEFAULT_RADIUS
    assert excursion < DEFAULT_RADIUS


# -- QGroundControl's PX4 plugin, replayed -------------------------------------------

#: (north, east, depth) of the plan's waypoints (m): the first 5.4 m from the start
QGC_WAYPOINTS = [(4.0, -7.0, 2.0), (8.0, -6.0, 3.0), (7.0, -2.0, 2.5)]


def write_qgc_plan(path: Path, origin) -> None:
    """A .plan as QGroundControl's Plan view saves it for a PX4 submarine:
    the planned home, SimpleItems numbered by doJumpId from 1 (home is 0),
    waypoints in MAV_FRAME_GLOBAL_RELATIVE_ALT (3) with QGC's altitude keys
    and yaw null (NaN: unchanged), and the "Return" item
    MissionController::insertLandItem appends for a vehicle that is not a
    fixed wing (MAV_CMD_NAV_RETURN_TO_LAUNCH in MAV_FRAME_MISSION, params 0).
    The altitudes are negative (depth below the surface): QGC's editor clamps
    what one types, a file written like this is what a submarine needs."""
    items = []
    for k, (north, east, depth) in enumerate(QGC_WAYPOINTS):
        lat, lon, _ = origin.to_global(north, east, depth)
        items.append({"AMSLAltAboveTerrain": None, "Altitude": -depth, "AltitudeMode": 1, "autoContinue": True,
                      "command": M.MAV_CMD_NAV_WAYPOINT, "doJumpId": k + 1, "frame": M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                      "params": [0, 0, 0, None, lat, lon, -depth], "type": "SimpleItem"})
    items.append({"autoContinue": True, "command": M.MAV_CMD_NAV_RETURN_TO_LAUNCH, "doJumpId": len(items) + 1,
                  "frame": M.MAV_FRAME_MISSION, "params": [0, 0, 0, 0, 0, 0, 0], "type": "SimpleItem"})
    plan = {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {"cruiseSpeed": 15, "firmwareType": M.MAV_AUTOPILOT_PX4, "globalPlanAltitudeMode": 1,
                    "hoverSpeed": 5, "items": items,
                    "plannedHomePosition": [origin.latitude, origin.longitude, origin.altitude],
                    "vehicleType": M.MAV_TYPE_SUBMARINE, "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }
    path.write_text(json.dumps(plan, indent=4, sort_keys=True) + "\n")


def test_qgc_plan_ending_in_return_flies_to_the_surface(tmp_path):
    """QGC's .plan upload (PlanManager), Start Mission (PX4FirmwarePlugin:
    Mission mode, then arm), every waypoint reached in order, the mission's
    end in PX4's Return mode (the HEARTBEAT QGC reads as "Return") with the
    vehicle at the surface; nothing QGC would read aloud."""
    from tests.hil.test_qgc_replay import SIM_ARGS, initial_connect, spoken

    session, port = start_vehicle(tmp_path, SIM_ARGS)
    origin = session.origin
    write_qgc_plan(tmp_path / "return.plan", origin)
    items = plan_mission_items(tmp_path / "return.plan")
    rtl = len(items) - 1
    assert PX4_MODE_VALUES["Return"] == RETURN_CUSTOM_MODE  # what PX4FirmwarePlugin names "Return"
    assert [m.command for m in items] == [M.MAV_CMD_NAV_WAYPOINT] * 3 + [M.MAV_CMD_NAV_RETURN_TO_LAUNCH]
    assert all(m.z < 0 for m in items[:rtl]) and items[rtl].frame == M.MAV_FRAME_MISSION
    wall = time.monotonic()
    try:
        with QgcReplay(port) as qgc:
            initial_connect(qgc)
            start = qgc.received[0][0]
            # Plan view "Upload": the mission, then the (empty) fence and rally lists
            upload = qgc.upload(items, M.MAV_MISSION_TYPE_MISSION)
            fence = qgc.upload([], M.MAV_MISSION_TYPE_FENCE)
            rally = qgc.upload([], M.MAV_MISSION_TYPE_RALLY)
            stored = qgc.download(M.MAV_MISSION_TYPE_MISSION)
            ready = qgc.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK,
                             timeout=60.0)
            t_start = time.monotonic()
            start_mission = qgc.start_mission()
            last = qgc.wait("MISSION_ITEM_REACHED", lambda m: m.seq == rtl, 120.0, since=t_start)
            t_last = time.monotonic()
            complete = qgc.wait("MISSION_CURRENT", lambda m: m.mission_state == M.MISSION_STATE_COMPLETE, 10.0,
                                since=t_start)
            returned = qgc.wait("HEARTBEAT", lambda m: m.custom_mode == RETURN_CUSTOM_MODE, 10.0, since=t_start)
            t_return = time.monotonic()
            surfaced = qgc.wait("GLOBAL_POSITION_INT", lambda m: abs(m.relative_alt * 1e-3) < SURFACE_TOLERANCE,
                                60.0, since=t_last)
            t_surfaced = time.monotonic()
            # a few more seconds at the surface (~2 HEARTBEATs, tens of fixes), still in Return
            time.sleep(2.0)
            t_watch = time.monotonic()
            end_beat = qgc.heartbeat()
            disarmed = qgc.arm_and_validate(False)
            timeline = qgc.received[:]
            speech = spoken(qgc, start)
        wall = time.monotonic() - wall
    finally:
        session.stop()

    # the plan as PX4 takes it from QGC: every item requested, accepted, stored as sent
    assert upload[0] == M.MAV_MISSION_ACCEPTED and sorted(set(upload[1])) == list(range(len(items)))
    assert fence == (M.MAV_MISSION_ACCEPTED, []) and rally == (M.MAV_MISSION_ACCEPTED, [])
    assert len(stored) == len(items)
    for sent, back in zip(items, stored):
        frame = {M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: M.MAV_FRAME_GLOBAL_RELATIVE_ALT}.get(back.frame, back.frame)
        assert (frame, back.command, back.x, back.y, back.autocontinue) == \
            (sent.frame, sent.command, sent.x, sent.y, sent.autocontinue), sent.seq
        assert np.allclose([back.param1, back.param2, back.param3, back.param4, back.z],
                           [sent.param1, sent.param2, sent.param3, sent.param4, sent.z], equal_nan=True), sent.seq

    # Start Mission: Mission mode on the first try, armed within 1 s
    assert ready is not None, "the vehicle never became ready to arm"
    assert start_mission == (1, True, M.MAV_RESULT_ACCEPTED), start_mission

    # the flight: each item current and reached in order, the mission COMPLETE on the Return item
    def vehicle(kind: str, t0: float, t1: float = math.inf) -> list:
        return [(t, m) for t, m in timeline if t0 <= t <= t1 and m.get_type() == kind and qgc.from_vehicle(m)]

    assert last is not None, "the Return item was never reached"
    current = dedup(m.seq for _, m in vehicle("MISSION_CURRENT", t_start, t_last))
    reached = [m.seq for _, m in vehicle("MISSION_ITEM_REACHED", t_start)]
    print(f"QGC: MISSION_CURRENT {current}, MISSION_ITEM_REACHED {reached}")
    assert current == px4_current_order([(m.command, m.param1, m.param2) for m in items]) == [0, 1, 2, 3]
    assert reached == [0, 1, 2, 3]
    assert complete is not None and complete.seq == rtl and complete.total == len(items)
    fixes = vehicle("GLOBAL_POSITION_INT", t_start, t_last)
    track = np.array([origin.to_local(m.lat * 1e-7, m.lon * 1e-7, origin.altitude)[:2] + (-m.relative_alt * 1e-3,)
                      for _, m in fixes])
    closest = [float(np.min(np.linalg.norm(track - np.array(wp), axis=1))) for wp in QGC_WAYPOINTS]
    print(f"QGC's map: closest {np.round(closest, 3)} m to the waypoints, deepest {track[:, 2].max():.2f} m")
    assert max(closest) < DEFAULT_RADIUS

    # the end: PX4's Return (AUTO_RTL) in the HEARTBEAT, armed, from the mission's end to the surface and after
    assert returned is not None, "no HEARTBEAT in Return after the mission"
    beats = [m for _, m in vehicle("HEARTBEAT", t_start, t_watch)]
    i_return = next(i for i, m in enumerate(beats) if m.custom_mode == RETURN_CUSTOM_MODE)
    assert {flight_mode(m) for m in beats[:i_return] if m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED} == {"Mission"}
    after = beats[i_return:]
    assert len(after) >= 2 and {(m.custom_mode, flight_mode(m)) for m in after} == {(RETURN_CUSTOM_MODE, "Return")}
    assert all(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and m.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
               for m in after)
    assert end_beat is not None and flight_mode(end_beat) == "Return"
    assert surfaced is not None, "the vehicle did not rise to within 0.5 m of the surface"
    risen = [m.relative_alt * 1e-3 for _, m in vehicle("GLOBAL_POSITION_INT", t_surfaced, t_watch)]
    at_end = -fixes[-1][1].relative_alt * 1e-3
    print(f"Return: from {at_end:.2f} m deep to {-surfaced.relative_alt * 1e-3:.3f} m, then "
          f"{-max(risen):.3f}..{-min(risen):.3f} m over {len(risen)} fixes")
    assert at_end > 2.0 and len(risen) > 10 and all(abs(d) < SURFACE_TOLERANCE for d in risen)
    texts = [text for _, text in qgc.statustexts(t_start)]
    assert "mission complete: return" in texts
    assert disarmed == (True, M.MAV_RESULT_ACCEPTED)
    assert speech == [], f"QGC would read out: {speech}"
    print(f"QGC replay: {wall:.1f} s wall in all, Start Mission to the Return item {t_last - t_start:.1f} s, "
          f"to the surface {t_surfaced - t_start:.1f} s")


@pytest.mark.skipif(not HAVE_MAVSDK, reason="MAVSDK 4.x not installed (pip install '.[test]')")
def test_mavsdk_missionraw_flies_the_plan_with_every_command(tmp_path):
    """The plan with each command (tests/unit/test_mission_flight.py's
    ALL_COMMANDS: takeoff, a hold with its own radius, a skipped camera item,
    both delays, a loiter facing a region of interest, a speed change, a
    DO_JUMP repeated 3 times, Return) through MissionRaw: downloaded
    identical, flown to its end, finished as MAVSDK reads it, in Return."""
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission_raw import MissionItem
    from mavsdk.plugins.telemetry import FlightMode

    from tests.hil.test_mavsdk import SIM_ARGS, connect, ground_station, same, until
    from tests.unit.test_mission_flight import ALL_COMMANDS

    session, port = start_vehicle(tmp_path, SIM_ARGS + ["--set", "initial.pose=[0.0, -10.0, 0.0, 0.0]"])
    items = [MissionItem(seq=i.seq, frame=i.frame, command=i.command, current=1 if i.seq == 0 else 0, autocontinue=1,
                         param1=i.param1, param2=i.param2, param3=i.param3, param4=i.param4, x=i.x, y=i.y, z=i.z,
                         mission_type=M.MAV_MISSION_TYPE_MISSION) for i in ALL_COMMANDS]
    seen: dict[str, object] = {}

    async def fly():
        async with ground_station() as mavsdk:
            system = await connect(mavsdk, port)
            tel, action, mission = TelemetryAsync(system), ActionAsync(system), MissionRawAsync(system)
            await mission.upload_mission(items)
            seen["downloaded"] = await mission.download_mission()
            await until(tel.health, lambda h: h.is_armable and h.is_global_position_ok, 30.0, "armable")
            await action.arm()
            await mission.start_mission()
            await until(tel.flight_mode, lambda m: m is FlightMode.MISSION, 3.0, "MISSION")
            done = await until(mission.mission_progress, lambda p: p.total > 0 and p.current == p.total,
                               180.0, "mission progress to the end")
            seen["done"] = (done.current, done.total,
                            await until(mission.is_mission_finished, lambda f: f, 3.0, "mission finished"))
            seen["mode"] = await until(tel.flight_mode, lambda m: m is FlightMode.RETURN_TO_LAUNCH, 5.0, "Return")
            await action.disarm()

    try:
        asyncio.run(fly())
        reached = [m.seq for m in session.recorded("MISSION_ITEM_REACHED")]
        current = [m.seq for m in session.recorded("MISSION_CURRENT")]
        texts = session.statustexts()
    finally:
        session.stop()
    fields = ("seq", "frame", "command", "autocontinue", "x", "y", "mission_type")
    assert len(seen["downloaded"]) == len(items)
    for up, down in zip(items, seen["downloaded"]):
        assert all(getattr(up, f) == getattr(down, f) for f in fields), (up, down)
        assert all(same(getattr(up, f), getattr(down, f)) for f in ("param1", "param2", "param3", "param4", "z"))
    assert seen["done"] == (len(items), len(items), True)
    assert seen["mode"] is FlightMode.RETURN_TO_LAUNCH
    assert reached == [0, 1, 3, 4, 6] + [9, 10] * 4 + [12]
    assert "no camera/servo: skip 2" in texts and "mission complete: return" in texts
    order = dedup(current)
    assert order[:8] == [0, 1, 3, 4, 6, 9, 10, 9] and order.count(9) == 4  # the jump's block 4 times
