"""The control laws (eq. 11-24) against independent derivations."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from autopilot.fuzzy_velocity import FuzzyVelocity, RawError
from autopilot.kinematic_control import KinematicController
from autopilot.reference import Helix, Reference
from autopilot.sliding_mode import SlidingModeController, SlidingModeSettings
from autopilot.thrust_allocation import ThrustAllocator
from uuv_core.falcon import Falcon, FalconParameters, J
from uuv_core.gnc import ssa

V_M = np.array([0.1, 0.1, 0.05, 0.2])
errors = st.floats(-1e4, 1e4, allow_nan=False)
error_vectors = st.tuples(errors, errors, errors, st.floats(-math.pi, math.pi)).map(np.array)


# -- eq. (11)-(13) --------------------------------------------------------
def test_fuzzy_rule_boundaries():
    fuzzy = FuzzyVelocity(np.ones(4))  # v_m = 1: v_e is M_f
    # |mu| = |e| / (|e| + 1): 0.01 at e = 1/99, 0.99 at e = 99
    e_dead = 1 / 99
    assert fuzzy(np.array([e_dead * 0.999] * 4))[0] == 0.0
    assert fuzzy(np.array([-e_dead * 0.999] * 4))[0] == 0.0
    just_in = e_dead * 1.001
    assert fuzzy(np.array([just_in] * 4))[0] == pytest.approx(just_in / (just_in + 1))
    assert fuzzy(np.array([98.9] * 4))[0] == pytest.approx(98.9 / 99.9)
    assert fuzzy(np.array([99.0] * 4))[0] == 1.0
    assert fuzzy(np.array([-150.0] * 4))[0] == -1.0
    assert fuzzy(np.zeros(4))[0] == 0.0


@given(error_vectors)
def test_fuzzy_output_is_bounded_and_has_the_error_sign(e):
    """|v_e| <= v_m and e * v_e >= 0 on every axis (eq. 16's argument)."""
    fuzzy = FuzzyVelocity(V_M)
    v_e, dv_e = (np.asarray(x) for x in fuzzy.shape(e))
    assert np.all(np.abs(v_e) <= V_M + 1e-15)
    assert np.all(e * v_e >= 0.0)
    assert np.all(dv_e >= 0.0)


@given(st.floats(0.02, 50.0), st.sampled_from([-1.0, 1.0]))
def test_fuzzy_derivative_matches_finite_difference(magnitude, sign):
    fuzzy = FuzzyVelocity(V_M)
    e = np.full(4, sign * magnitude)
    h = 1e-6
    numeric = (fuzzy(e + h) - fuzzy(e - h)) / (2 * h)
    np.testing.assert_allclose(fuzzy.shape(e)[1], numeric, rtol=1e-4, atol=1e-9)


@given(error_vectors)
def test_fuzzy_output_matches_a_vectorised_reading_of_eq11_13(e):
    """An independent, numpy-vectorised transcription of eq. (11)-(13)."""
    mu = e / (np.abs(e) + 1.0)
    expected = np.where(np.abs(mu) <= 0.01, 0.0, np.where(np.abs(mu) >= 0.99, np.sign(e), mu))
    np.testing.assert_allclose(FuzzyVelocity(V_M)(e), expected * V_M, rtol=1e-12, atol=1e-15)


def test_fuzzy_rejects_bad_parameters():
    with pytest.raises(ValueError):
        FuzzyVelocity(np.array([0.1, -0.1, 0.1, 0.1]))
    with pytest.raises(ValueError):
        FuzzyVelocity(np.array([0.1, np.nan, 0.1, 0.1]))
    with pytest.raises(ValueError):
        FuzzyVelocity(V_M, dead_zone=0.5, saturation=0.4)


# -- eq. (14)-(16) --------------------------------------------------------
poses = st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(0, 50), st.floats(-math.pi, math.pi)).map(np.array)
speeds = st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-1, 1), st.floats(-0.5, 0.5)).map(np.array)


