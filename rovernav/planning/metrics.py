"""Path metrics of the paper's Table 1, plus minimum clearance."""

from __future__ import annotations

import math

import numpy as np

from rovernav.geometry import wrap_angle
from rovernav.maps.grid import OccupancyGrid
from rovernav.planning import _kernels as K


def turning(points_xy: np.ndarray, tol_rad: float = 1e-6) -> tuple[float, int]:
    """(total turning angle in degrees, number of turns) of a polyline.

    At every interior vertex the heading change is wrapped to (-180, 180] degrees; the total is
    the sum of its magnitudes and a turn is a vertex with a change above ``tol_rad``.
    Zero-length segments are skipped.
    """
    p = np.asarray(points_xy, dtype=float)
    if len(p) < 3:
        return 0.0, 0
    d = np.diff(p, axis=0)
    d = d[np.hypot(d[:, 0], d[:, 1]) > 1e-12]
    if len(d) < 2:
        return 0.0, 0
    heading = np.arctan2(d[:, 1], d[:, 0])
    dh = np.abs(wrap_angle(np.diff(heading)))
    return float(np.degrees(dh.sum())), int((dh > tol_rad).sum())


def path_length(points_xy: np.ndarray) -> float:
    p = np.asarray(points_xy, dtype=float)
    return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0


def min_clearance(grid: OccupancyGrid, points_xy: np.ndarray) -> float:
    """Exact minimum distance (m) from the polyline to the centre of any occupied cell of ``grid``
    (the map as loaded, not inflated); inf when the map has no obstacle."""
    occ = grid.occupied
    if not occ.any():
        return math.inf
    edt_cells = grid.obstacle_distance.astype(np.float64) / grid.resolution
    p = np.asarray(points_xy, dtype=float)
    cols = (p[:, 0] - grid.origin[0]) / grid.resolution - 0.5
    rows = (p[:, 1] - grid.origin[1]) / grid.resolution - 0.5
    blocked = occ.view(np.uint8)
    best = math.inf
    if len(p) == 1:
        r, c = int(round(rows[0])), int(round(cols[0]))
        return float(grid.obstacle_distance[r, c])
    for i in range(len(p) - 1):
        best = K.segment_min_dist(cols[i], rows[i], cols[i + 1], rows[i + 1], blocked, edt_cells,
                                  best, -1.0)
    return best * grid.resolution


def path_metrics(grid: OccupancyGrid, points_xy: np.ndarray, *, visited_nodes: int | None = None,
                 planning_time_s: float | None = None) -> dict:
    """Table 1 metrics of a path given as world points (metres)."""
    angle, turns = turning(points_xy)
    clearance = min_clearance(grid, points_xy)
    return {
        "planning_time_s": planning_time_s,
        "total_turning_angle_deg": angle,
        "turns": turns,
        "path_length_m": path_length(points_xy),
        "visited_nodes": visited_nodes,
        "min_clearance_m": None if math.isinf(clearance) else clearance,
    }
