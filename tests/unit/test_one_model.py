"""The Falcon's equations are written once (uuv_core/dynamics.py): a test
replaces the kernel's damping function -- not a parameter, the law itself --
and every user of the model follows: the simulator's physics, the EKF's
prediction, the MPC's model, the feasibility filter and the controllers'
model terms.  A copy of the equations anywhere else would not follow, and
this test would fail there.

The expected numbers come from the textbook matrices written here, apart
from the kernel: M v_dot = tau - C(v) v - D'(v) v - g with the replaced
damping D'(v) v.
"""
from __future__ import annotations

import numpy as np
import pytest

from autopilot import mpc
from autopilot.configuration import AutopilotConfig
from sim_vehicle.configuration import SimConfig
from studies.feasibility import steady_force
from uuv_core import dynamics
from uuv_core.config import Section
from uuv_core.falcon import Falcon, FalconParameters

V = np.array([0.8, -0.3, 0.2, 0.1])
TAU = np.array([20.0, -5.0, 3.0, 1.5])


def other_damping(k, u, v, w, r):
    """Not the Falcon's: a linear law of 30 N (N m) per m/s (rad/s) on every axis."""
    return 30.0 * u, 30.0 * v, 30.0 * w, 30.0 * r


def textbook_acceleration(model: Falcon, v: np.ndarray, tau: np.ndarray, damping) -> np.ndarray:
    m11, m22 = model.m[0], model.m[1]
    u, vv = v[0], v[1]
    C = np.array([[0.0, 0.0, 0.0, -m22 * vv], [0.0, 0.0, 0.0, m11 * u], [0.0, 0.0, 0.0, 0.0],
                  [m22 * vv, -m11 * u, 0.0, 0.0]])
    return np.linalg.solve(model.M, tau - C @ v - np.array(damping(model.k, *v)) - model.g)


def users(model: Falcon) -> dict[str, np.ndarray]:
    """What each user of the model computes from the same state."""
    out = {}
    # the simulator: one physics step of the ideal vehicle, zero thrust
    vehicle = SimConfig.load().build_vehicle(np.array([0.0, 0.0, 5.0, 0.0]))
    vehicle.v = V.copy()
    vehicle.step(np.zeros(5), 0.001)
    out["simulator"] = (vehicle.v - V) / 0.001
    # the EKF's dynamic prediction over one step with tau
    config = AutopilotConfig.from_section(Section.load("autopilot.toml").with_overrides(["estimator.prediction=dynamic"]))
    ekf = config.build_estimator(model)
    ekf.reset(np.array([0.0, 0.0, 5.0, 0.0]), V.copy())
    ekf.predict(0.001, TAU)
    out["estimator"] = (ekf.v - V) / 0.001
    # the MPC's model of eq. (1)-(2) (T_bar giving TAU)
    T_bar = model.B_bar_pinv @ (TAU / model.tau_m)
    out["mpc"] = mpc.dynamics(model, np.concatenate([[0.0, 0.0, 5.0, 0.0], V]), T_bar)[4:]
    # the feasibility filter's steady force, which holds V: -M v_dot at zero thrust
    out["feasibility"] = -steady_force(model, V, 0.0, np.zeros(3)) / model.m
    # the sliding-mode law's and the disturbance observer's model forces
    out["controllers"] = model.M_inv_diag * (TAU - np.array(model.nonlinear_forces_of(V.tolist())))
    return out


def test_every_user_of_the_model_follows_the_kernels_damping(monkeypatch):
    model = Falcon(FalconParameters.load())
    before = users(model)
    own = textbook_acceleration(model, V, TAU, dynamics.damping)
    free = textbook_acceleration(model, V, np.zeros(4), dynamics.damping)
    monkeypatch.setattr(dynamics, "damping", other_damping)
    after = users(model)
    new_own = textbook_acceleration(model, V, TAU, other_damping)
    new_free = textbook_acceleration(model, V, np.zeros(4), other_damping)
    assert np.max(np.abs(new_own - own)) > 0.5  # the laws differ by far more than the tolerances below
    for name, thrust_given in (("simulator", False), ("estimator", True), ("mpc", True), ("feasibility", False),
                               ("controllers", True)):
        expected_before, expected_after = (own, new_own) if thrust_given else (free, new_free)
        tol = 5e-3 if name == "simulator" else 1e-9  # the simulator's RK4 step moves v a little
        np.testing.assert_allclose(before[name], expected_before, atol=tol, err_msg=name)
        np.testing.assert_allclose(after[name], expected_after, atol=tol, err_msg=f"{name} did not follow")


@pytest.mark.parametrize("current", [None, (0.3, -0.2, 0.0)])
def test_the_kernel_on_floats_and_on_batches_is_one_implementation(current):
    """The same functions on Python floats and on numpy arrays give the same numbers."""
    model = Falcon(FalconParameters.load())
    rng = np.random.default_rng(3)
    states = rng.uniform(-1.0, 1.0, (50, 5))
    forces = rng.uniform(-30.0, 30.0, (50, 4))
    c, s = dynamics.cos_sin(states[:, 0])
    u_c, v_c, w_c = dynamics.current_in_body(c, s, current)
    batch = dynamics.acceleration(model.k, *states[:, 1:].T, *forces.T, u_c, v_c, w_c)
    jac = dynamics.acceleration_jacobian(model.k, c, s, *states[:, 1:].T, current)
    for i in range(50):
        ci, si = dynamics.cos_sin(float(states[i, 0]))
        one = dynamics.acceleration(model.k, *states[i, 1:].tolist(), *forces[i].tolist(),
                                    *dynamics.current_in_body(ci, si, current))
        np.testing.assert_allclose([b[i] for b in batch], one, rtol=1e-12, atol=1e-12)
        rows = dynamics.acceleration_jacobian(model.k, ci, si, *states[i, 1:].tolist(), current)
        np.testing.assert_allclose([[np.broadcast_to(e, (50,))[i] for e in row] for row in jac], rows,
                                   rtol=1e-12, atol=1e-12)


def test_the_jacobian_is_the_derivative_of_the_acceleration():
    """acceleration_jacobian against central differences of acceleration, in a current."""
    model = Falcon(FalconParameters.load())
    x0 = np.array([0.7, 0.6, -0.4, 0.3, 0.2, 0.25, -0.15])  # psi, u, v, w, r, V_n, V_e
    tau = (12.0, -4.0, 2.0, 0.5)

    def a(x):
        c, s = dynamics.cos_sin(float(x[0]))
        return np.array(dynamics.acceleration(model.k, *x[1:5], *tau,
                                               *dynamics.current_in_body(c, s, (x[5], x[6]))))

    c, s = dynamics.cos_sin(float(x0[0]))
    analytic = np.array(dynamics.acceleration_jacobian(model.k, c, s, *x0[1:5], (x0[5], x0[6])))
    h = 1e-6
    numeric = np.column_stack([(a(x0 + h * e) - a(x0 - h * e)) / (2 * h) for e in np.eye(7)])
    np.testing.assert_allclose(analytic, numeric, rtol=1e-6, atol=1e-6)
