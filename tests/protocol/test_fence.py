"""The geofence through the mission protocol and the core (issue 24, part 4),
and the time and power messages (part 5), in process: every message packed
and parsed by pymavlink as on the wire.

Fence uploads (MISSION_TYPE_FENCE) are accepted, downloaded and cleared;
bad ones refused with their MAV_MISSION result and a STATUSTEXT; a mission
whose reference leaves the fence is refused on upload, and so is a fence
the stored mission would leave; a breach of the estimate enters the
GF_ACTION mode in the very control step it happens, with a STATUSTEXT and
FENCE_STATUS at once."""
from __future__ import annotations

import numpy as np
import pytest

from autopilot.configuration import AutopilotConfig
from autopilot.core import AutopilotCore
from autopilot.parameters import INT32, REAL32
from autopilot.version import git_hash
from uuv_core.config import Section
from uuv_core.geodesy import Origin
from uuv_core.mavlink.fields import decode_text
from uuv_core.mavlink.link import mavlink as M
from uuv_core.mavlink.mission import FENCE, MISSION
from uuv_core.mavlink.modes import Mode
from uuv_core.mavlink.param_encoding import encode

GCS = (255, 190)
DT_US = 20_000
INC, EXC = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CINC = M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION


def wire(msg, src=GCS):
    encoder = M.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    return M.MAVLink(None).decode(bytearray(msg.pack(encoder)))


class Estimate:
    """The core's estimator with the pose the test puts (converged)."""

    def __init__(self, ekf):
        self._ekf = ekf
        self.pose = np.zeros(4)

    def __getattr__(self, name):
        return getattr(self._ekf, name)

    @property
    def p(self):
        return self.pose.copy()

    converged = True


class Bench:
    def __init__(self, *overrides: str):
        self.wall = 1000.0
        config = AutopilotConfig.from_section(Section.load("autopilot.toml").with_overrides(overrides))
        self.origin = Origin.load()
        self.core = AutopilotCore(config, self.origin, clock=lambda: self.wall)
        self.estimate = self.core.flight.ekf = Estimate(self.core.flight.ekf)
        self.time_usec = 0
        self.gcs = []
        self.step()

    def step(self):
        self.time_usec += DT_US
        out = self.core.step(self.time_usec, DT_US * 1e-6, [])
        self.gcs += [wire(m, (1, 1)) for m in out.gcs]
        return out

    def give(self, msg):
        out = self.core.handle_gcs(wire(msg))
        replies = [wire(m, (1, 1)) for m in out.gcs]
        self.gcs += replies
        return replies

    def take(self, kind=None):
        out, self.gcs = self.gcs, []
        return [m for m in out if kind is None or m.get_type() == kind]

    def texts(self):
        return [decode_text(m.text) for m in self.take("STATUSTEXT")]

    def item(self, seq, command, param1, north, east, mtype, z=0.0):
        lat, lon, _ = self.origin.to_global_int(north, east, 0.0)
        return M.MAVLink_mission_item_int_message(1, 1, seq, M.MAV_FRAME_GLOBAL_INT, command, 0, 1, float(param1),
                                                  0.0, 0.0, 0.0, lat, lon, z, mtype)

    def upload(self, items, mtype):
        """Upload ``items`` (messages) of ``mtype``: the final MISSION_ACK's result."""
        self.take()
        replies = self.give(M.MAVLink_mission_count_message(1, 1, len(items), mtype))
        for msg in items:
            requests = [r for r in replies if r.get_type() == "MISSION_REQUEST_INT"]
            if not requests:
                break
            assert requests[-1].mission_type == mtype and requests[-1].seq == msg.seq
            replies = self.give(msg)
        acks = [r for r in replies if r.get_type() == "MISSION_ACK"]
        assert acks and acks[-1].mission_type == mtype, replies
        return acks[-1].type

    def square(self, half=20.0, command=INC):
        corners = [(-half, -half), (-half, half), (half, half), (half, -half)]
        return [self.item(k, command, 4, n, e, FENCE) for k, (n, e) in enumerate(corners)]

    def mission(self, *points):
        """Waypoints (north, east, depth) in a relative-altitude frame."""
        out = []
        for k, (n, e, d) in enumerate(points):
            lat, lon, _ = self.origin.to_global_int(n, e, 0.0)
            out.append(M.MAVLink_mission_item_int_message(1, 1, k, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                          M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0,
                                                          float("nan"), lat, lon, -d, MISSION))
        return out

    def set_param(self, name, value, kind=INT32):
        """PARAM_SET as QGroundControl sends it to PX4 (byte-wise encoded)."""
        self.give(M.MAVLink_param_set_message(1, 1, name.encode(), encode(value, kind), kind))


@pytest.fixture
def bench():
    return Bench()


