"""The rover's working map: the loaded map plus sensed static obstacles, with global planning
and the blocked-path check. Pure (no I/O): used by ``rovernav sim`` and the service."""

from __future__ import annotations

import numpy as np

from rovernav.errors import InObstacle, PlanningError
from rovernav.maps import OccupancyGrid
from rovernav.planning import PlannerConfig, PlanningMap, plan


LOCAL_RESOLUTION_M = 0.05


class NavMap:
    def __init__(self, grid: OccupancyGrid, robot_radius_m: float, plan_margin_m: float = 0.4,
                 planner: str = "improved") -> None:
        self.radius = float(robot_radius_m)
        self.margin = float(plan_margin_m)
        self.base = grid
        self.points_marked = np.zeros(grid.shape, bool)    # static points reported by a detector (kept)
        self.sensed = np.zeros(grid.shape, bool)           # the scan perception's evidence (comes and goes)
        self._sensed_cells = np.zeros(0, np.int64)         # the same, as sorted flat indices
        self.fence = np.zeros(grid.shape, bool)            # the autopilot's geofence: forbidden cells
        # the ablation's classic A* is the paper's (eq. 3: Euclidean h, raw cell path); with the
        # octile h its optimal staircase among the equal-cost ones runs diagonal-first past
        # corners (measured: static clearance 0.23 m instead of 0.64 m on the paper scenarios)
        self.pcfg = PlannerConfig(planner=planner, smooth=planner == "improved", heuristic="euclidean")
        # the inflation cost falls to zero at twice the margin: at the margin itself a step still
        # costs 1 + cost_weight / 4 times its length, so the plan keeps about the margin where
        # there is room (measured: on the 200-seed yard suite 97.0 %, as the hard margin; a band
        # of one margin read 90 % on its first 40 seeds, the hard margin 100 %, from paths that
        # hugged corners)
        self.cost_band_m = 2.0 * self.margin
        self.new_cells_xy = np.zeros((0, 2))      # the cells the last map update marked
        self.version = 0                          # +1 on every map change
        self._added: list[tuple[int, np.ndarray]] = []   # (version, cells it marked), the last few
        # distances beyond this are not told apart (the planner's cost band, the local planner's
        # clearance caps and the car's path search all look closer): a changed cell changes the
        # fields only within it, so map updates are local (:meth:`_apply`)
        self.distance_cap_m = self.radius + max(self.cost_band_m, 1.0) + 0.5 + grid.resolution
        self.grid = OccupancyGrid(grid.occupied.copy(), grid.resolution, grid.origin, source=grid.source,
                                  distance_cap_m=self.distance_cap_m)
        self.occ = self.grid.occupied           # the composed map (updated in place)
        # lethal within the rover's radius, an inflation cost beyond it: the plan keeps its
        # clearance where there is room and takes a passage the bare radius fits
        self.pmap = PlanningMap(self.grid, self.radius, self.cost_band_m)
        # the local planner's collision grid: the same obstacles on cells of at most
        # LOCAL_RESOLUTION_M (its true lower bound of the clearance gives away about 1.4 cells:
        # 0.35 m on a 0.25 m map, which closed passages a car cannot turn out of)
        self.local_grid = self.grid.refined(LOCAL_RESOLUTION_M)
        self._k = int(round(grid.resolution / self.local_grid.resolution))

    def _apply(self, on: np.ndarray, off: np.ndarray) -> bool:
        """Cells ((K, 2) rows / columns) that became occupied / free: every layer is updated
        where the change reaches it (the distance fields within their cap, the planner's layers
        within its inflation), in place; True when something changed."""
        g = self.grid
        on = g.set_cells(on[:, 0], on[:, 1], True)
        off = g.set_cells(off[:, 0], off[:, 1], False)
        if not (len(on) or len(off)):
            return False
        self.pmap.update(np.concatenate([on, off]))
        if self.local_grid is not g:
            k = self._k
            sub = np.stack(np.meshgrid(np.arange(k), np.arange(k), indexing="ij"), -1).reshape(-1, 2)
            for cells, value in ((on, True), (off, False)):
                if len(cells):
                    fine = (cells[:, None, :] * k + sub[None]).reshape(-1, 2)
                    self.local_grid.set_cells(fine[:, 0], fine[:, 1], value)
        self.new_cells_xy = g.cells_to_world(on) if len(on) else np.zeros((0, 2))
        self.version += 1
        if len(on):
            self._added = self._added[-31:] + [(self.version, self.new_cells_xy)]
        return True

    def added_since(self, version: int) -> np.ndarray:
        """Centres (x, y) of the cells marked by the updates after ``version`` (the last 32)."""
        parts = [xy for v, xy in self._added if v > version]
        return np.concatenate(parts) if parts else np.zeros((0, 2))

    def add_static_points(self, pts: np.ndarray) -> bool:
        """Mark cells hit by sensed points; True when the map changed."""
        pts = np.asarray(pts, float).reshape(-1, 2)
        if not len(pts):
            return False
        row, col = self.grid.points_to_cells(pts)
        new = ~self.occ[row, col]
        if not new.any():
            return False
        self.points_marked[row[new], col[new]] = True
        return self._apply(np.stack([row[new], col[new]], 1), np.zeros((0, 2), np.int64))

    def set_sensed_cells(self, flat: np.ndarray) -> bool:
        """As :meth:`set_sensed`, from the flat indices (sorted, unique) of the sensed cells:
        O(sensed cells), where a whole-map mask costs O(cells) to compare."""
        flat = np.asarray(flat, np.int64)
        on = np.setdiff1d(flat, self._sensed_cells, assume_unique=True)
        off = np.setdiff1d(self._sensed_cells, flat, assume_unique=True)
        if not (len(on) or len(off)):
            return False
        s = self.sensed.ravel()
        s[on] = True
        s[off] = False
        self._sensed_cells = flat
        return self._compose(np.concatenate([on, off]))

    def set_sensed(self, sensed: np.ndarray) -> bool:
        """The cells a scan perception marks now (cells may come and go: raytrace clearing);
        True when the map changed. Only the newly marked cells count for :meth:`blocked_ahead`."""
        changed = self._set_layer("sensed", sensed)
        self._sensed_cells = np.flatnonzero(self.sensed)
        return changed

    def set_fence(self, forbidden: np.ndarray) -> bool:
        """The geofence's forbidden cells (outside an inclusion fence, inside an exclusion one),
        laid over the map for the planner, the local planner and the recoveries alike; True when
        the map changed."""
        return self._set_layer("fence", forbidden)

    def _set_layer(self, name: str, mask: np.ndarray) -> bool:
        """Replace a layer (a whole-map mask) and re-compose the map where it differs."""
        mask = np.asarray(mask, bool)
        flip = np.flatnonzero(mask.ravel() != getattr(self, name).ravel())
        if not len(flip):
            return False
        setattr(self, name, mask.copy())
        return self._compose(flip)

    def _compose(self, flat: np.ndarray) -> bool:
        """Re-compose the map at the flat cell indices ``flat`` from its layers."""
        want = (self.base.occupied.ravel()[flat] | self.points_marked.ravel()[flat]
                | self.sensed.ravel()[flat] | self.fence.ravel()[flat])
        have = self.occ.ravel()[flat]
        W = self.occ.shape[1]
        cells = np.stack([flat // W, flat % W], 1)
        return self._apply(cells[want & ~have], cells[~want & have])

    def plan(self, start: tuple[float, float], goal: tuple[float, float], keep_out=None,
             tolerance_m: float = 0.0) -> np.ndarray:
        """Polyline from start to goal (raises PlanningError subclasses with a reason).

        A goal the rover cannot stand on (within its radius of an obstacle or of the map's
        edge) is replaced by the nearest point it can stand on within ``tolerance_m - 0.05`` of
        it: the path then ends there (the caller tightens the arrival tolerance accordingly). A
        goal whose tolerance disc holds no such point is refused with the reason.

        ``keep_out``: discs (x, y, radius) planned around for this plan only, e.g. obstacles that
        were tracked as moving and have stopped on the path. When no path avoids them (a disc
        covers the goal, or closes the only passage) the plan ignores them: the local planner
        still keeps the rover off them."""
        discs = np.asarray(keep_out if keep_out is not None else np.zeros((0, 3)), float).reshape(-1, 3)
        if len(discs):
            occ = self.occ.copy()
            g = self.base
            infl = self.radius + g.resolution
            for x, y, r in discs:
                # a tracked obstacle's place is uncertain and the local planner keeps a gap to
                # tracks: the disc is grown by the margin (a hard one, not a cost). A disc that
                # would cover the goal is shrunk to leave it free; one the rover stands in is kept
                # whole: the plan first escapes to the nearest free cell
                r = min(r + self.margin, np.hypot(goal[0] - x, goal[1] - y) - infl)
                if r > 0:
                    _mark_disc(occ, g, x, y, r)
            grid, pmap = self._variant(occ)
            try:
                return self._plan_on(pmap, grid, start, self.reachable_goal(goal, tolerance_m))
            except PlanningError:
                pass
        try:
            return self._plan_on(self.pmap, self.grid, start, self.reachable_goal(goal, tolerance_m))
        except InObstacle as e:
            if "goal" not in str(e) or not self.sensed.any():
                raise
            # the goal is blocked by what the sensors see (a mover that stood at the goal and was
            # mapped, a cart parked beside it), not by the loaded map: plan to it as if those
            # cells near it were free, as keep-out discs are shrunk to leave the goal free. The
            # local planner still keeps the rover off them, and the approach watchdog reports a
            # goal that stays blocked
            near = np.zeros(self.base.shape, bool)
            _mark_disc(near, self.base, float(goal[0]), float(goal[1]),
                       self.radius + self.cost_band_m + tolerance_m + self.base.resolution)
            occ = self.base.occupied | self.points_marked | self.fence | (self.sensed & ~near)
            if (occ == self.occ).all():
                raise
            grid, pmap = self._variant(occ)
            return self._plan_on(pmap, grid, start, _reachable(pmap, grid, goal, tolerance_m))

    def _variant(self, occ: np.ndarray) -> tuple[OccupancyGrid, PlanningMap]:
        """The grid and planning map of the occupancy ``occ`` for one plan: copies of the
        working map's, updated where ``occ`` differs (a few discs), not built anew."""
        g = self.grid
        grid = OccupancyGrid(g.occupied.copy(), g.resolution, g.origin, source=g.source,
                             distance_cap_m=self.distance_cap_m)
        grid.__dict__["distance_field"] = g.distance_field.copy()
        on = np.argwhere(occ & ~g.occupied)
        off = np.argwhere(~occ & g.occupied)
        return grid, self.pmap.derived(grid, on, off)

    def reachable_goal(self, goal, tolerance_m: float = 0.0) -> tuple[float, float]:
        """``goal``, or the nearest point within tolerance_m - 0.05 of it where the rover can
        stand (raises InObstacle / OutOfMap with the reason when there is none)."""
        return _reachable(self.pmap, self.grid, goal, tolerance_m)

    def _plan_on(self, pmap: PlanningMap, grid: OccupancyGrid, start, goal) -> np.ndarray:
        """Plan on ``pmap``. A start in the lethal zone (the rover's disc touches a newly seen
        or a parked obstacle) gets a first leg to the nearest cell outside it."""
        try:
            return self._polyline(plan(pmap, start, goal, self.pcfg), start, goal)
        except InObstacle as e:
            if "start" not in str(e):
                raise
            free = _nearest_free(pmap.blocked, grid, start, max_m=2.0)
            if free is None:
                raise
            path = self._polyline(plan(pmap, free, goal, self.pcfg), free, goal)
            return np.vstack([np.asarray(start, float)[None], path])

    @staticmethod
    def _polyline(res, start, goal) -> np.ndarray:
        path = np.array(res.waypoints_xy, float)
        path[0] = start
        path[-1] = goal
        return path

    def blocked_ahead(self, follower, clearance: float | None = None, cells: np.ndarray | None = None) -> bool:
        """The path ahead of the follower passes within ``clearance`` (default: the radius plus
        half the planning margin) of an obstacle cell the last map update added (or of
        ``cells``, centres in metres). Only new cells count: a plan through a narrow passage
        that is known already is not "blocked" again by every map update."""
        new = self.new_cells_xy if cells is None else cells
        if not len(new):
            return False
        need = self.radius + 0.5 * self.margin if clearance is None else clearance
        pts = follower.samples_ahead(self.grid.resolution / 2)
        half_diag = self.grid.resolution * np.sqrt(0.5)
        for k in range(0, len(new), 256):
            d = np.hypot(pts[:, None, 0] - new[None, k:k + 256, 0], pts[:, None, 1] - new[None, k:k + 256, 1])
            if (d.min(axis=1) - half_diag < need).any():
                return True
        return False


def _reachable(pmap: PlanningMap, grid: OccupancyGrid, goal, tolerance_m: float) -> tuple[float, float]:
    try:
        pmap.cell_of(goal, "goal")
        return float(goal[0]), float(goal[1])
    except InObstacle as e:
        r, c = grid.world_to_cell(float(goal[0]), float(goal[1]))
        if grid.occupied[r, c]:
            raise                             # inside an obstacle: refused, whatever the tolerance
        reach = tolerance_m - 0.05
        q = _nearest_free(pmap.blocked, grid, goal, max_m=reach) if reach > 0 else None
        if q is None:
            raise InObstacle(f"{e}, and no point within its tolerance ({tolerance_m:.2f} m) is free") from None
        return q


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
