"""Model predictive control baseline (docs/paper.md).

A constraint-aware trajectory-tracking MPC on the same 4-DOF Falcon model as
the cascade controllers (paper eq. 1-2 with the allocation of eq. 7), so that
the paper's efficiency comparison (its Fig. 8) is made against an honest,
tuned competitor rather than a strawman.

State and input::

    x = [x, y, z, psi, u, v, w, r]      (NED pose, body velocity)
    T_bar (5,)                          normalised thrusts, tau = tau_m * (B_bar @ T_bar)

Formulation (one QP per control period):

* **Linear time-varying along the reference.**  At every prediction step
  k = 0..N the model is linearised at the reference state x_r(k) (pose and
  body velocity from ``trajectory.sample(t + k dt)``) and the reference input
  T_r(k), obtained by inverse dynamics of the reference body velocity and
  acceleration: tau_r = M v_dot_r + C(v_r) v_r + D(v_r) v_r + g,
  T_r = B_bar^+ (tau_r / tau_m).  The Jacobians of eq. (1)-(2) are analytic
  (:func:`jacobians`), tested against finite differences.
* **Exact zero-order-hold discretisation** at the control period dt of the
  affine linearisation x_dot ~ f(x_r, T_r) + A (x - x_r) + B (T - T_r):
  exp([[A, B, f], [0, 0, 0]] dt) = [[A_d, B_d, Gamma f], [0, I, 0]], computed
  for all N+1 steps at once by a batched Taylor series with scaling and
  squaring (:func:`expm_batched`, equal to scipy.linalg.expm to 1e-11,
  about 40x faster than scipy's batched expm here).  In deviation variables
  dx = x - x_r, dT = T - T_r the prediction model is
  dx(k+1) = A_d(k) dx(k) + B_d(k) dT(k) + e(k) with the affine residual
  e(k) = x_r(k) + Gamma(k) f(x_r(k), T_r(k)) - x_r(k+1): the one-step defect of
  the reference under the discretised model, ~0 for a dynamically consistent
  reference, so the reference itself is (to second order) a solution.
* **Cost** sum_k dx' Q dx + dT' R dT + dx(N)' P dx(N), with Q = diag(q_position,
  q_velocity), R = diag(r_thrust) and P from the discrete algebraic Riccati
  equation (scipy.linalg.solve_discrete_are) of the linearisation at the
  *terminal* reference point x_r(N), so that a short horizon behaves like the
  infinite-horizon LQR beyond it.  With q_x == q_y the Riccati solution is
  computed once in the reference-heading frame and rotated (the linearisation
  depends on psi_r only through the rotation J(psi_r)), and re-solved only
  when the terminal reference body velocity changes (once for the helix).
* **Hard constraints** |T_bar_i| <= 1 on every input of the horizon
  (-1 - T_r <= dT <= 1 - T_r); no state constraints, so the QP is always
  feasible.
* **Bounded initial error.**  The linearisation about the reference is only
  valid near it (the heading enters the kinematics through J(psi)).  Far
  from the reference (a 10 m offset at mission start) the position part of
  the initial deviation is scaled down to ``max_position_error`` (default
  2 m) before it enters the QP: the vehicle then closes in at the speed the
  MPC chooses for a 2 m error, much as the fuzzy law of eq. (11)-(13) bounds
  the cascade's correction.  Inside that radius the MPC sees the true error.
* **Heading wrap.**  The reference heading is unwrapped; the measured heading
  is mapped to the equivalent angle nearest the reference's, psi_r + wrap(psi
  - psi_r), so the heading error is always in [-pi, pi).
* **Sparse QP, OSQP 1.x, warm-started.**  Decision variables are all states
  and inputs of the horizon, the dynamics are equality constraints (scipy
  CSC).  The sparsity pattern is fixed at construction (it is the structural
  closure of the model's Jacobians, so it never changes); each step only the
  numbers are written (``update(Px=..., Ax=..., l=..., u=...)``), built with
  vectorised numpy through precomputed index maps, and the solver is
  warm-started from the previous primal/dual solution shifted by one step.
* **Failures.**  If OSQP does not report ``solved`` (max_iter, inaccurate,
  numerical trouble) the controller applies the previous plan shifted by the
  steps elapsed, or, once that is used up, the reference input clipped to
  the limits, and counts the failure (``failures``).  A non-finite pose or
  velocity gives the clipped reference input without touching the solver or
  its warm start (``invalid_inputs``).  The output is never NaN.

The QP solution satisfies the bounds up to OSQP's tolerance eps_abs; the
demanded T_bar is projected onto [-1, 1] to remove that residue (the largest
residue seen is kept in ``max_bound_residual`` for the record).

Beyond the trajectory's end (t + k dt > duration) the prediction reference
continues the final sample at its constant body velocity (:func:`extrapolate`):
a trajectory that ends at rest is held, the paper's helix goes on as a helix.
The clamped sample (final pose with a nonzero velocity) would ask for two
contradictory things and make the MPC brake before the end of the helix.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp

from uuv_core import dynamics as kernel
from uuv_core.gnc import ssa
from uuv_core.config import Section
from uuv_core.params import Param, ParamGroup
from uuv_core.falcon import Falcon

from .reference import Reference, Trajectory
from .trajectory_controller import ControlOutput, WaterEstimate

NX = 8  #: state dimension [x, y, z, psi, u, v, w, r]
NU = 5  #: input dimension T_bar


# ---------------------------------------------------------------------------
# Model: continuous dynamics and analytic Jacobians (batched over leading axes)
# ---------------------------------------------------------------------------
def dynamics(model: Falcon, x: np.ndarray, T_bar: np.ndarray, d: np.ndarray | None = None) -> np.ndarray:
    """x_dot = f(x, T_bar) of eq. (1)-(2) (:mod:`uuv_core.dynamics`); x (..., 8),
    T_bar (..., 5) -> (..., 8); ``d`` a constant generalised force the model
    lacks (4,), added to tau."""
    x = np.asarray(x, dtype=float)
    tau = model.tau_m * (np.asarray(T_bar, dtype=float) @ model.B_bar.T)
    if d is not None:
        tau = tau + d
    c, s = kernel.cos_sin(x[..., 3])
    u, v, w, r = np.moveaxis(x[..., 4:], -1, 0)
    p_dot = kernel.pose_rate(c, s, u, v, w, r)
    v_dot = kernel.acceleration(model.k, u, v, w, r, *np.moveaxis(tau, -1, 0))
    return np.stack(np.broadcast_arrays(*p_dot, *v_dot), axis=-1)


def input_matrix(model: Falcon) -> np.ndarray:
    """df/dT_bar (8, 5): constant, M^-1 diag(tau_m) B_bar in the velocity rows."""
    B = np.zeros((NX, NU))
    B[4:, :] = (model.M_inv_diag * model.tau_m)[:, None] * model.B_bar
    return B


def jacobians(model: Falcon, x: np.ndarray, T_bar: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Analytic Jacobians (A = df/dx, B = df/dT_bar) of eq. (1)-(2) at x (..., 8).

    Kinematics p_dot = J(psi) v:  d/dpsi = [R(psi) [-v, u], 0, 0],  d/dv = J(psi).
    Dynamics v_dot = M^-1 (tau - C(v) v - D(v) v - g): d v_dot / dv is the
    model's (:meth:`uuv_core.falcon.Falcon.acceleration_jacobian`).
    B does not depend on the state (the thrust map is linear).
    """
    x = np.asarray(x, dtype=float)
    batch = x.shape[:-1]
    vel = x[..., 4:]
    c, s = kernel.cos_sin(x[..., 3])
    A = np.zeros(batch + (NX, NX))
    A[..., 0, 3], A[..., 1, 3] = kernel.heading_derivative(c, s, x[..., 4], x[..., 5])
    A[..., 0, 4] = c
    A[..., 0, 5] = -s
    A[..., 1, 4] = s
    A[..., 1, 5] = c
    A[..., 2, 6] = 1.0
    A[..., 3, 7] = 1.0
    A[..., 4:, 4:] = model.acceleration_jacobian(vel)
    B = np.broadcast_to(input_matrix(model), batch + (NX, NU)).copy()
    return A, B


