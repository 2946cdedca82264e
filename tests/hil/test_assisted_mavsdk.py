"""MAVSDK's ManualControl plugin (PyPI ``mavsdk`` 4.x, asyncio) flies the
pilot-assisted modes against the real simulator and autopilot:
``start_position_control`` (PX4 POSCTL) and ``start_altitude_control`` (PX4
ALTCTL), each sent by MAVSDK as MAV_CMD_DO_SET_MODE with PX4's main mode,
judged on the simulator's truth (HIL_STATE_QUATERNION, relayed by the
autopilot) and on what MAVSDK's telemetry shows.

What MAVSDK does (manual_control_impl.cpp): ``set_manual_control_input(x,
y, z, r)`` sends one MANUAL_CONTROL per call (x, y, r in [-1, 1] and z in
[0, 1], each times 1000, so z = 0.5 is neutral) and never resends it, so the
test sends it every 50 ms of wall time (the autopilot's COM_RC_LOSS_T is 1 s
of the wall clock); ``start_position_control`` and
``start_altitude_control`` are refused by MAVSDK itself, with INPUT_NOT_SET
and nothing sent, until one input has been set.

In Position (autopilot/modes/position.py) the sticks command the shaped
reference's body velocity (MAN_VEL_XY 0.5 m/s), vertical speed (MAN_VEL_Z
0.3 m/s up for z = 1) and yaw rate (MAN_YAW_MAX 30 deg/s clockwise for
r = 1); centred sticks hold the position.  In Altitude the depth and heading
are held and x and y a body velocity with no position kept.

The vehicle starts 3 m deep, heading north, in lockstep paced to at most 5x
real time.  Every span is measured in *simulation* time (the truth's
time_usec); nothing is asserted on the wall clock.
"""
from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

pytest.importorskip("mavsdk.asyncio", reason="MAVSDK 4.x not installed (pip install '.[test]')")

from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.manual_control import ManualControlAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.manual_control import ManualControlError, ManualControlResult  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode  # noqa: E402

from gcs_tools.flight_record import truth_pose  # noqa: E402
from uuv_core.mavlink.ctrl import CTRL_LAYOUT  # noqa: E402
from uuv_core.mavlink.modes import Mode  # noqa: E402

from tests.hil.test_mavsdk import Recorder, assert_in_the_loop, connect, ground_station, until  # noqa: E402
from tests.support.hil_harness import HilSession, free_udp_port  # noqa: E402

pytestmark = pytest.mark.hil

#: lockstep that waits out a loaded machine, at most 5x real time, 3 m deep, heading north
SIM_ARGS = ["--set", "hil.autopilot_timeout=10.0", "--max-speed", "5", "--set", "initial.pose=[0.0, 0.0, 3.0, 0.0]"]
#: the truth at 20 Hz of simulation time; CTRL (the demanded thrust) at 10 Hz
AUTOPILOT_ARGS = ["--set", "failsafe.sensor_timeout=10.0", "--set", "telemetry.HIL_STATE_QUATERNION=20.0",
                  "--set", "telemetry.DEBUG_FLOAT_ARRAY=10.0"]
CENTRE = (0.0, 0.0, 0.5, 0.0)
#: simulated seconds: the settling after the mode change, the centred hold, each stick, the stop after it
SETTLE, HOLD, STICK, STOP = 5.0, 40.0, 6.0, 4.0


@pytest.fixture
def vehicle(tmp_path):
    port = free_udp_port()
    session = HilSession(tmp_path, noise=True, sim_args=SIM_ARGS,
                         autopilot_args=["--gcs", f"127.0.0.1:{port}", *AUTOPILOT_ARGS]).start()
    yield session, port
    session.stop()


def latest_truth(session):
    truth = session.recorded("HIL_STATE_QUATERNION")
    return truth[-1] if truth else None


