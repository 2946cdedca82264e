"""MAVSDK's Offboard plugin (PyPI ``mavsdk`` 4.x, asyncio) against the real
simulator and autopilot: PX4's OFFBOARD rules as MAVSDK meets them, a
position step, a velocity setpoint and a hold judged on the simulator's
truth (HIL_STATE_QUATERNION, relayed by the autopilot), and the failsafe
when the setpoints stop without ``offboard.stop()``.

What MAVSDK does (offboard_impl.cpp), and what the tests rely on:

* ``set_position_ned`` / ``set_velocity_ned`` / ... sends the setpoint at
  once and from then on resends the last one by itself every 50 ms of the
  wall clock (20 Hz), *before* ``start()`` too: that is how it meets PX4's
  rule that setpoints come at more than 2 Hz before OFFBOARD is entered;
* ``start()`` with no setpoint set is refused by MAVSDK itself
  (NO_SETPOINT_SET) and sends nothing, so the autopilot's own refusal
  (DO_SET_MODE answered MAV_RESULT_TEMPORARILY_REJECTED while no stream
  comes) is tested from the session's pymavlink link;
* PositionNedYaw and VelocityNedYaw always send their yaw (the type_mask
  ignores the yaw rate only); MAVSDK stops resending by itself if, more than
  3 s after ``start()``, a HEARTBEAT shows a main mode other than OFFBOARD;
* ``stop()`` asks for HOLD (AUTO / LOITER).

The stream is cut by destroying MAVSDK's instance, not by ``stop()``: the
autopilot then sees no setpoint for COM_OF_LOSS_T (1 s of the wall clock)
and enters COM_OBL_RC_ACT's mode (default position: POSCTL).  MAVSDK's
datagrams to the autopilot pass through a relay (tests/support/lossy_relay.py,
no impairments, in its own process) that counts them, which measures MAVSDK's
resend rate and shows that nothing more came after the destroy.

The vehicle starts 3 m deep, heading north, with sensor noise, in lockstep
paced to at most 5x real time; settling and holding are measured in
*simulation* time (the truth's time_usec).  Only the loss's lower bound,
which no load can shorten, is a wall-clock figure.
"""
from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

pytest.importorskip("mavsdk.asyncio", reason="MAVSDK 4.x not installed (pip install '.[test]')")

from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import (OffboardAsync, OffboardError, OffboardResult,  # noqa: E402
                                             PositionNedYaw, VelocityBodyYawspeed, VelocityNedYaw)
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode  # noqa: E402

from gcs_tools.flight_record import truth_pose  # noqa: E402
from uuv_core.mavlink.ctrl import CTRL_LAYOUT  # noqa: E402
from uuv_core.mavlink.link import mavlink  # noqa: E402
from uuv_core.mavlink.modes import Mode  # noqa: E402

from tests.hil.test_mavsdk import Recorder, assert_in_the_loop, connect, ground_station, until  # noqa: E402
from tests.support.hil_harness import HilSession, free_udp_port  # noqa: E402
from tests.support.lossy_relay import TO_CLIENT, LossyRelay  # noqa: E402

pytestmark = pytest.mark.hil

SIM_ARGS = ["--set", "hil.autopilot_timeout=10.0", "--max-speed", "5", "--set", "initial.pose=[0.0, 0.0, 3.0, 0.0]"]
#: the truth at 20 Hz of simulation time, CTRL (the demanded thrust) at 10 Hz, the target at 10 Hz (default)
AUTOPILOT_ARGS = ["--set", "failsafe.sensor_timeout=10.0", "--set", "telemetry.HIL_STATE_QUATERNION=20.0",
                  "--set", "telemetry.DEBUG_FLOAT_ARRAY=10.0"]
#: POSITION_TARGET_TYPEMASK of a position-only setpoint (velocity, acceleration, yaw rate ignored)
POSITION_ONLY = 0b0000_1001_1111_1000
TOLERANCE = 0.15  # m
SETTLE_BY = 20.0  # s of simulation time
STEP_SPAN = 30.0  # s of simulation time each position setpoint is watched
TURN_S = 6.0  # s of simulation time at 15 deg/s


