"""The generalised-force disturbance observer (autopilot/disturbance_observer.py):
exact on its own model, and, in the closed loop on the simulator's true
vehicle with each error alone, the force that error leaves out of the
autopilot's model."""
import numpy as np
import pytest

from autopilot.configuration import AutopilotConfig
from autopilot.disturbance_observer import DisturbanceObserver
from autopilot.reference import HoldPose
from autopilot.trajectory_controller import WaterEstimate
from sim_vehicle.configuration import SimConfig
from studies.closed_loop import HelixMission
from uuv_core.config import Section
from uuv_core.thrusters import saturate

DT = 0.02


def test_a_constant_force_on_the_model_is_learned_with_time_constant_t_d():
    model = AutopilotConfig.load().model()
    d_true = np.array([20.0, -10.0, 9.81, 3.0])
    tau = np.array([50.0, 0.0, 30.0, 1.0])
    observer = DisturbanceObserver(model, time_constant=2.0, limit=0.5)
    v = np.zeros(4)
    history = []
    for k in range(1000):  # 20 s: the model itself with d added, integrated by Euler as eq. (2) reads
        observer.update(v, DT, tau)
        history.append(observer.d.copy())
        v = v + DT * model.M_inv_diag * (tau - model.nonlinear_forces(v) + d_true)
    history = np.array(history)
    # first-order: 1 - exp(-t / T_d) of the way after t (within the sampled filter's step)
    after_2s = history[101]
    assert np.allclose(after_2s, (1 - np.exp(-1.0)) * d_true, rtol=0.02)
    assert np.allclose(history[-1], d_true, rtol=1e-3)


def test_non_finite_input_keeps_the_estimate_and_restarts_the_difference():
    model = AutopilotConfig.load().model()
    observer = DisturbanceObserver(model, 2.0, 0.5)
    observer.update(np.zeros(4), DT, np.zeros(4))
    observer.update(np.zeros(4), DT, np.array([10.0, 0, 0, 0]))
    d = observer.d.copy()
    observer.update(np.array([np.nan, 0, 0, 0]), DT, np.zeros(4))
    assert np.array_equal(observer.d, d)
    observer.update(np.array([5.0, 0, 0, 0]), DT, np.zeros(4))  # first after the gap: no difference taken
    assert np.array_equal(observer.d, d)


def test_the_estimate_is_held_within_its_limit():
    model = AutopilotConfig.load().model()
    observer = DisturbanceObserver(model, 0.02, 0.1)
    observer.update(np.zeros(4), DT, np.zeros(4))
    observer.update(np.full(4, 100.0), DT, np.zeros(4))
    assert np.all(np.abs(observer.d) <= 0.1 * model.tau_m + 1e-12)


def _helix_flight(ap_overrides=(), sim_overrides=(), seconds=100.0):
    """fbstt on the paper's helix with exact sensors; per step: the observer's
    d, the applied generalised force and the true body velocity."""
    autopilot = AutopilotConfig.from_section(Section.load("autopilot.toml").with_overrides(list(ap_overrides)))
    sim = SimConfig.load("sim.toml", list(sim_overrides))
    mission = HelixMission.from_config(Section.load("study.toml").section("mission"), seconds)
    trajectory = mission.waypoint_trajectory()
    vehicle, sensors = sim.build_vehicle(), sim.build_sensors(noise=False)
    model = autopilot.model()
    controller, ekf = autopilot.build_controller("fbstt", model), autopilot.build_estimator(model)
    rows = []
    for k in range(int(seconds / DT)):
        ekf.handle_all(sensors.sample(k * DT, vehicle.p, vehicle.v, vehicle.v_dot))
        applied = saturate(controller.update(k * DT, ekf.p, ekf.v, trajectory).T_bar)
        tau = model.thrusters.forces(applied)
        rows.append((k * DT, ekf.disturbance, tau, vehicle.v.copy()))
        vehicle.step(applied, DT)
        ekf.predict(DT, tau)
    t = np.array([r[0] for r in rows])
    late = t >= 50.0
    return model, *(np.array([r[i] for r in rows])[late] for i in (1, 2, 3))


def test_fbstt_does_not_read_the_disturbance():
    """The paper's law: the same thrust with the observer on or off."""
    config_on = AutopilotConfig.load()
    config_off = AutopilotConfig.from_section(Section.load("autopilot.toml").with_overrides(["estimator.disturbance=0"]))
    assert config_on.build_estimator().observer is not None and config_off.build_estimator().observer is None
    outputs = []
    for d in (np.zeros(4), np.array([5.0, -3.0, 10.0, 1.0])):
        fbstt = config_on.build_controller("fbstt")
        fbstt.observe(WaterEstimate(np.array([0.2, -0.1]), d))
        outputs.append(fbstt.update(0.0, np.array([0.5, -0.2, 2.3, 0.1]), np.array([0.3, 0.0, 0.1, 0.0]),
                                    HoldPose((0.0, 0.0, 2.0, 0.0))).T_bar)
    np.testing.assert_array_equal(outputs[0], outputs[1])
    assert np.max(np.abs(outputs[0])) > 0.05  # a demand that a read d would have moved


@pytest.mark.parametrize("error", ["buoyancy", "thrust", "damping"])
def test_each_force_error_alone_is_observed(error):
    """Over mission time 50-100 s of the helix (exact sensors):
    - net buoyancy three times the model's: d = (0, 0, -2 x 4.905, 0) N;
    - every thruster at 80 %: d = -0.2 tau;
    - the model's damping 20 % high: d = 0.2 D_true(v) v, which the current
      states of the EKF would read as a current."""
    sim_overrides, ap_overrides = {
        "buoyancy": (["true_vehicle.net_buoyancy_scale=3.0"], []),
        "thrust": (["true_vehicle.thruster_efficiency=[0.8, 0.8, 0.8, 0.8, 0.8]"], []),
        "damping": ([], ["model.damping_scale=1.2"]),
    }[error]
    model, d, tau, v = _helix_flight(ap_overrides, sim_overrides)
    if error == "buoyancy":
        expected = np.broadcast_to([0.0, 0.0, -2 * 4.905, 0.0], d.shape)
    elif error == "thrust":
        expected = -0.2 * tau
    else:
        true_damping = model.damping_force(v) / 1.2
        expected = 0.2 * true_damping
    # surge and heave, the axes the helix loads steadily: the median error
    # within 10 % of the force or 0.5 % of the axis' largest force tau_m
    for axis in (0, 2):
        err = np.median(np.abs(d[:, axis] - expected[:, axis]))
        scale = float(np.median(np.abs(expected[:, axis])))
        assert err <= max(0.1 * scale, 0.005 * model.tau_m[axis]), (error, axis, err, scale)