class Sticks:
    """The pilot: MAVSDK's ManualControl, resent every 50 ms of wall time,
    each stick held for a span of simulation time."""

    def __init__(self, session, manual: ManualControlAsync):
        self.session, self.manual = session, manual
        #: name -> (first, last) truth time_usec of the span
        self.spans: dict[str, tuple[int, int]] = {}

    async def truth_now(self) -> int:
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            msg = latest_truth(self.session)
            if msg is not None:
                return int(msg.time_usec)
            await asyncio.sleep(0.05)
        raise AssertionError("no HIL_STATE_QUATERNION from the autopilot")

    async def hold(self, name: str, sticks: tuple[float, float, float, float], span: float) -> None:
        await self.manual.set_manual_control_input(*sticks)
        t0 = await self.truth_now()
        deadline = time.monotonic() + 30.0 + span  # a stalled loop fails the test, not the wait
        while time.monotonic() < deadline:
            await self.manual.set_manual_control_input(*sticks)
            await asyncio.sleep(0.05)
            now = await self.truth_now()
            if now >= t0 + span * 1e6:
                self.spans[name] = (t0, now)
                return
        raise AssertionError(f"{name}: {span} s of simulation time did not pass")


def poses(session, t0: int, t1: int) -> tuple[np.ndarray, np.ndarray]:
    """Simulation times (s from t0) and true poses from t0 to t1, the heading unwrapped."""
    truth = sorted((m for m in session.recorded("HIL_STATE_QUATERNION") if t0 <= int(m.time_usec) <= t1),
                   key=lambda m: int(m.time_usec))
    t = np.array([(int(m.time_usec) - t0) * 1e-6 for m in truth])
    p = np.array([truth_pose(m, session.origin)[0] for m in truth])
    p[:, 3] = np.unwrap(p[:, 3])
    return t, p


def peak_demand(session, t0: int, t1: int) -> float:
    ctrl = [m for m in session.recorded("DEBUG_FLOAT_ARRAY") if t0 <= int(m.time_usec) <= t1]
    assert len(ctrl) > 5 * (t1 - t0) * 1e-6, "CTRL not streamed"
    return max(float(np.max(np.abs(np.array(m.data)[CTRL_LAYOUT["T_demand"]]))) for m in ctrl)


def modes_heard(session, t0: float, t1: float) -> set:
    """The modes the HEARTBEATs on the session's own link reported between
    wall times ``t0`` and ``t1`` (when they arrived)."""
    with session._lock:
        return {Mode.from_custom(hb.custom_mode) for t, hb in session.messages["HEARTBEAT"] if t0 <= t <= t1}


async def arm_in(tel, action, manual, start, wanted: FlightMode) -> float:
    """Centred sticks, arm, then MAVSDK's start_*_control: the wall time the mode was asked for."""
    await manual.set_manual_control_input(*CENTRE)
    await action.arm()
    await until(tel.armed, lambda a: a is True, 5.0, "armed")
    asked = time.monotonic()
    await start()
    await until(tel.flight_mode, lambda m: m is wanted, 5.0, wanted.name)
    return asked


