"""MAVSDK (PyPI ``mavsdk``, the C++ library through its Python binding)
against the real simulator and autopilot: it connects as an offboard API
does, reads the parameters, uploads and downloads the paper's helix, arms,
starts the mission, follows its progress to the end, holds, returns
(surfaces) and disarms, and what its telemetry shows is checked against the
configuration, the site origin and the helix.

The simulator runs in lockstep, so the flight is the same whatever else
the machine is doing, paced to at most 5x real time (``--max-speed``, PX4's
speed factor): the autopilot's streams are timed in simulated seconds, and
unpaced on a fast machine they come 25x faster than real time, more than
MAVSDK's Python subscriptions keep up with (it drops callbacks).  MAVSDK
waits for answers on the wall clock: the autopilot answers commands and the
mission protocol at once and sends its HEARTBEAT on the wall clock.
"""
from __future__ import annotations

import asyncio
import math
import struct
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mavsdk.asyncio", reason="MAVSDK 4.x not installed (pip install '.[test]')")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.mission_raw import MissionItem  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState  # noqa: E402

from autopilot.parameters import INT32, autopilot_parameters  # noqa: E402
from gcs_tools.vehicle_link import helix_mission_items  # noqa: E402
from uuv_core.helix import HelixPath  # noqa: E402

from tests.support.hil_harness import HilSession, free_udp_port  # noqa: E402

pytestmark = pytest.mark.hil

ROOT = Path(__file__).resolve().parents[2]
#: lockstep waits out a loaded machine's scheduling stalls instead of
#: freewheeling after 0.5 s (the failsafes are not what is tested here),
#: paced to at most 5x real time
SIM_ARGS = ["--set", "hil.autopilot_timeout=10.0", "--max-speed", "5"]
#: the logging streams (truth and controller internals, 50 Hz of simulated
#: time each) are off: no ground station here reads them, and they would be
#: the bulk of the traffic each client parses
OVERRIDES = {("failsafe", "sensor_timeout"): 10.0, ("telemetry", "HIL_STATE_QUATERNION"): 0.0,
             ("telemetry", "DEBUG_FLOAT_ARRAY"): 0.0}
AUTOPILOT_ARGS = [arg for (section, key), value in OVERRIDES.items() for arg in ("--set", f"{section}.{key}={value}")]
#: MAVSDK's telemetry position is the EKF estimate in degE7 (1e-7 deg = 1.1 cm)
END_TOLERANCE = 0.2


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    """Simulator (lockstep) and autopilot, which also sends to the
    port MAVSDK listens on (udpin, as an offboard API does on 14540)."""
    port = free_udp_port()
    session = HilSession(tmp_path_factory.mktemp("mavsdk"), sim_args=SIM_ARGS,
                         autopilot_args=["--gcs", f"127.0.0.1:{port}", *AUTOPILOT_ARGS]).start()
    yield session, port
    session.stop()


async def connect(mavsdk: Mavsdk, port: int):
    await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = await mavsdk.first_autopilot(timeout_s=20.0)
    assert system is not None, "MAVSDK saw no autopilot within 20 s"
    return system


def ground_station() -> Mavsdk:
    return Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))


async def until(poll, accept, timeout: float, what: str):
    """Poll ``poll()`` (a MAVSDK getter of the latest value) until ``accept``
    takes its value; the value, or AssertionError with the last one seen."""
    deadline = time.monotonic() + timeout
    value = None
    while time.monotonic() < deadline:
        value = await poll()
        if accept(value):
            return value
        await asyncio.sleep(0.05)
    raise AssertionError(f"{what}: not within {timeout} s (last seen {value!r})")


def float32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or float32(a) == float32(b)


def as_mavsdk(msg) -> MissionItem:
    """A pymavlink MISSION_ITEM_INT as MAVSDK's MissionRaw item."""
    return MissionItem(seq=msg.seq, frame=msg.frame, command=msg.command, current=msg.current,
                       autocontinue=msg.autocontinue, param1=msg.param1, param2=msg.param2, param3=msg.param3,
                       param4=msg.param4, x=msg.x, y=msg.y, z=msg.z, mission_type=msg.mission_type)


