"""Local NED <-> WGS-84 geodetic coordinates around a home point.

A tangent-plane approximation with the ellipsoid's radii of curvature at
home: metre-accurate over the few kilometres a formation scenario spans,
which is all a ground-station map needs.
"""

from __future__ import annotations

import math

WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


def radii_m(lat_deg: float) -> tuple[float, float]:
    """Meridian and prime-vertical radii of curvature at ``lat_deg``."""
    s = math.sin(math.radians(lat_deg))
    w = math.sqrt(1.0 - WGS84_E2 * s * s)
    return WGS84_A_M * (1.0 - WGS84_E2) / w**3, WGS84_A_M / w


def ned_to_geodetic(
    pos_ned_m: tuple[float, float, float],
    home_lat_deg: float,
    home_lon_deg: float,
    home_alt_m: float,
) -> tuple[float, float, float]:
    """(latitude deg, longitude deg, altitude m AMSL) of a NED position."""
    r_north, r_east = radii_m(home_lat_deg)
    north, east, down = pos_ned_m
    lat = home_lat_deg + math.degrees(north / r_north)
    lon = home_lon_deg + math.degrees(east / (r_east * math.cos(math.radians(home_lat_deg))))
    return lat, lon, home_alt_m - down


def geodetic_to_ned(
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    home_lat_deg: float,
    home_lon_deg: float,
    home_alt_m: float,
) -> tuple[float, float, float]:
    """Inverse of ``ned_to_geodetic``."""
    r_north, r_east = radii_m(home_lat_deg)
    north = math.radians(lat_deg - home_lat_deg) * r_north
    east = math.radians(lon_deg - home_lon_deg) * r_east * math.cos(math.radians(home_lat_deg))
    return north, east, home_alt_m - alt_m