class Session(HilSession):
    """A HilSession that also records POSITION_TARGET_LOCAL_NED (the target tracked)."""

    def _record(self, msg) -> None:
        if msg.get_type() == "POSITION_TARGET_LOCAL_NED":
            with self._lock:
                self.messages["POSITION_TARGET_LOCAL_NED"].append((time.monotonic(), msg))
        else:
            super()._record(msg)


@pytest.fixture
def vehicle(tmp_path):
    """The session, MAVSDK's port, and the relay MAVSDK's link passes through
    (the autopilot sends to the relay; the relay's client is the autopilot,
    so what MAVSDK sends is counted in the TO_CLIENT direction)."""
    port = free_udp_port()
    relay = LossyRelay(0, ("127.0.0.1", port), isolated=True, lifetime=600.0, name="mavsdk-relay")
    session = Session(tmp_path, noise=True, sim_args=SIM_ARGS,
                      autopilot_args=["--gcs", relay.address, *AUTOPILOT_ARGS])
    try:
        session.start()
        yield session, port, relay
    finally:
        session.stop()
        relay.close()


def from_mavsdk(relay: LossyRelay) -> int:
    """Datagrams MAVSDK has sent to the autopilot so far."""
    return relay.stats[TO_CLIENT].received


async def rate_from_mavsdk(relay: LossyRelay, seconds: float) -> float:
    """MAVSDK's datagrams per second of wall time over the next ``seconds``."""
    n0, t0 = from_mavsdk(relay), time.monotonic()
    await asyncio.sleep(seconds)
    return (from_mavsdk(relay) - n0) / (time.monotonic() - t0)


def truth_now(session) -> int:
    truth = session.recorded("HIL_STATE_QUATERNION")
    assert truth, "no HIL_STATE_QUATERNION from the autopilot"
    return int(truth[-1].time_usec)


async def sim_wait(session, seconds: float, until_true=None) -> tuple[int, int]:
    """Wait ``seconds`` of simulation time (or until ``until_true(pose)`` of
    the latest truth); the span's first and last truth times."""
    t0 = truth_now(session)
    deadline = time.monotonic() + 30.0 + seconds
    while time.monotonic() < deadline:
        await asyncio.sleep(0.05)
        msg = session.recorded("HIL_STATE_QUATERNION")[-1]
        now = int(msg.time_usec)
        if now >= t0 + seconds * 1e6 or (until_true and until_true(truth_pose(msg, session.origin)[0])):
            return t0, now
    raise AssertionError(f"{seconds} s of simulation time did not pass")


def track(session, t0: int, t1: int) -> tuple[np.ndarray, np.ndarray]:
    """Simulation times (s from t0) and true poses from t0 to t1."""
    truth = sorted((m for m in session.recorded("HIL_STATE_QUATERNION") if t0 <= int(m.time_usec) <= t1),
                   key=lambda m: int(m.time_usec))
    return (np.array([(int(m.time_usec) - t0) * 1e-6 for m in truth]),
            np.array([truth_pose(m, session.origin)[0] for m in truth]))


def settling(t: np.ndarray, p: np.ndarray, goal: np.ndarray) -> tuple[float, float, np.ndarray]:
    """(the time from which the error stays within TOLERANCE (inf: never),
    the largest error after it, the errors)."""
    error = np.linalg.norm(p[:, :3] - goal, axis=1)
    outside = np.flatnonzero(error >= TOLERANCE)
    if len(outside) == 0:
        return 0.0, float(error.max()), error
    k = outside[-1] + 1
    if k >= len(t):
        return math.inf, math.nan, error
    return float(t[k]), float(error[k:].max()), error


def modes_heard(session, t0: float, t1: float) -> list:
    """The modes the HEARTBEATs on the session's link reported between wall times t0 and t1, in order."""
    with session._lock:
        return [Mode.from_custom(hb.custom_mode) for t, hb in session.messages["HEARTBEAT"] if t0 <= t <= t1]


