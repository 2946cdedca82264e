"""The Falcon UUV in four degrees of freedom (paper section II, eq. 1-8).

State: pose p = [x, y, z, psi] in NED (z is depth, positive down; psi is yaw
from north) and body velocity v = [u, v, w, r] (surge, sway, heave, yaw rate).
Roll and pitch are fixed at zero by the vehicle's design (paper section II-A).

    eq. (1)  p_dot = J(psi) v
    eq. (2)  M v_dot + C(v) v + D(v) v + g = tau
    eq. (5)  tau = B T,  eq. (8) T_bar = B_bar^+ tau_bar  (see thrusters.py)

Matrices are named as in Fossen, *Handbook of Marine Craft Hydrodynamics and
Motion Control* (2011): M = M_RB + M_A (eq. 6.3), C = C_RB + C_A (eq. 6.43,
6.44), D = D_l + D_q(|v|) (eq. 6.61), g from eq. 4.6 with zero roll and pitch.
The equations themselves are written once, in :mod:`uuv_core.dynamics`;
:class:`Falcon` holds a parameter set's constants and is their numpy face.
The simulator builds one from the true parameters; the autopilot builds one
from its estimated parameters (optionally scaled by a model error) and uses
the same equations for its controller and estimator.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from . import dynamics
from .config import Section
from .dynamics import J  # noqa: F401  (eq. 1's matrix, where a caller wants it)
from .thrusters import ThrusterLayout


@dataclass(frozen=True)
class FalconParameters:
    """Physical parameters; see configs/falcon.toml for every derivation."""

    mass: float  # m, kg
    I_z: float  # rigid-body yaw inertia, kg m^2
    added_mass: np.ndarray  # [X_udot, Y_vdot, Z_wdot, N_rdot] as positive magnitudes
    linear_damping: np.ndarray  # [X_u, Y_v, Z_w, N_r]
    quadratic_damping: np.ndarray  # [X_uu, Y_vv, Z_ww, N_rr]
    net_buoyancy: float  # B - W, N (positive: floats up)
    thrusters: ThrusterLayout

    @classmethod
    def from_config(cls, config: Section) -> "FalconParameters":
        vehicle = config.section("vehicle")
        added = config.section("added_mass")
        damping = config.section("damping")
        return cls(
            mass=vehicle.number("mass", gt=0.0),
            I_z=vehicle.number("I_z", gt=0.0),
            added_mass=np.array([added.number(k, ge=0.0) for k in ("X_udot", "Y_vdot", "Z_wdot", "N_rdot")]),
            linear_damping=damping.vector("linear", 4, ge=0.0),
            quadratic_damping=damping.vector("quadratic", 4, ge=0.0),
            net_buoyancy=vehicle.number("net_buoyancy"),
            thrusters=ThrusterLayout.from_config(config.section("thrusters")),
        )

    @classmethod
    def load(cls, name: str = "falcon.toml") -> "FalconParameters":
        return cls.from_config(Section.load(name))

    def scaled(self, inertia: float = 1.0, damping: float = 1.0, buoyancy: float = 1.0, *,
               rigid_body: float = 1.0, added_mass: float = 1.0, linear_damping: float = 1.0,
               quadratic_damping: float = 1.0) -> "FalconParameters":
        """A copy with multiplicative model errors: the autopilot's estimate
        (``inertia``, ``damping``, ``buoyancy``) or the simulator's true
        vehicle.  ``inertia`` scales M_RB and M_A together, ``rigid_body`` and
        ``added_mass`` each on top of it; ``damping`` scales D_l and D_q,
        ``linear_damping`` and ``quadratic_damping`` each on top of it;
        ``buoyancy`` scales the net buoyancy B - W."""
        return replace(
            self,
            mass=self.mass * inertia * rigid_body,
            I_z=self.I_z * inertia * rigid_body,
            added_mass=self.added_mass * inertia * added_mass,
            linear_damping=self.linear_damping * damping * linear_damping,
            quadratic_damping=self.quadratic_damping * damping * quadratic_damping,
            net_buoyancy=self.net_buoyancy * buoyancy,
        )


class Falcon:
    """The equations of motion with a given parameter set: the numpy face
    of :mod:`uuv_core.dynamics`, where each equation is written once."""

    def __init__(self, params: FalconParameters):
        self.params = params
        p = params
        #: diagonal of M = M_RB + M_A: [m + X_udot, m + Y_vdot, m + Z_wdot, I_z + N_rdot]
        self.m = np.array([p.mass, p.mass, p.mass, p.I_z]) + p.added_mass
        self.M = np.diag(self.m)
        self.M_inv_diag = 1.0 / self.m
        self.d_l = p.linear_damping.copy()
        self.d_q = p.quadratic_damping.copy()
        #: g of eq. (2): heave restoring force -(W - B) = B - W (Fossen eq. 4.6, phi = theta = 0)
        self.g = np.array([0.0, 0.0, p.net_buoyancy, 0.0])
        #: the constants the kernel's functions take
        self.k = dynamics.Coefficients(float(p.mass), _floats(p.added_mass), _floats(self.m),
                                       _floats(self.M_inv_diag), _floats(self.d_l), _floats(self.d_q),
                                       float(p.net_buoyancy))
        self.thrusters = p.thrusters
        self.B = p.thrusters.B
        self.tau_m = p.thrusters.tau_m
        self.B_bar = p.thrusters.B_bar
        self.B_bar_pinv = p.thrusters.B_bar_pinv

    # -- on one state, as Python floats (lists) ----------------------------------
    def nonlinear_forces_of(self, v: list[float], current_body=(0.0, 0.0, 0.0)) -> list[float]:
        """n(v) = C(v) v + D(v) v + g (in the body-frame current ``current_body``)."""
        return list(dynamics.forces(self.k, *v, *current_body))

    def acceleration_of(self, v: list[float], tau: list[float]) -> list[float]:
        """v_dot of eq. (2) in still water."""
        return list(dynamics.acceleration(self.k, *v, *tau))

    def acceleration_jacobian_rows(self, u: float, vv: float, w: float, r: float) -> list[list[float]]:
        """d v_dot / d v in still water, as rows of a 4x4."""
        return [row[1:5] for row in dynamics.acceleration_jacobian(self.k, 1.0, 0.0, u, vv, w, r)]

    def acceleration_in_current(self, psi: float, v: list[float], c: list[float],
                                tau: list[float]) -> tuple[list[float], list[list[float]]]:
        """v_dot of eq. (2) in the horizontal NED current c = [V_n, V_e], and
        its Jacobian rows (4x7) over [psi, u, v, w, r, V_n, V_e]."""
        cs, sn = math.cos(psi), math.sin(psi)
        u_c, v_c, _ = dynamics.current_in_body(cs, sn, c)
        a = list(dynamics.acceleration(self.k, *v, *tau, u_c, v_c))
        return a, dynamics.acceleration_jacobian(self.k, cs, sn, *v, c)

    def rk4_state(self, x: list[float], tau: list[float], dt: float) -> list[float]:
        """One classical Runge-Kutta step of eq. (1)-(2) on the 8-state x = [p, v], tau held."""
        return dynamics.rk4(self.k, x, tau, dt)

    # -- numpy interface (batched over leading axes) -------------------------------
    def coriolis_force(self, v: np.ndarray) -> np.ndarray:
        """C(v) v (still water), v (..., 4)."""
        return self.nonlinear_forces(v) - self.damping_force(v) - self.g

    def damping_force(self, v: np.ndarray) -> np.ndarray:
        """D(v) v, v (..., 4)."""
        return _batched(dynamics.damping, self.k, v)

    def nonlinear_forces(self, v: np.ndarray) -> np.ndarray:
        """n(v) = C(v) v + D(v) v + g of eq. (2), v (..., 4)."""
        return _batched(dynamics.forces, self.k, v)

    def acceleration(self, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Eq. (2) solved for v_dot = M^-1 (tau - C(v) v - D(v) v - g); v and tau broadcast."""
        v, tau = np.broadcast_arrays(np.asarray(v, dtype=float), np.asarray(tau, dtype=float))
        if v.ndim == 1:
            return np.array(dynamics.acceleration(self.k, *v.tolist(), *tau.tolist()))
        return np.stack(dynamics.acceleration(self.k, *np.moveaxis(v, -1, 0), *np.moveaxis(tau, -1, 0)), axis=-1)

    def acceleration_jacobian(self, v: np.ndarray) -> np.ndarray:
        """d v_dot / d v of eq. (2) in still water, v (..., 4) -> (..., 4, 4)."""
        v = np.asarray(v, dtype=float)
        rows = dynamics.acceleration_jacobian(self.k, 1.0, 0.0, *np.moveaxis(v, -1, 0))
        return np.stack([np.stack(np.broadcast_arrays(*row[1:5]), axis=-1) for row in rows], axis=-2)

    def inverse_dynamics(self, v: np.ndarray, v_dot: np.ndarray) -> np.ndarray:
        """Eq. (2) solved for tau, v and v_dot (..., 4)."""
        v, v_dot = np.broadcast_arrays(np.asarray(v, dtype=float), np.asarray(v_dot, dtype=float))
        return np.stack(dynamics.inverse_dynamics(self.k, *np.moveaxis(v, -1, 0), *np.moveaxis(v_dot, -1, 0)),
                        axis=-1)

    def derivatives(self, p: np.ndarray, v: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(p_dot, v_dot) from eq. (1) and (2)."""
        d = dynamics.state_rate(self.k, p.tolist() + v.tolist(), tau.tolist())
        return np.array(d[:4]), np.array(d[4:])

    def rk4_step(self, p: np.ndarray, v: np.ndarray, tau: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One classical Runge-Kutta step of eq. (1)-(2) with tau held constant."""
        x_next = dynamics.rk4(self.k, p.tolist() + v.tolist(), tau.tolist(), dt)
        return np.array(x_next[:4]), np.array(x_next[4:])

    def derivatives_in_current(self, p: np.ndarray, v: np.ndarray, tau: np.ndarray,
                               v_c_ned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(p_dot, v_dot) in the ocean current v_c^n (NED, m/s; v is over the ground)."""
        d = dynamics.state_rate(self.k, p.tolist() + v.tolist(), tau.tolist(), [float(c) for c in v_c_ned])
        return np.array(d[:4]), np.array(d[4:])

    def rk4_step_in_current(self, p: np.ndarray, v: np.ndarray, tau: np.ndarray, dt: float,
                            v_c_ned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One classical Runge-Kutta step in the current v_c^n, tau and v_c^n held constant."""
        x_next = dynamics.rk4(self.k, p.tolist() + v.tolist(), tau.tolist(), dt, [float(c) for c in v_c_ned])
        return np.array(x_next[:4]), np.array(x_next[4:])

    def kinetic_energy(self, v: np.ndarray) -> float:
        """T = 1/2 v^T M v."""
        return 0.5 * float(v @ (self.m * v))

    def top_speed(self, axis: int) -> float:
        """Steady speed on one axis with full thrust on it alone: d_l U + d_q U^2 = tau_m."""
        a, b, c = self.d_q[axis], self.d_l[axis], -self.tau_m[axis]
        if a == 0.0:
            return -c / b
        return (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)


def _floats(a) -> tuple[float, ...]:
    return tuple(float(x) for x in a)


def _batched(term, k: dynamics.Coefficients, v: np.ndarray) -> np.ndarray:
    """A kernel term of the velocity on v (..., 4) as an array (..., 4)."""
    v = np.asarray(v, dtype=float)
    if v.ndim == 1:
        return np.array(term(k, *v.tolist()))
    return np.stack(np.broadcast_arrays(*term(k, *np.moveaxis(v, -1, 0))), axis=-1)


def relative_velocity(psi: float, v: np.ndarray, v_c_ned: np.ndarray) -> np.ndarray:
    """v_r = v - [R(psi)^T v_c^n; 0]: the body velocity through the water."""
    c, s = math.cos(psi), math.sin(psi)
    u_c, v_c, w_c = dynamics.current_in_body(c, s, [float(a) for a in v_c_ned])
    return np.asarray(v, dtype=float) - np.array([u_c, v_c, w_c, 0.0])
