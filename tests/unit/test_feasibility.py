"""The thrust the helix's steady motion needs from the true vehicle (studies/feasibility.py)."""
import math

import numpy as np
import pytest

from autopilot.reference import Helix
from sim_vehicle.configuration import SimConfig
from studies.feasibility import current_ned, helix_thrust_need, steady_force, thrust_need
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
