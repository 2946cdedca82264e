"""The geofence, the time, the power and the version with MAVSDK against the
real simulator and autopilot (issue 24, parts 4 and 5).

MAVSDK's Geofence uploads a square inclusion polygon (40 m a side about the
origin); a MissionRaw mission across it is refused on upload; GF_ACTION is
set to 3 (surface) with MAVSDK's Param; ``Action.goto_location`` to a point
outside it flies the vehicle until its estimate crosses the fence, and the
vehicle surfaces (MAVSDK's flight mode RETURN_TO_LAUNCH, PX4's for the
Return that surfacing is here) with FENCE_STATUS breach_status 1.  Info
reads the git hash, Telemetry the Unix time and the tether's voltage.
"""
from __future__ import annotations

import asyncio
import math
import time

import pytest

pytest.importorskip("mavsdk.asyncio", reason="MAVSDK 4.x not installed (pip install '.[test]')")

from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.geofence import GeofenceAsync  # noqa: E402
from mavsdk.asyncio.plugins.info import InfoAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins import geofence, mission_raw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode  # noqa: E402

from autopilot.version import git_hash  # noqa: E402
from uuv_core.mavlink.link import mavlink  # noqa: E402

from tests.hil.test_manual_mavsdk import AUTOPILOT_ARGS  # noqa: E402
from tests.hil.test_mavsdk import connect, ground_station, until  # noqa: E402
from tests.support import hil_harness  # noqa: E402
from tests.support.hil_harness import HilSession, free_udp_port  # noqa: E402

pytestmark = pytest.mark.hil

SIM_ARGS = ["--set", "hil.autopilot_timeout=10.0", "--max-speed", "5", "--set", "initial.pose=[0.0, 0.0, 2.0, 0.0]"]
HALF = 20.0  # the square's half side (m)


def test_mavsdk_fence_refuses_a_mission_across_it_and_a_goto_across_it_surfaces(tmp_path, monkeypatch):
    monkeypatch.setattr(hil_harness, "RECORDED", hil_harness.RECORDED | {"FENCE_STATUS"})
    port = free_udp_port()
    with HilSession(tmp_path, sim_args=SIM_ARGS, autopilot_args=["--gcs", f"127.0.0.1:{port}", *AUTOPILOT_ARGS]
                    ) as session:
        origin = session.origin
        seen: dict[str, object] = {}

        def latlon(north, east):
            lat, lon, _ = origin.to_global(north, east, 0.0)
            return lat, lon

        async def fly():
            async with ground_station() as mavsdk:
                system = await connect(mavsdk, port)
                tel, action = TelemetryAsync(system), ActionAsync(system)
                corners = [latlon(n, e) for n, e in ((-HALF, -HALF), (-HALF, HALF), (HALF, HALF), (HALF, -HALF))]
                polygon = geofence.Polygon([geofence.Point(lat, lon) for lat, lon in corners],
                                           geofence.FenceType.INCLUSION)
                await GeofenceAsync(system).upload_geofence(geofence.GeofenceData([polygon], []))
                # a mission from inside to 40 m north: refused on upload
                items = []
                for seq, (n, e) in enumerate(((0.0, 0.0), (10.0, 0.0), (40.0, 0.0))):
                    lat, lon = latlon(n, e)
                    items.append(mission_raw.MissionItem(seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                         mavlink.MAV_CMD_NAV_WAYPOINT, int(seq == 0), 1, 0.0, 0.0,
                                                         0.0, float("nan"), int(round(lat * 1e7)),
                                                         int(round(lon * 1e7)), -2.0, 0))
                with pytest.raises(mission_raw.MissionRawError) as refused:
                    await MissionRawAsync(system).upload_mission(items)
                seen["refusal"] = str(refused.value)
                await ParamAsync(system).set_param_int("GF_ACTION", 3)
                # Info and Telemetry: version, time, power
                seen["version"] = await InfoAsync(system).get_version()
                seen["unix_us"] = await until(tel.unix_epoch_time, lambda t: t and t > 0, 10.0, "unix time")
                seen["wall_us"] = time.time() * 1e6
                seen["battery"] = await until(tel.battery, lambda b: abs(b.voltage_v - 48.0) < 0.01, 10.0, "48 V")
                # a go-to out of the fence: the breach surfaces the vehicle
                await until(tel.health, lambda h: h.is_armable and h.is_global_position_ok, 30.0, "armable")
                await action.arm()
                await until(tel.armed, lambda a: a is True, 5.0, "armed")
                lat, lon = latlon(HALF + 15.0, 0.0)
                await action.goto_location(lat, lon, origin.altitude - 2.0, 0.0)
                await until(tel.flight_mode, lambda m: m is FlightMode.HOLD, 5.0, "HOLD (the go-to)")
                seen["mode"] = await until(tel.flight_mode, lambda m: m is FlightMode.RETURN_TO_LAUNCH, 120.0,
                                           "the breach action (surface)")
                seen["position"] = await tel.position_velocity_ned()
                await action.disarm()

        asyncio.run(fly())
        texts = session.statustexts()
        status = [m for m in session.recorded("FENCE_STATUS") if m.breach_status == 1]
    print(f"\nfence: mission refused ({seen['refusal']}); breach at north "
          f"{seen['position'].position.north_m:.2f} m; FENCE_STATUS {status[0].to_dict() if status else None}; "
          f"version {seen['version'].flight_sw_git_hash}; unix time off by "
          f"{(seen['unix_us'] - seen['wall_us']) * 1e-6:.2f} s; battery {seen['battery']}")
    assert any("mission rejected: item 2 leaves the geofence" in t for t in texts), texts
    assert seen["mode"] is FlightMode.RETURN_TO_LAUNCH
    assert any("geofence breach: boundary, surface" in t for t in texts), texts
    assert status and status[0].breach_count == 1 and status[0].breach_type == mavlink.FENCE_BREACH_BOUNDARY
    # the action within one control step of the estimate crossing: the vehicle is at the edge.  MAVSDK's
    # position is its last LOCAL_POSITION_NED (10 Hz of simulation time), which may be the one just before
    # the crossing: up to one period at MIS_SPEED (1 m/s) short of it
    assert HALF - 0.1 <= seen["position"].position.north_m < HALF + 1.0
    # MAVSDK's Info prints the bytes from the last to the first (so the hash
    # reads in order); the MAVSDK installed here keeps its first 9 digits
    expected = git_hash() or "0" * 16
    shown = seen["version"].flight_sw_git_hash
    assert len(shown) >= 8 and expected.startswith(shown), (shown, expected)
    assert abs(seen["unix_us"] - seen["wall_us"]) < 5e6
    # remaining unknown: MAVSDK passes BATTERY_STATUS's -1 on (NaN in some versions), never a low charge
    assert math.isnan(seen["battery"].remaining_percent) or seen["battery"].remaining_percent == -1.0
