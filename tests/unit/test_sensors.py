"""Acceptance tests of the simulator's sensors (sim_vehicle/sensors.py)."""
from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from uuv_core.config import ConfigError, Section
from sim_vehicle.sensors import (KINDS, DepthSensor, GaussianNoise, Measurement, NoNoise, SensorSuite,
                                 UniformNoise)
from uuv_core.underwater import pressure_hpa_to_depth

P_TRUE = np.array([3.0, -4.0, 12.5, 0.7])
V_TRUE = np.array([1.0, 0.2, 0.5, 0.1])
V_DOT_TRUE = np.array([0.3, -0.1, 0.05, 0.02])


def config() -> Section:
    return Section.load("sensors.toml").section("sensors")


def suite(seed: int = 0, noise: bool = True) -> SensorSuite:
    return SensorSuite.from_config(config(), np.random.default_rng(seed), noise=noise)


def run(s: SensorSuite, duration: float, dt: float) -> list[Measurement]:
    """Call sample every dt with float-accumulated time, as a simulator does."""
    out, t = [], 0.0
    for _ in range(int(round(duration / dt))):
        out.extend(s.sample(t, P_TRUE, V_TRUE, V_DOT_TRUE))
        t += dt
    return out


def test_configured_rates():
    assert suite().rates == {"position": 10.0, "depth": 50.0, "heading": 50.0,
                             "velocity": 10.0, "yaw_rate": 50.0, "accel": 50.0}


@pytest.mark.parametrize("dt", [0.02, 0.01, 0.001])
def test_rates_honoured_over_10_s(dt):
    counts = Counter(m.kind for m in run(suite(), 10.0, dt))
    assert counts == {"position": 100, "depth": 500, "heading": 500,
                      "velocity": 100, "yaw_rate": 500, "accel": 500}


def test_sample_times_on_the_nominal_grid():
    ms = [m for m in run(suite(), 10.0, 0.01) if m.kind == "position"]
    times = np.array([m.t for m in ms])
    assert np.allclose(times, np.arange(100) * 0.1, atol=1e-9)


def test_sparse_calls_fire_at_most_once_per_call():
    # called every 0.3 s, a 50 Hz sensor fires once per call, never in bursts
    counts = Counter(m.kind for m in run(suite(), 3.0, 0.3))
    assert all(counts[k] == 10 for k in KINDS)


def test_measurement_order_and_fields():
    ms = suite().sample(0.0, P_TRUE, V_TRUE, V_DOT_TRUE)
    assert [m.kind for m in ms] == list(KINDS)
    sizes = {"position": 2, "depth": 1, "heading": 1, "velocity": 3, "yaw_rate": 1, "accel": 3}
    for m in ms:
        assert m.value.shape == (sizes[m.kind],) and m.variance.shape == (sizes[m.kind],)
        assert m.t == 0.0
        with pytest.raises(Exception):
            m.kind = "x"  # frozen


def test_noise_free_is_exact_truth():
    ms = {m.kind: m for m in suite(noise=False).sample(0.0, P_TRUE, V_TRUE, V_DOT_TRUE)}
    assert np.array_equal(ms["position"].value, P_TRUE[0:2])
    assert np.array_equal(ms["depth"].value, P_TRUE[2:3])
    assert ms["heading"].value[0] == pytest.approx(P_TRUE[3], abs=1e-15)
    assert np.array_equal(ms["velocity"].value, V_TRUE[0:3])
    assert np.array_equal(ms["yaw_rate"].value, V_TRUE[3:4])
    u, v, _, r = V_TRUE
    expected = [V_DOT_TRUE[0] - v * r, V_DOT_TRUE[1] + u * r, V_DOT_TRUE[2] - 9.81]
    assert np.allclose(ms["accel"].value, expected, rtol=0, atol=1e-15)
    assert all(np.all(m.variance == 0.0) for m in ms.values())


def test_accelerometer_at_rest_reads_minus_g():
    ms = {m.kind: m for m in suite(noise=False).sample(0.0, np.zeros(4), np.zeros(4))}
    assert np.allclose(ms["accel"].value, [0.0, 0.0, -9.81])


def test_deterministic_with_seed():
    a = run(suite(seed=42), 2.0, 0.02)
    b = run(suite(seed=42), 2.0, 0.02)
    c = run(suite(seed=43), 2.0, 0.02)
    assert len(a) == len(b) == len(c)
    assert all(x.kind == y.kind and x.t == y.t and np.array_equal(x.value, y.value) for x, y in zip(a, b))
    assert not all(np.array_equal(x.value, y.value) for x, y in zip(a, c))


