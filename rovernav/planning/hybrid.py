"""Hybrid A* for car-steering rovers (pure): a drivable path from a pose to a goal position.

A car cannot follow a polyline whose corners are sharper than its turning circle, nor start
along a path that points away from its heading. This search (Dolgov et al., "Practical search
techniques in path planning for autonomous driving", 2008; Nav2's Smac Hybrid-A* does the same)
expands continuous poses (x, y, yaw) with motion primitives the car can drive:

- arcs of length ``step_m`` at curvatures 0, +-1/(2R), +-1/R (R = ``turn_radius``), forward,
  and reverse where the vehicle may reverse (``reverse``);
- a node is closed per (cell of ``cell_m``, heading bin of 2 pi / ``heading_bins``), so the
  search is over a finite lattice while the poses stay exact;
- costs: metres driven (reverse times ``reverse_cost``), ``cusp_cost_m`` per change of
  direction, a small cost for steering, and a clearance cost that rises from 0 at
  ``clearance + prefer_m`` to ``clearance_weight`` per metre at ``clearance``: the path keeps
  off walls where there is room, and still takes a passage the footprint fits;
- heuristic: the obstacle-aware 2D distance to the goal (one Dijkstra pass over the grid at
  ``cell_m`` from the goal, on cells the footprint fits, lenient by a cell so that it never
  closes a passage the primitives can drive);
- analytic expansion: every ``shot_every`` expansions the node tries the shortest forward
  turn-then-straight (a Dubins "CS" path to a point), which ends the search when it is free.

Collision checks are lower bounds: the footprint disc of radius ``clearance`` at every sample
(at most half a cell apart) of every primitive, against the exact squares of the occupied
cells (the distance field less the sample's offset in its cell and half a cell diagonal).
The goal needs no heading (issue 10: goal arrival does not need one).

The result is a :class:`DrivePath`: poses with the direction of travel at each, split into
segments at the cusps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rovernav.geometry import wrap_angle


@dataclass(frozen=True)
class HybridConfig:
    turn_radius: float                 # m, planning radius (the car's minimum with a tracking margin)
    clearance: float                   # m, hard: footprint radius + margin
    reverse: bool = True
    step_m: float = 0.3
    cell_m: float = 0.2
    heading_bins: int = 72
    reverse_cost: float = 2.5
    cusp_cost_m: float = 2.0
    steer_cost: float = 0.05           # per metre at full lock
    prefer_m: float = 0.7              # clearance beyond ``clearance`` below which a cost applies
    clearance_weight: float = 2.0      # cost per metre driven at the hard clearance
    goal_tolerance_m: float = 0.2
    # near the start (within ``start_m``) a rover that stopped closer to an obstacle than
    # ``clearance`` may drive away on samples no closer than 2 cm less than where it stands (in
    # the lower bound's terms, which is about a cell loose), and never below ``min_clearance``
    min_clearance: float = 0.0
    start_m: float = 1.0
    heuristic_weight: float = 1.3
    shot_every: int = 4
    max_expansions: int = 60000

    def __post_init__(self) -> None:
        for k in ("turn_radius", "clearance", "step_m", "cell_m", "goal_tolerance_m"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{k} must be > 0, got {v}")
        if self.step_m < self.cell_m * math.sqrt(2) - 1e-9:
            raise ValueError("step_m must leave the cell: at least cell_m * sqrt(2)")


@dataclass
class DrivePath:
    """Poses along a drivable path. ``direction[i]`` (+1 forward, -1 reverse) is the direction
    of travel from pose i - 1 to pose i (the first pose takes the first segment's)."""
    xy: np.ndarray            # (N, 2)
    yaw: np.ndarray           # (N,)
    direction: np.ndarray     # (N,) int8
    expansions: int = 0
    shot: bool = False
    clearance_m: float = 0.0  # the footprint's clearance it was planned with (centre to obstacle)

    @property
    def length_m(self) -> float:
        d = np.diff(self.xy, axis=0)
        return float(np.hypot(d[:, 0], d[:, 1]).sum())

    @property
    def cusps(self) -> int:
        return int((np.diff(self.direction) != 0).sum())

    def segments(self) -> list[tuple[np.ndarray, int]]:
        """(points, direction) per piece between cusps; a cusp pose ends one piece and starts
        the next."""
        cusp = np.flatnonzero(self.direction[1:] != self.direction[:-1])      # pose indices
        bounds = [0] + cusp.tolist() + [len(self.xy) - 1]
        return [(self.xy[a:b + 1], int(self.direction[min(a + 1, len(self.xy) - 1)]))
                for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


class _Field:
    """Footprint checks and clearance costs on a distance field (metres, centre to centre)."""

    def __init__(self, df: np.ndarray, origin, resolution: float) -> None:
        self.df = df
        self.ox, self.oy = float(origin[0]), float(origin[1])
        self.res = float(resolution)
        self.h, self.w = df.shape

    def clearance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Lower bound of the distance from each point to the occupied squares (-inf off the map)."""
        c = np.floor((x - self.ox) / self.res).astype(np.int64)
        r = np.floor((y - self.oy) / self.res).astype(np.int64)
        ok = (r >= 0) & (r < self.h) & (c >= 0) & (c < self.w)
        out = np.full(x.shape, -np.inf)
        cx = self.ox + (c[ok] + 0.5) * self.res
        cy = self.oy + (r[ok] + 0.5) * self.res
        off = np.hypot(x[ok] - cx, y[ok] - cy)
        # the nearest occupied square is at least df - its half diagonal from this cell's centre
        out[ok] = self.df[r[ok], c[ok]] - off - 0.5 * self.res * math.sqrt(2)
        # the map's border counts as an obstacle
        border = np.minimum.reduce([x - self.ox, self.ox + self.w * self.res - x,
                                    y - self.oy, self.oy + self.h * self.res - y])
        return np.minimum(out, border)


def _primitives(cfg: HybridConfig, res: float):
    """Body-frame samples and end poses of every primitive: lists of (samples (m, 2), dx, dy,
    dyaw, direction, |curvature| R)."""
    R = cfg.turn_radius
    curv = (0.0, 0.5 / R, -0.5 / R, 1.0 / R, -1.0 / R)
    dirs = (1, -1) if cfg.reverse else (1,)
    m = max(int(math.ceil(cfg.step_m / (0.5 * res))), 2)
    s = np.linspace(cfg.step_m / m, cfg.step_m, m)
    prims = []
    for d in dirs:
        for k in curv:
            ss = d * s
            if k == 0.0:
                px, py, th = ss, np.zeros_like(ss), np.zeros_like(ss)
            else:
                th = ss * k
                px = np.sin(th) / k
                py = (1.0 - np.cos(th)) / k
            prims.append((np.stack([px, py], 1), float(px[-1]), float(py[-1]), float(th[-1]), d, abs(k) * R))
    return prims


def _heuristic(field: _Field, goal, cfg: HybridConfig):
    """Dijkstra distance (m) from the goal over a grid of ``cell_m``, 8-connected, on the cells
    whose centre has room for the footprint, lenient by a cell. Returns (dist, x0, y0, shape)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra
    cm = cfg.cell_m
    W = int(math.ceil(field.w * field.res / cm))
    H = int(math.ceil(field.h * field.res / cm))
    cx = field.ox + (np.arange(W) + 0.5) * cm
    cy = field.oy + (np.arange(H) + 0.5) * cm
    X, Y = np.meshgrid(cx, cy)
    free = field.clearance(X.ravel(), Y.ravel()).reshape(H, W) > cfg.clearance - cm
    gi, gj = int((goal[1] - field.oy) // cm), int((goal[0] - field.ox) // cm)
    gi, gj = min(max(gi, 0), H - 1), min(max(gj, 0), W - 1)
    free[gi, gj] = True
    idx = np.arange(H * W).reshape(H, W)
    rows, cols, wts = [], [], []
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = free[max(0, -di):H - max(0, di), max(0, -dj):W - max(0, dj)]
        b = free[max(0, di):H - max(0, -di) if di <= 0 else H, max(0, dj):W - max(0, -dj) if dj <= 0 else W]
        ia = idx[max(0, -di):H - max(0, di), max(0, -dj):W - max(0, dj)]
        ib = idx[max(0, di):H - max(0, -di) if di <= 0 else H, max(0, dj):W - max(0, -dj) if dj <= 0 else W]
        both = a & b
        rows.append(ia[both]); cols.append(ib[both])
        wts.append(np.full(int(both.sum()), cm * math.hypot(di, dj)))
    r = np.concatenate(rows); c = np.concatenate(cols); w = np.concatenate(wts)
    g = coo_matrix((np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))), shape=(H * W, H * W))
    dist = dijkstra(g.tocsr(), indices=int(idx[gi, gj]), directed=False).reshape(H, W)
    return dist, field.ox, field.oy, (H, W)


def with_discs(distance_field: np.ndarray, origin, resolution: float, discs: np.ndarray) -> np.ndarray:
    """``distance_field`` (metres, cell centre to the nearest occupied cell centre) with the
    discs (x, y, radius) as obstacles too, on a copy. A disc's value is its centre distance minus
    its radius plus a cell's half diagonal, so that :class:`_Field`'s lower bound (which takes
    the half diagonal off) stays a lower bound for the disc as well."""
    discs = np.asarray(discs, float).reshape(-1, 3)
    if not len(discs):
        return distance_field
    df = np.array(distance_field, copy=True)
    h, w = df.shape
    res = float(resolution)
    half = 0.5 * res * math.sqrt(2)
    reach = float(df.max(initial=0.0))     # beyond the field's own cap nothing reads a value
    for x, y, r in discs:
        c0 = max(int(math.floor((x - r - reach - origin[0]) / res)), 0)
        c1 = min(int(math.ceil((x + r + reach - origin[0]) / res)) + 1, w)
        r0 = max(int(math.floor((y - r - reach - origin[1]) / res)), 0)
        r1 = min(int(math.ceil((y + r + reach - origin[1]) / res)) + 1, h)
        if c0 >= c1 or r0 >= r1:
            continue
        cx = origin[0] + (np.arange(c0, c1) + 0.5) * res
        cy = origin[1] + (np.arange(r0, r1) + 0.5) * res
        d = np.hypot(cx[None, :] - x, cy[:, None] - y) - r + half
        np.minimum(df[r0:r1, c0:c1], np.maximum(d, 0.0).astype(df.dtype), out=df[r0:r1, c0:c1])
    return df


def hybrid_astar(distance_field: np.ndarray, origin, resolution: float, start, goal,
                 cfg: HybridConfig) -> DrivePath | None:
    """A drivable path from ``start`` (x, y, yaw) to within ``goal_tolerance_m`` of ``goal``
    (x, y), or None when the goal has no room for the footprint or the search finds no path
    within ``max_expansions``."""
    from rovernav.planning import _hybrid_kernel as _k
    field = _Field(distance_field, origin, resolution)
    sx, sy, syaw = float(start[0]), float(start[1]), float(start[2])
    gx, gy = float(goal[0]), float(goal[1])
    if field.clearance(np.array([gx]), np.array([gy]))[0] < cfg.clearance:
        return None
    dist, hx0, hy0, _ = _heuristic(field, (gx, gy), cfg)
    here = float(field.clearance(np.array([sx]), np.array([sy]))[0])
    need_start = max(min(cfg.clearance, here - 0.02), cfg.min_clearance)
    prims = _primitives(cfg, resolution)
    body = np.ascontiguousarray(np.stack([p[0] for p in prims]))            # (P, m, 2)
    pend = np.array([(p[1], p[2], p[3]) for p in prims])
    pdir = np.array([p[4] for p in prims], np.int64)
    pcost = np.array([cfg.step_m * (cfg.reverse_cost if p[4] < 0 else 1.0) + cfg.steer_cost * p[5] * cfg.step_m
                      for p in prims])
    found, shot, exp, nx, ny, nyaw, par, prim = _k.search(
        np.ascontiguousarray(distance_field, np.float64), field.ox, field.oy, field.res, dist, hx0, hy0,
        cfg.cell_m, body, pend, pdir, pcost, sx, sy, syaw, gx, gy, cfg.clearance, cfg.prefer_m,
        cfg.clearance_weight, cfg.step_m, cfg.cusp_cost_m, cfg.heuristic_weight, cfg.heading_bins,
        cfg.turn_radius, cfg.goal_tolerance_m, cfg.shot_every, 2.0 * cfg.turn_radius + 1.0, cfg.max_expansions,
        need_start, cfg.start_m)
    if found < 0:
        return None
    chain = []
    i = int(found)
    while i >= 0:
        chain.append(i)
        i = int(par[i])
    chain.reverse()
    m = body.shape[1]
    xs, ys, yaws, dirs = [sx], [sy], [syaw], [0]
    for a, b in zip(chain[:-1], chain[1:]):
        x, y, yaw = nx[a], ny[a], nyaw[a]
        p = int(prim[b])
        c, s = math.cos(yaw), math.sin(yaw)
        pts = body[p]
        th = np.linspace(0, 1, m + 1)[1:] * pend[p, 2]
        xs.extend((x + pts[:, 0] * c - pts[:, 1] * s).tolist())
        ys.extend((y + pts[:, 0] * s + pts[:, 1] * c).tolist())
        yaws.extend(wrap_angle(yaw + th).tolist())
        dirs.extend([int(pdir[p])] * m)
    if shot:
        k = chain[-1]
        sx_, sy_, syaw_ = _k.shot_points(float(nx[k]), float(ny[k]), float(nyaw[k]), gx, gy, cfg.turn_radius,
                                         0.5 * resolution)
        xs.extend(sx_.tolist()); ys.extend(sy_.tolist()); yaws.extend(syaw_.tolist())
        dirs.extend([1] * len(sx_))
    dirs_a = np.array(dirs, np.int8)
    dirs_a[0] = dirs_a[1] if len(dirs_a) > 1 else 1
    return DrivePath(np.column_stack([xs, ys]), np.array(yaws), dirs_a, int(exp), bool(shot), cfg.clearance)
