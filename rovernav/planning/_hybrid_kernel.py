"""Compiled search of :mod:`rovernav.planning.hybrid` (numba, cached on disk).

The algorithm is documented there; this is the same loop with flat arrays: node i is
(nx[i], ny[i], nyaw[i], g[i], parent[i], direction[i], primitive[i]), the open list a binary
heap of (f, node), the closed set and the best cost per lattice cell dictionaries keyed by
((row * W) + col) * bins + heading bin of the heuristic grid.
"""

from __future__ import annotations

import heapq
import math

import numpy as np
from numba import njit, types
from numba.typed import Dict

SQRT2 = math.sqrt(2.0)


@njit(cache=True, nogil=True, inline="always")
def clearance_at(df, ox, oy, res, x, y):
    """Lower bound of the distance from (x, y) to the occupied squares and the map's border."""
    h, w = df.shape
    c = int(math.floor((x - ox) / res))
    r = int(math.floor((y - oy) / res))
    if r < 0 or r >= h or c < 0 or c >= w:
        return -math.inf
    cx = ox + (c + 0.5) * res
    cy = oy + (r + 0.5) * res
    v = df[r, c] - math.hypot(x - cx, y - cy) - 0.5 * res * SQRT2
    b = min(min(x - ox, ox + w * res - x), min(y - oy, oy + h * res - y))
    return min(v, b)


@njit(cache=True, nogil=True)
def wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True, nogil=True)
def shot_points(x, y, yaw, gx, gy, R, step):
    """The forward turn-then-straight path (a Dubins "CS" path to a point) from (x, y, yaw) to
    (gx, gy), sampled at most ``step`` apart: (xs, ys, yaws), empty when the goal lies inside
    the turning circle."""
    c, s = math.cos(yaw), math.sin(yaw)
    bx = (gx - x) * c + (gy - y) * s
    by = -(gx - x) * s + (gy - y) * c
    side = 1.0 if by >= 0 else -1.0
    by = abs(by)
    D = math.hypot(bx, by - R)
    if D < R:
        return np.empty(0), np.empty(0), np.empty(0)
    beta = math.atan2(by - R, bx)
    phi = (beta - math.acos(R / D) + math.pi / 2) % (2 * math.pi)
    L = math.sqrt(max(D * D - R * R, 0.0))
    na = max(int(math.ceil(R * phi / step)), 1)
    nl = max(int(math.ceil(L / step)), 1)
    xs = np.empty(na + nl); ys = np.empty(na + nl); yaws = np.empty(na + nl)
    for i in range(na):
        th = phi * (i + 1) / na
        px, py = R * math.sin(th), side * R * (1 - math.cos(th))
        xs[i] = x + px * c - py * s
        ys[i] = y + px * s + py * c
        yaws[i] = wrap(yaw + side * th)
    ex, ey = R * math.sin(phi), side * R * (1 - math.cos(phi))
    dx, dy = math.cos(phi), side * math.sin(phi)
    for i in range(nl):
        ls = L * (i + 1) / nl
        px, py = ex + ls * dx, ey + ls * dy
        xs[na + i] = x + px * c - py * s
        ys[na + i] = y + px * s + py * c
        yaws[na + i] = wrap(yaw + side * phi)
    return xs, ys, yaws


@njit(cache=True, nogil=True)
def shot_free(df, ox, oy, res, x, y, yaw, gx, gy, R, need):
    """True when the forward turn-then-straight path to (gx, gy) exists and keeps ``need``."""
    xs, ys, _ = shot_points(x, y, yaw, gx, gy, R, 0.5 * res)
    if len(xs) == 0:
        return False
    for i in range(len(xs)):
        if clearance_at(df, ox, oy, res, xs[i], ys[i]) < need:
            return False
    return True


