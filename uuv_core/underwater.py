"""Physical conversions both ends of the simulator link share.

Depth travels as absolute pressure (HIL_SENSOR.abs_pressure, hPa) and the
compass heading as a magnetic field vector (HIL_SENSOR x/y/zmag, gauss), as a
real pressure sensor and magnetometer report them.  The simulator encodes
with these functions, the autopilot decodes with them, so the constants exist
once.
"""
from __future__ import annotations

import math

#: sea water density (kg/m^3), as configs/falcon.toml
WATER_DENSITY = 1025.0
#: standard gravity used for the hydrostatic pressure (m/s^2)
GRAVITY = 9.81
#: standard atmosphere at the surface (Pa)
ATMOSPHERIC_PRESSURE = 101325.0
#: horizontal and vertical Earth field for the magnetometer (gauss); a
#: mid-latitude field (0.2 G horizontal, 0.45 G down)
MAG_HORIZONTAL = 0.2
MAG_VERTICAL = 0.45


def depth_to_pressure_hpa(depth: float) -> float:
    """Hydrostatic absolute pressure p = p_atm + rho g z, in hPa."""
    return (ATMOSPHERIC_PRESSURE + WATER_DENSITY * GRAVITY * depth) / 100.0


def pressure_hpa_to_depth(pressure_hpa: float) -> float:
    """Inverse of :func:`depth_to_pressure_hpa` (m, positive down)."""
    return (pressure_hpa * 100.0 - ATMOSPHERIC_PRESSURE) / (WATER_DENSITY * GRAVITY)


def heading_to_mag(psi: float) -> tuple[float, float, float]:
    """Body-frame magnetic field (gauss) of a level vehicle heading ``psi``
    (rad from magnetic north, declination zero): the horizontal field rotated
    into the body, plus the vertical field."""
    return (MAG_HORIZONTAL * math.cos(psi), -MAG_HORIZONTAL * math.sin(psi), MAG_VERTICAL)


def mag_to_heading(xmag: float, ymag: float) -> float:
    """Heading (rad, [-pi, pi]) of a level vehicle from its magnetometer."""
    return math.atan2(-ymag, xmag)
