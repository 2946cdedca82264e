"""A true vehicle that is not the model: sim.toml [true_vehicle] (scaled
inertia, added mass, damping, buoyancy; thruster efficiency and lag)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim_vehicle.configuration import SimConfig
from sim_vehicle.vehicle import SimulatedFalcon, ThrusterResponse
from uuv_core.config import ConfigError
from uuv_core.falcon import Falcon, FalconParameters

FORWARD = np.array([1.0, 1.0, 1.0, 1.0, 0.0])


def test_the_default_true_vehicle_is_the_parameter_file(params):
    config = SimConfig.load()
    for name in ("mass", "I_z", "net_buoyancy"):
        assert getattr(config.params, name) == getattr(params, name)
    for name in ("added_mass", "linear_damping", "quadratic_damping"):
        np.testing.assert_array_equal(getattr(config.params, name), getattr(params, name))
    assert config.build_vehicle().ideal


def test_the_configured_vehicle_runs_exactly_as_before(params):
    """Default config = the bare SimulatedFalcon on the file's parameters, bit for bit."""
    config = SimConfig.load()
    a = config.build_vehicle()
    b = SimulatedFalcon(params, config.initial_pose, config.initial_velocity, config.physics.dt)
    rng = np.random.default_rng(5)
    for _ in range(300):
        T = rng.uniform(-1.0, 1.0, 5)
        a.step(T, 0.02)
        b.step(T, 0.02)
    np.testing.assert_array_equal(a.p, b.p)
    np.testing.assert_array_equal(a.v, b.v)
    np.testing.assert_array_equal(a.tau_applied, b.tau_applied)


def test_scale_factors_reach_each_term(params):
    config = SimConfig.load(overrides=[
        "true_vehicle.rigid_body_scale=1.1", "true_vehicle.added_mass_scale=0.9",
        "true_vehicle.linear_damping_scale=1.2", "true_vehicle.quadratic_damping_scale=0.8",
        "true_vehicle.net_buoyancy_scale=0.5"])
    true = config.params
    assert true.mass == pytest.approx(66.0) and true.I_z == pytest.approx(6.8 * 1.1)
    np.testing.assert_allclose(true.added_mass, params.added_mass * 0.9)
    np.testing.assert_allclose(true.linear_damping, params.linear_damping * 1.2)
    np.testing.assert_allclose(true.quadratic_damping, params.quadratic_damping * 0.8)
    assert true.net_buoyancy == pytest.approx(params.net_buoyancy * 0.5)
    # the physics sees them: the steady surge speed under full thrust solves
    # 1.2 d_l U + 0.8 d_q U^2 = tau_m,X
    vehicle = config.build_vehicle(np.array([0.0, 0.0, 5.0, 0.0]))
    for _ in range(30):
        vehicle.step(FORWARD, 1.0)
    a, b, c = 0.8 * params.quadratic_damping[0], 1.2 * params.linear_damping[0], -params.thrusters.tau_m[0]
    U = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
    assert vehicle.v[0] == pytest.approx(U, abs=1e-6)
    assert U == pytest.approx(1.6938, abs=1e-3) and Falcon(params).top_speed(0) == pytest.approx(1.5424, abs=1e-3)


def test_scaled_keeps_the_autopilots_model_error_and_composes(params):
    both = params.scaled(inertia=0.95, rigid_body=1.1, added_mass=1.2)
    assert both.mass == pytest.approx(60.0 * 0.95 * 1.1)
    np.testing.assert_allclose(both.added_mass, params.added_mass * 0.95 * 1.2)
    plain = params.scaled(inertia=0.95, damping=0.8)
    assert plain.mass == 60.0 * 0.95 and plain.I_z == 6.8 * 0.95
    np.testing.assert_array_equal(plain.quadratic_damping, params.quadratic_damping * 0.8)


