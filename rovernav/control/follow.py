"""Following a global path: projection, lookahead carrot, progress and blocked-path checks (pure)."""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from dataclasses import dataclass

import numpy as np

from rovernav.control import _local_kernel as _lk
from rovernav.geometry import wrap_angle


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
        p = np.ascontiguousarray(path_xy, float).reshape(-1, 2)     # (the kernels take C-ordered arrays)
        if len(p) == 0 or not np.isfinite(p).all():
            raise ValueError("path must have at least one finite point")
        if len(p) == 1:
            p = np.vstack([p, p])
        self.path = p
        seg = np.diff(p, axis=0)
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self._cum_list = self.cum.tolist()
        self.length = float(self.cum[-1])
        self.lookahead_m = float(lookahead_m)
        self.search_m = float(search_m)
        self.progress_m = 0.0

    @property
    def goal(self) -> tuple[float, float]:
        return float(self.path[-1, 0]), float(self.path[-1, 1])

    def point_at(self, s: float) -> tuple[float, float]:
        s = min(max(s, 0.0), self.length)
        # (bisect on the list: numpy's searchsorted and clip cost more than the search itself)
        i = min(max(bisect_right(self._cum_list, s) - 1, 0), len(self.seg_len) - 1)
        L = self.seg_len[i]
        f = 0.0 if L == 0 else (s - self.cum[i]) / L
        a, b = self.path[i], self.path[i + 1]
        return float(a[0] + f * (b[0] - a[0])), float(a[1] + f * (b[1] - a[1]))

    def update(self, x: float, y: float) -> FollowState:
        n = len(self.seg_len)
        lo = min(max(bisect_right(self._cum_list, self.progress_m) - 1, 0), n - 1)
        hi = min(max(bisect_right(self._cum_list, self.progress_m + self.search_m), lo + 1), n)
        s, dist = _lk.project(self.path, self.cum, self.seg_len, lo, hi, float(x), float(y))
        self.progress_m = max(self.progress_m, float(s))
        carrot = self.point_at(self.progress_m + self.lookahead_m)
        return FollowState(carrot, self.progress_m, self.length - self.progress_m, float(dist))

    def window(self, s0: float, s1: float) -> np.ndarray:
        """The part of the path between arc lengths s0 and s1 (clamped), as a polyline."""
        s0, s1 = max(s0, 0.0), min(s1, self.length)
        inner = self.path[bisect_right(self._cum_list, s0):bisect_left(self._cum_list, s1)]   # s0 < cum < s1
        return np.vstack([self.point_at(s0), inner, self.point_at(max(s1, s0))])

    def samples_ahead(self, spacing_m: float) -> np.ndarray:
        """Points every ``spacing_m`` along the path from the current progress to the end."""
        n = max(int(math.ceil((self.length - self.progress_m) / spacing_m)), 0) + 1
        s = np.minimum(self.progress_m + np.arange(n) * spacing_m, self.length)
        return np.array([self.point_at(v) for v in s]).reshape(-1, 2)


def points_clear(pts: np.ndarray, df: np.ndarray, origin, resolution: float, clearance: float) -> bool:
    """Every point (N, 2) lies inside the map, in a cell whose distance-field value is at least
    ``clearance``."""
    col = np.floor((pts[:, 0] - origin[0]) / resolution).astype(np.int64)
    row = np.floor((pts[:, 1] - origin[1]) / resolution).astype(np.int64)
    H, W = df.shape
    ok = (row >= 0) & (row < H) & (col >= 0) & (col < W)
    return bool(ok.all() and (df[row, col] >= clearance).all())