def peak_demand(session, t0: int, t1: int) -> float:
    ctrl = [m for m in session.recorded("DEBUG_FLOAT_ARRAY") if t0 <= int(m.time_usec) <= t1]
    assert len(ctrl) > 5 * (t1 - t0) * 1e-6, "CTRL not streamed"
    return max(float(np.max(np.abs(np.array(m.data)[CTRL_LAYOUT["T_demand"]]))) for m in ctrl)


def position_target(session):
    targets = session.recorded("POSITION_TARGET_LOCAL_NED")
    assert targets, "no POSITION_TARGET_LOCAL_NED"
    return targets[-1]


def test_offboard_is_refused_without_a_setpoint_stream_and_entered_with_one(vehicle):
    """MAVSDK's start() with no setpoint: NO_SETPOINT_SET from MAVSDK itself.
    DO_SET_MODE OFFBOARD from pymavlink with no setpoints, and with
    setpoints at 1 Hz: TEMPORARILY_REJECTED (1), the vehicle still in HOLD.
    A MAVSDK setpoint then start(): OFFBOARD; stop(): HOLD."""
    session, port, relay = vehicle
    seen: dict[str, object] = {}

    async def fly():
        async with ground_station() as mavsdk:
            system = await connect(mavsdk, port)
            tel, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            await until(tel.health, lambda h: h.is_armable, 30.0, "armable")
            await action.arm()
            await until(tel.armed, lambda a: a is True, 5.0, "armed")
            sent = from_mavsdk(relay)
            try:
                await offboard.start()
                seen["mavsdk_start"] = OffboardResult.SUCCESS
            except OffboardError as exc:
                seen["mavsdk_start"] = exc.result
            await asyncio.sleep(0.3)
            seen["mavsdk_sent"] = from_mavsdk(relay) - sent  # heartbeats at most
            seen["no_stream"] = session.link.set_mode(Mode.OFFBOARD)
            # a stream at 1 Hz of the wall clock, below PX4's 2 Hz
            here = await tel.position_velocity_ned()
            p = here.position
            slow = mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY, p.north_m, p.east_m, p.down_m,
                0, 0, 0, 0, 0, 0, 0.0, 0.0)
            for _ in range(3):
                session.link.send(slow)
                await asyncio.sleep(1.0)
            session.link.send(slow)
            await asyncio.sleep(0.1)
            seen["slow_stream"] = session.link.set_mode(Mode.OFFBOARD)
            seen["mode_refused"] = await tel.flight_mode()
            # MAVSDK's own stream: one setpoint set, resent by MAVSDK, then start()
            heading = (await tel.attitude_euler()).yaw_deg
            await offboard.set_position_ned(PositionNedYaw(p.north_m, p.east_m, p.down_m, heading))
            await asyncio.sleep(0.5)
            seen["mavsdk_start_2"] = await offboard.start()
            seen["mode_offboard"] = await until(tel.flight_mode, lambda m: m is FlightMode.OFFBOARD, 5.0,
                                                "OFFBOARD")
            seen["active"] = await offboard.is_active()
            await offboard.stop()
            seen["mode_stopped"] = await until(tel.flight_mode, lambda m: m is FlightMode.HOLD, 5.0, "HOLD")
            await action.disarm()

    asyncio.run(fly())
    texts = session.statustexts()
    refusals = [t for t in texts if "no setpoint stream" in t]
    print(f"\nMAVSDK start() without a setpoint: {seen['mavsdk_start'].name} ({seen['mavsdk_sent']} datagrams "
          f"from MAVSDK in the next 0.3 s); DO_SET_MODE OFFBOARD with no stream: {seen['no_stream']}, with "
          f"1 Hz setpoints: {seen['slow_stream']}; refusals said: {refusals}")
    assert seen["mavsdk_start"] is OffboardResult.NO_SETPOINT_SET
    assert len(refusals) == 2  # each refused DO_SET_MODE said why
    assert seen["mavsdk_sent"] <= 1  # nothing but perhaps a HEARTBEAT: no DO_SET_MODE went out
    assert seen["no_stream"] == mavlink.MAV_RESULT_TEMPORARILY_REJECTED == 1
    assert seen["slow_stream"] == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert seen["mode_refused"] is FlightMode.HOLD
    assert seen["mavsdk_start_2"] is OffboardResult.SUCCESS and seen["mode_offboard"] is FlightMode.OFFBOARD
    assert seen["active"] is True
    assert seen["mode_stopped"] is FlightMode.HOLD


