"""The EKF's water-current states (autopilot/estimator.py, ``current_states``)
and its regression against the recorded reference run.

The closed-loop scenarios compose the simulator's true vehicle in a current
(sim_vehicle: SimConfig with [current] overrides), its sensors with the
paper's noise, the autopilot's FBSTT controller and the EKF, as
studies/closed_loop.py ``fly_in_process`` does.
"""
from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from autopilot.configuration import AutopilotConfig
from autopilot.estimator import EstimatorSettings, FalconEKF, ProcessNoise, transition
from autopilot.reference import Helix
from sim_vehicle.configuration import SimConfig
from tests.support.ekf_sequence import record
from uuv_core.config import ConfigError, Section
from uuv_core.falcon import Falcon
from uuv_core.thrusters import saturate

DT = 0.02
REFERENCE = Path(__file__).parent / "data" / "estimator_reference.json"


@pytest.fixture(scope="module")
def model(falcon) -> Falcon:
    return falcon


def with_current(settings: EstimatorSettings, **changes) -> EstimatorSettings:
    return replace(settings, prediction="dynamic", current_states=True, **changes)


# -- settings ---------------------------------------------------------------------
def test_current_states_are_off_by_default(settings):
    assert settings.current_states is False
    assert AutopilotConfig.load().estimator.current_states is False
    ekf = FalconEKF(settings)
    assert ekf.x.shape == (8,) and ekf.P.shape == (8, 8)
    assert np.array_equal(ekf.current, np.zeros(2))


def test_current_settings_validation():
    data = Section.load("estimator_example.toml").section("estimator").to_dict()

    def load(**changes):
        return EstimatorSettings.from_config(Section.from_dict({"estimator": {**data, **changes}}))

    with pytest.raises(ConfigError, match="estimator.current_states.*dynamic"):
        load(current_states=True)  # the example's prediction is kinematic
    with pytest.raises(ConfigError, match="estimator.current_states"):
        load(current_states="yes")
    with pytest.raises(ConfigError, match="estimator.current_psd"):
        load(prediction="dynamic", current_states=True, current_psd=0.0)
    with pytest.raises(ConfigError, match="estimator.current_initial_std"):
        load(prediction="dynamic", current_states=True, current_initial_std=-1.0)
    s = load(prediction="dynamic", current_states=True, current_psd=2e-5, current_initial_std=0.5)
    assert s.current_states and s.current_psd == 2e-5 and s.current_initial_std == 0.5


def test_kinematic_with_current_states_is_refused(settings, model):
    with pytest.raises(ValueError, match="dynamic"):
        FalconEKF(replace(settings, current_states=True), model)


# -- the model in the current ------------------------------------------------------
def numerical_jacobian(f, x, eps=1e-6):
    return np.stack([(f(x + d) - f(x - d)) / (2 * eps) for d in np.eye(x.size) * eps], axis=1)


@pytest.mark.parametrize("seed", range(4))
def test_acceleration_in_current_is_the_falcon_model(seed, model):
    rng = np.random.default_rng(seed)
    psi, v, c, tau = rng.uniform(-4, 4), rng.uniform(-1, 1, 4), rng.uniform(-0.5, 0.5, 2), rng.uniform(-200, 200, 4)
    a, Ja = model.acceleration_in_current(psi, v.tolist(), c.tolist(), tau.tolist())
    _, v_dot = model.derivatives_in_current(np.array([0.0, 0.0, 0.0, psi]), v, tau, np.r_[c, 0.0])
    assert np.allclose(a, v_dot, rtol=0.0, atol=1e-12)

    def f(s):
        return np.array(model.acceleration_in_current(s[0], s[1:5].tolist(), s[5:7].tolist(), tau.tolist())[0])

    assert np.allclose(Ja, numerical_jacobian(f, np.r_[psi, v, c]), atol=1e-7)
    # no current: eq. (2) in still water and its Jacobian
    a0, Ja0 = model.acceleration_in_current(psi, v.tolist(), [0.0, 0.0], tau.tolist())
    assert np.allclose(a0, model.acceleration(v, tau), atol=1e-12)
    assert np.allclose(np.array(Ja0)[:, 1:5], model.acceleration_jacobian(v), atol=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_F_in_current_matches_finite_differences(seed, model):
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-20, 20, 3), rng.uniform(-4, 4, 1),
                        rng.uniform(0.2, 1.5, 3) * rng.choice([-1, 1], 3), rng.uniform(0.1, 1.0, 1),
                        rng.uniform(-0.4, 0.4, 2)])
    tau = rng.uniform(-200, 200, 4)
    for dt in (0.02, 0.3):
        for t in (tau, None):
            _, F = transition(x, dt, model, t)
            assert np.allclose(F, numerical_jacobian(lambda s: transition(s, dt, model, t)[0], x),
                               atol=1e-7)
    # in still water the first 8 states follow the 8-state dynamic transition
    x[8:] = 0.0
    x10, F10 = transition(x, DT, model, tau)
    x8, F8 = transition(x[:8], DT, model, tau)
    assert np.allclose(x10[:8], x8, atol=1e-12) and np.allclose(F10[:8, :8], F8, atol=1e-12)
    assert np.array_equal(x10[8:], [0.0, 0.0])


