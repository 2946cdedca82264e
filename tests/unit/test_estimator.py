"""Acceptance tests of the autopilot's EKF (autopilot/estimator.py).

The end-to-end scenarios drive the EKF with the simulator's sensors
(sim_vehicle/sensors.py); the test may compose the two, the autopilot code
does not (checked below).
"""
from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import dataclass, replace

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import ExtendedKalmanFilter

from autopilot.estimator import EstimatorSettings, FalconEKF, ProcessNoise, transition
from autopilot.estimator.aid_sources import mahalanobis2
from autopilot.estimator.core import FilterCore
from autopilot.estimator.ekf import stacked
from autopilot.reference import Helix
from sim_vehicle.sensors import SensorSuite
from sim_vehicle.vehicle import SimulatedFalcon
from uuv_core.gnc import ssa
from uuv_core.config import ConfigError, Section
from uuv_core.falcon import Falcon, FalconParameters

DT = 0.02  # the 50 Hz control step


@pytest.fixture(scope="module")
def model(falcon) -> Falcon:
    return falcon


def rms(a) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def sensors(seed: int, only: tuple[str, ...] | None = None) -> SensorSuite:
    section = Section.load("sensors.toml").section("sensors")
    if only is not None:
        section = Section.from_dict({k: v for k, v in section.to_dict().items() if k in only})
    return SensorSuite.from_config(section, np.random.default_rng(seed))


def handle(ekf: FalconEKF, measurement) -> bool:
    """One measurement through handle_all: whether the state changed."""
    return ekf.handle_all([measurement])[0]


def fuse(ekf: FalconEKF, kind: str, value, t=None) -> bool:
    """One measurement of ``kind`` through handle (whether the state changed)."""
    return handle(ekf, Meas(kind, np.atleast_1d(np.asarray(value, dtype=float)), t))


def converged_filter(settings, p=(0.0, 0.0, 5.0, 0.0), v=(0.0, 0.0, 0.0, 0.0), steps=250) -> FalconEKF:
    """A filter fed 5 s of noise-free measurements of a vehicle at rest at p."""
    ekf = FalconEKF(settings)
    p, v = np.array(p), np.array(v)
    for _ in range(steps):
        ekf.predict(DT)
        fuse(ekf, "position", p[0:2])
        fuse(ekf, "depth", p[2])
        fuse(ekf, "heading", ssa(p[3]))
        fuse(ekf, "velocity", v[0:3])
        fuse(ekf, "yaw_rate", v[3])
    return ekf


# -- settings -------------------------------------------------------------------
def test_settings_from_example(settings):
    assert settings.prediction == "kinematic"
    assert settings.initial_std.shape == (8,)
    assert settings.gate_probability == 0.999
    root = EstimatorSettings.from_config(Section.load("estimator_example.toml"))
    for name in settings.__dataclass_fields__:
        assert np.array_equal(getattr(root, name), getattr(settings, name)), name


def test_settings_validation():
    data = Section.load("estimator_example.toml").section("estimator").to_dict()
    with pytest.raises(ConfigError, match="estimator.prediction"):
        EstimatorSettings.from_config(Section.from_dict({"estimator": {**data, "prediction": "magic"}}))
    with pytest.raises(ConfigError, match="std_heading"):
        EstimatorSettings.from_config(Section.from_dict({"estimator": {**data, "std_heading": 0.0}}))
    with pytest.raises(ConfigError, match="gate_probability"):
        EstimatorSettings.from_config(Section.from_dict({"estimator": {**data, "gate_probability": 1.0}}))


def test_dynamic_needs_a_model(settings):
    with pytest.raises(ValueError):
        FalconEKF(replace(settings, prediction="dynamic"))


def test_autopilot_side_does_not_import_the_simulator():
    code = "import sys, autopilot.estimator; print('sim_vehicle' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# -- process model -------------------------------------------------------------
def numerical_jacobian(f, x, eps=1e-6):
    J = np.zeros((x.size, x.size))
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        J[:, i] = (f(x + d) - f(x - d)) / (2 * eps)
    return J


@pytest.mark.parametrize("seed", range(5))
def test_F_matches_finite_differences(seed, model):
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-20, 20, 3), rng.uniform(-4, 4, 1),
                        rng.uniform(0.2, 1.5, 3) * rng.choice([-1, 1], 3), rng.uniform(0.1, 1.0, 1)])
    tau = rng.uniform(-200, 200, 4)
    for dt in (0.02, 0.3):
        _, F = transition(x, dt)
        assert np.allclose(F, numerical_jacobian(lambda s: transition(s, dt)[0], x), atol=1e-8)
        _, Fd = transition(x, dt, model, tau)
        assert np.allclose(Fd, numerical_jacobian(lambda s: transition(s, dt, model, tau)[0], x), atol=1e-7)


