"""The reference governor: time scaling of the path (autopilot/reference_governor.py).

The governor's own tests drive it with a demand that is a known function of
the reference (the helix's speed); the closed-loop tests fly fbstt_robust on
the simulator's true vehicle, with the governor on and off.
"""
import numpy as np
import pytest

from autopilot.configuration import AutopilotConfig
from autopilot.reference import Helix
from autopilot.reference_governor import GovernorSettings, ReferenceGovernor, time_scaled
from gcs_tools.run_record import summarize
from sim_vehicle.configuration import SimConfig
from studies.closed_loop import HelixMission, fly_in_process
from uuv_core.config import Section

HELIX = Helix(radius=10.0, omega=0.1, climb_rate=0.5, duration=100.0, start=(0.0, 0.0, 0.0, 0.0))
DT = 0.02


def _governor(limit=0.9, rate=0.5, catch_up=1.2, candidates=5, catch_up_limit=0.9) -> ReferenceGovernor:
    return ReferenceGovernor(GovernorSettings(limit, rate, catch_up, candidates, catch_up_limit))


def test_time_scaling_is_the_chain_rule():
    """Eq. (2) against finite differences of p_d(tau(t)) and sigma(t) v_d(tau(t))."""
    tau0, sigma0, sigma_dot = 20.0, 0.7, 0.3
    h = 1e-5

    def tau(t):
        return tau0 + sigma0 * t + 0.5 * sigma_dot * t * t

    def sigma(t):
        return sigma0 + sigma_dot * t

    ref = time_scaled(HELIX.sample(tau0), tau0, sigma0, sigma_dot)
    p_dot = (HELIX.sample(tau(h)).p - HELIX.sample(tau(-h)).p) / (2 * h)
    v_dot = (sigma(h) * HELIX.sample(tau(h)).v - sigma(-h) * HELIX.sample(tau(-h)).v) / (2 * h)
    np.testing.assert_allclose(ref.p_dot, p_dot, atol=1e-6)
    np.testing.assert_allclose(ref.v, sigma0 * HELIX.sample(tau0).v)
    np.testing.assert_allclose(ref.v_dot, v_dot, atol=1e-6)
    assert ref.t == tau0


def _fly(governor, demand, seconds):
    """The governor on the helix with demand(t, ref); returns arrays t, tau, sigma, demand."""
    rows = []
    for k in range(int(round(seconds / DT)) + 1):
        t = k * DT
        ref = governor.reference(t, HELIX, lambda r: demand(t, r))
        rows.append((t, ref.t, governor.sigma, demand(t, ref)))
    return np.array(rows).T


def test_the_path_slows_to_keep_the_demand_within_the_limit():
    """A demand proportional to the path's speed (1.2 at full speed): the
    clock settles at the rate whose demand is the limit, never runs ahead,
    changes its rate by at most rate dt per step, and the path falls behind
    at 1 - sigma seconds per second."""
    governor = _governor(limit=0.9)
    t, tau, sigma, demand = _fly(governor, lambda t, r: 1.2 * float(np.linalg.norm(r.p_dot[:3])) / 1.118, 40.0)
    assert np.all(tau <= t + 1e-12)
    assert np.max(np.abs(np.diff(sigma))) <= 0.5 * DT + 1e-12
    assert np.max(demand) <= 0.9 + 1e-9
    # 0.9 / 1.2 = 0.75, from below, within the candidates' spacing 2 rate dt / 4
    assert 0.75 - 0.0051 <= sigma[-1] <= 0.75 + 1e-9
    assert governor.lag == pytest.approx(t[-1] - tau[-1])
    # from rest the clock ramps to 0.75 in 1.5 s (0.56 s of path), then runs at 0.75
    assert governor.lag == pytest.approx(40.0 - (0.5 * 1.5 * 0.75 + 0.75 * (40.0 - 1.5)), abs=0.3)


def test_the_path_catches_up_when_the_demand_leaves_margin_and_never_runs_ahead():
    """The demand is high for 10 s (the path falls behind), then low: the
    clock runs at up to catch_up until the path is on time again, brakes to
    1 on the way (never ahead of the mission clock), and stays at 1."""
    governor = _governor(catch_up=1.2)

    def demand(t, ref):
        return (2.0 if t < 10.0 else 0.5) * float(np.linalg.norm(ref.p_dot[:3])) / 1.118

    t, tau, sigma, _ = _fly(governor, demand, 60.0)
    late = t - tau
    assert late[int(10.0 / DT)] > 4.0
    assert np.max(sigma) == pytest.approx(1.2)
    assert np.all(late >= -1e-9)
    assert late[-1] < 1e-6 and sigma[-1] == pytest.approx(1.0)


def test_a_paused_mission_clock_stops_the_path():
    """The mission clock held (out of the loop, realigning): the path time does not move."""
    governor = _governor()
    for k in range(100):
        governor.reference(k * DT, HELIX, lambda r: 0.0)
    tau = governor.tau
    for _ in range(10):
        ref = governor.reference(99 * DT, HELIX, lambda r: 0.0)
    assert governor.tau == tau and ref.t == tau


def test_the_clock_starts_at_rest():
    governor = _governor()
    ref = governor.reference(0.0, HELIX, lambda r: 0.0)
    assert governor.sigma == 0.0 and np.all(ref.p_dot == 0.0) and np.all(ref.v == 0.0)


