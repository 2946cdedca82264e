"""MANUAL_CONTROL by the convention ArduSub, PX4, QGroundControl and MAVSDK
share (issue #22, part 2; docs/ground_stations.md, "Joystick: MANUAL_CONTROL"):
x forward, y right, z in 0..1000 with 500 neutral and 1000 full up, r
clockwise seen from above; INT16_MAX an unused axis; one bad axis neutral
without dropping the others; the buttons not read; the input's timeout
(COM_RC_LOSS_T, on the wall clock) and its action (NAV_RCL_ACT).

The autopilot's core runs in process on an injected wall clock, stepped with
empty sensor batches and force-armed in Manual.  Every MANUAL_CONTROL is
packed and parsed by pymavlink, as on the wire.  The thrust it gives is read
back through the allocator's own model, ``thrusters.forces(T)`` = tau = [X,
Y, Z, N] in the body frame (x forward, y starboard, z down, N + clockwise),
and compared, axis by axis, with the largest force each axis has (tau_m,
eq. 6).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.configuration import AutopilotConfig
from autopilot.core import AutopilotCore
from autopilot.parameters import INT32, REAL32
from uuv_core.config import Section
from uuv_core.geodesy import Origin
from uuv_core.mavlink.fields import decode_text
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.modes import Mode
from uuv_core.mavlink.param_encoding import decode

GCS = (255, 190)
US = (1, 1)
INT16_MAX = 32767
DT_US = 20_000


def wire(msg, src=GCS):
    """``msg`` packed as ``src`` sends it and parsed back (a real round trip)."""
    encoder = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    return mavlink.MAVLink(None).decode(bytearray(msg.pack(encoder)))


def texts(output) -> list[str]:
    return [decode_text(m.text) for m in output.gcs if m.get_type() == "STATUSTEXT"]


class Bench:
    """An armed core in Manual on a wall clock the test moves."""

    def __init__(self, *overrides: str):
        self.wall = 1000.0
        config = AutopilotConfig.from_section(Section.load("autopilot.toml").with_overrides(overrides))
        self.core = AutopilotCore(config, Origin.load(), clock=lambda: self.wall)
        self.time_usec = 0
        self.step()
        assert self.core.commander.arm(True, force=True)[0] == mavlink.MAV_RESULT_ACCEPTED
        self.core.commander.enter_mode(Mode.MANUAL)
        self.core.output()
        self.tau_m = self.core.flight.model.thrusters.tau_m

    def step(self):
        """One control step (no sensors: Manual needs none); its output."""
        self.time_usec += DT_US
        return self.core.step(self.time_usec, DT_US * 1e-6, [])

    def send(self, x, y, z, r, buttons=0, target=1):
        return self.core.handle_gcs(wire(mavlink.MAVLink_manual_control_message(target, x, y, z, r, buttons)))

    def tau(self) -> np.ndarray:
        """The generalised force [X, Y, Z, N] the next control step applies."""
        self.step()
        return self.core.flight.model.thrusters.forces(self.core.state.T_applied)

    def stick(self, x, y, z, r, **kwargs) -> np.ndarray:
        """tau / tau_m after one MANUAL_CONTROL: each axis' share of its largest force."""
        self.send(x, y, z, r, **kwargs)
        return self.tau() / self.tau_m


@pytest.fixture
def bench():
    return Bench()


