"""Is the helix feasible for the true vehicle? The thrust its steady motion needs.

On the helix the body velocity is constant, v = [R omega, 0, climb, omega]
(:class:`autopilot.reference.Helix`), and only the heading turns.  In an
irrotational current v_c^n the motion through the water
v_r = v - [R(psi)^T v_c^n; 0] turns with the heading, so the force that
holds v (v_dot = 0) is, from the true vehicle's equations in the current
(:meth:`uuv_core.falcon.Falcon.derivatives_in_current`, Fossen 2011,
eq. 10.8 / Property 8.1),

    tau(psi, v_c^n) = -M v_dot|_{tau = 0}(psi, v_c^n)     (v_dot is affine in tau: M v_dot = tau + b)

and the thrust command the true thrusters need for it, with each thruster's
efficiency eta_i (it produces eta_i T_m,i T_bar_i), is the least-norm

    T_bar(psi, v_c^n) = (B diag(eta T_m))^+ tau(psi, v_c^n)        (eq. 8 on the true thrusters)

:func:`thrust_need` is max over psi, over the currents given and over i of
|T_bar_i|: the share of the true thrusters' limit that steady tracking of
the helix takes on the busiest thruster at the worst heading in the worst
water.  A helix that needs more than what a controller can spare (the
sweep's ``feasible_need``, 0.95) cannot be tracked on time by any
controller; the rest of the thrust is what closes errors.

Which water: the current's speed V_c and direction beta_c are each a mean
plus a bounded Gauss-Markov process (:mod:`sim_vehicle.current`), so with
noise > 0 either can take any value within its [min, max] during a run,
and holding the helix must be possible at each.  :func:`reachable_currents`
gives V_c over its bounds (on a grid of at most :data:`SPEED_STEP` with both
bounds; the mean alone when its noise is 0).  The direction needs no range
of its own: tau depends on psi and v_c^n only through the body-frame current
R(psi)^T v_c^n (the restoring force g is the constant heave B - W), and psi
runs over the whole circle, so every beta_c gives the same maximum (to the
sampling of psi, 360/``headings`` deg) -- the heading sweep covers every
direction the current can reach.

The true vehicle's parameters enter as the simulator has them: the net
buoyancy B - W is a constant heave force in tau (the vertical thruster
holds it on top of the climb's damping), the added mass M_A enters the
Coriolis terms C_A(v_r) v_r and M_A v_c_dot (and so the steady sway force
(m + X_udot) u r in still water); the thruster lag tau_T does not change a
steady thrust.
"""
from __future__ import annotations

import math

import numpy as np

from uuv_core.falcon import Falcon

#: largest spacing of the current speeds V_c that :func:`reachable_currents` evaluates, m/s
SPEED_STEP = 0.01


def current_ned(speed: float, direction_rad: float) -> np.ndarray:
    """v_c^n = V_c [cos beta_c, sin beta_c, 0] (beta_c: where the water flows to, from north)."""
    return np.array([speed * math.cos(direction_rad), speed * math.sin(direction_rad), 0.0])


def steady_force(model: Falcon, v: np.ndarray, psi: float, v_c_ned: np.ndarray) -> np.ndarray:
    """tau that holds the body velocity ``v`` at heading ``psi`` in the current (module docstring)."""
    _, v_dot_free = model.derivatives_in_current(np.array([0.0, 0.0, 0.0, psi]), v, np.zeros(4), v_c_ned)
    return -model.m * v_dot_free


def thrust_need(model: Falcon, efficiency: np.ndarray, v: np.ndarray, v_c_ned: np.ndarray,
                headings: int = 72) -> float:
    """max over ``headings`` equally spaced psi, over the currents ``v_c_ned``
    (one v_c^n, shape (3,), or rows of them, shape (n, 3)) and over thrusters
    of |T_bar_i| (module docstring)."""
    layout = model.thrusters
    allocation = np.linalg.pinv(layout.B * (np.asarray(efficiency, dtype=float) * layout.T_m))
    currents = np.atleast_2d(np.asarray(v_c_ned, dtype=float))
    need = 0.0
    for v_c in currents:
        for psi in np.linspace(0.0, 2.0 * math.pi, headings, endpoint=False):
            T_bar = allocation @ steady_force(model, v, float(psi), v_c)
            need = max(need, float(np.max(np.abs(T_bar))))
    return need


def reachable_speeds(speed) -> np.ndarray:
    """The current speeds V_c the need is taken over, for a
    :class:`~sim_vehicle.current.GaussMarkov` speed: its mean when constant
    (noise 0), else [V_min, V_max] on an even grid of spacing <= :data:`SPEED_STEP`
    (both bounds included)."""
    if speed.constant:
        return np.array([speed.mean])
    n = max(1, math.ceil((speed.maximum - speed.minimum) / SPEED_STEP - 1e-9))
    return np.linspace(speed.minimum, speed.maximum, n + 1)


def reachable_currents(current) -> np.ndarray:
    """Rows v_c^n of the currents a :class:`~sim_vehicle.current.CurrentSettings`
    can take (:func:`reachable_speeds` at the mean direction; the heading sweep
    covers the directions, module docstring); one row of zeros without a current."""
    if current is None or not current.active:
        return np.zeros((1, 3))
    return np.array([current_ned(float(V), current.direction.mean) for V in reachable_speeds(current.speed)])


def helix_thrust_need(sim, helix) -> float:
    """:func:`thrust_need` of ``helix`` (a :class:`~autopilot.reference.Helix`) for the simulator's
    true vehicle (a :class:`~sim_vehicle.configuration.SimConfig`: its parameters, thruster
    efficiencies, and every current speed its [current] can reach, :func:`reachable_currents`)."""
    model = Falcon(sim.params)
    efficiency = sim.true_vehicle.thrusters.efficiency
    return thrust_need(model, efficiency, np.asarray(helix.body_velocity, dtype=float),
                       reachable_currents(sim.current))
