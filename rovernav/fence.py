"""The autopilot's geofence as map obstacles. Pure: items in, a cell mask out.

ArduPilot's fence (downloaded with the mission protocol, ``MAV_MISSION_TYPE_FENCE``) is a list
of ``MISSION_ITEM_INT``: polygon vertices (``MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION`` 5001 /
``_EXCLUSION`` 5002, ``param1`` = the polygon's vertex count, consecutive items), circles
(``MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION`` 5003 / ``_EXCLUSION`` 5004, ``param1`` = radius in m)
and a return point (``MAV_CMD_NAV_FENCE_RETURN_POINT`` 5000); positions are ``x`` = lat x 1e7,
``y`` = lon x 1e7. As the autopilot judges a breach, the rover must stay inside every inclusion
fence and outside every exclusion fence: a cell is an obstacle when its centre is outside an
inclusion region or inside an exclusion one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rovernav.maps import OccupancyGrid

RETURN_POINT, POLY_IN, POLY_EX, CIRCLE_IN, CIRCLE_EX = 5000, 5001, 5002, 5003, 5004


@dataclass(frozen=True)
class FenceItem:
    command: int
    param1: float
    lat: float          # degrees
    lon: float


@dataclass(frozen=True)
class Region:
    inclusion: bool
    polygon: np.ndarray | None = None        # (N, 2) map frame
    circle: tuple[float, float, float] | None = None   # x, y, r (map frame)


def regions(items: list[FenceItem], latlon_to_map) -> tuple[list[Region], tuple[float, float] | None]:
    """The fence's regions in the map frame and its return point; raises ValueError naming the
    item at fault (a polygon cut short, a vertex count that changes inside a polygon, an
    unknown command, a circle without a radius)."""
    out: list[Region] = []
    ret = None
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in (POLY_IN, POLY_EX):
            n = int(it.param1)
            if n < 3 or i + n > len(items):
                raise ValueError(f"fence item {i}: polygon of {n} vertices does not fit the {len(items)} items")
            poly = items[i:i + n]
            if any(p.command != it.command or int(p.param1) != n for p in poly):
                raise ValueError(f"fence items {i}-{i + n - 1}: the polygon's vertices disagree on kind or count")
            out.append(Region(it.command == POLY_IN, polygon=np.array([latlon_to_map(p.lat, p.lon) for p in poly])))
            i += n
            continue
        if it.command in (CIRCLE_IN, CIRCLE_EX):
            if not it.param1 > 0:
                raise ValueError(f"fence item {i}: circle radius must be > 0, got {it.param1}")
            x, y = latlon_to_map(it.lat, it.lon)
            out.append(Region(it.command == CIRCLE_IN, circle=(x, y, float(it.param1))))
        elif it.command == RETURN_POINT:
            ret = latlon_to_map(it.lat, it.lon)
        else:
            raise ValueError(f"fence item {i}: command {it.command} is not a fence item")
        i += 1
    return out, ret


def inside_polygon(px: np.ndarray, py: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule for the points (px, py) against a closed polygon (N, 2)."""
    inside = np.zeros(px.shape, bool)
    x, y = poly[:, 0], poly[:, 1]
    for k in range(len(poly)):
        x0, y0, x1, y1 = x[k - 1], y[k - 1], x[k], y[k]
        crosses = (y0 > py) != (y1 > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            xi = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
        inside ^= crosses & (px < xi)
    return inside


def fence_mask(grid: OccupancyGrid, regs: list[Region]) -> np.ndarray:
    """Cells the fence forbids (their centres outside an inclusion region or inside an exclusion one)."""
    g = grid
    cx = g.origin[0] + (np.arange(g.width) + 0.5) * g.resolution
    cy = g.origin[1] + (np.arange(g.height) + 0.5) * g.resolution
    X, Y = np.meshgrid(cx, cy)
    bad = np.zeros(g.shape, bool)
    for r in regs:
        if r.polygon is not None:
            inside = inside_polygon(X, Y, r.polygon)
        else:
            x, y, rad = r.circle
            inside = (X - x) ** 2 + (Y - y) ** 2 <= rad * rad
        bad |= ~inside if r.inclusion else inside
    return bad


def fence_grid(regs: list[Region], resolution: float, margin: float) -> OccupancyGrid | None:
    """A map made of the fence alone: the inclusion regions' bounding box plus ``margin``, free
    cells (the fence mask then forbids what lies outside them); None without inclusion regions."""
    boxes = []
    for r in regs:
        if not r.inclusion:
            continue
        if r.polygon is not None:
            boxes.append((*r.polygon.min(axis=0), *r.polygon.max(axis=0)))
        else:
            x, y, rad = r.circle
            boxes.append((x - rad, y - rad, x + rad, y + rad))
    if not boxes:
        return None
    b = np.array(boxes)
    x0, y0 = b[:, 0].min() - margin, b[:, 1].min() - margin
    x1, y1 = b[:, 2].max() + margin, b[:, 3].max() + margin
    w, h = int(math.ceil((x1 - x0) / resolution)), int(math.ceil((y1 - y0) / resolution))
    return OccupancyGrid(np.zeros((h, w), bool), resolution, (float(x0), float(y0)), source="<the autopilot's fence>")