def test_position_control_holds_centred_and_each_stick_moves_the_vehicle_its_way(vehicle):
    """POSCTL from MAVSDK: centred sticks hold the position within 0.15 m over
    40 s of simulation time; then z = 1 rises, z = 0 dives, x = 1 goes ahead
    along the heading, y = 1 to the right, r = 1 turns clockwise, each from
    the pose the stick before left and ending with centred sticks; MAVSDK's
    flight_mode shows POSCTL throughout, no demand beyond |T_bar| 1."""
    session, port = vehicle
    rec = Recorder()
    seen: dict[str, object] = {}

    async def fly():
        async with ground_station() as mavsdk:
            system = await connect(mavsdk, port)
            tel, action, manual = TelemetryAsync(system), ActionAsync(system), ManualControlAsync(system)
            await until(tel.health, lambda h: h.is_armable, 30.0, "armable")
            rec.follow("flight_mode", tel.subscribe_flight_mode())
            # MAVSDK refuses the mode itself before any input has been set (nothing is sent)
            try:
                await manual.start_position_control()
                seen["no_input"] = ManualControlResult.SUCCESS
            except ManualControlError as exc:
                seen["no_input"] = exc.result
            seen["mode_before"] = await tel.flight_mode()
            sticks = Sticks(session, manual)
            seen["asked"] = await arm_in(tel, action, manual, manual.start_position_control,
                                         FlightMode.POSCTL)
            try:
                await sticks.hold("settle", CENTRE, SETTLE)
                await sticks.hold("hold", CENTRE, HOLD)
                for name, stick in (("up", (0.0, 0.0, 1.0, 0.0)), ("down", (0.0, 0.0, 0.0, 0.0)),
                                    ("forward", (1.0, 0.0, 0.5, 0.0)), ("right", (0.0, 1.0, 0.5, 0.0)),
                                    ("clockwise", (0.0, 0.0, 0.5, 1.0))):
                    await sticks.hold(name, stick, STICK)
                    await sticks.hold(f"{name} stop", CENTRE, STOP)
                seen["mode_end"] = await tel.flight_mode()
                seen["end"] = time.monotonic()
            finally:
                await rec.stop()
                await action.disarm()
            seen["spans"] = sticks.spans

    asyncio.run(fly())
    assert_in_the_loop(session)
    spans = seen["spans"]

    # the centred hold: within 0.15 m of where it was at the span's start
    t, hold = poses(session, *spans["hold"])
    error = np.linalg.norm(hold[:, :3] - hold[0, :3], axis=1)
    drift = np.degrees(np.max(np.abs(hold[:, 3] - hold[0, 3])))
    print(f"\nPOSCTL centred: {t[-1]:.1f} s of simulation, max {error.max():.4f} m from the captured "
          f"position (RMS {np.sqrt(np.mean(error ** 2)):.4f} m), heading within {drift:.3f} deg")

    moves = {}
    for name in ("up", "down", "forward", "right", "clockwise"):
        t0, _ = spans[name]
        _, t1 = spans[f"{name} stop"]
        _, p = poses(session, t0, t1)
        moves[name] = (p[0], p[-1] - p[0])
        a, d = moves[name]
        print(f"{name:9s} from [{a[0]:+6.2f} {a[1]:+6.2f} {a[2]:5.2f} m {math.degrees(a[3]):+6.1f} deg]: "
              f"dN {d[0]:+.3f} dE {d[1]:+.3f} ddepth {d[2]:+.3f} m dpsi {math.degrees(d[3]):+7.2f} deg")
    t_all0, t_all1 = spans["settle"][0], spans["clockwise stop"][1]
    demand = peak_demand(session, t_all0, t_all1)
    modes = set(rec.between("flight_mode", seen["asked"] + 0.5, seen["end"]))
    print(f"peak |T_bar| {demand:.3f}; MAVSDK flight_mode {sorted(m.name for m in modes)}; "
          f"before any input start_position_control: {seen['no_input'].name}")

    assert seen["no_input"] is ManualControlResult.INPUT_NOT_SET
    assert seen["mode_before"] is FlightMode.HOLD
    assert 2.0 < hold[0, 2] < 3.5, f"not submerged: depth {hold[0, 2]:.2f} m"
    assert t[-1] >= HOLD - 0.1 and len(t) > 15 * HOLD
    assert error.max() < 0.15 and drift < 3.0
    # z = 1 up at MAN_VEL_Z (0.3 m/s), z = 0 down, horizontally held
    (_, up), (_, down) = moves["up"], moves["down"]
    assert up[2] < -1.2 and down[2] > 1.2, (up[2], down[2])
    assert np.hypot(up[0], up[1]) < 0.15 and np.hypot(down[0], down[1]) < 0.15
    # x = 1 ahead along the heading at MAN_VEL_XY (0.5 m/s), y = 1 to the right, depth and heading held
    for name, along, across in (("forward", 0.0, math.pi / 2), ("right", math.pi / 2, 0.0)):
        a, d = moves[name]
        ahead = d[0] * math.cos(a[3] + along) + d[1] * math.sin(a[3] + along)
        aside = -d[0] * math.sin(a[3] + along) + d[1] * math.cos(a[3] + along)
        assert ahead > 2.5 and abs(aside) < 0.1 * ahead, (name, ahead, aside)
        assert abs(d[2]) < 0.1 and abs(math.degrees(d[3])) < 2.0, (name, d)
    # r = 1 clockwise seen from above (the heading increases) at MAN_YAW_MAX, turning on the spot
    _, turn = moves["clockwise"]
    assert math.degrees(turn[3]) > 120.0 and np.hypot(turn[0], turn[1]) < 0.15 and abs(turn[2]) < 0.1
    assert demand <= 1.0
    # MAVSDK's telemetry and the HEARTBEAT: the mode flown is POSCTL, never left
    assert modes == {FlightMode.POSCTL} and seen["mode_end"] is FlightMode.POSCTL
    assert modes_heard(session, seen["asked"] + 0.5, seen["end"]) == {Mode.POSITION}


