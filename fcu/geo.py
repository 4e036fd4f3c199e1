"""Geodetic positions and the local NED frame: the one place the FCU converts between them.

Inside the FCU every position is NED metres about the estimator's origin. Ground
stations speak latitude, longitude (degrees, or degrees × 1e7 as integers) and altitude
(metres AMSL or above home). The origin's geodetic position comes from the HAL
(``Hal.gnss_origin``: the GNSS receiver's datum). The projection is a flat earth tangent
at the origin on the WGS-84 ellipsoid's local radii, good to a few millimetres over a
few kilometres (the size of a delivery mission).
"""

from __future__ import annotations

import math
from typing import NamedTuple

WGS84_A_M = 6_378_137.0  # WGS-84 semi-major axis, m
WGS84_F = 1.0 / 298.257223563  # WGS-84 flattening
_E2 = WGS84_F * (2.0 - WGS84_F)


class GeoPoint(NamedTuple):
    """Latitude and longitude (deg, WGS-84) and altitude (m above mean sea level)."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float


def _radii(lat_deg: float) -> tuple[float, float]:
    """Meridional and prime-vertical radii of curvature at a latitude, m."""
    s = math.sin(math.radians(lat_deg))
    w = math.sqrt(1.0 - _E2 * s * s)
    return WGS84_A_M * (1.0 - _E2) / (w * w * w), WGS84_A_M / w


def ned_to_geo(origin: GeoPoint, ned_m: tuple[float, float, float]) -> GeoPoint:
    """A local NED point (m about ``origin``) as latitude, longitude, altitude AMSL."""
    rm, rn = _radii(origin.lat_deg)
    lat = origin.lat_deg + math.degrees(ned_m[0] / rm)
    lon = origin.lon_deg + math.degrees(ned_m[1] / (rn * math.cos(math.radians(origin.lat_deg))))
    return GeoPoint(lat, lon, origin.alt_amsl_m - ned_m[2])


def geo_to_ned(origin: GeoPoint, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> tuple[float, float, float]:
    """Latitude, longitude (deg) and altitude AMSL (m) as local NED metres about ``origin``."""
    rm, rn = _radii(origin.lat_deg)
    dlon = (lon_deg - origin.lon_deg + 180.0) % 360.0 - 180.0
    north = math.radians(lat_deg - origin.lat_deg) * rm
    east = math.radians(dlon) * rn * math.cos(math.radians(origin.lat_deg))
    return (north, east, origin.alt_amsl_m - alt_amsl_m)


def valid_lat_lon(lat_deg: float, lon_deg: float) -> bool:
    """A finite latitude in [-90, 90] and longitude in [-180, 180]."""
    return (math.isfinite(lat_deg) and math.isfinite(lon_deg) and -90.0 <= lat_deg <= 90.0
            and -180.0 <= lon_deg <= 180.0)
