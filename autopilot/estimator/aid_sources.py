"""The filter's aid sources, one class per sensor (after PX4 ekf2's aid sources).

Each sensor measures a selection of the state: z = H x + v, H = I[index],
R = std^2 I.  :meth:`AidSource.innovation` forms y = z - H x (wrapped for
the heading) and the test ratio d^2 = y^T S^-1 y, S = H P H^T + R, against
the prior; :meth:`AidSource.control` (PX4's ``*_control``) decides: fuse,
start (the first measurement after a reset takes the components it
measures when it fails the gate: the prior was a guess), reset (after
``reset_after_rejections`` consecutive rejections: an estimate that drifted
never locks itself out) or reject (d^2 > chi2.ppf(gate_probability, dim z)).
The fusion (``*_fusion``) is :meth:`FalconEKF.handle_all`'s stacked update,
or :meth:`AidSource.reset_state`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import ClassVar, NamedTuple

import numpy as np
from scipy.stats import chi2

from uuv_core.gnc import ssa

from .settings import EstimatorSettings


@dataclass
class SensorCounters:
    """Per-sensor bookkeeping (telemetry)."""

    accepted: int = 0  #: measurements fused (or started from)
    gated: int = 0  #: rejected by the innovation gate
    nonfinite: int = 0  #: rejected as NaN / inf
    resets: int = 0  #: resets after reset_after_rejections consecutive rejections
    consecutive_gated: int = 0
    last_nis: float = float("nan")  #: the last test ratio d^2
    last_t: float = float("nan")  #: time stamp of the last measurement

    def as_dict(self) -> dict[str, float]:
        return dict(vars(self))


Action = Enum("Action", "FUSE START RESET REJECT")


class Innovation(NamedTuple):
    z: list[float]
    y: list[float]  #: z - H x, wrapped for an angle
    test_ratio: float  #: y^T S^-1 y


def mahalanobis2(S: list[list[float]], y: list[float]) -> float:
    """y^T S^-1 y = sum_k y'_k^2 / d_k of S = L D L^T, by elimination on
    floats (S is at most 3x3 here; S and y are overwritten)."""
    n, q = len(y), 0.0
    for k in range(n):
        Sk, yk = S[k], y[k]
        d = Sk[k]
        if not d > 0.0:
            raise np.linalg.LinAlgError(f"innovation covariance not positive definite: {S}")
        q += yk * yk / d
        for i in range(k + 1, n):
            f = S[i][k] / d
            y[i] -= f * yk
            Si = S[i]
            for j in range(k + 1, n):
                Si[j] -= f * Sk[j]
    return q


class AidSource:
    """A sensor measuring x[index]: its H (``index``), R, gate and counters."""

    kind: ClassVar[str]
    index: ClassVar[slice]
    angular: ClassVar[bool] = False
    std_setting: ClassVar[str]  #: the EstimatorSettings field of its standard deviation

    def __init__(self, settings: EstimatorSettings):
        self.size = self.index.stop - self.index.start
        self._r = getattr(settings, self.std_setting) ** 2
        self.R = np.eye(self.size) * self._r
        self.gate = float(chi2.ppf(settings.gate_probability, self.size))
        self.reset_after = settings.reset_after_rejections
        self.counters = SensorCounters()

    def innovation(self, value, x: list[float], P: list[list[float]]) -> Innovation | None:
        """y and d^2 against the prior (x, P as floats); None if non-finite."""
        if type(value) is np.ndarray and value.ndim == 1 and value.dtype == np.float64:
            z = value.tolist()  # what the sensors give
        else:
            z = np.asarray(value, dtype=float).reshape(-1).tolist()
        if len(z) != self.size:
            raise ValueError(f"{self.kind}: expected {self.size} values, got {len(z)}")
        i = self.index.start
        if self.size == 1:  # d^2 = y^2 / S
            if not math.isfinite(z[0]):
                return None
            e = ssa(z[0] - x[i]) if self.angular else z[0] - x[i]
            return Innovation(z, [e], e * e / (P[i][i] + self._r))
        if not all(map(math.isfinite, z)):
            return None
        y = [zk - xk for zk, xk in zip(z, x[i:i + self.size])]
        if self.angular:
            y = [ssa(e) for e in y]
        S = [P[i + j][i:i + self.size] for j in range(self.size)]  # S = H P H^T + R
        for j in range(self.size):
            S[j][j] += self._r
        return Innovation(z, y, mahalanobis2(S, y[:]))

    def starting(self) -> bool:
        """No measurement of this sensor taken since the filter's reset."""
        return self.counters.accepted == 0

    def reset_due(self) -> bool:
        return bool(self.reset_after) and self.counters.consecutive_gated >= self.reset_after

    def control(self, innov: Innovation | None, t) -> Action:
        """Count the measurement and decide what is done with it."""
        c = self.counters
        if t is not None:
            c.last_t = float(t)
        if innov is None:
            c.nonfinite += 1
            return Action.REJECT
        c.last_nis = innov.test_ratio
        if not innov.test_ratio > self.gate:  # passes the gate
            c.accepted += 1
            c.consecutive_gated = 0
            return Action.FUSE
        if self.starting():
            c.accepted += 1
            return Action.START
        c.gated += 1
        c.consecutive_gated += 1
        if not self.reset_due():
            return Action.REJECT
        c.resets += 1
        c.consecutive_gated = 0
        return Action.RESET

    def reset_state(self, x: np.ndarray, P: np.ndarray, z: list[float]) -> tuple[np.ndarray, np.ndarray]:
        """(x, P) with x[index] = z (an angle unwrapped next to the estimate),
        its variance R and its cross-covariances zero (new arrays)."""
        sl = self.index
        x, P = x.copy(), P.copy()
        y = np.subtract(z, x[sl])
        x[sl] += ssa(y) if self.angular else y
        P[sl, :] = 0.0
        P[:, sl] = 0.0
        P[sl, sl] = self.R
        return x, P


class PositionFix(AidSource):
    """Acoustic x, y fix (m, NED)."""
    kind, index, std_setting = "position", slice(0, 2), "std_position"


class Depth(AidSource):
    """Pressure depth z (m, positive down)."""
    kind, index, std_setting = "depth", slice(2, 3), "std_depth"


class Heading(AidSource):
    """Compass heading (rad, any wrapping: the residual is wrapped, psi stays continuous)."""
    kind, index, angular, std_setting = "heading", slice(3, 4), True, "std_heading"


class DvlVelocity(AidSource):
    """DVL bottom-track body velocity [u, v, w] (m/s, over the ground)."""
    kind, index, std_setting = "velocity", slice(4, 7), "std_velocity"


class GyroYawRate(AidSource):
    """Gyro yaw rate r (rad/s)."""
    kind, index, std_setting = "yaw_rate", slice(7, 8), "std_yaw_rate"


AID_SOURCES = (PositionFix, Depth, Heading, DvlVelocity, GyroYawRate)
