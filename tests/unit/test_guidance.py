"""Waypoint guidance (autopilot.guidance): the reference built from waypoints
plus speeds (docs/architecture.md) must reproduce the paper's helix, fly
straight legs, vertical legs and speed changes as commanded, and reject bad
missions with ValueError."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from autopilot.guidance import MIN_LEG_LENGTH, WaypointTrajectory
from uuv_core.helix import helix_waypoints
from autopilot.reference import Helix

STEPS = np.arange(5001) * 0.02  # every 50 Hz control step of the 100 s helix


def _compare_helix(spacing_s: float):
    """Max errors of the waypoint reference against the analytic helix."""
    waypoints, speed = helix_waypoints(spacing_s=spacing_s)
    traj = WaypointTrajectory(waypoints, speed)
    helix = Helix()
    pos = np.zeros(3)
    psi = vel = 0.0
    body = np.zeros(4)
    for t in STEPS:
        a, b = traj.sample(t), helix.sample(t)
        pos = np.maximum(pos, np.abs(a.p[:3] - b.p[:3]))
        psi = max(psi, abs(a.p[3] - b.p[3]))
        if t < traj.duration:  # after the end the reference stops (zero velocity)
            body = np.maximum(body, np.abs(a.v - b.v))
            vel = max(vel, np.max(np.abs(a.p_dot - b.p_dot)))
    return traj, waypoints, speed, pos, psi, body, vel


def _chord_length_lag(waypoints: np.ndarray, speed: float) -> float:
    """How far (m) timing by horizontal chord length would put the reference
    behind the helix at its end: (true arc - chord length)."""
    chords = np.hypot(*np.diff(waypoints[:, :2], axis=0).T).sum()
    return 100.0 * speed - chords


# -- 1. the paper's helix ---------------------------------------------------

def test_helix_every_second_reproduces_analytic_helix():
    traj, waypoints, speed, pos, psi, body, vel = _compare_helix(1.0)
    assert len(waypoints) == 101 and speed == pytest.approx(1.0)
    assert traj.duration == pytest.approx(100.0, abs=1e-4)  # measured 99.999989
    assert np.allclose(traj.waypoint_times, np.arange(101.0), atol=1e-4)
    # acceptance bound: 1 cm and 0.01 rad; measured 2.8e-5 m, 1.8e-4 rad
    assert np.all(pos < 0.01) and psi < 0.01
    assert np.all(pos < 1e-4), pos
    assert psi < 5e-4, psi
    # u = 1, v = 0, w = 0.5, r = 0.1; measured errors 5e-7, 2e-15, 8.7e-6, 7e-4
    assert body[0] < 1e-5 and body[1] < 1e-9 and body[2] < 5e-5 and body[3] < 1e-3, body
    assert vel < 1e-3


@pytest.mark.parametrize("spacing_s, pos_bound, psi_bound, time_bound", [
    (2.0, 1e-3, 3e-3, 1e-3),   # measured 4.5e-4 m, 1.4e-3 rad, 3e-4 s
    (5.0, 0.025, 0.03, 0.01),  # measured 1.7e-2 m, 2.0e-2 rad, 5.4e-3 s
])
def test_helix_coarse_sampling_beats_chord_length(spacing_s, pos_bound, psi_bound, time_bound):
    traj, waypoints, speed, pos, psi, body, vel = _compare_helix(spacing_s)
    assert np.all(pos < pos_bound), pos
    assert psi < psi_bound, psi
    assert body[0] < 2e-4 and body[1] < 1e-9  # ground speed exact to the 1e-4 tolerance
    # arrival times are the helix's own (t_i = i * spacing) ...
    arrival = np.arange(len(waypoints)) * spacing_s
    assert np.max(np.abs(traj.waypoint_times - arrival)) < time_bound
    # ... whereas chord-length timing lags 0.17 m (2 s) / 1.04 m (5 s) at the end
    assert _chord_length_lag(waypoints, speed) > 20 * pos_bound


def test_helix_waypoints_rotated_start_and_partial_last_leg():
    start = (3.0, -2.0, 1.0, 2.5)
    waypoints, speed = helix_waypoints(duration=50.5, start=start)
    assert len(waypoints) == 52  # 0, 1, ..., 50, and the end at 50.5
    traj = WaypointTrajectory(waypoints, speed, initial_heading=start[3])
    helix = Helix(duration=50.5, start=start)
    for t in np.arange(0.0, 50.0, 0.37):
        a, b = traj.sample(t), helix.sample(t)
        assert np.allclose(a.p, b.p, atol=5e-4)
        assert np.allclose(a.v, b.v, atol=2e-3)


# -- 2. a straight line -----------------------------------------------------

def test_straight_line_is_exact():
    start, end = np.array([1.0, -2.0, 3.0]), np.array([31.0, 38.0, 13.0])  # 50 m horizontal
    traj = WaypointTrajectory([start, end], 2.0)
    assert traj.duration == pytest.approx(25.0, rel=1e-14)
    psi = math.atan2(40.0, 30.0)
    for t in np.linspace(0.0, 24.99, 101):
        ref = traj.sample(t)
        assert np.allclose(ref.p[:3], start + (end - start) * t / 25.0, atol=1e-12)
        assert ref.p[3] == pytest.approx(psi, abs=1e-14)
        assert np.allclose(ref.v, [2.0, 0.0, 0.4, 0.0], atol=1e-12)
        assert np.allclose(ref.p_dot, [1.2, 1.6, 0.4, 0.0], atol=1e-12)
        assert np.allclose(ref.v_dot, 0.0, atol=1e-12)


def test_clamping_start_and_end():
    traj = WaypointTrajectory([[0, 0, 0], [10, 0, 0], [20, 5, 1]], 1.0)
    before, after = traj.sample(-5.0), traj.sample(traj.duration + 5.0)
    assert before.t == 0.0 and np.allclose(before.p[:3], [0, 0, 0])
    assert after.t == traj.duration and np.allclose(after.p[:3], [20, 5, 1], atol=1e-12)
    assert np.all(after.p_dot == 0.0) and np.all(after.v == 0.0) and np.all(after.v_dot == 0.0)
    assert after.p[3] == pytest.approx(traj.sample(traj.duration - 1e-9).p[3], abs=1e-6)  # heading held
    with pytest.raises(ValueError):
        traj.sample(float("nan"))


def test_helix_positions_are_its_poses_at_once():
    """HelixPath.positions (the study's recording of the desired pose) is
    pose(t)'s p_d row by row, clamped alike before the start and after the end."""
    helix = Helix(radius=7.0, omega=-0.15, climb_rate=0.3, duration=60.0, start=(1.0, -2.0, 3.0, 0.7))
    t = np.concatenate([[-5.0], np.linspace(0.0, 60.0, 3001), [60.01, 75.0]])
    rows = helix.positions(t)
    assert rows.shape == (len(t), 4)
    # numpy's and math's sin and cos may differ in the last bit
    np.testing.assert_allclose(rows, np.array([helix.pose(float(ti))[0] for ti in t]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(rows[0], helix.pose(0.0)[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(rows[-2:], [helix.pose(60.0)[0]] * 2, rtol=0, atol=1e-12)


def test_desired_positions_samples_a_trajectory_without_positions():
    """A trajectory that only samples (a waypoint mission) is recorded sample by sample."""
    from studies.closed_loop import desired_positions

    traj = WaypointTrajectory([[0, 0, 0], [10, 0, 0], [20, 5, 1]], 1.0)
    t = np.array([0.0, 3.5, 12.25, traj.duration + 1.0])
    assert np.array_equal(desired_positions(traj, t), np.array([traj.sample(ti).p for ti in t]))

    class AtOnceOnly(Helix):  # the helix must be evaluated at once, never sampled
        def sample(self, t):
            raise AssertionError("sampled step by step")

    assert np.array_equal(desired_positions(AtOnceOnly(), t), Helix().positions(t))
    assert desired_positions(traj, np.array([])).shape == (0, 4)


# -- 3. lawnmower with a purely vertical leg --------------------------------

LAWNMOWER = np.array([[0, 0, 0], [50, 0, 0], [50, 0, 5], [50, 10, 5], [0, 10, 5],
                      [0, 20, 5], [50, 20, 5]], dtype=float)


def _dense(traj, n=20001):
    ts = np.linspace(0.0, traj.duration, n)
    refs = [traj.sample(t) for t in ts]
    return ts, refs


def test_lawnmower_vertical_leg_at_vertical_speed_heading_held():
    traj = WaypointTrajectory(LAWNMOWER, 1.0, 0.25)
    assert traj.vertical_legs.tolist() == [False, True, False, False, False, False]
    t1, t2 = traj.waypoint_times[1], traj.waypoint_times[2]
    assert t1 == pytest.approx(50.0) and t2 - t1 == pytest.approx(5.0 / 0.25)
    ts, refs = _dense(traj)
    for t, ref in zip(ts, refs):
        for arr in (ref.p, ref.p_dot, ref.v, ref.v_dot):
            assert np.all(np.isfinite(arr))
        k = np.searchsorted(traj.waypoint_times, t, side="right") - 1
        if t >= traj.duration:
            continue
        if k == 1:  # the vertical leg: straight down at 0.25 m/s, heading 0 held
            assert np.allclose(ref.p, [50.0, 0.0, 0.25 * (t - t1), 0.0], atol=1e-12)
            assert np.allclose(ref.v, [0.0, 0.0, 0.25, 0.0]) and np.all(ref.v_dot == 0.0)
        else:
            assert abs(ref.v[0] - 1.0) < 2e-4 and abs(ref.v[1]) < 1e-9
    for i, t in enumerate(traj.waypoint_times):  # through every waypoint on time
        assert np.allclose(traj.sample(t).p[:3], LAWNMOWER[i], atol=1e-9)
    # heading: continuous on the smooth run after the vertical leg
    psi = np.array([r.p[3] for r in refs])
    run = ts > t2 + 1e-6
    dpsi = np.abs(np.diff(psi[run]))
    assert dpsi.max() < 0.25 * (ts[1] - ts[0]) + 1e-9  # |r| <= 0.25 rad/s here


def test_mission_starting_and_ending_vertical():
    wps = [[0, 0, 0], [0, 0, 3], [20, 20, 3], [20, 20, 0]]
    traj = WaypointTrajectory(wps, 1.0, 0.5)
    assert traj.vertical_legs.tolist() == [True, False, True]
    assert traj.duration == pytest.approx(6.0 + math.hypot(20, 20) + 6.0)
    psi_leg = math.atan2(20, 20)
    assert traj.sample(1.0).p[3] == pytest.approx(psi_leg)  # first horizontal heading
    assert traj.sample(traj.duration - 1.0).p[3] == pytest.approx(psi_leg)  # held
    assert traj.sample(traj.duration - 1.0).v[2] == pytest.approx(-0.5)  # climbing


def test_purely_vertical_mission_holds_initial_heading():
    traj = WaypointTrajectory([[1, 2, 0], [1, 2, 10]], 1.0, 0.5, initial_heading=0.7)
    ref = traj.sample(4.0)
    assert traj.duration == pytest.approx(20.0)
    assert np.allclose(ref.p, [1, 2, 2, 0.7]) and np.allclose(ref.v, [0, 0, 0.5, 0])


def test_out_and_back_reverses_with_a_corner_not_a_cusp():
    traj = WaypointTrajectory([[0, 0, 0], [10, 0, 0], [0, 0, 0]], 1.0)
    assert traj.duration == pytest.approx(20.0)
    assert np.allclose(traj.sample(5.0).p, [5, 0, 0, 0])
    assert np.allclose(traj.sample(15.0).p[:3], [5, 0, 0])
    assert abs(traj.sample(15.0).p[3]) == pytest.approx(math.pi)
    assert traj.sample(15.0).v[0] == pytest.approx(1.0)


def test_corner_angle_gives_straight_lanes():
    traj = WaypointTrajectory(LAWNMOWER[3:], 1.0, corner_angle=math.radians(45))
    assert traj.duration == pytest.approx(50 + 10 + 50)
    assert np.allclose(traj.sample(25.0).p[:3], [25, 10, 5])
    assert traj.sample(25.0).p[3] == pytest.approx(math.pi)


# -- 4. speed changes -------------------------------------------------------

def test_speed_change_durations_add_up_per_leg():
    line = [[0, 0, 0], [10, 0, 0], [20, 0, 0], [30, 0, 0]]
    traj = WaypointTrajectory(line, 1.0, speed_changes=[(1, 2.0), (2, 0.5)])
    assert traj.leg_speeds.tolist() == [1.0, 2.0, 0.5]
    assert np.allclose(traj.waypoint_times, [0, 10, 15, 35])
    assert traj.duration == pytest.approx(35.0)
    for t, u, x in [(5.0, 1.0, 5.0), (12.5, 2.0, 15.0), (25.0, 0.5, 25.0)]:
        ref = traj.sample(t)
        assert ref.v[0] == pytest.approx(u) and ref.p[0] == pytest.approx(x)


def test_speed_change_on_curved_mission_with_vertical_leg():
    traj = WaypointTrajectory(LAWNMOWER, 1.0, 0.25, speed_changes=[(3, 0.5), (3, 1.5)],
                              vertical_speed_changes=[(1, 0.5)])
    assert traj.leg_speeds.tolist() == [1.0, 0.5, 1.0, 1.5, 1.5, 1.5]  # later entry wins
    assert traj.duration == pytest.approx(np.sum(traj.leg_lengths / traj.leg_speeds))
    assert np.allclose(np.diff(traj.waypoint_times), traj.leg_lengths / traj.leg_speeds)
    assert traj.leg_lengths[1] == pytest.approx(5.0)
    t = 0.5 * (traj.waypoint_times[4] + traj.waypoint_times[5])
    assert traj.sample(t).v[0] == pytest.approx(1.5, abs=3e-4)


# -- derivatives are consistent ---------------------------------------------

def test_derivatives_match_finite_differences():
    wps = [[0, 0, 0], [20, 5, 1], [35, 25, 3], [30, 45, 2], [10, 50, 4], [0, 70, 4]]
    traj = WaypointTrajectory(wps, 1.2)
    dt = 1e-5
    for t in np.linspace(1.0, traj.duration - 1.0, 37):
        a, b, c = traj.sample(t), traj.sample(t + dt), traj.sample(t - dt)
        assert np.allclose((b.p - c.p) / (2 * dt), a.p_dot, atol=1e-6)
        assert np.allclose(a.v, [1.2, 0.0, a.p_dot[2], a.p_dot[3]], atol=3e-4)
        assert abs(math.remainder(a.p[3] - math.atan2(a.p_dot[1], a.p_dot[0]), 2 * math.pi)) < 1e-9
        fd = (b.v - c.v) / (2 * dt)
        assert np.allclose(fd, a.v_dot, atol=1e-4 + 1e-3 * np.abs(a.v_dot).max())


# -- 5. validation ----------------------------------------------------------

@pytest.mark.parametrize("waypoints, match", [
    ([], "at least 2"),
    ([[0, 0, 0]], "at least 2"),
    ([[0, 0], [1, 1]], "shape"),
    ([[0, 0, 0], [1, float("nan"), 0]], "waypoint 1 is not finite"),
    ([[0, 0, 0], [float("inf"), 0, 0]], "not finite"),
    ([[0, 0, 0], [1, 0, 0], [1, 0, 0]], "waypoints 1 and 2 coincide"),
    ([[0, 0, 0], [0, 0, 0.5 * MIN_LEG_LENGTH]], "coincide"),
    ([[0, 0, 0], [1e8, 0, 0]], "from the origin"),
    ([["a", 0, 0], [1, 0, 0]], "numbers"),
])
def test_bad_waypoints(waypoints, match):
    with pytest.raises(ValueError, match=match):
        WaypointTrajectory(waypoints, 1.0)


@pytest.mark.parametrize("kwargs, match", [
    (dict(horizontal_speed=0.0), "horizontal_speed"),
    (dict(horizontal_speed=-1.0), "horizontal_speed"),
    (dict(horizontal_speed=float("nan")), "horizontal_speed"),
    (dict(horizontal_speed=float("inf")), "horizontal_speed"),
    (dict(horizontal_speed=1.0, vertical_speed=0.0), "vertical_speed"),
    (dict(horizontal_speed=1.0, speed_changes=[(5, 1.0)]), "out of range"),
    (dict(horizontal_speed=1.0, speed_changes=[(1, -2.0)]), "speed"),
    (dict(horizontal_speed=1.0, speed_changes=[(1.0, 2.0)]), "integer"),
    (dict(horizontal_speed=1.0, speed_changes=[3]), "pair"),
    (dict(horizontal_speed=1.0, vertical_speed_changes=[(0, float("nan"))]), "speed"),
    (dict(horizontal_speed=1.0, initial_heading=float("inf")), "initial_heading"),
    (dict(horizontal_speed=1.0, corner_angle=-1.0), "corner_angle"),
])
def test_bad_speeds(kwargs, match):
    with pytest.raises(ValueError, match=match):
        WaypointTrajectory([[0, 0, 0], [10, 0, 0], [10, 10, 0]], **kwargs)


def test_bad_helix_parameters():
    for kwargs in (dict(radius=0.0), dict(spacing_s=0.0), dict(duration=-1.0),
                   dict(omega=float("nan"))):
        with pytest.raises(ValueError):
            helix_waypoints(**kwargs)


coordinate = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False),  # anything finite, up to 1e308
    st.floats(min_value=-1e3, max_value=1e3),
    st.integers(-2, 2).map(float),  # duplicates and vertical legs
)
speed = st.one_of(st.floats(min_value=1e-3, max_value=10.0), st.floats())


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(coordinate, coordinate, coordinate), max_size=12), speed, speed,
       st.floats(min_value=0.0, max_value=1.0))
def test_random_missions_build_finite_or_raise_value_error(waypoints, u, w, frac):
    try:
        traj = WaypointTrajectory(waypoints, u, w)
    except ValueError:
        return
    assert math.isfinite(traj.duration) and traj.duration > 0.0
    times = list(traj.waypoint_times) + [-1.0, frac * traj.duration, 0.999 * traj.duration,
                                          traj.duration + 1.0]
    for t in times:
        ref = traj.sample(t)
        for arr in (ref.p, ref.p_dot, ref.v, ref.v_dot):
            assert np.all(np.isfinite(arr)), (t, ref)
    for i, t in enumerate(traj.waypoint_times):
        scale = max(1.0, float(np.max(np.abs(traj.waypoints))))
        assert np.allclose(traj.sample(t).p[:3], traj.waypoints[i], atol=1e-9 * scale)


# -- large missions (their speed: bench/bench_guidance.py) ---------------------

def test_ten_thousand_waypoints_build_and_sample():
    waypoints, speed = helix_waypoints(duration=9999.0)  # 10,000 waypoints
    traj = WaypointTrajectory(waypoints, speed)
    assert len(waypoints) == 10000 and len(traj.waypoint_times) == 10000
    for t in np.random.default_rng(0).uniform(0.0, traj.duration, 200).tolist():
        ref = traj.sample(t)
        assert np.all(np.isfinite(ref.p)) and np.all(np.isfinite(ref.v))
