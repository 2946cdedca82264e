"""FalconEKF: the filter core, the process model and the aid sources, per control step."""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Iterable, NamedTuple

import numpy as np

from uuv_core.falcon import Falcon
from uuv_core.gnc import ssa

from ..disturbance_observer import DisturbanceObserver
from .aid_sources import AID_SOURCES, Action, AidSource, Innovation
from .core import FilterCore
from .process import DIM_X, ProcessNoise, transition
from .settings import PREDICTIONS, EstimatorSettings


class StackedModel(NamedTuple):
    """z = x[index] + v for sensors measured together, R = blockdiag(R_k)."""

    index: slice | np.ndarray  #: a slice when the components are contiguous
    R: np.ndarray
    angles: tuple[int, ...]  #: the components whose residual is wrapped

    def residual(self, z: np.ndarray, hx: np.ndarray) -> np.ndarray:
        y = np.subtract(z, hx)
        for k in self.angles:
            y[k] = ssa(y.item(k))
        return y


@functools.lru_cache(maxsize=32)  # the sensors due at a step follow fixed rates: a few stacks repeat
def stacked(sources: tuple[AidSource, ...]) -> StackedModel:
    idx = [i for s in sources for i in range(s.index.start, s.index.stop)]
    R = np.zeros((len(idx), len(idx)))
    angles, off = [], 0
    for s in sources:
        R[off:off + s.size, off:off + s.size] = s.R
        angles += range(off, off + s.size) if s.angular else []
        off += s.size
    R.setflags(write=False)
    contiguous = idx == list(range(idx[0], idx[0] + len(idx)))
    return StackedModel(slice(idx[0], idx[0] + len(idx)) if contiguous else np.array(idx), R, tuple(angles))


class _Prediction(NamedTuple):
    """A prediction computed ahead: its input, the revision of x and P it
    started from, and x, P and the priors after it."""

    dt: float
    tau: list[float] | None
    revision: int
    x: np.ndarray
    P: np.ndarray
    x_prior: np.ndarray
    P_prior: np.ndarray