def test_transition_is_accurate_on_a_constant_turn():
    # constant u, r: the exact path is a circle of radius u / r
    u, r, dt = 1.0, 0.1, 0.02
    x = np.array([0.0, 0.0, 0.0, 0.0, u, 0.0, 0.5, r])
    for _ in range(5000):
        x, _ = transition(x, dt)
    t = 100.0
    exact = [u / r * math.sin(r * t), u / r * (1 - math.cos(r * t)), 0.5 * t, r * t]
    assert np.allclose(x[0:4], exact, atol=1e-4)


def test_process_noise_structure(settings):
    q = settings.acceleration_psd
    Qn = ProcessNoise(q)
    unit = Q_continuous_white_noise(2, dt=DT, spectral_density=1.0, block_size=4, order_by_dim=False)
    Q0 = Qn(DT, 0.0)
    qq = np.tile(q, 2)
    assert np.allclose(Q0, unit * np.sqrt(np.outer(qq, qq)))
    assert Q0[4, 4] == pytest.approx(q[0] * DT) and Q0[0, 0] == pytest.approx(q[0] * DT ** 3 / 3)
    Q = Qn(DT, 1.1)
    c, s = math.cos(1.1), math.sin(1.1)
    T = np.eye(8)
    T[0:2, 0:2] = [[c, -s], [s, c]]
    assert np.allclose(Q, T @ Q0 @ T.T) and np.allclose(Q, Q.T)
    assert np.all(np.linalg.eigvalsh(Q) > -1e-15)


def test_predict_edge_cases(settings, model):
    ekf = FalconEKF(settings, p0=np.array([1.0, 2.0, 3.0, 0.5]), v0=np.array([1.0, 0.0, 0.0, 0.1]))
    x, P = ekf.x, ekf.P
    ekf.predict(0.0)
    assert np.array_equal(ekf.x, x) and np.array_equal(ekf.P, P)
    with pytest.raises(ValueError):
        ekf.predict(-0.01)
    with pytest.raises(ValueError):
        ekf.predict(float("nan"))
    # dynamic mode without a usable tau predicts kinematically
    dyn = FalconEKF(replace(settings, prediction="dynamic"), model, p0=x[0:4], v0=x[4:8])
    ekf.predict(DT)
    dyn.predict(DT, None)
    assert np.allclose(dyn.x, ekf.x) and np.allclose(dyn.P, ekf.P)
    dyn.predict(DT, np.array([np.nan, 0, 0, 0]))
    assert np.all(np.isfinite(dyn.x))


# -- updates, wrapping, gating --------------------------------------------------
def test_heading_residual_is_wrapped(settings):
    psi = math.pi - 0.02
    ekf = converged_filter(settings, p=(0.0, 0.0, 5.0, psi))
    assert ekf.p[3] == pytest.approx(psi, abs=1e-3)
    # the true heading moves to pi + 0.01; the compass reports -pi + 0.01
    for _ in range(50):
        ekf.predict(DT)
        assert fuse(ekf, "heading", -math.pi + 0.01)
        assert abs(ekf.p[3] - math.pi) < 0.1  # continuous: never jumped by 2 pi
    assert ekf.p[3] == pytest.approx(math.pi + 0.01, abs=2e-3)
    assert ssa(ekf.p[3]) == pytest.approx(-math.pi + 0.01, abs=2e-3)  # wrapped
    assert ekf.counters["heading"]["gated"] == 0


def test_gating_rejects_a_50_m_jump(settings):
    ekf = converged_filter(settings, p=(10.0, -3.0, 5.0, 0.4))
    x, P = ekf.x, ekf.P
    assert not fuse(ekf, "position", np.array([60.0, -3.0]))
    assert np.array_equal(ekf.x, x) and np.array_equal(ekf.P, P)  # untouched
    c = ekf.counters["position"]
    assert c["gated"] == 1 and c["resets"] == 0 and c["last_nis"] > 1e4
    # a good fix afterwards is accepted again
    assert fuse(ekf, "position", np.array([10.01, -3.0]))
    assert ekf.counters["position"]["accepted"] == 251 and ekf.counters["position"]["gated"] == 1
    # the same for a depth and a DVL outlier
    assert not fuse(ekf, "depth", 55.0)
    assert not fuse(ekf, "velocity", np.array([5.0, 0.0, 0.0]))
    assert ekf.counters["depth"]["gated"] == 1 and ekf.counters["velocity"]["gated"] == 1


def test_persistent_offset_resets_after_configured_rejections(settings):
    assert settings.reset_after_rejections == 10
    ekf = converged_filter(settings, p=(10.0, -3.0, 5.0, 0.4))
    for i in range(10):
        ekf.predict(DT)
        fuse(ekf, "position", np.array([60.0, -3.0]))
    c = ekf.counters["position"]
    assert c["gated"] == 10 and c["resets"] == 1
    assert ekf.p[0] == pytest.approx(60.0) and ekf.position_std[0] == pytest.approx(settings.std_position)