def test_a_polygon_fence_uploads_downloads_and_clears(bench):
    assert bench.upload(bench.square(), FENCE) == M.MAV_MISSION_ACCEPTED
    assert "geofence: 1 zones" in bench.texts()
    assert len(bench.core.navigator.fence.fence.zones) == 1
    # download: MISSION_COUNT then the items as uploaded, all of type FENCE
    count = [m for m in bench.give(M.MAVLink_mission_request_list_message(1, 1, FENCE))
             if m.get_type() == "MISSION_COUNT"]
    assert count[0].count == 4 and count[0].mission_type == FENCE
    sent = bench.square()
    for k in range(4):
        got = [m for m in bench.give(M.MAVLink_mission_request_int_message(1, 1, k, FENCE))
               if m.get_type() == "MISSION_ITEM_INT"][0]
        assert (got.command, got.x, got.y, got.param1, got.mission_type) == (INC, sent[k].x, sent[k].y, 4.0, FENCE)
    # the mission list is untouched; clearing the fence empties it
    assert bench.core.navigator.missions.count == 0
    acks = [m for m in bench.give(M.MAVLink_mission_clear_all_message(1, 1, FENCE)) if m.get_type() == "MISSION_ACK"]
    assert acks[0].type == M.MAV_MISSION_ACCEPTED and acks[0].mission_type == FENCE
    assert bench.core.navigator.fence.fence.zones == ()
    assert bench.core.navigator.missions.fence == ()


@pytest.mark.parametrize("build, result, words", [
    (lambda b: [b.item(k, INC, 2, k, 0, FENCE) for k in range(2)], M.MAV_MISSION_INVALID_PARAM1, "vertex count 2"),
    (lambda b: [b.item(0, INC, 4, 0, 0, FENCE), b.item(1, INC, 4, 0, 9, FENCE), b.item(2, INC, 3, 9, 9, FENCE)],
     M.MAV_MISSION_INVALID_PARAM1, "not 4 vertices"),
    (lambda b: [b.item(0, CINC, 0.0, 0, 0, FENCE)], M.MAV_MISSION_INVALID_PARAM1, "radius 0 m"),
    (lambda b: [b.item(0, CINC, float("nan"), 0, 0, FENCE)], M.MAV_MISSION_INVALID_PARAM1, "radius nan"),
    (lambda b: [b.item(0, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, FENCE)], M.MAV_MISSION_UNSUPPORTED, "not a fence item"),
])
def test_bad_fences_are_refused_with_their_result_and_a_statustext(bench, build, result, words):
    assert bench.upload(build(bench), FENCE) == result
    assert any(words in t for t in bench.texts())
    assert bench.core.navigator.fence.fence.zones == ()  # nothing stored


def test_a_mission_leaving_the_fence_is_refused_on_upload_and_one_inside_accepted(bench):
    assert bench.upload(bench.square(), FENCE) == M.MAV_MISSION_ACCEPTED
    across = bench.mission((0, 0, 2), (10, 0, 2), (40, 0, 2))
    assert bench.upload(across, MISSION) == M.MAV_MISSION_ERROR
    assert "mission rejected: item 2 leaves the geofence" in bench.texts()
    assert bench.core.navigator.missions.count == 0
    assert bench.upload(bench.mission((0, 0, 2), (10, 0, 2), (10, 10, 2)), MISSION) == M.MAV_MISSION_ACCEPTED


def test_a_fence_the_stored_mission_would_leave_is_refused(bench):
    assert bench.upload(bench.mission((0, 0, 2), (30, 0, 2)), MISSION) == M.MAV_MISSION_ACCEPTED
    assert bench.upload(bench.square(), FENCE) == M.MAV_MISSION_ERROR
    assert "fence: mission item 1 leaves the geofence" in bench.texts()
    assert bench.upload(bench.square(50.0), FENCE) == M.MAV_MISSION_ACCEPTED


def test_gf_max_depth_refuses_a_deep_mission(bench):
    bench.set_param("GF_MAX_DEPTH", 5.0, REAL32)
    assert bench.core.navigator.settings.fence_max_depth == 5.0
    assert bench.upload(bench.mission((0, 0, 2), (10, 0, 8)), MISSION) == M.MAV_MISSION_ERROR
    assert any("goes below GF_MAX_DEPTH" in t for t in bench.texts())


def arm_in_hold(bench):
    assert bench.core.commander.arm(True, force=True)[0] == M.MAV_RESULT_ACCEPTED
    bench.core.commander.enter_mode(Mode.HOLD)
    bench.step()
    bench.take()


