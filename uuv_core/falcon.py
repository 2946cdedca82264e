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
The simulator builds a :class:`Falcon` from the true parameters; the
autopilot builds one from its estimated parameters (optionally scaled by a
model error) and uses the same equations for its controller and estimator.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from .config import Section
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


def J(psi: float) -> np.ndarray:
    """Eq. (1): rotation of body velocity into NED, 4x4."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0, 0.0],
                     [s, c, 0.0, 0.0],
                     [0.0, 0.0, 1.0, 0.0],
                     [0.0, 0.0, 0.0, 1.0]])


class Falcon:
    """Equations of motion of the Falcon with a given parameter set."""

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
        self._m11, self._m22 = float(self.m[0]), float(self.m[1])
        self._m_inv = self.M_inv_diag.tolist()
        self._d_l, self._d_q, self._g_z = self.d_l.tolist(), self.d_q.tolist(), float(self.g[2])
        self.thrusters = p.thrusters
        self.B = p.thrusters.B
        self.tau_m = p.thrusters.tau_m
        self.B_bar = p.thrusters.B_bar
        self.B_bar_pinv = p.thrusters.B_bar_pinv

    # -- eq. (2) terms ----------------------------------------------------
    def C(self, v: np.ndarray) -> np.ndarray:
        """Coriolis and centripetal matrix C = C_RB + C_A (skew-symmetric), 4x4.

        With M diagonal and the origin at the centre of gravity, the 4-DOF
        restriction of Fossen's eq. 6.43/6.44 couples surge and sway through yaw:
        row 1 gets -m22 v r, row 2 +m11 u r, and the yaw row the Munk moment
        (m22 - m11) u v.
        """
        m11, m22 = self.m[0], self.m[1]
        u, vv = v[0], v[1]
        return np.array([[0.0, 0.0, 0.0, -m22 * vv],
                         [0.0, 0.0, 0.0, m11 * u],
                         [0.0, 0.0, 0.0, 0.0],
                         [m22 * vv, -m11 * u, 0.0, 0.0]])

    def D(self, v: np.ndarray) -> np.ndarray:
        """Damping matrix D(v) = D_l + D_q |v| (diagonal), 4x4."""
        return np.diag(self.d_l + self.d_q * np.abs(v))

    # -- eq. (2) on plain floats -----------------------------------------
    # The one implementation of the equations of motion.  On 4-vectors
    # Python floats are several times faster than numpy's per-call overhead,
    # and these run in the physics loop and every control step; the numpy
    # methods below wrap them.
    def _nonlinear_forces(self, v: list[float]) -> list[float]:
        """C(v) v + D(v) v + g, element by element."""
        u, vv, w, r = v
        m11, m22 = self._m11, self._m22
        dl, dq, gz = self._d_l, self._d_q, self._g_z
        return [-m22 * vv * r + (dl[0] + dq[0] * abs(u)) * u,
                m11 * u * r + (dl[1] + dq[1] * abs(vv)) * vv,
                (dl[2] + dq[2] * abs(w)) * w + gz,
                (m22 - m11) * u * vv + (dl[3] + dq[3] * abs(r)) * r]

    def _state_derivative(self, x: list[float], tau: list[float]) -> list[float]:
        """d/dt [p, v] from eq. (1) and (2) for the 8-state x = [p, v]
        (:meth:`_nonlinear_forces` written out: this runs four times per
        RK4 step)."""
        psi, u, vv, w, r = x[3], x[4], x[5], x[6], x[7]
        c, s = math.cos(psi), math.sin(psi)
        m11, m22 = self._m11, self._m22
        dl, dq, mi = self._d_l, self._d_q, self._m_inv
        return [c * u - s * vv, s * u + c * vv, w, r,
                mi[0] * (tau[0] - (-m22 * vv * r + (dl[0] + dq[0] * abs(u)) * u)),
                mi[1] * (tau[1] - (m11 * u * r + (dl[1] + dq[1] * abs(vv)) * vv)),
                mi[2] * (tau[2] - ((dl[2] + dq[2] * abs(w)) * w + self._g_z)),
                mi[3] * (tau[3] - ((m22 - m11) * u * vv + (dl[3] + dq[3] * abs(r)) * r))]

    def rk4_state(self, x: list[float], tau: list[float], dt: float) -> list[float]:
        """One classical Runge-Kutta step of eq. (1)-(2) on the 8-state
        x = [p, v] as floats, tau held constant: :func:`_rk4` with
        :meth:`_state_derivative`, written out for the physics loop (same
        operations, same numbers).  The derivative depends on psi and v only,
        and its z and psi rows are w and r themselves, so each stage ``f``
        returns the other six rows (x_dot, y_dot, u_dot, v_dot, w_dot, r_dot)
        and the stages' w and r are carried as the w_i, r_i below."""
        m11 = self._m11
        n22, d21 = -self._m22, self._m22 - m11  # -m22 and m22 - m11 of eq. (2)'s C(v) v
        dl0, dl1, dl2, dl3 = self._d_l
        dq0, dq1, dq2, dq3 = self._d_q
        mi0, mi1, mi2, mi3 = self._m_inv
        t0, t1, t2, t3 = tau
        gz = self._g_z
        cos, sin = math.cos, math.sin

        def f(psi, u, vv, w, r):
            c, s = cos(psi), sin(psi)
            return (c * u - s * vv, s * u + c * vv,
                    mi0 * (t0 - (n22 * vv * r + (dl0 + dq0 * abs(u)) * u)),
                    mi1 * (t1 - (m11 * u * r + (dl1 + dq1 * abs(vv)) * vv)),
                    mi2 * (t2 - ((dl2 + dq2 * abs(w)) * w + gz)),
                    mi3 * (t3 - (d21 * u * vv + (dl3 + dq3 * abs(r)) * r)))

        half = 0.5 * dt
        x0, y0, z0, psi, u, vv, w, r = x
        xd1, yd1, ud1, vd1, wd1, rd1 = f(psi, u, vv, w, r)
        w2, r2 = w + half * wd1, r + half * rd1
        xd2, yd2, ud2, vd2, wd2, rd2 = f(psi + half * r, u + half * ud1, vv + half * vd1, w2, r2)
        w3, r3 = w + half * wd2, r + half * rd2
        xd3, yd3, ud3, vd3, wd3, rd3 = f(psi + half * r2, u + half * ud2, vv + half * vd2, w3, r3)
        w4, r4 = w + dt * wd3, r + dt * rd3
        xd4, yd4, ud4, vd4, wd4, rd4 = f(psi + dt * r3, u + dt * ud3, vv + dt * vd3, w4, r4)
        h6 = dt / 6.0
        return [x0 + h6 * (xd1 + 2.0 * xd2 + 2.0 * xd3 + xd4), y0 + h6 * (yd1 + 2.0 * yd2 + 2.0 * yd3 + yd4),
                z0 + h6 * (w + 2.0 * w2 + 2.0 * w3 + w4), psi + h6 * (r + 2.0 * r2 + 2.0 * r3 + r4),
                u + h6 * (ud1 + 2.0 * ud2 + 2.0 * ud3 + ud4), vv + h6 * (vd1 + 2.0 * vd2 + 2.0 * vd3 + vd4),
                w + h6 * (wd1 + 2.0 * wd2 + 2.0 * wd3 + wd4), r + h6 * (rd1 + 2.0 * rd2 + 2.0 * rd3 + rd4)]

    def acceleration_jacobian_rows(self, u: float, vv: float, w: float, r: float) -> list[list[float]]:
        """d v_dot / d v of eq. (2) (tau held) on floats, as rows of a 4x4:
        -M^-1 (d(C(v) v)/dv + d(D(v) v)/dv), see :meth:`coriolis_jacobian`;
        d(D(v) v)/dv = diag(d_l + 2 d_q |v|) (C^1 at v = 0)."""
        m11, m22, mi = self._m11, self._m22, self._m_inv
        dl, dq = self._d_l, self._d_q
        m0, m1, m2, m3 = -mi[0], -mi[1], -mi[2], -mi[3]
        d = m22 - m11
        return [[m0 * (dl[0] + 2.0 * dq[0] * abs(u)), m0 * (-m22 * r), 0.0, m0 * (-m22 * vv)],
                [m1 * (m11 * r), m1 * (dl[1] + 2.0 * dq[1] * abs(vv)), 0.0, m1 * (m11 * u)],
                [0.0, 0.0, m2 * (dl[2] + 2.0 * dq[2] * abs(w)), 0.0],
                [m3 * (d * vv), m3 * (d * u), 0.0, m3 * (dl[3] + 2.0 * dq[3] * abs(r))]]

    # -- numpy interface (batched over leading axes) ----------------------
    def coriolis_force(self, v: np.ndarray) -> np.ndarray:
        """C(v) v = [-m22 v r, m11 u r, 0, (m22 - m11) u v] (Fossen eq. 6.43-6.44
        restricted to 4 DOF), without building the matrix; v (..., 4)."""
        v = np.asarray(v, dtype=float)
        m11, m22 = self._m11, self._m22
        u, vv, r = v[..., 0], v[..., 1], v[..., 3]
        return np.stack([-m22 * vv * r, m11 * u * r, np.zeros_like(u), (m22 - m11) * u * vv], axis=-1)

    def coriolis_jacobian(self, v: np.ndarray) -> np.ndarray:
        """d(C(v) v)/dv = [[0, -m22 r, 0, -m22 v], [m11 r, 0, 0, m11 u], [0, 0, 0, 0],
        [(m22 - m11) v, (m22 - m11) u, 0, 0]]; v (..., 4) -> (..., 4, 4)."""
        v = np.asarray(v, dtype=float)
        m11, m22 = self._m11, self._m22
        u, vv, r = v[..., 0], v[..., 1], v[..., 3]
        dC = np.zeros(v.shape[:-1] + (4, 4))
        dC[..., 0, 1] = -m22 * r
        dC[..., 0, 3] = -m22 * vv
        dC[..., 1, 0] = m11 * r
        dC[..., 1, 3] = m11 * u
        dC[..., 3, 0] = (m22 - m11) * vv
        dC[..., 3, 1] = (m22 - m11) * u
        return dC

    def acceleration_jacobian(self, v: np.ndarray) -> np.ndarray:
        """d v_dot / d v of eq. (2), batched: -M^-1 (d(Cv)/dv + diag(d_l + 2 d_q |v|))."""
        v = np.asarray(v, dtype=float)
        dF = self.coriolis_jacobian(v)
        idx = np.arange(4)
        dF[..., idx, idx] += self.d_l + 2.0 * self.d_q * np.abs(v)
        return -self.M_inv_diag[:, None] * dF

    def damping_force(self, v: np.ndarray) -> np.ndarray:
        """D(v) v."""
        return (self.d_l + self.d_q * np.abs(v)) * v

    def nonlinear_forces(self, v: np.ndarray) -> np.ndarray:
        """n(v) = C(v) v + D(v) v + g of eq. (2)."""
        return np.array(self._nonlinear_forces(v.tolist()))

    def acceleration(self, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Eq. (2) solved for v_dot = M^-1 (tau - C(v) v - D(v) v - g)."""
        v = np.asarray(v, dtype=float).tolist()
        tau = np.asarray(tau, dtype=float)
        if tau.ndim != 1:
            return self.M_inv_diag * (tau - np.array(self._nonlinear_forces(v)))
        return np.array(self.acceleration_of(v, tau.tolist()))

    def nonlinear_forces_of(self, v: list[float]) -> list[float]:
        """:meth:`nonlinear_forces` of one state on Python floats."""
        return self._nonlinear_forces(v)

    def acceleration_of(self, v: list[float], tau: list[float]) -> list[float]:
        """:meth:`acceleration` of one state on Python floats, element by element."""
        n = self._nonlinear_forces(v)
        return [mi * (t - f) for mi, t, f in zip(self._m_inv, tau, n)]

    def inverse_dynamics(self, v: np.ndarray, v_dot: np.ndarray) -> np.ndarray:
        """Eq. (2) solved for tau."""
        return self.m * v_dot + self.nonlinear_forces(v)

    def derivatives(self, p: np.ndarray, v: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(p_dot, v_dot) from eq. (1) and (2)."""
        d = self._state_derivative(p.tolist() + v.tolist(), tau.tolist())
        return np.array(d[:4]), np.array(d[4:])

    def rk4_step(self, p: np.ndarray, v: np.ndarray, tau: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One classical Runge-Kutta step of eq. (1)-(2) with tau held constant."""
        x_next = self.rk4_state(p.tolist() + v.tolist(), tau.tolist(), dt)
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

    # -- eq. (2) in an ocean current --------------------------------------
    # Fossen (2011), sec. 8.3: in a current the hydrodynamic terms (added
    # mass and damping) act on the velocity relative to the water,
    # v_r = v - v_c, and the rigid-body terms on v:
    #
    #   M_RB v_dot + C_RB(v) v + M_A v_r_dot + C_A(v_r) v_r + D(v_r) v_r + g = tau
    #
    # For a current that is constant and irrotational in NED (Fossen's
    # Property 8.1), its body-frame velocity v_c = [R(psi)^T v_c^n; 0]
    # changes only through the vehicle's rotation, v_c_dot = [-S(omega) v_c; 0]
    # with omega = [0, 0, r], so with M = M_RB + M_A
    #
    #   M v_dot = tau - C_RB(v) v - C_A(v_r) v_r - D(v_r) v_r - g + M_A v_c_dot.
    #
    # C(v) = C_RB(v) + C_A(v) of the still-water form is split here.  With
    # the origin at the centre of gravity and C_RB in the parametrisation
    # independent of the linear velocity (Fossen 2011, sec. 3.3: the form
    # Property 8.1 assumes), C_RB(v) v = [m S(omega) v_1; 0] = [-m v r, m u r,
    # 0, 0] in 4 DOF, and C_A(v_r) v_r = [-A_v v_r r, A_u u_r r, 0,
    # (A_v - A_u) u_r v_r] (eq. 6.43/6.44 with v_r) with the added masses
    # A = [X_udot, Y_vdot, Z_wdot, N_rdot] as positive magnitudes.
    # The state stays [p, v] with v over the ground, so eq. (1) is unchanged.
    # With v_c^n = 0 this is eq. (2) term by term (to rounding).

    @cached_property
    def _added_mass(self) -> list[float]:
        """Diagonal of M_A as floats: [A_u, A_v, A_w, A_r]."""
        return [float(a) for a in self.params.added_mass]

    def _nonlinear_forces_in_current(self, v: list[float], v_r: list[float]) -> list[float]:
        """C_RB(v) v + C_A(v_r) v_r + D(v_r) v_r + g, element by element."""
        u, vv, _, r = v
        ur, vr, wr = v_r
        m = self.params.mass
        au, av = self._added_mass[0], self._added_mass[1]
        dl, dq, gz = self._d_l, self._d_q, self._g_z
        return [-m * vv * r - av * vr * r + (dl[0] + dq[0] * abs(ur)) * ur,
                m * u * r + au * ur * r + (dl[1] + dq[1] * abs(vr)) * vr,
                (dl[2] + dq[2] * abs(wr)) * wr + gz,
                (av - au) * ur * vr + (dl[3] + dq[3] * abs(r)) * r]

    def acceleration_in_current(self, psi: float, v: list[float], c: list[float],
                                tau: list[float]) -> tuple[list[float], list[list[float]]]:
        """v_dot of eq. (2) in the horizontal current c = [V_n, V_e] and its
        Jacobian rows (4x7) with respect to [psi, u, v, w, r, V_n, V_e].

        The same equations as :meth:`derivatives_in_current`
        (Fossen 2011, eq. 8.3 form: rigid-body terms on v, added-mass Coriolis
        and damping on v_r, plus M_A v_c_dot for the body-frame current's
        rotation), written out on floats with their derivatives.  With
        u_c = c psi V_n + s psi V_e, v_c = -s psi V_n + c psi V_e and
        u_r = u - u_c, v_r = v - v_c, the acceleration depends on psi and c only
        through (u_c, v_c): d/dpsi = v_c d/du_c - u_c d/dv_c, d/dV_n =
        cos psi d/du_c - sin psi d/dv_c, d/dV_e = sin psi d/du_c + cos psi d/dv_c.
        """
        m = self.params.mass
        au, av = self._added_mass[0], self._added_mass[1]
        mi, dl, dq = self._m_inv, self._d_l, self._d_q
        u, vv, w, r = v
        cs, sn = math.cos(psi), math.sin(psi)
        u_c, v_c = cs * c[0] + sn * c[1], -sn * c[0] + cs * c[1]
        ur, vr = u - u_c, vv - v_c
        dav = av - au
        n0, n1, n2, n3 = self._nonlinear_forces_in_current(v, [ur, vr, w])
        a = [mi[0] * (tau[0] - n0 + au * r * v_c), mi[1] * (tau[1] - n1 - av * r * u_c),
             mi[2] * (tau[2] - n2), mi[3] * (tau[3] - n3)]
        d0, d1 = dl[0] + 2.0 * dq[0] * abs(ur), dl[1] + 2.0 * dq[1] * abs(vr)
        d2, d3 = dl[2] + 2.0 * dq[2] * abs(w), dl[3] + 2.0 * dq[3] * abs(r)
        # rows over [u, v, w, r, u_c, v_c]
        rows = [[-mi[0] * d0, mi[0] * (m + av) * r, 0.0, mi[0] * (m * vv + av * vr + au * v_c),
                 mi[0] * d0, mi[0] * (au - av) * r],
                [-mi[1] * (m + au) * r, -mi[1] * d1, 0.0, -mi[1] * (m * u + au * ur + av * u_c),
                 mi[1] * (au - av) * r, mi[1] * d1],
                [0.0, 0.0, -mi[2] * d2, 0.0, 0.0, 0.0],
                [-mi[3] * dav * vr, -mi[3] * dav * ur, 0.0, -mi[3] * d3, mi[3] * dav * vr, mi[3] * dav * ur]]
        Ja = [[ru * v_c - rv * u_c, r0, r1, r2, r3, ru * cs - rv * sn, ru * sn + rv * cs]
              for r0, r1, r2, r3, ru, rv in rows]
        return a, Ja

    def _state_derivative_in_current(self, x: list[float], tau: list[float],
                                     v_c_ned: list[float]) -> list[float]:
        """d/dt [p, v] in the current v_c^n = [N, E, D] (m/s), constant over the step."""
        psi, u, vv, w, r = x[3], x[4], x[5], x[6], x[7]
        c, s = math.cos(psi), math.sin(psi)
        # v_c = R(psi)^T v_c^n (eq. 1's rotation, transposed)
        u_c = c * v_c_ned[0] + s * v_c_ned[1]
        v_c = -s * v_c_ned[0] + c * v_c_ned[1]
        n = self._nonlinear_forces_in_current([u, vv, w, r], [u - u_c, vv - v_c, w - v_c_ned[2]])
        # M_A v_c_dot with v_c_dot = -S(omega) v_c = [r v_c, -r u_c, 0, 0]
        au, av = self._added_mass[0], self._added_mass[1]
        mi = self._m_inv
        return [c * u - s * vv, s * u + c * vv, w, r,
                mi[0] * (tau[0] - n[0] + au * r * v_c), mi[1] * (tau[1] - n[1] - av * r * u_c),
                mi[2] * (tau[2] - n[2]), mi[3] * (tau[3] - n[3])]

    def derivatives_in_current(self, p: np.ndarray, v: np.ndarray, tau: np.ndarray,
                               v_c_ned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(p_dot, v_dot) in the ocean current v_c^n (NED, m/s; v is over the ground)."""
        d = self._state_derivative_in_current(p.tolist() + v.tolist(), tau.tolist(),
                                              [float(c) for c in v_c_ned])
        return np.array(d[:4]), np.array(d[4:])

    def rk4_step_in_current(self, p: np.ndarray, v: np.ndarray, tau: np.ndarray, dt: float,
                            v_c_ned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One classical Runge-Kutta step in the current v_c^n, tau and v_c^n held constant."""
        v_c = [float(c) for c in v_c_ned]
        tau_l = tau.tolist()

        def f(x):
            return self._state_derivative_in_current(x, tau_l, v_c)

        x_next = _rk4(f, p.tolist() + v.tolist(), dt)
        return np.array(x_next[:4]), np.array(x_next[4:])


def relative_velocity(psi: float, v: np.ndarray, v_c_ned: np.ndarray) -> np.ndarray:
    """v_r = v - [R(psi)^T v_c^n; 0]: the body velocity through the water."""
    c, s = math.cos(psi), math.sin(psi)
    n, e, d = (float(a) for a in v_c_ned)
    return np.asarray(v, dtype=float) - np.array([c * n + s * e, -s * n + c * e, d, 0.0])


def _rk4(f, x: list[float], dt: float) -> list[float]:
    """One classical Runge-Kutta step of x_dot = f(x)."""
    half = 0.5 * dt
    k1 = f(x)
    k2 = f([a + half * b for a, b in zip(x, k1)])
    k3 = f([a + half * b for a, b in zip(x, k2)])
    k4 = f([a + dt * b for a, b in zip(x, k3)])
    h6 = dt / 6.0
    return [a + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