@njit(cache=True, nogil=True)
def search(df, ox, oy, res, hdist, hx0, hy0, cm, body, pend, pdir, pcost,
           sx, sy, syaw, gx, gy, need, prefer, cweight, step, cusp_cost, hweight, bins, R, tol,
           shot_every, shot_near, max_exp, need_start, start_m):
    """Returns (found node or -1, shot used, expansions, nx, ny, nyaw, parent, prim). Nodes
    within ``start_m`` of the start are expanded with the clearance ``need_start`` (a rover that
    stopped closer to a wall than ``need`` must be able to drive away from it)."""
    H, W = hdist.shape
    P, m = body.shape[0], body.shape[1]
    hb = 2.0 * math.pi / bins
    cap = 1024
    nx = np.empty(cap); ny = np.empty(cap); nyaw = np.empty(cap); ng = np.empty(cap)
    par = np.empty(cap, np.int64); ndir = np.empty(cap, np.int64); nprim = np.empty(cap, np.int64)
    nx[0], ny[0], nyaw[0], ng[0], par[0], ndir[0], nprim[0] = sx, sy, syaw, 0.0, -1, 0, -1
    n = 1
    best = Dict.empty(key_type=types.int64, value_type=types.float64)
    closed = Dict.empty(key_type=types.int64, value_type=types.boolean)
    i0 = int(math.floor((sy - hy0) / cm)); j0 = int(math.floor((sx - hx0) / cm))
    if not (0 <= i0 < H and 0 <= j0 < W) or not math.isfinite(hdist[i0, j0]):
        return -1, False, 0, nx[:n], ny[:n], nyaw[:n], par[:n], nprim[:n]
    openq = [(hweight * hdist[i0, j0], 0)]
    exp = 0
    found = -1
    shot = False
    cl = np.empty((P, m))
    while len(openq) > 0 and exp < max_exp:
        f, k = heapq.heappop(openq)
        x, y, yaw, g, d0 = nx[k], ny[k], nyaw[k], ng[k], ndir[k]
        ci = int(math.floor((y - hy0) / cm)); cj = int(math.floor((x - hx0) / cm))
        key = (ci * W + cj) * bins + (int(round(yaw / hb)) % bins)
        if key in closed:
            continue
        closed[key] = True
        exp += 1
        if math.hypot(gx - x, gy - y) <= tol:
            found = k
            break
        if exp % shot_every == 1 or hdist[ci, cj] < shot_near:
            if shot_free(df, ox, oy, res, x, y, yaw, gx, gy, R, need):
                found = k
                shot = True
                break
        c, s = math.cos(yaw), math.sin(yaw)
        need_k = need_start if math.hypot(x - sx, y - sy) < start_m else need
        for p in range(P):
            ok = True
            short = 0.0
            for q in range(m):
                bx, by = body[p, q, 0], body[p, q, 1]
                v = clearance_at(df, ox, oy, res, x + bx * c - by * s, y + bx * s + by * c)
                if v < need_k:
                    ok = False
                    break
                short += min(max((need + prefer - v) / prefer, 0.0), 1.0)
            if not ok:
                continue
            ex = x + pend[p, 0] * c - pend[p, 1] * s
            ey = y + pend[p, 0] * s + pend[p, 1] * c
            eyaw = wrap(yaw + pend[p, 2])
            hi = int(math.floor((ey - hy0) / cm)); hj = int(math.floor((ex - hx0) / cm))
            if not (0 <= hi < H and 0 <= hj < W):
                continue
            hn = hdist[hi, hj]
            if not math.isfinite(hn):
                continue
            gn = g + pcost[p] + short / m * cweight * step
            if d0 != 0 and pdir[p] != d0:
                gn += cusp_cost
            kn = (hi * W + hj) * bins + (int(round(eyaw / hb)) % bins)
            if kn in closed:
                continue
            if kn in best and gn >= best[kn]:
                continue
            best[kn] = gn
            if n == cap:
                cap *= 2
                nx = _grow(nx, cap); ny = _grow(ny, cap); nyaw = _grow(nyaw, cap); ng = _grow(ng, cap)
                par = _grow_i(par, cap); ndir = _grow_i(ndir, cap); nprim = _grow_i(nprim, cap)
            nx[n], ny[n], nyaw[n], ng[n], par[n], ndir[n], nprim[n] = ex, ey, eyaw, gn, k, pdir[p], p
            heapq.heappush(openq, (gn + hweight * hn, n))
            n += 1
    return found, shot, exp, nx[:n], ny[:n], nyaw[:n], par[:n], nprim[:n]


@njit(cache=True, nogil=True)
def _grow(a, cap):
    b = np.empty(cap)
    b[:len(a)] = a
    return b


@njit(cache=True, nogil=True)
def _grow_i(a, cap):
    b = np.empty(cap, np.int64)
    b[:len(a)] = a
    return b
