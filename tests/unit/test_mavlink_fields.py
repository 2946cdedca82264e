"""uuv_core.mavlink.fields: char[] text and finite numbers, read once for every program."""
import math

import numpy as np

from uuv_core.mavlink.fields import decode_text, finite
from uuv_core.mavlink.link import mavlink


def test_text_ends_at_the_first_nul_bytes_or_str():
    assert decode_text(b"MIS_SPEED\x00\x00\x00\x00\x00\x00\x00") == "MIS_SPEED"
    assert decode_text(bytearray(b"CTRL\x00junk")) == "CTRL"
    assert decode_text("CTRL\x00junk") == "CTRL"
    assert decode_text("SIXTEEN_CHARS_ID") == "SIXTEEN_CHARS_ID"  # a full array has no NUL
    assert decode_text(b"") == ""


def test_text_reads_bytes_as_the_wire_does():
    """A message built in process (bytes) reads as pymavlink decodes its frame."""
    msg = mavlink.MAVLink_statustext_message(6, b"depth \xff ok")
    wire = mavlink.MAVLink(None).decode(bytearray(msg.pack(mavlink.MAVLink(None))))
    assert decode_text(msg.text) == decode_text(wire.text) == wire.text


def test_finite():
    assert finite(0.0, -1, 1e300, np.float32(2.5))
    assert finite()
    assert not finite(1.0, math.nan)
    assert not finite(math.inf)
