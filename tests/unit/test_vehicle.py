"""The simulated vehicle: saturation, non-finite demands, the surface."""
import numpy as np

from sim_vehicle.vehicle import SimulatedFalcon
from uuv_core.thrusters import saturate


def test_saturation_clips_and_rejects_non_finite():
    out = saturate(np.array([2.0, -3.0, np.nan, np.inf, 0.5]))
    np.testing.assert_array_equal(out, [1.0, -1.0, 0.0, 0.0, 0.5])


def test_vehicle_applies_only_the_saturated_thrust(params):
    a = SimulatedFalcon(params, np.zeros(4) + [0, 0, 5, 0])
    b = SimulatedFalcon(params, np.zeros(4) + [0, 0, 5, 0])
    a.step(np.array([5.0, 5.0, 5.0, 5.0, 5.0]), 1.0)
    b.step(np.ones(5), 1.0)
    np.testing.assert_array_equal(a.p, b.p)
    np.testing.assert_array_equal(a.T_bar_applied, np.ones(5))


def test_nan_demand_is_zero_thrust_and_state_stays_finite(params):
    sim = SimulatedFalcon(params, np.array([0.0, 0.0, 5.0, 0.0]), np.array([0.5, 0.0, 0.0, 0.0]))
    sim.step(np.full(5, np.nan), 2.0)
    assert np.all(np.isfinite(sim.p)) and np.all(np.isfinite(sim.v))
    assert np.all(sim.tau_applied == 0.0)


def test_buoyant_vehicle_floats_at_the_surface(params):
    sim = SimulatedFalcon(params, np.array([0.0, 0.0, 0.3, 0.0]))
    for _ in range(500):
        sim.step(np.zeros(5), 0.02)
    assert sim.p[2] == 0.0 and sim.v[2] == 0.0


def test_invalid_initial_pose_is_refused(params):
    import pytest
    with pytest.raises(ValueError, match="initial pose"):
        SimulatedFalcon(params, np.array([0.0, np.nan, 0.0, 0.0]))
