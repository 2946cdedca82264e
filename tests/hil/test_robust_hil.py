"""fbstt_robust over MAVLink on water its model does not know, scored on
the mission's clock: the real programs, the paper's sensor noise, the helix
uploaded as waypoints from the simulator's default pose (10 m off the
helix's start), and the vehicle scored from its true pose against where the
helix is at each mission time (a path flown late counts as off it).

- `uuv-sim --current 0.2 225` (0.2 m/s flowing south-west) and
  `uuv-autopilot --controller fbstt_robust --set model.inertia_scale=0.85
  --set model.damping_scale=1.2`: the autopilot's inertia 15 % low and its
  damping 20 % high;
- `uuv-sim --set true_vehicle.net_buoyancy_scale=3`: the true vehicle three
  times as buoyant as the autopilot's model (a constant 9.8 N upward error).
"""
import numpy as np
import pytest

from gcs_tools.flight_record import record_from_messages
from gcs_tools.run_record import summarize

from tests.support.hil_harness import HilSession

pytestmark = pytest.mark.hil

HELIX_S = 100.0
CASES = {
    "current_and_model_error": (["--current", "0.2", "225"],
                                ["--set", "model.inertia_scale=0.85", "--set", "model.damping_scale=1.2"]),
    "buoyancy_error": (["--set", "true_vehicle.net_buoyancy_scale=3"], []),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_fbstt_robust_flies_the_helix_on_time(tmp_path, case):
    sim_args, autopilot_args = CASES[case]
    with HilSession(tmp_path, noise=True, sim_args=sim_args,
                    autopilot_args=["--controller", "fbstt_robust", *autopilot_args]) as session:
        session.fly_helix(timeout=400.0)
        messages = session.recorded("HIL_STATE_QUATERNION") + session.recorded("DEBUG_FLOAT_ARRAY")
        texts = session.statustexts()
    assert any("mission complete" in t for t in texts)
    record = record_from_messages(messages, session.origin, "fbstt_robust", "hil")
    summary = summarize(record)
    # the record is the mission's clock, 0 to 100 s, whatever the path's lag
    assert abs(float(record.t[-1]) - HELIX_S) < 0.05, record.t[-1]
    # the governor's lag at the end, as CTRL reports it
    assert 0.0 <= summary["path_lag_final_s"] <= 0.05, summary["path_lag_final_s"]
    # every step's demand within the thrusters (the controller's T_bar, before the actuator clip)
    assert summary["peak_abs_thrust_demand"] <= 1.0 + 1e-6
    # the truth against the helix at mission time over 50-100 s, and at its end
    assert summary["rms_error_last_50s"] < 0.1, summary["rms_error_last_50s"]
    assert summary["final_position_error"] < 0.1, summary["final_position_error"]
    # the disturbance estimate reaches the ground station: finite on every CTRL of the mission
    ctrl = [m for m in messages if m.get_type() == "DEBUG_FLOAT_ARRAY"]
    d = np.array([m.data[34:38] for m in ctrl[-500:]])
    assert np.all(np.isfinite(d))
    if case == "buoyancy_error":
        # the model lacks 2 x 4.905 N of upward force: d_Z ~ -9.8 N (NED: z down)
        assert abs(float(np.median(d[:, 2])) + 9.81) < 2.0, np.median(d[:, 2])
