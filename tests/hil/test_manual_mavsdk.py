"""MAVSDK's ManualControl plugin (PyPI ``mavsdk`` 4.x, asyncio) flies the
vehicle in Manual against the real simulator and autopilot (issue #22,
part 2): each stick moves it the way ArduSub and PX4 move theirs, judged on
the simulator's truth (HIL_STATE_QUATERNION, relayed by the autopilot).

``set_manual_control_input(x, y, z, r)`` takes x, y, r in [-1, 1] and z in
[0, 1] and sends MANUAL_CONTROL with each times 1000 (MAVSDK's
manual_control_impl.cpp), so z = 0.5 is neutral, z = 1 full up.  MAVSDK
offers no Manual mode of its own (its ``start_position_control`` and
``start_altitude_control`` ask for PX4's POSCTL and ALTCTL, issue #22 part 3),
so Manual is set as QGroundControl's mode menu does, with DO_SET_MODE from
the session's pymavlink link.

The vehicle starts 3 m deep (``--set initial.pose=[0.0, 0.0, 3.0, 0.0]``)
so that rising shows.  Each stick is held for a span of *simulation* time
(the truth's time_usec), the input resent every 50 ms of wall time (the
autopilot's COM_RC_LOSS_T is 1 s of the wall clock); nothing is asserted on
the wall clock.  The Falcon floats (0.5 kgf net buoyancy), so the depth test
compares full up with neutral and full down, not with zero.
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

from gcs_tools.flight_record import truth_pose  # noqa: E402
from uuv_core.mavlink.modes import Mode  # noqa: E402

from tests.hil.test_mavsdk import assert_in_the_loop, connect, ground_station, until  # noqa: E402
from tests.support.hil_harness import HilSession, free_udp_port  # noqa: E402

pytestmark = pytest.mark.hil

#: as tests/hil/test_mavsdk.py (lockstep that waits out a loaded machine, at
#: most 5x real time), submerged at 3 m, heading north
SIM_ARGS = ["--set", "hil.autopilot_timeout=10.0", "--max-speed", "5", "--set", "initial.pose=[0.0, 0.0, 3.0, 0.0]"]
#: the truth at 20 Hz of simulation time, for the test's own link; no CTRL
AUTOPILOT_ARGS = ["--set", "failsafe.sensor_timeout=10.0", "--set", "telemetry.HIL_STATE_QUATERNION=20.0",
                  "--set", "telemetry.DEBUG_FLOAT_ARRAY=0.0"]
#: simulated seconds each stick is held
SPAN = 3.0


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    port = free_udp_port()
    session = HilSession(tmp_path_factory.mktemp("manual_mavsdk"), sim_args=SIM_ARGS,
                         autopilot_args=["--gcs", f"127.0.0.1:{port}", *AUTOPILOT_ARGS]).start()
    yield session, port
    session.stop()


def latest_truth(session):
    truth = session.recorded("HIL_STATE_QUATERNION")
    return truth[-1] if truth else None


def test_mavsdk_sticks_move_the_vehicle_as_ardusub_and_px4(vehicle):
    """z = 1 rises (depth decreases, more than at neutral, and z = 0 dives),
    x = 1 goes forward along the heading, r = 1 turns clockwise (heading
    increases), each from the pose the previous stick left."""
    session, port = vehicle
    spans: dict[str, tuple[int, int]] = {}

    async def fly():
        async with ground_station() as mavsdk:
            system = await connect(mavsdk, port)
            tel, action, manual = TelemetryAsync(system), ActionAsync(system), ManualControlAsync(system)
            await until(tel.health, lambda h: h.is_armable, 30.0, "armable")

            async def hold(name: str, x: float, y: float, z: float, r: float, span: float = SPAN) -> None:
                """Send the sticks every 50 ms of wall time until ``span`` s of
                simulation time have passed; the span's truth times."""
                await manual.set_manual_control_input(x, y, z, r)
                start = await wait_truth()
                t0 = int(start.time_usec)
                while True:
                    await manual.set_manual_control_input(x, y, z, r)
                    await asyncio.sleep(0.05)
                    now = latest_truth(session)
                    if now is not None and int(now.time_usec) >= t0 + span * 1e6:
                        spans[name] = (t0, int(now.time_usec))
                        return

            async def wait_truth():
                deadline = time.monotonic() + 20.0
                while time.monotonic() < deadline:
                    msg = latest_truth(session)
                    if msg is not None:
                        return msg
                    await asyncio.sleep(0.05)
                raise AssertionError("no HIL_STATE_QUATERNION from the autopilot")

            await manual.set_manual_control_input(0.0, 0.0, 0.5, 0.0)  # centred, before the mode change
            assert session.link.set_mode(Mode.MANUAL) == 0  # DO_SET_MODE, as QGroundControl's mode menu
            await action.arm()
            await until(tel.armed, lambda a: a is True, 5.0, "armed")
            try:
                await hold("neutral", 0.0, 0.0, 0.5, 0.0)
                await hold("up", 0.0, 0.0, 1.0, 0.0)
                await hold("down", 0.0, 0.0, 0.0, 0.0)
                await hold("forward", 1.0, 0.0, 0.5, 0.0)
                await hold("clockwise", 0.0, 0.0, 0.5, 1.0)
                await hold("stop", 0.0, 0.0, 0.5, 0.0, span=1.0)
            finally:
                await action.disarm()
            assert session.link.set_mode(Mode.HOLD) == 0

    asyncio.run(fly())
    assert_in_the_loop(session)

    truth = sorted(session.recorded("HIL_STATE_QUATERNION"), key=lambda m: int(m.time_usec))

    def change(name: str) -> tuple[np.ndarray, np.ndarray, float]:
        """The pose at the span's start, its change over the span (the heading
        unwrapped sample by sample: a full stick turns faster than 180 deg in
        a span) and the span's length in simulated seconds."""
        t0, t1 = spans[name]
        poses = np.array([truth_pose(m, session.origin)[0] for m in truth if t0 <= int(m.time_usec) <= t1])
        poses[:, 3] = np.unwrap(poses[:, 3])
        return poses[0], poses[-1] - poses[0], (t1 - t0) * 1e-6

    report = []
    for name in spans:
        a, d, dt = change(name)
        report.append(f"{name:9s} {dt:4.2f} s from [{a[0]:+.2f} {a[1]:+.2f} {a[2]:.2f} m "
                      f"{math.degrees(a[3]):+6.1f} deg]: dN {d[0]:+.3f} dE {d[1]:+.3f} ddepth {d[2]:+.3f} m "
                      f"dpsi {math.degrees(d[3]):+6.1f} deg")
    print("\n" + "\n".join(report))

    start, neutral, _ = change("neutral")
    assert 2.5 < start[2] < 3.5, f"not submerged at the start: depth {start[2]:.2f} m"
    # z = 1: up, three times as far as the buoyancy alone takes it; z = 0: down
    _, up, _ = change("up")
    _, down, _ = change("down")
    assert up[2] < -0.8 and up[2] < 3.0 * neutral[2], (up[2], neutral[2])
    assert down[2] > 0.3, (down[2], neutral[2])
    # x = 1: ahead along the heading, hardly sideways, no turn
    a, forward, _ = change("forward")
    ahead = forward[0] * math.cos(a[3]) + forward[1] * math.sin(a[3])
    aside = -forward[0] * math.sin(a[3]) + forward[1] * math.cos(a[3])
    assert ahead > 2.0 and abs(aside) < 0.05 * ahead, (ahead, aside)
    assert abs(math.degrees(forward[3])) < 2.0
    # r = 1: clockwise seen from above, the heading increasing
    _, turn, _ = change("clockwise")
    assert math.degrees(turn[3]) > 90.0, math.degrees(turn[3])