def reference_input(model: Falcon, v_ref: np.ndarray, v_dot_ref: np.ndarray,
                    d: np.ndarray | None = None) -> np.ndarray:
    """Inverse dynamics: T_r = B_bar^+ (tau_r / tau_m), tau_r = M v_dot + C v + D v + g - d (batched):
    the target input, with the disturbance ``d`` cancelled (offset-free MPC)."""
    tau = model.inverse_dynamics(v_ref, v_dot_ref)
    if d is not None:
        tau = tau - d
    return (tau / model.tau_m) @ model.B_bar_pinv.T


def expm_batched(M: np.ndarray, order: int = 10) -> np.ndarray:
    """Matrix exponential of a stack (..., n, n): Taylor series with scaling and squaring.

    The stack is scaled by 2^-s so that its largest infinity norm is <= 0.25,
    the series summed to ``order`` (remainder < 0.25^11 / 11! ~ 6e-15 relative)
    and squared s times.  At dt = 0.02 s the Falcon's blocks have norm ~0.2,
    so s = 0 and this is 10 batched matrix products.
    """
    norm = float(np.max(np.sum(np.abs(M), axis=-1))) if M.size else 0.0
    s = max(0, int(math.ceil(math.log2(norm / 0.25)))) if norm > 0.25 else 0
    X = M / (2.0 ** s)
    n = M.shape[-1]
    eye = np.broadcast_to(np.eye(n), M.shape)
    result = eye + X
    term = X
    for k in range(2, order + 1):
        term = term @ X / k
        result = result + term
    for _ in range(s):
        result = result @ result
    return result