@given(poses, poses, speeds, st.sampled_from(["fuzzy", "raw"]))
def test_lyapunov_derivative_of_eq16_with_perfect_velocity_tracking(p, p_d, v_d, shaping_name):
    """With v = v_c, Gamma_0_dot = e . (p_d_dot - J(psi) v_c) equals
    -k e_x v_ex - k e_y v_ey - k_z e_z v_ez - k_psi e_psi v_epsi <= 0."""
    shaping = FuzzyVelocity(V_M) if shaping_name == "fuzzy" else RawError()
    law = KinematicController(2.5, 1.0, 1.0, shaping)
    p_dot_d = J(p_d[3]) @ v_d
    ref = Reference(0.0, p_d, p_dot_d, v_d, np.zeros(4))
    v_c, _, e = law.command(p, np.zeros(4), ref)
    gamma_dot = e @ (p_dot_d - J(p[3]) @ v_c)
    v_e = shaping(e)
    expected = -(2.5 * e[0] * v_e[0] + 2.5 * e[1] * v_e[1] + e[2] * v_e[2] + e[3] * v_e[3])
    assert gamma_dot == pytest.approx(expected, abs=1e-6 * (1 + abs(expected)))
    assert gamma_dot <= 1e-6 * (1 + abs(expected))


def test_printed_row2_sign_breaks_the_proof():
    """Eq. (14) as printed ("- v_d cos") does not cancel the feed-forward."""
    law = KinematicController(2.5, 1.0, 1.0, RawError())
    p = np.array([0.0, 0.0, 0.0, 0.0])
    v_d = np.array([0.0, 1.0, 0.0, 0.0])  # pure sway reference
    ref = Reference(0.0, p.copy(), J(0.0) @ v_d, v_d, np.zeros(4))
    v_c, _, _ = law.command(p, np.zeros(4), ref)
    assert v_c[1] == pytest.approx(+1.0)  # "+ v_d cos(e_psi)": moves with the reference


def test_kinematic_derivative_matches_finite_difference():
    """v_c_dot (analytic) against a central difference along a trajectory."""
    law = KinematicController(2.5, 1.0, 1.0, FuzzyVelocity(V_M))
    helix = Helix()
    p0 = np.array([1.0, -4.0, 0.5, 0.3])
    v = np.array([0.8, 0.2, 0.4, 0.05])

    def state(t):
        return p0 + t * (J(p0[3]) @ v)  # first order: p_dot = J v at t = 0

    t, h = 7.0, 1e-6
    _, v_c_dot, _ = law.command(state(0.0), v, _shift(helix.sample(t), 0.0))
    plus, _, _ = law.command(state(h), v, _shift(helix.sample(t + h), h))
    minus, _, _ = law.command(state(-h), v, _shift(helix.sample(t - h), -h))
    np.testing.assert_allclose(v_c_dot, (plus - minus) / (2 * h), rtol=1e-4, atol=1e-6)


def _shift(ref, t):
    return Reference(t, ref.p, ref.p_dot, ref.v, ref.v_dot)


# -- eq. (17)-(24) --------------------------------------------------------
SMC = SlidingModeSettings(lam=0.8, K1=50.0, K2=50.0, r=0.5, Gamma=1.0, tau_est_limit=0.2)


@given(st.floats(-1e5, 1e5, allow_nan=False), st.floats(0.1, 0.95))
@settings(max_examples=200)
def test_switching_equation_root(b, r):
    smc = SlidingModeController(Falcon(FalconParameters.load()), SlidingModeSettings(0.3, 50.0, 50.0, r, 1.0, 0.2), 0.02)
    s = np.array([smc._switching_root(alpha, b) for alpha in smc._alpha])
    residual = smc._alpha * s + 50.0 * np.abs(s) ** r * np.sign(s) - b
    assert np.all(np.abs(residual) <= 1e-9 * (1 + abs(b)))


def test_force_satisfies_the_papers_law(falcon):
    """The implicit solution is eq. (24) with e_v_dot the model's response:
    tau == M(v_c_dot - e_v_dot/2 + lambda/2 e_v) + Cv + Dv + g + tau_est + K1 s + K2|s|^r sign s."""
    smc = SlidingModeController(falcon, SMC, 0.02)
    smc.int_e_v = np.array([0.3, -0.2, 0.1, 0.05])
    smc.tau_est = np.array([5.0, -3.0, 1.0, 0.5])
    v = np.array([0.7, -0.2, 0.3, 0.05])
    v_c = np.array([1.1, 0.2, 0.5, 0.1])
    v_c_dot = np.array([0.05, -0.02, 0.0, 0.01])
    terms = smc.force(v, v_c, v_c_dot)
    a = falcon.acceleration(v, terms.tau)
    e_v_dot = v_c_dot - a
    np.testing.assert_allclose(terms.e_v_dot, e_v_dot, atol=1e-9)
    lam = SMC.lam
    s = e_v_dot + 2 * lam * terms.e_v + lam ** 2 * smc.int_e_v
    np.testing.assert_allclose(terms.s, s, atol=1e-9)
    tau = (falcon.m * (v_c_dot - lam * e_v_dot / (2 * lam) + lam / 2 * terms.e_v)
           + falcon.coriolis_force(v) + falcon.damping_force(v) + falcon.g
           + smc.tau_est + 50.0 * s + 50.0 * np.abs(s) ** 0.5 * np.sign(s))
    np.testing.assert_allclose(terms.tau, tau, rtol=1e-9, atol=1e-7)


