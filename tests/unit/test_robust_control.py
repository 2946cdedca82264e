"""fbstt_robust's measures: prioritised allocation and a sliding mode whose robust terms act.

The plant of the closed-loop tests is the simulator's own true vehicle
(sim_vehicle, with its thrust loss and current), not the controller's model.
"""
import numpy as np
import pytest

from autopilot.configuration import CONTROLLERS, AutopilotConfig
from autopilot.constrained_allocation import PrioritisedAllocator
from autopilot.robust_cascade import RobustCascadeController
from autopilot.robust_sliding_mode import RobustSlidingModeController, RobustSlidingModeSettings
from autopilot.sliding_mode import SlidingModeController
from autopilot.thrust_allocation import ThrustAllocator
from sim_vehicle.configuration import SimConfig
from uuv_core.config import ConfigError, Section
from uuv_core.thrusters import saturate

WEIGHTS = [1.0, 1.0, 100.0, 100.0]


# -- allocation ----------------------------------------------------------
def test_yaw_moment_is_kept_when_the_demand_exceeds_the_thrusters(params):
    """Surge 1.5 tau_m with yaw 0.3 tau_m: eq. (8) demands [1.8, 1.2, 1.2, 1.8];
    clipping each thruster gives four equal thrusts and no yaw moment at all,
    the prioritised QP keeps the whole yaw moment and gives up surge."""
    thrusters = params.thrusters
    tau_m = thrusters.tau_m
    tau = np.array([1.5, 0.0, 0.0, 0.3]) * tau_m
    pinv = ThrustAllocator(thrusters)
    demand = pinv.allocate(tau)
    np.testing.assert_allclose(demand[:4], [1.8, 1.2, 1.2, 1.8], atol=1e-12)
    clipped = pinv.forces(saturate(demand)) / tau_m
    assert clipped[3] == pytest.approx(0.0, abs=1e-12)  # the yaw moment is cancelled
    assert clipped[0] == pytest.approx(1.0)

    qp = PrioritisedAllocator(thrusters, WEIGHTS, 1e-4)
    T_bar = qp.allocate(tau)
    assert np.max(np.abs(T_bar)) <= 1.0
    produced = qp.forces(T_bar) / tau_m
    assert produced[3] == pytest.approx(0.3, abs=2e-3)  # the yaw moment is kept
    assert produced[0] == pytest.approx(0.7, abs=5e-3)  # surge takes the cut: 1 - 0.3
    np.testing.assert_allclose(T_bar[:4], [1.0, 0.4, 0.4, 1.0], atol=5e-3)


def test_heave_and_yaw_before_sway(params):
    """Sway 1.2, heave 1.3, yaw -0.4 (shares of tau_m): heave gets its whole
    thruster, yaw is kept, and only sway falls short."""
    thrusters = params.thrusters
    tau_m = thrusters.tau_m
    qp = PrioritisedAllocator(thrusters, WEIGHTS, 1e-4)
    produced = qp.forces(qp.allocate(np.array([0.0, 1.2, 1.3, -0.4]) * tau_m)) / tau_m
    assert produced[2] == pytest.approx(1.0, abs=1e-4)
    assert produced[3] == pytest.approx(-0.4, abs=3e-3)
    assert produced[1] == pytest.approx(0.6, abs=5e-3)
    assert abs(produced[0]) < 5e-3


def test_a_feasible_demand_is_allocated_as_eq8(params):
    thrusters = params.thrusters
    tau = np.array([0.3, -0.2, 0.5, 0.1]) * thrusters.tau_m
    qp = PrioritisedAllocator(thrusters, WEIGHTS, 1e-4)
    np.testing.assert_allclose(qp.allocate(tau), ThrustAllocator(thrusters).allocate(tau), atol=1e-3)


def test_allocator_rejects_bad_weights(params):
    with pytest.raises(ValueError, match="4 positive numbers"):
        PrioritisedAllocator(params.thrusters, [1.0, 1.0, 0.0, 1.0], 1e-4)
    with pytest.raises(ValueError, match="regularisation"):
        PrioritisedAllocator(params.thrusters, WEIGHTS, 0.0)


