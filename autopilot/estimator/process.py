"""The process model: eq. (1)-(2) over one step, its Jacobian and its noise.

The state x = [x, y, z, psi, u, v, w, r] (NED pose, body velocity), with
the current states also [V_n, V_e].  Over a step dt the midpoint rule:

    v_m = v + dt/2 a,   phi = psi + dt/2 r_m,   p_next = p + dt J(phi) v_m,
    v_next = v + dt a,  c_next = c,

a = v_dot of eq. (2) (:meth:`uuv_core.falcon.Falcon.acceleration_in_current`:
in still water without the current states) for the dynamic prediction, a = 0
for the kinematic one.  F = d x_next / d x is the identity but for the rows
of p and v against the columns of psi, v and c, by the chain rule through
v_m and phi, with A = d a / d [psi, v, c] (the kernel's Jacobian):

    D v_m = [0 I 0] + dt/2 A,      D phi = e_psi + dt/2 D r_m,
    D p_xy = dt (J(phi) D v_m,xy + dJ(phi)/dphi v_m,xy D phi),
    D z = dt D w_m,  D psi = e_psi + dt D r_m,  D v_next = [0 I 0] + dt A.

It runs once per control step on 4- to 10-vectors, where numpy's per-call
overhead dominates: the arithmetic is on floats, the rotations the kernel's
(:mod:`uuv_core.dynamics`).
"""
from __future__ import annotations

import math

import numpy as np
from filterpy.common import Q_continuous_white_noise

from uuv_core import dynamics
from uuv_core.falcon import Falcon

DIM_X = 8  #: the pose and the body velocity


def _block_index(dim: int) -> np.ndarray:
    """Flat indices of F's rows x..r against its columns psi..(V_e), row by row."""
    return np.array([dim * i + j for i in range(DIM_X) for j in range(3, dim)])


_BLOCK = {DIM_X: _block_index(DIM_X), DIM_X + 2: _block_index(DIM_X + 2)}
#: the kinematic F's entries besides the identity: x and y against psi, u, v, r; z against w; psi against r
_KINEMATIC = {n: np.array([0 * n + 3, 0 * n + 4, 0 * n + 5, 0 * n + 7, n + 3, n + 4, n + 5, n + 7,
                           2 * n + 6, 3 * n + 7]) for n in (DIM_X, DIM_X + 2)}
_EYE = {DIM_X: np.eye(DIM_X), DIM_X + 2: np.eye(DIM_X + 2)}
#: [0 I 0] = d v / d [psi, u, v, w, r, V_n, V_e][:ncol], 4 rows, and e_psi
_E = {n: [[1.0 if j == i + 1 else 0.0 for j in range(n)] for i in range(4)] for n in (5, 7)}
_E_PSI = {n: [1.0] + [0.0] * (n - 1) for n in (5, 7)}