class FalconEKF:
    """The 8-state EKF of the Falcon, 10 with the water current.

    Each control step: :meth:`handle_all` with the measurements that
    arrived, then :meth:`predict` (dt, tau).  ``model`` (the autopilot's
    :class:`Falcon`) is required for ``prediction = "dynamic"``.
    """

    def __init__(self, settings: EstimatorSettings, model: Falcon | None = None,
                 p0: np.ndarray | None = None, v0: np.ndarray | None = None):
        if settings.prediction not in PREDICTIONS:
            raise ValueError(f"prediction must be one of {PREDICTIONS}, got {settings.prediction!r}")
        if settings.prediction == "dynamic" and model is None:
            raise ValueError("prediction = 'dynamic' needs the autopilot's Falcon model")
        if settings.current_states and settings.prediction != "dynamic":
            raise ValueError("current_states needs prediction = 'dynamic' (a kinematic prediction "
                             "cannot observe the current)")
        self.settings, self.model = settings, model
        self.dynamic = settings.prediction == "dynamic"
        self.current_states = settings.current_states
        self.dim = DIM_X + 2 if self.current_states else DIM_X  #: state dimension
        q_c = settings.current_psd if self.current_states else None
        self._q_kinematic = ProcessNoise(settings.acceleration_psd, q_c)
        self._q_dynamic = ProcessNoise(settings.model_error_psd, q_c)
        std0 = settings.initial_std
        if self.current_states:
            std0 = np.r_[std0, settings.current_initial_std, settings.current_initial_std]
        self._P0 = np.diag(std0 ** 2)
        self._ekf = FilterCore(self._process, self.dim)
        self._sources: dict[str, AidSource] = {cls.kind: cls(settings) for cls in AID_SOURCES}
        self.ignored: dict[str, int] = {}  #: measurements of kinds not fused, by kind
        self.t = 0.0
        self._revision = 0  # counts the changes of x and P: a kept prediction is valid for one
        self._ahead: _Prediction | None = None
        self.observer: DisturbanceObserver | None = None
        self._observer_key: tuple | None = None
        self.configure_disturbance(settings)
        self.reset(p0, v0)

    def configure_disturbance(self, settings: EstimatorSettings) -> None:
        """The disturbance observer of ``settings`` (EKF_DIST*), built anew
        when they differ from the running one's (its estimate restarts at 0)."""
        key = (settings.disturbance, settings.disturbance_time, settings.disturbance_limit)
        if key == self._observer_key:
            return
        self._observer_key = key
        self.settings = dataclasses.replace(self.settings, disturbance=settings.disturbance,
                                            disturbance_time=settings.disturbance_time,
                                            disturbance_limit=settings.disturbance_limit)
        self.observer = (DisturbanceObserver(self.model, settings.disturbance_time, settings.disturbance_limit)
                         if settings.disturbance and self.model is not None else None)

    # -- the estimate ----------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        """[x, y, z, psi, u, v, w, r] (NED pose, body velocity over the ground;
        psi continuous: integrated from r, corrected by wrapped residuals),
        then [V_n, V_e] with the current states (a copy)."""
        return self._ekf.x.copy()

    @property
    def p(self) -> np.ndarray:
        return self._ekf.x[0:4].copy()

    @property
    def v(self) -> np.ndarray:
        return self._ekf.x[4:8].copy()

    @property
    def current(self) -> np.ndarray:
        """The water current [V_n, V_e] (m/s, where it flows to); zeros without its states."""
        return self._ekf.x[DIM_X:DIM_X + 2].copy() if self.current_states else np.zeros(2)

    @property
    def disturbance(self) -> np.ndarray:
        """The generalised force [X, Y, Z, N] the model lacks; zeros without the observer."""
        return np.zeros(4) if self.observer is None else self.observer.d.copy()

    @property
    def P(self) -> np.ndarray:
        return self._ekf.P.copy()

    @property
    def position_std(self) -> np.ndarray:
        return np.sqrt(np.diag(self._ekf.P)[0:3])

    @property
    def converged(self) -> bool:
        """x, y, z and heading std below their thresholds, and an accepted
        measurement since the reset from each of ``converged_sensors``."""
        s = self.settings
        if not all(self._sources[name].counters.accepted > 0 for name in s.converged_sensors):
            return False
        diag = self._ekf.P.diagonal().tolist()  # a NaN or negative variance fails
        return (all(var >= 0.0 and math.sqrt(var) < s.converged_position_std for var in diag[0:3])
                and diag[3] >= 0.0 and math.sqrt(diag[3]) < s.converged_heading_std)

    @property
    def counters(self) -> dict[str, dict[str, float]]:
        """Per sensor: accepted, gated, nonfinite, resets, ... (copies)."""
        return {name: s.counters.as_dict() for name, s in self._sources.items()}

    @property
    def filter(self) -> FilterCore:
        """The filterpy object (for inspection; do not mutate)."""
        return self._ekf

    # -- reset / predict -------------------------------------------------------
    def reset(self, p0: np.ndarray | None = None, v0: np.ndarray | None = None) -> None:
        """State to (p0, v0) (zeros if omitted, the current zero), P to the
        initial covariance, counters cleared: every sensor starts again."""
        x = np.zeros(self.dim)
        x[0:4] = 0.0 if p0 is None else p0
        x[4:8] = 0.0 if v0 is None else v0
        if not np.all(np.isfinite(x)):
            raise ValueError(f"non-finite initial state {x}")
        ekf = self._ekf
        ekf.x, ekf.P = x, self._P0.copy()
        ekf.x_prior, ekf.P_prior, ekf.x_post, ekf.P_post = x.copy(), ekf.P.copy(), x.copy(), ekf.P.copy()
        for source in self._sources.values():
            source.counters = type(source.counters)()
        self.ignored = {}
        self._revision += 1
        if self.observer is not None:
            self.observer.reset()

    def _process(self, x: np.ndarray, dt: float, tau: list[float] | None):
        """(x_next, F, Q) at the prior x: dynamic with a usable tau, kinematic without."""
        if tau is None:
            return (*transition(x, dt), self._q_kinematic(dt, x.item(3)))
        return (*transition(x, dt, self.model, tau), self._q_dynamic(dt, x.item(3)))

    def _prediction_input(self, dt: float, tau) -> tuple[float, list[float] | None]:
        dt = float(dt)
        if not math.isfinite(dt) or dt < 0.0:
            raise ValueError(f"dt must be finite and >= 0, got {dt}")
        if tau is None or not self.dynamic:
            return dt, None  # the kinematic prediction does not use it
        tau = np.asarray(tau, dtype=float).tolist()
        usable = len(tau) == 4 and all(type(e) is float and math.isfinite(e) for e in tau)
        return dt, tau if usable else None

    def predict(self, dt: float, tau: np.ndarray | None = None) -> None:
        """Propagate by ``dt`` s with the generalised force ``tau`` [X, Y, Z, N]
        applied over the step (dynamic prediction; a step without a usable
        tau is kinematic), or install what :meth:`predict_ahead` computed for
        this dt, tau and state.  The disturbance observer takes the step's
        velocity and tau first (once the filter has converged)."""
        if self.observer is not None:
            if tau is not None and self.converged:
                self.observer.update(self._ekf.x[4:8], float(dt), tau)
            else:
                self.observer.restart()
        dt, tau = self._prediction_input(dt, tau)
        ahead, self._ahead = self._ahead, None
        if dt == 0.0:
            return
        ekf = self._ekf
        if ahead is not None and ahead[:3] == (dt, tau, self._revision):
            ekf.x, ekf.P, ekf.x_prior, ekf.P_prior = ahead[3:]
        else:
            ekf.predict(u=(dt, tau))
            ekf.P = 0.5 * (ekf.P + ekf.P.T)
        self._revision += 1
        self.t += dt

    def predict_ahead(self, dt: float, tau: np.ndarray | None = None) -> None:
        """Compute now, and keep, the prediction a later :meth:`predict` (dt,
        tau) will make (x, P and the priors stay): a program in lockstep
        computes it while the simulator integrates the step it replied to.
        An update or reset in between makes it stale."""
        dt, tau = self._prediction_input(dt, tau)
        self._ahead = None
        if dt == 0.0:
            return
        ekf = self._ekf
        kept = ekf.x, ekf.P, ekf.x_prior, ekf.P_prior
        ekf.predict(u=(dt, tau))
        self._ahead = _Prediction(dt, tau, self._revision, ekf.x, 0.5 * (ekf.P + ekf.P.T), ekf.x_prior, ekf.P_prior)
        ekf.x, ekf.P, ekf.x_prior, ekf.P_prior = kept

    # -- updates ---------------------------------------------------------------
    def handle_all(self, measurements: Iterable[Any]) -> list[bool]:
        """Fuse the Measurement-like objects (``kind``, ``value``, optional
        ``t``) of one instant; per measurement, whether the state changed.

        Each aid source gates its measurement against the prior (all are
        parsed first: a malformed one raises before any is used); those to
        fuse go in one stacked update, z = [z_k], H = [H_k], R =
        blockdiag(R_k): every h_k is linear and the noises independent, so
        this is the posterior of fusing them one after the other.  A start
        or reset first fuses those before it.  Kinds not fused are counted
        in :attr:`ignored`."""
        measurements = list(measurements)
        ekf = self._ekf
        x, P = ekf.x.tolist(), ekf.P.tolist()
        sources = [self._sources.get(m.kind) for m in measurements]
        innovations = [None if s is None else s.innovation(m.value, x, P) for s, m in zip(sources, measurements)]
        results: list[bool] = []
        pending: list[tuple[AidSource, Innovation]] = []
        at_prior = True  # x is still the prior the innovations were formed at
        for m, source, innov in zip(measurements, sources, innovations):
            if source is None:
                self.ignored[m.kind] = self.ignored.get(m.kind, 0) + 1
                results.append(False)
                continue
            action = source.control(innov, getattr(m, "t", None))
            if action is Action.FUSE:
                pending.append((source, innov))
            elif action is not Action.REJECT:  # START, RESET: its components to the measurement
                self._fuse(pending, at_prior)
                ekf.x, ekf.P = source.reset_state(ekf.x, ekf.P, innov.z)
                self._revision += 1
                at_prior = False
            results.append(action is not Action.REJECT)
        self._fuse(pending, at_prior)
        return results

    def _fuse(self, pending: list[tuple[AidSource, Innovation]], at_prior: bool) -> None:
        """One update with the pending measurements stacked (with their
        residuals while x is the prior they were formed at); the list is emptied."""
        if pending:
            model = stacked(tuple([s for s, _ in pending]))
            y = [e for _, innov in pending for e in innov.y] if at_prior else None
            self._ekf.update([e for _, innov in pending for e in innov.z], model.index, model.R, model.residual, y)
            self._revision += 1
            pending.clear()
