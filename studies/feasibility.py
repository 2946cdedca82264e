"""Is the helix feasible for the true vehicle? The thrust its steady motion needs.

On the helix the body velocity is constant, v = [R omega, 0, climb, omega]
(:class:`autopilot.reference.Helix`), and only the heading turns.  In a
constant, irrotational current v_c^n the motion through the water
v_r = v - [R(psi)^T v_c^n; 0] turns with the heading, so the force that
holds v (v_dot = 0) is, from the true vehicle's equations in the current
(:meth:`uuv_core.falcon.Falcon.derivatives_in_current`, Fossen 2011,
eq. 10.8 / Property 8.1),

    tau(psi) = -M v_dot|_{tau = 0}(psi)     (v_dot is affine in tau: M v_dot = tau + b)

and the thrust command the true thrusters need for it, with each thruster's
efficiency eta_i (it produces eta_i T_m,i T_bar_i), is the least-norm

    T_bar(psi) = (B diag(eta T_m))^+ tau(psi)        (eq. 8 on the true thrusters)

:func:`helix_thrust_need` is max over psi and i of |T_bar_i(psi)|: the
share of the true thrusters' limit that steady tracking of the helix takes
on the busiest thruster at the worst heading.  A helix that needs more than
what a controller can spare (the sweep's ``feasible_need``, 0.95) cannot be
tracked on time by any controller; the rest of the thrust is what closes
errors.  The current is taken at its configured mean (its Gauss-Markov
variation is left out).
"""
from __future__ import annotations

import math

import numpy as np

from uuv_core.falcon import Falcon


def current_ned(speed: float, direction_rad: float) -> np.ndarray:
    """v_c^n = V_c [cos beta_c, sin beta_c, 0] (beta_c: where the water flows to, from north)."""
    return np.array([speed * math.cos(direction_rad), speed * math.sin(direction_rad), 0.0])


def steady_force(model: Falcon, v: np.ndarray, psi: float, v_c_ned: np.ndarray) -> np.ndarray:
    """tau that holds the body velocity ``v`` at heading ``psi`` in the current (module docstring)."""
    _, v_dot_free = model.derivatives_in_current(np.array([0.0, 0.0, 0.0, psi]), v, np.zeros(4), v_c_ned)
    return -model.m * v_dot_free


def thrust_need(model: Falcon, efficiency: np.ndarray, v: np.ndarray, v_c_ned: np.ndarray,
                headings: int = 72) -> float:
    """max over ``headings`` equally spaced psi and over thrusters of |T_bar_i| (module docstring)."""
    layout = model.thrusters
    allocation = np.linalg.pinv(layout.B * (np.asarray(efficiency, dtype=float) * layout.T_m))
    need = 0.0
    for psi in np.linspace(0.0, 2.0 * math.pi, headings, endpoint=False):
        T_bar = allocation @ steady_force(model, v, float(psi), v_c_ned)
        need = max(need, float(np.max(np.abs(T_bar))))
    return need


def helix_thrust_need(sim, helix) -> float:
    """:func:`thrust_need` of ``helix`` (a :class:`~autopilot.reference.Helix`) for the simulator's
    true vehicle (a :class:`~sim_vehicle.configuration.SimConfig`: its parameters, thruster
    efficiencies and the current's means)."""
    model = Falcon(sim.params)
    efficiency = sim.true_vehicle.thrusters.efficiency
    current = sim.current
    if current is None or not current.active:
        v_c = np.zeros(3)
    else:
        v_c = current_ned(current.speed.mean, current.direction.mean)
    return thrust_need(model, efficiency, np.asarray(helix.body_velocity, dtype=float), v_c)
