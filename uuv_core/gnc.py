"""Small guidance, navigation and control functions, one concept each."""
from __future__ import annotations

import math

import numpy as np

_TWO_PI = 2.0 * math.pi


def ssa(angle):
    """Smallest signed angle: ``angle`` mapped to [-pi, pi) (Fossen 2021, eq. 2.296).

    Takes a float (returns a float) or an array (element-wise)."""
    if type(angle) is float or isinstance(angle, float | int):
        return (angle + math.pi) % _TWO_PI - math.pi
    return (np.asarray(angle, dtype=float) + math.pi) % _TWO_PI - math.pi
