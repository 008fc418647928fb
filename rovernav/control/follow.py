"""Following a global path: projection, lookahead carrot, progress and blocked-path checks (pure)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FollowState:
    carrot: tuple[float, float]
    progress_m: float          # arc length of the projection of the rover onto the path
    remaining_m: float         # path length still ahead of the projection
    cross_track_m: float       # distance from the rover to the path


class PathFollower:
    """Projects the rover onto a polyline and picks the carrot ``lookahead_m`` ahead along it.

    Progress is monotone: the projection is searched only from the last progress onward (up to
    ``search_m`` ahead), so a path that doubles back is not short-cut.
    """

    def __init__(self, path_xy: np.ndarray, lookahead_m: float = 1.5, search_m: float = 5.0) -> None:
        p = np.asarray(path_xy, float).reshape(-1, 2)
        if len(p) == 0 or not np.isfinite(p).all():
            raise ValueError("path must have at least one finite point")
        if len(p) == 1:
            p = np.vstack([p, p])
        self.path = p
        seg = np.diff(p, axis=0)
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.length = float(self.cum[-1])
        self.lookahead_m = float(lookahead_m)
        self.search_m = float(search_m)
        self.progress_m = 0.0

    @property
    def goal(self) -> tuple[float, float]:
        return float(self.path[-1, 0]), float(self.path[-1, 1])

    def point_at(self, s: float) -> tuple[float, float]:
        s = min(max(s, 0.0), self.length)
        i = int(np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, len(self.seg_len) - 1))
        L = self.seg_len[i]
        f = 0.0 if L == 0 else (s - self.cum[i]) / L
        a, b = self.path[i], self.path[i + 1]
        return float(a[0] + f * (b[0] - a[0])), float(a[1] + f * (b[1] - a[1]))

    def update(self, x: float, y: float) -> FollowState:
        lo = np.searchsorted(self.cum, self.progress_m, side="right") - 1
        hi = np.searchsorted(self.cum, self.progress_m + self.search_m, side="right")
        lo = int(np.clip(lo, 0, len(self.seg_len) - 1))
        hi = int(np.clip(hi, lo + 1, len(self.seg_len)))
        a = self.path[lo:hi]
        d = self.path[lo + 1:hi + 1] - a
        L2 = np.maximum((d ** 2).sum(axis=1), 1e-18)
        f = np.clip(((x - a[:, 0]) * d[:, 0] + (y - a[:, 1]) * d[:, 1]) / L2, 0.0, 1.0)
        px = a[:, 0] + f * d[:, 0]
        py = a[:, 1] + f * d[:, 1]
        dist = np.hypot(px - x, py - y)
        j = int(np.argmin(dist))
        s = float(self.cum[lo + j] + f[j] * self.seg_len[lo + j])
        self.progress_m = max(self.progress_m, s)
        carrot = self.point_at(self.progress_m + self.lookahead_m)
        return FollowState(carrot, self.progress_m, self.length - self.progress_m, float(dist[j]))

    def window(self, s0: float, s1: float) -> np.ndarray:
        """The part of the path between arc lengths s0 and s1 (clamped), as a polyline."""
        s0, s1 = max(s0, 0.0), min(s1, self.length)
        inner = self.path[(self.cum > s0) & (self.cum < s1)]
        return np.vstack([self.point_at(s0), inner, self.point_at(max(s1, s0))])

    def samples_ahead(self, spacing_m: float) -> np.ndarray:
        """Points every ``spacing_m`` along the path from the current progress to the end."""
        n = max(int(math.ceil((self.length - self.progress_m) / spacing_m)), 0) + 1
        s = np.minimum(self.progress_m + np.arange(n) * spacing_m, self.length)
        return np.array([self.point_at(v) for v in s]).reshape(-1, 2)


def first_blocked(points: np.ndarray, blocked: np.ndarray, origin, resolution: float) -> int:
    """Index of the first point that lies in a blocked (or off-map) cell, or -1."""
    col = np.floor((points[:, 0] - origin[0]) / resolution).astype(np.int64)
    row = np.floor((points[:, 1] - origin[1]) / resolution).astype(np.int64)
    H, W = blocked.shape
    inside = (row >= 0) & (row < H) & (col >= 0) & (col < W)
    bad = ~inside
    bad[inside] = blocked[row[inside], col[inside]].astype(bool)
    idx = np.flatnonzero(bad)
    return int(idx[0]) if len(idx) else -1


def _clear(pts: np.ndarray, df: np.ndarray, origin, resolution: float, clearance: float) -> bool:
    col = np.floor((pts[:, 0] - origin[0]) / resolution).astype(np.int64)
    row = np.floor((pts[:, 1] - origin[1]) / resolution).astype(np.int64)
    H, W = df.shape
    ok = (row >= 0) & (row < H) & (col >= 0) & (col < W)
    return bool(ok.all() and (df[row, col] >= clearance).all())


def _cut_tight_corners(p: np.ndarray, radius: float, df, origin, resolution: float, clearance: float) -> np.ndarray:
    """Drop a vertex whose corner is too tight for an arc of ``radius`` between its neighbouring
    segments (a short zig-zag, a path that starts behind the rover) when the straight line
    between its neighbours is free: a car cannot follow such a corner, and a straight line can."""
    p = [np.asarray(q, float) for q in p]
    i = 1
    while 1 <= i < len(p) - 1:
        a, b, c = p[i - 1], p[i], p[i + 1]
        u1, u2 = b - a, c - b
        l1, l2 = math.hypot(*u1), math.hypot(*u2)
        theta = math.atan2(abs(u1[0] * u2[1] - u1[1] * u2[0]), float(u1 @ u2))
        avail = min(l1 * (1.0 if i == 1 else 0.5), l2 * (1.0 if i == len(p) - 2 else 0.5))
        need = radius * math.tan(theta / 2) if theta < math.pi - 1e-6 else math.inf
        if need > avail:
            n = max(int(math.ceil(math.hypot(*(c - a)) / (0.5 * resolution))), 1)
            line = a + np.linspace(0.0, 1.0, n + 1)[:, None] * (c - a)
            if _clear(line, df, origin, resolution, clearance):
                del p[i]
                i = max(i - 1, 1)
                continue
        i += 1
    return np.array(p)


def round_corners(path: np.ndarray, radius: float, distance_field: np.ndarray | None = None,
                  origin=(0.0, 0.0), resolution: float = 1.0, clearance: float = 0.0,
                  step: float = 0.1) -> tuple[np.ndarray, int]:
    """A polyline a car can drive: each corner replaced by a circular arc of ``radius`` (the
    car's tightest turn) tangent to both segments.

    The arc's tangent points must lie within half of each adjacent segment (the first and last
    segments: all of it), so neighbouring arcs never overlap; where they do not fit, the arc
    shrinks to what fits (a radius below the car's: it then leans on the local planner and the
    recoveries). With a distance field (centre-to-centre distances to obstacle cells), an arc
    whose points come closer than ``clearance`` to an obstacle is not used and the corner is
    kept. Returns (path, number of corners left sharper than ``radius``)."""
    p = np.asarray(path, float).reshape(-1, 2)
    if len(p) < 3 or radius <= 0:
        return p, 0
    seg = np.diff(p, axis=0)
    L = np.hypot(seg[:, 0], seg[:, 1])
    keep = np.concatenate([[True], L > 1e-9])
    p = p[keep]
    if distance_field is not None:
        p = _cut_tight_corners(p, radius, distance_field, origin, resolution, clearance)
    if len(p) < 3:
        return p, 0
    seg = np.diff(p, axis=0)
    L = np.hypot(seg[:, 0], seg[:, 1])
    U = seg / L[:, None]
    out = [p[0]]
    sharp = 0
    n = len(p)
    for i in range(1, n - 1):
        u1, u2 = U[i - 1], U[i]
        cross = u1[0] * u2[1] - u1[1] * u2[0]
        theta = math.atan2(abs(cross), float(u1 @ u2))       # turning angle, 0..pi
        if theta < 1e-3:
            out.append(p[i])
            continue
        avail = min(L[i - 1] * (1.0 if i == 1 else 0.5), L[i] * (1.0 if i == n - 2 else 0.5))
        t_need = radius * math.tan(theta / 2) if theta < math.pi - 1e-6 else math.inf
        t = min(t_need, avail)
        r = t / math.tan(theta / 2) if theta < math.pi - 1e-6 else 0.0
        if r < 1e-3:
            out.append(p[i])
            sharp += 1
            continue
        side = 1.0 if cross > 0 else -1.0
        t1 = p[i] - u1 * t
        nrm = np.array([-u1[1], u1[0]]) * side
        c = t1 + nrm * r
        a0 = math.atan2(t1[1] - c[1], t1[0] - c[0])
        k = max(int(math.ceil(r * theta / step)), 2)
        ang = a0 + side * theta * np.linspace(0.0, 1.0, k + 1)
        arc = np.stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang)], 1)
        if distance_field is not None and not _clear(arc, distance_field, origin, resolution, clearance):
            out.append(p[i])
            sharp += 1
            continue
        if r < radius - 1e-6:
            sharp += 1
        out.extend(arc)
    out.append(p[-1])
    q = np.array(out)
    d = np.hypot(*np.diff(q, axis=0).T)
    return q[np.concatenate([[True], d > 1e-6])], sharp