@pytest.mark.parametrize("action, number, mode", [("hold", 2, Mode.HOLD), ("surface", 3, Mode.SURFACE)])
def test_a_breach_enters_the_action_mode_in_the_same_control_step(action, number, mode):
    bench = Bench()
    assert bench.upload(bench.square(), FENCE) == M.MAV_MISSION_ACCEPTED
    bench.set_param("GF_ACTION", number)
    assert bench.core.navigator.settings.fence_action == action
    bench.core.commander.enter_mode(Mode.MANUAL)
    assert bench.core.commander.arm(True, force=True)[0] == M.MAV_RESULT_ACCEPTED
    bench.core.commander.enter_mode(Mode.MANUAL)
    bench.step()
    bench.take()
    bench.estimate.pose = np.array([20.5, 0.0, 1.0, 0.0])  # across the north side
    bench.step()
    assert bench.core.state.mode is mode  # this step's demand is the action mode's
    out = bench.take()
    texts = [decode_text(m.text) for m in out if m.get_type() == "STATUSTEXT"]
    assert f"geofence breach: boundary, {action}" in texts
    status = [m for m in out if m.get_type() == "FENCE_STATUS"]
    assert status and (status[0].breach_status, status[0].breach_count, status[0].breach_type) == (
        1, 1, M.FENCE_BREACH_BOUNDARY)
    assert status[0].breach_time == bench.time_usec // 1000
    # back inside: status 0, the count and type kept; a second breach counts 2
    bench.estimate.pose = np.array([0.0, 0.0, 1.0, 0.0])
    bench.step()
    status = bench.take("FENCE_STATUS")
    assert (status[0].breach_status, status[0].breach_count, status[0].breach_type) == (0, 1, M.FENCE_BREACH_BOUNDARY)
    bench.core.commander.enter_mode(Mode.MANUAL)
    bench.estimate.pose = np.array([0.0, 25.0, 1.0, 0.0])
    bench.step()
    assert bench.core.state.mode is mode
    assert bench.take("FENCE_STATUS")[0].breach_count == 2


def test_report_only_and_disabled_change_no_mode(bench):
    assert bench.upload(bench.square(), FENCE) == M.MAV_MISSION_ACCEPTED
    bench.set_param("GF_ACTION", 1)
    arm_in_hold(bench)
    bench.core.commander.enter_mode(Mode.MANUAL)
    bench.estimate.pose = np.array([0.0, -30.0, 1.0, 0.0])
    bench.step()
    assert bench.core.state.mode is Mode.MANUAL
    assert "geofence breach: boundary, report" in bench.texts()
    bench.estimate.pose = np.zeros(4)
    bench.step()
    bench.set_param("GF_ENABLE", 0)
    bench.take()
    bench.estimate.pose = np.array([0.0, -30.0, 1.0, 0.0])
    bench.step()
    assert bench.take("FENCE_STATUS") == [] and bench.core.navigator.fence.breach_count == 1


def test_max_depth_breach_surfaces(bench):
    bench.set_param("GF_MAX_DEPTH", 10.0, REAL32)
    bench.set_param("GF_ACTION", 3)
    arm_in_hold(bench)
    bench.estimate.pose = np.array([0.0, 0.0, 10.5, 0.0])
    bench.step()
    assert bench.core.state.mode is Mode.SURFACE
    assert bench.take("FENCE_STATUS")[0].breach_type == M.FENCE_BREACH_MINALT


def test_fence_status_streams_at_1_hz_of_simulation_time(bench):
    bench.take()
    for _ in range(100):  # 2 s
        bench.step()
    assert 2 <= len(bench.take("FENCE_STATUS")) <= 3


def test_system_time_battery_and_power(bench):
    bench.take()
    bench.wall_unix = 1_766_000_000.5
    bench.core.telemetry.wall = lambda: bench.wall_unix
    for _ in range(60):
        bench.step()
    out = bench.take()
    kinds = {m.get_type(): m for m in out}
    st = kinds["SYSTEM_TIME"]
    assert st.time_unix_usec == 1_766_000_000_500_000
    assert abs(st.time_boot_ms - bench.time_usec // 1000) <= 1000  # the simulation's clock
    sys = kinds["SYS_STATUS"]
    assert (sys.voltage_battery, sys.current_battery, sys.battery_remaining) == (48000, -1, -1)
    bat = kinds["BATTERY_STATUS"]
    assert bat.voltages[0] == 48000 and list(bat.voltages[1:]) == [65535] * 9
    assert (bat.battery_remaining, bat.current_battery, bat.battery_function) == (-1, -1, M.MAV_BATTERY_FUNCTION_ALL)
    power = kinds["POWER_STATUS"]
    assert (power.Vcc, power.Vservo) == (5000, 48000)
    assert power.flags == M.MAV_POWER_STATUS_BRICK_VALID | M.MAV_POWER_STATUS_SERVO_VALID
    bench.set_param("BAT_V_TETHER", 24.5, REAL32)
    bench.take()
    for _ in range(60):
        bench.step()
    assert bench.take("BATTERY_STATUS")[0].voltages[0] == 24500


def test_autopilot_version_carries_vendor_product_uid_and_the_git_hash(bench):
    bench.take()
    bench.give(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                              M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
    version = bench.take("AUTOPILOT_VERSION")[0]
    assert (version.vendor_id, version.product_id, version.uid) == (0x4641, 1, 0x46414C434F4E0001)
    assert version.middleware_sw_version >> 8 == 0x000100  # 0.1.0, the package's
    shown = "".join(f"{version.flight_custom_version[7 - i]:02x}" for i in range(8))  # as MAVSDK's Info prints it
    expected = git_hash()
    assert shown == (expected[:16] if expected else "0" * 16)
