"""Compiled hot loops of the global planner (numba, cached on disk).

Everything here works in *cell units*: the centre of cell (row, col) is the point (x=col, y=row),
so one unit is one cell. Conversions to metres happen in :mod:`rovernav.planning.astar`.

The algorithms, in plain Python terms, are documented on each kernel; the kernels only add the
bookkeeping that makes them fast (flat arrays, a lazy-deletion binary heap, stamps instead of
re-initialising per-cell arrays for each search).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

SQRT2 = math.sqrt(2.0)

# 8-connected moves: (d_row, d_col, cost)
_DR = np.array([-1, 1, 0, 0, -1, -1, 1, 1], dtype=np.int64)
_DC = np.array([0, 0, -1, 1, -1, 1, -1, 1], dtype=np.int64)
_COST = np.array([1.0, 1.0, 1.0, 1.0, SQRT2, SQRT2, SQRT2, SQRT2])

EXCLUDE_OFF = 0    # vertex-neighbour cells are ordinary cells
EXCLUDE_HARD = 1   # eq. 15: vertex-neighbour cells are never expanded (except start and goal)
EXCLUDE_SOFT = 2   # fallback: vertex-neighbour cells cost `soft_penalty` extra cells to enter


@njit(cache=True, inline="always")
def _less(f1, h1, n1, f2, h2, n2):
    """Heap order: lower f first, then lower h (closer to the goal), then lower cell index."""
    if f1 != f2:
        return f1 < f2
    if h1 != h2:
        return h1 < h2
    return n1 < n2


@njit(cache=True)
def _grow(a):
    b = np.empty(2 * a.shape[0], a.dtype)
    b[:a.shape[0]] = a
    return b


@njit(cache=True, inline="always")
def _heap_push(hf, hh, hn, size, f, h, n):
    """Sift-up insert; the caller guarantees capacity (size < len(hf))."""
    i = size
    while i > 0:
        parent = (i - 1) >> 1
        if _less(f, h, n, hf[parent], hh[parent], hn[parent]):
            hf[i] = hf[parent]; hh[i] = hh[parent]; hn[i] = hn[parent]
            i = parent
        else:
            break
    hf[i] = f; hh[i] = h; hn[i] = n


@njit(cache=True, inline="always")
def _heap_pop(hf, hh, hn, size):
    """Remove the root; returns its node and the new size (the caller reads hf[0] etc. first)."""
    size -= 1
    f = hf[size]; h = hh[size]; n = hn[size]
    i = 0
    while True:
        left = 2 * i + 1
        if left >= size:
            break
        child = left
        right = left + 1
        if right < size and _less(hf[right], hh[right], hn[right], hf[left], hh[left], hn[left]):
            child = right
        if _less(hf[child], hh[child], hn[child], f, h, n):
            hf[i] = hf[child]; hh[i] = hh[child]; hn[i] = hn[child]
            i = child
        else:
            break
    if size > 0:
        hf[i] = f; hh[i] = h; hn[i] = n
    return size


@njit(cache=True, inline="always")
def _heuristic(r, c, gr, gc, improved, p_weight, sat):
    """Euclidean distance to the goal (eq. 3), weighted by (1 + exp(-p * P_obs)) (eq. 12).

    P_obs (eq. 8-11) is the obstacle fraction of the rectangle spanned by the node and the goal:
    with the 0.8-cell margin of eq. 9-10 around the two cell centres, the rectangle holds exactly
    the cells with row in [min(r, gr), max(r, gr)] and column in [min(c, gc), max(c, gc)], i.e.
    N_x * N_y cells (eq. 11). The count comes from the summed-area table in O(1).
    """
    dr = r - gr
    dc = c - gc
    h = math.sqrt(dr * dr + dc * dc)
    if improved:
        r0 = min(r, gr); r1 = max(r, gr)
        c0 = min(c, gc); c1 = max(c, gc)
        count = sat[r1 + 1, c1 + 1] - sat[r0, c1 + 1] - sat[r1 + 1, c0] + sat[r0, c0]
        p_obs = count / ((r1 - r0 + 1) * (c1 - c0 + 1))
        h *= 1.0 + math.exp(-p_weight * p_obs)
    return h


@njit(cache=True)
def astar_search(blocked, sr, sc, gr, gc, improved, p_weight, sat, excluded, exclude_mode,
                 soft_penalty, g, parent, stamp, sid, cost, cost_weight):
    """8-connected A* on ``blocked`` (uint8, 1 = not traversable) from (sr, sc) to (gr, gc).

    Plain algorithm (paper 2.1): pop the open node with the lowest f = g + h; if it is the goal,
    walk the parents back; otherwise close it and relax its 8 neighbours, skipping blocked cells,
    closed cells, and diagonal moves whose two orthogonal neighbours are not both free (no corner
    cutting). Step costs are 1 and sqrt(2) (Euclidean g), times 1 + cost_weight x the mean of the
    two cells' ``cost`` (the inflation cost in [0, 1], Nav2-style: it only makes a step dearer,
    so the Euclidean heuristic stays admissible). With ``improved`` the heuristic is
    weighted by eq. 12; with ``exclude_mode`` HARD, cells flagged in ``excluded`` (neighbours of
    obstacle vertices, eq. 15) are never entered except the goal; SOFT charges them a penalty.

    ``g``, ``parent`` and ``stamp`` are per-cell work arrays reused across searches: a cell's
    g/parent are valid only when ``stamp == 2*sid`` (open) or ``2*sid+1`` (closed), so nothing
    per-cell is re-initialised between searches.

    Returns (path (K, 2) int32 rows/cols from start to goal or empty, expanded, generated, cost).
    """
    H, W = blocked.shape
    open_tag = 2 * sid
    closed_tag = open_tag + 1
    start = sr * W + sc
    goal = gr * W + gc
    cap = 4096
    hf = np.empty(cap, np.float64)
    hh = np.empty(cap, np.float64)
    hn = np.empty(cap, np.int64)
    size = 0
    g[start] = 0.0
    parent[start] = -1
    stamp[start] = open_tag
    h0 = _heuristic(sr, sc, gr, gc, improved, p_weight, sat)
    _heap_push(hf, hh, hn, size, h0, h0, start)
    size = 1
    expanded = 0
    generated = 1
    found = False
    while size > 0:
        n = hn[0]
        fn = hf[0]
        hnode = hh[0]
        size = _heap_pop(hf, hh, hn, size)
        if stamp[n] == closed_tag:
            continue
        gn = g[n]
        if fn > gn + hnode + 1e-9:   # stale entry (a better one was pushed later)
            continue
        stamp[n] = closed_tag
        expanded += 1
        if n == goal:
            found = True
            break
        r = n // W
        c = n - r * W
        for k in range(8):
            nr = r + _DR[k]
            nc = c + _DC[k]
            if nr < 0 or nr >= H or nc < 0 or nc >= W:
                continue
            if blocked[nr, nc]:
                continue
            if k >= 4 and (blocked[nr, c] or blocked[r, nc]):
                continue
            m = nr * W + nc
            if stamp[m] == closed_tag:
                continue
            step = _COST[k]
            if cost_weight > 0.0:
                step *= 1.0 + cost_weight * 0.5 * (cost[r, c] + cost[nr, nc])
            if exclude_mode != 0 and excluded[nr, nc] and m != goal:
                if exclude_mode == 1:
                    continue
                step += soft_penalty
            ng = gn + step
            if stamp[m] == open_tag and ng >= g[m]:
                continue
            if stamp[m] != open_tag:
                generated += 1
            g[m] = ng
            parent[m] = n
            stamp[m] = open_tag
            hm = _heuristic(nr, nc, gr, gc, improved, p_weight, sat)
            if size == hf.shape[0]:
                hf = _grow(hf); hh = _grow(hh); hn = _grow(hn)
            _heap_push(hf, hh, hn, size, ng + hm, hm, m)
            size += 1
    if not found:
        return np.empty((0, 2), np.int32), expanded, generated, np.inf
    length = 1
    n = goal
    while parent[n] >= 0:
        n = parent[n]
        length += 1
    path = np.empty((length, 2), np.int32)
    n = goal
    for i in range(length - 1, -1, -1):
        path[i, 0] = n // W
        path[i, 1] = n - (n // W) * W
        n = parent[n]
    return path, expanded, generated, g[goal]


@njit(cache=True, inline="always")
def _point_segment_dist(px, py, x0, y0, x1, y1):
    dx = x1 - x0
    dy = y1 - y0
    L2 = dx * dx + dy * dy
    t = 0.0
    if L2 > 0.0:
        t = ((px - x0) * dx + (py - y0) * dy) / L2
        if t < 0.0:
            t = 0.0
        elif t > 1.0:
            t = 1.0
    ex = x0 + t * dx - px
    ey = y0 + t * dy - py
    return math.sqrt(ex * ex + ey * ey)


@njit(cache=True)
def segment_min_dist(x0, y0, x1, y1, blocked, edt, cap, stop_below):
    """Exact distance from segment (x0, y0)-(x1, y1) to the nearest blocked cell centre (eq. 14).

    Returns the exact minimum if it is below ``cap`` (else some value >= cap); returns as soon as a
    distance <= ``stop_below`` is found. Cells outside the grid are not obstacles (as for the
    distance transform); a segment that leaves the grid returns 0.

    Method: sample the segment every <= 0.5 cells. The distance function is 1-Lipschitz, so a
    sample q whose nearest cell centre has EDT value e satisfies, for every point within half a
    sample spacing s of q, dist >= e - |q - centre| - s/2 (a lower bound). Samples whose bound
    cannot beat the current best are skipped; for the others every blocked cell in a window that
    must contain the nearest obstacle is measured exactly with the point-to-segment distance.
    """
    H, W = blocked.shape
    L = math.hypot(x1 - x0, y1 - y0)
    n = max(1, int(math.ceil(L / 0.5)))
    half = 0.5 * L / n
    best = cap
    for k in range(n + 1):
        t = k / n
        qx = x0 + t * (x1 - x0)
        qy = y0 + t * (y1 - y0)
        c = int(math.floor(qx + 0.5))
        r = int(math.floor(qy + 0.5))
        if r < 0 or r >= H or c < 0 or c >= W:
            return 0.0
        rc = math.hypot(qx - c, qy - r)
        e = edt[r, c]
        if e - rc - half >= best:
            continue
        radius = min(best, e + rc) + half
        R = int(math.ceil(radius)) + 1
        ra = max(0, r - R); rb = min(H - 1, r + R)
        ca = max(0, c - R); cb = min(W - 1, c + R)
        for rr in range(ra, rb + 1):
            for cc in range(ca, cb + 1):
                if blocked[rr, cc]:
                    d = _point_segment_dist(cc, rr, x0, y0, x1, y1)
                    if d < best:
                        best = d
        if best <= stop_below:
            return best
    return best


@njit(cache=True)
def _seg_ok(a, b, blocked, edt, need):
    return segment_min_dist(a[1], a[0], b[1], b[0], blocked, edt, need + 1e-6, need) > need


@njit(cache=True)
def remove_collinear(pts, flags, eps, blocked, edt, d_safe, d_touch):
    """Eq. 13: drop P_i when P_{i-1}, P_i, P_{i+1} are collinear within ``eps`` (sine of the turn,
    same direction). The merged segment must stay as safe as its two parts: at least ``d_safe``
    from obstacles if both parts were verified shortcuts, else clear of every blocked cell
    (``d_touch``). ``pts`` are (row, col); ``flags[i]`` is True when segment i -> i+1 is a
    verified shortcut. Returns new (pts, flags)."""
    n = pts.shape[0]
    keep_pts = np.empty_like(pts)
    keep_flags = np.empty(max(n - 1, 0), np.bool_)
    keep_pts[0] = pts[0]
    m = 1
    cur_flag = flags[0] if n > 1 else False
    for i in range(1, n - 1):
        a = keep_pts[m - 1]
        b = pts[i]
        c = pts[i + 1]
        ax = b[1] - a[1]; ay = b[0] - a[0]
        bx = c[1] - b[1]; by = c[0] - b[0]
        na = math.hypot(ax, ay); nb = math.hypot(bx, by)
        drop = False
        if na > 0 and nb > 0:
            cross = abs(ax * by - ay * bx) / (na * nb)
            dot = ax * bx + ay * by
            if cross < eps and dot > 0:
                both = cur_flag and flags[i]
                if cross == 0.0 and not both:
                    drop = True            # exact continuation: the union of the two parts
                else:
                    drop = _seg_ok(a, c, blocked, edt, d_safe if both else d_touch)
        if drop:
            cur_flag = cur_flag and flags[i]
        else:
            keep_flags[m - 1] = cur_flag
            keep_pts[m] = b
            m += 1
            cur_flag = flags[i]
    if n > 1:
        keep_pts[m] = pts[n - 1]
        keep_flags[m - 1] = cur_flag
        m += 1
    return keep_pts[:m].copy(), keep_flags[:m - 1].copy()


@njit(cache=True)
def segment_max_cost(a, b, cost):
    """The highest inflation cost of the cells the straight segment a -> b crosses."""
    L = math.hypot(b[0] - a[0], b[1] - a[1])
    H, W = cost.shape
    n = max(1, int(math.ceil(L / 0.5)))
    m = 0.0
    for k in range(n + 1):
        t = k / n
        r = min(max(int(math.floor(a[0] + t * (b[0] - a[0]) + 0.5)), 0), H - 1)
        c = min(max(int(math.floor(a[1] + t * (b[1] - a[1]) + 0.5)), 0), W - 1)
        m = max(m, cost[r, c])
    return m


@njit(cache=True)
def segment_cost(a, b, cost, cost_weight):
    """The cost of driving the straight segment a -> b ((row, col) cell units): its length
    weighted by 1 + cost_weight x the inflation cost of the cells it crosses (midpoint rule on
    pieces of at most half a cell)."""
    L = math.hypot(b[0] - a[0], b[1] - a[1])
    if cost_weight <= 0.0 or L == 0.0:
        return L
    H, W = cost.shape
    n = max(1, int(math.ceil(L / 0.5)))
    acc = 0.0
    for k in range(n):
        t = (k + 0.5) / n
        r = int(math.floor(a[0] + t * (b[0] - a[0]) + 0.5))
        c = int(math.floor(a[1] + t * (b[1] - a[1]) + 0.5))
        r = min(max(r, 0), H - 1)
        c = min(max(c, 0), W - 1)
        acc += 1.0 + cost_weight * cost[r, c]
    return acc * L / n


@njit(cache=True)
def shortcut_pass(pts, flags, blocked, edt, d_safe, patience, cost, cost_weight):
    """Connectivity check (3.2.2): from P_i, try P_{i+2}, P_{i+3}, ... and keep the farthest P_j
    whose segment P_i P_j is farther than ``d_safe`` from every obstacle (eq. 14); the scan gives up
    after ``patience`` consecutive failures. Intermediate points are removed; the new segment is
    flagged as a verified shortcut. Returns new (pts, flags, changed).

    On a cost grid (``cost_weight`` > 0) a shortcut must also cost no more than the stretch of
    path it replaces (:func:`segment_cost`), and enter no cell costlier than the costliest that
    stretch crosses (:func:`segment_max_cost`): the straight line may not cut through the
    high-cost band beside an obstacle, neither for free nor for a price (the search kept the
    path out of it; a chord through it trades clearance for length). Without costs both hold
    (a chord is never longer than the path), which is the paper's rule."""
    n = pts.shape[0]
    cum = np.zeros(n)
    segmax = np.zeros(max(n - 1, 0))
    if cost_weight > 0.0:
        for k in range(n - 1):
            cum[k + 1] = cum[k] + segment_cost(pts[k], pts[k + 1], cost, cost_weight)
            segmax[k] = segment_max_cost(pts[k], pts[k + 1], cost)
    out = np.empty_like(pts)
    oflags = np.empty(max(n - 1, 0), np.bool_)
    out[0] = pts[0]
    m = 1
    i = 0
    changed = False
    while i < n - 1:
        best = i + 1
        fails = 0
        j = i + 2
        while j < n and fails < patience:
            if _seg_ok(pts[i], pts[j], blocked, edt, d_safe) and (
                    cost_weight <= 0.0
                    or (segment_cost(pts[i], pts[j], cost, cost_weight) <= (cum[j] - cum[i]) * (1.0 + 1e-9)
                        and segment_max_cost(pts[i], pts[j], cost) <= segmax[i:j].max() + 1e-6)):
                best = j
                fails = 0
            else:
                fails += 1
            j += 1
        out[m] = pts[best]
        if best == i + 1:
            oflags[m - 1] = flags[i]
        else:
            oflags[m - 1] = True
            changed = True
        m += 1
        i = best
    return out[:m].copy(), oflags[:m - 1].copy(), changed