def test_first_measurement_is_not_gated(settings):
    ekf = FalconEKF(settings)  # prior at the origin; the vehicle is 1 km away
    assert fuse(ekf, "position", np.array([1000.0, -500.0]))
    assert ekf.p[0:2] == pytest.approx([1000.0, -500.0], abs=1e-9)
    assert ekf.position_std[0:2] == pytest.approx([settings.std_position] * 2)
    c = ekf.counters["position"]
    assert c["accepted"] == 1 and c["gated"] == 0 and c["resets"] == 0
    # a plausible first fix is an ordinary Kalman update with the prior
    ekf2 = FalconEKF(settings)
    assert fuse(ekf2, "depth", 3.0)
    w = settings.initial_std[2] ** 2 / (settings.initial_std[2] ** 2 + settings.std_depth ** 2)
    assert ekf2.p[2] == pytest.approx(3.0 * w)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_nonfinite_measurements_rejected(settings, bad):
    ekf = converged_filter(settings)
    x, P = ekf.x, ekf.P
    assert not fuse(ekf, "position", np.array([bad, 0.0]))
    assert not fuse(ekf, "depth", bad)
    assert not fuse(ekf, "heading", bad)
    assert not fuse(ekf, "velocity", np.array([0.0, bad, 0.0]))
    assert not fuse(ekf, "yaw_rate", bad)
    assert np.array_equal(ekf.x, x) and np.array_equal(ekf.P, P)
    assert all(ekf.counters[k]["nonfinite"] == 1 for k in ("position", "depth", "heading", "velocity", "yaw_rate"))
    assert all(ekf.counters[k]["gated"] == 0 for k in ekf.counters)


def test_wrong_measurement_size_is_an_error(settings):
    with pytest.raises(ValueError):
        fuse(FalconEKF(settings), "position", np.zeros(3))


def test_handle_dispatches_by_kind(settings):
    class M:  # duck-typed: the autopilot need not import sim_vehicle
        def __init__(self, kind, value):
            self.kind, self.t, self.value = kind, 1.5, np.atleast_1d(np.asarray(value, dtype=float))

    ekf = FalconEKF(settings)
    assert handle(ekf, M("position", [1.0, 2.0]))
    assert handle(ekf, M("depth", 3.0))
    assert handle(ekf, M("heading", 0.3))
    assert handle(ekf, M("velocity", [0.1, 0.0, 0.0]))
    assert handle(ekf, M("yaw_rate", 0.01))
    assert not handle(ekf, M("accel", [0.0, 0.0, -9.81]))
    assert ekf.ignored == {"accel": 1}
    assert all(ekf.counters[k]["accepted"] == 1 and ekf.counters[k]["last_t"] == 1.5 for k in ekf.counters)
    assert ekf.p == pytest.approx([1.0, 2.0, 3.0, 0.3], abs=1e-3)


def test_reset(settings):
    ekf = converged_filter(settings)
    ekf.reset(np.array([1.0, 2.0, 3.0, 4.0]), np.array([0.5, 0.0, 0.0, 0.0]))
    assert np.array_equal(ekf.p, [1.0, 2.0, 3.0, 4.0]) and np.array_equal(ekf.v, [0.5, 0, 0, 0])
    assert np.allclose(np.sqrt(np.diag(ekf.P)), settings.initial_std)
    assert all(c["accepted"] == 0 for c in ekf.counters.values())
    assert not ekf.converged
    p = ekf.p
    p[0] = 99.0  # p is a copy
    assert ekf.p[0] == 1.0


# -- convergence ------------------------------------------------------------------
def test_converged_is_refused_by_a_nan_negative_or_large_variance(settings):
    ekf = converged_filter(settings)
    assert ekf.converged
    good = ekf.filter.P.copy()
    for i, bad in [(0, float("nan")), (1, -1e-12), (2, settings.converged_position_std ** 2 * 1.01),
                   (3, float("nan")), (3, settings.converged_heading_std ** 2 * 1.01)]:
        P = good.copy()
        P[i, i] = bad
        ekf.filter.P = P
        assert not ekf.converged, (i, bad)
    ekf.filter.P = good
    assert ekf.converged


def test_converged_only_after_measurements(settings):
    ekf = FalconEKF(settings)
    assert not ekf.converged
    for _ in range(100):
        ekf.predict(DT)
    assert not ekf.converged  # predictions alone never converge
    s = sensors(seed=5)
    h = Helix()
    t_conv = None
    for k in range(250):
        t = k * DT
        if k:
            ekf.predict(DT)
        ref = h.sample(t)
        for m in s.sample(t, ref.p, ref.v):
            handle(ekf, m)
        if ekf.converged and t_conv is None:
            t_conv = t
    print(f"\nconverged after {t_conv:.2f} s of measurements")
    assert t_conv is not None and t_conv <= 1.0, t_conv
    assert ekf.converged
    assert np.max(ekf.position_std) < settings.converged_position_std
    assert math.sqrt(ekf.P[3, 3]) < settings.converged_heading_std