def test_prediction_of_the_current_states(settings, model):
    """The current is held by the prediction; its variance grows by q_c dt per
    step (with or without a usable tau)."""
    st = with_current(settings)
    ekf = FalconEKF(st, model, p0=np.array([1.0, 2.0, 3.0, 0.4]), v0=np.array([0.8, 0.1, 0.2, 0.05]))
    ekf.filter.x[8:] = [0.1, -0.2]
    for tau in (np.array([100.0, 10.0, 30.0, 2.0]), None, np.array([np.nan, 0.0, 0.0, 0.0])):
        P0, c0 = ekf.P, ekf.current
        x_next, F = transition(ekf.x, DT, model, None if tau is None or np.isnan(tau).any() else tau)
        Q = ProcessNoise(st.model_error_psd if tau is not None and not np.isnan(tau).any()
                          else st.acceleration_psd, st.current_psd)(DT, ekf.x[3])
        ekf.predict(DT, tau)
        assert np.array_equal(ekf.current, c0)
        np.testing.assert_allclose(ekf.x, x_next, rtol=0.0, atol=1e-12)
        P = F @ P0 @ F.T + Q
        np.testing.assert_allclose(ekf.P, 0.5 * (P + P.T), rtol=0.0, atol=1e-12)
        assert ekf.P[8, 8] == pytest.approx(P0[8, 8] + st.current_psd * DT, rel=1e-9)
        ekf.reset()
    assert np.array_equal(ekf.current, [0.0, 0.0])
    assert np.sqrt(np.diag(ekf.P)[8:]) == pytest.approx([st.current_initial_std] * 2)


# -- the states off: today's filter -------------------------------------------------
@pytest.mark.parametrize("prediction", ["kinematic", "dynamic"])
def test_states_off_reproduce_the_reference_run(prediction):
    """The recorded run of the reference commit (tests/support/ekf_sequence.py,
    20 s with initialisation, gating and two resets) is reproduced to 1e-9,
    with current_states absent (the default) and explicitly false."""
    ref = json.loads(REFERENCE.read_text())[prediction]
    for changes in ({}, {"current_states": False}):
        run = record(prediction, **changes)
        np.testing.assert_allclose(run["x"], ref["x"], rtol=0.0, atol=1e-9)
        np.testing.assert_allclose(run["P"], ref["P"], rtol=0.0, atol=1e-9)
        for kind, c in ref["counters"].items():
            got = run["counters"][kind]
            assert {k: v for k, v in got.items() if k != "last_nis"} == \
                {k: v for k, v in c.items() if k != "last_nis"}, kind
            assert got["last_nis"] == pytest.approx(c["last_nis"], abs=1e-6)