def test_thruster_efficiency_scales_the_force(params):
    """Efficiency 0.8 gives 0.8 of the force, per thruster."""
    config = SimConfig.load(overrides=["true_vehicle.thruster_efficiency=[0.8, 1, 1, 1, 0.5]"])
    vehicle = config.build_vehicle(np.array([0.0, 0.0, 5.0, 0.0]))
    T = np.array([1.0, 0.0, 0.0, 0.0, -1.0])
    vehicle.step(T, 0.02)
    B, T_m = params.thrusters.B, params.thrusters.T_m
    expected = B[:, 0] * T_m[0] * 0.8 - B[:, 4] * T_m[4] * 0.5
    np.testing.assert_allclose(vehicle.tau_applied, expected, rtol=1e-12)
    np.testing.assert_allclose(vehicle.thrusters.efficiency * vehicle.T_bar_thrust, [0.8, 0.0, 0.0, 0.0, -0.5],
                               rtol=1e-12)  # eta_i T_i
    np.testing.assert_array_equal(vehicle.T_bar_applied, T)  # the command is unchanged

    all_08 = SimConfig.load(overrides=["true_vehicle.thruster_efficiency=[0.8, 0.8, 0.8, 0.8, 0.8]"])
    a, b = all_08.build_vehicle(), SimConfig.load().build_vehicle()
    a.step(FORWARD, 0.02)
    b.step(FORWARD, 0.02)
    np.testing.assert_allclose(a.tau_applied, 0.8 * b.tau_applied, rtol=1e-12)
    assert a.tau_applied[0] == pytest.approx(0.8 * params.thrusters.tau_m[0], rel=1e-12)


def test_first_order_thruster_reaches_63_percent_in_its_time_constant(params):
    tau_T = 0.4
    config = SimConfig.load(overrides=[f"true_vehicle.thruster_time_constant={tau_T}"])
    vehicle = config.build_vehicle(np.array([0.0, 0.0, 5.0, 0.0]))
    vehicle.step(FORWARD, tau_T)
    np.testing.assert_allclose(vehicle.T_bar_thrust, FORWARD * (1.0 - math.exp(-1.0)), rtol=1e-12)  # 0.632
    # the force over that step is the mean thrust, 1 - (1 - e^-1) tau_T / t = e^-1 = 0.368
    assert vehicle.tau_applied[0] == pytest.approx(math.exp(-1.0) * params.thrusters.tau_m[0], rel=1e-12)
    for _ in range(4):
        vehicle.step(FORWARD, tau_T)
    assert vehicle.T_bar_thrust[0] == pytest.approx(1.0 - math.exp(-5.0), rel=1e-12)  # 0.993
    vehicle.step(np.zeros(5), tau_T)  # and it spins down the same way
    assert vehicle.T_bar_thrust[0] == pytest.approx((1.0 - math.exp(-5.0)) * math.exp(-1.0), rel=1e-12)


def test_a_lagging_thruster_moves_the_vehicle_less_at_first(params):
    lagging = SimulatedFalcon(params, np.array([0.0, 0.0, 5.0, 0.0]),
                              thrusters=ThrusterResponse(np.ones(5), 1.0))
    instant = SimulatedFalcon(params, np.array([0.0, 0.0, 5.0, 0.0]))
    for _ in range(50):
        lagging.step(FORWARD, 0.02)
        instant.step(FORWARD, 0.02)
    assert 0.3 < lagging.v[0] / instant.v[0] < 0.7  # 1 s into a 1 s lag
    for _ in range(1500):
        lagging.step(FORWARD, 0.02)
        instant.step(FORWARD, 0.02)
    assert lagging.v[0] == pytest.approx(instant.v[0], abs=1e-6)  # the same top speed


@pytest.mark.parametrize("override, message", [
    ("true_vehicle.thruster_efficiency=[1, 1, 1, 1]", "true_vehicle.thruster_efficiency: must be a list of 5"),
    ("true_vehicle.thruster_efficiency=[1, 1, -0.1, 1, 1]", r"true_vehicle.thruster_efficiency\[2\]: must be >= 0"),
    ("true_vehicle.thruster_time_constant=-1", "true_vehicle.thruster_time_constant: must be >= 0"),
    ("true_vehicle.rigid_body_scale=0", "true_vehicle.rigid_body_scale: must be > 0"),
    ("true_vehicle.added_mass_scale=fast", "true_vehicle.added_mass_scale: must be a number, got 'fast'"),
])
def test_true_vehicle_errors_name_the_key(override, message):
    with pytest.raises(ConfigError, match=message):
        SimConfig.load(overrides=[override])


def test_a_file_without_the_new_tables_is_still_water_and_the_file_vehicle(tmp_path):
    text = (SimConfig.load().section.path).read_text()
    start = text.index("[true_vehicle]")
    end = text.index("[sensors]")
    (tmp_path / "sim.toml").write_text(text[:start] + text[end:])
    config = SimConfig.load(tmp_path / "sim.toml")
    assert config.current is None and config.build_vehicle().ideal
    np.testing.assert_array_equal(config.params.added_mass, FalconParameters.load().added_mass)
