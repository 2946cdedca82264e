"""Out of the loop and back (autopilot/engagement.py and its use in
autopilot/recovery.py), in one process: the autopilot's core fed by
the simulator library's vehicle and sensors (studies.closed_loop.
AutopilotLoop), with freewheel steps made as uuv-sim makes them (zero
thrust, marked).  The same over real UDP: tests/hil/test_recovery.py."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot import recovery as recovery_module
from autopilot.configuration import AutopilotConfig
from autopilot.engagement import PREDICTED_PEAK_LIMIT, Engagement, predicted_peak, realigned, rest_point
from uuv_core.mavlink.modes import Mode
from autopilot.reference import Helix, HoldPose
from studies.closed_loop import AutopilotLoop
from uuv_core.mavlink.link import mavlink

DT = 0.02


# -- the bookkeeping -------------------------------------------------------------
def test_engagement_pauses_until_a_lockstep_step_with_a_fresh_estimate():
    e = Engagement(DT)
    assert not e.interrupted and e.step(DT, False, {}, True) == (0.0, False)
    assert e.interrupt("sensor stream lost", 1.0, 20.0, {"position": 5, "velocity": 5})
    assert not e.interrupt("simulator freewheeling", 1.1, 20.0, {"position": 5, "velocity": 5})  # same episode
    assert e.interruption.reasons == ["sensor stream lost", "simulator freewheeling"]
    # a jump over the lost steps, marked freewheel: paused by all of it
    assert e.step(0.72, True, {"position": 5, "velocity": 5}, True) == (0.72, False)
    # lockstep again, but the estimate has no fix since the interruption: still out
    assert e.step(DT, False, {"position": 5, "velocity": 6}, True) == (DT, False)
    # fresh fixes but not converged: still out
    assert e.step(DT, False, {"position": 6, "velocity": 6}, False) == (DT, False)
    pause, engage = e.step(DT, False, {"position": 6, "velocity": 6}, True)
    assert engage and pause == 0.0
    it = e.end()
    assert it.paused == pytest.approx(0.76) and it.ticks == 3 and it.freewheel_ticks == 1
    assert not e.interrupted and e.episodes == 1


def test_engagement_pauses_a_time_jump_on_the_re_engaging_step():
    """A simulator that does not mark its freewheel steps still leaves a jump in
    time: its excess over one period is paused too."""
    e = Engagement(DT)
    e.interrupt("sensor stream lost", 0.0, 10.0, {"position": 1})
    pause, engage = e.step(0.5, False, {"position": 2}, True)
    assert engage and pause == pytest.approx(0.48)


def test_a_restart_joins_the_episode_and_resets_its_baseline():
    e = Engagement(DT)
    e.interrupt("sensor stream lost", 0.0, 10.0, {"position": 50})
    e.interrupt("simulator restarted", 0.5, 10.0, {"position": 0}, restart=True)
    assert e.interruption.restart
    assert e.step(0.0, False, {"position": 1}, True)[1]  # one fix after the reset suffices


def test_realigned_and_rest_point():
    assert realigned(np.array([0.05, 0.0, 0.0, 0.01]), 1.0, 1.05)
    assert not realigned(np.array([0.2, 0.0, 0.0, 0.0]), 1.0, 1.0)  # still moving
    assert not realigned(np.array([0.0, 0.0, 0.0, 0.1]), 1.0, 1.0)  # still turning
    assert not realigned(np.zeros(4), 1.0, 1.2)  # not facing the path
    assert realigned(np.zeros(4), math.pi - 0.01, -math.pi + 0.01)  # across +-pi
    # 1 m/s ahead, heading east (psi = pi/2), lambda 0.8: at rest 1.25 m east
    x, y, z = rest_point(np.array([0.0, 0.0, 2.0, math.pi / 2]), np.array([1.0, 0.0, 0.0, 0.0]), 0.8)
    assert (x, y, z) == pytest.approx((0.0, 1.25, 2.0))


def test_predicted_peak_tells_a_gentle_resumption_from_a_saturating_one():
    config = AutopilotConfig.load()
    model = config.model()
    helix = Helix()
    build = lambda: config.build_controller("fbstt", model)  # noqa: E731
    # on the helix at its speed: the steady demand (~0.73)
    ref = helix.sample(50.0)
    gentle = predicted_peak(build(), model, ref.p, ref.v, helix, 50.0, DT)
    assert 0.6 < gentle < PREDICTED_PEAK_LIMIT
    # from rest on the path, on heading: a mission start (~0.78)
    assert predicted_peak(build(), model, ref.p, np.zeros(4), helix, 50.0, DT) < PREDICTED_PEAK_LIMIT
    # slowed, turning three times too fast and 0.6 rad ahead of the path, as
    # a coast at zero thrust leaves it: the crab saturates (~1.4)
    p = ref.p + np.array([0.0, 0.0, 0.0, 0.6])
    v = np.array([0.4, 0.0, 0.3, 0.33])
    assert predicted_peak(build(), model, p, v, helix, 50.0, DT, limit=10.0) > 1.2
    assert PREDICTED_PEAK_LIMIT < predicted_peak(build(), model, p, v, helix, 50.0, DT) < 1.0  # stops early
    # nothing finite to fly: infinite
    assert predicted_peak(build(), model, p, np.array([math.nan, 0, 0, 0]), helix, 50.0, DT) == math.inf


# -- the autopilot, in process ---------------------------------------------------
@pytest.fixture
def loop():
    return AutopilotLoop


def test_freewheel_in_the_approach_realigns_then_tracks(loop):
    """The defect of issue 5: ~0.7 s of freewheel 20 s into the helix (the
    vehicle still 5 m off the path, closing it at full correction speed)."""
    lp = loop()
    paused_at, k0 = lp.freewheel_during_helix(20.0, 36)
    ap = lp.core
    # out of the loop: zero thrust, no controller, the reference paused
    assert all(not np.any(T) for _, _, T, out in lp.log[k0:] if out)
    assert lp.mission_time() == pytest.approx(paused_at, abs=1e-9)
    assert "simulator freewheeled: thrust zero" in lp.texts
    assert ap.commander.system_status() == mavlink.MAV_STATE_CRITICAL
    # back in lockstep: resuming straight away would saturate, so it realigns
    lp.run(10)
    assert not ap.engagement.interrupted and ap.navigator.realignment is not None
    assert any(t.endswith("realigning") for t in lp.texts), lp.texts
    assert lp.mission_time() == pytest.approx(paused_at, abs=1e-9)  # still paused while realigning
    lp.until_mission_complete()
    assert any("mission resumed" in t for t in lp.texts), lp.texts
    rms = lp.tracking()
    peak = lp.peak_demand(k0)
    print(f"freewheel at t = {paused_at:.2f} s: peak |T_bar| afterwards {peak:.3f}, RMS(last 50 s) {rms:.4f} m")
    assert peak < 0.95 and rms < 0.1


def test_freewheel_on_the_path_resumes_at_once(loop):
    lp = loop()
    paused_at, k0 = lp.freewheel_during_helix(50.0, 36)
    lp.run(10)
    assert lp.core.navigator.realignment is None and not lp.core.engagement.interrupted
    assert any(t.endswith("mission resumed") and "control back after 0.7 s" in t for t in lp.texts), lp.texts
    # the mission goes on from where it was paused
    assert lp.mission_time() == pytest.approx(paused_at + 10 * DT, abs=1e-6)
    lp.until_mission_complete()
    rms = lp.tracking()
    assert lp.peak_demand(k0) < 0.85 and rms < 0.1


def test_queued_freewheel_steps_are_estimated_not_controlled(loop):
    """A stalled autopilot reads the queued freewheel steps one dt apart: each
    is fused into the estimator (predicted with the zero thrust it had) and
    answered with zero, and the controller never runs on them."""
    lp = loop()
    lp.start_helix()
    lp.run(int(30.0 / DT))
    ap = lp.core
    calls = []
    real_update = ap.flight.controller.update
    ap.flight.controller.update = lambda *a, **k: calls.append(1) or real_update(*a, **k)
    lp.freewheel(30)
    assert calls == [] and not np.any(ap.state.T_applied)
    # the estimate followed the coasting vehicle through them
    assert np.linalg.norm(ap.flight.ekf.p[:3] - lp.vehicle.p[:3]) < 0.1


def test_a_long_outage_gives_the_mission_up_for_a_hold(loop):
    lp = loop()
    lp.start_helix()
    lp.run(int(30.0 / DT))
    limit = lp.core.config.runtime.resume_limit
    lp.freewheel(int((limit + 1.0) / DT))
    lp.run(10)
    assert lp.core.state.mode is Mode.HOLD
    assert any(t.startswith("mission paused") and t.endswith("holding") for t in lp.texts), lp.texts
    assert lp.core.commander.system_status() == mavlink.MAV_STATE_ACTIVE
    hold = lp.core.navigator.trajectory
    assert isinstance(hold, HoldPose) and np.linalg.norm(np.array(hold.p_hold[:3]) - lp.vehicle.p[:3]) < 0.5


def test_a_realignment_that_does_not_settle_ends_in_a_hold(loop, monkeypatch):
    monkeypatch.setattr(recovery_module, "REALIGN_TIMEOUT", 0.5)
    lp = loop()
    lp.freewheel_during_helix(20.0, 36)
    lp.run(int(1.0 / DT))
    assert lp.core.state.mode is Mode.HOLD and lp.core.navigator.realignment is None
    assert "mission paused: not realigned, holding" in lp.texts


def test_arming_is_refused_while_out_of_the_loop(loop):
    lp = loop()
    lp.run(25)
    lp.freewheel(3)
    result, text = lp.core.commander.arm(True)
    assert result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and "freewheeling" in text
    lp.run(10)  # back in lockstep with a fresh estimate
    assert lp.core.commander.arm(True)[0] == mavlink.MAV_RESULT_ACCEPTED


def test_the_mission_pose_in_ctrl_is_only_that_of_a_tracked_step():
    """CTRL's p_mission and path_lag describe the step's tracked reference:
    set while the helix is flown, cleared (None, NaN) once no controller
    step runs (disarmed), so a log never carries a stale mission pose."""
    loop = AutopilotLoop()
    loop.start_helix()
    loop.run(50)
    state = loop.core.state
    assert state.p_mission is not None and state.path_lag >= 0.0
    assert loop.core.commander.arm(False, force=True)[0] == 0
    loop.run(2)
    assert state.p_mission is None and math.isnan(state.path_lag)