# -- closed loop in a current ----------------------------------------------------------
def fly_in_current(speed: float, direction_deg: float, duration: float = 60.0, inertia: float = 1.0,
                   damping: float = 1.0, seed: int = 5) -> dict[str, np.ndarray]:
    """FBSTT flies the paper's helix under a constant current; the EKF (dynamic,
    current states) uses the autopilot's model times (inertia, damping)."""
    autopilot = AutopilotConfig.load()
    sim = SimConfig.load("sim.toml", [f"current.speed={speed}", f"current.direction={direction_deg}"])
    vehicle, sensors = sim.build_vehicle(), sim.build_sensors(noise=True, seed=seed)
    model = Falcon(autopilot.params.scaled(inertia=inertia, damping=damping))
    controller = autopilot.build_controller("fbstt", model)
    ekf = FalconEKF(with_current(autopilot.estimator), model)
    helix = Helix(duration=duration)
    truth = np.array([speed * math.cos(math.radians(direction_deg)), speed * math.sin(math.radians(direction_deg))])
    n = int(round(duration / DT)) + 1
    t, est, std, pos_err = np.arange(n) * DT, np.empty((n, 2)), np.empty((n, 2)), np.empty(n)
    for k in range(n):
        ekf.handle_all(sensors.sample(t[k], vehicle.p, vehicle.v, vehicle.v_dot))
        est[k], std[k] = ekf.current, np.sqrt(np.diag(ekf.P)[8:])
        pos_err[k] = np.linalg.norm(ekf.p[0:3] - vehicle.p[0:3])
        applied = saturate(controller.update(t[k], ekf.p, ekf.v, helix).T_bar)
        vehicle.step(applied, DT)
        ekf.predict(DT, model.thrusters.forces(applied))
    if speed > 0.0:
        assert np.allclose(vehicle.current.velocity_ned[0:2], truth)
    return {"t": t, "error": np.linalg.norm(est - truth, axis=1), "std": std, "estimate": est,
            "pos_err": pos_err, "counters": ekf.counters}


@pytest.mark.parametrize("direction", [0.0, 135.0, 270.0])
def test_current_estimate_converges_on_the_helix(direction):
    """0.2 m/s from three directions, the exact model: within 1 cm/s of the
    true current from 10 s on, within 5 mm/s from 30 s on; its reported std
    below 4 cm/s from 10 s, 2 cm/s at 60 s, and covering the error."""
    r = fly_in_current(0.2, direction)
    late, later = r["t"] >= 10.0, r["t"] >= 30.0
    print(f"\ncurrent 0.2 m/s to {direction:.0f} deg: error at 5 s {r['error'][250]:.4f}, max from 10 s "
          f"{r['error'][late].max():.4f}, from 30 s {r['error'][later].max():.4f} m/s; std at the end "
          f"{r['std'][-1].round(4)}; position error RMS {np.sqrt(np.mean(r['pos_err'][late] ** 2)):.4f} m")
    assert r["error"][late].max() < 0.01
    assert r["error"][later].max() < 0.005
    assert np.all(r["std"][late] < 0.04) and np.all(r["std"][-1] < 0.02)
    assert np.all(r["error"][late] < 3.0 * np.linalg.norm(r["std"][late], axis=1))
    assert all(c["resets"] == 0 for c in r["counters"].values())


def test_no_current_stays_near_zero():
    r = fly_in_current(0.0, 0.0)
    late = r["t"] >= 10.0
    print(f"\nstill water: |current estimate| max from 10 s {r['error'][late].max():.4f} m/s")
    assert r["error"][late].max() < 0.01


@pytest.mark.parametrize("inertia, damping, bound", [(1.15, 1.0, 0.02), (0.85, 1.0, 0.02),
                                                     (1.0, 1.15, 0.1), (1.0, 0.85, 0.1)])
def test_model_error_is_partly_absorbed_by_the_current(inertia, damping, bound):
    """With the autopilot's model 15 % wrong the current states absorb part of
    the model error: a wrong damping shows up as a spurious current of the
    order of the damping error times the speed through the water (the helix
    flies at 1.1 m/s), along the body axes, so it turns with the vehicle; a
    wrong inertia matters only while accelerating."""
    r = fly_in_current(0.2, 135.0, inertia=inertia, damping=damping)
    late = r["t"] >= 30.0
    rms = float(np.sqrt(np.mean(r["error"][late] ** 2)))
    print(f"\nmodel inertia x{inertia}, damping x{damping}: current error from 30 s RMS {rms:.4f}, "
          f"max {r['error'][late].max():.4f} m/s; position error RMS "
          f"{np.sqrt(np.mean(r['pos_err'][late] ** 2)):.4f} m")
    assert r["error"][late].max() < bound
    assert np.sqrt(np.mean(r["pos_err"][late] ** 2)) < 0.03  # the pose estimate is not hurt
