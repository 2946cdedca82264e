"""The autopilot core relays the simulator's truth after its reply: the
truth of step k comes after step k+1's HIL_SENSOR (docs/hil_protocol.md)."""
from __future__ import annotations

from autopilot.configuration import AutopilotConfig
from autopilot.core import AutopilotCore
from uuv_core.config import Section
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


def _core(reply_first: bool, *overrides: str) -> AutopilotCore:
    config = AutopilotConfig.from_section(Section.load("autopilot.toml").with_overrides(overrides))
    core = AutopilotCore(config, Origin.load(), clock=lambda: 0.0)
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
        relay = core.handle_sim(truth)  # after the reply, which the HIL_SENSOR's output held
        telemetry = core.step_telemetry()
        relayed = [m for m in relay.gcs + telemetry.gcs if m.get_type() == "HIL_STATE_QUATERNION"]
        assert relayed == [truth]  # step k-1's truth, once
        kinds = _kinds(relay) + _kinds(telemetry)
        assert kinds.index("HIL_STATE_QUATERNION") < kinds.index("DEBUG_FLOAT_ARRAY")  # then step k's CTRL
        # after the telemetry, the next step's prediction is computed ahead ...
        ahead = core.flight.ekf._ahead
        assert ahead is not None and abs(ahead.dt - 0.02) < 1e-12  # dt as the next step computes it
    # ... and the next step installs it (its prior is the kept one's)
    core.handle_sim(_sensor(6 * 20_000))
    assert core.flight.ekf.filter.x_prior is ahead.x_prior and core.flight.ekf._ahead is None
    relay = core.handle_sim(_truth(5 * 20_000))
    assert "HIL_STATE_QUATERNION" in _kinds(relay) + _kinds(core.step_telemetry())
    # a resent datagram's truth (the same time) is not relayed again
    core.handle_sim(_sensor(6 * 20_000))
    relay = core.handle_sim(_truth(5 * 20_000))
    assert "HIL_STATE_QUATERNION" not in _kinds(relay) + _kinds(core.step_telemetry())


def test_in_real_time_the_truth_is_relayed_when_it_arrives():
    core = _core(reply_first=False)
    core.handle_sim(_sensor(0))
    core.handle_sim(_sensor(20_000))
    truth = _truth(0)
    assert [m for m in core.handle_sim(truth).gcs if m.get_type() == "HIL_STATE_QUATERNION"] == [truth]


def _times(outputs, kind: str) -> list[int]:
    return [int(m.time_usec) for out in outputs for m in out.gcs
            if m.get_type() == kind and (kind != "DEBUG_FLOAT_ARRAY" or m.name == b"CTRL" or m.name == "CTRL")]


def test_at_lower_rates_the_truth_stays_in_step_with_ctrl():
    """At 10 Hz each, started (as after a restart) on a datagram that
    carries the step before's truth, and across a gap of several steps: every
    relayed truth is of a step whose CTRL was sent, so a flight record joins
    them (gcs_tools/flight_record.py pairs them by time_usec)."""
    core = _core(True, "telemetry.HIL_STATE_QUATERNION=10.0", "telemetry.DEBUG_FLOAT_ARRAY=10.0")
    outputs = []
    steps = list(range(100, 160)) + list(range(175, 230))  # a gap: steps 160-174 never came
    for k in steps:
        outputs.append(core.handle_sim(_sensor(k * 20_000)))
        outputs.append(core.handle_sim(_truth((k - 1) * 20_000)))
        outputs.append(core.step_telemetry())
    ctrl, truth = _times(outputs, "DEBUG_FLOAT_ARRAY"), _times(outputs, "HIL_STATE_QUATERNION")
    assert len(ctrl) == 23 and ctrl[:3] == [2_000_000, 2_100_000, 2_200_000]  # 10 Hz of the steps' time
    assert truth == [t for t in ctrl if (t // 20_000) + 1 in steps]  # each CTRL's step, once its truth came


def test_several_steps_in_one_datagram_lose_no_telemetry():
    """A simulator that puts two steps in one datagram (HIL_SENSOR k, the
    truth of k-1, HIL_SENSOR k+1, the truth of k): CTRL for both steps and
    both truths are sent, in order."""
    core = _core(True)
    outputs = [core.handle_sim(_sensor(0)), core.step_telemetry()]
    for k in range(1, 9, 2):
        for msg in (_sensor(k * 20_000), _truth((k - 1) * 20_000), _sensor((k + 1) * 20_000), _truth(k * 20_000)):
            outputs.append(core.handle_sim(msg))
        outputs.append(core.step_telemetry())
    assert _times(outputs, "DEBUG_FLOAT_ARRAY") == [k * 20_000 for k in range(9)]
    assert _times(outputs, "HIL_STATE_QUATERNION") == [k * 20_000 for k in range(8)]
    replies = [m.time_usec for out in outputs for m in out.sim]
    assert replies == [k * 20_000 for k in range(9)]


def test_a_current_without_a_truth_is_relayed_at_the_truths_rate():
    """A simulator that sends WIND_COV but no HIL_STATE_QUATERNION: its
    current is relayed when the truth's stream is due."""
    core = _core(True)
    relayed = []
    for k in range(5):
        core.handle_sim(mavlink.MAVLink_wind_cov_message(k * 20_000, 0.0, 0.2, 0.0, float("nan"), float("nan"),
                                                         -5.0, 0.0, 0.0))
        core.handle_sim(_sensor(k * 20_000))
        relayed += [m for m in core.step_telemetry().gcs if m.get_type() == "WIND_COV"]
    assert [m.time_usec for m in relayed] == [k * 20_000 for k in range(5)]
