"""Compiled hot loops of the global planner (numba, cached on disk).

Everything here works in *cell units*: the centre of cell (row, col) is the point (x=col, y=row),
so one unit is one cell. Conversions to metres happen in :mod:`rovernav.planning.astar`.

The algorithms, in plain Python terms, are documented on each kernel; the kernels only add the
bookkeeping that makes them fast (flat padded arrays, a lazy-deletion 4-ary heap, stamps instead of
re-initialising per-cell arrays for each search).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

SQRT2 = math.sqrt(2.0)

# 8-connected moves (d_row, d_col): the four orthogonal ones first
_DR = np.array([-1, 1, 0, 0, -1, -1, 1, 1], dtype=np.int64)
_DC = np.array([0, 0, -1, 1, -1, 1, -1, 1], dtype=np.int64)

# cell classes of the padded flat grid the search runs on (PlanningMap.cls)
CLS_BLOCKED = 1    # not traversable (inflated obstacle, or the padding ring around the map)
CLS_EXCLUDED = 2   # a neighbour of an obstacle vertex (eq. 15)

# search outcomes
FOUND = 0
NO_PATH = 1
HEAP_FULL = 2      # the caller grows the heap arrays and calls again with the same state

HEUR_OCTILE = 0     # the exact obstacle-free distance of the 8-connected grid
HEUR_EUCLIDEAN = 1  # the paper's eq. 3
HEUR_CHEBYSHEV = 2  # exact for diagonal steps of cost 1 (pyastar2d's rules, for comparisons only)

# state vector of a (resumable) search: indices
S_SIZE, S_EXPANDED, S_GENERATED, S_PHASE, S_NDEFER, S_FALLBACK = 0, 1, 2, 3, 4, 5
STATE_LEN = 6
TIE = 1e-7          # h is scaled by 1 + TIE: among equal f the node nearer the goal pops first,
                    # then the lower cell index (:func:`_heap_key`)


@njit(cache=True, inline="always")
def _heuristic(r, c, gr, gc, heur, improved, p_weight, sat, gcol):
    """Distance to the goal (octile, or the paper's Euclidean eq. 3), weighted by
    (1 + exp(-p * P_obs)) (eq. 12) for the improved planner.

    P_obs (eq. 8-11) is the obstacle fraction of the rectangle spanned by the node and the goal:
    with the 0.8-cell margin of eq. 9-10 around the two cell centres, the rectangle holds exactly
    the cells with row in [min(r, gr), max(r, gr)] and column in [min(c, gc), max(c, gc)], i.e.
    N_x * N_y cells (eq. 11). The count comes from the summed-area table in O(1). ``r, c`` are
    map cells (not padded). ``gcol`` holds the table's columns gc and gc + 1 (the goal's), copied
    once per search: every rectangle has one side on them, and read from the table itself they
    would cost a cache miss per node (a column of a row-major table is strided).
    """
    ar = abs(r - gr)
    ac = abs(c - gc)
    if heur == HEUR_OCTILE:
        if ar > ac:
            h = ar + (SQRT2 - 1.0) * ac
        else:
            h = ac + (SQRT2 - 1.0) * ar
    elif heur == HEUR_EUCLIDEAN:
        h = math.sqrt(ar * ar + ac * ac)
    else:
        h = float(max(ar, ac))
    if improved:
        r0 = min(r, gr)
        r1 = max(r, gr) + 1
        if c <= gc:   # columns c .. gc: the goal's side is table column gc + 1
            count = (gcol[1, r1] - gcol[1, r0]) - (sat[r1, c] - sat[r0, c])
        else:         # columns gc .. c: the goal's side is table column gc
            count = (sat[r1, c + 1] - sat[r0, c + 1]) - (gcol[0, r1] - gcol[0, r0])
        p_obs = count / ((ar + 1) * (ac + 1))
        h *= 1.0 + math.exp(-p_weight * p_obs)
    return h


@njit(cache=True, inline="always")
def _heap_key(f, node, bits, buf, ibuf):
    """The heap key of ``node`` at priority ``f`` >= 0: the IEEE bits of f (which, for
    non-negative doubles, order as integers do) with their lowest ``bits`` replaced by the node.
    One integer compare then orders by f, then node; f keeps 52 - bits mantissa bits (28 for
    maps up to 2^24 cells: a relative rounding of 4e-9, far below the 1e-7 tie-break on h)."""
    buf[0] = f
    return ((ibuf[0] >> bits) << bits) | node


@njit(cache=True, inline="always")
def _sift_up(hq, i, key, pos, mask, track):
    """Move ``key`` from slot ``i`` up to its place; with ``track`` every moved entry's node
    gets its new slot in ``pos`` (the node is the key's low bits, ``mask``)."""
    while i > 0:
        p = (i - 1) >> 2
        kp = hq[p]
        if key < kp:
            hq[i] = kp
            if track:
                pos[kp & mask] = i
            i = p
        else:
            break
    hq[i] = key
    if track:
        pos[key & mask] = i


@njit(cache=True, inline="always")
def _sift_down(hq, size, key, pos, mask, track):
    """Put ``key`` at the root of the heap of ``size`` entries (the root's old entry is dropped)
    and let it sink to its place (``pos``: as :func:`_sift_up`)."""
    i = 0
    while True:
        ch = 4 * i + 1
        if ch >= size:
            break
        kc = hq[ch]
        for q in range(ch + 1, min(ch + 4, size)):
            kq = hq[q]
            if kq < kc:
                ch = q
                kc = kq
        if kc < key:
            hq[i] = kc
            if track:
                pos[kc & mask] = i
            i = ch
        else:
            break
    hq[i] = key
    if track:
        pos[key & mask] = i


@njit(cache=True, nogil=True)
def astar_search(cls, Wp, start, goal, heur, improved, p_weight, sat, gcol, penalty, exclude, fallback,
                 gh, parent, stamp, sid, cost, cost_weight, hq, bits, deferred, state, pos,
                 diagonal=SQRT2, corner_cutting=False):
    """8-connected A* on the padded flat cell-class grid ``cls`` (row length ``Wp``; index
    ``(row + 1) * Wp + col + 1`` for map cell (row, col)) from ``start`` to ``goal``.

    Plain algorithm (paper 2.1): pop the open node with the lowest f = g + h; if it is the goal,
    stop; otherwise close it and relax its 8 neighbours, skipping blocked cells, closed cells,
    and diagonal moves whose two orthogonal neighbours are not both free (no corner cutting).
    Step costs are 1 and sqrt(2), times 1 + cost_weight x the mean of the two cells' ``cost``
    (the inflation cost in [0, 1], Nav2-style: it only makes a step dearer, so the octile and the
    Euclidean heuristics stay admissible). With ``improved`` the heuristic is weighted by eq. 12.

    Vertex avoidance (eq. 15, ``exclude``): cells flagged CLS_EXCLUDED are not entered (the goal
    is). With ``fallback``, a search that runs out of open nodes this way goes on instead of
    starting over: the excluded cells it met, kept aside with their best g plus ``penalty``, are
    opened, and from there on excluded cells cost ``penalty`` extra to enter (the soft rule). The
    closed nodes of the strict phase stay closed: the fallback reuses the first search.

    The open list is a 4-ary heap (half the levels of a binary one) of int64 keys that order by
    f, then node (:func:`_heap_key`; ties of f go to the node nearer the goal, as h is scaled by
    1 + TIE), without decrease-key for the plain heuristics: a node whose g improves is pushed
    again and the stale entry is skipped when it pops (its node is closed). Under the weighted
    heuristic (``improved``) nearly every cell of a maze gets a better g once while open (the
    search runs ahead and fills in behind), so there the heap keeps each open cell's place in
    ``pos`` and a better g moves its entry up in place: no stale entries, a smaller heap, the
    same order of expansion (the live keys are the same; 13-25 % faster on the maze, the
    warehouse and the scaled depot). The plain searches keep the stale entries: their
    improvements are rarer and often the best successor, held out of the heap, and ``pos``
    writes to cells all over a large map cost them more than the stale pops (+50 % on the
    scaled depot). The best successor of each expansion is held out
    of the heap: if it beats the heap's root it is expanded next without a push and a pop (f falls
    by the tie-break along a free straight run, and by more under the weighted heuristic), else it
    replaces the popped root in one sift. The order of expansion is the heap's own (keys are
    unique). ``hq`` is caller-owned; when it fills up the
    search returns HEAP_FULL with its progress in ``state``, and the caller calls again with a
    larger one. ``gh``, ``parent``, ``stamp`` are
    per-cell work arrays reused across searches: a cell's g / parent are valid only while its
    stamp is one of this search's tags (3 sid: open, +1: closed, +2: kept aside), so nothing
    per-cell is re-initialised between searches. ``gh`` holds g and the (scaled) h of each open
    cell side by side: h is computed once per cell and search, when the cell is first opened, and
    read back when a better g reopens it (the weighted search improves g of nearly every cell
    once on a maze; eq. 12 is the dearer part of a node's work).

    ``diagonal`` and ``corner_cutting`` exist to solve pyastar2d's problem in comparisons
    (diagonal steps of cost 1 that may pass between two blocked cells, with HEUR_CHEBYSHEV).

    Returns the outcome; the path is read back with :func:`trace_path`.
    """
    open_tag = 3 * sid
    closed_tag = open_tag + 1
    defer_tag = open_tag + 2
    gr = goal // Wp - 1
    gc = goal % Wp - 1
    cap = hq.shape[0]
    mask = (np.int64(1) << bits) - 1
    buf = np.empty(1, np.float64)
    ibuf = buf.view(np.int64)
    use_cost = cost_weight > 0.0
    dk = improved
    size = state[S_SIZE]
    expanded = state[S_EXPANDED]
    generated = state[S_GENERATED]
    phase = state[S_PHASE]
    nd = state[S_NDEFER]
    if size == 0 and expanded == 0:        # a new search (not a resumed one)
        gh[start, 0] = 0.0
        parent[start] = -1
        stamp[start] = open_tag
        hq[0] = start
        pos[start] = 0
        size = 1
        generated = 1
    strict = exclude and phase == 0
    status = NO_PATH
    offs = _DR * Wp + _DC
    steps = np.empty(8, np.float64)
    steps[:4] = 1.0
    steps[4:] = diagonal
    scale = 1.0 + TIE
    held = np.int64(-1)
    while True:
        if held >= 0 and (size == 0 or held < hq[0]):
            # the best successor of the last expansion beats every open node: it is the node the
            # heap would pop next, so it skips the heap (a push and a pop of the full depth when
            # f falls along a corridor or toward the goal); the order of expansion is unchanged
            n = held & mask
            held = -1
        elif held >= 0:
            n = hq[0] & mask               # pop the root and push the held key in one sift
            _sift_down(hq, size, held, pos, mask, dk)
            held = -1
        else:
            if size == 0:
                if strict and fallback and nd > 0:
                    # the strict search is exhausted: open what it kept aside (the soft rule)
                    phase = 1
                    strict = False
                    for k in range(nd):
                        m = deferred[k]
                        if stamp[m] != defer_tag:
                            continue
                        stamp[m] = open_tag
                        r = m // Wp - 1
                        c = m % Wp - 1
                        hm = _heuristic(r, c, gr, gc, heur, improved, p_weight, sat, gcol) * scale
                        gh[m, 1] = hm
                        f = gh[m, 0] + hm
                        _sift_up(hq, size, _heap_key(f, m, bits, buf, ibuf), pos, mask, dk)
                        size += 1
                    nd = 0
                    state[S_FALLBACK] = 1
                    continue
                break
            n = hq[0] & mask               # pop the root
            size -= 1
            if size > 0:
                _sift_down(hq, size, hq[size], pos, mask, dk)
        if stamp[n] == closed_tag:
            continue                       # a stale entry: the node was closed with a better g
        stamp[n] = closed_tag
        expanded += 1
        if n == goal:
            status = FOUND
            break
        if size + 8 > cap:
            # no room for this node's successors: reopen it and let the caller grow the heap
            stamp[n] = open_tag
            expanded -= 1
            _sift_up(hq, size, n, pos, mask, dk)          # key n: f = 0, so it pops first on resuming
            size += 1
            status = HEAP_FULL
            break
        gn = gh[n, 0]
        r = n // Wp - 1
        c = n % Wp - 1
        cn = cost[n] if use_cost else 0.0
        for k in range(8):
            m = n + offs[k]
            cm = cls[m]
            if cm & CLS_BLOCKED:
                continue
            sm = stamp[m]
            if sm == closed_tag:
                continue
            if k >= 4 and not corner_cutting and (cls[n + _DR[k] * Wp] & CLS_BLOCKED
                                                   or cls[n + _DC[k]] & CLS_BLOCKED):
                continue
            step = steps[k]
            if use_cost:
                step *= 1.0 + cost_weight * 0.5 * (cn + cost[m])
            if cm & CLS_EXCLUDED and exclude and m != goal:
                step += penalty
                if strict:
                    if not fallback:
                        continue
                    ng = gn + step
                    if sm != defer_tag:
                        if nd >= deferred.shape[0]:
                            continue       # (only while the map grows under a running search)
                        stamp[m] = defer_tag
                        gh[m, 0] = ng
                        parent[m] = n
                        deferred[nd] = m
                        nd += 1
                    elif ng < gh[m, 0]:
                        gh[m, 0] = ng
                        parent[m] = n
                    continue
            ng = gn + step
            if sm == open_tag:
                if ng >= gh[m, 0]:
                    continue
                hm = gh[m, 1]
                if dk:
                    gh[m, 0] = ng
                    parent[m] = n
                    _sift_up(hq, pos[m], _heap_key(ng + hm, m, bits, buf, ibuf), pos, mask, dk)
                    continue
            else:
                generated += 1
                hm = _heuristic(r + _DR[k], c + _DC[k], gr, gc, heur, improved, p_weight, sat, gcol) * scale
                gh[m, 1] = hm
            gh[m, 0] = ng
            parent[m] = n
            stamp[m] = open_tag
            f = ng + hm
            key = _heap_key(f, m, bits, buf, ibuf)
            if held < 0:
                held = key                 # the best successor so far is held out of the heap
            elif key < held:
                _sift_up(hq, size, held, pos, mask, dk)
                size += 1
                held = key
            else:
                _sift_up(hq, size, key, pos, mask, dk)
                size += 1
    state[S_SIZE] = size
    state[S_EXPANDED] = expanded
    state[S_GENERATED] = generated
    state[S_PHASE] = phase
    state[S_NDEFER] = nd
    return status


@njit(cache=True, nogil=True)
def inflate_rect(df, thr, lethal, margin, blocked, cost, cls, cost_flat, Wp, r0, r1, c0, c1, changed, nch):
    """blocked = df <= thr, and the inflation cost 1 inside, (1 - (df - lethal) / margin)^2
    clipped to [0, 1] beyond (float32 throughout, as numpy computes it on the float32 field),
    with their flat padded copies, inside rows r0..r1 x columns c0..c1. Cells whose blocked
    state changed are appended to ``changed`` from row ``nch``; returns the new count."""
    one = np.float32(1.0)
    zero = np.float32(0.0)
    use_cost = margin > 0.0
    for r in range(r0, r1):
        for c in range(c0, c1):
            d = df[r, c]
            b = np.uint8(1) if d <= thr else np.uint8(0)
            if b != blocked[r, c]:
                changed[nch, 0] = r
                changed[nch, 1] = c
                nch += 1
                blocked[r, c] = b
            i = (r + 1) * Wp + c + 1
            cls[i] = (cls[i] & np.uint8(~CLS_BLOCKED & 0xFF)) | b
            if use_cost:
                if b:
                    cv = one
                else:
                    x = (d - lethal) / margin
                    if x < zero:
                        x = zero
                    elif x > one:
                        x = one
                    cv = (one - x) * (one - x)
                cost[r, c] = cv
                cost_flat[i] = cv
    return nch


@njit(cache=True, nogil=True)
def vertex_rect(blocked, vertices, excluded, cls, Wp, r0, r1, c0, c1):
    """Eq. 15's tables inside rows r0..r1 x columns c0..c1: obstacle vertices (blocked cells with
    a free 4-neighbour along x and one along y; beyond the map counts as blocked) one cell
    around the rectangle, and the excluded cells (free, within one cell of a vertex) in it,
    with the flat padded cell classes. Returns the change in the number of excluded cells."""
    H, W = blocked.shape
    delta = 0
    for r in range(max(r0 - 1, 0), min(r1 + 1, H)):
        for c in range(max(c0 - 1, 0), min(c1 + 1, W)):
            v = False
            if blocked[r, c]:
                fx = (c > 0 and blocked[r, c - 1] == 0) or (c < W - 1 and blocked[r, c + 1] == 0)
                fy = (r > 0 and blocked[r - 1, c] == 0) or (r < H - 1 and blocked[r + 1, c] == 0)
                v = fx and fy
            vertices[r, c] = v
    for r in range(r0, r1):
        for c in range(c0, c1):
            e = np.uint8(0)
            if blocked[r, c] == 0:
                for rr in range(max(r - 1, 0), min(r + 2, H)):
                    for cc in range(max(c - 1, 0), min(c + 2, W)):
                        if vertices[rr, cc]:
                            e = np.uint8(1)
            delta += int(e) - int(excluded[r, c])
            excluded[r, c] = e
            i = (r + 1) * Wp + c + 1
            cls[i] = (cls[i] & np.uint8(CLS_BLOCKED)) | (e << np.uint8(1))
    return delta


@njit(cache=True, nogil=True)
def sat_update(blocked, sat, r0, c0):
    """Recompute the summed-area table ``sat`` ((H+1, W+1), a zero row and column in front) of
    ``blocked`` for rows >= r0 and columns >= c0, the only entries a change at (r0, c0) or
    beyond can alter."""
    H, W = blocked.shape
    for r in range(r0, H):
        for c in range(c0, W):
            sat[r + 1, c + 1] = blocked[r, c] + sat[r, c + 1] + sat[r + 1, c] - sat[r, c]


@njit(cache=True, nogil=True)
def trace_path(parent, goal, Wp):
    """The (K, 2) int32 map cells (row, col) from the start to ``goal`` along ``parent``."""
    length = 1
    n = goal
    while parent[n] >= 0:
        n = parent[n]
        length += 1
    path = np.empty((length, 2), np.int32)
    n = goal
    for i in range(length - 1, -1, -1):
        path[i, 0] = n // Wp - 1
        path[i, 1] = n % Wp - 1
        n = parent[n]
    return path


@njit(cache=True, nogil=True)
def strict_pocket(cls, Wp, a, b, limit, stamp, sid, queue):
    """Breadth-first flood from ``a`` over the cells the strict rule of eq. 15 allows (free,
    not vertex neighbours; ``a`` and ``b`` exempt; no corner cutting), at most ``limit`` cells.
    Returns 1 when ``b`` was reached, 0 when the flood ran out before (``a`` lies in a pocket
    that the strict rule closes off from ``b``), 2 when it reached ``limit`` cells (undecided).
    ``queue`` holds at least ``limit`` int64; ``stamp`` == 3 sid marks visited cells."""
    tag = 3 * sid
    offs = _DR * Wp + _DC
    queue[0] = a
    stamp[a] = tag
    head = 0
    tail = 1
    while head < tail:
        n = queue[head]
        head += 1
        for k in range(8):
            m = n + offs[k]
            if stamp[m] == tag:
                continue
            cm = cls[m]
            if cm & CLS_BLOCKED:
                continue
            if k >= 4 and (cls[n + _DR[k] * Wp] & CLS_BLOCKED or cls[n + _DC[k]] & CLS_BLOCKED):
                continue
            if m == b:
                return 1
            if cm & CLS_EXCLUDED:
                continue
            if tail >= limit:
                return 2
            stamp[m] = tag
            queue[tail] = m
            tail += 1
    return 0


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


@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True)
def _seg_ok(a, b, blocked, edt, need):
    return segment_min_dist(a[1], a[0], b[1], b[0], blocked, edt, need + 1e-6, need) > need


@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True)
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
