"""The Falcon model (eq. 1-8) against independent derivations."""
import math

import numpy as np
from hypothesis import given, settings, strategies as st

from uuv_core.gnc import ssa
from uuv_core.falcon import Falcon, J

finite = st.floats(-3.0, 3.0, allow_nan=False)
vectors = st.tuples(finite, finite, finite, finite).map(np.array)


def test_B_bar_matches_paper_eq7_and_is_right_invertible(falcon):
    quarter = 0.25
    expected = np.array([[quarter, quarter, quarter, quarter, 0],
                         [quarter, -quarter, quarter, -quarter, 0],
                         [0, 0, 0, 0, 1],
                         [quarter, -quarter, -quarter, quarter, 0]])
    np.testing.assert_allclose(falcon.B_bar, expected, atol=1e-12)
    np.testing.assert_allclose(falcon.B_bar @ falcon.B_bar_pinv, np.eye(4), atol=1e-12)


def test_each_thruster_contribution_matches_its_geometry(params):
    """Independent derivation: force F_i = T d_i, moment = r_i x F_i (numpy.cross)."""
    layout = params.thrusters
    for i in range(5):
        T = np.zeros(5)
        T[i] = 100.0
        force = 100.0 * layout.directions[i]
        moment = np.cross(layout.positions[i], force)
        tau = layout.B @ T
        np.testing.assert_allclose(tau, [force[0], force[1], force[2], moment[2]], atol=1e-9)
    # Moment arm A = a/2 cos(alpha) + b/2 sin(alpha), the paper's definition
    assert math.isclose(abs(layout.B[3, 0]), layout.A, rel_tol=1e-12)


def test_eq6_tau_m_matches_paper_formula(params):
    layout = params.thrusters
    T_m = layout.T_m[0]
    ca, sa = math.cos(layout.alpha), math.sin(layout.alpha)
    np.testing.assert_allclose(layout.tau_m, [4 * T_m * ca, 4 * T_m * sa, layout.T_m[4], 4 * T_m * layout.A])


def test_paper_eq4_yaw_row_would_be_rank_deficient(params):
    """Eq. (4)'s yaw row (A, -A, A, -A) is a multiple of the sway row: rank 3."""
    B_eq4 = params.thrusters.B.copy()
    B_eq4[3, :4] = params.thrusters.A * np.array([1, -1, 1, -1])
    assert np.linalg.matrix_rank(B_eq4) == 3
    assert np.linalg.matrix_rank(params.thrusters.B) == 4


def test_manufacturer_thrust_figures(falcon):
    kgf = 9.80665
    np.testing.assert_allclose(falcon.tau_m[:3], [42 * kgf, 25 * kgf, 13 * kgf], rtol=0.01)


def coriolis_matrix(falcon: Falcon, v: np.ndarray) -> np.ndarray:
    """The textbook C(v) = C_RB + C_A of Fossen eq. 6.43/6.44 in 4 DOF, written
    here independently of the kernel (uuv_core/dynamics.py)."""
    m11, m22 = falcon.m[0], falcon.m[1]
    u, vv = v[0], v[1]
    return np.array([[0.0, 0.0, 0.0, -m22 * vv], [0.0, 0.0, 0.0, m11 * u], [0.0, 0.0, 0.0, 0.0],
                     [m22 * vv, -m11 * u, 0.0, 0.0]])


def damping_matrix(falcon: Falcon, v: np.ndarray) -> np.ndarray:
    """D(v) = D_l + D_q |v| (Fossen eq. 6.61, diagonal)."""
    return np.diag(falcon.d_l + falcon.d_q * np.abs(v))


@given(vectors)
def test_coriolis_is_skew_symmetric_and_does_no_work(v):
    falcon = Falcon.__new__(Falcon)
    Falcon.__init__(falcon, _PARAMS)
    C, D = coriolis_matrix(falcon, v), damping_matrix(falcon, v)
    np.testing.assert_allclose(C, -C.T, atol=1e-12)
    assert abs(v @ C @ v) < 1e-9
    np.testing.assert_allclose(falcon.coriolis_force(v), C @ v, atol=1e-9)
    np.testing.assert_allclose(falcon.damping_force(v), D @ v, atol=1e-9)
    # the kernel's eq. (2) against the textbook matrices
    np.testing.assert_allclose(falcon.nonlinear_forces(v), C @ v + D @ v + falcon.g, atol=1e-9)
    tau = np.array([10.0, -5.0, 3.0, 1.0])
    np.testing.assert_allclose(falcon.acceleration(v, tau),
                               np.linalg.solve(falcon.M, tau - C @ v - D @ v - falcon.g), atol=1e-9)