# -- the convention ------------------------------------------------------------
def test_z_1000_is_full_up_0_full_down_500_neutral(bench):
    """z = 1000: heave force Z = -tau_m (upward: NED z is down); z = 0: +tau_m
    (down); z = 500: no force at all; z = 750: half up."""
    up = bench.stick(0, 0, 1000, 0)
    down = bench.stick(0, 0, 0, 0)
    neutral = bench.stick(0, 0, 500, 0)
    half = bench.stick(0, 0, 750, 0)
    print(f"\nZ / tau_m (tau_m = {bench.tau_m[2]:.1f} N): z=1000 {up[2]:+.3f}, z=0 {down[2]:+.3f}, "
          f"z=500 {neutral[2]:+.3f}, z=750 {half[2]:+.3f}")
    np.testing.assert_allclose(up, [0, 0, -1, 0], atol=1e-9)
    np.testing.assert_allclose(down, [0, 0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(neutral, [0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(half, [0, 0, -0.5, 0], atol=1e-9)
    # in newtons, against the heave thruster's force, downward positive
    assert bench.core.flight.model.thrusters.forces(bench.core.state.T_applied)[2] == pytest.approx(-0.5 * 127.5)


def test_x_forward_y_right_r_clockwise(bench):
    """x = 1000: full surge ahead (X = +tau_m); y = 1000: full sway to
    starboard (Y = +tau_m); r = 1000: full clockwise yaw moment (N = +tau_m,
    the bow to starboard); each alone, and their negatives the other way."""
    for axes, expected in [((1000, 0, 500, 0), [1, 0, 0, 0]), ((-1000, 0, 500, 0), [-1, 0, 0, 0]),
                           ((0, 1000, 500, 0), [0, 1, 0, 0]), ((0, -1000, 500, 0), [0, -1, 0, 0]),
                           ((0, 0, 500, 1000), [0, 0, 0, 1]), ((0, 0, 500, -1000), [0, 0, 0, -1]),
                           ((500, -250, 600, 200), [0.5, -0.25, -0.2, 0.2])]:
        share = bench.stick(*axes)
        print(f"x, y, z, r = {axes}: tau / tau_m = {np.round(share, 4)}")
        np.testing.assert_allclose(share, expected, atol=1e-9)
    tau = bench.tau_m * np.array(bench.stick(1000, 1000, 1000, 1000))
    print(f"all full: tau = {np.round(tau, 1)} (X N, Y N, Z N, N N m) -- within each thruster's limit: "
          f"{np.round(bench.core.state.T_applied, 3)}")
    assert tau[0] > 0 and tau[1] > 0 and tau[2] < 0 and tau[3] > 0


def test_the_allocation_is_the_inverse_of_the_thrusters_B_matrix(bench):
    """What the allocator sends is B_bar^+ tau_bar: B_bar times it gives the
    stick's tau_bar back (the 5 thrusters reach any tau_bar with |T_bar| <= 1
    of a single full axis)."""
    bench.send(1000, 0, 500, 0)
    bench.step()
    T = bench.core.state.T_applied
    np.testing.assert_allclose(bench.core.flight.model.B_bar @ T, [1, 0, 0, 0], atol=1e-9)
    assert np.all(np.abs(T) <= 1.0 + 1e-12)
    print(f"\nx = 1000: T_bar = {np.round(T, 4)}")


# -- unused and bad axes -------------------------------------------------------
def test_int16_max_is_an_unused_axis_taken_as_neutral_and_the_others_kept(bench):
    for axes, expected in [((INT16_MAX, 600, INT16_MAX, INT16_MAX), [0, 0.6, 0, 0]),
                           ((INT16_MAX, INT16_MAX, 1000, INT16_MAX), [0, 0, -1, 0]),
                           ((-300, INT16_MAX, INT16_MAX, 700), [-0.3, 0, 0, 0.7]),
                           ((INT16_MAX,) * 4, [0, 0, 0, 0])]:
        out = bench.send(*axes)
        assert texts(out) == [], axes  # unused is not an error
        share = bench.tau() / bench.tau_m
        np.testing.assert_allclose(share, expected, atol=1e-9)
        assert bench.core.state.mode is Mode.MANUAL and bench.core.state.armed


def test_a_bad_axis_is_neutral_the_others_kept_and_said_once_a_second(bench):
    """x = 1500 (out of [-1000, 1000]) is neutral, y, z and r still drive;
    a WARNING names the axis, at most once a second of the wall clock; a
    negative z (a client reading common.xml's [-1000, 1000] literally) is
    out of z's 0..1000."""
    out = bench.send(1500, 500, 1000, -400)
    assert texts(out) == ["MANUAL_CONTROL bad x=1500: neutral"]
    assert [m.severity for m in out.gcs if m.get_type() == "STATUSTEXT"] == [mavlink.MAV_SEVERITY_WARNING]
    np.testing.assert_allclose(bench.tau() / bench.tau_m, [0, 0.5, -1, -0.4], atol=1e-9)
    # within the second: taken the same way, not said again
    bench.wall += 0.5
    out = bench.send(800, -32768, -1000, 200)
    assert texts(out) == []
    np.testing.assert_allclose(bench.tau() / bench.tau_m, [0.8, 0, 0, 0.2], atol=1e-9)
    # a second later: said again, every bad axis named
    bench.wall += 0.6
    out = bench.send(800, -32768, -1000, 200)
    assert texts(out) == ["MANUAL_CONTROL bad y=-32768 z=-1000: neutral"]
    # a good message is never a warning
    bench.wall += 2.0
    assert texts(bench.send(0, 0, 500, 0)) == []
    assert bench.core.state.mode is Mode.MANUAL and bench.core.state.armed


def test_a_non_finite_axis_is_neutral_the_others_kept(bench):
    """On the wire an axis is an int16; a caller in process can pass a float."""
    pilot = bench.core.pilot
    warning = pilot.set(math.nan, 500.0, math.inf, 250.0, bench.wall)
    assert warning == "MANUAL_CONTROL bad x=nan z=inf: neutral"
    np.testing.assert_allclose(pilot.sticks(bench.wall, 1.0).forces(), [0, 0.5, 0, 0.25])
    np.testing.assert_allclose(bench.tau() / bench.tau_m, [0, 0.5, 0, 0.25], atol=1e-9)
    assert pilot.set(None, 0, "500", True, bench.wall + 5.0) == \
        "MANUAL_CONTROL bad x=None z=500 r=True: neutral"
    np.testing.assert_allclose(pilot.sticks(bench.wall + 5.0, 1.0).forces(), [0, 0, 0, 0])


def test_buttons_change_nothing(bench):
    """The vehicle reports as PX4: QGroundControl's PX4 plugin acts on the
    joystick's buttons itself (commands), so the bits are not read here."""
    reference = bench.stick(300, -200, 700, 100)
    for buttons in (0x0001, 0x00FF, 0xFFFF):
        out = bench.send(300, -200, 700, 100, buttons=buttons)
        assert texts(out) == []
        np.testing.assert_allclose(bench.tau() / bench.tau_m, reference, atol=1e-12)
        assert bench.core.state.mode is Mode.MANUAL and bench.core.state.armed


def test_another_systems_input_is_ignored(bench):
    bench.stick(1000, 0, 500, 0)
    bench.send(0, 0, 0, 0, target=2)
    np.testing.assert_allclose(bench.tau() / bench.tau_m, [1, 0, 0, 0], atol=1e-9)
    bench.send(0, 0, 0, 0, target=0)  # broadcast
    np.testing.assert_allclose(bench.tau() / bench.tau_m, [0, 0, 1, 0], atol=1e-9)


# -- the input's timeout -------------------------------------------------------
def test_the_timeout_gives_zero_thrust_on_the_wall_clock(bench):
    """COM_RC_LOSS_T = 1 s of the wall clock: simulation time does not age the
    input (500 steps = 10 s simulated in no wall time still drive); 1 s of wall
    time with no input does, whatever the steps.  NAV_RCL_ACT neutral: zero
    thrust, one WARNING, still Manual; the next input drives again."""
    assert bench.core.config.runtime.manual_timeout == 1.0
    assert bench.core.config.runtime.manual_action == "neutral"
    bench.send(1000, 0, 1000, 0)
    for _ in range(500):
        bench.step()
    np.testing.assert_allclose(bench.tau() / bench.tau_m, [1, 0, -1, 0], atol=1e-9)
    bench.wall += 1.0  # exactly the timeout: still fresh
    np.testing.assert_allclose(bench.tau() / bench.tau_m, [1, 0, -1, 0], atol=1e-9)
    bench.wall += 0.01
    out = bench.step()
    assert texts(out) == ["manual control lost: neutral"]
    assert np.all(bench.core.state.T_applied == 0.0) and np.all(bench.core.state.T_demand == 0.0)
    for _ in range(50):
        assert texts(bench.step()) == [] and np.all(bench.core.state.T_applied == 0.0)
    assert bench.core.state.mode is Mode.MANUAL and bench.core.state.armed
    bench.send(0, 0, 500, -1000)
    np.testing.assert_allclose(bench.tau() / bench.tau_m, [0, 0, 0, -1], atol=1e-9)


def test_no_input_yet_is_neutral_without_a_warning(bench):
    for _ in range(10):
        assert texts(bench.step()) == []
        assert np.all(bench.core.state.T_applied == 0.0)


@pytest.mark.parametrize("action, mode", [("hold", Mode.HOLD), ("surface", Mode.SURFACE)])
def test_the_timeout_action_hold_or_surface(action, mode):
    bench = Bench(f"manual.input_action={action}")
    bench.send(0, 0, 0, 0)
    np.testing.assert_allclose(bench.tau() / bench.tau_m, [0, 0, 1, 0], atol=1e-9)
    bench.wall += 1.5
    out = bench.step()
    assert f"manual control lost: {action}" in texts(out)
    assert bench.core.state.mode is mode and bench.core.state.armed
    assert any(t.startswith(f"mode {mode.label}") and "manual control lost" in t for t in texts(out))


# -- the parameters ------------------------------------------------------------
def param_list(core) -> dict:
    """PARAM_REQUEST_LIST, the stream drained through the core's ticks: name -> PARAM_VALUE."""
    core.handle_gcs(wire(mavlink.MAVLink_param_request_list_message(*US)))
    values = {}
    for _ in range(1000):
        out = core.tick(core.clock())
        got = [m for m in out.gcs if m.get_type() == "PARAM_VALUE"]
        if not got:
            break
        for m in got:
            values[decode_text(m.param_id)] = m
    return values


#: autopilot/parameters.py's _groups() lists the modules' ParamGroups by
#: hand and MANUAL_PARAMS is not among them, so neither parameter is served
#: yet (a file this change could not edit); strict: remove the mark once it is
def test_timeout_and_action_are_in_the_parameter_list(bench):
    values = param_list(bench.core)
    count = {int(m.param_count) for m in values.values()}
    assert len(count) == 1 and len(values) == count.pop()
    timeout, action = values["COM_RC_LOSS_T"], values["NAV_RCL_ACT"]
    assert timeout.param_type == REAL32 and decode(timeout.param_value, REAL32) == pytest.approx(1.0)
    assert action.param_type == INT32 and decode(action.param_value, INT32) == 0  # neutral


def test_param_set_changes_the_timeout_and_the_action(bench):
    core = bench.core
    out = core.handle_gcs(wire(mavlink.MAVLink_param_set_message(*US, b"COM_RC_LOSS_T", 0.3, REAL32)))
    answers = [m for m in out.gcs if m.get_type() == "PARAM_VALUE"]
    assert len(answers) == 1 and decode(answers[0].param_value, REAL32) == pytest.approx(0.3)
    assert core.config.runtime.manual_timeout == pytest.approx(0.3)
    bench.send(1000, 0, 500, 0)
    bench.wall += 0.29
    np.testing.assert_allclose(bench.tau() / bench.tau_m, [1, 0, 0, 0], atol=1e-9)
    bench.wall += 0.02
    assert texts(bench.step()) == ["manual control lost: neutral"]
    assert np.all(core.state.T_applied == 0.0)
    # and the action: 1 hold
    out = core.handle_gcs(wire(mavlink.MAVLink_param_set_message(*US, b"NAV_RCL_ACT", 1, REAL32)))
    assert core.config.runtime.manual_action == "hold"
    bench.send(1000, 0, 500, 0)
    bench.wall += 0.5
    bench.step()
    assert core.state.mode is Mode.HOLD
    # out of range: refused, the old value kept
    out = core.handle_gcs(wire(mavlink.MAVLink_param_set_message(*US, b"COM_RC_LOSS_T", -1.0, REAL32)))
    assert core.config.runtime.manual_timeout == pytest.approx(0.3) and texts(out)
