"""Angles and frame conversions, in one place.

Map frame: ENU (x east, y north, yaw counter-clockwise from +x), REP-103.
MAVLink LOCAL_NED: x north, y east, z down, yaw clockwise from north.
"""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle (radians, scalar or array) to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def ned_to_enu(x_n: float, y_e: float, z_d: float = 0.0) -> tuple[float, float, float]:
    """Position NED -> ENU."""
    return y_e, x_n, -z_d


def enu_to_ned(x_e: float, y_n: float, z_u: float = 0.0) -> tuple[float, float, float]:
    """Position ENU -> NED."""
    return y_n, x_e, -z_u


def yaw_ned_to_enu(yaw_ned: float) -> float:
    """Heading clockwise from north -> yaw counter-clockwise from east (wrapped)."""
    return wrap_angle(math.pi / 2.0 - yaw_ned)


def yaw_enu_to_ned(yaw_enu: float) -> float:
    """Yaw counter-clockwise from east -> heading clockwise from north (wrapped)."""
    return wrap_angle(math.pi / 2.0 - yaw_enu)


def local_ned_to_map(north: float, east: float, yaw_ned: float, north0: float = 0.0, east0: float = 0.0,
                     map_yaw: float = 0.0) -> tuple[float, float, float]:
    """An autopilot's local NED pose to the map frame (ENU): the map origin sits at (north0,
    east0) of the NED frame, and map coordinates are the ENU offsets rotated by ``map_yaw``
    (CCW): map = R(map_yaw) (east - east0, north - north0), yaw_map = yaw_enu + map_yaw. (So
    the map's x axis points ``-map_yaw`` from east.)"""
    de, dn = east - east0, north - north0
    c, s = math.cos(map_yaw), math.sin(map_yaw)
    return c * de - s * dn, s * de + c * dn, wrap_angle(math.pi / 2 - yaw_ned + map_yaw)


def map_to_local_ned(x: float, y: float, north0: float = 0.0, east0: float = 0.0,
                     map_yaw: float = 0.0) -> tuple[float, float]:
    """The inverse of :func:`local_ned_to_map` for a position: map (x, y) -> (north, east)."""
    c, s = math.cos(map_yaw), math.sin(map_yaw)
    de, dn = c * x + s * y, -s * x + c * y
    return dn + north0, de + east0


EARTH_RADIUS_M = 6378137.0


def latlon_to_ned(lat: float, lon: float, origin) -> tuple[float, float]:
    """WGS84 to the autopilot's local north/east (m) from its EKF origin (lat, lon, ...): the
    flat-earth offsets ArduPilot itself uses over a vehicle's range (``Location::get_distance_NE``)."""
    n = math.radians(lat - origin[0]) * EARTH_RADIUS_M
    e = math.radians(lon - origin[1]) * EARTH_RADIUS_M * math.cos(math.radians(origin[0]))
    return n, e


def ned_to_latlon(north: float, east: float, origin) -> tuple[float, float]:
    """The inverse of :func:`latlon_to_ned`."""
    lat = origin[0] + math.degrees(north / EARTH_RADIUS_M)
    return lat, origin[1] + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(origin[0]))))
