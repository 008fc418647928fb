"""Compiled loops of the local controller's path handling (numba, cached on disk).

Each kernel computes exactly what the numpy code it replaced did (the same operations in the
same order; the tests compare them on random inputs), without the temporaries: the service's
control step calls them every period, where numpy's per-call overhead on arrays of tens to
hundreds of elements was most of their cost.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def np_arange(start, stop, step):
    """``np.arange(start, stop, step)`` for floats, value for value as numpy makes it: the
    length ceil((stop - start) / step), then start and start + step, and from there on
    start + i * delta with delta the difference of those two (numba's own arange steps by
    ``step`` itself, which differs in the last bits)."""
    n = int(math.ceil((stop - start) / step))
    if n <= 0:
        return np.empty(0)
    out = np.empty(n)
    out[0] = start
    if n > 1:
        out[1] = start + step
        delta = out[1] - out[0]
        for i in range(2, n):
            out[i] = start + i * delta
    return out


@njit(cache=True, nogil=True)
def visible_carrot(cum, path, length, progress, lookahead, x0, y0, df, ox, oy, res, need):
    """See :func:`rovernav.control.local.visible_carrot`. Returns (found, x, y): the farthest
    candidate (0.25 m apart, from ``progress + lookahead`` back to ``progress``) whose line from
    (x0, y0) keeps ``df`` above the need everywhere, sampled at most half a cell apart."""
    H, W = df.shape
    s = np_arange(progress + lookahead, progress, -0.25)
    ns = s.shape[0]
    if ns == 0:
        return False, 0.0, 0.0
    for i in range(ns):
        if s[i] > length:
            s[i] = length
    cx = np.interp(s, cum, path[:, 0])
    cy = np.interp(s, cum, path[:, 1])
    half = 0.5 * res
    along = np_arange(progress, s[0] + 1e-9, half)
    na = along.shape[0]
    ax = np.interp(along, cum, path[:, 0])
    ay = np.interp(along, cum, path[:, 1])
    run_min = np.empty(na, df.dtype)
    m = df[0, 0]
    for i in range(na):
        c = int(math.floor((ax[i] - ox) / res))
        r = int(math.floor((ay[i] - oy) / res))
        c = min(max(c, 0), W - 1)
        r = min(max(r, 0), H - 1)
        d = df[r, c]
        if i == 0 or d < m:
            m = d
        run_min[i] = m
    far = 0.0
    for i in range(ns):
        d = math.hypot(cx[i] - x0, cy[i] - y0)
        if d > far:
            far = d
    n = max(int(math.ceil(far / half)), 1)
    step = 1.0 / n
    # the need in the distance field's own precision (float32), as numpy computed it
    half32 = df.dtype.type(half)
    need32 = df.dtype.type(need)
    zero = df.dtype.type(0.0)
    for i in range(ns):
        k = np.searchsorted(along, s[i], side="right") - 1
        k = min(max(k, 0), na - 1)
        v = df.dtype.type(run_min[k] - half32)
        if v < zero:
            v = zero
        need_i = need32 if need32 < v else v
        dx = cx[i] - x0
        dy = cy[i] - y0
        ok = True
        for j in range(n + 1):
            f = j * step if j < n else 1.0
            c = int(math.floor((x0 + f * dx - ox) / res))
            r = int(math.floor((y0 + f * dy - oy) / res))
            if r < 0 or r >= H or c < 0 or c >= W or not df[r, c] > need_i:
                ok = False
                break
        if ok:
            return True, cx[i], cy[i]
    return False, 0.0, 0.0


@njit(cache=True, nogil=True)
def closest_on_courses(pts, P, D):
    """For each track k (at P[k], moving D[k] over the look-ahead), the path sample its course
    comes closest to: (the distance, the sample's index, the course point there), as
    :func:`rovernav.control.local.nudge` computed them with (K, n) arrays."""
    K = P.shape[0]
    n = pts.shape[0]
    dmin = np.empty(K)
    imin = np.empty(K, np.int64)
    qx = np.empty(K)
    qy = np.empty(K)
    for k in range(K):
        px, py, dx, dy = P[k, 0], P[k, 1], D[k, 0], D[k, 1]
        L2 = dx * dx + dy * dy
        den = max(L2, 1e-9)
        best = math.inf
        bi = 0
        bx = px
        by = py
        for i in range(n):
            f = 0.0
            if L2 > 1e-9:
                f = ((pts[i, 0] - px) * dx + (pts[i, 1] - py) * dy) / den
                f = min(max(f, 0.0), 1.0)
            x = px + f * dx
            y = py + f * dy
            d = math.hypot(pts[i, 0] - x, pts[i, 1] - y)
            if d < best:
                best = d
                bi = i
                bx = x
                by = y
        dmin[k] = best
        imin[k] = bi
        qx[k] = bx
        qy[k] = by
    return dmin, imin, qx, qy


@njit(cache=True, nogil=True)
def resample(poly, step):
    """See :func:`rovernav.control.local._resample` (``poly`` (N, 2), N >= 2)."""
    N = poly.shape[0]
    ns = N - 1
    cnt = np.empty(ns, np.int64)
    total = 0
    for k in range(ns):
        L = math.hypot(poly[k + 1, 0] - poly[k, 0], poly[k + 1, 1] - poly[k, 1])
        c = int(math.ceil(L / step))
        cnt[k] = c if c > 1 else 1
        total += cnt[k]
    out = np.empty((total + 1, 2))
    out[0, 0] = poly[0, 0]
    out[0, 1] = poly[0, 1]
    o = 1
    for k in range(ns):
        sx = poly[k + 1, 0] - poly[k, 0]
        sy = poly[k + 1, 1] - poly[k, 1]
        for j in range(1, cnt[k] + 1):
            f = j / cnt[k]
            out[o, 0] = poly[k, 0] + f * sx
            out[o, 1] = poly[k, 1] + f * sy
            o += 1
    return out


@njit(cache=True, nogil=True)
def segments_and_normals(pts):
    """Per point of a polyline, its outgoing segment (the last point repeats the last one) and
    the segment's left unit normal."""
    n = pts.shape[0]
    seg = np.zeros((n, 2))
    nrm = np.zeros((n, 2))
    if n < 2:
        return seg, nrm
    for i in range(n - 1):
        seg[i, 0] = pts[i + 1, 0] - pts[i, 0]
        seg[i, 1] = pts[i + 1, 1] - pts[i, 1]
    seg[n - 1, 0] = seg[n - 2, 0]
    seg[n - 1, 1] = seg[n - 2, 1]
    for i in range(n):
        L = max(math.hypot(seg[i, 0], seg[i, 1]), 1e-9)
        nrm[i, 0] = -seg[i, 1] / L
        nrm[i, 1] = seg[i, 0] / L
    return seg, nrm


@njit(cache=True, nogil=True)
def project(path, cum, seg_len, lo, hi, x, y):
    """The closest point to (x, y) on segments lo .. hi - 1 of a polyline: (its arc length, its
    distance), as :meth:`rovernav.control.follow.PathFollower.update` computed them (the first
    segment of equal distance wins)."""
    best = math.inf
    s = 0.0
    for i in range(lo, hi):
        ax, ay = path[i, 0], path[i, 1]
        dx = path[i + 1, 0] - ax
        dy = path[i + 1, 1] - ay
        L2 = max(dx * dx + dy * dy, 1e-18)
        f = ((x - ax) * dx + (y - ay) * dy) / L2
        f = min(max(f, 0.0), 1.0)
        d = math.hypot(ax + f * dx - x, ay + f * dy - y)
        if d < best:
            best = d
            s = cum[i] + f * seg_len[i]
    return s, best


@njit(cache=True, nogil=True)
def course_sides(pts, seg, nrm, P, V, D, imin, qx, qy, conflict, rx, ry, has_rover, look_s):
    """Per track in ``conflict``, as :func:`rovernav.control.local.nudge` judged it: whether it
    moves along the path (at 0.1 m/s or more, within 45 degrees of it), its course's lateral
    offset at its closest approach, the side the rover would take (+1 left), and the rover's
    lateral offset from the track (+ left of it)."""
    K = P.shape[0]
    n = pts.shape[0]
    along = np.zeros(K, np.bool_)
    lateral = np.zeros(K)
    side = np.zeros(K)
    rel = np.zeros(K)
    rov_lat = 0.0
    if has_rover:
        rov_lat = (rx - pts[0, 0]) * nrm[0, 0] + (ry - pts[0, 1]) * nrm[0, 1]
    for k in range(K):
        if not conflict[k]:
            continue
        i = imin[k]
        sp = math.sqrt(D[k, 0] * D[k, 0] + D[k, 1] * D[k, 1]) / look_s
        m = max(math.hypot(seg[i, 0], seg[i, 1]), 1e-9)
        t0 = seg[i, 0] / m
        t1 = seg[i, 1] / m
        if sp < 0.1 or abs(V[k, 0] * t0 + V[k, 1] * t1) < 0.7 * sp:
            continue
        along[k] = True
        lateral[k] = (qx[k] - pts[i, 0]) * nrm[i, 0] + (qy[k] - pts[i, 1]) * nrm[i, 1]
        best = math.inf
        j = 0
        for q in range(n):
            d = math.hypot(pts[q, 0] - P[k, 0], pts[q, 1] - P[k, 1])
            if d < best:
                best = d
                j = q
        obs_lat = (P[k, 0] - pts[j, 0]) * nrm[j, 0] + (P[k, 1] - pts[j, 1]) * nrm[j, 1]
        rel[k] = rov_lat - obs_lat
        side[k] = 1.0 if rel[k] > 0.3 else -1.0
    return along, lateral, side, rel


@njit(cache=True, nogil=True)
def shifted_clear(pts, nrm, shift, df, ox, oy, res, need):
    """Whether the path shifted sideways by ``shift[i]`` at sample i stays on the map with the
    distance field above ``need`` (compared in the field's precision, as numpy did) at every
    sample."""
    H, W = df.shape
    need32 = df.dtype.type(need)
    for i in range(pts.shape[0]):
        c = int(math.floor((pts[i, 0] + shift[i] * nrm[i, 0] - ox) / res))
        r = int(math.floor((pts[i, 1] + shift[i] * nrm[i, 1] - oy) / res))
        if r < 0 or r >= H or c < 0 or c >= W or not df[r, c] > need32:
            return False
    return True


@njit(cache=True, nogil=True)
def path_min_field(path, df, ox, oy, res):
    """See :func:`rovernav.control.dwa._path_clearance`: the least ``df`` along a polyline
    sampled every half cell (+inf for a path of no length)."""
    n = path.shape[0]
    cum = np.empty(n)
    cum[0] = 0.0
    for i in range(1, n):
        cum[i] = cum[i - 1] + math.hypot(path[i, 0] - path[i - 1, 0], path[i, 1] - path[i - 1, 1])
    if not cum[n - 1] > 0:
        return math.inf
    s = np_arange(0.0, cum[n - 1] + 1e-9, 0.5 * res)
    x = np.interp(s, cum, path[:, 0])
    y = np.interp(s, cum, path[:, 1])
    H, W = df.shape
    best = math.inf
    for i in range(s.shape[0]):
        c = min(max(int(math.floor((x[i] - ox) / res)), 0), W - 1)
        r = min(max(int(math.floor((y[i] - oy) / res)), 0), H - 1)
        d = df[r, c]
        if d < best:
            best = d
    return best
