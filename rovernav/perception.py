"""Perception from range sensors: 2D scans (a lidar, or a depth camera reduced to a scan) and
the autopilot's proximity sectors, turned into tracker detections and map updates. Nothing
comes labelled: whether a return is a wall, a parked cart or a walking person is decided here
and by the tracker.

Pure (no I/O, no clocks): :class:`ScanPerception` is owned by the navigation core, which feeds
it the rover's pose at the scan's stamp. One scan, in the order the code names the steps:

1. **to_map**: every beam into the map frame, from the sensor's pose (the rover's pose
   interpolated at the scan's stamp, plus the mounting offset).
2. **explained**: returns within ``explained_m`` (at least 3 sigma of range noise) of an
   obstacle of the loaded (static) map or of its edge (the edge is an obstacle), or beyond it, are the map's own: dropped. So are
   returns in a cell the sensors already mark (they refresh its evidence).
3. **cluster**: the rest, in beam order, split where two neighbouring returns lie farther apart
   than ``cluster_gap_m + range x increment x gap_per_rad`` or a beam between them had no such
   return. A cluster gives a centre (pushed from the returns' mean away from the sensor: a
   lidar sees only the near side of a body), a radius and a covariance. **Motion test**: a
   cluster whose returns (``standing_fraction`` of them) the scans ``static_dt_s`` and
   2 x ``static_dt_s`` older also saw (a return within ``static_tol_m``), and that no moving
   track covers, stands: a wall is seen at the same place again, a group walking on is not.
4. **detections** to the tracker (by the core): every cluster that does not stand and is no
   wider than ``object_max_m``. The tracker's velocity estimate says what moves (a track
   faster than ``moving_speed`` vetoes the motion test for the clusters on it: a pedestrian
   walking where another walked 0.4 s before), and its displacement over seconds what stands
   (:meth:`rovernav.tracking.Tracker.standing_discs`).

After the tracker (:meth:`ScanPerception.update_map`):

- **raytrace clearing**: every beam takes evidence off the cells it passed through before its
  return (up to ``range_max`` for a beam without one), once per cell and scan, before this
  scan's hits are added. The loaded map's own cells are never touched;
- **marking**: the still returns of standing clusters (walls, parked carts, a person who
  stopped) add hit evidence to their cells. A cell is an obstacle of the map while its
  evidence is at least ``occupied_at``;
- a track that has stood within ``still_radius_m`` for ``still_s`` is in the map as its disc
  for as long as it stands and is tracked: it leaves the map when the tracker sees it move,
  or drops it. A mark that belongs to a track cannot outlive it (a first version marked the
  cells of standing tracks as evidence: in a crowd, identity switches left trails of marks
  that stood for 30 s where nobody was);
- **memory**: evidence not hit again within ``memory_s`` is forgotten. Nothing can clear a
  cell it cannot see: a group that stood at the edge of the range and walked off after the
  rover turned away left marks for 30 s in a first version.

The evidence lives on the loaded map's cells; :class:`rovernav.navmap.NavMap` takes the marked
set (``sensed_cells``, flat indices) and updates its planning and collision layers where it
changed. The per-scan work is O(returns + cells with evidence), not O(cells of the map).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from rovernav.maps import OccupancyGrid
from rovernav.tracking import Detection

E_MAX = 6          # evidence cap: a marked cell needs E_MAX - occupied_at + 1 clear passes to go


@dataclass(frozen=True)
class Scan:
    """One scan, sensor frame (``base_link`` through the mounting offset) or ``map``.

    ``ranges``: metres; +inf = no return within ``range_max`` (the beam clears all of it); nan
    (or anything below ``range_min``) = no information (neither marks nor clears)."""
    stamp: float
    angles: np.ndarray
    ranges: np.ndarray
    range_min: float
    range_max: float
    frame: str = "base_link"
    source: str = "scan"            # scan | obstacle_distance | distance_sensor


@dataclass(frozen=True)
class PerceptionConfig:
    mount: tuple[float, float, float] = (0.0, 0.0, 0.0)   # sensor x, y (m, forward/left), yaw (rad) on the rover
    explained_m: float = 0.15        # a return this close to a loaded-map obstacle is the map's (at least 3 sigma of noise)
    cluster_gap_m: float = 0.2
    gap_per_rad: float = 3.0         # breakpoint growth with range x beam increment
    min_points: int = 2              # smaller clusters are noise (a single return of a wall edge)
    object_max_m: float = 1.6        # wider clusters are structure, not tracked objects
    min_radius_m: float = 0.1
    point_std_m: float = 0.05        # range noise of one return
    still_s: float = 2.0             # a track standing this long marks the map
    moving_speed: float = 0.3        # a track faster than this is a mover (its clusters never stand)
    occupied_at: int = 3             # evidence from which a cell is an obstacle
    hit_evidence: int = 2            # a structure cell hit in one scan
    clear_stop_m: float = 0.1        # a beam clears only up to this short of its return
    static_dt_s: float = 0.4         # structure returns are compared with a scan this much older
    static_tol_m: float = 0.12
    standing_fraction: float = 0.7   # a cluster with this share of still returns stands
    memory_s: float = 1.5            # evidence not hit again for this long is forgotten

    def __post_init__(self) -> None:
        for k in ("explained_m", "cluster_gap_m", "object_max_m", "min_radius_m", "point_std_m"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{k} must be > 0, got {v}")
        if not 1 <= self.occupied_at <= E_MAX or not 1 <= self.hit_evidence <= E_MAX:
            raise ValueError(f"occupied_at and hit_evidence must be in [1, {E_MAX}]")


@dataclass
class Cluster:
    centre: tuple[float, float]
    radius: float
    cov: np.ndarray                  # 2x2
    points: np.ndarray               # (n, 2) map frame
    structure: bool                  # wider than object_max_m
    still: np.ndarray | None = None  # per point: an older scan saw it too (None: no older scan)
    standing: bool = False           # most of its returns are still: it goes to the map, not the tracker


@dataclass
class ScanFrame:
    """What one scan gave: map-frame returns and clusters, and the detections for the tracker
    (``det_cluster[i]``: the cluster of detection i)."""
    stamp: float
    origin: tuple[float, float]
    points: np.ndarray               # (N, 2) every valid return
    explained: np.ndarray            # (N,) bool
    clusters: list[Cluster] = field(default_factory=list)
    detections: list[Detection] = field(default_factory=list)
    det_cluster: list[int] = field(default_factory=list)
    beams_end: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))   # clearing rays' ends
    refresh: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))   # returns on sensed cells


# -- step 1 --------------------------------------------------------------------------------------
def to_map(scan: Scan, pose, mount=(0.0, 0.0, 0.0)):
    """Sensor origin (x, y), beam angles in the map frame, and the ranges, for the rover at
    ``pose`` (x, y, yaw) in the map frame."""
    x, y, yaw = pose
    mx, my, myaw = mount
    c, s = math.cos(yaw), math.sin(yaw)
    ox, oy = x + c * mx - s * my, y + s * mx + c * my
    ang = np.asarray(scan.angles, float)
    ang = ang + (yaw + myaw if scan.frame == "base_link" else 0.0)
    return (ox, oy), ang, np.asarray(scan.ranges, float)


# -- step 3 --------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _breaks(px, py, valid, rng, inc, gap, per_rad):
    """Cluster label per beam (-1 where the beam has no unexplained return), splitting at gaps."""
    n = px.shape[0]
    lab = np.full(n, -1, np.int64)
    cur = -1
    prev = -2
    for i in range(n):
        if not valid[i]:
            continue
        if prev == i - 1 and prev >= 0:
            d = math.hypot(px[i] - px[prev], py[i] - py[prev])
            if d > gap + per_rad * min(rng[i], rng[prev]) * inc:
                cur += 1
        else:
            cur += 1
        lab[i] = cur
        prev = i
    return lab


def cluster_returns(origin, px, py, rng, valid, inc: float, cfg: PerceptionConfig, wraps: bool) -> list[Cluster]:
    """Step 3 on the unexplained returns (in beam order). ``wraps``: the beams close a full
    circle, so the last cluster and the first may be one."""
    lab = _breaks(px, py, valid, rng, abs(inc), cfg.cluster_gap_m, cfg.gap_per_rad)
    n_lab = int(lab.max()) + 1 if len(lab) else 0
    if n_lab == 0:
        return []
    if wraps and n_lab > 1 and valid[0] and valid[-1] and lab[0] != lab[-1]:
        d = math.hypot(px[0] - px[-1], py[0] - py[-1])
        if d <= cfg.cluster_gap_m + cfg.gap_per_rad * min(rng[0], rng[-1]) * abs(inc):
            lab[lab == lab[-1]] = lab[0]
    order = np.argsort(lab, kind="stable")
    order = order[lab[order] >= 0]
    cuts = np.concatenate([[0], np.flatnonzero(np.diff(lab[order])) + 1, [len(order)]])
    mx, my, ext = _cluster_stats(px, py, order, cuts)
    out = []
    ox, oy = origin
    for k in range(len(cuts) - 1):
        n = cuts[k + 1] - cuts[k]
        if n < cfg.min_points:
            continue
        idx = order[cuts[k]:cuts[k + 1]]
        # extent: twice the largest distance of a return from the mean (a ring-closing cluster
        # has no "first" and "last" beam)
        r = max(0.5 * ext[k], cfg.min_radius_m)
        structure = ext[k] > cfg.object_max_m
        cx, cy = mx[k], my[k]
        if not structure:
            # the near side only: the centre is behind the returns' mean, about 2r/pi (the mean
            # of a half circle) farther from the sensor
            ux, uy = cx - ox, cy - oy
            L = math.hypot(ux, uy)
            if L > 1e-9:
                cx, cy = cx + (2.0 / math.pi) * r * ux / L, cy + (2.0 / math.pi) * r * uy / L
        var = cfg.point_std_m ** 2 + (0.25 * r) ** 2 / n
        out.append(Cluster((float(cx), float(cy)), float(r), np.eye(2) * var,
                           np.column_stack([px[idx], py[idx]]), bool(structure)))
    return out


@njit(cache=True, nogil=True)
def _cluster_stats(px, py, order, cuts):
    """Per cluster (the returns order[cuts[k]:cuts[k + 1]]): mean x, mean y, and twice the
    largest distance of a return from the mean."""
    K = cuts.shape[0] - 1
    mx = np.zeros(K)
    my = np.zeros(K)
    ext = np.zeros(K)
    for k in range(K):
        a, b = cuts[k], cuts[k + 1]
        sx = 0.0
        sy = 0.0
        for j in range(a, b):
            sx += px[order[j]]
            sy += py[order[j]]
        n = max(b - a, 1)
        mx[k] = sx / n
        my[k] = sy / n
        d = 0.0
        for j in range(a, b):
            d = max(d, (px[order[j]] - mx[k]) ** 2 + (py[order[j]] - my[k]) ** 2)
        ext[k] = 2.0 * math.sqrt(d)
    return mx, my, ext


# -- raytrace clearing and marking ---------------------------------------------------------------
@njit(cache=True, nogil=True)
def _clear_rays(ev, base, seen, stamp, ox, oy, res, sx, sy, ex, ey):
    """Take one unit of evidence off every cell the rays (sx, sy) -> (ex[i], ey[i]) cross
    (Amanatides-Woo traversal), once per cell and scan (``seen`` holds the scan stamp of the
    last visit); the end cell is not crossed. Cells of the loaded map (``base``) are skipped.
    Returns the number of cells whose evidence fell."""
    H, W = ev.shape
    n_changed = 0
    for i in range(ex.shape[0]):
        x0 = (sx - ox) / res
        y0 = (sy - oy) / res
        x1 = (ex[i] - ox) / res
        y1 = (ey[i] - oy) / res
        cx = int(math.floor(x0))
        cy = int(math.floor(y0))
        tx_end = int(math.floor(x1))
        ty_end = int(math.floor(y1))
        dx = x1 - x0
        dy = y1 - y0
        step_x = 1 if dx > 0 else -1
        step_y = 1 if dy > 0 else -1
        tdx = abs(1.0 / dx) if dx != 0 else 1e30
        tdy = abs(1.0 / dy) if dy != 0 else 1e30
        tmx = ((cx + 1 - x0) if dx > 0 else (x0 - cx)) * tdx if dx != 0 else 1e30
        tmy = ((cy + 1 - y0) if dy > 0 else (y0 - cy)) * tdy if dy != 0 else 1e30
        n_steps = abs(tx_end - cx) + abs(ty_end - cy)
        for _ in range(n_steps + 1):
            if cx == tx_end and cy == ty_end:
                break
            if 0 <= cy < H and 0 <= cx < W and not base[cy, cx] and seen[cy, cx] != stamp:
                seen[cy, cx] = stamp
                if ev[cy, cx] > 0:
                    ev[cy, cx] -= 1
                    n_changed += 1
            if tmx < tmy:
                tmx += tdx
                cx += step_x
            else:
                tmy += tdy
                cy += step_y
    return n_changed


class ScanPerception:
    """The scan pipeline and the sensed-obstacle evidence of one map (see the module doc)."""

    def __init__(self, grid: OccupancyGrid, cfg: PerceptionConfig = PerceptionConfig()) -> None:
        self.cfg = cfg
        self.grid = grid                                   # the loaded map (static)
        self.base = np.ascontiguousarray(grid.occupied)
        fine = grid.refined(0.05)
        self._fine_df = fine.distance_field                # to the loaded map's obstacles and its edge
        self._fine_res = fine.resolution
        # a return of a wall lies up to 3 sigma of range noise off its face, half a fine cell
        # from the nearest obstacle cell's centre
        self._explained_m = max(cfg.explained_m, 3.0 * cfg.point_std_m + 0.5 * fine.resolution)
        self.evidence = np.zeros(grid.shape, np.int8)
        self._seen = np.full(grid.shape, -1, np.int64)
        self._scan_no = 0
        self._standing = np.zeros(0, np.int64)              # flat cells of the standing tracks' discs
        self._last_hit = np.zeros(grid.shape)              # stamp of each cell's last hit
        self._active = np.zeros(0, np.int64)               # flat indices of the cells with evidence
        self._history: list[tuple[float, np.ndarray]] = []   # (stamp, unexplained returns) of recent scans
        self.counters = {"scans": 0, "returns": 0, "explained": 0, "clusters": 0, "structure": 0,
                         "cleared": 0, "marked_by_tracks": 0}

    def sensed_cells(self) -> np.ndarray:
        """Flat indices (sorted) of the cells the sensors mark as obstacles now (never a
        loaded-map cell): O(cells with evidence), not O(cells of the map)."""
        act = self._active[self.evidence.ravel()[self._active] >= self.cfg.occupied_at]
        return np.union1d(act, self._standing)

    @property
    def sensed(self) -> np.ndarray:
        """:meth:`sensed_cells` as a whole-map mask."""
        mask = np.zeros(self.grid.shape, bool)
        mask.ravel()[self.sensed_cells()] = True
        return mask

    @property
    def standing_mask(self) -> np.ndarray:
        """The discs of the standing tracks (this scan) as a whole-map mask."""
        mask = np.zeros(self.grid.shape, bool)
        mask.ravel()[self._standing] = True
        return mask

    def process(self, scan: Scan, pose, movers: np.ndarray | None = None) -> ScanFrame:
        """Steps 1-3 for one scan taken at ``pose``; the detections are in the frame.
        ``movers``: discs (x, y, r) of the tracks the tracker sees moving, predicted to the
        stamp: a cluster on one of them is that mover, however still its returns look (a
        pedestrian walking where another walked 0.4 s before)."""
        cfg = self.cfg
        g = self.grid
        origin, ang, rng = to_map(scan, pose, cfg.mount if scan.frame == "base_link" else (0.0, 0.0, 0.0))
        ok = np.isfinite(rng) & (rng >= scan.range_min) & (rng <= scan.range_max)
        r_ok = np.where(ok, rng, 0.0)
        px = origin[0] + r_ok * np.cos(ang)
        py = origin[1] + r_ok * np.sin(ang)
        # step 2: the loaded map explains the returns near its obstacles and those off the map
        fr = self._fine_df.shape
        col = np.floor((px - g.origin[0]) / self._fine_res).astype(np.int64)
        row = np.floor((py - g.origin[1]) / self._fine_res).astype(np.int64)
        inside = (row >= 0) & (row < fr[0]) & (col >= 0) & (col < fr[1])
        d = np.full(len(px), -1.0)
        d[inside & ok] = self._fine_df[row[inside & ok], col[inside & ok]]
        by_map = ok & (~inside | (d <= self._explained_m))
        # ... and a sensed cell explains the returns in it (they refresh its evidence). Not the
        # cells next to it: a first version let them explain returns too, and a mover walking
        # past a sensed cell vanished from the tracker
        cand = ok & ~by_map
        on_sensed = np.zeros(len(px), bool)
        if cand.any() and len(self._active):
            ic = np.flatnonzero(cand)
            r0 = np.floor((py[ic] - g.origin[1]) / g.resolution).astype(np.int64)
            c0 = np.floor((px[ic] - g.origin[0]) / g.resolution).astype(np.int64)
            inb = (r0 >= 0) & (r0 < g.height) & (c0 >= 0) & (c0 < g.width)
            on_sensed[ic[inb]] = self.evidence[r0[inb], c0[inb]] >= cfg.occupied_at
        valid = cand & ~on_sensed
        inc = float(np.median(np.abs(np.diff(ang)))) if len(ang) > 1 else 0.0
        span = abs(inc) * len(ang)
        clusters = cluster_returns(origin, px, py, rng, valid, inc, cfg, wraps=span >= 2 * math.pi - 1.5 * abs(inc))
        frame = ScanFrame(scan.stamp, origin, np.stack([px[ok], py[ok]], 1), by_map[ok] | on_sensed[ok], clusters)
        frame.refresh = np.stack([px[on_sensed], py[on_sensed]], 1)
        # the motion test: a return that a scan static_dt_s older also saw is part of something
        # standing; a cluster made mostly of such returns is standing
        sensed_pts = np.stack([px[cand], py[cand]], 1)
        refs = [self._reference(scan.stamp, k * cfg.static_dt_s) for k in (1, 2)]
        if all(r is not None and len(r) for r in refs) and clusters:
            from scipy.spatial import cKDTree
            trees = [cKDTree(r) for r in refs]
            mv = np.zeros((0, 3)) if movers is None else np.asarray(movers, float).reshape(-1, 3)
            for cl in clusters:
                if len(mv) and (np.hypot(mv[:, 0] - cl.centre[0], mv[:, 1] - cl.centre[1])
                                <= mv[:, 2] + cl.radius).any():
                    continue
                still = np.ones(len(cl.points), bool)
                for tree in trees:
                    dd, _ = tree.query(cl.points, distance_upper_bound=cfg.static_tol_m)
                    still &= np.isfinite(dd)
                cl.still = still
        self._history = [h for h in self._history if h[0] >= scan.stamp - 3.0 * cfg.static_dt_s - 0.5]
        self._history.append((scan.stamp, sensed_pts))
        for k, c in enumerate(clusters):
            c.standing = c.still is not None and c.still.mean() >= cfg.standing_fraction
            if not c.structure and not c.standing:
                frame.detections.append(Detection(c.centre[0], c.centre[1], radius=c.radius,
                                                  cov=((float(c.cov[0, 0]), 0.0), (0.0, float(c.cov[1, 1])))))
                frame.det_cluster.append(k)
        # the clearing rays: to each return (short of it), or to range_max for no return
        clear_to = np.where(ok, np.maximum(rng - cfg.clear_stop_m, 0.0),
                            np.where(np.isposinf(rng), scan.range_max, 0.0))
        frame.beams_end = np.stack([origin[0] + clear_to * np.cos(ang), origin[1] + clear_to * np.sin(ang)], 1)
        c = self.counters
        c["scans"] += 1
        c["returns"] += int(ok.sum())
        c["explained"] += int((by_map | on_sensed).sum())
        c["clusters"] += len(clusters)
        c["structure"] += sum(cl.structure for cl in clusters)
        return frame

    def update_map(self, frame: ScanFrame, standing_discs: np.ndarray) -> bool:
        """After the tracker: raytrace clearing, then the hits (the standing returns of every
        cluster, and the returns on sensed cells), and the discs (x, y, r) of the tracks that
        stand (``standing_discs``). True when the set of sensed cells changed."""
        cfg = self.cfg
        g = self.grid
        before = self.sensed_cells()
        self._scan_no += 1
        ends = frame.beams_end
        keep = np.hypot(ends[:, 0] - frame.origin[0], ends[:, 1] - frame.origin[1]) > 0.0
        if keep.any():
            self.counters["cleared"] += _clear_rays(self.evidence, self.base, self._seen, self._scan_no,
                                                    g.origin[0], g.origin[1], g.resolution,
                                                    frame.origin[0], frame.origin[1],
                                                    np.ascontiguousarray(ends[keep, 0]),
                                                    np.ascontiguousarray(ends[keep, 1]))
        hits = [frame.refresh] + [cl.points[cl.still] for cl in frame.clusters if cl.standing]
        pts = np.vstack(hits) if hits else np.zeros((0, 2))
        if len(pts):
            self._hit(pts, cfg.hit_evidence, frame.stamp)
        # memory: what is not seen again within memory_s is forgotten (out of range, behind
        # something, or gone while nobody looked: no sensor can clear what it cannot see, and
        # a mark that outlives what made it is a ghost)
        if len(self._active):
            ev = self.evidence.ravel()
            old = self._last_hit.ravel()[self._active] < frame.stamp - cfg.memory_s
            ev[self._active[old]] = 0
            self._active = self._active[~old & (ev[self._active] > 0)]
        parts = [_disc_cells(g, x, y, r) for x, y, r in np.asarray(standing_discs, float).reshape(-1, 3)]
        cells = np.unique(np.concatenate(parts)) if parts else np.zeros(0, np.int64)
        self._standing = cells[~self.base.ravel()[cells]]
        return not np.array_equal(self.sensed_cells(), before)

    def _reference(self, stamp: float, age: float):
        """The returns (not the loaded map's) of the newest scan at least ``age`` older."""
        for t, pts in reversed(self._history):
            if t <= stamp - age + 1e-6:
                return pts
        return None

    def _hit(self, pts: np.ndarray, amount: int, stamp: float) -> int:
        g = self.grid
        row, col = g.points_to_cells(pts)
        ok = ~self.base[row, col]
        row, col = row[ok], col[ok]
        if not len(row):
            return 0
        # unique cells: one scan's several returns in a cell are one hit
        flat = np.unique(row * g.width + col)
        row, col = flat // g.width, flat % g.width
        self.evidence[row, col] = np.minimum(self.evidence[row, col].astype(np.int64) + amount, E_MAX).astype(np.int8)
        self._last_hit[row, col] = stamp
        self._active = np.union1d(self._active, flat)
        return len(row)


def _disc_cells(g: OccupancyGrid, x: float, y: float, r: float) -> np.ndarray:
    """Flat indices of the cells a disc overlaps (cells whose square comes within r of its
    centre), only its bounding box visited."""
    res = g.resolution
    c0 = max(int(np.floor((x - r - g.origin[0]) / res)), 0)
    c1 = min(int(np.floor((x + r - g.origin[0]) / res)) + 1, g.width)
    r0 = max(int(np.floor((y - r - g.origin[1]) / res)), 0)
    r1 = min(int(np.floor((y + r - g.origin[1]) / res)) + 1, g.height)
    if c0 >= c1 or r0 >= r1:
        return np.zeros(0, np.int64)
    cx = g.origin[0] + (np.arange(c0, c1) + 0.5) * res
    cy = g.origin[1] + (np.arange(r0, r1) + 0.5) * res
    dx = np.maximum(np.abs(cx[None, :] - x) - res / 2, 0.0)
    dy = np.maximum(np.abs(cy[:, None] - y) - res / 2, 0.0)
    rr, cc = np.nonzero(dx * dx + dy * dy <= r * r)
    return ((rr + r0) * g.width + cc + c0).astype(np.int64)


# -- messages to scans ---------------------------------------------------------------------------
MAX_BEAMS = 8192


def scan_from_message(msg: dict) -> Scan:
    """A ``scan`` message (docs/messages.md, LaserScan-like) as a :class:`Scan`; raises
    ValueError naming the field at fault. ``ranges``: null (or a value above ``range_max``) is
    no return within ``range_max``; a value below ``range_min`` (0 included) is no answer."""
    if not isinstance(msg, dict):
        raise ValueError("not an object")
    try:
        stamp = float(msg["stamp"])
        a0 = float(msg["angle_min"])
        inc = float(msg["angle_increment"])
        rmin = float(msg.get("range_min", 0.0))
        rmax = float(msg["range_max"])
        raw = msg["ranges"]
    except KeyError as e:
        raise ValueError(f"missing field {e.args[0]}") from None
    except (TypeError, ValueError):
        raise ValueError("stamp, angle_min, angle_increment, range_min and range_max must be numbers") from None
    frame = msg.get("frame", "base_link")
    if frame not in ("base_link", "map"):
        raise ValueError(f"frame must be base_link or map, got {frame!r}")
    if not all(map(math.isfinite, (stamp, a0, inc, rmin, rmax))):
        raise ValueError("stamp, angle_min, angle_increment, range_min and range_max must be finite")
    if inc == 0.0 or not 0.0 <= rmin < rmax:
        raise ValueError("need angle_increment != 0 and 0 <= range_min < range_max")
    if not isinstance(raw, list) or not 1 <= len(raw) <= MAX_BEAMS:
        raise ValueError(f"ranges must be a list of 1-{MAX_BEAMS} values")
    if abs(inc) * (len(raw) - 1) > 2 * math.pi + 1e-6:
        raise ValueError("the beams span more than a full turn")
    try:
        r = np.array([np.inf if v is None else float(v) for v in raw], float)
    except (TypeError, ValueError):
        raise ValueError("ranges must hold numbers or null") from None
    r = np.where(np.isposinf(r) | (r > rmax), np.inf, r)
    r = np.where(np.isnan(r) | (r < rmin) | (r <= 0.0), np.nan, r)   # no answer: no information
    ang = a0 + inc * np.arange(len(r))
    return Scan(stamp, ang, r, rmin, rmax, frame, "scan")


def scan_from_obstacle_distance(stamp: float, distances_cm, increment_deg: float, angle_offset_deg: float,
                                min_cm: int, max_cm: int) -> Scan:
    """MAVLink OBSTACLE_DISTANCE (body FRD: sector i at angle_offset + i x increment degrees,
    clockwise from the front) as a scan in base_link (FLU, counter-clockwise). UINT16_MAX is an
    unused sector (no information), max_distance + 1 is "nothing within max_distance"."""
    d = np.asarray(distances_cm, float)
    if increment_deg <= 0 or not 0 <= min_cm < max_cm:
        raise ValueError("need increment > 0 and 0 <= min_distance < max_distance")
    ang = -np.radians(angle_offset_deg + increment_deg * np.arange(len(d)))
    r = d / 100.0
    r = np.where(d >= max_cm + 1, np.inf, r)
    r = np.where((d == 65535) | (d < min_cm), np.nan, r)
    return Scan(stamp, ang, r, min_cm / 100.0, max_cm / 100.0, "base_link", "obstacle_distance")


# MAV_SENSOR_ORIENTATION of the horizontal directions: ROTATION_NONE (0) .. YAW_315 (7)
def scan_from_distance_sensor(stamp: float, distance_cm: int, min_cm: int, max_cm: int, orientation: int,
                              fov_rad: float = 0.0) -> Scan | None:
    """MAVLink DISTANCE_SENSOR as a scan in base_link: the nearest return within the sensor's
    horizontal field of view (ArduPilot's proximity sectors: 45 degrees). The return could be
    anywhere in it, so beams across the field of view all carry it (all clear up to it, all
    mark it). None for an orientation that is not horizontal (up, down: not a 2D obstacle)."""
    if not 0 <= orientation <= 7:
        return None
    if not 0 <= min_cm < max_cm:
        raise ValueError("need 0 <= min_distance < max_distance")
    fov = fov_rad if fov_rad > 0 else math.radians(45.0)
    n = max(int(math.ceil(math.degrees(fov) / 2.0)), 1) | 1        # about 2 degrees apart, odd
    centre = -math.radians(45.0 * orientation)
    ang = centre + np.linspace(-fov / 2, fov / 2, n) if n > 1 else np.array([centre])
    r = distance_cm / 100.0
    r = math.inf if distance_cm >= max_cm else (math.nan if distance_cm < min_cm else r)
    return Scan(stamp, ang, np.full(n, r), min_cm / 100.0, max_cm / 100.0, "base_link", "distance_sensor")
