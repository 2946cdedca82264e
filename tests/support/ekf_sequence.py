"""A fixed EKF run for regression checks: the full sensor suite (the paper's
noise, seed 3) on the paper's helix with the helix's tau, a 1 km prior
offset (the first fix re-initialises the position) and a 50 m acoustic
offset for 0.6 s (gated) and for 2 s (gated, then a reset).

:func:`record` returns the state and covariance every ``every`` steps; it
uses only the estimator's long-standing public API, so the same function
run against another checkout gives comparable numbers
(``python tests/support/ekf_sequence.py MODE`` prints them as JSON).
"""
from __future__ import annotations

import json
import sys
from dataclasses import replace

import numpy as np

from autopilot.estimator import EstimatorSettings, FalconEKF
from autopilot.reference import Helix
from sim_vehicle.sensors import SensorSuite
from uuv_core.config import Section
from uuv_core.falcon import Falcon, FalconParameters

DT = 0.02


def record(prediction: str, duration: float = 20.0, every: int = 50, **settings_changes) -> dict[str, list]:
    settings = replace(EstimatorSettings.from_config(Section.load("estimator_example.toml").section("estimator")),
                       prediction=prediction, **settings_changes)
    model = Falcon(FalconParameters.load())
    sensors = SensorSuite.from_config(Section.load("sensors.toml").section("sensors"), np.random.default_rng(3))
    helix = Helix(duration=duration)
    ekf = FalconEKF(settings, model)
    offset = np.array([50.0, 0.0])
    xs, Ps = [], []
    for k in range(int(round(duration / DT)) + 1):
        t = k * DT
        ref = helix.sample(t)
        fresh = sensors.sample(t, ref.p + np.array([1000.0, 0.0, 0.0, 0.0]), ref.v, ref.v_dot)
        if 10.0 <= t < 10.6 or 15.0 <= t < 17.0:
            fresh = [m._replace(value=m.value + offset) if m.kind == "position" else m for m in fresh]
        ekf.handle_all(fresh)
        ekf.predict(DT, model.inverse_dynamics(ref.v, ref.v_dot))
        if k % every == 0:
            xs.append(ekf.x[:8].tolist())
            Ps.append(ekf.P[:8, :8].tolist())
    return {"x": xs, "P": Ps, "counters": ekf.counters}


if __name__ == "__main__":
    print(json.dumps(record(sys.argv[1])))