def test_paper_sensor_preset(model):
    section = Section.load("estimator_example.toml").section("estimator_paper_sensors")
    paper = EstimatorSettings.from_config(section)
    assert paper.prediction == "dynamic" and paper.converged_sensors == ("position", "depth", "heading")
    r = fly_helix(paper, model, only=("position", "depth", "heading"))
    print(f"\nhelix, paper's sensors, paper preset (dynamic): EKF {r['ekf_pos']:.4f} m / "
          f"{r['ekf_heading']:.4f} rad / {r['ekf_vel']:.4f} (raw {r['raw_pos']:.4f} / {r['raw_heading']:.4f})")
    assert r["ekf_pos"] < 0.5 * r["raw_pos"]
    assert r["ekf_heading"] < 0.5 * r["raw_heading"]
    assert r["ekf_vel"] < 0.25
    assert all(c["gated"] <= 5 for c in r["counters"].values())
    with pytest.raises(ConfigError, match="converged_sensors"):
        EstimatorSettings.from_config(Section.from_dict({**section.to_dict(), "converged_sensors": ["sonar"]}))


def test_converged_needs_velocity(settings):
    ekf = FalconEKF(settings)
    for _ in range(200):
        ekf.predict(DT)
        fuse(ekf, "position", np.zeros(2))
        fuse(ekf, "depth", 0.0)
        fuse(ekf, "heading", 0.0)
    assert np.max(ekf.position_std) < settings.converged_position_std
    assert not ekf.converged
    fuse(ekf, "velocity", np.zeros(3))
    assert ekf.converged


# -- end to end: the EKF beats the raw sensors ------------------------------------
def fly_helix(settings, model=None, seed=0, only=None, duration=100.0):
    """Truth = the paper's helix exactly; sensors with the paper's noise."""
    s = sensors(seed, only)
    ekf = FalconEKF(settings, model)
    h = Helix(duration=duration)
    tau = None if model is None else model.inverse_dynamics(h.sample(0.0).v, np.zeros(4))
    est_p, est_h, est_v, raw_p, raw_h = [], [], [], [], []
    last = {}
    for k in range(int(round(duration / DT)) + 1):
        t = k * DT
        if k:
            ekf.predict(DT, tau)
        ref = h.sample(t)
        fresh = s.sample(t, ref.p, ref.v, ref.v_dot)
        ekf.handle_all(fresh)
        for m in fresh:
            last[m.kind] = m
        if t < 5.0:
            continue
        est_p.append(np.linalg.norm(ekf.p[0:3] - ref.p[0:3]))
        est_h.append(ssa(ekf.p[3] - ref.p[3]))
        est_v.append(np.linalg.norm(ekf.v - ref.v))
        if any(m.kind == "position" for m in fresh):  # a fresh 3-D fix
            raw_p.append(np.linalg.norm(np.r_[last["position"].value, last["depth"].value] - ref.p[0:3]))
        raw_h.append(ssa(last["heading"].value[0] - ref.p[3]))
    return {"ekf_pos": rms(est_p), "raw_pos": rms(raw_p), "ekf_heading": rms(est_h),
            "raw_heading": rms(raw_h), "ekf_vel": rms(est_v), "counters": ekf.counters}


@pytest.fixture(scope="module")
def helix_kinematic(settings):
    return fly_helix(settings)


def test_ekf_beats_raw_sensors_on_the_helix(helix_kinematic):
    r = helix_kinematic
    print(f"\nhelix, kinematic: raw 3-D position RMS {r['raw_pos']:.4f} m, EKF {r['ekf_pos']:.4f} m; "
          f"raw heading RMS {r['raw_heading']:.4f} rad, EKF {r['ekf_heading']:.4f} rad; "
          f"EKF velocity RMS (4-D) {r['ekf_vel']:.4f}")
    # raw: uniform +-0.1 on x, y, z -> sqrt(3 x 0.1^2 / 3) = 0.100 m; +-0.1 rad -> 0.0577 rad
    assert r["raw_pos"] == pytest.approx(0.100, rel=0.05)
    assert r["raw_heading"] == pytest.approx(0.0577, rel=0.05)
    assert r["ekf_pos"] < 0.35 * r["raw_pos"]
    assert r["ekf_heading"] < 0.2 * r["raw_heading"]
    assert r["ekf_vel"] < 0.03
    assert all(c["gated"] <= 5 and c["resets"] == 0 for c in r["counters"].values())


def test_ekf_beats_raw_with_the_papers_sensors_only(settings):
    # the paper measures only x, y, z, psi: no DVL, no gyro
    r = fly_helix(settings, only=("position", "depth", "heading"))
    print(f"\nhelix, paper's sensors only: raw {r['raw_pos']:.4f} m / {r['raw_heading']:.4f} rad, "
          f"EKF {r['ekf_pos']:.4f} m / {r['ekf_heading']:.4f} rad, velocity RMS {r['ekf_vel']:.4f}")
    # with the full-suite settings (q_r sized for a 50 Hz gyro) the heading
    # gains less than with the gyro; it still beats the compass clearly
    assert r["ekf_pos"] < 0.7 * r["raw_pos"]
    assert r["ekf_heading"] < 0.7 * r["raw_heading"]


