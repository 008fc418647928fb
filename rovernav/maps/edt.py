"""Exact Euclidean distance transforms on windows of a grid (numba, cached on disk), for the
local updates of a changing map.

A full transform costs O(cells); a few changed cells change the distances only within the
field's cap of them. :func:`update_distance` recomputes exactly that region from the obstacles
of a window one cap wider, so an updated field equals the full transform of the new grid (a test
compares them). The transform is the separable one of Felzenszwalb and Huttenlocher (2012):
squared distances along the columns, then the lower envelope of parabolas along the rows, in
integers, so that the values are exactly those of ``scipy.ndimage.distance_transform_edt``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_BIG = np.int64(1) << 40


@njit(cache=True, nogil=True)
def _edt_sq(occ, out):
    """Squared distance (in cells, int64) from each cell of the 2-D bool ``occ`` to the nearest
    True cell (``_BIG`` when there is none); ``out`` has occ's shape."""
    H, W = occ.shape
    col = np.empty(H, np.int64)
    for c in range(W):
        # distance along the column, two sweeps
        d = _BIG
        for r in range(H):
            if occ[r, c]:
                d = 0
            elif d < _BIG:
                d += 1
            col[r] = d
        d = _BIG
        for r in range(H - 1, -1, -1):
            if occ[r, c]:
                d = 0
            elif d < _BIG:
                d += 1
            if d < col[r]:
                col[r] = d
        for r in range(H):
            out[r, c] = col[r] * col[r] if col[r] < _BIG else _BIG
    # rows: lower envelope of the parabolas f(q) + (x - q)^2
    f = np.empty(W, np.int64)
    v = np.empty(W, np.int64)
    z = np.empty(W + 1, np.float64)
    for r in range(H):
        for c in range(W):
            f[c] = out[r, c]
        k = -1
        for q in range(W):
            if f[q] >= _BIG:
                continue
            if k < 0:
                k = 0
                v[0] = q
                z[0] = -np.inf
                z[1] = np.inf
                continue
            while True:
                p = v[k]
                s = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * (q - p))
                if s <= z[k]:
                    k -= 1
                    if k < 0:
                        break
                else:
                    break
            k += 1
            v[k] = q
            z[k] = s if k > 0 else -np.inf
            z[k + 1] = np.inf
        if k < 0:
            for c in range(W):
                out[r, c] = _BIG
            continue
        j = 0
        for c in range(W):
            while z[j + 1] < c:
                j += 1
            p = v[j]
            out[r, c] = (c - p) * (c - p) + f[p]


@njit(cache=True, nogil=True)
def _write(d2, out, r0, c0, wr0, wc0, nr, nc, res, cap):
    """out[r0:r0+nr, c0:c0+nc] = min(sqrt(d2) * res, cap) as float32, from the window d2 whose
    cell (0, 0) is map cell (wr0, wc0)."""
    for i in range(nr):
        for j in range(nc):
            q = d2[r0 + i - wr0, c0 + j - wc0]
            if q >= _BIG:
                out[r0 + i, c0 + j] = cap
            else:
                out[r0 + i, c0 + j] = min(np.float32(math.sqrt(q) * res), cap)


@njit(cache=True, nogil=True)
def _add_sources(out, cells, res, cap):
    """out = min(out, distance to each of ``cells`` (K, 2)), within ``cap``: the exact update for
    cells that became obstacles (a distance to the nearest obstacle can only fall)."""
    H, W = out.shape
    R = int(math.ceil(cap / res)) if math.isfinite(cap) else max(H, W)
    for k in range(cells.shape[0]):
        r, c = cells[k, 0], cells[k, 1]
        for rr in range(max(r - R, 0), min(r + R + 1, H)):
            dr = rr - r
            for cc in range(max(c - R, 0), min(c + R + 1, W)):
                dc = cc - c
                v = min(np.float32(math.sqrt(dr * dr + dc * dc) * res), cap)
                if v < out[rr, cc]:
                    out[rr, cc] = v


