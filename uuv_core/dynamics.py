"""The Falcon's equations of motion, written once (paper eq. 1-2).

Everything that moves the model -- the simulator's physics, the estimator's
prediction and its Jacobian, the controllers' model terms, the MPC's
linearisation, the feasibility filter, telemetry's frame changes -- calls
these functions; :class:`uuv_core.falcon.Falcon` is their numpy face.

    eq. (1)  p_dot = J(psi) v
    eq. (2)  M v_dot + C(v) v + D(v) v + g = tau

and eq. (2) in an ocean current (Fossen 2011, sec. 8.3): the hydrodynamic
terms (added mass, damping) act on the velocity through the water
v_r = v - v_c, the rigid-body terms on v,

    M v_dot = tau - C_RB(v) v - C_A(v_r) v_r - D(v_r) v_r - g + M_A v_c_dot,

with v_c = [R(psi)^T v_c^n; 0] the body-frame velocity of a current that is
constant and irrotational in NED (Fossen's Property 8.1), so v_c_dot =
[-S(omega) v_c; 0] = [r v_c, -r u_c, 0, 0].  With the origin at the centre of
gravity and M diagonal, 4-DOF restrictions of Fossen's eq. 6.43/6.44:
C_RB(v) v = [-m v r, m u r, 0, 0] and C_A(v_r) v_r = [-A_v v_r r, A_u u_r r,
0, (A_v - A_u) u_r v_r] (added masses A as positive magnitudes).  In still
water v_r = v and C_RB + C_A is the paper's C(v).  D(v) = D_l + D_q |v|
(eq. 6.61, diagonal), g = [0, 0, -(W - B), 0] (eq. 4.6, zero roll and pitch).

The functions take the components of a vector as separate arguments and
return tuples, with arithmetic and ``abs`` only, so one implementation
serves Python floats (the physics loop and each control step, where numpy's
per-call overhead would dominate a 4-vector) and numpy arrays alike (the
MPC's horizon, batches of states).  Angles enter as (cos psi, sin psi):
:func:`cos_sin` takes either.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Coefficients:
    """The model's constants as floats: rigid-body mass ``m``, added masses
    ``A`` = [A_u, A_v, A_w, A_r], the diagonal of M = M_RB + M_A and its
    inverse, the damping ``d_l``, ``d_q`` and the net buoyancy ``g_z`` = B - W."""

    m: float
    A: tuple[float, float, float, float]
    M: tuple[float, float, float, float]
    M_inv: tuple[float, float, float, float]
    d_l: tuple[float, float, float, float]
    d_q: tuple[float, float, float, float]
    g_z: float


# -- eq. (1): the rotation between the body frame and NED ----------------------------
def cos_sin(psi):
    """(cos psi, sin psi) of a float or an array."""
    if isinstance(psi, float):
        return math.cos(psi), math.sin(psi)
    return np.cos(psi), np.sin(psi)


def to_ned(c, s, x, y):
    """R(psi) [x, y]: a horizontal body-frame vector in NED (J's upper block)."""
    return c * x - s * y, s * x + c * y


def to_body(c, s, n, e):
    """R(psi)^T [n, e]: a horizontal NED vector in the body frame."""
    return c * n + s * e, -s * n + c * e


def heading_derivative(c, s, x, y):
    """d/dpsi of R(psi) [x, y] = R(psi) [-y, x]."""
    return to_ned(c, s, -y, x)


def J(psi: float) -> np.ndarray:
    """Eq. (1)'s J(psi) as a 4x4 matrix (for code that needs the matrix)."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def pose_rate(c, s, u, v, w, r):
    """p_dot = J(psi) v, eq. (1)."""
    x_dot, y_dot = to_ned(c, s, u, v)
    return x_dot, y_dot, w, r


# -- eq. (2)'s terms ---------------------------------------------------------------------
def damping(k: Coefficients, u, v, w, r):
    """D(v) v = (D_l + D_q |v|) v, axis by axis."""
    dl, dq = k.d_l, k.d_q
    return ((dl[0] + dq[0] * abs(u)) * u, (dl[1] + dq[1] * abs(v)) * v,
            (dl[2] + dq[2] * abs(w)) * w, (dl[3] + dq[3] * abs(r)) * r)


def damping_slope(k: Coefficients, u, v, w, r):
    """d(D(v) v)/dv = diag(D_l + 2 D_q |v|) (C^1 at v = 0)."""
    dl, dq = k.d_l, k.d_q
    return (dl[0] + 2.0 * dq[0] * abs(u), dl[1] + 2.0 * dq[1] * abs(v),
            dl[2] + 2.0 * dq[2] * abs(w), dl[3] + 2.0 * dq[3] * abs(r))


def forces(k: Coefficients, u, v, w, r, u_c=0.0, v_c=0.0, w_c=0.0):
    """n = C_RB(v) v + C_A(v_r) v_r + D(v_r) v_r + g - M_A v_c_dot, so that
    M v_dot = tau - n; the current (u_c, v_c, w_c) in the body frame (0: still
    water, where n = C(v) v + D(v) v + g)."""
    m, (A_u, A_v, _, _) = k.m, k.A
    u_r, v_r, w_r = u - u_c, v - v_c, w - w_c
    D_u, D_v, D_w, D_r = damping(k, u_r, v_r, w_r, r)
    return (-m * v * r - A_v * v_r * r + D_u - A_u * r * v_c,
            m * u * r + A_u * u_r * r + D_v + A_v * r * u_c,
            D_w + k.g_z,
            (A_v - A_u) * u_r * v_r + D_r)


def acceleration(k: Coefficients, u, v, w, r, X, Y, Z, N, u_c=0.0, v_c=0.0, w_c=0.0):
    """v_dot = M^-1 (tau - n), eq. (2) solved (:func:`forces`)."""
    n0, n1, n2, n3 = forces(k, u, v, w, r, u_c, v_c, w_c)
    mi = k.M_inv
    return mi[0] * (X - n0), mi[1] * (Y - n1), mi[2] * (Z - n2), mi[3] * (N - n3)


def current_in_body(c, s, current):
    """v_c = R(psi)^T v_c^n for the NED current (V_n, V_e[, V_d]); None: still water."""
    if current is None:
        return 0.0, 0.0, 0.0
    u_c, v_c = to_body(c, s, current[0], current[1])
    return u_c, v_c, (current[2] if len(current) > 2 else 0.0)


def state_rate(k: Coefficients, x, tau, current=None) -> list:
    """d/dt [p, v] of eq. (1)-(2) for the 8-state x = [p, v] (v over the
    ground), tau and the NED current (or None) held."""
    c, s = cos_sin(x[3])
    u, v, w, r = x[4], x[5], x[6], x[7]
    u_c, v_c, w_c = current_in_body(c, s, current)
    return [*pose_rate(c, s, u, v, w, r), *acceleration(k, u, v, w, r, *tau, u_c, v_c, w_c)]


def rk4(k: Coefficients, x: list, tau, dt: float, current=None) -> list:
    """One classical Runge-Kutta step of :func:`state_rate` (tau and the
    current held) on the 8-state x = [p, v].  The rate depends on psi and v
    only, and its z and psi rows are w and r themselves, so each stage
    evaluates eq. (1)'s horizontal rows and eq. (2), and the stages' w and r
    carry the rest (the same arithmetic as the generic scheme; this runs in
    the physics loop)."""
    X, Y, Z, N = tau
    cos, sin, ned, acc = math.cos, math.sin, to_ned, acceleration

    if current is None:
        def stage(psi, u, v, w, r):
            c, s = cos(psi), sin(psi)
            x_dot, y_dot = ned(c, s, u, v)
            u_dot, v_dot, w_dot, r_dot = acc(k, u, v, w, r, X, Y, Z, N)
            return x_dot, y_dot, u_dot, v_dot, w_dot, r_dot
    else:
        def stage(psi, u, v, w, r):
            c, s = cos(psi), sin(psi)
            x_dot, y_dot = ned(c, s, u, v)
            u_c, v_c, w_c = current_in_body(c, s, current)
            u_dot, v_dot, w_dot, r_dot = acc(k, u, v, w, r, X, Y, Z, N, u_c, v_c, w_c)
            return x_dot, y_dot, u_dot, v_dot, w_dot, r_dot

    half = 0.5 * dt
    x0, y0, z0, psi, u, v, w, r = x
    xd1, yd1, ud1, vd1, wd1, rd1 = stage(psi, u, v, w, r)
    w2, r2 = w + half * wd1, r + half * rd1
    xd2, yd2, ud2, vd2, wd2, rd2 = stage(psi + half * r, u + half * ud1, v + half * vd1, w2, r2)
    w3, r3 = w + half * wd2, r + half * rd2
    xd3, yd3, ud3, vd3, wd3, rd3 = stage(psi + half * r2, u + half * ud2, v + half * vd2, w3, r3)
    w4, r4 = w + dt * wd3, r + dt * rd3
    xd4, yd4, ud4, vd4, wd4, rd4 = stage(psi + dt * r3, u + dt * ud3, v + dt * vd3, w4, r4)
    h6 = dt / 6.0
    return [x0 + h6 * (xd1 + 2.0 * xd2 + 2.0 * xd3 + xd4), y0 + h6 * (yd1 + 2.0 * yd2 + 2.0 * yd3 + yd4),
            z0 + h6 * (w + 2.0 * w2 + 2.0 * w3 + w4), psi + h6 * (r + 2.0 * r2 + 2.0 * r3 + r4),
            u + h6 * (ud1 + 2.0 * ud2 + 2.0 * ud3 + ud4), v + h6 * (vd1 + 2.0 * vd2 + 2.0 * vd3 + vd4),
            w + h6 * (wd1 + 2.0 * wd2 + 2.0 * wd3 + wd4), r + h6 * (rd1 + 2.0 * rd2 + 2.0 * rd3 + rd4)]


def inverse_dynamics(k: Coefficients, u, v, w, r, u_dot, v_dot, w_dot, r_dot, u_c=0.0, v_c=0.0, w_c=0.0):
    """tau = M v_dot + n, eq. (2) solved for the force."""
    n0, n1, n2, n3 = forces(k, u, v, w, r, u_c, v_c, w_c)
    M = k.M
    return M[0] * u_dot + n0, M[1] * v_dot + n1, M[2] * w_dot + n2, M[3] * r_dot + n3


# -- the Jacobian of eq. (2) ---------------------------------------------------------------
def acceleration_jacobian(k: Coefficients, c, s, u, v, w, r, current=None):
    """d v_dot / d [psi, u, v, w, r, V_n, V_e] (tau held) as four rows of
    seven, in the horizontal NED current (V_n, V_e) (None: still water, where
    the psi column is zero).

    v_dot depends on psi and the current only through (u_c, v_c) = R(psi)^T
    (V_n, V_e), so d/dpsi = v_c d/du_c - u_c d/dv_c, d/dV_n = c d/du_c -
    s d/dv_c and d/dV_e = s d/du_c + c d/dv_c."""
    m, (A_u, A_v, _, _), mi = k.m, k.A, k.M_inv
    u_c, v_c, _ = current_in_body(c, s, current)
    u_r, v_r = u - u_c, v - v_c
    d0, d1, d2, d3 = damping_slope(k, u_r, v_r, w, r)
    dA = A_v - A_u
    zero = 0.0 * u
    # each row over [u, v, w, r, u_c, v_c]
    rows = [(-mi[0] * d0, mi[0] * (m + A_v) * r, zero, mi[0] * (m * v + A_v * v_r + A_u * v_c),
             mi[0] * d0, mi[0] * (A_u - A_v) * r),
            (-mi[1] * (m + A_u) * r, -mi[1] * d1, zero, -mi[1] * (m * u + A_u * u_r + A_v * u_c),
             mi[1] * (A_u - A_v) * r, mi[1] * d1),
            (zero, zero, -mi[2] * d2, zero, zero, zero),
            (-mi[3] * dA * v_r, -mi[3] * dA * u_r, zero, -mi[3] * d3, mi[3] * dA * v_r, mi[3] * dA * u_r)]
    return [[q_u * v_c - q_v * u_c, a0, a1, a2, a3, q_u * c - q_v * s, q_u * s + q_v * c]
            for a0, a1, a2, a3, q_u, q_v in rows]
