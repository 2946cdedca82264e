"""Hardware-in-the-loop over loopback: uuv-sim and uuv-autopilot as separate
processes, a pymavlink ground station in the test (issue #3, items 1-2)."""
import math

import numpy as np
import pytest

from autopilot.configuration import AutopilotConfig
from autopilot.reference import Helix
from studies.closed_loop import HelixMission, fly_in_process
from gcs_tools.flight_record import record_from_messages
from gcs_tools.run_record import summarize
from sim_vehicle.configuration import SimConfig
from uuv_core.config import Section

from tests.support.hil_harness import HilSession

pytestmark = pytest.mark.hil


def _flight(tmp_path_factory, noise: bool):
    with HilSession(tmp_path_factory.mktemp("hil"), noise=noise) as session:
        wall = session.fly_helix()
        messages = session.recorded("HIL_STATE_QUATERNION") + session.recorded("DEBUG_FLOAT_ARRAY")
        record = record_from_messages(messages, session.origin, "fbstt", "noise" if noise else "constrained")
        return record, wall, session.statustexts()


@pytest.fixture(scope="module")
def noise_free(tmp_path_factory):
    return _flight(tmp_path_factory, noise=False)


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    return _flight(tmp_path_factory, noise=True)


@pytest.fixture(scope="module")
def in_process():
    study = Section.load("study.toml")
    mission = HelixMission.from_config(study.section("mission"), 100.0)
    record = fly_in_process("fbstt", "constrained", AutopilotConfig.load(), SimConfig.load(),
                            mission.waypoint_trajectory(), mission.helix, 100.0)
    return record


def _helix_error(record):
    helix = Helix()
    desired = np.array([helix.sample(t).p for t in record.t])
    e = desired - record.p_true
    e[:, 3] = (e[:, 3] + math.pi) % (2 * math.pi) - math.pi
    return e


def test_the_whole_mission_arrived(noise_free):
    record, wall, texts = noise_free
    assert "mission started on the clock" in texts and any("mission complete" in t for t in texts)
    # every 20 ms step of the 100 s mission, joined truth + controller telemetry
    assert len(record.t) >= 0.98 * 5000
    assert record.t[0] < 0.05 and record.t[-1] > 99.9
    print(f"HIL helix, noise-free: {wall:.1f} s wall for 100 s ({100 / wall:.0f}x real time)")


def test_fbstt_tracks_the_helix_without_noise(noise_free, in_process):
    record, _, _ = noise_free
    e = _helix_error(record)
    end = np.argmin(np.abs(record.t - 100.0))
    for axis in range(3):
        assert abs(e[end, axis]) < 0.05, f"axis {axis}: final error {e[end, axis]:.4f} m"
    summary = summarize(record)
    reached = summarize(in_process)["peak_abs_thrust_demand"]
    print(f"HIL peak demand {summary['peak_abs_thrust_demand']:.4f}, in-process {reached:.4f}")
    assert summary["peak_abs_thrust_demand"] <= reached + 0.01
    assert summary["peak_abs_thrust_demand"] <= 1.0


def test_lockstep_hil_reproduces_the_in_process_run(noise_free, in_process):
    """Issue #3, item 2: the same objects over MAVLink give the same flight."""
    record, _, _ = noise_free
    ref = in_process
    gap = np.empty(len(record.t))
    for axis in range(3):
        gap_axis = record.p_true[:, axis] - np.interp(record.t, ref.t, ref.p_true[:, axis])
        gap = np.maximum(gap, np.abs(gap_axis)) if axis else np.abs(gap_axis)
    print(f"HIL vs in-process: max position difference {gap.max():.4f} m")
    assert gap.max() < 0.05


def test_fbstt_tracks_the_helix_with_the_papers_noise(noisy):
    record, _, _ = noisy
    e = _helix_error(record)
    last = record.t >= record.t[-1] - 50.0
    rms = float(np.sqrt(np.mean(np.sum(e[last, :3] ** 2, axis=1))))
    peak = summarize(record)["peak_abs_thrust_demand"]
    print(f"HIL helix with noise: RMS(last 50 s) {rms:.4f} m, peak demand {peak:.4f}")
    assert rms < 0.15
    assert peak <= 1.0
