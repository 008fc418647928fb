"""Occupancy grid in the map frame (ENU), with world<->cell conversion and derived fields.

Storage convention: ``occupied[row, col]`` with row 0 at the *bottom* (smallest y), column 0 at
the left (smallest x), exactly like ROS ``nav_msgs/OccupancyGrid.data``. Map files are stored the
other way up (row 0 of a PGM image is the top, max y); the loaders flip them.

``origin`` is the world position (m) of the outer lower-left corner of cell (0, 0), as map_server's
``origin`` is. The centre of cell (row, col) is ``origin + (col + 0.5, row + 0.5) * resolution``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from rovernav.maps import edt


@dataclass(eq=False)
class OccupancyGrid:
    occupied: np.ndarray
    resolution: float
    origin: tuple[float, float] = (0.0, 0.0)
    unknown: np.ndarray | None = None
    cost: np.ndarray | None = None
    source: str = "<memory>"
    meta: dict = field(default_factory=dict)
    # distances beyond this are not told apart (the field holds min(distance, cap)): a changed
    # cell then changes the field only within the cap of it (:meth:`set_cells`)
    distance_cap_m: float = math.inf

    def __post_init__(self) -> None:
        occ = np.asarray(self.occupied)
        if occ.ndim != 2 or occ.size == 0:
            raise ValueError(f"occupancy array must be 2-D and non-empty, got shape {occ.shape}")
        self.occupied = np.ascontiguousarray(occ.astype(bool, copy=False))
        if not (self.distance_cap_m > 0):
            raise ValueError(f"distance_cap_m must be > 0 m, got {self.distance_cap_m}")
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise ValueError(f"resolution must be a positive number of metres, got {self.resolution}")
        self.resolution = float(self.resolution)
        self.origin = (float(self.origin[0]), float(self.origin[1]))
        for name in ("unknown", "cost"):
            arr = getattr(self, name)
            if arr is not None and np.shape(arr) != occ.shape:
                raise ValueError(f"{name} array shape {np.shape(arr)} != occupancy shape {occ.shape}")

    # --- shape -----------------------------------------------------------------------------------
    @property
    def height(self) -> int:
        return self.occupied.shape[0]

    @property
    def width(self) -> int:
        return self.occupied.shape[1]

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the map in metres (for plotting)."""
        x0, y0 = self.origin
        return (x0, x0 + self.width * self.resolution, y0, y0 + self.height * self.resolution)

    # --- conversions -----------------------------------------------------------------------------
    def world_to_cell(self, x: float, y: float) -> tuple[int, int]:
        """World (m) -> (row, col) of the cell containing the point. May be out of bounds."""
        col = math.floor((x - self.origin[0]) / self.resolution)
        row = math.floor((y - self.origin[1]) / self.resolution)
        return row, col

    def cell_to_world(self, row: float, col: float) -> tuple[float, float]:
        """(row, col) -> world position (m) of the cell centre."""
        return (self.origin[0] + (col + 0.5) * self.resolution,
                self.origin[1] + (row + 0.5) * self.resolution)

    def cells_to_world(self, cells: np.ndarray) -> np.ndarray:
        """(N, 2) array of (row, col) -> (N, 2) array of (x, y) cell centres in metres."""
        cells = np.asarray(cells, dtype=float).reshape(-1, 2)
        xy = np.empty_like(cells)
        xy[:, 0] = self.origin[0] + (cells[:, 1] + 0.5) * self.resolution
        xy[:, 1] = self.origin[1] + (cells[:, 0] + 0.5) * self.resolution
        return xy

    def points_to_cells(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) of the cells holding the points (N, 2); points off the map are left out."""
        pts = np.asarray(pts, float).reshape(-1, 2)
        col = np.floor((pts[:, 0] - self.origin[0]) / self.resolution).astype(np.int64)
        row = np.floor((pts[:, 1] - self.origin[1]) / self.resolution).astype(np.int64)
        ok = (row >= 0) & (row < self.height) & (col >= 0) & (col < self.width)
        return row[ok], col[ok]

    def in_bounds(self, row: int, col: int) -> bool:
        return 0 <= row < self.height and 0 <= col < self.width

    def contains(self, x: float, y: float) -> bool:
        return self.in_bounds(*self.world_to_cell(x, y))

    def is_occupied(self, row: int, col: int) -> bool:
        """True for occupied cells and for every cell outside the map."""
        return not self.in_bounds(row, col) or bool(self.occupied[row, col])

    # --- derived fields --------------------------------------------------------------------------
    @cached_property
    def distance_field(self) -> np.ndarray:
        """Metres from each cell centre to the nearest occupied cell centre (0 inside obstacles),
        at most ``distance_cap_m``.

        The map's edge is an obstacle: the ring of cells just outside the map counts as
        occupied, so everything built on this field (the planner's inflation, the local
        planner's collision checks, the recoveries, a car's drivable path) keeps the rover's
        disc inside the map, as the referee does. float32, same shape as the grid. Computed once
        (exact Euclidean distance transform) and kept up to date by :meth:`set_cells`.
        """
        return edt.distance_field(self.occupied, self.resolution, self.distance_cap_m)

    @cached_property
    def obstacle_distance(self) -> np.ndarray:
        """As :attr:`distance_field` but to the occupied cells only (the map's edge is not an
        obstacle here; +inf everywhere when the map has none), never capped: for metrics that
        measure the clearance to what the map draws, as the paper's Table 1 does."""
        return edt.distance_field(self.occupied, self.resolution, math.inf, edge=False)

    def set_cells(self, rows: np.ndarray, cols: np.ndarray, value: bool) -> np.ndarray:
        """Mark the cells occupied (``value`` True) or free, in place; returns the (K, 2) cells
        that changed. The distance field, when it has been computed, is updated where the change
        can reach it (within ``distance_cap_m``) and equals a full transform of the new grid;
        :attr:`obstacle_distance` is dropped (recomputed on use)."""
        rows = np.asarray(rows, np.int64).ravel()
        cols = np.asarray(cols, np.int64).ravel()
        flip = self.occupied[rows, cols] != value
        if not flip.any():
            return np.zeros((0, 2), np.int64)
        cells = np.unique(np.stack([rows[flip], cols[flip]], 1), axis=0)
        self.occupied[cells[:, 0], cells[:, 1]] = value
        self.__dict__.pop("obstacle_distance", None)
        if "distance_field" in self.__dict__:
            df = self.__dict__["distance_field"]
            if value:       # new obstacles: distances only fall, to them
                edt.add_obstacles(df, cells, self.resolution, self.distance_cap_m)
            else:           # cleared: distances rise where they were the nearest, within the cap
                reach = int(math.ceil(self.distance_cap_m / self.resolution)) + 1 \
                    if math.isfinite(self.distance_cap_m) else max(self.shape)
                edt.update_distance(self.occupied, df, self.resolution, self.distance_cap_m,
                                    edt.affected(cells, self.shape, reach))
        return cells

    def refined(self, max_resolution_m: float) -> "OccupancyGrid":
        """The same obstacles on cells no larger than ``max_resolution_m`` (each cell split
        into k x k): the union of the small squares is exactly the big one, so collision bounds
        computed on the refined grid stay true and lose less to the cell size (the DWA's static
        bound gives away about 1.4 cells). Returns self when the cells are already small enough."""
        k = int(np.ceil(self.resolution / max_resolution_m - 1e-9))
        if k <= 1:
            return self
        occ = np.repeat(np.repeat(self.occupied, k, axis=0), k, axis=1)
        return OccupancyGrid(occ, self.resolution / k, self.origin, None, None,
                             f"{self.source} refined x{k}", dict(self.meta), self.distance_cap_m)

    def lethal_m(self, radius_m: float) -> float:
        """The largest distance-field value a disc robot of ``radius_m`` cannot stand at: its
        disc reaches an obstacle cell's face (or the map's edge) within it."""
        return radius_m + 0.5 * self.resolution

    def inflate(self, radius_m: float) -> "OccupancyGrid":
        """Grid whose occupied cells are those a disc robot of ``radius_m`` cannot stand on.

        A cell is blocked when its centre lies within ``radius_m + resolution / 2`` of an occupied
        cell centre, so that a robot centred on a free cell clears the faces of every obstacle cell
        by ``radius_m``. ``radius_m = 0`` returns a copy of the grid.
        """
        if not (math.isfinite(radius_m) and radius_m >= 0):
            raise ValueError(f"inflation radius must be >= 0 m, got {radius_m}")
        if radius_m == 0:
            occ = self.occupied.copy()
        else:
            if self.lethal_m(radius_m) > self.distance_cap_m:
                raise ValueError(f"inflation by {radius_m} m reads beyond the distance cap {self.distance_cap_m} m")
            occ = self.distance_field <= self.lethal_m(radius_m) + 1e-9
        return OccupancyGrid(occ, self.resolution, self.origin, None, None,
                             f"{self.source} inflated {radius_m:g} m", dict(self.meta))

    def __repr__(self) -> str:
        return (f"OccupancyGrid({self.width}x{self.height} cells, {self.resolution} m/cell, "
                f"origin={self.origin}, {int(self.occupied.sum())} occupied, source={self.source!r})")
