"""The thrust the helix's steady motion needs from the true vehicle (studies/feasibility.py)."""
import math

import numpy as np
import pytest

from autopilot.reference import Helix
from sim_vehicle.configuration import SimConfig
from studies.feasibility import (SPEED_STEP, current_ned, helix_thrust_need, reachable_currents, reachable_speeds,
                                 steady_force, thrust_need)
from uuv_core.falcon import Falcon

HELIX = Helix(radius=10.0, omega=0.1, climb_rate=0.5, duration=100.0, start=(0.0, 0.0, 0.0, 0.0))
V = np.array([1.0, 0.0, 0.5, 0.1])


def test_still_water_need_is_the_steady_force_through_eq8(falcon):
    """In still water tau is the model's C(v)v + D(v)v + g for the constant
    body velocity at every heading, and the need is eq. (8) of it; on the
    Falcon the vertical thruster binds, on the climb's damping and buoyancy alone."""
    tau = steady_force(falcon, V, 1.3, np.zeros(3))
    np.testing.assert_allclose(tau, falcon.nonlinear_forces(V), atol=1e-9)
    T_bar = falcon.thrusters.B_bar_pinv @ (tau / falcon.thrusters.tau_m)
    need = thrust_need(falcon, np.ones(5), V, np.zeros(3))
    assert need == pytest.approx(float(np.max(np.abs(T_bar))))
    heave = falcon.nonlinear_forces(V)[2]
    assert need == pytest.approx(abs(heave) / falcon.thrusters.T_m[4], rel=1e-9)


def test_weaker_thrusters_need_more_in_proportion(falcon):
    base = thrust_need(falcon, np.ones(5), V, np.zeros(3))
    assert thrust_need(falcon, np.full(5, 0.8), V, np.zeros(3)) == pytest.approx(base / 0.8)


def test_a_current_loads_the_horizontal_thrusters_depending_on_heading(falcon):
    """0.2 m/s north: against the current (heading south) the surge force is
    larger than with it (north); the vertical thruster's need is unchanged."""
    allocation = np.linalg.pinv(falcon.thrusters.B * falcon.thrusters.T_m)
    into = allocation @ steady_force(falcon, V, math.pi, current_ned(0.2, 0.0))
    along = allocation @ steady_force(falcon, V, 0.0, current_ned(0.2, 0.0))
    still = allocation @ steady_force(falcon, V, 0.0, np.zeros(3))
    assert np.max(np.abs(into[:4])) > np.max(np.abs(still[:4])) > np.max(np.abs(along[:4]))
    assert into[4] == pytest.approx(still[4]) == pytest.approx(along[4])


def test_the_sims_true_vehicle_and_current_are_read():
    nominal = helix_thrust_need(SimConfig.load("sim.toml"), HELIX)
    weak = helix_thrust_need(SimConfig.load("sim.toml", ["true_vehicle.thruster_efficiency=[0.7, 0.7, 0.7, 0.7, 0.7]"]),
                             HELIX)
    assert nominal == pytest.approx(thrust_need(Falcon(SimConfig.load("sim.toml").params), np.ones(5), V, np.zeros(3)))
    assert weak == pytest.approx(nominal / 0.7)
    assert nominal < 0.95 < weak  # the helix is feasible on the rated thrusters, not at 70 %


# -- the true vehicle's water: buoyancy, added mass, per-thruster efficiency, the current's variation --

Z_W, Z_WW, T_M5 = 21.02, 311.8, 127.5  # configs/falcon.toml: heave damping, the vertical thruster's rating
B_W = 4.905  # N, configs/falcon.toml net_buoyancy
V_HELIX = [1.0, 0.0, 0.5, 0.1]  # HELIX's body velocity [R omega, 0, climb, omega]


def _brute_force_need(sim, speeds, headings=720):
    """max |T_bar_i| over a fine grid of current speeds and headings, by
    Falcon.acceleration_in_current (the float path with its Jacobian, not the
    one steady_force calls) and a least-squares allocation: tau = -M v_dot(tau = 0)."""
    model = Falcon(sim.params)
    layout = model.thrusters
    B_eta = layout.B * (sim.true_vehicle.thrusters.efficiency * layout.T_m)
    beta = sim.current.direction.mean if sim.current is not None else 0.0
    allocation = np.linalg.lstsq(B_eta, np.eye(4), rcond=None)[0]  # least-norm solution of B_eta T = tau
    need = 0.0
    for V in speeds:
        c = [V * math.cos(beta), V * math.sin(beta)]
        for psi in np.linspace(0.0, 2.0 * math.pi, headings, endpoint=False):
            a, _ = model.acceleration_in_current(float(psi), V_HELIX, c, [0.0] * 4)
            tau = -model.m * np.array(a)
            T_bar = allocation @ tau
            need = max(need, float(np.max(np.abs(T_bar))))
    return need


