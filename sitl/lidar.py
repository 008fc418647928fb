"""A ray-cast 2D lidar for the world: the static map's cells (exact squares), the hidden shapes
and the movers' discs, with range noise and dropouts; and the proximity sectors an autopilot
builds from it (ArduPilot's AP_Proximity: 72 sectors of 5 degrees for OBSTACLE_DISTANCE, and 8
of 45 degrees sent as DISTANCE_SENSOR).

Pure and seeded (the world's generator): the world calls it at the sensor's rate.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _grid_ray(occ, ox, oy, res, sx, sy, dx, dy, rmax):
    """Distance along the unit ray (sx, sy) + t (dx, dy) to the first occupied cell (its square's
    face), or to the map's edge (outside counts as an obstacle); rmax when none within it."""
    H, W = occ.shape
    gx = (sx - ox) / res
    gy = (sy - oy) / res
    cx = int(math.floor(gx))
    cy = int(math.floor(gy))
    if cx < 0 or cy < 0 or cx >= W or cy >= H or occ[cy, cx]:
        return 0.0
    step_x = 1 if dx > 0 else -1
    step_y = 1 if dy > 0 else -1
    tdx = res / abs(dx) if dx != 0 else 1e30
    tdy = res / abs(dy) if dy != 0 else 1e30
    tmx = (((cx + 1) - gx) if dx > 0 else (gx - cx)) * tdx if dx != 0 else 1e30
    tmy = (((cy + 1) - gy) if dy > 0 else (gy - cy)) * tdy if dy != 0 else 1e30
    while True:
        if tmx < tmy:
            t = tmx
            tmx += tdx
            cx += step_x
        else:
            t = tmy
            tmy += tdy
            cy += step_y
        if t > rmax:
            return rmax
        if cx < 0 or cy < 0 or cx >= W or cy >= H or occ[cy, cx]:
            return t


@njit(cache=True, nogil=True)
def cast(occ, ox, oy, res, sx, sy, angles, rmax, discs, boxes):
    """Ranges of the rays from (sx, sy) at map-frame ``angles``: the nearest of the grid, the
    discs (K, 3: x, y, r) and the axis-aligned boxes (M, 4: x0, y0, x1, y1); +inf for no
    return within ``rmax``."""
    n = angles.shape[0]
    out = np.empty(n)
    for i in range(n):
        dx = math.cos(angles[i])
        dy = math.sin(angles[i])
        best = _grid_ray(occ, ox, oy, res, sx, sy, dx, dy, rmax)
        for k in range(discs.shape[0]):
            fx = sx - discs[k, 0]
            fy = sy - discs[k, 1]
            b = fx * dx + fy * dy
            c = fx * fx + fy * fy - discs[k, 2] * discs[k, 2]
            h = b * b - c
            if h < 0.0:
                continue
            sq = math.sqrt(h)
            t = -b - sq
            if t < 0.0:
                t = -b + sq if c > 0.0 else 0.0     # inside the disc: a return at 0
            if 0.0 <= t < best:
                best = t
        for k in range(boxes.shape[0]):
            t0 = 0.0
            t1 = 1e30
            ok = True
            for ax in range(2):
                s = sx if ax == 0 else sy
                d = dx if ax == 0 else dy
                lo = boxes[k, ax]
                hi = boxes[k, ax + 2]
                if abs(d) < 1e-12:
                    if s < lo or s > hi:
                        ok = False
                        break
                else:
                    a = (lo - s) / d
                    b2 = (hi - s) / d
                    if a > b2:
                        a, b2 = b2, a
                    t0 = max(t0, a)
                    t1 = min(t1, b2)
                    if t0 > t1:
                        ok = False
                        break
            if ok and t0 < best:
                best = t0
        out[i] = best if best < rmax else np.inf
    return out


def sectors(angles_body: np.ndarray, ranges: np.ndarray, n_sectors: int) -> np.ndarray:
    """Per sector (sector i centred on i * 360 / n degrees clockwise from the front, as
    ArduPilot's proximity sectors are), the nearest return of the rays in it; +inf for none."""
    width = 2 * math.pi / n_sectors
    cw = (-np.asarray(angles_body)) % (2 * math.pi)             # clockwise from forward
    k = np.floor((cw + width / 2) / width).astype(np.int64) % n_sectors
    out = np.full(n_sectors, np.inf)
    np.minimum.at(out, k, np.asarray(ranges, float))
    return out
