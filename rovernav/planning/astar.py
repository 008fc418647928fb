"""Classic A* (paper 2.1) and the improved A* (paper 3.1 and 3.3), plus the planning facade.

Usage::

    pmap = PlanningMap(grid, robot_radius_m=0.3)          # once per map: inflation, tables
    result = plan(pmap, (x0, y0), (x1, y1), PlannerConfig(planner="improved"))
    result.waypoints_xy                                    # optimized polyline, world metres

Pure code: no clock is read unless the caller passes one (``clock=time.perf_counter``), which
then times the phases into ``result.stats``.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from rovernav.errors import InObstacle, NoPath, OutOfMap, PlanningError
from rovernav.maps import edt
from rovernav.maps.grid import OccupancyGrid
from rovernav.planning import _kernels as K

PLANNERS = ("classic", "improved")
HEURISTICS = {"octile": K.HEUR_OCTILE, "euclidean": K.HEUR_EUCLIDEAN}


@dataclass(frozen=True)
class PlannerConfig:
    """Global planner settings.

    planner: ``classic`` (paper 2.1) or ``improved`` (3.1 heuristic weighting + 3.3 vertex
        avoidance, each switchable below).
    heuristic: the distance estimate h: ``octile`` (the exact obstacle-free distance of the
        8-connected grid, the tightest admissible one) or ``euclidean`` (the paper's eq. 3).
        None (default): octile for classic A* (the optimal search: 1.0x to 53x fewer visited
        nodes than with eq. 3 on the planner bench's maps), euclidean for the improved planner,
        which weights it by eq. 12 as the paper does (fewer visited nodes than an octile base
        on 7 of the bench's 9 quick maps; ``python -m bench.planners`` prints both).
    obstacle_weight_p: ``p`` of eq. 12; larger p -> weaker heuristic inflation in cluttered areas.
    obstacle_probability: use eq. 8-12 (improved only).
    vertex_avoidance: use eq. 15 (improved only).
    vertex_fallback: when eq. 15 disconnects start and goal: ``soft`` (vertex neighbours cost
        ``soft_penalty_cells`` extra instead of being excluded), ``off`` (ignore the rule) or
        ``none`` (report no path). Which fallback ran is reported in the stats.
    smooth: run the multi-round polyline optimization (3.2).
    collinear_eps: tolerance of eq. 13 (sine of the turn angle).
    safety_distance_m: D of eq. 14; None -> one cell. Never less than half a cell diagonal, so that
        an accepted segment cannot clip a blocked cell.
    shortcut_patience: consecutive failed shortcut candidates before the scan from P_i stops.
    max_rounds: bound on the forward/reverse optimization rounds (3.2.3).
    cost_weight: on a map with an inflation cost (``PlanningMap(..., cost_margin_m=...)``), a
        step next to the lethal zone costs up to 1 + cost_weight times its length; 0 ignores it.
    """

    planner: str = "improved"
    heuristic: str | None = None
    obstacle_weight_p: float = 2.0
    obstacle_probability: bool = True
    vertex_avoidance: bool = True
    vertex_fallback: str = "soft"
    soft_penalty_cells: float = 2.0
    smooth: bool = True
    collinear_eps: float = 1e-3
    safety_distance_m: float | None = None
    shortcut_patience: int = 4
    max_rounds: int = 10
    cost_weight: float = 10.0

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise ValueError(f"planner must be one of {PLANNERS}, got {self.planner!r}")
        if self.heuristic is None:
            object.__setattr__(self, "heuristic", "octile" if self.planner == "classic" else "euclidean")
        if self.heuristic not in HEURISTICS:
            raise ValueError(f"heuristic must be one of {tuple(HEURISTICS)}, got {self.heuristic!r}")
        if self.vertex_fallback not in ("soft", "off", "none"):
            raise ValueError(f"vertex_fallback must be soft, off or none, got {self.vertex_fallback!r}")
        if not (math.isfinite(self.obstacle_weight_p) and self.obstacle_weight_p >= 0):
            raise ValueError(f"obstacle_weight_p must be >= 0, got {self.obstacle_weight_p}")
        if self.safety_distance_m is not None and not (self.safety_distance_m >= 0):
            raise ValueError(f"safety_distance_m must be >= 0 m, got {self.safety_distance_m}")
        if not 0 <= self.collinear_eps < 1:
            raise ValueError(f"collinear_eps must be in [0, 1), got {self.collinear_eps}")
        if not (math.isfinite(self.cost_weight) and self.cost_weight >= 0):
            raise ValueError(f"cost_weight must be >= 0, got {self.cost_weight}")
        if self.shortcut_patience < 1 or self.max_rounds < 1:
            raise ValueError("shortcut_patience and max_rounds must be >= 1")


class PlanningMap:
    """A map prepared for planning: inflated grid and the tables every search reuses.

    Built once per (map, robot radius); searches on it are serialised by a lock because they share
    work arrays (a search touches only the cells it visits, so there is no per-search O(N) cost).

    Cells where the robot's disc would touch an obstacle (or leave the map) are lethal. With
    ``cost_margin_m`` > 0 the cells beyond carry an inflation cost, as Nav2's inflation layer
    does: 1 at the lethal boundary, falling quadratically to 0 at ``cost_margin_m`` further out
    (``cost``, float32 in [0, 1]). The planner then prefers clearance and still takes a passage
    that the radius fits. Without a margin the map is the paper's: blocked or free.
    """

    def __init__(self, grid: OccupancyGrid, robot_radius_m: float = 0.0, cost_margin_m: float = 0.0) -> None:
        self.grid = grid
        self.robot_radius_m = float(robot_radius_m)
        self.cost_margin_m = float(cost_margin_m)
        if not (math.isfinite(self.robot_radius_m) and self.robot_radius_m >= 0):
            raise ValueError(f"inflation radius must be >= 0 m, got {robot_radius_m}")
        need = grid.lethal_m(self.robot_radius_m) + self.cost_margin_m
        if need > grid.distance_cap_m:
            raise ValueError(f"the grid's distance cap {grid.distance_cap_m} m is below the radius + "
                             f"cost margin {need:.2f} m the planning map reads")
        H, W = grid.shape
        self.blocked = np.zeros((H, W), np.uint8)
        self.cost = np.ones((H, W), np.float32) if self.cost_margin_m > 0 else np.zeros((1, 1), np.float32)
        self.vertices = np.zeros((H, W), bool)
        self.excluded = np.zeros((H, W), np.uint8)
        # what the search reads, flat with a ring of blocked cells around the map (no bounds
        # checks; the ring is the map's edge): cell classes and the inflation cost
        self.Wp = W + 2
        self.cls = np.full((H + 2) * (W + 2), K.CLS_BLOCKED, np.uint8)
        self.cost_flat = np.ones((H + 2) * (W + 2), np.float32) if self.cost_margin_m > 0 \
            else np.zeros(1, np.float32)
        # cell-unit distance from each centre to the nearest blocked centre (inflated grid), up to
        # EDT_CAP_CELLS: the polyline optimizer's lower bound (its checks look no farther)
        self.edt = np.empty((H, W), np.float32)
        full = [(0, H, 0, W)]
        self._n_excluded = 0
        self._inflate(full)
        self._vertex_rule(full)
        edt.update_distance(self.blocked.view(bool), self.edt, 1.0, EDT_CAP_CELLS, full, edge=False)
        # summed-area table of blocked cells, with a zero row/column in front: O(1) rectangle counts
        self.sat = np.zeros((H + 1, W + 1), np.int32)
        self._sat_from = (0, 0)                 # rows / columns from which the table is stale
        self._refresh_sat()
        self._init_work()

    def _init_work(self) -> None:
        """The search's work arrays (nothing of the map in them)."""
        n = self.cls.shape[0]
        self._g = np.empty((n, 2), np.float64)          # g and h of each cell (K.astar_search)
        self._pos = np.empty(n, np.int32)               # an open cell's place in the heap (improved)
        self._parent = np.empty(n, np.int32)
        self._stamp = np.zeros(n, np.int32)
        self._sid = 0
        self._no_gcol = np.zeros((2, 1), np.int32)
        self._heap = np.empty(1 << 12, np.int64)
        self._key_bits = max(20, (n - 1).bit_length())   # the cell index in a heap key's low bits
        self._deferred = np.empty(max(self._n_excluded, 1), np.int64)
        self._queue = np.empty(POCKET_LIMIT, np.int64)
        self._lock = threading.Lock()

    def derived(self, grid: OccupancyGrid, on: np.ndarray, off: np.ndarray) -> "PlanningMap":
        """A planning map of ``grid``, a copy of this map's grid where the cells ``on`` ((K, 2))
        are occupied and ``off`` are free (``grid``'s distance field not yet updated for them):
        this map's layers copied and updated where the cells reach, in place of a build."""
        pm = PlanningMap.__new__(PlanningMap)
        pm.grid, pm.robot_radius_m, pm.cost_margin_m, pm.Wp = grid, self.robot_radius_m, self.cost_margin_m, self.Wp
        for name in ("blocked", "cost", "vertices", "excluded", "cls", "cost_flat", "edt", "sat"):
            setattr(pm, name, getattr(self, name).copy())
        pm._sat_from, pm._n_excluded = self._sat_from, self._n_excluded
        pm._init_work()
        changed = [grid.set_cells(on[:, 0], on[:, 1], True), grid.set_cells(off[:, 0], off[:, 1], False)]
        pm.update(np.concatenate(changed))
        return pm

    @property
    def inflated(self) -> OccupancyGrid:
        """The blocked cells as a grid (cells the robot's disc cannot stand on)."""
        g = self.grid
        return OccupancyGrid(self.blocked.astype(bool), g.resolution, g.origin, source=f"{g.source} inflated")

    # --- layers, built whole or updated where the grid changed ---------------------------------
    def _inflate(self, rects) -> np.ndarray:
        """blocked, cost and their flat copies inside ``rects`` from the grid's distance field;
        returns the (K, 2) cells whose blocked state changed."""
        df = self.grid.distance_field
        lethal = self.grid.lethal_m(self.robot_radius_m)
        # float32 thresholds, the same rule as OccupancyGrid.inflate,, as numpy compares and subtracts a Python float on a float32 field
        thr, l32 = np.float32(lethal + 1e-9), np.float32(lethal)
        m32 = np.float32(self.cost_margin_m)
        changed = np.empty((sum((r1 - r0) * (c1 - c0) for r0, r1, c0, c1 in rects), 2), np.int64)
        nch = 0
        for r0, r1, c0, c1 in rects:
            nch = K.inflate_rect(df, thr, l32, m32, self.blocked, self.cost, self.cls, self.cost_flat,
                                 self.Wp, r0, r1, c0, c1, changed, nch)
        return changed[:nch]

    def _vertex_rule(self, rects) -> None:
        """Obstacle vertices and the cells eq. 15 excludes (free neighbours of a vertex) inside
        ``rects``, from the blocked cells one and two cells around them."""
        for r0, r1, c0, c1 in rects:
            self._n_excluded += K.vertex_rect(self.blocked, self.vertices, self.excluded, self.cls,
                                              self.Wp, r0, r1, c0, c1)

    def _refresh_sat(self) -> None:
        """Bring the summed-area table up to date (only rows / columns from the first change on)."""
        mark, self._sat_from = self._sat_from, None     # a change marked meanwhile stays marked
        if mark is not None:
            K.sat_update(self.blocked, self.sat, mark[0], mark[1])

    def update(self, cells: np.ndarray) -> np.ndarray:
        """The grid's cells ``cells`` ((K, 2) rows / columns) changed (:meth:`OccupancyGrid.set_cells`
        updated its distance field): update every layer where the change reaches, and nothing
        else. The result equals a new PlanningMap of the grid (a test compares them). Returns the
        cells whose blocked state changed. Safe beside a running search: that search sees some
        mix of the old and the new map, as a search that started a moment earlier would have
        planned on the old one."""
        cells = np.asarray(cells, np.int64).reshape(-1, 2)
        if not len(cells):
            return cells
        g = self.grid
        reach = int(math.ceil((self.robot_radius_m + self.cost_margin_m) / g.resolution)) + 2
        changed = self._inflate(edt.affected(cells, g.shape, reach))
        if not len(changed):
            return changed
        self._vertex_rule(edt.affected(changed, g.shape, 2))
        now = self.blocked[changed[:, 0], changed[:, 1]].astype(bool)
        if now.all():
            # only newly blocked cells: distances fall, to them. A free cell's nearest blocked
            # cell has a free 4-neighbour (the step towards the free cell is nearer to it), so
            # the new cells on the edge of what is blocked now are the only sources needed
            self.edt[changed[:, 0], changed[:, 1]] = 0.0
            B = self.blocked.view(bool)
            H, W = B.shape
            r, c = changed[:, 0], changed[:, 1]
            inner = np.ones(len(changed), bool)
            for rr, cc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
                ok = (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)    # beyond the map: blocked
                inner[ok] &= B[rr[ok], cc[ok]]
            edge = ~inner
            edt.add_obstacles(self.edt, changed[edge], 1.0, EDT_CAP_CELLS)
        else:
            edt.update_distance(self.blocked.view(bool), self.edt, 1.0, EDT_CAP_CELLS,
                                edt.affected(changed, g.shape, int(EDT_CAP_CELLS) + 1), edge=False)
        r0, c0 = (int(v) for v in changed.min(axis=0))
        if self._sat_from is not None:
            r0, c0 = min(r0, self._sat_from[0]), min(c0, self._sat_from[1])
        self._sat_from = (r0, c0)
        if self._n_excluded > len(self._deferred):
            self._deferred = np.empty(2 * self._n_excluded, np.int64)
        return changed

    def flat(self, cell: tuple[int, int]) -> int:
        """Index of map cell (row, col) in the padded flat arrays the search reads."""
        return (cell[0] + 1) * self.Wp + cell[1] + 1

    # --- validation --------------------------------------------------------------------------
    def cell_of(self, xy: tuple[float, float], what: str) -> tuple[int, int]:
        x, y = float(xy[0]), float(xy[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            raise OutOfMap(f"{what} ({x}, {y}) is not a finite position")
        r, c = self.grid.world_to_cell(x, y)
        if not self.grid.in_bounds(r, c):
            x0, x1, y0, y1 = self.grid.extent
            raise OutOfMap(f"{what} ({x:.2f}, {y:.2f}) m is outside the map "
                           f"[{x0:.2f}, {x1:.2f}] x [{y0:.2f}, {y1:.2f}] m")
        if self.grid.occupied[r, c]:
            raise InObstacle(f"{what} ({x:.2f}, {y:.2f}) m is inside an obstacle")
        if self.blocked[r, c]:
            d = float(self.grid.distance_field[r, c])
            raise InObstacle(f"{what} ({x:.2f}, {y:.2f}) m is {d:.2f} m from an obstacle, closer "
                             f"than the robot radius {self.robot_radius_m:.2f} m allows")
        return r, c

    def strictly_disconnected(self, s: tuple[int, int], g: tuple[int, int]) -> bool:
        """True when eq. 15 certainly closes the goal off from the start: a bounded flood from
        the goal (:data:`POCKET_LIMIT` cells) runs out before it reaches the start. The search
        then starts with the soft rule at once instead of exhausting the strict one over the
        start's whole region. A start in such a pocket needs no check: the strict phase
        exhausts the small pocket and the search goes on from there (:func:`K.astar_search`)."""
        return K.strict_pocket(self.cls, self.Wp, self.flat(g), self.flat(s), POCKET_LIMIT, self._stamp,
                               self._next_sid(), self._queue) == 0

    def _next_sid(self) -> int:
        self._sid += 1
        if 3 * self._sid + 2 >= np.iinfo(np.int32).max:
            self._stamp.fill(0)
            self._sid = 1
        return self._sid

    def search(self, s: tuple[int, int], g: tuple[int, int], heur: int, improved: bool, p_weight: float,
               exclude: bool, fallback: bool, penalty: float, soft_from_start: bool,
               cost_weight: float, diagonal: float = math.sqrt(2.0),
               corner_cutting: bool = False) -> tuple[np.ndarray, dict]:
        """One A* search (the caller holds the lock); returns (cells or empty, counters).
        ``diagonal`` / ``corner_cutting``: see :func:`K.astar_search` (comparisons only)."""
        state = np.zeros(K.STATE_LEN, np.int64)
        if soft_from_start:
            state[K.S_PHASE] = 1
        sid = self._next_sid()
        start, goal = self.flat(s), self.flat(g)
        gcol = np.ascontiguousarray(self.sat[:, g[1]:g[1] + 2].T) if improved else self._no_gcol
        while True:
            status = K.astar_search(self.cls, self.Wp, start, goal, heur, improved, p_weight, self.sat,
                                    gcol, penalty, exclude, fallback, self._g, self._parent, self._stamp, sid,
                                    self.cost_flat, cost_weight, self._heap, self._key_bits,
                                    self._deferred, state, self._pos, diagonal, corner_cutting)
            if status != K.HEAP_FULL:
                break
            self._heap = np.concatenate([self._heap, np.empty_like(self._heap)])
        info = {"expanded": int(state[K.S_EXPANDED]), "generated": int(state[K.S_GENERATED]),
                "fallback": bool(state[K.S_FALLBACK]) or soft_from_start}
        if status != K.FOUND:
            return np.empty((0, 2), np.int32), info
        info["cost"] = float(self._g[goal, 0])
        return K.trace_path(self._parent, goal, self.Wp), info


# cells a flood from the goal visits before it calls the strict rule undecided
POCKET_LIMIT = 1024
# the planning map's cell-unit distance to blocked cells is kept up to this (the polyline checks
# ask for the safety distance, a few cells; a larger one falls back to a full transform)
EDT_CAP_CELLS = 12.0



def obstacle_vertices(blocked: np.ndarray) -> np.ndarray:
    """Corner cells of obstacle regions (V_obs of eq. 15).

    A blocked cell is a vertex when it has a free 4-neighbour along x *and* a free 4-neighbour
    along y, i.e. it is a convex corner of its region. Cells beyond the map count as blocked, so
    a wall along the map border has corners only where it ends. (The rule PlanningMap keeps,
    computed by the same kernel.)
    """
    B = np.ascontiguousarray(blocked, bool).view(np.uint8)
    H, W = B.shape
    vert = np.zeros((H, W), bool)
    K.vertex_rect(B, vert, np.zeros((H, W), np.uint8), np.zeros((H + 2) * (W + 2), np.uint8), W + 2, 0, H, 0, W)
    return vert


@dataclass
class PlanResult:
    cells: np.ndarray                 # (K, 2) int (row, col), start to goal, 8-connected
    path_xy: np.ndarray               # (K, 2) cell centres in metres
    waypoints_xy: np.ndarray          # (M, 2) optimized polyline in metres (== path_xy if no smoothing)
    shortcut: np.ndarray              # (M-1,) bool: segment produced by the connectivity check
    stats: dict = field(default_factory=dict)


def plan(pmap: PlanningMap, start_xy: tuple[float, float], goal_xy: tuple[float, float],
         cfg: PlannerConfig = PlannerConfig(),
         clock: Callable[[], float] | None = None) -> PlanResult:
    """Plan from ``start_xy`` to ``goal_xy`` (map frame, metres).

    Raises :class:`OutOfMap`, :class:`InObstacle` or :class:`NoPath` with a one-line reason.
    """
    t0 = clock() if clock else 0.0
    s = pmap.cell_of(start_xy, "start")
    g = pmap.cell_of(goal_xy, "goal")
    improved = cfg.planner == "improved"
    exclude = improved and cfg.vertex_avoidance
    fallback = exclude and cfg.vertex_fallback != "none"
    penalty = float(cfg.soft_penalty_cells) if cfg.vertex_fallback == "soft" else 0.0
    stats: dict = {"planner": cfg.planner, "vertex_fallback": None}
    with pmap._lock:
        if improved and cfg.obstacle_probability:
            pmap._refresh_sat()
        soft_first = fallback and pmap.strictly_disconnected(s, g)
        if soft_first:
            stats["vertex_precheck"] = "disconnected"
        path, info = pmap.search(s, g, HEURISTICS[cfg.heuristic], improved and cfg.obstacle_probability,
                                 float(cfg.obstacle_weight_p), exclude, fallback, penalty, soft_first,
                                 _cost_weight(pmap, cfg))
    stats["expanded_nodes"] = info["expanded"]
    stats["generated_nodes"] = info["generated"]
    if len(path):
        stats["cost_cells"] = info["cost"]
        if info["fallback"]:
            stats["vertex_fallback"] = cfg.vertex_fallback
    if not len(path):
        extra = " (also with vertex avoidance relaxed)" if fallback else ""
        raise NoPath(f"no collision-free path from ({start_xy[0]:.2f}, {start_xy[1]:.2f}) to "
                     f"({goal_xy[0]:.2f}, {goal_xy[1]:.2f}) m for robot radius "
                     f"{pmap.robot_radius_m:.2f} m{extra}")
    t1 = clock() if clock else 0.0
    path_xy = pmap.grid.cells_to_world(path)
    if cfg.smooth:
        pts, flags, rounds = optimize_polyline(pmap, path.astype(np.float64), cfg)
        stats["optimization_rounds"] = rounds
        waypoints_xy = pmap.grid.cells_to_world(pts)
    else:
        waypoints_xy = path_xy.copy()
        flags = np.zeros(max(len(path) - 1, 0), bool)
    if clock:
        t2 = clock()
        stats["search_time_s"] = t1 - t0
        stats["optimization_time_s"] = t2 - t1
        stats["planning_time_s"] = t2 - t0
    stats["safety_distance_m"] = safety_distance_cells(pmap, cfg) * pmap.grid.resolution
    return PlanResult(path, path_xy, waypoints_xy, flags, stats)


def _cost_weight(pmap: PlanningMap, cfg: PlannerConfig) -> float:
    return float(cfg.cost_weight) if pmap.cost_margin_m > 0 else 0.0


def safety_distance_cells(pmap: PlanningMap, cfg: PlannerConfig) -> float:
    d = 1.0 if cfg.safety_distance_m is None else cfg.safety_distance_m / pmap.grid.resolution
    return max(d, math.sqrt(0.5) + 1e-6)


def optimize_polyline(pmap: PlanningMap, pts: np.ndarray, cfg: PlannerConfig
                      ) -> tuple[np.ndarray, np.ndarray, int]:
    """Multi-round polyline optimization (paper 3.2) of a cell path ((row, col) floats).

    Each round: redundant point removal (eq. 13), a forward connectivity pass (eq. 14), the same
    pass on the reversed path (3.2.3), and redundant point removal again; rounds repeat until a
    round changes nothing (at most ``max_rounds``). Returns (points, shortcut flags, rounds).
    """
    d_safe = safety_distance_cells(pmap, cfg)
    d_touch = math.sqrt(0.5) + 1e-6
    flags = np.zeros(max(len(pts) - 1, 0), np.bool_)
    if len(pts) < 3:
        return pts, flags, 0
    bound = pmap.edt
    if max(d_safe, d_touch) + 2.0 > EDT_CAP_CELLS:     # asks beyond the kept distances: compute them
        bound = edt.distance_field(pmap.blocked.view(bool), 1.0, math.inf, edge=False)
    args = (pmap.blocked, bound)
    cost = (pmap.cost, _cost_weight(pmap, cfg))
    rounds = 0
    for rounds in range(1, cfg.max_rounds + 1):
        n_before = len(pts)
        pts, flags = K.remove_collinear(pts, flags, cfg.collinear_eps, *args, d_safe, d_touch)
        pts, flags, ch1 = K.shortcut_pass(pts, flags, *args, d_safe, cfg.shortcut_patience, *cost)
        rp, rf, ch2 = K.shortcut_pass(pts[::-1].copy(), flags[::-1].copy(), *args, d_safe,
                                      cfg.shortcut_patience, *cost)
        pts, flags = rp[::-1].copy(), rf[::-1].copy()
        pts, flags = K.remove_collinear(pts, flags, cfg.collinear_eps, *args, d_safe, d_touch)
        if not (ch1 or ch2) and len(pts) == n_before:
            break
    return pts, flags, rounds


__all__ = ["PlannerConfig", "PlanningMap", "PlanResult", "plan", "optimize_polyline",
           "obstacle_vertices", "PlanningError"]