def test_altitude_control_holds_depth_at_three_quarter_forward_stick(vehicle):
    """ALTCTL from MAVSDK at x = 0.75: the depth held within 0.1 m of its
    value when the stick went forward while the vehicle goes ahead at three
    quarters of MAN_VEL_XY (after the 5 % deadzone) along its heading;
    MAVSDK's flight_mode shows ALTCTL throughout."""
    session, port = vehicle
    rec = Recorder()
    seen: dict[str, object] = {}
    span = 30.0

    async def fly():
        async with ground_station() as mavsdk:
            system = await connect(mavsdk, port)
            tel, action, manual = TelemetryAsync(system), ActionAsync(system), ManualControlAsync(system)
            await until(tel.health, lambda h: h.is_armable, 30.0, "armable")
            rec.follow("flight_mode", tel.subscribe_flight_mode())
            sticks = Sticks(session, manual)
            seen["asked"] = await arm_in(tel, action, manual, manual.start_altitude_control,
                                         FlightMode.ALTCTL)
            try:
                await sticks.hold("settle", CENTRE, SETTLE)
                await sticks.hold("forward", (0.75, 0.0, 0.5, 0.0), span)
                seen["mode_end"] = await tel.flight_mode()
                seen["end"] = time.monotonic()
            finally:
                await rec.stop()
                await action.disarm()
            seen["spans"] = sticks.spans

    asyncio.run(fly())
    assert_in_the_loop(session)
    t, p = poses(session, *seen["spans"]["forward"])
    depth_error = np.abs(p[:, 2] - p[0, 2])
    d = p[-1] - p[0]
    ahead = d[0] * math.cos(p[0, 3]) + d[1] * math.sin(p[0, 3])
    aside = -d[0] * math.sin(p[0, 3]) + d[1] * math.cos(p[0, 3])
    last = t >= t[-1] - 10.0
    speed = (p[last][-1, 0] - p[last][0, 0]) / (t[last][-1] - t[last][0])
    drift = np.degrees(np.max(np.abs(p[:, 3] - p[0, 3])))
    modes = set(rec.between("flight_mode", seen["asked"] + 0.5, seen["end"]))
    demand = peak_demand(session, *seen["spans"]["forward"])
    expected = (0.75 - 0.05) / 0.95 * 0.5  # the deadzone taken off, times MAN_VEL_XY
    print(f"\nALTCTL x = 0.75 for {t[-1]:.1f} s of simulation from depth {p[0, 2]:.3f} m: depth within "
          f"{depth_error.max():.4f} m, {ahead:.2f} m ahead ({aside:+.3f} m aside), speed over the last 10 s "
          f"{speed:.3f} m/s (stick {expected:.3f}), heading within {drift:.3f} deg, peak |T_bar| {demand:.3f}; "
          f"MAVSDK flight_mode {sorted(m.name for m in modes)}")

    assert 2.0 < p[0, 2] < 3.5, f"not submerged: depth {p[0, 2]:.2f} m"
    assert t[-1] >= span - 0.1 and len(t) > 15 * span
    assert depth_error.max() < 0.1
    assert ahead > 9.0 and abs(aside) < 0.1 * ahead and drift < 3.0
    assert speed == pytest.approx(expected, abs=0.03)
    assert demand <= 1.0
    assert modes == {FlightMode.ALTCTL} and seen["mode_end"] is FlightMode.ALTCTL
    assert modes_heard(session, seen["asked"] + 0.5, seen["end"]) == {Mode.ALTITUDE}
