"""The rover's working map: the loaded map plus sensed static obstacles, with global planning
and the blocked-path check. Pure (no I/O): used by ``rovernav sim`` and the service."""

from __future__ import annotations

import numpy as np

from rovernav.control import first_blocked
from rovernav.errors import InObstacle, NoPath, PlanningError
from rovernav.maps import OccupancyGrid
from rovernav.planning import PlannerConfig, PlanningMap, plan


LOCAL_RESOLUTION_M = 0.1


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
        # the local planner's collision grid: the same obstacles on cells of at most
        # LOCAL_RESOLUTION_M (its true lower bound of the clearance gives away about 1.4 cells:
        # 0.35 m on a 0.25 m map, which closed passages a car cannot turn out of)
        self.local_grid = self.grid.refined(LOCAL_RESOLUTION_M)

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

    def plan(self, start: tuple[float, float], goal: tuple[float, float], keep_out=None) -> np.ndarray:
        """Polyline from start to goal (raises PlanningError subclasses with a reason).

        ``keep_out``: discs (x, y, radius) planned around for this plan only, e.g. obstacles that
        were tracked as moving and have stopped on the path. When no path avoids them (a disc
        covers the goal, or closes the only passage) the plan ignores them: the local planner
        still keeps the rover off them."""
        discs = np.asarray(keep_out if keep_out is not None else np.zeros((0, 3)), float).reshape(-1, 3)
        if len(discs):
            occ = self.occ.copy()
            g = self.base
            infl = self.radius + self.margin + g.resolution
            for x, y, r in discs:
                # a disc that would cover the goal is shrunk to leave it free; one the rover
                # stands in is kept whole: the plan first escapes to the nearest free cell
                r = min(r, np.hypot(goal[0] - x, goal[1] - y) - infl)
                if r > 0:
                    _mark_disc(occ, g, x, y, r)
            grid = OccupancyGrid(occ, g.resolution, g.origin, source=g.source)
            try:
                return self._plan_on(PlanningMap(grid, self.radius + self.margin), grid, start, goal, escape_first=True)
            except PlanningError:
                pass
        try:
            return self._plan_on(self.pmap, self.grid, start, goal)
        except (NoPath, InObstacle) as e:
            if isinstance(e, InObstacle) and "goal" not in str(e):
                raise
            # the margin closed a passage (or covers the goal) that the rover's bare radius
            # fits: plan with the radius alone (the local planner keeps the footprint clear)
            try:
                return self._polyline(plan(self._tight_map(), start, goal, self.pcfg), start, goal)
            except PlanningError:
                raise e from None

    def _tight_map(self) -> PlanningMap:
        if self._tight is None:
            self._tight = PlanningMap(self.grid, self.radius)
        return self._tight

    def _plan_on(self, pmap: PlanningMap, grid: OccupancyGrid, start, goal, escape_first: bool = False) -> np.ndarray:
        """Plan on ``pmap``. A start inside the planning margin (next to a newly seen or a
        parked obstacle) is handled by planning with the bare footprint, or by a first leg to the
        nearest cell outside the margin; ``escape_first`` tries the latter first (around a parked
        obstacle the bare-footprint path would squeeze past it)."""
        try:
            return self._polyline(plan(pmap, start, goal, self.pcfg), start, goal)
        except InObstacle as e:
            if "start" not in str(e):
                raise
            first = e
        tries = ("escape", "tight") if escape_first else ("tight", "escape")
        for how in tries:
            try:
                if how == "tight":
                    tight = self._tight_map() if pmap is self.pmap else PlanningMap(grid, self.radius)
                    return self._polyline(plan(tight, start, goal, self.pcfg), start, goal)
                free = _nearest_free(pmap.blocked, grid, start, max_m=2.0)
                if free is not None:
                    path = self._polyline(plan(pmap, free, goal, self.pcfg), free, goal)
                    return np.vstack([np.asarray(start, float)[None], path])
            except InObstacle as e2:
                if "start" not in str(e2):
                    raise
        raise first

    @staticmethod
    def _polyline(res, start, goal) -> np.ndarray:
        path = np.array(res.waypoints_xy, float)
        path[0] = start
        path[-1] = goal
        return path

    def blocked_ahead(self, follower, clearance: float | None = None) -> bool:
        """The path ahead of the follower crosses the planning inflation (a path planned on
        this map), or, with ``clearance``, comes closer than that to an obstacle square (a car's
        drivable path, which may pass closer than the planning margin)."""
        if clearance is None:
            pts = follower.samples_ahead(self.grid.resolution / 2)
            return first_blocked(pts, self.pmap.blocked, self.grid.origin, self.grid.resolution) >= 0
        g = self.local_grid
        pts = follower.samples_ahead(g.resolution / 2)
        col = np.floor((pts[:, 0] - g.origin[0]) / g.resolution).astype(np.int64)
        row = np.floor((pts[:, 1] - g.origin[1]) / g.resolution).astype(np.int64)
        ok = (row >= 0) & (row < g.height) & (col >= 0) & (col < g.width)
        if not ok.all():
            return True
        return bool((g.distance_field[row, col] - g.resolution * np.sqrt(2) < clearance).any())


def _mark_disc(occ: np.ndarray, g: OccupancyGrid, x: float, y: float, r: float) -> None:
    """Mark the cells whose centres lie in the disc (only its bounding box is visited)."""
    res = g.resolution
    c0 = max(int(np.floor((x - r - g.origin[0]) / res)), 0)
    c1 = min(int(np.ceil((x + r - g.origin[0]) / res)), g.width)
    r0 = max(int(np.floor((y - r - g.origin[1]) / res)), 0)
    r1 = min(int(np.ceil((y + r - g.origin[1]) / res)), g.height)
    if c0 >= c1 or r0 >= r1:
        return
    cy = g.origin[1] + (np.arange(r0, r1) + 0.5) * res
    cx = g.origin[0] + (np.arange(c0, c1) + 0.5) * res
    occ[r0:r1, c0:c1] |= (cx[None, :] - x) ** 2 + (cy[:, None] - y) ** 2 <= r * r


def _nearest_free(blocked: np.ndarray, g: OccupancyGrid, xy, max_m: float):
    """Centre of the nearest traversable cell of ``blocked`` within ``max_m`` of ``xy`` (None if
    there is none); only a window around ``xy`` is searched."""
    res = g.resolution
    c = int(np.floor((xy[0] - g.origin[0]) / res))
    r = int(np.floor((xy[1] - g.origin[1]) / res))
    k = int(np.ceil(max_m / res))
    r0, r1 = max(r - k, 0), min(r + k + 1, blocked.shape[0])
    c0, c1 = max(c - k, 0), min(c + k + 1, blocked.shape[1])
    if r0 >= r1 or c0 >= c1:
        return None
    win = ~blocked[r0:r1, c0:c1].astype(bool)
    rr, cc = np.nonzero(win)
    if not len(rr):
        return None
    px = g.origin[0] + (cc + c0 + 0.5) * res
    py = g.origin[1] + (rr + r0 + 0.5) * res
    d = np.hypot(px - xy[0], py - xy[1])
    i = int(np.argmin(d))
    return (float(px[i]), float(py[i])) if d[i] <= max_m else None