def test_dynamic_prediction_with_true_tau_on_the_helix(settings, model, helix_kinematic):
    r = fly_helix(replace(settings, prediction="dynamic"), model)
    k = helix_kinematic
    print(f"\nhelix, dynamic: EKF {r['ekf_pos']:.4f} m / {r['ekf_heading']:.4f} rad / {r['ekf_vel']:.4f} "
          f"(kinematic {k['ekf_pos']:.4f} / {k['ekf_heading']:.4f} / {k['ekf_vel']:.4f})")
    assert r["ekf_pos"] <= k["ekf_pos"]
    assert r["ekf_heading"] <= k["ekf_heading"]
    assert r["ekf_vel"] <= k["ekf_vel"] * 1.05


def fly_thrust_square_wave(settings, model, duration=40.0, seed=0):
    """A SimulatedFalcon under a hard, partly full-thrust square-wave demand."""
    sim = SimulatedFalcon(FalconParameters.load(), np.array([0.0, -10.0, 0.0, 0.0]))
    s = sensors(seed)
    ekf = FalconEKF(settings, model, p0=sim.p, v0=sim.v)
    ep, eh, ev = [], [], []
    for k in range(int(round(duration / DT))):
        t = k * DT
        ekf.handle_all(s.sample(t, sim.p, sim.v, sim.v_dot))
        if t >= 5.0:
            ep.append(np.linalg.norm(ekf.p[0:3] - sim.p[0:3]))
            eh.append(ssa(ekf.p[3] - sim.p[3]))
            ev.append(np.linalg.norm(ekf.v - sim.v))
        demand = np.array([0.8 * math.sin(0.5 * t), 0.8 * math.sin(0.5 * t + 1), 0.6 * math.sin(0.3 * t + 2),
                           0.7 * math.sin(0.7 * t), 0.9 * math.sin(0.4 * t)])
        if int(t / 4) % 2:
            demand = np.sign(demand)  # full-thrust steps
        sim.step(demand, DT)
        ekf.predict(DT, sim.tau_applied)
    return {"ekf_pos": rms(ep), "ekf_heading": rms(eh), "ekf_vel": rms(ev), "counters": ekf.counters}


def test_full_thrust_manoeuvres_kinematic_vs_dynamic(settings, model):
    kin = fly_thrust_square_wave(settings, None)
    dyn = fly_thrust_square_wave(replace(settings, prediction="dynamic"), model)
    print(f"\nsquare-wave thrust: kinematic {kin['ekf_pos']:.4f} m / {kin['ekf_heading']:.4f} rad / "
          f"{kin['ekf_vel']:.4f}; dynamic (true tau) {dyn['ekf_pos']:.4f} / {dyn['ekf_heading']:.4f} / "
          f"{dyn['ekf_vel']:.4f}")
    for r in (kin, dyn):
        assert r["ekf_pos"] < 0.35 * 0.100
        assert all(c["gated"] <= 5 and c["resets"] == 0 for c in r["counters"].values()), r["counters"]
    assert dyn["ekf_pos"] <= kin["ekf_pos"]
    assert dyn["ekf_vel"] <= kin["ekf_vel"]
    # and with a 20 % model error the dynamic filter still holds together
    wrong = Falcon(FalconParameters.load().scaled(inertia=1.2, damping=0.8))
    bad = fly_thrust_square_wave(replace(settings, prediction="dynamic"), wrong)
    assert bad["ekf_pos"] < 0.35 * 0.100
    assert all(c["resets"] == 0 for c in bad["counters"].values())


# -- batched updates (handle_all) and the in-place prediction --------------------
@dataclass(frozen=True)
class Meas:  # Measurement-like, as the sensors produce
    kind: str
    value: np.ndarray
    t: float | None = 0.0

    @classmethod
    def of(cls, kind, value, t=0.0):
        return cls(kind, np.atleast_1d(np.asarray(value, dtype=float)), t)


def full_batch(p, v, t=0.0):
    return [Meas.of("position", p[0:2], t), Meas.of("depth", p[2], t), Meas.of("heading", ssa(p[3]), t),
            Meas.of("velocity", v[0:3], t), Meas.of("yaw_rate", v[3], t), Meas.of("accel", [0.0, 0.0, -9.81], t)]


def assert_same_filter(a: FalconEKF, b: FalconEKF, tol: float, nis: bool = False):
    np.testing.assert_allclose(a.x, b.x, rtol=0.0, atol=tol)
    np.testing.assert_allclose(a.P, b.P, rtol=0.0, atol=tol)
    for kind, ca in a.counters.items():
        cb = b.counters[kind]
        keys = [k for k in ca if nis or k != "last_nis"]
        assert {k: ca[k] for k in keys} == {k: cb[k] for k in keys}, kind
    assert a.ignored == b.ignored