def test_noise_statistics_match_the_models():
    ms = run(suite(seed=7), 200.0, 0.02)
    truth = {"position": P_TRUE[0:2], "depth": P_TRUE[2:3], "heading": P_TRUE[3:4],
             "velocity": V_TRUE[0:3], "yaw_rate": V_TRUE[3:4]}
    nominal = {"position": 0.1 ** 2 / 3, "depth": 0.1 ** 2 / 3, "heading": 0.1 ** 2 / 3,
               "velocity": 0.01 ** 2, "yaw_rate": 0.002 ** 2}
    for kind, value in truth.items():
        errors = np.array([m.value - value for m in ms if m.kind == kind]).ravel()
        assert errors.size >= 4000
        var = float(np.var(errors))
        assert var == pytest.approx(nominal[kind], rel=0.10), kind
        assert abs(float(np.mean(errors))) < 3 * math.sqrt(nominal[kind] / errors.size) + 1e-12
        assert all(np.allclose(m.variance, nominal[kind]) for m in ms if m.kind == kind)
        if kind in ("position", "depth", "heading"):
            assert np.max(np.abs(errors)) <= 0.1 + 1e-12  # uniform bound never exceeded
            assert np.max(np.abs(errors)) > 0.099  # and the whole range is used


def test_noise_models_direct():
    rng = np.random.default_rng(1)
    u = UniformNoise(0.25)
    x = u.sample(rng, 100_000)
    assert np.max(np.abs(x)) <= 0.25 and np.var(x) == pytest.approx(u.variance, rel=0.02)
    assert u.variance == pytest.approx(0.25 ** 2 / 3)
    g = GaussianNoise(0.3)
    y = g.sample(rng, (50_000, 2))
    assert y.shape == (50_000, 2) and np.var(y) == pytest.approx(0.09, rel=0.02)
    assert NoNoise().variance == 0.0 and np.all(NoNoise().sample(rng, 3) == 0.0)
    with pytest.raises(ValueError):
        UniformNoise(-1.0)


def test_heading_wrapped_near_pi():
    s = suite(seed=3)
    psi = math.pi - 0.03
    values = []
    t = 0.0
    for _ in range(2000):
        for m in s.sample(t, np.array([0, 0, 0, psi]), V_TRUE):
            if m.kind == "heading":
                values.append(m.value[0])
        t += 0.02
    values = np.array(values)
    assert np.all(values >= -math.pi) and np.all(values < math.pi)
    assert np.any(values < 0.0)  # crossed the cut and came out near -pi
    err = (values - psi + math.pi) % (2 * math.pi) - math.pi
    assert np.max(np.abs(err)) <= 0.1 + 1e-12


def test_unwrapped_true_heading_is_wrapped():
    s = suite(noise=False)
    ms = {m.kind: m for m in s.sample(0.0, np.array([0, 0, 0, 10.0]), V_TRUE)}
    assert ms["heading"].value[0] == pytest.approx(10.0 - 4 * math.pi)


def test_pressure_consistent_with_depth():
    d = suite().sensors["depth"]
    assert isinstance(d, DepthSensor)
    assert d.pressure_hpa(0.0) == pytest.approx(1013.25)
    assert d.pressure_hpa(10.0) == pytest.approx((101325.0 + 1025.0 * 9.81 * 10.0) / 100.0)
    assert pressure_hpa_to_depth(d.pressure_hpa(37.2)) == pytest.approx(37.2)


def test_config_validation():
    data = config().to_dict()
    bad = {**data, "depth": {**data["depth"], "noise": "laplace"}}
    with pytest.raises(ConfigError, match="depth.noise"):
        SensorSuite.from_config(Section.from_dict(bad), np.random.default_rng(0))
    bad = {**data, "velocity": {**data["velocity"], "rate_hz": -1.0}}
    with pytest.raises(ConfigError, match="velocity.rate_hz"):
        SensorSuite.from_config(Section.from_dict(bad), np.random.default_rng(0))
    bad = {**data, "sonar": {"rate_hz": 1.0}}
    with pytest.raises(ConfigError, match="sonar"):
        SensorSuite.from_config(Section.from_dict(bad), np.random.default_rng(0))
    subset = {**data, "accel": {**data["accel"], "enabled": False}}
    s = SensorSuite.from_config(Section.from_dict(subset), np.random.default_rng(0))
    assert "accel" not in s.sensors and len(s.sensors) == 5
    # the file's root works too
    assert len(SensorSuite.from_config(Section.load("sensors.toml"), np.random.default_rng(0)).sensors) == 6