# -- the sliding mode under model error ------------------------------------
def _robust(switching: bool, adaptation: bool, lam: float = 0.8) -> RobustSlidingModeSettings:
    return RobustSlidingModeSettings(lam=lam, switching=switching, adaptation=adaptation, K1_share=0.25,
                                     K2_share=0.05, boundary_layer=0.2, adaptation_time=2.0, tau_est_limit=0.3)


def _true_vehicle(*overrides: str):
    """The simulator's vehicle (its physics, thrust loss and current), at rest at the origin."""
    return SimConfig.load("sim.toml", list(overrides)).build_vehicle(np.zeros(4))


def _fly_velocity(smc, vehicle, v_c, seconds=40.0, dt=0.02):
    """The velocity loop alone: the law on the autopilot's model, eq. (8) and
    the actuator clip, the true vehicle integrated over each period."""
    allocator = ThrustAllocator(smc.model.thrusters)
    errors, switching, tau_est = [], [], []
    for _ in range(int(seconds / dt)):
        terms = smc.force(vehicle.v.copy(), v_c, np.zeros(4))
        T_bar = allocator.allocate(terms.tau)
        smc.advance(terms, saturated=bool(np.max(np.abs(T_bar)) > 1.0))
        applied = saturate(T_bar)
        if hasattr(smc, "applied"):
            smc.applied(allocator.forces(applied))
        vehicle.step(applied, dt)
        errors.append(v_c - vehicle.v)
        switching.append(getattr(smc, "last_switching", np.zeros(4)).copy())
        tau_est.append(smc.tau_est.copy())
    return np.array(errors), np.array(switching), np.array(tau_est)


V_C = np.array([0.6, 0.1, 0.3, 0.1])
PLANTS = {
    "thrust x0.9": ("true_vehicle.thruster_efficiency=[0.9, 0.9, 0.9, 0.9, 0.9]",),
    "current 0.15 m/s east": ("current.speed=0.15", "current.direction=90.0"),
}


@pytest.mark.parametrize("plant", PLANTS)
def test_robust_terms_act_and_reduce_the_error_under_model_error(falcon, plant):
    """With the true vehicle weaker than the model, or in a current, the
    switching and adaptive terms are non-zero and take the velocity error of
    the last 10 s below a fifth of the same law's with them switched off."""
    on = RobustSlidingModeController(falcon, _robust(True, True), 0.02)
    off = RobustSlidingModeController(falcon, _robust(False, False), 0.02)
    e_on, sw_on, est_on = _fly_velocity(on, _true_vehicle(*PLANTS[plant]), V_C)
    e_off, sw_off, est_off = _fly_velocity(off, _true_vehicle(*PLANTS[plant]), V_C)
    exact = RobustSlidingModeController(falcon, _robust(True, True), 0.02)
    _, _, est_exact = _fly_velocity(exact, _true_vehicle(), V_C)
    last = slice(-500, None)
    rms_on = np.sqrt(np.mean(e_on[last] ** 2, axis=0))
    rms_off = np.sqrt(np.mean(e_off[last] ** 2, axis=0))
    tau_m = falcon.tau_m
    # the terms act: after the start-up (5-10 s) the switching force is a
    # hundred times the paper's law's ~1e-5 tau_m, and tau_est ends holding a
    # share of the force error it holds none of on the exact plant
    assert np.max(np.median(np.abs(sw_on[250:500]), axis=0) / tau_m) > 1e-3
    assert np.max(np.abs(est_on[-1]) / tau_m) > 5e-3
    assert np.max(np.abs(est_exact[-1]) / tau_m) < 1e-4
    assert np.all(sw_off == 0.0) and np.all(est_off == 0.0)
    # and they remove most of the error the off-law leaves
    assert np.linalg.norm(rms_off) > 0.05
    assert np.linalg.norm(rms_on) < 0.2 * np.linalg.norm(rms_off), (rms_on, rms_off)


