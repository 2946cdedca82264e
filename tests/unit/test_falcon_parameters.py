"""The estimated Falcon parameters, recomputed from their stated derivations."""
import math

import numpy as np
import pytest
from scipy.integrate import quad

from uuv_core.config import Section


@pytest.fixture(scope="module")
def cfg():
    return Section.load("falcon.toml")


def lamb_coefficients(a, b, c):
    delta = lambda l: math.sqrt((a * a + l) * (b * b + l) * (c * c + l))  # noqa: E731
    return tuple(a * b * c * quad(lambda l, s=s: 1.0 / ((s * s + l) * delta(l)), 0, math.inf)[0] for s in (a, b, c))


def test_added_mass_is_the_bounding_ellipsoid(cfg):
    v = cfg.section("vehicle")
    a, b, c = v.number("length") / 2, v.number("width") / 2, v.number("height") / 2
    rho = v.number("water_density")
    m_f = rho * 4 / 3 * math.pi * a * b * c
    alpha0, beta0, gamma0 = lamb_coefficients(a, b, c)
    assert math.isclose(alpha0 + beta0 + gamma0, 2.0, rel_tol=1e-9)
    added = cfg.section("added_mass")
    assert math.isclose(added.number("X_udot"), alpha0 / (2 - alpha0) * m_f, rel_tol=1e-3)
    assert math.isclose(added.number("Y_vdot"), beta0 / (2 - beta0) * m_f, rel_tol=1e-3)
    assert math.isclose(added.number("Z_wdot"), gamma0 / (2 - gamma0) * m_f, rel_tol=1e-3)
    n_rdot = m_f / 5 * (a * a - b * b) ** 2 * (beta0 - alpha0) / (2 * (a * a - b * b) + (a * a + b * b) * (alpha0 - beta0))
    assert math.isclose(added.number("N_rdot"), n_rdot, rel_tol=1e-3)


def test_yaw_inertia_is_the_uniform_box(cfg):
    v = cfg.section("vehicle")
    expected = v.number("mass") * (v.number("length") ** 2 + v.number("width") ** 2) / 12
    assert math.isclose(v.number("I_z"), expected, rel_tol=1e-3)


def test_damping_fit_gives_top_speed_with_full_thrust(falcon, cfg):
    """d_l U + d_q U^2 = tau_m at each axis' top speed, quadratic share 90 %."""
    v = cfg.section("vehicle")
    rho = v.number("water_density")
    L, W, H = v.number("length"), v.number("width"), v.number("height")
    U_surge = 3 * 1852 / 3600
    Cd = falcon.d_q[0] / (rho / 2 * W * H)
    assert 0.8 < Cd < 1.3  # a bluff open frame
    areas = [W * H, L * H, L * W]
    for axis in range(3):
        d_q = rho / 2 * Cd * areas[axis]
        assert math.isclose(falcon.d_q[axis], d_q, rel_tol=2e-3)
        U = math.sqrt(0.9 * falcon.tau_m[axis] / d_q) if axis else U_surge
        assert math.isclose(falcon.d_l[axis], 0.1 * falcon.tau_m[axis] / U, rel_tol=2e-3)
    strip = rho / 2 * Cd * (H * 2 * (L / 2) ** 4 / 4 + H * 2 * (W / 2) ** 4 / 4)
    assert math.isclose(falcon.d_q[3], strip, rel_tol=2e-3)
    U_r = math.sqrt(0.9 * falcon.tau_m[3] / strip)
    assert math.isclose(falcon.d_l[3], 0.1 * falcon.tau_m[3] / U_r, rel_tol=2e-3)
    np.testing.assert_allclose([falcon.top_speed(0)], [U_surge], rtol=2e-3)