class Recorder:
    """MAVSDK's telemetry subscriptions recorded with the wall time each value
    arrived, so the test can ask what MAVSDK showed at a given moment."""

    def __init__(self):
        self.series: dict[str, list] = {}
        self._tasks: list[asyncio.Task] = []

    def follow(self, name: str, subscription) -> None:
        self.series[name] = samples = []

        async def run():
            async for value in subscription:
                samples.append((time.monotonic(), value))

        self._tasks.append(asyncio.create_task(run()))

    def between(self, name: str, t0: float, t1: float) -> list:
        return [v for t, v in self.series[name] if t0 <= t <= t1]

    def first(self, name: str, accept, since: float = 0.0) -> tuple[float, object] | None:
        return next(((t, v) for t, v in self.series[name] if t >= since and accept(v)), None)

    def nearest(self, name: str, t: float):
        return min(self.series[name], key=lambda sample: abs(sample[0] - t))[1]

    async def stop(self) -> None:
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)


FIELDS = ("seq", "frame", "command", "current", "autocontinue", "x", "y", "mission_type")
FLOATS = ("param1", "param2", "param3", "param4", "z")


def test_parameters_read_bytewise_equal_the_configuration(vehicle):
    """Param.get_all_params decodes INT32 values byte-wise (MAVSDK does so for
    every autopilot but ArduPilot): each must equal the configured value."""
    _, port = vehicle
    config = tomllib.loads((ROOT / "configs" / "autopilot.toml").read_text())
    for (section, key), value in OVERRIDES.items():
        config[section][key] = value
    table = {d.name: d for d in autopilot_parameters(config)}

    async def read():
        async with ground_station() as mavsdk:
            system = await connect(mavsdk, port)
            autopilot = (await system.autopilot_type()).name, (await system.vehicle_type()).name
            return autopilot, await ParamAsync(system).get_all_params()

    autopilot, params = asyncio.run(read())
    assert autopilot == ("PX4", "SUBMARINE")
    ints = {p.name: p.value for p in params.int_params}
    floats = {p.name: p.value for p in params.float_params}
    print(f"MAVSDK read {len(ints)} INT32 and {len(floats)} REAL32 parameters")
    # the configured values, read from the file itself
    assert ints["MPC_HORIZON"] == config["mpc"]["horizon_steps"] == 25
    assert ints["CTL_TYPE"] == 0 and config["control"]["controller"] == "fbstt"
    assert ints["FS_GCS_ACT"] == 1 and config["failsafe"]["gcs_action"] == "hold"
    assert floats["SMC_K1"] == pytest.approx(config["sliding_mode"]["K1"])
    assert ints["SYS_AUTOSTART"] != 0 and ints["COM_RC_IN_MODE"] == 1
    # and every parameter of the autopilot's table, each in its own type
    assert set(ints) | set(floats) == set(table)
    for name, value in ints.items():
        assert table[name].type == INT32 and value == table[name].default, name
    for name, value in floats.items():
        assert table[name].type != INT32 and value == float32(table[name].default), name




def assert_in_the_loop(session) -> None:
    """The simulator and the autopilot stayed in lockstep throughout."""
    lapses = [text for text in session.statustexts() if "freewheel" in text or "sensor stream lost" in text]
    assert not lapses, f"the autopilot fell out of the loop: {lapses}"


def wrap_deg(angle: float) -> float:
    return (angle + 180.0) % 360.0 - 180.0


