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