def test_net_buoyancy_is_a_constant_heave_force_on_the_vertical_thruster():
    """In still water the vertical thruster binds: T_bar_5 = (Z_w w + Z_ww w^2 + s (B - W)) / (eta_5 T_m5)
    with w = 0.5 m/s, by hand: 0.7323 at s = 1, 0.7707 at s = 2, 0.6553 at s = -1 (heavy)."""
    for scale, by_hand in ((1.0, 0.7322745), (2.0, 0.7707451), (-1.0, 0.6553333)):
        sim = SimConfig.load("sim.toml", [f"true_vehicle.net_buoyancy_scale={scale}"])
        need = helix_thrust_need(sim, HELIX)
        assert need == pytest.approx((Z_W * 0.5 + Z_WW * 0.25 + scale * B_W) / T_M5, rel=1e-12)
        assert need == pytest.approx(by_hand, abs=1e-6)


def test_each_thrusters_efficiency_counts_on_its_own():
    """The vertical thruster at 80 % alone: its need / 0.8 = 0.9153, the horizontal ones' untouched."""
    weak_vertical = SimConfig.load("sim.toml", ["true_vehicle.thruster_efficiency=[1.0, 1.0, 1.0, 1.0, 0.8]"])
    assert helix_thrust_need(weak_vertical, HELIX) == pytest.approx(0.7322745 / 0.8, abs=1e-6)
    weak_horizontal = SimConfig.load("sim.toml", ["true_vehicle.thruster_efficiency=[0.8, 0.8, 0.8, 0.8, 1.0]"])
    assert helix_thrust_need(weak_horizontal, HELIX) == pytest.approx(0.7322745, abs=1e-6)


def test_reachable_speeds_are_the_mean_or_the_bounds():
    constant = SimConfig.load("sim.toml", ["current.speed=0.1"]).current
    np.testing.assert_array_equal(reachable_speeds(constant.speed), [0.1])
    varying = SimConfig.load("sim.toml", ["current.speed=0.1", "current.speed_noise=0.01",
                                          "current.speed_max=0.305"]).current
    speeds = reachable_speeds(varying.speed)
    assert speeds[0] == 0.0 and speeds[-1] == 0.305 and len(speeds) == 32
    assert np.max(np.diff(speeds)) <= SPEED_STEP
    assert len(reachable_speeds(SimConfig.load("sim.toml", ["current.speed_noise=0.01",
                                                            "current.speed_max=0.3"]).current.speed)) == 31
    assert reachable_currents(SimConfig.load("sim.toml").current).tolist() == [[0.0, 0.0, 0.0]]


VARYING = ["current.speed=0.1", "current.speed_noise=0.01", "current.speed_mu=0.05", "current.speed_max=0.35"]


def test_the_currents_variation_counts_up_to_its_bounds():
    """A 0.1 m/s mean, varying within [0, 0.35] m/s: the need is the worst
    speed's, 0.8888 at 0.35 m/s (the horizontal thrusters bind), not the
    mean's 0.7323 (the vertical one); it agrees with a brute-force
    evaluation over 0.005 m/s and 0.5 deg steps (from below: the need samples 72 headings)."""
    mean_only = helix_thrust_need(SimConfig.load("sim.toml", VARYING[:1]), HELIX)
    sim = SimConfig.load("sim.toml", VARYING)
    varying = helix_thrust_need(sim, HELIX)
    assert mean_only == pytest.approx(0.7322745, abs=1e-6)
    assert varying == pytest.approx(0.888793, abs=1e-6)
    at_bound = thrust_need(Falcon(sim.params), np.ones(5), V, current_ned(0.35, 0.0))
    assert varying == at_bound
    brute = _brute_force_need(sim, np.linspace(0.0, 0.35, 71))
    assert varying <= brute + 1e-12 and varying == pytest.approx(brute, rel=1e-3)


def test_the_direction_range_is_covered_by_the_heading_sweep():
    """The need depends on the body-frame current only, and psi runs the whole
    circle: any mean direction gives the same need to the 5 deg heading
    sampling (within 0.05 %)."""
    needs = [helix_thrust_need(SimConfig.load("sim.toml", VARYING + [f"current.direction={d}"]), HELIX)
             for d in (0.0, 2.5, 37.0, 90.0, 200.0)]
    assert max(needs) == pytest.approx(min(needs), rel=5e-4)
    assert needs[0] == needs[3]  # 90 deg is a whole number of heading steps


def test_added_mass_moves_the_need_in_a_current_as_brute_force_does():
    """With the horizontal thrusters binding (a current reaching 0.35 m/s),
    M_A's Coriolis terms C_A(v_r) v_r and M_A v_c_dot change the need;
    brute force agrees at 0.7 and 1.3 times the file's added mass."""
    needs = {}
    for scale in (0.7, 1.3):
        sim = SimConfig.load("sim.toml", VARYING + [f"true_vehicle.added_mass_scale={scale}"])
        needs[scale] = helix_thrust_need(sim, HELIX)
        brute = _brute_force_need(sim, np.linspace(0.0, 0.35, 36), headings=360)
        assert needs[scale] <= brute + 1e-12 and needs[scale] == pytest.approx(brute, rel=1e-3)
    assert needs[1.3] - needs[0.7] > 0.01