def add_obstacles(out: np.ndarray, cells: np.ndarray, resolution: float, cap: float) -> None:
    """Update a distance field (see :func:`distance_field`) for ``cells`` ((K, 2) rows /
    columns) that became occupied, and nothing else changed: exact, and cheaper than
    :func:`update_distance` (no window transform)."""
    if len(cells):
        _add_sources(out, np.ascontiguousarray(cells, np.int64), float(resolution), np.float32(cap))


def distance_window(occ: np.ndarray, r0: int, r1: int, c0: int, c1: int, margin: int, edge: bool
                    ) -> tuple[np.ndarray, int, int]:
    """Squared cell distances over rows r0-margin .. r1+margin and the same columns (clipped to
    the map, plus the ring of cells just outside it when ``edge``: the map's edge is an
    obstacle). Returns (d2, first row, first column) in map cells (the ring is row / column -1)."""
    H, W = occ.shape
    lo = -1 if edge else 0
    wr0, wr1 = max(r0 - margin, lo), min(r1 + margin, H - lo)
    wc0, wc1 = max(c0 - margin, lo), min(c1 + margin, W - lo)
    win = np.zeros((wr1 - wr0, wc1 - wc0), bool)
    ir0, ir1 = max(wr0, 0), min(wr1, H)
    ic0, ic1 = max(wc0, 0), min(wc1, W)
    win[ir0 - wr0:ir1 - wr0, ic0 - wc0:ic1 - wc0] = occ[ir0:ir1, ic0:ic1]
    if edge:
        if wr0 < 0:
            win[0, :] = True
        if wr1 > H:
            win[-1, :] = True
        if wc0 < 0:
            win[:, 0] = True
        if wc1 > W:
            win[:, -1] = True
    d2 = np.empty(win.shape, np.int64)
    _edt_sq(win, d2)
    return d2, wr0, wc0


def distance_field(occ: np.ndarray, resolution: float, cap: float = math.inf, edge: bool = True
                   ) -> np.ndarray:
    """Metres (float32) from each cell centre to the nearest occupied cell centre, at most
    ``cap``; with ``edge`` the ring of cells just outside the map counts as occupied."""
    H, W = occ.shape
    out = np.empty((H, W), np.float32)
    update_distance(occ, out, resolution, cap, [(0, H, 0, W)], edge)
    return out


def affected(cells: np.ndarray, shape: tuple[int, int], reach: int, tile: int = 64) -> list:
    """Rectangles (r0, r1, c0, c1) that cover every cell within ``reach`` cells of ``cells``
    ((K, 2) rows / columns): one per tile of ``tile`` cells that holds changes, so that changes
    far apart do not make one rectangle spanning the map."""
    H, W = shape
    if not len(cells):
        return []
    keys = (cells[:, 0] // tile) * ((W + tile - 1) // tile) + cells[:, 1] // tile
    order = np.argsort(keys, kind="stable")
    ks, cs = keys[order], cells[order]
    starts = np.concatenate([[0], np.flatnonzero(np.diff(ks)) + 1])
    lo = np.minimum.reduceat(cs, starts, axis=0)
    hi = np.maximum.reduceat(cs, starts, axis=0) + 1
    r0 = np.maximum(lo[:, 0] - reach, 0)
    r1 = np.minimum(hi[:, 0] + reach, H)
    c0 = np.maximum(lo[:, 1] - reach, 0)
    c1 = np.minimum(hi[:, 1] + reach, W)
    return list(zip(r0.tolist(), r1.tolist(), c0.tolist(), c1.tolist()))


def update_distance(occ: np.ndarray, out: np.ndarray, resolution: float, cap: float,
                    rects, edge: bool = True) -> None:
    """Recompute ``out`` (see :func:`distance_field`) exactly inside each rectangle (r0, r1, c0,
    c1) of map cells, from the obstacles of ``occ`` within one cap around it."""
    capf = np.float32(cap)
    margin = int(math.ceil(cap / resolution)) + 2 if math.isfinite(cap) else max(occ.shape) + 2
    for r0, r1, c0, c1 in rects:
        if r0 >= r1 or c0 >= c1:
            continue
        d2, wr0, wc0 = distance_window(occ, r0, r1, c0, c1, margin, edge)
        _write(d2, out, r0, c0, wr0, wc0, r1 - r0, c1 - c0, float(resolution), capf)