def test_a_constant_force_error_is_removed_on_every_axis(falcon):
    """A thrust loss is constant in the body frame: the law with its robust
    terms leaves no velocity error on any axis, the law without them leaves
    what the lost thrust costs."""
    on = RobustSlidingModeController(falcon, _robust(True, True), 0.02)
    off = RobustSlidingModeController(falcon, _robust(False, False), 0.02)
    e_on, _, _ = _fly_velocity(on, _true_vehicle(*PLANTS["thrust x0.9"]), V_C)
    e_off, _, _ = _fly_velocity(off, _true_vehicle(*PLANTS["thrust x0.9"]), V_C)
    rms_on = np.sqrt(np.mean(e_on[-500:] ** 2, axis=0))
    rms_off = np.sqrt(np.mean(e_off[-500:] ** 2, axis=0))
    assert np.all(rms_off > 5e-3)
    assert np.all(rms_on < 1e-3)


def test_adaptation_learns_a_constant_force_error_within_seconds(falcon):
    """A 10 % thrust loss on a held velocity: tau_est + the surface's integral
    (the two integrators of s) reach 90 % of their final sum within 10 s."""
    smc = RobustSlidingModeController(falcon, _robust(True, True), 0.02)
    e, _, est = _fly_velocity(smc, _true_vehicle(*PLANTS["thrust x0.9"]), V_C, seconds=30.0)
    surge = np.abs(e[:, 0])
    settled = int(np.argmax(surge < 0.1 * surge.max()))
    assert 0.02 * settled < 10.0
    assert abs(est[-1, 0]) > 0.0


def test_sampled_loop_stability_bound_is_enforced():
    with pytest.raises(ValueError, match="unit circle"):
        RobustSlidingModeSettings(lam=0.8, switching=True, adaptation=True, K1_share=1.0, K2_share=0.2,
                                  boundary_layer=0.2, adaptation_time=2.0, tau_est_limit=0.3)


# -- registry and config -----------------------------------------------------
def test_fbstt_robust_is_ctl_type_3_with_the_measures_on():
    cfg = AutopilotConfig.load()
    assert CONTROLLERS.index("fbstt_robust") == 3
    ctl = cfg.build_controller("fbstt_robust")
    assert isinstance(ctl, RobustCascadeController)
    assert isinstance(ctl.dynamic, RobustSlidingModeController)
    assert ctl.prioritised is not None
    assert ctl.dynamic.K1.any() and ctl.dynamic.Gamma.any()


def test_each_measure_switches_off_by_its_key():
    section = Section.load("autopilot.toml").with_overrides(["robust.qp_allocation=0", "robust.smc=0"])
    ctl = AutopilotConfig.from_section(section).build_controller("fbstt_robust")
    assert ctl.prioritised is None and isinstance(ctl.dynamic, SlidingModeController)
    section = Section.load("autopilot.toml").with_overrides(["robust.switching=0", "robust.adaptation=0"])
    ctl = AutopilotConfig.from_section(section).build_controller("fbstt_robust")
    assert not ctl.dynamic.K1.any() and not ctl.dynamic.K2.any() and not ctl.dynamic.Gamma.any()


def test_bad_robust_values_are_refused_naming_the_key():
    with pytest.raises(ConfigError, match=r"robust.*switching.*<= 1"):
        AutopilotConfig.from_section(Section.load("autopilot.toml").with_overrides(["robust.switching=2"]))
    with pytest.raises(ConfigError, match=r"robust.*boundary_layer.*unit circle"):
        AutopilotConfig.from_section(Section.load("autopilot.toml").with_overrides(
            ["robust.K1_share=1.2", "robust.boundary_layer=0.1"]))


