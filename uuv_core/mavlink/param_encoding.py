"""How a parameter's value travels in PARAM_VALUE / PARAM_SET.param_value.

Byte-wise (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, PX4's encoding,
which QGroundControl's PX4 plugin and MAVSDK use): the float field carries
the value's own bytes, so an INT32 parameter 25 travels as the float whose
bit pattern is the int32 25 (3.5e-44), not as 25.0.  REAL32 values are
plain floats.
"""
from __future__ import annotations

import struct

from .link import mavlink

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32


def encode(value: float | int, param_type: int) -> float:
    """The param_value field for ``value`` of ``param_type``."""
    if param_type == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode(param_value: float, param_type: int) -> float | int:
    """The value carried by a param_value field of ``param_type``."""
    if param_type == INT32:
        return struct.unpack("<i", struct.pack("<f", param_value))[0]
    return float(param_value)
