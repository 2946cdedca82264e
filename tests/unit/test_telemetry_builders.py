"""The CTRL record against its layout: every field where CTRL_LAYOUT puts it."""
from __future__ import annotations

import math

import numpy as np

from autopilot.telemetry import Snapshot, ctrl_array
from uuv_core.mavlink.ctrl import CTRL_LAYOUT, CTRL_LENGTH
from uuv_core.mavlink.modes import Mode


def _snapshot(p_ref=None, P=None) -> Snapshot:
    P = np.diag([0.04, 0.09, 0.16, 0.01, 1, 1, 1, 1]) if P is None else P
    return Snapshot(time_usec=1_234_000, armed=True, mode=Mode.MISSION, system_status=4,
                    p=np.array([1.0, 2.0, 3.0, 3.1]), v=np.zeros(4), P=P,
                    T_applied=np.array([0.1, 0.2, 0.3, 0.4, 0.5]), T_demand=np.array([1.1, 1.2, 1.3, 1.4, 1.5]),
                    v_c=np.array([0.6, 0.7, 0.8, 0.9]), p_ref=p_ref, v_ref_world=None, mission_time=12.5,
                    controller_us=55.0, sensors_healthy=True, estimator_us=88.0, autopilot_us=150.0)


def _fields(msg) -> dict[str, list[float]]:
    data = list(msg.data)
    assert len(data) == CTRL_LENGTH
    return {name: data[sl] for name, sl in CTRL_LAYOUT.items()}


def test_every_field_is_where_the_layout_says():
    p_ref = np.array([1.5, 1.0, 3.25, -3.1])
    msg = ctrl_array(_snapshot(p_ref))
    f = _fields(msg)
    assert msg.time_usec == 1_234_000 and msg.array_id == 1
    expected = {"T_demand": [1.1, 1.2, 1.3, 1.4, 1.5], "T_applied": [0.1, 0.2, 0.3, 0.4, 0.5],
                "v_c": [0.6, 0.7, 0.8, 0.9], "p_ref": list(p_ref), "mission_time": [12.5],
                "controller_us": [55.0], "position_std": [0.2, 0.3, 0.4], "estimator_us": [88.0],
                "autopilot_us": [150.0]}
    for name, values in expected.items():
        np.testing.assert_allclose(f[name], values, rtol=1e-6, err_msg=name)  # float32 on the wire
    # the error is p_ref - p with the heading wrapped: -3.1 - 3.1 = -6.2 -> 2 pi - 6.2
    np.testing.assert_allclose(f["error"], [0.5, -1.0, 0.25, 2 * math.pi - 6.2], rtol=1e-6)
    used = {i for sl in CTRL_LAYOUT.values() for i in range(sl.start, sl.stop)}
    assert all(math.isnan(x) for i, x in enumerate(msg.data) if i not in used)


def test_without_a_reference_the_error_and_reference_are_nan():
    f = _fields(ctrl_array(_snapshot(None)))
    assert all(math.isnan(x) for x in f["error"] + f["p_ref"])
    assert f["mission_time"] == [12.5]


def test_a_negative_variance_reads_as_zero_std_and_nan_stays_nan():
    P = np.diag([-1e-9, float("nan"), 0.25, 0.01, 1, 1, 1, 1])
    f = _fields(ctrl_array(_snapshot(None, P)))
    assert f["position_std"][0] == 0.0 and math.isnan(f["position_std"][1]) and f["position_std"][2] == 0.5
