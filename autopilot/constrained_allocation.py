"""Saturation-aware thrust allocation with axis priorities (OSQP).

Eq. (8) inverts B_bar exactly, so a generalised force beyond the thrusters
gives a demand with some |T_bar_i| > 1, and clipping each thruster on its own
then changes the *direction* of the force the thrusters produce: on the
Falcon the four horizontal thrusters share surge, sway and yaw, and a surge
demand past the limit, clipped per thruster, cancels the yaw moment entirely
(T = [X+Y+N, X-Y-N, X+Y-N, X-Y+N] with X = 1.5, N = 0.3 clips to four equal
thrusts, N = 0).  The heading is then lost and the run stays saturated.

Here the allocation is the constrained least-squares problem of marine
thrust allocation (Johansen & Fossen 2013, "Control allocation -- A
survey", Automatica 49(5), sec. 2.2.2 and eq. 12):

    min_T  || W (B_bar T - tau_bar) ||^2 + eps ||T||^2
    s.t.   -1 <= T_i <= 1

with tau_bar = tau / tau_m (eq. 6-7) and W = diag(w_X, w_Y, w_Z, w_N).
Large weights on yaw and heave make the optimiser give up surge and sway
first: the force the thrusters cannot deliver is taken from the axes whose
error the kinematic law recovers from, not from the heading, whose loss
turns the whole path.  eps ||T||^2 makes the problem strictly convex (one
solution, the minimum-norm one when the demand is feasible).

Why a QP and not PX4/ArduSub-style desaturation: the Falcon's horizontal
thrusters are four for three coupled axes, with a free null-space direction
[1, 1, -1, -1]; desaturation by per-axis scaling in priority order ignores
that direction and the coupling, while the QP uses both and is exact (at
the optimum) for any weights.  The problem is 5 variables with box
constraints; OSQP (Stellato et al. 2020) is set up once with the constant
Hessian and only the linear term changes per step, warm-started.
"""
from __future__ import annotations

import numpy as np
import osqp
from scipy import sparse

from uuv_core.params import Param, ParamGroup
from uuv_core.thrusters import ThrusterLayout

#: [robust]: fbstt_robust's allocation
PARAMS = ParamGroup("robust", (
    Param("qp_allocation", "RB_QP_ALLOC", 1, 0, 1, "", "fbstt_robust allocation: 1 the prioritised QP beyond "
          "the limits, 0 eq. (8) with each thruster clipped", integer=True),
    Param("weights[0]", "RB_W_X", 1.0, 0.0, 1000.0, "", "Allocation weight of the surge residual", min_open=True),
    Param("weights[1]", "RB_W_Y", 1.0, 0.0, 1000.0, "", "Allocation weight of the sway residual", min_open=True),
    Param("weights[2]", "RB_W_Z", 100.0, 0.0, 1000.0, "", "Allocation weight of the heave residual",
          min_open=True),
    Param("weights[3]", "RB_W_N", 100.0, 0.0, 1000.0, "", "Allocation weight of the yaw residual", min_open=True),
    Param("regularisation", "RB_QP_EPS", 1e-4, 0.0, 1.0, "", "eps of eps ||T||^2 in the allocation QP",
          min_open=True),
))


class PrioritisedAllocator:
    """Box-constrained weighted least-squares allocation (module docstring)."""

    #: OSQP settings: tolerances far below a thruster command's resolution
    settings = dict(verbose=False, eps_abs=1e-7, eps_rel=1e-7, polishing=False, warm_starting=True, max_iter=400)

    def __init__(self, thrusters: ThrusterLayout, weights, regularisation: float):
        weights = np.asarray(weights, dtype=float)
        if weights.shape != (4,) or not np.all(np.isfinite(weights)) or np.any(weights <= 0.0):
            raise ValueError(f"allocation weights must be 4 positive numbers, got {weights!r}")
        if not (np.isfinite(regularisation) and regularisation > 0.0):
            raise ValueError(f"allocation regularisation must be positive, got {regularisation}")
        self.thrusters = thrusters
        self.tau_m = thrusters.tau_m
        self.B_bar = thrusters.B_bar
        self.weights = weights
        self.regularisation = float(regularisation)
        W2 = np.diag(weights ** 2)
        n = self.B_bar.shape[1]
        # 1/2 T^T P T + q^T T with P = 2 (B_bar^T W^2 B_bar + eps I), q = -2 B_bar^T W^2 tau_bar
        P = 2.0 * (self.B_bar.T @ W2 @ self.B_bar + self.regularisation * np.eye(n))
        self._q_map = -2.0 * self.B_bar.T @ W2
        self._solver = osqp.OSQP()
        self._solver.setup(P=sparse.triu(sparse.csc_matrix(P), format="csc"), q=np.zeros(n),
                           A=sparse.identity(n, format="csc"), l=-np.ones(n), u=np.ones(n), **self.settings)

    def allocate(self, tau: np.ndarray) -> np.ndarray:
        """Normalised thrusts T_bar (5,), |T_bar_i| <= 1, for the generalised force tau (4,)."""
        tau_bar = np.asarray(tau, dtype=float) / self.tau_m
        self._solver.update(q=self._q_map @ tau_bar)
        result = self._solver.solve(raise_error=False)
        if result.info.status_val not in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE):
            # cannot happen for a strictly convex box QP; keep the thrusters within limits regardless
            return np.clip(self.thrusters.B_bar_pinv @ tau_bar, -1.0, 1.0)
        return np.clip(result.x, -1.0, 1.0)

    def forces(self, T_bar: np.ndarray) -> np.ndarray:
        """tau produced by T_bar (eq. 5-7)."""
        return self.thrusters.forces(T_bar)
