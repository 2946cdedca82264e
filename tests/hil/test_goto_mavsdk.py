"""MAVSDK's ``Action.goto_location`` against the real simulator and
autopilot (issue #22, part 5): MAV_CMD_DO_REPOSITION as COMMAND_INT in a
global frame flies the vehicle to the point along a limited path and holds
it there at the heading asked for, judged on the simulator's truth.

MAVSDK sends DO_REPOSITION with latitude/longitude in degE7 and the altitude
above mean sea level; the vehicle reads it as the depth below the site's
surface (``origin.altitude - altitude``).  Nothing is asserted on the wall
clock: the goal is checked after 45 s of simulation time.
"""
from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

pytest.importorskip("mavsdk.asyncio", reason="MAVSDK 4.x not installed (pip install '.[test]')")

from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode  # noqa: E402

from gcs_tools.flight_record import truth_pose  # noqa: E402
from uuv_core.mavlink.ctrl import CTRL_LAYOUT  # noqa: E402

from tests.hil.test_manual_mavsdk import AUTOPILOT_ARGS  # noqa: E402
from tests.hil.test_mavsdk import connect, ground_station, until  # noqa: E402
from tests.support.hil_harness import HilSession, free_udp_port  # noqa: E402

pytestmark = pytest.mark.hil

SIM_ARGS = ["--set", "hil.autopilot_timeout=10.0", "--max-speed", "5", "--set", "initial.pose=[0.0, 0.0, 2.0, 0.0]"]
GOAL = np.array([8.0, 12.0, 4.0])  # north, east, depth (m)
YAW_DEG = 90.0
FLIGHT_S = 45.0  # simulated seconds after the command


def test_mavsdk_goto_location_flies_there_and_holds(tmp_path):
    port = free_udp_port()
    # CTRL (the demanded thrust) at 10 Hz of simulation time for the peak demand
    args = [a if a != "telemetry.DEBUG_FLOAT_ARRAY=0.0" else "telemetry.DEBUG_FLOAT_ARRAY=10.0" for a in AUTOPILOT_ARGS]
    with HilSession(tmp_path, sim_args=SIM_ARGS, autopilot_args=["--gcs", f"127.0.0.1:{port}", *args]) as session:
        origin = session.origin
        lat, lon, _ = origin.to_global(GOAL[0], GOAL[1], 0.0)
        seen: dict[str, object] = {}

        async def fly():
            async with ground_station() as mavsdk:
                system = await connect(mavsdk, port)
                tel, action = TelemetryAsync(system), ActionAsync(system)
                await until(tel.health, lambda h: h.is_armable and h.is_global_position_ok, 30.0, "armable")
                await action.arm()
                await until(tel.armed, lambda a: a is True, 5.0, "armed")
                start = session.recorded("HIL_STATE_QUATERNION")[-1]
                seen["start_us"] = int(start.time_usec)
                await action.goto_location(lat, lon, origin.altitude - GOAL[2], YAW_DEG)
                seen["mode"] = await until(tel.flight_mode, lambda m: m is FlightMode.HOLD, 5.0, "HOLD")
                deadline = time.monotonic() + 120.0
                while time.monotonic() < deadline:
                    now = session.recorded("HIL_STATE_QUATERNION")[-1]
                    if int(now.time_usec) >= seen["start_us"] + FLIGHT_S * 1e6:
                        break
                    await asyncio.sleep(0.1)
                seen["position"] = await tel.position()
                await action.disarm()

        asyncio.run(fly())
        truth = [truth_pose(m, origin)[0] for m in session.recorded("HIL_STATE_QUATERNION")
                 if int(m.time_usec) >= seen["start_us"]]
        ctrl = [m for m in session.recorded("DEBUG_FLOAT_ARRAY") if int(m.time_usec) >= seen["start_us"]]
    track = np.array(truth)
    end = track[-1]
    a = track[0, :3]
    s = np.clip((track[:, :3] - a) @ (GOAL - a) / ((GOAL - a) @ (GOAL - a)), 0.0, 1.0)
    off_line = float(np.max(np.linalg.norm(a + s[:, None] * (GOAL - a) - track[:, :3], axis=1)))
    demand = max(float(np.max(np.abs(np.array(m.data)[CTRL_LAYOUT["T_demand"]]))) for m in ctrl)
    print(f"\ngoto: end {np.round(end[:3], 3)} (goal {GOAL}), {np.linalg.norm(end[:3] - GOAL):.3f} m off, "
          f"heading {math.degrees(end[3]):.2f} deg; off the straight line at most {off_line:.3f} m; "
          f"peak demand {demand:.2f}")
    assert seen["mode"] is FlightMode.HOLD
    assert np.linalg.norm(end[:3] - GOAL) < 0.15 and abs(math.degrees(end[3]) - YAW_DEG) < 3.0
    assert off_line < 0.3 and demand <= 1.0
    # MAVSDK's own position (the estimate) agrees
    north, east, _ = origin.to_local(seen["position"].latitude_deg, seen["position"].longitude_deg, origin.altitude)
    assert math.hypot(north - GOAL[0], east - GOAL[1]) < 0.2