@pytest.mark.parametrize("prediction", ["kinematic", "dynamic"])
def test_batched_update_equals_sequential_updates(settings, model, prediction):
    """handle_all (one stacked filterpy update per step) gives the state and
    covariance of handle() one measurement after the other, on a realistic
    sequence: the full sensor suite on the paper's helix for 40 s (the heading
    passes +-pi at 31 s), the prior 1 km off (the first fix re-initialises the
    position inside the first batch), and a 50 m acoustic offset for 0.6 s
    (gated 6 times) and for 2 s (gated 10 times, then a reset; and again when
    it ends)."""
    st = replace(settings, prediction=prediction)
    seq, bat = FalconEKF(st, model), FalconEKF(st, model)
    s, h = sensors(seed=3), Helix(duration=40.0)
    offset = np.array([50.0, 0.0])
    for k in range(2001):
        t = k * DT
        ref = h.sample(t)
        tau = model.inverse_dynamics(ref.v, ref.v_dot)
        p_true = ref.p + np.array([1000.0, 0.0, 0.0, 0.0])
        fresh = s.sample(t, p_true, ref.v, ref.v_dot)
        if 10.0 <= t < 10.6 or 15.0 <= t < 17.0:
            fresh = [Meas(m.kind, m.value + offset, m.t) if m.kind == "position" else m for m in fresh]
        assert [handle(seq, m) for m in fresh] == bat.handle_all(fresh), t
        assert_same_filter(seq, bat, 1e-9)
        seq.predict(DT, tau)
        bat.predict(DT, tau)
    c = bat.counters
    assert c["position"]["resets"] == 2 and c["position"]["gated"] == 6 + 10 + 10
    assert all(c[k]["gated"] == 0 for k in ("depth", "heading", "velocity", "yaw_rate"))
    assert c["heading"]["accepted"] == 2001 and bat.ignored == {"accel": 2001}
    assert bat.p[3] > 3.9  # continuous through +-pi


def test_stacked_update_is_order_independent_and_wraps_the_heading(settings):
    """All measurements of a batch together, in any order, equal the sequential
    updates; the heading residual across +-pi is wrapped inside the stack."""
    p, v = (3.0, -2.0, 5.0, math.pi - 0.005), (0.0, 0.0, 0.0, 0.0)
    seq = converged_filter(settings, p=p, v=v, steps=20)
    z = full_batch(np.array([3.02, -2.01, 5.03, math.pi + 0.01]), np.array([0.01, -0.005, 0.002, 0.003]))
    for m in z:
        handle(seq, m)
    assert abs(seq.p[3] - math.pi) < 0.02  # the compass said -pi + 0.01: wrapped
    rng = np.random.default_rng(0)
    for _ in range(5):
        bat = converged_filter(settings, p=p, v=v, steps=20)
        order = rng.permutation(len(z))
        assert bat.handle_all([z[i] for i in order]) == [z[i].kind != "accel" for i in order]
        assert_same_filter(seq, bat, 1e-12)