def extrapolate(end: Reference, tau: float) -> np.ndarray:
    """State [p, v] reached ``tau`` s after ``end`` at constant body velocity end.v.

    Exact for constant (u, v, w, r): the heading turns at r and the horizontal
    velocity J(psi) [u, v] integrates to tau sinc(r tau / 2) R(psi_e + r tau / 2) [u, v].
    A trajectory that ends at rest is thus held; the helix continues as a helix.
    """
    u, v, w, r = (float(c) for c in end.v)
    psi_e = float(end.p[3])
    half = 0.5 * r * tau
    scale = tau * float(np.sinc(half / math.pi))
    dx, dy = kernel.to_ned(math.cos(psi_e + half), math.sin(psi_e + half), u, v)
    p = np.array([end.p[0] + scale * dx, end.p[1] + scale * dy, end.p[2] + w * tau, psi_e + r * tau])
    return np.concatenate([p, [u, v, w, r]])


# ---------------------------------------------------------------------------
# Settings
# ---------------------------------------------------------------------------
#: [mpc]: horizon and weights (MAVLink parameters) and the QP solver's settings.
#: ``r_thrust`` may instead be a list of five weights (one per thruster, no parameter).
PARAMS = ParamGroup("mpc", (
    Param("horizon_steps", "MPC_HORIZON", 25, 20, 200, "steps", "MPC prediction horizon (control periods)",
          integer=True),
    Param("q_position[0]", "MPC_Q_X", 2500.0, 0.0, 1e6, "1/m^2", "MPC weight on the x error"),
    Param("q_position[1]", "MPC_Q_Y", 2500.0, 0.0, 1e6, "1/m^2", "MPC weight on the y error"),
    Param("q_position[2]", "MPC_Q_Z", 2500.0, 0.0, 1e6, "1/m^2", "MPC weight on the depth error"),
    Param("q_position[3]", "MPC_Q_PSI", 1000.0, 0.0, 1e6, "1/rad^2", "MPC weight on the heading error"),
    Param("q_velocity[0]", "MPC_Q_U", 25.0, 0.0, 1e6, "s^2/m^2", "MPC weight on the surge velocity error"),
    Param("q_velocity[1]", "MPC_Q_V", 25.0, 0.0, 1e6, "s^2/m^2", "MPC weight on the sway velocity error"),
    Param("q_velocity[2]", "MPC_Q_W", 25.0, 0.0, 1e6, "s^2/m^2", "MPC weight on the heave velocity error"),
    Param("q_velocity[3]", "MPC_Q_R", 25.0, 0.0, 1e6, "s^2/rad^2", "MPC weight on the yaw rate error"),
    Param("r_thrust", "MPC_R_THRUST", 4.0, 0.0, 1e4, "",
          "MPC weight on the thrust deviation from the reference thrust (all thrusters)", min_open=True),
    Param("max_position_error", "MPC_MAX_POS_ERR", 2.0, 0.0, 100.0, "m",
          "Cap on the position deviation the MPC's QP sees (linearisation validity)", min_open=True),
    Param("disturbance", "MPC_DIST", 1, 0, 1, "", "1: offset-free MPC, the estimator's disturbance force "
          "in the prediction model and the target input (needs EKF_DIST)", integer=True),
    Param("max_iter", None, 400, 1, None, "", "OSQP iteration limit", integer=True),
    Param("eps_abs", None, 1e-4, 0.0, None, "", "OSQP absolute tolerance", min_open=True),
    Param("eps_rel", None, 1e-4, 0.0, None, "", "OSQP relative tolerance"),
))
_SCALAR = ParamGroup("mpc", tuple(p for p in PARAMS.params if p.key != "r_thrust"))


