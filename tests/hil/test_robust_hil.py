"""fbstt_robust over MAVLink on water its model does not know: the real
programs, `uuv-sim --current 0.2 90` (a 0.2 m/s current flowing east) and
`uuv-autopilot --controller fbstt_robust --set model.inertia_scale=0.85`
(the autopilot's inertia 15 % low), with the paper's sensor noise."""
import numpy as np
import pytest

from gcs_tools.flight_record import record_from_messages

from tests.support.hil_harness import HilSession

pytestmark = pytest.mark.hil

HELIX_S = 100.0


def test_fbstt_robust_flies_the_helix_in_a_current_with_a_wrong_model(tmp_path):
    with HilSession(tmp_path, noise=True, sim_args=["--current", "0.2", "90"],
                    autopilot_args=["--controller", "fbstt_robust", "--set", "model.inertia_scale=0.85"]) as session:
        session.fly_helix(timeout=400.0)
        messages = session.recorded("HIL_STATE_QUATERNION") + session.recorded("DEBUG_FLOAT_ARRAY")
        texts = session.statustexts()
    record = record_from_messages(messages, session.origin, "fbstt_robust", "hil")
    assert any("mission complete" in t for t in texts)
    # the mission completes when the (governed) path reaches its end: the
    # mission time then, less the helix's 100 s, is how late the path ran
    lag = float(record.t[-1]) - HELIX_S
    assert 0.0 <= lag < 40.0, lag
    # every step's demand within the thrusters (the controller's T_bar, before the actuator clip)
    assert float(np.max(np.abs(record.T_demand))) <= 1.0 + 1e-6
    # the truth against the path the autopilot tracked (CTRL p_ref) over the last 50 s of the helix
    e = record.tracking_error()[:, :3]
    tail = (record.t >= record.t[-1] - 50.0)
    rms = float(np.sqrt(np.mean(np.sum(e[tail] ** 2, axis=1))))
    assert rms < 0.1, rms