def test_handle_all_gates_each_measurement_individually(settings):
    p, v = np.array([10.0, -3.0, 5.0, 0.4]), np.zeros(4)
    ekf = converged_filter(settings, p=p)
    ref = converged_filter(settings, p=p)
    batch = full_batch(p + [50.0, 0.0, 0.01, 0.01], v + [5.0, 0.0, 0.0, 0.001], t=2.5)
    assert ekf.handle_all(batch) == [False, True, True, False, True, False]
    # = fusing only the good ones
    assert fuse(ref, "depth", 5.01, t=2.5) and fuse(ref, "heading", 0.41, t=2.5) and fuse(ref, "yaw_rate", 0.001, t=2.5)
    np.testing.assert_allclose(ekf.x, ref.x, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(ekf.P, ref.P, rtol=0.0, atol=1e-12)
    c = ekf.counters
    assert c["position"]["gated"] == 1 and c["velocity"]["gated"] == 1
    assert c["position"]["accepted"] == c["velocity"]["accepted"] == 250
    assert c["depth"]["accepted"] == c["heading"]["accepted"] == c["yaw_rate"]["accepted"] == 251
    assert c["position"]["last_nis"] > 1e4 and c["depth"]["last_nis"] == pytest.approx(ref.counters["depth"]["last_nis"])
    assert all(ci["last_t"] == 2.5 for ci in c.values())
    assert ekf.ignored == {"accel": 1}


def test_handle_all_nonfinite_and_malformed(settings):
    ekf = converged_filter(settings)
    assert ekf.handle_all([Meas.of("depth", float("nan")), Meas.of("heading", 0.0)]) == [False, True]
    assert ekf.counters["depth"]["nonfinite"] == 1 and ekf.counters["heading"]["accepted"] == 251
    x, P, counters = ekf.x, ekf.P, ekf.counters
    with pytest.raises(ValueError, match="position"):
        ekf.handle_all([Meas.of("depth", 5.0), Meas.of("position", [1.0, 2.0, 3.0])])
    # raised before anything was used
    assert np.array_equal(ekf.x, x) and np.array_equal(ekf.P, P) and ekf.counters == counters
    assert ekf.handle_all([]) == [] and np.array_equal(ekf.x, x)


def test_handle_all_is_one_filterpy_update(settings, monkeypatch):
    ekf = converged_filter(settings)
    calls = []
    update = ekf.filter.update
    monkeypatch.setattr(ekf.filter, "update", lambda z, *a, **k: (calls.append(np.array(z)), update(z, *a, **k)))
    ekf.handle_all(full_batch(np.array([0.0, 0.0, 5.0, 0.0]), np.zeros(4)))
    assert len(calls) == 1 and calls[0].shape == (8,)  # 2 + 1 + 1 + 3 + 1 components
    # a reset inside the batch fuses the accepted measurements before it first
    ekf.handle_all([Meas.of("depth", 5.0), *[Meas.of("position", [60.0, 0.0])] * 10, Meas.of("heading", 0.0)])
    assert len(calls) == 3 and [c.shape for c in calls[1:]] == [(1,), (1,)]
    assert ekf.counters["position"]["resets"] == 1 and ekf.p[0] == pytest.approx(60.0)


def test_predict_matches_transition_and_process_noise(settings, model):
    """predict (F and Q rewritten in place each step) = filterpy's
    P = F P F^T + Q from the public transition() and _ProcessNoise, also when
    dt and the mode (tau / no usable tau) change from step to step."""
    ekf = FalconEKF(replace(settings, prediction="dynamic"), model, p0=np.array([1.0, 2.0, 3.0, 2.9]),
                    v0=np.array([1.2, -0.2, 0.3, 0.15]))
    ekf.predict(DT)
    ekf.handle_all(full_batch(np.array([1.05, 2.0, 3.0, 2.95]), np.array([1.1, -0.2, 0.3, 0.15])))
    qk, qd = ProcessNoise(settings.acceleration_psd), ProcessNoise(settings.model_error_psd)
    tau1, tau2 = np.array([150.0, -30.0, 60.0, 8.0]), np.array([-80.0, 20.0, -10.0, -4.0])
    x, P = ekf.x, ekf.P
    for dt, tau in [(DT, tau1), (DT, None), (0.05, tau2), (DT, tau1), (DT, np.array([np.inf, 0, 0, 0])),
                    (0.01, None), (DT, tau2)]:
        if tau is None or not np.all(np.isfinite(tau)):
            x, F = transition(x, dt)
            Q = qk(dt, ekf.x[3])
        else:
            x, F = transition(x, dt, model, tau)
            Q = qd(dt, ekf.x[3])
        P = F @ P @ F.T + Q
        P = 0.5 * (P + P.T)
        ekf.predict(dt, tau)
        np.testing.assert_allclose(ekf.x, x, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(ekf.P, P, rtol=0.0, atol=1e-12)
        assert np.array_equal(ekf.filter.F, F) and np.array_equal(ekf.filter.Q, Q)


# -- the fast paths against their references --------------------------------------
def selection_model(ekf: FalconEKF, kinds):
    """(stacked model, H) of these sensors: H = I[index]."""
    model = stacked(tuple(ekf._sources[k] for k in kinds))
    return model, np.eye(ekf.dim)[model.index]


def filterpy_update(f, z, index, R, residual, y=None):
    """filterpy's own ExtendedKalmanFilter.update for z = x[index] + v (forming y itself)."""
    H = np.eye(f.dim_x)[index]
    ExtendedKalmanFilter.update(f, np.asarray(z, dtype=float), lambda x: H, lambda x: H @ x, R=R, residual=residual)


@pytest.mark.parametrize("kinds", [("position",), ("heading",), ("depth", "heading", "velocity", "yaw_rate"),
                                   ("position", "depth", "heading", "velocity", "yaw_rate"),
                                   ("yaw_rate", "position", "heading")])
def test_selection_update_is_filterpys_update(settings, kinds):
    """FilterCore.update (H's selections, Cholesky gain) = filterpy's
    ExtendedKalmanFilter.update with H = I[index], on a correlated covariance
    and across +-pi, for contiguous and scattered stacks."""
    rng = np.random.default_rng(len(kinds))
    ekf = FalconEKF(settings)
    A = rng.normal(size=(8, 8))
    P = A @ A.T * 0.05 + np.eye(8) * 1e-3
    x = np.r_[rng.normal(size=3), math.pi - 0.01, rng.normal(size=4)]
    model, H = selection_model(ekf, kinds)
    z = H @ x + rng.normal(size=H.shape[0]) * 0.05
    f = ekf.filter
    ref = ExtendedKalmanFilter(8, H.shape[0])
    for flt in (f, ref):
        flt.x, flt.P = x.copy(), P.copy()
    filterpy_update(ref, z, model.index, model.R, model.residual)
    f.update(z, model.index, model.R, model.residual)
    for name in ("x", "P", "K", "S", "y", "x_post", "P_post"):
        np.testing.assert_allclose(getattr(f, name), getattr(ref, name), rtol=0.0, atol=1e-12, err_msg=name)
    assert np.all(np.abs(f.y) < 0.5)  # wrapped residuals, not 2 pi off
    with pytest.raises(np.linalg.LinAlgError):
        f.P = np.zeros((8, 8))
        f.update(z, model.index, -model.R, model.residual)


@pytest.mark.parametrize("prediction", ["kinematic", "dynamic"])
def test_the_sequence_with_filterpys_update(prediction, monkeypatch):
    """The regression sequence (tests/support/ekf_sequence.py: gating,
    initialisation, two resets, the heading through +-pi) with the filter's
    update replaced by filterpy's own gives the same states and covariances."""
    from tests.support import ekf_sequence
    fast = ekf_sequence.record(prediction, every=10)
    monkeypatch.setattr(FilterCore, "update", filterpy_update)
    ref = ekf_sequence.record(prediction, every=10)
    np.testing.assert_allclose(fast["x"], ref["x"], rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(fast["P"], ref["P"], rtol=0.0, atol=1e-12)
    assert fast["counters"]["position"]["resets"] == ref["counters"]["position"]["resets"] == 2
    for kind, c in fast["counters"].items():
        assert {k: v for k, v in c.items() if k != "last_nis"} == \
            {k: v for k, v in ref["counters"][kind].items() if k != "last_nis"}


@pytest.mark.parametrize("seed", range(20))
def test_gating_distance_is_the_mahalanobis_distance(seed):
    """mahalanobis2 (an L D L^T elimination on floats) = y^T S^-1 y by numpy."""
    rng = np.random.default_rng(seed)
    n = 1 + seed % 3
    A = rng.normal(size=(n, n))
    S = A @ A.T + np.eye(n) * 0.01
    y = rng.normal(size=n)
    assert mahalanobis2(S.tolist(), y.tolist()) == pytest.approx(float(y @ np.linalg.solve(S, y)), rel=1e-10)
    with pytest.raises(np.linalg.LinAlgError):
        mahalanobis2((-S).tolist(), y.tolist())


@pytest.mark.parametrize("prediction, current_states", [("kinematic", False), ("dynamic", False),
                                                         ("dynamic", True)])
def test_kinematic_jacobian_is_the_general_rule(settings, model, prediction, current_states):
    """The kinematic F (written out for A = 0) = the general chain rule with
    a model whose acceleration and Jacobian are zero."""

    class Still:
        def acceleration_in_current(self, psi, v, c, tau):
            return [0.0] * 4, [[0.0] * 7 for _ in range(4)]

    rng = np.random.default_rng(4)
    for _ in range(5):
        x = np.r_[rng.normal(size=3), rng.uniform(-4, 4), rng.normal(size=4), rng.normal(size=2)]
        for dim in (8, 10):
            xk, Fk = transition(x[:dim], 0.05)
            xg, Fg = transition(x[:dim], 0.05, Still(), np.zeros(4))
            np.testing.assert_allclose(xk, xg, rtol=0.0, atol=1e-15)
            np.testing.assert_allclose(Fk, Fg, rtol=0.0, atol=1e-15)


# -- prediction computed ahead -------------------------------------------------------
@pytest.mark.parametrize("prediction, current_states", [("kinematic", False), ("dynamic", False),
                                                         ("dynamic", True)])
def test_a_prediction_computed_ahead_is_the_prediction_bit_for_bit(settings, model, prediction, current_states):
    """predict_ahead (what the program does after its reply) then predict
    gives exactly predict alone, step by step over 300 steps of a helix with
    the paper's sensors, with and without the current states: x, P and the
    priors equal, not close.  A kept prediction is not used when x or P
    changed since (an update in between, a reset) or the input differs
    (another dt or tau): those steps are computed afresh, and still equal."""
    cfg = replace(settings, prediction=prediction, current_states=current_states)
    plain, ahead = FalconEKF(cfg, model), FalconEKF(cfg, model)
    s_plain, s_ahead = sensors(seed=11), sensors(seed=11)
    h = Helix()
    rng = np.random.default_rng(2)
    used = 0
    tau = None
    for k in range(300):
        t = k * DT
        ref = h.sample(t)
        dt = DT if k % 37 else DT * 0.5  # now and then a step the kept prediction did not expect
        if k:
            before = ahead._ahead
            plain.predict(dt, tau)
            ahead.predict(dt, tau)
            used += before is not None and ahead.filter.x is before.x  # the kept one installed
        for a, b in zip(s_plain.sample(t, ref.p, ref.v), s_ahead.sample(t, ref.p, ref.v)):
            handle(plain, a)
            handle(ahead, b)
        if k == 150:
            plain.reset(ref.p, ref.v)
            ahead.reset(ref.p, ref.v)
        for name in ("x", "P", "x_prior", "P_prior"):
            assert np.array_equal(getattr(plain.filter, name), getattr(ahead.filter, name)), (k, name)
        # the thrust over the next step, as the reply sent it ...
        tau = model.inverse_dynamics(ref.v, np.zeros(4)) * (1.0 + 0.1 * rng.standard_normal(4))
        ahead.predict_ahead(DT, tau)
        if k % 53 == 0:
            tau = tau * 1.5  # ... but now and then not what the step is predicted with
        if k % 29 == 0:
            ahead.handle_all(s_ahead.sample(t, ref.p, ref.v)[:1])  # x, P change after the kept prediction
            plain.handle_all(s_plain.sample(t, ref.p, ref.v)[:1])
        assert np.array_equal(plain.filter.x, ahead.filter.x) and np.array_equal(plain.filter.P, ahead.filter.P)
    assert 200 < used < 299  # most steps installed the kept prediction, not all