# -- closed loop: fbstt_robust on the simulator's true vehicle -------------------
def _flight(controller, ap_overrides=(), sim_overrides=(), scenario="noise"):
    autopilot = AutopilotConfig.from_section(Section.load("autopilot.toml").with_overrides(list(ap_overrides)))
    sim = SimConfig.load("sim.toml", list(sim_overrides))
    mission = HelixMission.from_config(Section.load("study.toml").section("mission"), 100.0)
    record = fly_in_process(controller, scenario, autopilot, sim, mission.waypoint_trajectory(), mission.helix,
                            100.0, seed=5)
    return record, summarize(record)


WEAK = ("true_vehicle.thruster_efficiency=[0.85, 0.85, 0.85, 0.85, 0.85]", "current.speed=0.15",
        "current.direction=90.0")
WRONG_MODEL = ("model.inertia_scale=0.85", "model.damping_scale=0.9")


def test_the_governor_keeps_the_path_on_time_on_a_weaker_vehicle_in_a_current():
    """Thrust at 85 %, a 0.15 m/s current, the autopilot's inertia 15 % low:
    with the governor fbstt_robust never demands more than the thrusters
    have, wins back the start's lag (0 at the end) and tracks the helix on
    the mission's clock within 0.1 m RMS over 50-100 s.  The depth follows
    the mission's clock, so the dive from rest asks eq. (8) for more than
    the vertical thruster has for the first steps only, which the QP
    allocation keeps within 1; without the governor eq. (8) asks for more
    still (the path's own start at full speed)."""
    record, summary = _flight("fbstt_robust", WRONG_MODEL, WEAK)
    assert summary["saturated_fraction"] == 0.0
    assert record.extra["qp_active_fraction"] < 0.02
    assert summary["rms_error_last_50s"] < 0.1
    assert 0.0 <= record.extra["path_lag_final_s"] <= 0.05
    off, off_summary = _flight("fbstt_robust", WRONG_MODEL + ("robust.governor=0",), WEAK)
    assert off.extra["unconstrained_peak"] > 1.0
    assert off.extra["unconstrained_peak"] > record.extra["unconstrained_peak"] + 0.1
    assert off_summary["saturated_fraction"] == 0.0  # the QP's doing


def test_the_old_catch_up_ran_late_and_was_scored_on_its_late_path():
    """The catch-up of before (rate 0.2, up to 1.2 times the path's speed
    within 0.85 of the thrust, five evenly spaced candidates) on 80 %
    thrust: its late path is held within 3 cm, but on the mission's clock
    the vehicle is metres off the helix: what on-time scoring exists for."""
    old = ("robust.governor_rate=0.2", "robust.catch_up=1.2", "robust.catch_up_limit=0.85",
           "robust.governor_candidates=5", "robust.governor_geometric=0", "robust.disturbance=0",
           "robust.governor_depth_clock=0",
           "true_vehicle.thruster_efficiency=[0.8, 0.8, 0.8, 0.8, 0.8]")
    ap = tuple(o for o in old if o.startswith("robust."))
    record, summary = _flight("fbstt_robust", ap, old[-1:])
    assert summary["rms_on_path_last_50s"] < 0.03
    assert record.extra["path_lag_final_s"] > 2.0
    assert summary["rms_error_last_50s"] > 2.0
    new, new_summary = _flight("fbstt_robust", (), old[-1:])
    assert new.extra["path_lag_final_s"] <= 0.05 and new_summary["rms_error_last_50s"] < 0.05


def test_nominal_fbstt_robust_is_on_time():
    """The exact model, exact sensors (the paper's constrained case): no step
    over |T_bar| 1, the final error against the helix's end within 2 cm,
    and the path on time at the end (lag <= 0.01 s)."""
    record, summary = _flight("fbstt_robust", scenario="constrained")
    assert summary["peak_abs_thrust_demand"] <= 1.0 + 1e-9
    assert record.extra["qp_active_fraction"] < 0.02  # the dive from rest, on the mission's clock
    assert summary["final_position_error"] <= 0.02
    assert record.extra["path_lag_final_s"] <= 0.01
    assert summary["rms_error_last_50s"] < 0.03


def test_nominal_fbstt_robust_with_noise_is_on_time():
    """With the paper's noise: no step over 1, final error <= 5 cm, lag <= 0.01 s."""
    record, summary = _flight("fbstt_robust")
    assert summary["peak_abs_thrust_demand"] <= 1.0 + 1e-9
    assert summary["final_position_error"] <= 0.05
    assert record.extra["path_lag_final_s"] <= 0.01


def test_the_governor_is_a_switch_and_a_parameter():
    cfg = AutopilotConfig.from_section(Section.load("autopilot.toml").with_overrides(["robust.governor=0"]))
    assert cfg.build_controller("fbstt_robust").governor is None
    assert AutopilotConfig.load().build_controller("fbstt_robust").governor is not None
    from autopilot.parameters import autopilot_parameters

    names = {p.name for p in autopilot_parameters(AutopilotConfig.load().section.to_dict())}
    assert {"RB_GOVERNOR", "RB_GOV_LIM", "RB_GOV_RATE", "RB_GOV_CATCH", "RB_GOV_CLIM", "RB_FUZZY",
            "RB_LAM_R", "RB_CURRENT", "RB_GOV_GEOM", "RB_GOV_LEAD", "RB_DIST", "EKF_DIST", "EKF_DIST_T",
            "EKF_DIST_LIM", "MPC_DIST"} <= names
