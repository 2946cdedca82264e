"""Reading a received message's fields, as every program reads them.

- :func:`decode_text`: a ``char[]`` field (STATUSTEXT ``text``, PARAM_VALUE
  and PARAM_SET ``param_id``, DEBUG_FLOAT_ARRAY ``name``...) as a str;
- :func:`finite`: whether numeric fields are all finite (a sender's NaN
  means "unknown", and is never taken for a value).
"""
from __future__ import annotations

import math

__all__ = ["decode_text", "finite"]


def decode_text(raw) -> str:
    """A MAVLink ``char[]`` field as text: up to its first NUL (the array is
    NUL-terminated when the text is shorter), bytes read as ASCII with
    undecodable bytes replaced -- as pymavlink decodes a received frame, so a
    message built in process (whose field may still be bytes) reads the same
    as one from the wire."""
    if isinstance(raw, (bytes, bytearray, memoryview)):
        return bytes(raw).split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


def finite(*values) -> bool:
    """True if every value is a finite number."""
    return all(math.isfinite(v) for v in values)