@dataclass(frozen=True)
class MPCSettings:
    """Tuning of the MPC; see configs/autopilot.toml [mpc] for the justification.

    Weights follow Bryson's rule, 1 / (acceptable deviation)^2, on the
    deviations from the reference (state) and from the reference input
    (thrust).  The defaults here are the recommended values.
    """

    horizon_steps: int = 25
    q_position: tuple[float, float, float, float] = (2500.0, 2500.0, 2500.0, 1000.0)
    q_velocity: tuple[float, float, float, float] = (25.0, 25.0, 25.0, 25.0)
    r_thrust: tuple[float, float, float, float, float] = (4.0, 4.0, 4.0, 4.0, 4.0)
    max_iter: int = 400
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    polishing: bool = False
    max_position_error: float = 2.0
    disturbance: bool = True  #: offset-free: the estimated disturbance force in the model

    def __post_init__(self) -> None:
        r_thrust = self.r_thrust
        if np.ndim(r_thrust) == 0:  # one number for all five thrusters
            r_thrust = (r_thrust,) * NU
        for name, value in (("q_position", self.q_position), ("q_velocity", self.q_velocity),
                            ("r_thrust", r_thrust)):
            object.__setattr__(self, name, tuple(float(c) for c in np.ravel(value)))
        if int(self.horizon_steps) < 20:
            raise ValueError(f"horizon_steps must be >= 20, got {self.horizon_steps}")
        for name, length in (("q_position", 4), ("q_velocity", 4), ("r_thrust", NU)):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (length,) or not np.all(np.isfinite(value)):
                raise ValueError(f"{name} must be {length} finite numbers, got {getattr(self, name)!r}")
        if np.any(np.asarray(self.q_position) < 0) or np.any(np.asarray(self.q_velocity) < 0):
            raise ValueError("state weights must be >= 0")
        if np.any(np.asarray(self.r_thrust) <= 0):
            raise ValueError("r_thrust must be > 0 (the QP must be strictly convex in the inputs)")
        if not self.max_position_error > 0:
            raise ValueError("max_position_error must be > 0")
        if int(self.max_iter) < 1 or not self.eps_abs > 0 or not self.eps_rel >= 0:
            raise ValueError("invalid OSQP settings")

    @classmethod
    def from_config(cls, section: Section) -> "MPCSettings":
        if isinstance(section.to_dict().get("r_thrust"), list):
            g = _SCALAR.read(section)
            r_thrust: tuple[float, ...] | float = tuple(section.vector("r_thrust", NU, gt=0.0))
        else:
            g = PARAMS.read(section)
            r_thrust = g["r_thrust"]
        return cls(
            horizon_steps=g["horizon_steps"],
            q_position=tuple(g["q_position"]),
            q_velocity=tuple(g["q_velocity"]),
            r_thrust=r_thrust,
            max_iter=g["max_iter"],
            eps_abs=g["eps_abs"],
            eps_rel=g["eps_rel"],
            polishing=section.boolean("polishing", default=False),
            max_position_error=g["max_position_error"],
            disturbance=bool(g["disturbance"]),
        )


