"""The local NED frame's origin on the Earth, and conversions (pymap3d, WGS84).

Missions travel in the global frame (MISSION_ITEM_INT lat/lon in degE7,
depth as negative altitude) and telemetry reports GLOBAL_POSITION_INT; the
vehicle lives in local NED metres from a configured origin
(``configs/site.toml``).  Both programs use this one origin.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import pymap3d

from .config import Section


@dataclass(frozen=True)
class Origin:
    latitude: float  #: deg
    longitude: float  #: deg
    altitude: float  #: m above the WGS84 ellipsoid of the water surface (NED z = 0)

    @classmethod
    def from_config(cls, section: Section) -> "Origin":
        return cls(section.number("latitude", ge=-90.0, le=90.0),
                   section.number("longitude", ge=-180.0, le=180.0),
                   section.number("altitude"))

    @classmethod
    def load(cls, name: str = "site.toml") -> "Origin":
        return cls.from_config(Section.load(name).section("origin"))

    @cached_property
    def _inverse_jacobian(self) -> tuple[float, float]:
        """d(lat, lon)/d(north, east) at the origin, deg/m, from pymap3d."""
        n, _, _ = self.to_local(self.latitude + 1e-3, self.longitude, self.altitude)
        _, e, _ = self.to_local(self.latitude, self.longitude + 1e-3, self.altitude)
        return 1e-3 / n, 1e-3 / e

    def to_global(self, north: float, east: float, down: float) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m) of a local NED point.

        Inverts pymap3d's exact geodetic2ned by Newton's method from the
        tangent-plane guess (two corrections reach ~1e-10 m within tens of km):
        ten times faster than pymap3d's ned2geodetic, which the simulator
        would otherwise call every step, and exactly consistent with
        :meth:`to_local`.
        """
        dlat, dlon = self._inverse_jacobian
        lat = self.latitude + north * dlat
        lon = self.longitude + east * dlon
        alt = self.altitude - down
        for _ in range(3):
            n, e, d = self.to_local(lat, lon, alt)
            rn, re, rd = north - n, east - e, down - d
            if abs(rn) + abs(re) + abs(rd) < 1e-9:
                break
            lat += rn * dlat
            lon += re * dlon
            alt -= rd
        return lat, lon, alt

    @cached_property
    def _ecef(self) -> tuple[float, float, float]:
        """The origin in ECEF (m), from pymap3d."""
        return pymap3d.geodetic2ecef(self.latitude, self.longitude, self.altitude)

    def to_local(self, latitude: float, longitude: float, altitude: float) -> tuple[float, float, float]:
        """(north, east, down) m of a geodetic point: pymap3d's geodetic2ned
        (the point's ECEF minus the origin's, rotated into the origin's
        local frame) with the origin's ECEF computed once."""
        x, y, z = pymap3d.geodetic2ecef(latitude, longitude, altitude)
        x0, y0, z0 = self._ecef
        e, n, u = pymap3d.uvw2enu(x - x0, y - y0, z - z0, self.latitude, self.longitude)
        return float(n), float(e), float(-u)

    def to_global_int(self, north: float, east: float, down: float) -> tuple[int, int, float]:
        """(lat degE7, lon degE7, alt m) as MISSION_ITEM_INT / GLOBAL_POSITION_INT carry them."""
        lat, lon, alt = self.to_global(north, east, down)
        return int(round(lat * 1e7)), int(round(lon * 1e7)), alt


def valid_latitude_e7(value: int) -> bool:
    return isinstance(value, int) and -900_000_000 <= value <= 900_000_000


def valid_longitude_e7(value: int) -> bool:
    return isinstance(value, int) and -1_800_000_000 <= value <= 1_800_000_000


def finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)