def transition(x, dt: float, model: Falcon | None = None, tau=None) -> tuple[np.ndarray, np.ndarray]:
    """(x_next, F) for the 8- or 10-component state x: dynamic with ``model``
    and ``tau``, kinematic (a = 0) when either is None (module docstring)."""
    x = x.tolist() if isinstance(x, np.ndarray) else [float(e) for e in x]
    dim = len(x)
    psi, v, c = x[3], x[4:8], x[8:10]
    ncol = dim - 3  # the columns psi, u, v, w, r[, V_n, V_e]
    E, e_psi = _E[ncol], _E_PSI[ncol]
    h = 0.5 * dt
    if model is None or tau is None:
        a = [0.0, 0.0, 0.0, 0.0]
        Dvm = Dv = E  # D v_m = D v_next = [0 I 0]
    else:
        tau = tau.tolist() if isinstance(tau, np.ndarray) else list(tau)
        a, A = model.acceleration_in_current(psi, v, c or None, tau)  # a = v_dot, A = d a / d [psi, v, c]
        Dvm, Dv = [], []
        for i, Ai in enumerate(A):
            Dvm.append([h * d for d in Ai[:ncol]])  # D v_m = [0 I 0] + dt/2 A
            Dv.append([dt * d for d in Ai[:ncol]])  # D v_next = [0 I 0] + dt A
            Dvm[i][i + 1] += 1.0
            Dv[i][i + 1] += 1.0
    u, vv, w, r = v
    u_m, v_m, w_m, r_m = u + h * a[0], vv + h * a[1], w + h * a[2], r + h * a[3]  # v_m = v + dt/2 a
    phi = psi + h * r_m
    cs, sn = math.cos(phi), math.sin(phi)
    dx, dy = dynamics.to_ned(cs, sn, u_m, v_m)
    x_next = [x[0] + dt * dx, x[1] + dt * dy, x[2] + dt * w_m, psi + dt * r_m,
              u + dt * a[0], vv + dt * a[1], w + dt * a[2], r + dt * a[3], *c]
    ex, ey = dynamics.heading_derivative(cs, sn, u_m, v_m)  # d J(phi) v_m / d phi
    F = _EYE[dim].copy()
    if Dvm is E:  # kinematic: D v_m = [0 I 0], D phi = e_psi + dt/2 e_r, the same rule written out
        (xu, yu), (xv, yv) = dynamics.to_ned(cs, sn, dt, 0.0), dynamics.to_ned(cs, sn, 0.0, dt)
        F.put(_KINEMATIC[dim], [dt * ex, xu, xv, h * dt * ex, dt * ey, yu, yv, h * dt * ey, dt, dt])
        return np.array(x_next), F
    # D p_xy = dt (J(phi) D v_m,xy + dJ/dphi v_m,xy D phi), D z = dt D w_m, D psi = e_psi + dt D r_m
    Dx, Dy, Dpsi = [], [], []
    for d0, d1, d3, ep in zip(Dvm[0], Dvm[1], Dvm[3], e_psi):
        dphi = ep + h * d3  # D phi = e_psi + dt/2 D r_m
        bx, by = dynamics.to_ned(cs, sn, d0, d1)
        Dx.append(dt * (bx + ex * dphi))
        Dy.append(dt * (by + ey * dphi))
        Dpsi.append(ep + dt * d3)
    F.put(_BLOCK[dim], Dx + Dy + [dt * e for e in Dvm[2]] + Dpsi + Dv[0] + Dv[1] + Dv[2] + Dv[3])
    return np.array(x_next), F


class ProcessNoise:
    """Q(dt, psi) = T Q_body(dt) T^T, T = blockdiag(J(psi), I).

    The noise acts on the body acceleration: Q_body is filterpy's
    ``Q_continuous_white_noise(2, dt, block_size=4, order_by_dim=False)``
    (its ordering [x y z psi u v w r] is this state's) scaled per axis by the
    spectral densities ``psd``, and T turns its position block to NED.  With
    the current states (``current_psd``) Q gains their random walk's
    q_c dt (Fossen 2011, sec. 8.3).  Q_body is recomputed when dt changes.
    """

    def __init__(self, psd, current_psd: float | None = None):
        self.scale = np.sqrt(np.outer(np.tile(psd, 2), np.tile(psd, 2)))
        self.current_psd = current_psd
        self.dim = DIM_X if current_psd is None else DIM_X + 2
        self._rotation = [0, self.dim, 1, self.dim + 1]  # T[0, 0], T[1, 0], T[0, 1], T[1, 1]
        self._dt = None
        self._body = None

    def body(self, dt: float) -> np.ndarray:
        """Q_body(dt) (read-only)."""
        if dt != self._dt:
            Q = Q_continuous_white_noise(2, dt=dt, spectral_density=1.0, block_size=4,
                                         order_by_dim=False) * self.scale
            if self.current_psd is not None:
                Q = np.pad(Q, (0, 2))
                Q[DIM_X, DIM_X] = Q[DIM_X + 1, DIM_X + 1] = self.current_psd * dt
            Q.setflags(write=False)
            self._dt, self._body = dt, Q
        return self._body

    def __call__(self, dt: float, psi: float) -> np.ndarray:
        c, s = math.cos(psi), math.sin(psi)
        T = _EYE[self.dim].copy()
        T.put(self._rotation, [*dynamics.to_ned(c, s, 1.0, 0.0), *dynamics.to_ned(c, s, 0.0, 1.0)])  # J(psi) e_x, e_y
        return T.dot(self.body(dt)).dot(T.T)
