"""Fuzzy shaping of the tracking error into a bounded velocity (eq. 11-13).

FBSTT replaces the raw pose error e of backstepping by the fuzzy output

    eq. (11)  mu_i = e_i / (|e_i| + 1)
    eq. (12)  M_f,i = 0          if |mu_i| <= 0.01
                      mu_i       if 0.01 < |mu_i| < 0.99
                      sign(e_i)  if |mu_i| >= 0.99
    eq. (13)  v_e = M_f * v_m    (element-wise)

so |v_e,i| <= v_m,i whatever the error, and e_i v_e,i >= 0 (eq. 16's
argument).  BSTT is the same cascade with :class:`RawError`, v_e = e.

Both classes also give d v_e / d e (element-wise) so that the kinematic law
can be differentiated analytically (docs/paper.md: no finite
differences of noisy signals).  The derivative of the dead-zone and
saturation steps is taken as zero (their Dirac parts are not representable
in a sampled controller).
"""
from __future__ import annotations

import math

import numpy as np

from uuv_core.config import Section
from uuv_core.params import Param, ParamGroup


#: [fuzzy]: the fuzzy law's thresholds (eq. 12) and correction speeds (eq. 13)
PARAMS = ParamGroup("fuzzy", (
    Param("dead_zone", "FZY_DEAD_ZONE", 0.01, 0.0, 0.5, "",
          "Fuzzy dead zone: |mu| at or below it gives M_f = 0 (eq. 12; paper 0.01)"),
    Param("saturation", "FZY_SATURATION", 0.99, 0.5, 1.0, "",
          "Fuzzy saturation: |mu| at or above it gives M_f = sign(e) (eq. 12; paper 0.99)"),
    Param("v_m[0]", "FZY_VM_X", 0.12, 0.0, 2.0, "m/s", "Fuzzy correction speed v_m on x (eq. 13)", min_open=True),
    Param("v_m[1]", "FZY_VM_Y", 0.12, 0.0, 2.0, "m/s", "Fuzzy correction speed v_m on y (eq. 13)", min_open=True),
    Param("v_m[2]", "FZY_VM_Z", 0.05, 0.0, 2.0, "m/s", "Fuzzy correction speed v_m on depth (eq. 13)",
          min_open=True),
    Param("v_m[3]", "FZY_VM_PSI", 0.2, 0.0, 2.0, "rad/s", "Fuzzy correction rate v_m on heading (eq. 13)",
          min_open=True),
))


class FuzzyVelocity:
    """Eq. (11)-(13): v_e = M_f(mu(e)) * v_m."""

    name = "fuzzy"

    def __init__(self, v_m: np.ndarray, dead_zone: float = 0.01, saturation: float = 0.99):
        if not 0.0 <= dead_zone < saturation <= 1.0:
            raise ValueError(f"fuzzy thresholds need 0 <= dead_zone < saturation <= 1, got {dead_zone}, {saturation}")
        self.v_m = np.asarray(v_m, dtype=float)
        if self.v_m.shape != (4,) or np.any(self.v_m <= 0) or not np.all(np.isfinite(self.v_m)):
            raise ValueError(f"v_m must be 4 positive finite numbers, got {v_m!r}")
        self.dead_zone = dead_zone
        self.saturation = saturation
        self._v_m = self.v_m.tolist()

    @classmethod
    def from_config(cls, section: Section) -> "FuzzyVelocity":
        g = PARAMS.read(section)
        dead, sat = g["dead_zone"], g["saturation"]
        if not sat > dead:
            raise section.error("saturation", f"must be > dead_zone = {dead}, got {sat}")
        return cls(np.array(g["v_m"]), dead, sat)

    def shape(self, e) -> tuple[list[float], list[float]]:
        """(v_e, d v_e / d e) of eq. (13) for the error vector e, as plain lists.

        Written on Python floats: on 4-vectors that is several times faster
        than numpy's per-call overhead, and this runs every control step.
        """
        dead, sat = self.dead_zone, self.saturation
        v_e = [0.0, 0.0, 0.0, 0.0]
        dv_e = [0.0, 0.0, 0.0, 0.0]
        for i, (e_i, vm_i) in enumerate(zip(e, self._v_m)):
            a = abs(e_i) + 1.0
            mu = e_i / a  # eq. (11)
            magnitude = abs(mu)
            if magnitude <= dead:  # eq. (12), first rule
                continue
            if magnitude >= sat:  # third rule: M_f = sign(e)
                v_e[i] = math.copysign(vm_i, e_i)
            else:  # second rule: M_f = mu
                v_e[i] = mu * vm_i
                dv_e[i] = vm_i / (a * a)
        return v_e, dv_e

    def __call__(self, e: np.ndarray) -> np.ndarray:
        return np.asarray(self.shape(e)[0])


class RawError:
    """Backstepping's error shaping (BSTT): v_e = e."""

    name = "raw"

    def shape(self, e) -> tuple[list[float], list[float]]:
        return list(e), [1.0, 1.0, 1.0, 1.0]

    def __call__(self, e: np.ndarray) -> np.ndarray:
        return np.asarray(e, dtype=float)


class ClippedError:
    """A plain clip in place of the fuzzy rule: v_e = v_m clip(e, -1, 1)
    (the fuzzy rule's ablation: the same bound v_m, reached at |e| = 1 m or
    rad, linear below, no dead zone)."""

    name = "clip"

    def __init__(self, v_m: np.ndarray):
        self._v_m = [float(x) for x in v_m]

    def shape(self, e) -> tuple[list[float], list[float]]:
        v_e, dv_e = [], []
        for e_i, vm_i in zip(e, self._v_m):
            inside = -1.0 < e_i < 1.0
            v_e.append(vm_i * max(-1.0, min(1.0, e_i)))
            dv_e.append(vm_i if inside else 0.0)
        return v_e, dv_e

    def __call__(self, e: np.ndarray) -> np.ndarray:
        return np.asarray(self.shape(e)[0])