@given(st.floats(-math.pi, math.pi))
def test_J_is_a_rotation(psi):
    R = J(psi)
    np.testing.assert_allclose(R @ R.T, np.eye(4), atol=1e-12)
    assert math.isclose(np.linalg.det(R), 1.0, rel_tol=1e-12)


def _unforced_run(falcon, v0, p0, seconds=20.0, dt=0.01):
    p, v = p0.copy(), v0.copy()
    energies = []
    for _ in range(int(seconds / dt)):
        p, v = falcon.rk4_step(p, v, np.zeros(4), dt)
        energies.append((falcon.kinetic_energy(v), falcon.g[2] * p[2]))
    return np.array(energies)


@given(vectors)
@settings(max_examples=15, deadline=None)
def test_without_thrust_kinetic_energy_never_grows_when_neutrally_buoyant(v0):
    neutral = Falcon(_PARAMS.scaled(buoyancy=0.0))
    energy = _unforced_run(neutral, v0, np.zeros(4), seconds=2.0)[:, 0]
    assert np.all(np.diff(energy) <= 1e-12)


@given(vectors)
@settings(max_examples=15, deadline=None)
def test_without_thrust_total_energy_never_grows_with_buoyancy(v0):
    """With the restoring force, kinetic + potential energy (B - W) z never grows."""
    falcon = Falcon(_PARAMS)
    energies = _unforced_run(falcon, v0, np.array([0.0, 0.0, 50.0, 0.0]), seconds=2.0)
    total = energies[:, 0] + energies[:, 1]
    assert np.all(np.diff(total) <= 1e-9)


def test_positive_buoyancy_rises_to_terminal_speed(falcon):
    """Without thrust the vehicle floats up at the speed where drag balances B - W."""
    p, v = np.array([0.0, 0.0, 50.0, 0.0]), np.zeros(4)
    for _ in range(6000):
        p, v = falcon.rk4_step(p, v, np.zeros(4), 0.01)
    d_l, d_q, buoy = falcon.d_l[2], falcon.d_q[2], _PARAMS.net_buoyancy
    w_terminal = -(-d_l + math.sqrt(d_l ** 2 + 4 * d_q * buoy)) / (2 * d_q)
    assert math.isclose(v[2], w_terminal, rel_tol=1e-3)


def test_top_speed_full_thrust(falcon, params):
    """Full surge thrust settles at the configured 3-knot top speed."""
    p, v = np.zeros(4), np.zeros(4)
    T_bar = np.array([1.0, 1.0, 1.0, 1.0, 0.0])
    tau = params.thrusters.forces(T_bar)
    for _ in range(6000):
        p, v = falcon.rk4_step(p, v, tau, 0.01)
    assert math.isclose(v[0], 3 * 0.514444, rel_tol=0.01)
    assert math.isclose(v[0], falcon.top_speed(0), rel_tol=1e-6)


def test_rk4_converges_at_fourth_order(falcon):
    p0, v0 = np.array([0.0, 0.0, 0.0, 0.3]), np.array([1.0, 0.3, 0.2, 0.5])
    tau = np.array([100.0, -30.0, 20.0, 5.0])

    def integrate(dt):
        p, v = p0, v0
        for _ in range(int(round(2.0 / dt))):
            p, v = falcon.rk4_step(p, v, tau, dt)
        return np.concatenate([p, v])

    ref = integrate(0.0025)
    e1 = np.linalg.norm(integrate(0.04) - ref)
    e2 = np.linalg.norm(integrate(0.02) - ref)
    assert 12 < e1 / e2 < 20  # 2^4 = 16


def test_ssa():
    assert ssa(math.pi + 0.1) == pytest_approx(-math.pi + 0.1)
    assert ssa(-math.pi - 0.1) == pytest_approx(math.pi - 0.1)


def pytest_approx(x):
    import pytest
    return pytest.approx(x, abs=1e-12)


from uuv_core.falcon import FalconParameters  # noqa: E402

_PARAMS = FalconParameters.load()
