"""Survey plans over MAVLink with the real programs and the paper's sensor
noise: a lawnmower written by `uuv-gcs mission survey` as a QGroundControl
.plan with a Survey item, its first waypoint 10 m from the vehicle, uploaded
by `uuv-gcs mission upload` (fbstt) and through the mission protocol by the
harness's ground station (fbstt_robust), flown from where the vehicle is.
Scored on the simulator's true pose against the planned legs."""
from __future__ import annotations

import bisect
import json

import numpy as np
import pytest

from gcs_tools.flight_record import truth_pose
from gcs_tools.mission_files import read_mission_file
from uuv_core.mavlink.mission import MissionItem
from uuv_core.mavlink.modes import Mode

from tests.hil.test_gcs_cli import gcs
from tests.support.missions import off_legs
from tests.support.hil_harness import HilSession, free_udp_port

pytestmark = pytest.mark.hil

RADIUS = 1.0  # MIS_ACC_RAD
DEPTH = 5.0


def survey_plan(tmp_path):
    """A 20 m x 15 m box, transects 5 m apart at 5 m depth: 3 lanes of 20 m joined by 5 m legs."""
    gcs("mission", "survey", "--polygon", "0,0 20,0 20,15 0,15", "--spacing", "5", "--depth", str(DEPTH),
        "--save", str(tmp_path / "survey"))
    path = tmp_path / "survey.plan"
    assert json.loads(path.read_text())["mission"]["items"][0]["complexItemType"] == "survey"
    return path


def local_waypoints(session, items):
    return np.array([session.origin.to_local(m.x * 1e-7, m.y * 1e-7, session.origin.altitude + m.z)
                     for m in items if m.command == 16])


@pytest.mark.parametrize("controller, uploader", [("fbstt", "uuv-gcs"), ("fbstt_robust", "mission protocol")])
def test_a_survey_plan_is_flown_from_the_vehicle_on_its_legs(tmp_path, controller, uploader):
    plan = survey_plan(tmp_path)
    items = read_mission_file(plan)
    cli_port = free_udp_port()
    probe = HilSession(tmp_path)  # only for its origin, before the programs start
    P = local_waypoints(probe, items)
    assert len(P) == 6 and np.allclose(P[:, 2], DEPTH, atol=0.01)
    start = [P[0, 0] - 10.0, P[0, 1], 0.0, 0.0]  # at the surface, 10 m short of the first waypoint
    with HilSession(tmp_path, noise=True,
                    sim_args=["--set", f"initial.pose=[{', '.join(f'{x:.3f}' for x in start)}]"],
                    autopilot_args=["--controller", controller, "--gcs", f"127.0.0.1:{cli_port}"]) as session:
        assert session.link.param_get("MIS_START").value == 0  # from the vehicle: the default
        if uploader == "uuv-gcs":
            out = gcs("mission", "upload", str(plan), port=cli_port).stdout
            assert "ACCEPTED" in out, out
        else:
            assert session.link.upload_mission([MissionItem.from_message(m).to_int_message(1, 1)
                                                for m in items]) == 0
        downloaded = session.link.download_mission()
        assert [(m.command, m.x, m.y, m.z) for m in downloaded] == [(m.command, m.x, m.y, m.z) for m in items]
        session.arm_when_ready()
        assert session.link.set_mode(Mode.MISSION) == 0
        assert session.wait_statustext("mission complete", 400.0) is not None, session.statustexts()[-5:]
        truth = [(t, truth_pose(m, session.origin)[0]) for t, m in session.messages["HIL_STATE_QUATERNION"]]
        reached = [(t, m.seq) for t, m in session.messages["MISSION_ITEM_REACHED"]]
        record = session.flight_record()
    assert "mission started from the vehicle" in " ".join(session.statustexts())
    # each waypoint reported once, in order, with the vehicle inside its radius (the truth at that moment)
    times = [t for t, _ in truth]
    assert [seq for _, seq in reached] == list(range(6))
    misses = []
    for t, seq in reached:
        k = max(bisect.bisect_right(times, t) - 1, 0)
        misses.append(float(np.linalg.norm(truth[k][1][:3] - P[seq])))
    assert max(misses) < RADIUS, misses
    # after the leg to the first waypoint (mission time >= 0): on the legs within 0.2 m, corners within the radius
    legs = list(zip(P[:-1], P[1:]))
    p_true = record.p_true
    assert float(np.linalg.norm(p_true[0, :3] - P[0])) < 0.2
    corner = np.array([min(np.linalg.norm(p[:2] - w[:2]) for w in P[:-1]) <= 2.0 for p in p_true])
    cross = max(off_legs(p, legs) for p in p_true[~corner])
    depth = float(np.max(np.abs(p_true[~corner, 2] - DEPTH)))
    assert cross < 0.2 and depth < 0.2, (cross, depth)
    assert max(off_legs(p, legs) for p in p_true[corner]) < RADIUS
    assert float(np.max(np.abs(record.T_demand))) <= 1.0 + 1e-6
    print(f"\n{controller}: cross-track max {cross:.3f} m, depth max {depth:.3f} m, "
          f"reached at {max(misses):.2f} m at most, peak demand {np.max(np.abs(record.T_demand)):.2f}")

