"""The ocean current: the relative-velocity equations of motion (Fossen 2011,
sec. 8.3) and the Gauss-Markov process (on the wire: tests/hil/test_sim_options.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim_vehicle.configuration import SimConfig
from sim_vehicle.current import CurrentSettings, GaussMarkov, OceanCurrent
from sim_vehicle.vehicle import SimulatedFalcon
from uuv_core.config import ConfigError, Section
from uuv_core.falcon import Falcon, J

EAST_02 = ["current.speed=0.2", "current.direction=90"]


def _ground_velocity(vehicle: SimulatedFalcon) -> np.ndarray:
    return (J(float(vehicle.p[3])) @ vehicle.v)[:3]


# -- equations of motion ------------------------------------------------------
def test_zero_current_is_the_still_water_model(falcon):
    """The relative-velocity form with v_c = 0 is eq. (2): a 20 s trajectory
    under changing thrust agrees to 1e-12."""
    rng = np.random.default_rng(3)
    p_a = p_b = np.array([0.0, -10.0, 2.0, 0.3])
    v_a = v_b = np.array([0.4, -0.2, 0.1, 0.05])
    for k in range(2000):
        if k % 50 == 0:
            tau = falcon.thrusters.forces(rng.uniform(-1.0, 1.0, 5))
        p_a, v_a = falcon.rk4_step(p_a, v_a, tau, 0.01)
        p_b, v_b = falcon.rk4_step_in_current(p_b, v_b, tau, 0.01, np.zeros(3))
    assert np.max(np.abs(p_a - p_b)) < 1e-12 and np.max(np.abs(v_a - v_b)) < 1e-12
    assert np.linalg.norm(p_a[:2] - [0.0, -10.0]) > 1.0  # it did move


def test_vehicle_at_rest_in_a_current_feels_the_drag_of_the_water(falcon, params):
    """At rest (v = 0, r = 0) in a current across the bow, v_r = -v_c: the
    sway acceleration is D(v_c) v_c / (m + A_v), nothing else."""
    V = 0.3
    _, v_dot = falcon.derivatives_in_current(np.array([0.0, 0.0, 5.0, 0.0]), np.zeros(4), np.zeros(4),
                                             np.array([0.0, V, 0.0]))
    d_l, d_q = params.linear_damping[1], params.quadratic_damping[1]
    expected = (d_l + d_q * V) * V / (params.mass + params.added_mass[1])
    assert v_dot[1] == pytest.approx(expected, rel=1e-12)
    assert v_dot[0] == 0.0 and v_dot[3] == 0.0
    assert v_dot[2] == pytest.approx(-params.net_buoyancy / (params.mass + params.added_mass[2]), rel=1e-12)


def test_a_drifting_vehicle_ends_up_moving_with_the_water():
    """Fossen: a neutrally buoyant vehicle with its thrusters off reaches
    v_r = 0 in a constant irrotational current, whatever its heading (the
    Munk moment yaws it on the way and vanishes with v_r)."""
    config = SimConfig.load(overrides=EAST_02 + ["true_vehicle.net_buoyancy_scale=0"])
    vehicle = config.build_vehicle(np.array([0.0, 0.0, 5.0, 0.5]))
    np.testing.assert_allclose(vehicle.current_ned, [0.0, 0.2, 0.0], atol=1e-15)
    vehicle.step(np.zeros(5), 1.0)
    early = _ground_velocity(vehicle)
    assert 0.02 < early[1] < 0.15  # still catching up with the water after 1 s
    heading_1s = float(vehicle.p[3])
    for _ in range(119):
        vehicle.step(np.zeros(5), 1.0)
    np.testing.assert_allclose(_ground_velocity(vehicle), [0.0, 0.2, 0.0], atol=2e-3)
    assert np.max(np.abs(vehicle.v_relative)) < 2e-3
    assert vehicle.p[1] > 20.0  # carried east: 120 s x 0.2 m/s less the transient
    assert vehicle.p[2] == pytest.approx(5.0, abs=1e-9)  # neutral: stays at depth
    assert heading_1s != 0.5  # the Munk moment acted during the transient


def test_full_thrust_in_a_following_current_is_the_top_speed_through_the_water_plus_the_current(params):
    """Steady full surge thrust with a 0.2 m/s current from astern: the speed
    through the water is the still-water top speed, over the ground 0.2 m/s more."""
    config = SimConfig.load(overrides=["current.speed=0.2", "current.direction=0",
                                       "true_vehicle.net_buoyancy_scale=0"])
    vehicle = config.build_vehicle(np.array([0.0, 0.0, 5.0, 0.0]))
    for _ in range(20):
        vehicle.step(np.array([1.0, 1.0, 1.0, 1.0, 0.0]), 1.0)
    top = Falcon(params).top_speed(0)  # 1.542 m/s
    assert vehicle.v_relative[0] == pytest.approx(top, abs=1e-6)
    assert vehicle.v[0] == pytest.approx(top + 0.2, abs=1e-6)


def test_still_water_by_default_and_the_current_in_the_config():
    config = SimConfig.load()
    assert config.current is not None and not config.current.active
    vehicle = config.build_vehicle()
    assert vehicle.current is None and vehicle.ideal
    np.testing.assert_array_equal(vehicle.current_ned, np.zeros(3))
    east = SimConfig.load(overrides=EAST_02).build_vehicle()
    np.testing.assert_allclose(east.current_ned, [0.0, 0.2, 0.0], atol=1e-15)


@pytest.mark.parametrize("override, message", [
    ("current.speed=-0.1", "current.speed: must be >= speed_min = 0, got -0.1"),
    ("current.speed=3", "current.speed: must be <= speed_max = 2, got 3"),
    ("current.speed_noise=-1", "current.speed_noise: must be >= 0"),
    ("current.direction_mu=-1", "current.direction_mu: must be >= 0"),
    ("current.speed_min=-1", "current.speed_min: must be >= 0 (a speed)"),
])
def test_current_config_errors_name_the_key(override, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        SimConfig.load(overrides=[override])


# -- the Gauss-Markov process ---------------------------------------------------
def test_gauss_markov_autocorrelation_and_spread():
    """x_dot + mu x = w: autocorrelation exp(-mu tau), spread noise / sqrt(2 mu)."""
    mu, noise, h = 0.1, 0.02, 0.1
    process = GaussMarkov(mean=0.5, minimum=0.0, maximum=1.0, noise=noise, mu=mu)  # bounds ~11 sigma
    rng = np.random.default_rng(2024)
    x, samples = 0.0, np.empty(400_000)
    for k in range(samples.size):
        x = process.advance(x, h, rng)
        samples[k] = x
    samples -= samples.mean()
    assert samples.std() == pytest.approx(noise / math.sqrt(2 * mu), rel=0.05)  # 0.0447 m/s
    for lag_s in (2.0, 5.0, 10.0):
        lag = int(round(lag_s / h))
        rho = float(np.dot(samples[:-lag], samples[lag:]) / np.dot(samples, samples))
        assert rho == pytest.approx(math.exp(-mu * lag_s), abs=0.04)


def test_gauss_markov_stays_within_its_bounds():
    process = GaussMarkov(mean=0.2, minimum=0.1, maximum=0.3, noise=0.1, mu=0.05)  # spread 0.32 >> bounds
    rng = np.random.default_rng(1)
    x, values = 0.0, []
    for _ in range(20_000):
        x = process.advance(x, 0.01, rng)
        values.append(process.mean + x)
    assert min(values) >= 0.1 - 1e-12 and max(values) <= 0.3 + 1e-12
    assert min(values) < 0.1 + 1e-9 and max(values) > 0.3 - 1e-9  # the process reaches both bounds


def test_the_current_varies_in_speed_and_direction_and_is_reproducible():
    section = Section.load("sim.toml").with_overrides(
        ["current.speed=0.2", "current.speed_noise=0.01", "current.speed_mu=0.05", "current.direction=90",
         "current.direction_noise=2", "current.direction_mu=0.02"]).section("current")
    settings = CurrentSettings.from_config(section)

    def run():
        current = OceanCurrent(settings, np.random.default_rng(settings.seed))
        out = []
        for _ in range(6000):
            current.advance(0.01)
            out.append((current.speed, current.direction))
        return np.array(out)

    a, b = run(), run()
    np.testing.assert_array_equal(a, b)
    assert np.ptp(a[:, 0]) > 0.005 and np.ptp(np.degrees(a[:, 1])) > 0.5
    assert np.all(a[:, 0] >= 0.0)


def test_a_logged_current_draws_the_scene_arrow():
    """The ground station's 3-D scene takes the current from the relayed WIND_COV."""
    from gcs_tools.foxglove_scene import TOPIC_SCENE_CURRENT, SceneBuilder, vehicle_size, wind_cov_current
    from uuv_core.mavlink import mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink.MAVLink(None)

    def wire(msg):
        (rx,) = parser.parse_buffer(bytes(msg.pack(mav)))
        return rx

    wind = wire(mavlink.MAVLink_wind_cov_message(0, 0.0, 0.2, 0.0, math.nan, math.nan, -5.0, 0.0, 0.0))
    assert wind_cov_current(wind) == pytest.approx((0.0, 0.2))
    builder = SceneBuilder(size=vehicle_size())
    t0 = 1_700_000_000_000_000_000
    builder.update(wire(mavlink.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)), t0)
    out = builder.update(wire(mavlink.MAVLink_local_position_ned_message(0, 1.0, 2.0, 5.0, 0, 0, 0)), t0 + 1)
    assert not [t for t, _ in out if t == TOPIC_SCENE_CURRENT]  # no WIND_COV yet: still water, no arrow
    builder.update(wind, t0 + 2)
    out = builder.update(wire(mavlink.MAVLink_local_position_ned_message(0, 1.0, 2.0, 5.0, 0, 0, 0)), t0 + 3)
    assert [t for t, _ in out if t == TOPIC_SCENE_CURRENT] == [TOPIC_SCENE_CURRENT]
