"""Tests of the MPC baseline (autopilot/mpc.py, docs/paper.md).

The closed-loop tests run the paper's helix for 100 s at the study's rates
(physics 10 ms, control 20 ms) with the true state as the estimate; they
print the figures (run ``pytest -s tests/unit/test_mpc.py`` to see them).
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
import scipy.linalg

from autopilot.mpc import (MPCSettings, ModelPredictiveController, dynamics, expm_batched,
                           extrapolate, jacobians, reference_input)
from autopilot.reference import Helix
from sim_vehicle.vehicle import SimulatedFalcon
from uuv_core.config import ConfigError, Section
from uuv_core.falcon import Falcon, FalconParameters

DT = 0.02


@pytest.fixture(scope="module")
def params() -> FalconParameters:
    return FalconParameters.load()


@pytest.fixture(scope="module")
def model(params) -> Falcon:
    return Falcon(params)


# -- model pieces ---------------------------------------------------------
def test_dynamics_matches_falcon_equations(model):
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.uniform(-2, 2, 8)
        T = rng.uniform(-1, 1, 5)
        p_dot, v_dot = model.derivatives(x[:4], x[4:], model.thrusters.forces(T))
        np.testing.assert_allclose(dynamics(model, x, T), np.concatenate([p_dot, v_dot]), rtol=1e-12, atol=1e-12)


def test_jacobians_match_central_finite_differences(model):
    rng = np.random.default_rng(2)
    h = 1e-6
    states = [rng.uniform(-2, 2, 8) for _ in range(30)]
    states.append(np.array([0.0, 10.0, 5.0, 0.1 * 50, 1.0, 0.0, 0.5, 0.1]))  # on the helix
    for x in states:
        T = rng.uniform(-1, 1, 5)
        A, B = jacobians(model, x, T)
        A_fd = np.empty((8, 8))
        B_fd = np.empty((8, 5))
        for j in range(8):
            d = np.zeros(8)
            d[j] = h
            A_fd[:, j] = (dynamics(model, x + d, T) - dynamics(model, x - d, T)) / (2 * h)
        for j in range(5):
            d = np.zeros(5)
            d[j] = h
            B_fd[:, j] = (dynamics(model, x, T + d) - dynamics(model, x, T - d)) / (2 * h)
        assert np.max(np.abs(A - A_fd)) / np.max(np.abs(A)) < 1e-5
        assert np.max(np.abs(B - B_fd)) / np.max(np.abs(B)) < 1e-5
    # batched evaluation equals the single one
    X = np.array(states)
    A_all, _ = jacobians(model, X)
    np.testing.assert_allclose(A_all[3], jacobians(model, X[3])[0])


def test_expm_batched_matches_scipy():
    rng = np.random.default_rng(3)
    for scale in (0.02, 0.3, 5.0):  # no squaring, and scaling-and-squaring
        M = rng.normal(size=(4, 14, 14)) * scale
        E = expm_batched(M)
        for k in range(4):
            ref = scipy.linalg.expm(M[k])
            assert np.max(np.abs(E[k] - ref)) / np.max(np.abs(ref)) < 1e-11


def test_reference_input_is_inverse_dynamics(model):
    rng = np.random.default_rng(4)
    v = rng.uniform(-1, 1, (10, 4))
    v_dot = rng.uniform(-0.2, 0.2, (10, 4))
    T = reference_input(model, v, v_dot)
    for k in range(10):
        np.testing.assert_allclose(model.acceleration(v[k], model.thrusters.forces(T[k])), v_dot[k], atol=1e-10)


def test_extrapolation_continues_the_helix():
    end = Helix(duration=100.0).sample(100.0)
    longer = Helix(duration=200.0)
    for tau in (0.02, 0.5, 7.0):
        ref = longer.sample(100.0 + tau)
        np.testing.assert_allclose(extrapolate(end, tau), np.concatenate([ref.p, ref.v]), atol=1e-9)


# -- settings -------------------------------------------------------------
def test_settings_from_config():
    base = {"horizon_steps": 30, "q_position": [1, 2, 3, 4], "q_velocity": [5, 6, 7, 8],
            "max_iter": 100, "eps_abs": 1e-4, "eps_rel": 1e-4}
    s = MPCSettings.from_config(Section.from_dict({**base, "r_thrust": 2.0}))
    assert s.horizon_steps == 30 and s.r_thrust == (2.0,) * 5 and s.q_velocity == (5.0, 6.0, 7.0, 8.0)
    s = MPCSettings.from_config(Section.from_dict({**base, "r_thrust": [1, 2, 3, 4, 5]}))
    assert s.r_thrust == (1.0, 2.0, 3.0, 4.0, 5.0)
    with pytest.raises(ConfigError, match="horizon_steps"):
        MPCSettings.from_config(Section.from_dict({**base, "horizon_steps": 10, "r_thrust": 1.0}))
    with pytest.raises(ConfigError, match="q_position"):
        MPCSettings.from_config(Section.from_dict({**base, "q_position": [1, 2], "r_thrust": 1.0}))
    with pytest.raises(ValueError):
        MPCSettings(horizon_steps=5)


# -- closed loop ----------------------------------------------------------
def _closed_loop(params: FalconParameters, controller_params: FalconParameters, duration: float = 100.0):
    plant = SimulatedFalcon(params, p0=[0.0, -10.0, 0.0, 0.0], physics_dt=0.01)
    ctrl = ModelPredictiveController(Falcon(controller_params), MPCSettings(), DT)
    assert ctrl.name == "mpc" and ctrl.dt == DT and ctrl.N >= 20
    helix = Helix()
    steps = int(round(duration / DT))
    t_log, err, demand, step_time = [], [], [], []
    for i in range(steps):
        t = i * DT
        t0 = time.perf_counter()
        out = ctrl.update(t, plant.p.copy(), plant.v.copy(), helix)
        step_time.append(time.perf_counter() - t0)
        assert out.T_bar.shape == (5,) and out.tau.shape == (4,) and out.v_c.shape == (4,)
        assert out.reference.t == pytest.approx(t)
        demand.append(out.T_bar.copy())
        plant.step(out.T_bar, DT)
        ref = helix.sample(t + DT)
        t_log.append(t + DT)
        err.append(np.concatenate([plant.p[:3] - ref.p[:3], [math.remainder(plant.p[3] - ref.p[3], 2 * math.pi)]]))
    t_log, err, demand, step_time = map(np.array, (t_log, err, demand, step_time))
    last = t_log > 50.0
    rms = float(np.sqrt(np.mean(np.sum(err[last, :3] ** 2, axis=1))))
    return dict(ctrl=ctrl, rms=rms, final=err[-1], max_demand=float(np.max(np.abs(demand))),
                median_ms=1e3 * float(np.median(step_time)), p99_ms=1e3 * float(np.percentile(step_time, 99)),
                converged_at=float(t_log[np.argmax(np.linalg.norm(err[:, :3], axis=1) < 0.1)]))


def _report(label: str, r: dict) -> None:
    c = r["ctrl"]
    print(f"\n[mpc {label}] RMS(50-100 s) = {r['rms']:.3e} m, final error [x y z psi] = "
          f"{np.array2string(r['final'], precision=4)}, |e| < 0.1 m from t = {r['converged_at']:.2f} s, "
          f"max |T_bar| = {r['max_demand']:.6f}, step median {r['median_ms']:.2f} ms / p99 {r['p99_ms']:.2f} ms, "
          f"OSQP failures {c.failures}/{c.solves}, max bound residual before projection {c.max_bound_residual:.1e}, "
          f"DARE solves {c.dare_solves}")


def test_closed_loop_helix_true_model(params):
    r = _closed_loop(params, params)
    _report("true model", r)
    assert r["max_demand"] <= 1.0 + 1e-6  # hard constraints, every step
    assert r["rms"] < 0.01  # measured ~2e-7 m; the brief asks for < 0.1 m
    assert np.all(np.abs(r["final"][:3]) < 0.01)
    assert abs(r["final"][3]) < 0.01
    assert r["converged_at"] < 30.0  # 10 m initial offset, measured ~18.7 s
    assert r["ctrl"].failures <= 5
    assert r["median_ms"] < 50.0  # loose: measured ~1 ms; only catches gross regressions


def test_closed_loop_helix_damping_mismatch(params):
    r = _closed_loop(params, params.scaled(damping=0.8))
    _report("model damping x0.8", r)
    assert r["max_demand"] <= 1.0 + 1e-6
    assert r["rms"] < 0.05  # measured ~0.0097 m: a steady offset, there is no integral action
    assert np.all(np.abs(r["final"][:3]) < 0.05)
    assert r["ctrl"].failures <= 5


# -- robustness -----------------------------------------------------------
def test_nan_input_gives_finite_output_and_does_not_poison(model):
    helix = Helix()
    ctrl = ModelPredictiveController(model, MPCSettings(), DT)
    ref = helix.sample(0.0)
    good = ctrl.update(0.0, ref.p, ref.v, helix)
    for p, v in (([np.nan, 0, 0, 0], ref.v), (ref.p, [0, np.inf, 0, 0])):
        out = ctrl.update(DT, np.array(p, dtype=float), np.array(v, dtype=float), helix)
        assert np.all(np.isfinite(out.T_bar)) and np.all(np.isfinite(out.tau)) and np.all(np.isfinite(out.v_c))
        T_ref = reference_input(model, ref.v, ref.v_dot)
        np.testing.assert_allclose(out.T_bar, np.clip(T_ref, -1, 1))
    assert ctrl.invalid_inputs == 2
    ref1 = helix.sample(DT)
    after = ctrl.update(DT, ref1.p, ref1.v, helix)
    assert np.all(np.isfinite(after.T_bar)) and ctrl.failures == 0
    np.testing.assert_allclose(after.T_bar, good.T_bar, atol=1e-3)  # on the reference: the reference input


def test_heading_error_is_wrapped(model):
    helix = Helix()
    ref = helix.sample(40.0)  # psi_d = 4 rad, unwrapped
    p = ref.p + np.array([0.3, -0.2, 0.1, 0.05])
    a = ModelPredictiveController(model, MPCSettings(), DT).update(40.0, p, ref.v, helix)
    p_wrapped = p.copy()
    p_wrapped[3] = math.remainder(p[3], 2 * math.pi)  # as an estimator reports it
    b = ModelPredictiveController(model, MPCSettings(), DT).update(40.0, p_wrapped, ref.v, helix)
    np.testing.assert_allclose(a.T_bar, b.T_bar, atol=1e-6)


def test_solver_failure_falls_back_and_counts(model):
    helix = Helix()
    ctrl = ModelPredictiveController(model, MPCSettings(max_iter=1), DT)
    plant_p, plant_v = np.array([0.0, -10.0, 0.0, 0.0]), np.zeros(4)
    for i in range(5):
        out = ctrl.update(i * DT, plant_p, plant_v, helix)
        assert np.all(np.isfinite(out.T_bar)) and np.max(np.abs(out.T_bar)) <= 1.0
    assert ctrl.failures == 5
    ctrl.reset()
    assert ctrl.failures == 0 and ctrl.solves == 0


def _mpc_depth_error(disturbance: int, seconds: float = 30.0) -> np.ndarray:
    """The MPC on the helix with a true vehicle three times as buoyant as
    its model and thrusters at 90 % (exact sensors): the on-time depth
    error over the last 10 s."""
    from autopilot.configuration import AutopilotConfig
    from sim_vehicle.configuration import SimConfig
    from studies.closed_loop import HelixMission, fly_in_process
    from uuv_core.config import Section

    autopilot = AutopilotConfig.from_section(
        Section.load("autopilot.toml").with_overrides([f"mpc.disturbance={disturbance}"]))
    sim = SimConfig.load("sim.toml", ["true_vehicle.net_buoyancy_scale=3.0",
                                      "true_vehicle.thruster_efficiency=[0.9, 0.9, 0.9, 0.9, 0.9]"])
    mission = HelixMission.from_config(Section.load("study.toml").section("mission"), seconds)
    record = fly_in_process("mpc", "constrained", autopilot, sim, mission.waypoint_trajectory(), mission.helix,
                            seconds)
    late = record.t >= seconds - 10.0
    return record.tracking_error()[late, 2]


def test_offset_free_mpc_removes_a_constant_force_error():
    """A 9.8 N buoyancy error and a 10 % thrust loss: without the
    disturbance model the MPC holds a constant depth offset (the force error
    over the QP's stiffness); with it the offset is gone."""
    off, on = _mpc_depth_error(0), _mpc_depth_error(1)
    assert abs(float(np.mean(off))) > 0.004, np.mean(off)
    assert abs(float(np.mean(on))) < 0.25 * abs(float(np.mean(off))), (np.mean(on), np.mean(off))