def test_offboard_position_step_velocity_hold_and_loss_of_the_stream(vehicle):
    """From MAVSDK, in one flight:

    1. the current pose as the first setpoint, start(): OFFBOARD;
    2. a position 5 m north: within 0.15 m by 20 s of simulation time and
       held there to 30 s; POSITION_TARGET_LOCAL_NED on it;
    3. 0.3 m/s north (VelocityNedYaw) until 5 m further, at 0.3 m/s, then
       that point as a position setpoint: settled and held likewise;
    4. VelocityBodyYawspeed: 15 deg/s clockwise on the spot, then 0.3 m/s
       forward along the new heading, then a position hold there;
    5. MAVSDK destroyed, no stop(): OFFBOARD for COM_OF_LOSS_T more, then
       "offboard setpoints lost: position" and POSCTL, still holding.

    No demand beyond |T_bar| 1 throughout; MAVSDK resends at about 20 Hz."""
    session, port, relay = vehicle
    rec = Recorder()
    seen: dict[str, object] = {}
    spans: dict[str, tuple[int, int]] = {}

    async def fly():
        mavsdk = ground_station()
        try:
            system = await connect(mavsdk, port)
            tel, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            await until(tel.health, lambda h: h.is_armable, 30.0, "armable")
            rec.follow("flight_mode", tel.subscribe_flight_mode())
            await action.arm()
            await until(tel.armed, lambda a: a is True, 5.0, "armed")
            seen["rate_idle"] = await rate_from_mavsdk(relay, 2.0)

            # 1. the pose the vehicle is at, then start()
            here = (await tel.position_velocity_ned()).position
            heading = (await tel.attitude_euler()).yaw_deg
            start = np.array([here.north_m, here.east_m, here.down_m])
            seen["start"], seen["heading"] = start, heading
            await offboard.set_position_ned(PositionNedYaw(*start, heading))
            seen["rate_set"] = await rate_from_mavsdk(relay, 2.0)
            await offboard.start()
            seen["asked"] = time.monotonic()
            await until(tel.flight_mode, lambda m: m is FlightMode.OFFBOARD, 5.0, "OFFBOARD")

            # 2. 5 m north
            goal1 = start + [5.0, 0.0, 0.0]
            seen["goal1"] = goal1
            await offboard.set_position_ned(PositionNedYaw(*goal1, heading))
            spans["step"] = await sim_wait(session, STEP_SPAN)
            seen["target1"] = position_target(session)

            # 3. 0.3 m/s north until 5 m further on, then a position hold there
            goal2 = goal1 + [5.0, 0.0, 0.0]
            seen["goal2"] = goal2
            await offboard.set_velocity_ned(VelocityNedYaw(0.3, 0.0, 0.0, heading))
            spans["velocity"] = await sim_wait(session, 40.0, until_true=lambda p: p[0] >= goal2[0])
            await offboard.set_position_ned(PositionNedYaw(*goal2, heading))
            spans["hold"] = await sim_wait(session, STEP_SPAN)
            seen["target2"] = position_target(session)
            seen["rate_flying"] = await rate_from_mavsdk(relay, 1.0)

            # 4. body frame: 15 deg/s clockwise on the spot, then 0.3 m/s forward along the new heading,
            # then a position hold where MAVSDK's telemetry (the estimate) says the vehicle is
            await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 15.0))
            spans["turn"] = await sim_wait(session, TURN_S)
            await offboard.set_velocity_body(VelocityBodyYawspeed(0.3, 0.0, 0.0, 0.0))
            spans["body"] = await sim_wait(session, 10.0)
            here = (await tel.position_velocity_ned()).position
            yaw = (await tel.attitude_euler()).yaw_deg
            seen["goal3"] = goal3 = np.array([here.north_m, here.east_m, here.down_m])
            await offboard.set_position_ned(PositionNedYaw(*goal3, yaw))
            spans["hold3"] = await sim_wait(session, 15.0)

            # 5. the stream stops: MAVSDK destroyed, offboard.stop() never called
            await rec.stop()
            seen["mavsdk_modes"] = set(rec.between("flight_mode", seen["asked"] + 0.5, time.monotonic()))
        finally:
            seen["sent_before"] = from_mavsdk(relay)
            seen["closed"] = time.monotonic()
            seen["closed_us"] = truth_now(session)
            mavsdk.destroy()

    asyncio.run(fly())
    closed = seen["closed"]
    time.sleep(0.2)  # what MAVSDK sent just before its destroy has passed the relay
    seen["sent_settled"] = from_mavsdk(relay)
    lost_at = session.wait_statustext("offboard setpoints lost", 15.0, since=closed)
    assert lost_at is not None, f"no loss said: {session.statustexts(closed)}"
    time.sleep(0.5)  # a HEARTBEAT of the new mode (sent at once on a mode change)
    seen["sent_after"] = from_mavsdk(relay)

    async def after_loss():
        return await sim_wait(session, 10.0)

    spans["lost"] = (seen["closed_us"], asyncio.run(after_loss())[1])
    assert session.link.arm(False) == 0
    assert_in_the_loop(session)

    # 2. the step
    t, p = track(session, *spans["step"])
    settle1, after1, error1 = settling(t, p, seen["goal1"])
    target1 = seen["target1"]
    # 3. the velocity leg (its speed over its last 5 s) and the hold at its end
    tv, pv = track(session, *spans["velocity"])
    last = tv >= tv[-1] - 5.0
    speed = (pv[last][-1, 0] - pv[last][0, 0]) / (tv[last][-1] - tv[last][0])
    off_line = float(np.max(np.abs(pv[:, 1] - seen["goal1"][1])))
    depth_leg = float(np.max(np.abs(pv[:, 2] - seen["goal1"][2])))
    t2, p2 = track(session, *spans["hold"])
    settle2, after2, error2 = settling(t2, p2, seen["goal2"])
    target2 = seen["target2"]
    # 4. the body-frame legs
    _, pt = track(session, *spans["turn"])
    turned = math.degrees(np.unwrap(pt[:, 3])[-1] - pt[0, 3])
    turn_drift = float(np.max(np.linalg.norm(pt[:, :2] - pt[0, :2], axis=1)))
    _, pb = track(session, *spans["body"])
    moved = pb[-1, :2] - pb[0, :2]
    bearing = math.degrees(math.atan2(moved[1], moved[0]))
    heading_end = math.degrees(pb[-1, 3])
    t3, p3 = track(session, *spans["hold3"])
    error3 = np.linalg.norm(p3[:, :3] - seen["goal3"], axis=1)
    # 5. the loss: modes heard, the hold through it
    tl, pl = track(session, *spans["lost"])
    error_lost = np.linalg.norm(pl[:, :3] - seen["goal3"], axis=1)
    before_loss = modes_heard(session, seen["asked"] + 0.5, lost_at - 0.05)
    after_loss_modes = modes_heard(session, lost_at, lost_at + 0.6)
    lost_texts = [x for x in session.statustexts(closed) if "offboard setpoints lost" in x]
    demand = peak_demand(session, spans["step"][0], spans["lost"][1])
    setpoint_rate = seen["rate_set"] - seen["rate_idle"]

    print(f"\nMAVSDK -> autopilot: {seen['rate_idle']:.1f} datagrams/s before any setpoint, "
          f"{seen['rate_set']:.1f}/s once one is set (before start()), {seen['rate_flying']:.1f}/s in OFFBOARD; "
          f"setpoints at {setpoint_rate:.1f} Hz of the wall clock")
    print(f"step 5 m north: within {TOLERANCE} m from {settle1:.2f} s of simulation, then at most {after1:.3f} m "
          f"(final {error1[-1]:.3f} m); POSITION_TARGET_LOCAL_NED "
          f"[{target1.x:.3f} {target1.y:.3f} {target1.z:.3f}] for {np.round(seen['goal1'], 3)}")
    print(f"velocity 0.3 m/s north: {tv[-1]:.1f} s of simulation for 5 m, {speed:.3f} m/s over its last 5 s, "
          f"at most {off_line:.3f} m east of the line, depth within {depth_leg:.3f} m")
    print(f"hold after it: within {TOLERANCE} m from {settle2:.2f} s, then at most {after2:.3f} m "
          f"(peak {error2.max():.3f} m at {t2[np.argmax(error2)]:.1f} s: the overshoot of the stop from 0.3 m/s); "
          f"POSITION_TARGET_LOCAL_NED "
          f"[{target2.x:.3f} {target2.y:.3f} {target2.z:.3f}]")
    print(f"body frame: turned {turned:+.1f} deg in {TURN_S} s at 15 deg/s, at most {turn_drift:.3f} m from where "
          f"it began; forward 0.3 m/s: {np.hypot(*moved):.2f} m in 10 s, bearing {bearing:.1f} deg for heading "
          f"{heading_end:.1f} deg; the hold after it within {error3[t3 >= 5.0].max():.3f} m from 5 s")
    print(f"loss: said {lost_at - closed:.2f} s of wall time after MAVSDK was destroyed ({lost_texts}); "
          f"HEARTBEAT modes before {sorted({m.name for m in before_loss})}, after "
          f"{sorted({m.name for m in after_loss_modes})}; MAVSDK sent {seen['sent_after'] - seen['sent_settled']} "
          f"datagrams from 0.2 s after its destroy ({seen['sent_settled'] - seen['sent_before']} in flight); "
          f"held within {error_lost.max():.3f} m over {tl[-1]:.1f} s of simulation "
          f"from the destroy; peak |T_bar| {demand:.3f}; MAVSDK flight_mode "
          f"{sorted(m.name for m in seen['mavsdk_modes'])}")

    # MAVSDK's resending: PX4's more than 2 Hz, from the setpoint on, before and after start()
    assert setpoint_rate > 10.0 and seen["rate_flying"] - seen["rate_idle"] > 10.0
    assert 2.0 < seen["start"][2] < 3.5, f"not submerged: {seen['start']}"
    # the step
    assert settle1 < SETTLE_BY and t[-1] >= STEP_SPAN - 0.1 and error1[t >= t[-1] - 5.0].max() < 0.1
    assert np.allclose([target1.x, target1.y, target1.z], seen["goal1"], atol=0.05)
    assert abs(math.degrees(p[-1, 3]) - seen["heading"]) < 3.0
    # the velocity leg: at its speed, along the line, at its depth
    assert speed == pytest.approx(0.3, abs=0.03) and off_line < TOLERANCE and depth_leg < 0.1
    assert pv[-1, 0] >= seen["goal2"][0] and tv[-1] < 40.0  # it got there on the velocity setpoint
    # the hold
    assert settle2 < SETTLE_BY and t2[-1] >= STEP_SPAN - 0.1 and error2[t2 >= t2[-1] - 5.0].max() < 0.1
    # the body frame: a clockwise turn on the spot, then forward along the heading, then held
    assert 60.0 < turned < 100.0 and turn_drift < TOLERANCE
    assert 2.2 < np.hypot(*moved) < 3.2 and abs((bearing - heading_end + 180.0) % 360.0 - 180.0) < 5.0
    assert error3[t3 >= 5.0].max() < TOLERANCE
    assert np.allclose([target2.x, target2.y, target2.z], seen["goal2"], atol=0.05)
    # the loss: OFFBOARD until then, then COM_OBL_RC_ACT's POSCTL, not before COM_OF_LOSS_T
    assert seen["mavsdk_modes"] == {FlightMode.OFFBOARD}
    assert before_loss and set(before_loss) == {Mode.OFFBOARD}
    assert after_loss_modes and set(after_loss_modes) == {Mode.POSITION}
    assert lost_texts == ["offboard setpoints lost: position"]
    # COM_OF_LOSS_T is 1 s of the wall clock after the last setpoint, which MAVSDK sent at most 50 ms
    # before its destroy (0.3 s allowed for a stalled sender): a lower bound no load can break
    assert lost_at - closed >= 0.7
    assert seen["sent_after"] - seen["sent_settled"] == 0
    assert tl[-1] >= 10.0 and error_lost.max() < TOLERANCE
    assert demand <= 1.0
