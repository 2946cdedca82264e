"""The autopilot core relays the simulator's truth after its reply: the
truth of step k comes after step k+1's HIL_SENSOR (docs/hil_protocol.md)."""
from __future__ import annotations

from autopilot.configuration import AutopilotConfig
from autopilot.core import AutopilotCore
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink


def _sensor(usec: int):
    return mavlink.MAVLink_hil_sensor_message(usec, 0.0, 0.0, -9.8, 0, 0, 0.0, 0.2, 0.0, 0.4, 1013.25,
                                              0, 0, 0, 0x3FF, 0)


def _truth(usec: int):
    return mavlink.MAVLink_hil_state_quaternion_message(usec, [1, 0, 0, 0], 0, 0, 0, 445_000_000, 120_000_000,
                                                        0, 0, 0, 0, 0, 0, 0, 0, 0)


def _kinds(output) -> list[str]:
    return [m.get_type() for m in output.gcs]


def _core(reply_first: bool) -> AutopilotCore:
    core = AutopilotCore(AutopilotConfig.load(), Origin.load(), clock=lambda: 0.0)
    core.reply_first = reply_first
    return core


def test_in_lockstep_the_truth_goes_after_the_reply_with_the_steps_telemetry():
    """And after the telemetry the next step's EKF prediction is computed
    ahead, which that step installs."""
    core = _core(reply_first=True)
    out = core.handle_sim(_sensor(0))
    assert [m.get_type() for m in out.sim] == ["HIL_ACTUATOR_CONTROLS"]
    assert "HIL_STATE_QUATERNION" not in _kinds(core.step_telemetry())  # step 0 has no truth before it
    for k in range(1, 6):
        out = core.handle_sim(_sensor(k * 20_000))
        assert [m.get_type() for m in out.sim] == ["HIL_ACTUATOR_CONTROLS"]  # the reply, nothing else
        assert "HIL_STATE_QUATERNION" not in _kinds(out)
        truth = _truth((k - 1) * 20_000)
        assert core.handle_sim(truth).gcs == []  # kept for after the reply
        telemetry = core.step_telemetry()
        relayed = [m for m in telemetry.gcs if m.get_type() == "HIL_STATE_QUATERNION"]
        assert relayed == [truth]  # step k-1's truth, once
        kinds = _kinds(telemetry)
        assert kinds.index("HIL_STATE_QUATERNION") < kinds.index("DEBUG_FLOAT_ARRAY")  # then step k's CTRL
        # after the telemetry, the next step's prediction is computed ahead ...
        ahead = core.flight.ekf._ahead
        assert ahead is not None and abs(ahead.dt - 0.02) < 1e-12  # dt as the next step computes it
    # ... and the next step installs it (its prior is the kept one's)
    core.handle_sim(_sensor(6 * 20_000))
    assert core.flight.ekf.filter.x_prior is ahead.x_prior and core.flight.ekf._ahead is None
    core.handle_sim(_truth(5 * 20_000))
    assert "HIL_STATE_QUATERNION" in _kinds(core.step_telemetry())
    # a resent datagram's truth (the same time) is not relayed again
    core.handle_sim(_sensor(6 * 20_000))
    core.handle_sim(_truth(5 * 20_000))
    assert "HIL_STATE_QUATERNION" not in _kinds(core.step_telemetry())


def test_in_real_time_the_truth_is_relayed_when_it_arrives():
    core = _core(reply_first=False)
    core.handle_sim(_sensor(0))
    core.handle_sim(_sensor(20_000))
    truth = _truth(0)
    assert [m for m in core.handle_sim(truth).gcs if m.get_type() == "HIL_STATE_QUATERNION"] == [truth]
