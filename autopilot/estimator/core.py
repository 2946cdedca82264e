"""The filter core: filterpy's ExtendedKalmanFilter with this vehicle's
process model and its sensors' measurement model.

Every measurement here is a selection of the state, h(x) = x[index], so
H = I[index] and the update below is filterpy's ``update`` with H's
products taken as the selections they are and the gain from a Cholesky
solve (LAPACK's ``dposv``) rather than an inverse of S.  It is held against
filterpy's own ``ExtendedKalmanFilter.update`` in the tests.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.linalg.lapack import dposv


class FilterCore(ExtendedKalmanFilter):
    """``predict(u=(dt, tau))``: :meth:`predict_x` forms x_next, F and Q at
    the prior state (``process``), filterpy's ``predict`` then P = F P F^T + Q."""

    def __init__(self, process: Callable, dim_x: int):
        super().__init__(dim_x=dim_x, dim_z=1)
        self.process = process
        self.x = np.zeros(dim_x)  # 1-D state: filterpy's update works with 1-D x and z

    def predict_x(self, u=0):
        self.x, self.F, self.Q = self.process(self.x, *u)

    def update(self, z, index, R, residual=np.subtract, y=None):
        """The EKF update for z = x[index] + v, v ~ N(0, R) (Joseph form);
        ``y``: the residual, when the caller formed it at this x already."""
        P, x = self.P, self.x
        z = np.array(z, dtype=float)
        take = type(index) is not slice  # an index array: take() beats fancy indexing on these sizes
        PHT = P.take(index, 1) if take else P[:, index]            # P H^T
        S = (PHT.take(index, 0) if take else PHT[index]) + R       # S = H P H^T + R
        _, KT, info = dposv(S, PHT.T, lower=1)                     # S K^T = (P H^T)^T
        if info != 0:
            raise np.linalg.LinAlgError(f"innovation covariance not positive definite (dposv info {info})")
        K = KT.T                                                   # K = P H^T S^-1
        if y is None:
            y = residual(z, x.take(index) if take else x[index])   # y = z - h(x)
        y = np.array(y, dtype=float)
        self.x = x + K.dot(y)                                      # x = x + K y
        A = P - K.dot(PHT.T)                                       # A = (I - K H) P, H P = (P H^T)^T
        AHT = A.take(index, 1) if take else A[:, index]            # A H^T
        self.P = A + (K.dot(R) - AHT).dot(KT)                      # P = A (I - K H)^T + K R K^T
        self.S, self.SI, self.K, self.y, self.z = S, None, K, y, z
        self._log_likelihood = self._likelihood = self._mahalanobis = None
        self.x_post, self.P_post = self.x.copy(), self.P.copy()