def line_clear(a, b, df: np.ndarray, origin, resolution: float, clearance: float) -> bool:
    """The straight line from ``a`` to ``b``, sampled every half cell, is :func:`points_clear`."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(int(math.ceil(math.hypot(*(b - a)) / (0.5 * resolution))), 1)
    return points_clear(a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a), df, origin, resolution, clearance)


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
            if line_clear(a, c, df, origin, resolution, clearance):
                del p[i]
                i = max(i - 1, 1)
                continue
        i += 1
    return np.array(p)


def _mod2pi(a: float) -> float:
    return a % (2 * math.pi)


def dubins(p0, yaw0: float, p1, yaw1: float, radius: float, step: float = 0.1) -> np.ndarray | None:
    """Points of the shortest forward path of bounded curvature (a Dubins path: three pieces,
    each a turn of ``radius`` or a straight) from pose (p0, yaw0) to (p1, yaw1), sampled every
    ``step`` metres; None when no word reaches the goal. Every candidate word is integrated and
    kept only if it really ends at (p1, yaw1), so a word whose closed form does not apply is
    never returned."""
    dx, dy = p1[0] - p0[0], p1[1] - p0[1]
    d = math.hypot(dx, dy) / radius
    th = math.atan2(dy, dx)
    a, b = _mod2pi(yaw0 - th), _mod2pi(yaw1 - th)
    sa, sb, ca, cb, cab = math.sin(a), math.sin(b), math.cos(a), math.cos(b), math.cos(a - b)
    words = []
    tmp = 2 + d * d - 2 * cab + 2 * d * (sa - sb)
    if tmp >= 0:
        y = math.atan2(cb - ca, d + sa - sb)
        words.append(("LSL", _mod2pi(-a + y), math.sqrt(tmp), _mod2pi(b - y)))
    tmp = 2 + d * d - 2 * cab + 2 * d * (sb - sa)
    if tmp >= 0:
        y = math.atan2(ca - cb, d - sa + sb)
        words.append(("RSR", _mod2pi(a - y), math.sqrt(tmp), _mod2pi(-b + y)))
    tmp = -2 + d * d + 2 * cab + 2 * d * (sa + sb)
    if tmp >= 0:
        pp = math.sqrt(tmp)
        y = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, pp)
        words.append(("LSR", _mod2pi(-a + y), pp, _mod2pi(-_mod2pi(b) + y)))
    tmp = d * d - 2 + 2 * cab - 2 * d * (sa + sb)
    if tmp >= 0:
        pp = math.sqrt(tmp)
        y = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, pp)
        words.append(("RSL", _mod2pi(a - y), pp, _mod2pi(b - y)))
    tmp = (6 - d * d + 2 * cab + 2 * d * (sa - sb)) / 8
    if abs(tmp) <= 1:
        pp = _mod2pi(2 * math.pi - math.acos(tmp))
        t = _mod2pi(a - math.atan2(ca - cb, d - sa + sb) + pp / 2)
        words.append(("RLR", t, pp, _mod2pi(a - b - t + pp)))
    tmp = (6 - d * d + 2 * cab + 2 * d * (sb - sa)) / 8
    if abs(tmp) <= 1:
        pp = _mod2pi(2 * math.pi - math.acos(tmp))
        t = _mod2pi(-a - math.atan2(ca - cb, d + sa - sb) + pp / 2)
        words.append(("LRL", t, pp, _mod2pi(b - a - t + pp)))
    best = None
    for kind, *lens in sorted(words, key=lambda w: w[1] + w[2] + w[3]):
        pts = [(float(p0[0]), float(p0[1]))]
        x, y, yaw = float(p0[0]), float(p0[1]), float(yaw0)
        for k, L in zip(kind, lens):
            length = L * radius
            n = max(int(math.ceil(length / step)), 1)
            ds = length / n
            for _ in range(n):
                if k == "S":
                    x += ds * math.cos(yaw)
                    y += ds * math.sin(yaw)
                else:
                    sgn = 1.0 if k == "L" else -1.0
                    y2 = yaw + sgn * ds / radius
                    x += sgn * radius * (math.sin(y2) - math.sin(yaw))
                    y -= sgn * radius * (math.cos(y2) - math.cos(yaw))
                    yaw = y2
                pts.append((x, y))
        if math.hypot(x - p1[0], y - p1[1]) < 1e-3 * max(radius, 1.0) and abs(wrap_angle(yaw - yaw1)) < 1e-3:
            best = np.array(pts)
            break
    return best


def round_corners(path: np.ndarray, radius: float, distance_field: np.ndarray | None = None,
                  origin=(0.0, 0.0), resolution: float = 1.0, clearance: float = 0.0,
                  step: float = 0.1) -> tuple[np.ndarray, int]:
    """A polyline a car can drive: each corner replaced by a circular arc of ``radius`` (the
    car's tightest turn) tangent to both segments.

    An arc's tangent points must lie within its segments (half of a segment shared with the
    next corner), so neighbouring arcs never overlap. With a distance field (centre-to-centre
    distances to obstacle cells), every replacement must keep ``clearance`` from obstacles, and
    where a single arc does not fit (a corner hugging an obstacle, several corners close
    together such as a U-turn around the end of a wall) the approach is planned instead: a
    Dubins path of ``radius`` from a point back along the incoming segment to a point on an
    outgoing one up to three corners later, the nearest anchors first. What fits nowhere is
    left sharp, for the local planner and the recoveries. Returns (path, corners left sharp)."""
    p = np.asarray(path, float).reshape(-1, 2)
    if len(p) < 3 or radius <= 0:
        return p, 0
    seg = np.diff(p, axis=0)
    L = np.hypot(seg[:, 0], seg[:, 1])
    p = p[np.concatenate([[True], L > 1e-9])]
    if distance_field is not None:
        p = _cut_tight_corners(p, radius, distance_field, origin, resolution, clearance)
    n = len(p)
    if n < 3:
        return p, 0
    clear = (lambda pts: points_clear(pts, distance_field, origin, resolution, clearance)) \
        if distance_field is not None else (lambda pts: True)
    out = [p[0]]
    cur = p[0]
    sharp = 0
    i = 1
    while i < n - 1:
        u1 = p[i] - cur
        l1 = math.hypot(*u1)
        u2 = p[i + 1] - p[i]
        l2 = math.hypot(*u2)
        if l1 < 1e-9:
            i += 1
            continue
        u1, u2 = u1 / l1, u2 / l2
        cross = u1[0] * u2[1] - u1[1] * u2[0]
        theta = math.atan2(abs(cross), float(u1 @ u2))
        if theta < 1e-3:
            out.append(p[i])
            cur = p[i]
            i += 1
            continue
        avail = min(l1, l2 * (1.0 if i == n - 2 else 0.5))
        t_need = radius * math.tan(theta / 2) if theta < math.pi - 1e-6 else math.inf
        if t_need <= avail:
            side = 1.0 if cross > 0 else -1.0
            t1 = p[i] - u1 * t_need
            c = t1 + np.array([-u1[1], u1[0]]) * side * radius
            a0 = math.atan2(t1[1] - c[1], t1[0] - c[0])
            k = max(int(math.ceil(radius * theta / step)), 2)
            ang = a0 + side * theta * np.linspace(0.0, 1.0, k + 1)
            arc = np.stack([c[0] + radius * np.cos(ang), c[1] + radius * np.sin(ang)], 1)
            if clear(arc):
                out.extend(arc)
                cur = arc[-1]
                i += 1
                continue
        found = None
        if distance_field is not None:
            yaw_in = math.atan2(u1[1], u1[0])
            for j in range(i, min(i + 4, n - 1)):
                v = p[j + 1] - p[j]
                lv = math.hypot(*v)
                yaw_out = math.atan2(v[1], v[0])
                room_out = lv * (1.0 if j + 1 == n - 1 else 0.5)
                anchors = sorted({(ba, fa) for ba in (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0) if ba <= l1
                                  for fa in (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0) if fa <= room_out},
                                 key=lambda q: q[0] + q[1])
                for ba, fa in anchors:
                    a = p[i] - u1 * ba
                    b = p[j] + v / lv * fa
                    dp = dubins(a, yaw_in, b, yaw_out, radius, step)
                    if dp is not None and clear(dp):
                        found = (j, dp)
                        break
                if found:
                    break
        if found:
            j, dp = found
            out.extend(dp)
            cur = dp[-1]
            i = j + 1
            continue
        out.append(p[i])
        cur = p[i]
        sharp += 1
        i += 1
    out.append(p[-1])
    q = np.array(out)
    d = np.hypot(*np.diff(q, axis=0).T)
    return q[np.concatenate([[True], d > 1e-6])], sharp