def _velocity_loop(plant: Falcon, controller_model: Falcon, v_c, seconds=30.0, dt=0.02):
    smc = SlidingModeController(controller_model, SMC, dt)
    p, v = np.zeros(4), np.zeros(4)
    history = []
    for _ in range(int(seconds / dt)):
        terms = smc.force(v, v_c, np.zeros(4))
        smc.advance(terms, saturated=False)
        for _ in range(2):
            p, v = plant.rk4_step(p, v, terms.tau, dt / 2)
        history.append(np.abs(v_c - v))
    return np.array(history)


def test_velocity_tracking_with_exact_model(falcon):
    v_c = np.array([1.0, 0.3, 0.5, 0.1])
    err = _velocity_loop(falcon, falcon, v_c, seconds=60.0)
    # the sliding surface's double pole at -lambda: e_v ~ t exp(-lambda t)
    assert np.all(err[-1] < 1e-4)


def test_velocity_tracking_under_model_error(falcon, params):
    """The switching and adaptive terms absorb a 30 % damping and 20 % inertia error."""
    wrong = Falcon(params.scaled(inertia=1.2, damping=0.7, buoyancy=0.0))
    v_c = np.array([1.0, 0.3, 0.5, 0.1])
    err = _velocity_loop(falcon, wrong, v_c, seconds=60.0)
    assert np.all(err[-1] < 1e-2)
    # and the error decays: the last 10 s are far below the first second
    assert np.all(err[-500:].max(axis=0) < 0.2 * err[:50].max(axis=0))


def test_anti_windup_freezes_growth_only(falcon):
    smc = SlidingModeController(falcon, SMC, 0.02)
    smc.force(np.zeros(4), np.zeros(4), np.zeros(4))  # engage
    smc.int_e_v = np.array([1.0, -1.0, 0.0, 0.0])
    smc.tau_est = np.array([1.0, 0.0, 0.0, 0.0])
    terms = smc.force(np.zeros(4), np.array([1.0, 1.0, 1.0, 0.0]), np.zeros(4))
    smc.advance(terms, saturated=True)
    assert smc.int_e_v[0] == 1.0  # would grow: frozen
    assert smc.int_e_v[1] > -1.0  # unwinds
    assert smc.int_e_v[2] == pytest.approx(terms.e_v[2] * 0.02)  # zero integral may grow


def test_engagement_starts_on_the_sliding_surface(falcon):
    """Integral sliding mode: the first step after reset has s = 0, and the
    velocity error then decays as exp(-lambda t) without overshoot."""
    smc = SlidingModeController(falcon, SMC, 0.02)
    v_c = np.array([1.0, 0.3, 0.5, 0.1])
    terms = smc.force(np.zeros(4), v_c, np.zeros(4))
    np.testing.assert_allclose(terms.s, 0.0, atol=1e-12)
    np.testing.assert_allclose(smc.int_e_v, -v_c / SMC.lam)
    err = _velocity_loop(falcon, falcon, v_c, seconds=10.0)
    t = 0.02 * np.arange(1, len(err) + 1)
    expected = np.abs(v_c)[None, :] * np.exp(-SMC.lam * t)[:, None]
    np.testing.assert_allclose(err, expected, rtol=0.05, atol=2e-3)
    smc.reset()
    assert smc.force(np.zeros(4), v_c, np.zeros(4)).s == pytest.approx(np.zeros(4))


def test_allocation_inverts_the_thruster_map(params):
    alloc = ThrustAllocator(params.thrusters)
    tau = np.array([120.0, -40.0, 30.0, 12.0])
    np.testing.assert_allclose(alloc.forces(alloc.allocate(tau)), tau, atol=1e-9)
    # paper eq. (8) with eq. (7)'s B_bar: T_bar_1 = tau_bar_x + tau_bar_y + tau_bar_psi
    tau_bar = tau / params.thrusters.tau_m
    assert alloc.allocate(tau)[0] == pytest.approx(tau_bar[0] + tau_bar[1] + tau_bar[3])


def test_heading_error_is_wrapped():
    e = KinematicController.pose_error(np.array([0, 0, 0, 3.1]), np.array([0, 0, 0, -3.1 + 4 * math.pi]))
    assert e[3] == pytest.approx(ssa(-6.2))
    assert abs(e[3]) < math.pi
