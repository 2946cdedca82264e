"""The local frame's origin: conversions against pymap3d's own inverse."""
import pymap3d
import pytest
from hypothesis import given, settings, strategies as st

from uuv_core.geodesy import Origin
from uuv_core.underwater import (depth_to_pressure_hpa, heading_to_mag, mag_to_heading,
                                 pressure_hpa_to_depth)

ORIGIN = Origin.load()
offsets = st.floats(-5000.0, 5000.0)


@given(offsets, offsets, st.floats(-10.0, 300.0))
@settings(max_examples=60)
def test_to_global_matches_pymap3d_and_round_trips(n, e, d):
    lat, lon, alt = ORIGIN.to_global(n, e, d)
    ref = pymap3d.ned2geodetic(n, e, d, ORIGIN.latitude, ORIGIN.longitude, ORIGIN.altitude)
    assert lat == pytest.approx(ref[0], abs=1e-11) and lon == pytest.approx(ref[1], abs=1e-11)
    assert alt == pytest.approx(ref[2], abs=1e-6)
    back = ORIGIN.to_local(lat, lon, alt)
    assert back == pytest.approx((n, e, d), abs=1e-6)


def test_int_encoding_is_within_a_centimetre():
    lat, lon, alt = ORIGIN.to_global_int(12.3, -45.6, 7.0)
    n, e, d = ORIGIN.to_local(lat * 1e-7, lon * 1e-7, alt)
    assert abs(n - 12.3) < 0.006 and abs(e + 45.6) < 0.006 and abs(d - 7.0) < 1e-6


@given(st.floats(-1.0, 6000.0))
def test_pressure_depth_round_trip(depth):
    assert pressure_hpa_to_depth(depth_to_pressure_hpa(depth)) == pytest.approx(depth, abs=1e-9)


@given(st.floats(-3.14159, 3.14159))
def test_heading_mag_round_trip(psi):
    x, y, _ = heading_to_mag(psi)
    assert mag_to_heading(x, y) == pytest.approx(psi, abs=1e-12)
