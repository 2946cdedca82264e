"""Kinematic (outer-loop) control of the cascade, eq. (14).

Given the pose error e = p_d - p (eq. 9-10, heading error wrapped) shaped
into v_e (fuzzy for FBSTT, raw for BSTT), the commanded body velocity is

    u_c = k (v_ex cos psi + v_ey sin psi) + u_d cos e_psi - v_d sin e_psi
    v_c = k (-v_ex sin psi + v_ey cos psi) + u_d sin e_psi + v_d cos e_psi
    w_c = w_d + k_z v_ez
    r_c = r_d + k_psi v_epsi

Two departures from the printed eq. (14), both required by its own proof
(eq. 16):
- the feed-forward term is the desired body velocity rotated by the heading
  error, R(e_psi) [u_d, v_d]; row 2 therefore reads "+ v_d cos", not
  "- v_d cos" as printed;
- the rotation angle is the true heading error e_psi, not the shaped v_epsi:
  eq. 16 cancels (cos psi_d u_d - sin psi_d v_d) against
  u_d cos(psi + angle) - ..., which holds only for angle = psi_d - psi.
  For BSTT the two readings coincide; on the paper's helix v_d = 0.
With these, Gamma_0_dot = -k e_x v_ex - k e_y v_ey - k_z e_z v_ez -
k_psi e_psi v_epsi <= 0 exactly (tests/unit/test_control_laws.py checks it).

The time derivative v_c_dot that the sliding-mode law needs is computed
analytically from the error dynamics e_dot = p_d_dot - J(psi) v.
"""
from __future__ import annotations

import math

import numpy as np

from uuv_core import dynamics as kernel
from uuv_core.config import Section
from uuv_core.gnc import ssa
from uuv_core.params import Param, ParamGroup

from .reference import Reference


#: [kinematic]: the gains of eq. (14)
PARAMS = ParamGroup("kinematic", (
    Param("k", "KIN_K", 2.5, 0.0, 20.0, "1/s", "Kinematic law gain k on x, y (eq. 14; paper 2.5)", min_open=True),
    Param("k_z", "KIN_K_Z", 1.0, 0.0, 20.0, "1/s", "Kinematic law gain k_z on depth (eq. 14; paper 1)",
          min_open=True),
    Param("k_psi", "KIN_K_PSI", 1.0, 0.0, 20.0, "1/s", "Kinematic law gain k_psi on heading (eq. 14; paper 1)",
          min_open=True),
))


class KinematicController:
    """Eq. (14) with gains k, k_z, k_psi and an error shaping (fuzzy or raw)."""

    def __init__(self, k: float, k_z: float, k_psi: float, shaping):
        for name, value in (("k", k), ("k_z", k_z), ("k_psi", k_psi)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"kinematic gain {name} must be positive and finite, got {value}")
        self.k, self.k_z, self.k_psi = k, k_z, k_psi
        self.shaping = shaping

    @classmethod
    def from_config(cls, section: Section, shaping) -> "KinematicController":
        g = PARAMS.read(section)
        return cls(g["k"], g["k_z"], g["k_psi"], shaping)

    @staticmethod
    def pose_error(p: np.ndarray, p_d: np.ndarray) -> np.ndarray:
        """Eq. (10): e = p_d - p with the heading error wrapped to [-pi, pi)."""
        e = p_d - p
        e[3] = ssa(e[3])
        return e

    def command(self, p: np.ndarray, v: np.ndarray, ref: Reference) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(v_c, v_c_dot, e): commanded body velocity, its time derivative and the pose error.

        Evaluated on Python floats (4-vectors: numpy's per-call overhead would
        dominate); the formulas are those of the module docstring.
        """
        k, k_z, k_psi = self.k, self.k_z, self.k_psi
        x, y, z, psi = p.tolist()
        u, vv, w, r = v.tolist()
        xd, yd, zd, psid = ref.p.tolist()
        dxd, dyd, dzd, dpsid = ref.p_dot.tolist()
        u_d, v_d, w_d, r_d = ref.v.tolist()
        du_d, dv_d, dw_d, dr_d = ref.v_dot.tolist()
        e = [xd - x, yd - y, zd - z, ssa(psid - psi)]  # eq. (10)
        v_e, dv_e = self.shaping.shape(e)  # eq. (11)-(13), or raw e for BSTT
        c, s = math.cos(psi), math.sin(psi)
        ce, se = math.cos(e[3]), math.sin(e[3])
        ex, ey = k * v_e[0], k * v_e[1]
        bx, by = kernel.to_body(c, s, ex, ey)  # J(psi)^T of the shaped error
        v_c = np.array([
            bx + u_d * ce - v_d * se,
            by + u_d * se + v_d * ce,
            w_d + k_z * v_e[2],
            r_d + k_psi * v_e[3],
        ])
        # e_dot = p_d_dot - J(psi) v (eq. 1); psi_dot = r.
        north, east = kernel.to_ned(c, s, u, vv)
        e_dot = (dxd - north, dyd - east, dzd - w, dpsid - r)
        dex, dey = k * dv_e[0] * e_dot[0], k * dv_e[1] * e_dot[1]
        de_psi = e_dot[3]
        v_c_dot = np.array([
            c * dex + s * dey + r * (-s * ex + c * ey)
            + du_d * ce - dv_d * se + de_psi * (-u_d * se - v_d * ce),
            -s * dex + c * dey + r * (-c * ex - s * ey)
            + du_d * se + dv_d * ce + de_psi * (u_d * ce - v_d * se),
            dw_d + k_z * dv_e[2] * e_dot[2],
            dr_d + k_psi * dv_e[3] * de_psi,
        ])
        return v_c, v_c_dot, np.array(e)