def test_mavsdk_flies_the_helix_then_holds_returns_and_disarms(vehicle):
    """MissionRaw upload and download of the helix, arm, start_mission,
    mission_progress to the end, hold, return_to_launch, disarm; MAVSDK's
    telemetry throughout: flight mode, landed state, position, attitude."""
    session, port = vehicle
    origin = session.origin
    items = helix_mission_items(origin)
    assert len(items) == 102
    helix = HelixPath()
    p_end, _ = helix.pose(helix.duration)
    rec = Recorder()
    t: dict[str, float] = {}
    seen: dict[str, object] = {}

    async def fly():
        async with ground_station() as mavsdk:
            system = await connect(mavsdk, port)
            tel, action, mission = TelemetryAsync(system), ActionAsync(system), MissionRawAsync(system)
            # GLOBAL_POSITION_INT at 25 Hz (of simulated time): a fix every 4 cm along the helix
            await tel.set_rate_position(25.0)
            for name in ("position", "attitude_euler", "attitude_quaternion", "flight_mode", "landed_state",
                         "in_air", "armed"):
                rec.follow(name, getattr(tel, f"subscribe_{name}")())
            rec.follow("progress", mission.subscribe_mission_progress())

            # the paper's set-up: the helix on the clock from t = 0 (MIS_START 1), the vehicle 10 m off
            await ParamAsync(system).set_param_int("MIS_START", 1)
            await mission.upload_mission([as_mavsdk(m) for m in items])
            seen["downloaded"] = await mission.download_mission()

            # disarmed, holding, at rest: ON_GROUND for a submarine
            await until(tel.armed, lambda a: a is False, 5.0, "disarmed at start")
            seen["mode_start"] = await until(tel.flight_mode, lambda m: m is not FlightMode.UNKNOWN, 5.0, "a mode")
            seen["landed_start"] = await until(tel.landed_state, lambda s: s is not LandedState.UNKNOWN, 5.0,
                                               "landed state")
            seen["home"] = await until(tel.home, lambda h: not math.isnan(h.latitude_deg), 10.0, "home position")
            await until(tel.health, lambda h: h.is_armable and h.is_global_position_ok, 30.0, "armable")
            seen["position_start"] = await tel.position()

            await action.arm()
            t["armed"] = time.monotonic()
            await until(tel.armed, lambda a: a is True, 3.0, "armed")
            await mission.start_mission()
            t["start"] = time.monotonic()
            await until(tel.flight_mode, lambda m: m is FlightMode.MISSION, 3.0, "MISSION")
            done = await until(mission.mission_progress, lambda p: p.total > 0 and p.current == p.total,
                               120.0, "mission progress to the end")
            # MAVSDK's is_mission_finished can follow its progress stream by a few of its updates
            seen["done"] = (done.current, done.total,
                            await until(mission.is_mission_finished, lambda f: f, 3.0, "mission finished"))
            await until(tel.flight_mode, lambda m: m is FlightMode.HOLD, 3.0, "HOLD after the mission")
            t["after"] = time.monotonic()

            await action.hold()
            seen["mode_hold"] = await until(tel.flight_mode, lambda m: m is FlightMode.HOLD, 3.0, "HOLD")

            t["rtl"] = time.monotonic()
            depth0 = -(await tel.position()).relative_altitude_m
            await action.return_to_launch()
            await until(tel.flight_mode, lambda m: m is FlightMode.RETURN_TO_LAUNCH, 3.0, "RETURN_TO_LAUNCH")
            risen = await until(tel.position, lambda p: -p.relative_altitude_m < depth0 - 0.3, 20.0,
                                "rising after RTL")
            seen["rise"] = (depth0, -risen.relative_altitude_m)
            seen["landed_rtl"] = await until(tel.landed_state, lambda s: s is LandedState.LANDING, 3.0, "LANDING")

            t["disarm"] = time.monotonic()
            await action.disarm()
            await until(tel.armed, lambda a: a is False, 3.0, "disarmed")
            await until(tel.landed_state, lambda s: s is LandedState.ON_GROUND, 5.0, "ON_GROUND when disarmed")
            await ParamAsync(system).set_param_int("MIS_START", 0)  # back to the default for the module's other tests
            t["end"] = time.monotonic()
            await rec.stop()

    start = time.monotonic()
    asyncio.run(fly())
    print(f"MAVSDK session: {time.monotonic() - start:.1f} s wall")
    assert_in_the_loop(session)

    # MissionRaw download identical to the upload, field by field
    downloaded = seen["downloaded"]
    assert len(downloaded) == len(items)
    for up, down in zip(items, downloaded):
        for name in FIELDS:
            assert getattr(down, name) == getattr(up, name), (up.seq, name)
        for name in FLOATS:
            assert same(getattr(down, name), getattr(up, name)), (up.seq, name, getattr(down, name))

    # before arming: HOLD, ON_GROUND, home at the site origin
    assert seen["mode_start"] is FlightMode.HOLD
    assert seen["landed_start"] is LandedState.ON_GROUND
    start_pose = tomllib.loads((ROOT / "configs" / "sim.toml").read_text())["initial"]["pose"]
    pos = seen["position_start"]
    at_rest = origin.to_local(pos.latitude_deg, pos.longitude_deg, origin.altitude)[:2] + (-pos.relative_altitude_m,)
    assert np.linalg.norm(np.array(at_rest) - start_pose[:3]) < END_TOLERANCE, f"at rest at {at_rest}"
    home = seen["home"]
    assert home.latitude_deg == pytest.approx(origin.latitude, abs=1e-7)
    assert home.longitude_deg == pytest.approx(origin.longitude, abs=1e-7)
    assert home.relative_altitude_m == pytest.approx(0.0, abs=0.01)

    # the mission: MISSION and IN_AIR from its start to its end, then HOLD
    t_done, last = rec.first("progress", lambda p: p.total > 0 and p.current == p.total)
    assert (last.current, last.total) == (102, 102) and seen["done"] == (102, 102, True)
    t_mission, _ = rec.first("flight_mode", lambda m: m is FlightMode.MISSION, since=t["start"])
    t_hold, _ = rec.first("flight_mode", lambda m: m is FlightMode.HOLD, since=t_mission)
    assert set(rec.between("flight_mode", t_mission, t_hold - 0.01)) == {FlightMode.MISSION}
    assert set(rec.between("landed_state", t["armed"] + 0.5, t["rtl"])) == {LandedState.IN_AIR}
    assert set(rec.between("in_air", t["armed"] + 0.5, t["disarm"])) == {True}
    progress = [p.current for p in rec.between("progress", t_mission, t_done)]
    # item by item: never backwards, and most items seen (MAVSDK's subscription
    # may coalesce updates that come faster than it reads them; every
    # MISSION_ITEM_REACHED in order is checked on the wire by the QGC replay)
    assert progress == sorted(progress) and len(set(progress)) > 50

    # MAVSDK's position (the EKF estimate): on the helix over its second half, at its end when it completes
    def local(pos) -> np.ndarray:
        north, east, _ = origin.to_local(pos.latitude_deg, pos.longitude_deg, origin.altitude)
        return np.array([north, east, -pos.relative_altitude_m])

    t_half, _ = rec.first("progress", lambda p: p.current >= 51)
    track = np.array([local(p) for p in rec.between("position", t_half, t_done)])
    curve = np.array([helix.pose(s)[0][:3] for s in np.arange(45.0, helix.duration + 1e-9, 0.01)])
    off_path = np.min(np.linalg.norm(track[:, None, :] - curve[None, :, :], axis=2), axis=1)
    end = local(rec.nearest("position", t_done))
    error = end - p_end[:3]
    yaw_end = math.degrees(math.atan2(math.sin(p_end[3]), math.cos(p_end[3])))
    yaw = rec.nearest("attitude_euler", t_done).yaw_deg
    q = rec.nearest("attitude_quaternion", t_done)
    yaw_q = math.degrees(2.0 * math.atan2(q.z, q.w))
    print(f"lockstep: the 100 s helix in {t_done - t_mission:.1f} s wall")
    print(f"MAVSDK track: {len(track)} fixes over the second half, off the helix: median "
          f"{np.median(off_path):.3f} m, max {off_path.max():.3f} m at fix {np.argmax(off_path)}; "
          f"at completion {np.round(end, 3)} m, error {np.linalg.norm(error):.3f} m, "
          f"yaw {yaw:.2f} deg (helix {yaw_end:.2f})")
    assert len(track) > 500 and off_path.max() < END_TOLERANCE
    assert np.linalg.norm(error) < END_TOLERANCE
    assert all(p.absolute_altitude_m == pytest.approx(origin.altitude + p.relative_altitude_m, abs=0.01)
               for p in rec.between("position", t_half, t_done))
    assert abs(wrap_deg(yaw - yaw_end)) < 2.0 and abs(wrap_deg(yaw_q - yaw_end)) < 2.0

    # hold, return to launch (surface: LANDING, still in the water), disarm
    assert seen["mode_hold"] is FlightMode.HOLD
    t_rtl, _ = rec.first("flight_mode", lambda m: m is FlightMode.RETURN_TO_LAUNCH, since=t["rtl"])
    assert set(rec.between("flight_mode", t_rtl, t["disarm"])) == {FlightMode.RETURN_TO_LAUNCH}
    assert seen["landed_rtl"] is LandedState.LANDING
    assert set(rec.between("landed_state", t_rtl + 0.5, t["disarm"])) <= {LandedState.LANDING}
    depth0, depth1 = seen["rise"]
    print(f"RTL: depth {depth0:.2f} m -> {depth1:.2f} m")
    assert depth0 > 45.0 and depth1 < depth0 - 0.3
    assert rec.series["armed"][-1][1] is False