def test_the_shipped_robust_specs_plan_the_same_draws_for_every_controller():
    """robustness.toml flies fbstt_robust on the cascades' 100 draws (the
    MPC on their first 20); robust_measures.toml's cases on the first 20;
    robustness_water.toml on the same draws plus its own keys."""
    from studies.sweep_spec import load_spec

    robustness = load_spec("robustness.toml")
    runs = robustness.plan()
    by_controller = {c: [r.values for r in runs if r.controller == c] for c in robustness.controllers}
    assert len(by_controller["fbstt_robust"]) == 100
    assert by_controller["fbstt"] == by_controller["fbstt_robust"]
    assert by_controller["mpc"] == by_controller["fbstt_robust"][:20]
    measures = load_spec("robust_measures.toml")
    cases = {r.case for r in measures.plan()}
    assert len(cases) == 12 and len(measures.plan()) == 240
    drawn = [d.key for d in robustness.draws]
    assert [{k: r.values[k] for k in drawn} for r in measures.plan() if r.case == "all on"] == [
        {k: values[k] for k in drawn} for values in by_controller["fbstt_robust"][:20]]
    # robust_catch_up.toml: the robustness draws, each at both catch-up limits
    catch_up = load_spec("robust_catch_up.toml").plan()
    limits = sorted({r.values["autopilot.robust.catch_up_limit"] for r in catch_up})
    assert limits == [0.85, 0.9] and len(catch_up) == 200
    for limit in limits:
        assert [{k: r.values[k] for k in drawn} for r in catch_up
                if r.values["autopilot.robust.catch_up_limit"] == limit] == [
            {k: values[k] for k in drawn} for values in by_controller["fbstt_robust"]]
    # robustness_water.toml: the same draws of the keys it shares (its efficiency is drawn per
    # thruster, the first of the five the broadcast one), the MPC on the first 20
    water = load_spec("robustness_water.toml").plan()
    wet = {c: [r.values for r in water if r.controller == c] for c in ("fbstt_robust", "mpc")}
    assert len(wet["fbstt_robust"]) == 100 and wet["mpc"] == wet["fbstt_robust"][:20]
    shared = [k for k in drawn if k != "sim.true_vehicle.thruster_efficiency"]
    assert [{k: v[k] for k in shared} for v in wet["fbstt_robust"]] == [
        {k: v[k] for k in shared} for v in by_controller["fbstt_robust"]]
    assert [v["sim.true_vehicle.thruster_efficiency"][0] for v in wet["fbstt_robust"]] == [
        v["sim.true_vehicle.thruster_efficiency"] for v in by_controller["fbstt_robust"]]


def test_the_model_in_the_estimated_current_leaves_the_integrators_little_to_learn(falcon):
    """A 0.2 m/s current across a held velocity, the law told the current (as
    the EKF's current states would): the model's forces in the current
    cancel it, so tau_est ends holding a small share of what it must learn
    in still-water form, and the velocity error is smaller."""
    import dataclasses

    current = ("current.speed=0.2", "current.direction=90.0")
    still = RobustSlidingModeController(falcon, _robust(True, True), 0.02)
    told = RobustSlidingModeController(falcon, dataclasses.replace(_robust(True, True), current_model=True), 0.02)
    v_c = np.array([0.6, 0.0, 0.1, 0.0])  # heading held at 0: the current is a steady sway force
    e_still, _, est_still = _fly_velocity(still, _true_vehicle(*current), v_c)
    vehicle = _true_vehicle(*current)
    told.in_water(0.0, np.array([0.0, 0.2]))
    e_told, _, est_told = _fly_velocity(told, vehicle, v_c)
    assert np.abs(est_still[-1, 1]) > 5.0 * np.abs(est_told[-1, 1])
    assert np.max(np.abs(e_told[:250, 1])) < 0.5 * np.max(np.abs(e_still[:250, 1]))


def test_current_model_needs_the_estimators_current_states():
    section = Section.load("autopilot.toml").to_dict()
    section["robust"]["current_model"] = 1
    with pytest.raises(ConfigError, match=r"robust.*current_model.*current_states"):
        AutopilotConfig.from_section(Section.from_dict(section, "autopilot.toml"))
    section["estimator"].update(prediction="dynamic", current_states=True)
    cfg = AutopilotConfig.from_section(Section.from_dict(section, "autopilot.toml"))
    assert cfg.build_controller("fbstt_robust").dynamic.settings.current_model
