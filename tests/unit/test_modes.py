"""The flight modes (autopilot/modes, issue #22 parts 1, 3 and 4) flown by
the autopilot's core on the simulator library in lockstep
(studies.closed_loop.AutopilotLoop), with the paper's sensor noise and the
default controller, scored on the true pose.  MANUAL_CONTROL and the
setpoints are packed and parsed by pymavlink, as on the wire; the core's
wall clock is the simulation's here, so the stick and setpoint timeouts run
on it.

The goals of the issue: centred sticks in Position hold within 0.15 m for
60 s in still water and within 0.3 m in a 0.1 m/s current; Altitude holds
its depth within 0.1 m at half forward stick; an Offboard 5 m step settles
within 0.15 m in 20 s with no demand over |T_bar| 1.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot import telemetry
from autopilot.modes import MODES
from autopilot.offboard import resolve
from autopilot.setpoint_shaper import Limits, SetpointShaper
from studies.closed_loop import DT, AutopilotLoop
from uuv_core.mavlink.link import mavlink as M
from uuv_core.mavlink.modes import ARDUSUB_MODES, Mode

#: submerged 3 m, heading north, so that rising and diving both show
START = "initial.pose=[0.0, 0.0, 3.0, 0.0]"
EAST_CURRENT = ("current.speed=0.1", "current.direction=90")
#: POSITION_TARGET_TYPEMASK: position only (velocity, acceleration, yaw rate ignored)
POSITION_ONLY = 0b0000_1001_1111_1000
#: velocity and yaw rate only
VELOCITY_ONLY = 0b0000_0101_1100_0111


def wire(msg):
    """``msg`` packed as QGroundControl (255, 190) sends it and parsed back."""
    encoder = M.MAVLink(None, srcSystem=255, srcComponent=190)
    return M.MAVLink(None).decode(bytearray(msg.pack(encoder)))


class Pilot:
    """An armed vehicle at START, with the sticks and setpoints a ground
    station sends, resent every 0.1 s of the (simulation = wall) clock."""

    def __init__(self, sim=(), overrides=()):
        self.loop = AutopilotLoop(noise=True, overrides=tuple(overrides), sim_overrides=(START, *sim))
        self.core = self.loop.core
        self.loop.run(25)
        assert self.core.commander.arm(True)[0] == M.MAV_RESULT_ACCEPTED, self.loop.texts
        self.stick = (0, 0, 500, 0)
        self.setpoint = None

    def mode(self, mode: Mode) -> int:
        return self.core.commander.set_mode_request(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode.custom_mode)[0]

    def send(self):
        if self.stick is not None:
            self.core.handle_gcs(wire(M.MAVLink_manual_control_message(1, *self.stick, 0)))
        if self.setpoint is not None:
            self.core.handle_gcs(wire(self.setpoint))

    def fly(self, seconds: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """(true pose, demanded thrust) per step."""
        rows = []
        for _ in range(round(seconds / DT)):
            if self.loop.k % 5 == 0:
                self.send()
            self.loop.run(1)
            rows.append((self.loop.vehicle.p.copy(), self.core.state.T_demand.copy()))
        return rows

    def local(self, x, y, z, yaw=0.0, mask=POSITION_ONLY, frame=M.MAV_FRAME_LOCAL_NED, v=(0.0, 0.0, 0.0),
              yaw_rate=0.0):
        self.setpoint = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, x, y, z, *v,
                                                                        0, 0, 0, yaw, yaw_rate)


def peak(rows) -> float:
    return max(float(np.max(np.abs(T))) for _, T in rows)


# -- the table ---------------------------------------------------------------------
def test_every_mode_has_one_class_and_the_heartbeat_reports_the_mode_flown():
    assert set(MODES) == set(Mode)
    assert all(cls.mode is mode for mode, cls in MODES.items())
    for mode in Mode:
        main, sub = mode.value
        assert Mode.from_px4(main, sub) is mode and Mode.from_custom(mode.custom_mode) is mode
    # ArduSub's numbers (pymavlink's mode_mapping_sub) name the modes that mean the same
    assert {n: m.name for n, m in ARDUSUB_MODES.items()} == {
        0: "STABILIZED", 2: "ALTITUDE", 3: "MISSION", 4: "OFFBOARD", 9: "SURFACE", 16: "POSITION", 19: "MANUAL"}
    assert Mode.from_px4(5, 0) is None  # ACRO: not flown
    pilot = Pilot()
    for mode, flags in ((Mode.POSITION, M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED),
                        (Mode.ALTITUDE, M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED),
                        (Mode.STABILIZED, M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED),
                        (Mode.MANUAL, M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)):
        assert pilot.mode(mode) == M.MAV_RESULT_ACCEPTED
        pilot.fly(0.2)
        hb = telemetry.heartbeat(pilot.core.telemetry.snapshot())
        assert hb.custom_mode == mode.custom_mode  # the mode flown, not a stand-in
        assert hb.base_mode & 0x5C == flags, (mode, hb.base_mode)


# -- Position ------------------------------------------------------------------------
@pytest.mark.parametrize("current,bound", [((), 0.15), (EAST_CURRENT, 0.3)])
def test_position_holds_with_centred_sticks(current, bound):
    pilot = Pilot(sim=current)
    assert pilot.mode(Mode.POSITION) == M.MAV_RESULT_ACCEPTED
    pilot.fly(10.0)  # settle into the hold
    captured = pilot.loop.vehicle.p.copy()
    rows = pilot.fly(60.0)
    error = max(float(np.linalg.norm(p[:3] - captured[:3])) for p, _ in rows)
    print(f"position hold {current or 'still water'}: max {error:.3f} m")
    assert error < bound
    assert pilot.core.state.mode is Mode.POSITION


@pytest.mark.parametrize("mode", [Mode.POSITION, Mode.ALTITUDE])
def test_assisted_sticks_move_the_vehicle_the_way_ardusub_and_px4_do(mode):
    """x forward, y right, z up (MAVSDK z = 1), r clockwise; each stick at
    full for 8 s, from the pose the one before left, heading north."""
    pilot = Pilot()
    assert pilot.mode(mode) == M.MAV_RESULT_ACCEPTED
    pilot.fly(2.0)
    moves = {}
    for name, stick in (("forward", (1000, 0, 500, 0)), ("right", (0, 1000, 500, 0)), ("up", (0, 0, 1000, 0)),
                        ("down", (0, 0, 0, 0)), ("clockwise", (0, 0, 500, 1000))):
        before = pilot.loop.vehicle.p.copy()
        pilot.stick = stick
        rows = pilot.fly(8.0)
        pilot.stick = (0, 0, 500, 0)
        rows += pilot.fly(4.0)
        moves[name] = rows[-1][0] - before
        assert peak(rows) <= 1.0
    print({k: np.round(v, 2) for k, v in moves.items()})
    # full stick is MAN_VEL_XY 0.5 m/s (MAN_VEL_Z 0.3, MAN_YAW_MAX 30 deg/s), ramped at MAN_ACC
    assert moves["forward"][0] > 3.0 and abs(moves["forward"][1]) < 0.2
    assert moves["right"][1] > 3.0 and abs(moves["right"][0]) < 0.2
    assert moves["up"][2] < -1.8 and moves["down"][2] > 1.8
    assert math.degrees(moves["clockwise"][3]) > 150.0
    assert all(abs(moves[k][2]) < 0.1 for k in ("forward", "right", "clockwise"))


# -- Altitude ------------------------------------------------------------------------
def test_altitude_holds_depth_at_half_forward_stick():
    pilot = Pilot()
    assert pilot.mode(Mode.ALTITUDE) == M.MAV_RESULT_ACCEPTED
    pilot.fly(5.0)
    depth = pilot.loop.vehicle.p[2]
    pilot.stick = (500, 0, 500, 0)
    rows = pilot.fly(40.0)
    error = max(abs(float(p[2] - depth)) for p, _ in rows)
    north = rows[-1][0][0] - rows[0][0][0]
    print(f"altitude hold at half stick: depth within {error:.3f} m over {north:.1f} m forward")
    assert error < 0.1
    assert north > 8.0  # half of MAN_VEL_XY for most of 40 s


def test_stabilized_sticks_move_the_vehicle_the_way_ardusub_and_px4_do():
    """Forces from x, y, z, compared with centred sticks (the Falcon floats:
    centred, it rises); r a clockwise turn."""
    moves = {}
    for name, stick in (("centred", (0, 0, 500, 0)), ("forward", (800, 0, 500, 0)), ("right", (0, 800, 500, 0)),
                        ("up", (0, 0, 1000, 0)), ("down", (0, 0, 0, 0)), ("clockwise", (0, 0, 500, 500))):
        pilot = Pilot()
        assert pilot.mode(Mode.STABILIZED) == M.MAV_RESULT_ACCEPTED
        pilot.stick = stick
        rows = pilot.fly(6.0)
        moves[name] = rows[-1][0] - rows[0][0]
        assert peak(rows) <= 1.0
    print({k: np.round(v, 2) for k, v in moves.items()})
    assert moves["forward"][0] > 1.0 + moves["centred"][0] and abs(moves["forward"][1]) < 0.2
    assert moves["right"][1] > 1.0 + moves["centred"][1]
    assert moves["up"][2] < moves["centred"][2] - 0.5 and moves["down"][2] > moves["centred"][2] + 0.5
    assert math.degrees(moves["clockwise"][3]) > 45.0
    assert all(abs(math.degrees(moves[k][3])) < 3.0 for k in ("centred", "forward", "up", "down"))


# -- Stabilized ------------------------------------------------------------------------
def test_stabilized_holds_heading_and_turns_at_the_yaw_rate():
    pilot = Pilot()
    assert pilot.mode(Mode.STABILIZED) == M.MAV_RESULT_ACCEPTED
    pilot.stick = (600, 0, 500, 0)  # surge force, no yaw
    rows = pilot.fly(15.0)
    drift = max(abs(math.degrees(p[3] - rows[0][0][3])) for p, _ in rows)
    assert drift < 2.0 and rows[-1][0][0] - rows[0][0][0] > 3.0
    pilot.stick = (0, 0, 500, 1000)  # full clockwise: MAN_YAW_MAX
    rows = pilot.fly(10.0)
    turned = math.degrees(np.unwrap([p[3] for p, _ in rows])[-1] - rows[0][0][3])
    print(f"stabilized: heading drift {drift:.2f} deg; turned {turned:.0f} deg in 10 s at full yaw")
    assert 200.0 < turned < 320.0  # 30 deg/s after its ramp


# -- Offboard --------------------------------------------------------------------------
def test_offboard_needs_the_stream_and_settles_a_5_m_step():
    pilot = Pilot()
    assert pilot.mode(Mode.OFFBOARD) == M.MAV_RESULT_TEMPORARILY_REJECTED  # no setpoints yet
    start = pilot.core.flight.ekf.p.copy()
    pilot.local(*start[:3])
    pilot.fly(1.0)
    assert pilot.mode(Mode.OFFBOARD) == M.MAV_RESULT_ACCEPTED
    goal = start[:3] + [5.0, 0.0, 0.0]
    pilot.local(*goal)
    rows = pilot.fly(25.0)
    error = [float(np.linalg.norm(p[:3] - goal)) for p, _ in rows]
    settled = next(k for k in range(len(error)) if max(error[k:]) < 0.15) * DT
    print(f"offboard 5 m step: within 0.15 m from {settled:.1f} s, peak |T_bar| {peak(rows):.2f}")
    assert settled < 20.0 and peak(rows) <= 1.0
    # POSITION_TARGET_LOCAL_NED echoes what is tracked: the shaped reference, on the goal
    target = telemetry.position_target_local_ned(pilot.core.telemetry.snapshot())
    assert np.allclose([target.x, target.y, target.z], goal, atol=0.02)


def test_offboard_velocity_in_the_body_frame_and_loss_of_the_stream():
    pilot = Pilot(overrides=("offboard.loss_action=hold",))
    pilot.local(0, 0, 0, mask=VELOCITY_ONLY, frame=M.MAV_FRAME_BODY_NED, v=(0.3, 0.0, 0.0), yaw_rate=0.0)
    pilot.fly(1.0)
    assert pilot.mode(Mode.OFFBOARD) == M.MAV_RESULT_ACCEPTED
    rows = pilot.fly(20.0)
    speed = (rows[-1][0][0] - rows[-101][0][0]) / 2.0  # over the last 2 s
    assert speed == pytest.approx(0.3, abs=0.03) and abs(rows[-1][0][1]) < 0.2
    # the stream stops: COM_OF_LOSS_T (1 s) later, COM_OBL_RC_ACT (here hold)
    pilot.setpoint = None
    pilot.fly(0.9)
    assert pilot.core.state.mode is Mode.OFFBOARD
    pilot.fly(0.4)
    assert pilot.core.state.mode is Mode.HOLD
    assert "offboard setpoints lost: hold" in pilot.loop.texts


def test_an_unreachable_setpoint_is_approached_within_the_thrust():
    """500 m away and 40 m down, facing away from it: flown inside the
    body-frame speed ellipsoid (MIS_SPEED surge, SWAY_SPEED, MIS_VSPEED),
    never a demand over |T_bar| 1 (at full surge and full sway at once the
    Falcon asks 1.31)."""
    pilot = Pilot()
    goal = np.array([500.0, -300.0, 43.0])
    pilot.local(*goal, yaw=3.0)
    pilot.fly(1.0)
    assert pilot.mode(Mode.OFFBOARD) == M.MAV_RESULT_ACCEPTED
    rows = pilot.fly(30.0)
    assert peak(rows) <= 1.0
    velocity = (rows[-1][0][:3] - rows[-51][0][:3]) / 1.0
    assert 0.3 < np.linalg.norm(velocity) <= 1.0
    assert float(velocity @ (goal - rows[-1][0][:3])) > 0.0  # toward it


def test_bad_setpoints_are_refused_with_the_reason_and_keep_the_last():
    pilot = Pilot()
    core = pilot.core
    for bad, reason in (
            (M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_GLOBAL, POSITION_ONLY,
                                                               1, 2, 3, 0, 0, 0, 0, 0, 0, 0, 0), "frame 0"),
            (M.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, POSITION_ONLY, math.nan, 2, 3,
                                                               0, 0, 0, 0, 0, 0, 0, 0), "not finite"),
            (M.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0b0000_1100_0011_1111, 0, 0, 0,
                                                               0, 0, 0, 1, 1, 1, 0, 0), "acceleration"),
            (M.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0b0000_0000_1111_1000, 1, 2, 3,
                                                               0, 0, 0, 0, 0, 0, 0, 0), "exclusive")):
        pilot.loop.k += 60  # a second apart: each refusal said
        out = core.handle_gcs(wire(bad))
        assert any(reason in t for t in out.statustexts), (reason, out.statustexts)
        assert core.offboard.setpoint is None
    # for another vehicle: not taken, not answered
    other = M.MAVLink_set_position_target_local_ned_message(0, 7, 1, 1, POSITION_ONLY, 1, 2, 3, 0, 0, 0, 0, 0, 0,
                                                            0, 0)
    assert core.handle_gcs(wire(other)).gcs == [] and core.offboard.setpoint is None


def test_setpoint_frames_resolve_as_px4_reads_them():
    p = np.array([10.0, 20.0, 3.0, math.pi / 2])  # heading east
    both = POSITION_ONLY & ~M.POSITION_TARGET_TYPEMASK_VX_IGNORE & ~M.POSITION_TARGET_TYPEMASK_VY_IGNORE \
        & ~M.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    args = (both, (1.0, 2.0, 0.5), (0.4, 0.1, 0.0), 0.3, 0.0, p)
    local = resolve(M.MAV_FRAME_LOCAL_NED, *args)
    np.testing.assert_allclose(local.target, [1.0, 2.0, 0.5, 0.3])
    np.testing.assert_allclose(local.rate[:3], [0.4, 0.1, 0.0])
    offset = resolve(M.MAV_FRAME_LOCAL_OFFSET_NED, *args)
    np.testing.assert_allclose(offset.target[:3], [11.0, 22.0, 3.5])
    body_velocity = resolve(M.MAV_FRAME_BODY_NED, *args)  # position absolute, velocity forward/right
    np.testing.assert_allclose(body_velocity.target[:3], [1.0, 2.0, 0.5])
    np.testing.assert_allclose(body_velocity.rate[:3], [-0.1, 0.4, 0.0], atol=1e-12)
    for frame in (M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_BODY_FRD):  # 1 m ahead (east), 2 m right (south)
        body = resolve(frame, *args)
        np.testing.assert_allclose(body.target[:3], [8.0, 21.0, 3.5], atol=1e-12)
        np.testing.assert_allclose(body.rate[:3], [-0.1, 0.4, 0.0], atol=1e-12)


def test_global_setpoint_flies_to_its_position():
    pilot = Pilot()
    origin = pilot.core.origin
    lat, lon, _ = origin.to_global_int(4.0, -3.0, 0.0)
    mask = POSITION_ONLY
    pilot.setpoint = M.MAVLink_set_position_target_global_int_message(
        0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask, lat, lon, -2.0, 0, 0, 0, 0, 0, 0, 0.0, 0)
    pilot.fly(1.0)
    assert pilot.mode(Mode.OFFBOARD) == M.MAV_RESULT_ACCEPTED
    rows = pilot.fly(25.0)
    np.testing.assert_allclose(rows[-1][0][:3], [4.0, -3.0, 2.0], atol=0.15)


# -- the shaper ------------------------------------------------------------------------------
def test_the_shaped_reference_stops_on_its_target_within_its_bounds():
    limits = Limits(1.0, 0.5, 0.3, 0.2, 0.5)
    shaper = SetpointShaper(np.zeros(4))
    target = np.array([5.0, 0.0, -2.0, 3.0])
    rates, accels = [], []
    for _ in range(round(30.0 / DT)):
        shaper.step(DT, shaper.rate_toward(target, limits), limits)
        rates.append(shaper.p_dot.copy())
        accels.append(shaper.p_ddot.copy())
    rates, accels = np.array(rates), np.array(accels)
    np.testing.assert_allclose(shaper.p, target, atol=1e-3)
    assert np.max(np.hypot(accels[:, 0], accels[:, 1])) <= 0.2 + 1e-12
    assert np.max(np.abs(accels[:, 2])) <= 0.2 + 1e-12 and np.max(np.abs(rates[:, 2])) <= 0.5 + 1e-12
    assert np.max(np.abs(rates[:, 3])) <= 0.3 + 1e-12
    assert np.all(rates[:, 0] >= -1e-6)  # no overshoot: it never comes back