# ---------------------------------------------------------------------------
# Controller
# ---------------------------------------------------------------------------
def _structural_closure(S: np.ndarray) -> np.ndarray:
    """Boolean pattern of exp(S) for a structural pattern S: I + reachability."""
    n = S.shape[0]
    R = np.eye(n, dtype=bool) | S
    while True:
        R_next = R | ((R.astype(int) @ S.astype(int)) > 0)
        if np.array_equal(R_next, R):
            return R
        R = R_next


def _rotation(psi: float) -> np.ndarray:
    """State transform T(psi) = blockdiag(R(psi), I_6) with R the 2-D rotation."""
    c, s = math.cos(psi), math.sin(psi)
    T = np.eye(NX)
    T[0, 0], T[0, 1], T[1, 0], T[1, 1] = c, -s, s, c
    return T


class ModelPredictiveController:
    """LTV-MPC with hard thrust limits, OSQP, warm start; a TrajectoryController."""

    name = "mpc"

    def __init__(self, model: Falcon, settings: MPCSettings | None = None, dt: float = 0.02):
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.model = model
        self.settings = settings if settings is not None else MPCSettings()
        self.dt = float(dt)
        st = self.settings
        self.N = N = int(st.horizon_steps)
        self.Q = np.diag(np.concatenate([st.q_position, st.q_velocity]).astype(float))
        self.R = np.diag(np.asarray(st.r_thrust, dtype=float))
        self._B_c = input_matrix(model)
        self._rotate_dare = st.q_position[0] == st.q_position[1]

        # --- structural pattern of A_d (8x8) and B_d (8x5) -------------------
        # Entries of df/dx that can be non-zero at some state (see jacobians);
        # the pattern of exp([[A, B], [0, 0]] dt) is its reachability closure,
        # the same for every linearisation point, so the QP pattern is fixed.
        A_struct = np.zeros((NX, NX), dtype=bool)
        A_struct[0, [3, 4, 5]] = A_struct[1, [3, 4, 5]] = True
        A_struct[2, 6] = A_struct[3, 7] = True
        A_struct[4:, 4:] = np.array([[1, 1, 0, 1], [1, 1, 0, 1], [0, 0, 1, 0], [1, 1, 0, 1]], dtype=bool)
        S = np.zeros((NX + NU, NX + NU), dtype=bool)
        S[:NX, :NX] = A_struct
        S[:NX, NX:] = self._B_c != 0
        closure = _structural_closure(S)
        self._patA = np.nonzero(closure[:NX, :NX])
        self._patB = np.nonzero(closure[:NX, NX:NX + NU])
        nA, nB = len(self._patA[0]), len(self._patB[0])

        # --- variable layout: z = [dx_0..dx_N, dT_0..dT_{N-1}] -----------------
        self.n_var = n = NX * (N + 1) + NU * N
        self.n_con = m = NX + NX * N + NU * N
        self._u0 = NX * (N + 1)  # first input column

        # constraint matrix in COO order: init I, all -A_d, all next I, all -B_d, bounds I
        rows, cols = [], []
        rows.append(np.arange(NX)); cols.append(np.arange(NX))
        k = np.arange(N)[:, None]
        rows.append((NX + NX * k + self._patA[0][None, :]).ravel())
        cols.append((NX * k + self._patA[1][None, :]).ravel())
        rows.append((NX + NX * k + np.arange(NX)[None, :]).ravel())
        cols.append((NX * (k + 1) + np.arange(NX)[None, :]).ravel())
        rows.append((NX + NX * k + self._patB[0][None, :]).ravel())
        cols.append((self._u0 + NU * k + self._patB[1][None, :]).ravel())
        rows.append(NX + NX * N + np.arange(NU * N)); cols.append(self._u0 + np.arange(NU * N))
        rows_a, cols_a = np.concatenate(rows), np.concatenate(cols)
        self._A_csc, self._A_perm = self._csc_pattern(rows_a, cols_a, (m, n))
        self._A_vals = np.ones(len(rows_a))  # COO-ordered values; identity blocks stay 1
        self._A_slice_Ad = slice(NX, NX + N * nA)
        self._A_slice_Bd = slice(NX + N * nA + NX * N, NX + N * nA + NX * N + N * nB)

        # cost matrix (upper triangle) in COO order: diag Q x N, terminal upper(P), diag R x N
        iu = np.triu_indices(NX)
        rows_p = np.concatenate([np.arange(NX * N), NX * N + iu[0], self._u0 + np.arange(NU * N)])
        cols_p = np.concatenate([np.arange(NX * N), NX * N + iu[1], self._u0 + np.arange(NU * N)])
        self._P_csc, self._P_perm = self._csc_pattern(rows_p, cols_p, (n, n))
        self._P_vals = np.concatenate([np.tile(np.diag(self.Q), N), self.Q[iu], np.tile(np.diag(self.R), N)])
        self._P_slice_term = slice(NX * N, NX * N + len(iu[0]))
        self._iu = iu

        # --- OSQP: one object, one pattern, for the controller's life ---------
        self._A_csc.data[:] = self._A_vals[self._A_perm]
        self._P_csc.data[:] = self._P_vals[self._P_perm]
        self._l = np.zeros(m)
        self._u = np.zeros(m)
        self._l[NX + NX * N:] = -1.0
        self._u[NX + NX * N:] = 1.0
        self.solver = osqp.OSQP()
        self.solver.setup(self._P_csc, np.zeros(n), self._A_csc, self._l, self._u,
                          verbose=False, warm_starting=True, polishing=bool(st.polishing),
                          max_iter=int(st.max_iter), eps_abs=float(st.eps_abs),
                          eps_rel=float(st.eps_rel))
        self.reset()

    @staticmethod
    def _csc_pattern(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]):
        """CSC matrix with the given pattern and the map CSC data index -> COO index."""
        tags = np.arange(1, len(rows) + 1, dtype=float)
        mat = sp.coo_matrix((tags, (rows, cols)), shape=shape).tocsc()
        mat.sort_indices()
        if mat.nnz != len(rows):
            raise AssertionError("duplicate entries in the QP pattern")
        perm = mat.data.astype(np.int64) - 1
        return mat, perm

    # ------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the warm start, the previous plan, the Riccati cache and the counters."""
        self._z_prev: np.ndarray | None = None
        self._y_prev: np.ndarray | None = None
        self._plan_T: np.ndarray | None = None  # (N, 5) absolute inputs of the last good plan
        self._plan_v: np.ndarray | None = None  # (N+1, 4) predicted body velocities
        self._plan_t = 0.0
        self._dare_key: np.ndarray | None = None
        self._dare_P0: np.ndarray | None = None
        self.solver.warm_start(x=np.zeros(self.n_var), y=np.zeros(self.n_con))
        self.steps = 0
        self.solves = 0
        self.failures = 0
        self.invalid_inputs = 0
        self.dare_solves = 0
        self.dare_failures = 0
        self.last_status = ""
        self.last_iterations = 0
        self.last_solve_time = 0.0
        self.max_bound_residual = 0.0
        self.disturbance = np.zeros(4)

    def observe(self, water: WaterEstimate) -> None:
        """The estimator's disturbance force for the next step, in the
        prediction model and the target input (with ``disturbance``); the
        current is not modelled."""
        if self.settings.disturbance:
            d = np.asarray(water.disturbance, dtype=float)
            self.disturbance = np.where(np.isfinite(d), d, 0.0)

    # ------------------------------------------------------------------
    def _reference(self, t: float, trajectory: Trajectory) -> tuple[Reference, np.ndarray, np.ndarray]:
        """Reference states x_r (N+1, 8) and body accelerations (N+1, 4) along the horizon."""
        N, dt = self.N, self.dt
        duration = float(getattr(trajectory, "duration", math.inf))
        xr = np.empty((N + 1, NX))
        vdot = np.zeros((N + 1, 4))
        ref0 = trajectory.sample(t)
        end = None
        for k in range(N + 1):
            tk = t + k * dt
            if tk > duration:
                if end is None:
                    end = trajectory.sample(duration)
                xr[k] = extrapolate(end, tk - duration)
            else:
                ref = ref0 if k == 0 else trajectory.sample(tk)
                xr[k, :4] = ref.p
                xr[k, 4:] = ref.v
                vdot[k] = ref.v_dot
        if np.all(np.isfinite(xr[:, 3])):
            # a source that wraps its heading to [-pi, pi) must not jump by 2 pi inside the horizon
            xr[:, 3] = np.unwrap(xr[:, 3])
        return ref0, xr, vdot

    def _terminal_cost(self, xr_N: np.ndarray, Ad_N: np.ndarray, Bd_N: np.ndarray) -> np.ndarray:
        """DARE solution at the terminal linearisation (rotated cache when q_x == q_y)."""
        if not self._rotate_dare:
            self._dare_P0 = self._solve_dare(Ad_N, Bd_N)
            return self._dare_P0
        key = xr_N[4:].copy()  # A_d, B_d at psi = 0 depend on the body velocity only
        if self._dare_key is None or np.max(np.abs(key - self._dare_key)) > 1e-9:
            x0 = xr_N.copy()
            x0[3] = 0.0
            A, B = jacobians(self.model, x0)
            aug = np.zeros((NX + NU, NX + NU))
            aug[:NX, :NX] = A * self.dt
            aug[:NX, NX:] = B * self.dt
            E = expm_batched(aug[None])[0]
            self._dare_P0 = self._solve_dare(E[:NX, :NX], E[:NX, NX:])
            self._dare_key = key
        T = _rotation(float(xr_N[3]))
        return T @ self._dare_P0 @ T.T

    def _solve_dare(self, Ad: np.ndarray, Bd: np.ndarray) -> np.ndarray:
        """P of the DARE; on a numerical failure the last good P (or Q), counted."""
        self.dare_solves += 1
        try:
            P = scipy.linalg.solve_discrete_are(Ad, Bd, self.Q, self.R)
            if np.all(np.isfinite(P)):
                return P
        except (np.linalg.LinAlgError, ValueError):
            pass
        self.dare_failures += 1
        return self._dare_P0 if self._dare_P0 is not None else self.Q.copy()

    # ------------------------------------------------------------------
    def update(self, t: float, p: np.ndarray, v: np.ndarray, trajectory: Trajectory) -> ControlOutput:
        self.steps += 1
        N, dt, model = self.N, self.dt, self.model
        ref0, xr, vdot = self._reference(t, trajectory)
        d = self.disturbance
        Tr = reference_input(model, xr[:, 4:], vdot, d)  # (N+1, 5), the target with d cancelled
        if not np.all(np.isfinite(Tr)):
            Tr = np.nan_to_num(Tr, nan=0.0, posinf=0.0, neginf=0.0)

        p = np.asarray(p, dtype=float)
        v = np.asarray(v, dtype=float)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(xr))):
            self.invalid_inputs += 1
            T_bar = np.clip(Tr[0], -1.0, 1.0)
            v_c = np.nan_to_num(xr[1, 4:], nan=0.0)
            return self._output(T_bar, v_c, ref0)

        # deviation of the measured state from the reference, heading wrapped
        dx0 = np.concatenate([p, v]) - xr[0]
        dx0[3] = ssa(float(dx0[3]))
        L = self.settings.max_position_error
        dist = float(np.linalg.norm(dx0[:3]))
        if dist > L:
            dx0[:3] *= L / dist

        # LTV linearisation and exact ZOH discretisation of all N+1 steps at once
        A, B = jacobians(model, xr)  # (N+1, 8, 8), (N+1, 8, 5)
        f = dynamics(model, xr, Tr, d)  # (N+1, 8)
        aug = np.zeros((N + 1, NX + NU + 1, NX + NU + 1))
        aug[:, :NX, :NX] = A * dt
        aug[:, :NX, NX:NX + NU] = B * dt
        aug[:, :NX, -1] = f * dt
        E = expm_batched(aug)
        Ad, Bd, Gf = E[:, :NX, :NX], E[:, :NX, NX:NX + NU], E[:, :NX, -1]
        e = xr[:-1] + Gf[:-1] - xr[1:]  # (N, 8) affine residual of the reference

        P_term = self._terminal_cost(xr[N], Ad[N], Bd[N])

        # write the numbers into the fixed patterns
        self._A_vals[self._A_slice_Ad] = -Ad[:N, self._patA[0], self._patA[1]].ravel()
        self._A_vals[self._A_slice_Bd] = -Bd[:N, self._patB[0], self._patB[1]].ravel()
        self._P_vals[self._P_slice_term] = 0.5 * (P_term + P_term.T)[self._iu]
        l, u = self._l, self._u
        l[:NX] = u[:NX] = dx0
        l[NX:NX + NX * N] = u[NX:NX + NX * N] = e.ravel()
        l[NX + NX * N:] = (-1.0 - Tr[:N]).ravel()
        u[NX + NX * N:] = (1.0 - Tr[:N]).ravel()
        self.solver.update(Px=self._P_vals[self._P_perm], Ax=self._A_vals[self._A_perm], l=l, u=u)
        self._warm_start(dx0)

        t0 = time.perf_counter()
        result = self.solver.solve(raise_error=False)
        self.last_solve_time = time.perf_counter() - t0
        self.solves += 1
        info = result.info
        self.last_status = str(info.status)
        self.last_iterations = int(info.iter)
        z = np.array(result.x, dtype=float, copy=True)
        y = np.array(result.y, dtype=float, copy=True)

        if info.status_val == osqp.SolverStatus.OSQP_SOLVED and np.all(np.isfinite(z)):
            dX = z[:self._u0].reshape(N + 1, NX)
            dT = z[self._u0:].reshape(N, NU)
            plan_T = Tr[:N] + dT
            self.max_bound_residual = max(self.max_bound_residual, float(np.max(np.abs(plan_T[0]))) - 1.0)
            self._plan_T = np.clip(plan_T, -1.0, 1.0)
            self._plan_v = xr[:, 4:] + dX[:, 4:]
            self._plan_t = t
            self._z_prev, self._y_prev = z, y
            T_bar, v_c = self._plan_T[0], self._plan_v[1]
        else:
            self.failures += 1
            self._z_prev = self._y_prev = None
            T_bar, v_c = self._fallback(t, Tr[0], xr[1, 4:])
        return self._output(T_bar, v_c, ref0)

    def _warm_start(self, dx0: np.ndarray) -> None:
        """Warm start from the previous solution shifted by one step (deviation variables).

        The reference moves on by one step too, so the deviation plan shifts
        as it is; its first state is replaced by the measured deviation.
        """
        if self._z_prev is None:
            return
        N, z, y = self.N, self._z_prev, self._y_prev
        zs = np.empty_like(z)
        X = z[:self._u0].reshape(N + 1, NX)
        U = z[self._u0:].reshape(N, NU)
        zs[:self._u0] = np.concatenate([X[1:], X[-1:]]).ravel()
        zs[:NX] = dx0
        zs[self._u0:] = np.concatenate([U[1:], U[-1:]]).ravel()
        ys = np.empty_like(y)
        yd = y[NX:NX + NX * N].reshape(N, NX)
        yb = y[NX + NX * N:].reshape(N, NU)
        ys[:NX] = yd[0]
        ys[NX:NX + NX * N] = np.concatenate([yd[1:], yd[-1:]]).ravel()
        ys[NX + NX * N:] = np.concatenate([yb[1:], yb[-1:]]).ravel()
        self.solver.warm_start(x=zs, y=ys)

    def _fallback(self, t: float, Tr0: np.ndarray, v_ref1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The previous plan shifted by the elapsed steps, else the clipped reference input."""
        if self._plan_T is not None:
            k = int(round((t - self._plan_t) / self.dt))
            if 0 <= k < self.N:
                return self._plan_T[k].copy(), self._plan_v[k + 1].copy()
        return np.clip(Tr0, -1.0, 1.0), np.asarray(v_ref1, dtype=float).copy()

    def _output(self, T_bar: np.ndarray, v_c: np.ndarray, ref: Reference) -> ControlOutput:
        T_bar = np.clip(np.nan_to_num(np.asarray(T_bar, dtype=float), nan=0.0), -1.0, 1.0)
        v_c = np.nan_to_num(np.asarray(v_c, dtype=float), nan=0.0)
        tau = self.model.tau_m * (self.model.B_bar @ T_bar)
        return ControlOutput(T_bar=T_bar, tau=tau, v_c=v_c, reference=ref)
