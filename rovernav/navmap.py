"""The rover's working map: the loaded map plus sensed static obstacles, with global planning
and the blocked-path check. Pure (no I/O): used by ``rovernav sim`` and the service."""

from __future__ import annotations

import numpy as np

from rovernav.control import first_blocked
from rovernav.errors import InObstacle
from rovernav.maps import OccupancyGrid
from rovernav.planning import PlannerConfig, PlanningMap, plan


class NavMap:
    def __init__(self, grid: OccupancyGrid, robot_radius_m: float, plan_margin_m: float = 0.4,
                 planner: str = "improved") -> None:
        self.radius = float(robot_radius_m)
        self.margin = float(plan_margin_m)
        self.occ = grid.occupied.copy()
        self.base = grid
        self.pcfg = PlannerConfig(planner=planner, smooth=planner == "improved")
        self._rebuild()

    def _rebuild(self) -> None:
        g = self.base
        self.grid = OccupancyGrid(self.occ.copy(), g.resolution, g.origin, source=g.source)
        self.pmap = PlanningMap(self.grid, self.radius + self.margin)
        self._tight = None

    def add_static_points(self, pts: np.ndarray) -> bool:
        """Mark cells hit by sensed points; True when the map changed."""
        pts = np.asarray(pts, float).reshape(-1, 2)
        if not len(pts):
            return False
        g = self.grid
        col = np.floor((pts[:, 0] - g.origin[0]) / g.resolution).astype(np.int64)
        row = np.floor((pts[:, 1] - g.origin[1]) / g.resolution).astype(np.int64)
        ok = (row >= 0) & (row < g.height) & (col >= 0) & (col < g.width)
        row, col = row[ok], col[ok]
        new = ~self.occ[row, col]
        if not new.any():
            return False
        self.occ[row[new], col[new]] = True
        self._rebuild()
        return True

    def plan(self, start: tuple[float, float], goal: tuple[float, float]) -> np.ndarray:
        """Polyline from start to goal (raises PlanningError subclasses with a reason)."""
        try:
            res = plan(self.pmap, start, goal, self.pcfg)
        except InObstacle as e:
            if "start" not in str(e):
                raise
            # the rover is inside the planning margin (e.g. close to a newly seen obstacle):
            # plan with the bare footprint instead
            if self._tight is None:
                self._tight = PlanningMap(self.grid, self.radius)
            res = plan(self._tight, start, goal, self.pcfg)
        path = np.array(res.waypoints_xy, float)
        path[0] = start
        path[-1] = goal
        return path

    def blocked_ahead(self, follower) -> bool:
        pts = follower.samples_ahead(self.grid.resolution / 2)
        return first_blocked(pts, self.pmap.blocked, self.grid.origin, self.grid.resolution) >= 0
