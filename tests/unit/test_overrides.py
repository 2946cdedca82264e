"""``--set SECTION.KEY=VALUE`` (uuv_core.config.Section.with_overrides), and
the optional sensor models beyond the paper's noise (the programs' --set:
tests/hil/test_sim_options.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.configuration import AutopilotConfig
from sim_vehicle.configuration import SimConfig
from sim_vehicle.sensors import RangeGaussianNoise, SensorSuite
from uuv_core.config import ConfigError, Section, parse_override



# -- parsing and applying ---------------------------------------------------------
@pytest.mark.parametrize("text, key, value", [
    ("current.speed=0.2", ["current", "speed"], 0.2),
    ("sensors.seed=7", ["sensors", "seed"], 7),
    ("sensors.noise=false", ["sensors", "noise"], False),
    ("initial.pose=[0,-10,0,0]", ["initial", "pose"], [0, -10, 0, 0]),
    ('hil.host="0.0.0.0"', ["hil", "host"], "0.0.0.0"),
    ("hil.host=0.0.0.0", ["hil", "host"], "0.0.0.0"),  # not a TOML value: a string
    ("control.controller=mpc", ["control", "controller"], "mpc"),
    (" current.speed = 0.2 ", ["current", "speed"], 0.2),
])
def test_values_are_read_as_toml(text, key, value):
    assert parse_override(text) == (key, value)


def test_overrides_replace_values_and_leave_the_file_alone():
    base = Section.load("sim.toml")
    changed = base.with_overrides(["initial.pose=[1, -10, 2, 0.5]", "sensors.noise=false",
                                   "initial.pose=[0, -10, 3, 0]"])  # the last one wins
    np.testing.assert_array_equal(changed.section("initial").vector("pose", 4), [0, -10, 3, 0])
    assert changed.section("sensors").boolean("noise") is False
    assert base.section("sensors").boolean("noise") is True
    np.testing.assert_array_equal(base.section("initial").vector("pose", 4), [0, -10, 0, 0])
    assert changed.path == base.path  # files named in it are still found next to it


@pytest.mark.parametrize("text, message", [
    ("current.sped=0.2", "sim.toml: current.sped: unknown key (--set current.sped=0.2); current has "
                         "direction, direction_max"),
    ("curent.speed=0.2", "sim.toml: curent: unknown key (--set curent.speed=0.2); the file has current, hil"),
    ("current=0.2", "sim.toml: current: is a table; set one of its keys"),
    ("current.speed.x=1", "sim.toml: current.speed: is not a table"),
    ("current.speed", "--set 'current.speed': expected SECTION.KEY=VALUE"),
    ("current..speed=1", "expected SECTION.KEY=VALUE"),
])
def test_bad_override_keys_are_named(text, message):
    with pytest.raises(ConfigError) as caught:
        Section.load("sim.toml").with_overrides([text])
    assert message in str(caught.value)


def test_overridden_values_are_validated_like_the_file():
    with pytest.raises(ConfigError, match="sim.toml: physics.dt: must be <= 0.1, got 0.5"):
        SimConfig.load(overrides=["physics.dt=0.5"])
    with pytest.raises(ConfigError, match=r"sim.toml: initial.pose: must be a list of 4 numbers"):
        SimConfig.load(overrides=["initial.pose=[0, 0]"])
    with pytest.raises(ConfigError, match="autopilot.toml: control.controller: must be one of"):
        AutopilotConfig.from_section(Section.load("autopilot.toml").with_overrides(["control.controller=pid"]))


def test_autopilot_model_error_by_override(params):
    config = AutopilotConfig.from_section(Section.load("autopilot.toml").with_overrides(
        ["model.inertia_scale=0.95", "control.controller=mpc"]))
    assert config.params.mass == pytest.approx(0.95 * params.mass)
    assert config.controller == "mpc"


# -- sensors beyond the paper's noise ---------------------------------------------
def _suite(position: dict, velocity: dict | None = None, seed: int = 9, noise: bool = True) -> SensorSuite:
    tables = {"position": {"rate_hz": 10.0, **position}}
    if velocity is not None:
        tables["velocity"] = {"rate_hz": 10.0, **velocity}
    return SensorSuite.from_config(Section.from_dict(tables, "sensors.toml"), np.random.default_rng(seed), noise)


def test_acoustic_fix_spread_grows_with_range():
    """sigma = 0.05 + 0.005 R: 0.05 m at the beacon, 0.30 m 50 m away."""
    config = {"noise": "gaussian_range", "sigma": 0.05, "sigma_per_m": 0.005, "beacon": [0.0, 0.0, 0.0]}
    for pose, sigma in (([0.0, 0.0, 0.0, 0.0], 0.05), ([30.0, 0.0, 40.0, 0.0], 0.30)):
        suite = _suite(config)
        p = np.array(pose)
        errors, variances = [], []
        for k in range(8000):
            (m,) = suite.sample(k * 0.1, p, np.zeros(4))
            errors.append(m.value - p[:2])
            variances.append(m.variance)
        errors = np.array(errors)
        assert errors.std(axis=0) == pytest.approx([sigma, sigma], rel=0.03)
        assert abs(errors.mean()) < 4 * sigma / math.sqrt(errors.size)
        np.testing.assert_allclose(variances, sigma ** 2, rtol=1e-12)
    assert RangeGaussianNoise(0.05, 0.005, (0.0, 0.0, 0.0)).sigma_at(np.array([30.0, 0.0, 40.0, 0.0])) == \
        pytest.approx(0.30)


def test_dropouts_lose_that_share_of_samples():
    suite = _suite({"noise": "gaussian", "sigma": 0.1, "dropout": 0.3},
                   {"noise": "gaussian", "sigma": 0.01, "dropout": 0.1})
    counts = {"position": 0, "velocity": 0}
    for k in range(10_000):
        for m in suite.sample(k * 0.1, np.zeros(4), np.zeros(4)):
            counts[m.kind] += 1
    assert counts["position"] / 10_000 == pytest.approx(0.7, abs=0.015)
    assert counts["velocity"] / 10_000 == pytest.approx(0.9, abs=0.01)
    assert suite.sensors["position"].dropped + counts["position"] == 10_000
    exact = _suite({"noise": "gaussian", "sigma": 0.1, "dropout": 0.3}, noise=False)
    assert sum(len(exact.sample(k * 0.1, np.zeros(4), np.zeros(4))) for k in range(1000)) == 1000


def test_sensor_model_errors_name_the_key():
    with pytest.raises(ConfigError, match="sensors.toml: position.dropout: must be < 1.0"):
        _suite({"noise": "none", "dropout": 1.0})
    with pytest.raises(ConfigError, match="sensors.toml: position.beacon: must be a list of 3"):
        _suite({"noise": "gaussian_range", "sigma": 0.05, "sigma_per_m": 0.01, "beacon": [0, 0]})
    with pytest.raises(ConfigError, match="velocity.noise: gaussian_range is for the acoustic position fix"):
        _suite({"noise": "none"}, {"noise": "gaussian_range", "sigma": 0.05, "sigma_per_m": 0.01,
                                   "beacon": [0, 0, 0]})


def test_the_paper_sensors_are_unchanged_by_default():
    """The shipped sensors.toml: uniform +-0.1 m fixes, no dropouts."""
    config = SimConfig.load()
    suite = config.build_sensors()
    assert all(s.dropout == 0.0 for s in suite.sensors.values())
    assert suite.sensors["position"].noise.name == "uniform"
