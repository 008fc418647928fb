"""Seeded synthetic maps for tests and benchmarks (deterministic for a given seed)."""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def connected(free: np.ndarray, a: tuple[int, int], b: tuple[int, int]) -> bool:
    """True when cells a and b are 4-connected through free cells."""
    lab, _ = ndimage.label(free)
    return bool(free[a] and free[b] and lab[a] == lab[b])


def random_rectangles(n: int, density: float = 0.25, seed: int = 0, *, max_side: int | None = None,
                      clear: int = 3, tries: int = 50) -> np.ndarray:
    """n x n boolean grid (True = occupied) of random axis-aligned rectangles covering about
    ``density`` of the cells, with corner cells (0, 0) and (n-1, n-1) free and connected
    (the seed is advanced until they are)."""
    max_side = max_side or max(2, n // 25)
    for attempt in range(tries):
        rng = np.random.default_rng((seed, attempt))
        occ = np.zeros((n, n), bool)
        target = density * n * n
        while occ.sum() < target:
            k = 64
            hs = rng.integers(1, max_side + 1, k)
            ws = rng.integers(1, max_side + 1, k)
            rs = rng.integers(0, n, k)
            cs = rng.integers(0, n, k)
            for h, w, r, c in zip(hs, ws, rs, cs):
                occ[r:r + h, c:c + w] = True
        occ[:clear, :clear] = False
        occ[-clear:, -clear:] = False
        if connected(~occ, (0, 0), (n - 1, n - 1)):
            return occ
    raise RuntimeError(f"no connected {n}x{n} map at density {density} after {tries} tries")


def maze(n: int, corridor: int = 9, wall: int = 1, seed: int = 0) -> np.ndarray:
    """n x n boolean maze (True = wall), a perfect maze from a seeded depth-first backtracker on a
    lattice of ``corridor``-wide passages; (0, 0) and (n-1, n-1) lie in passages."""
    step = corridor + wall
    cells = (n - wall) // step
    occ = np.ones((n, n), bool)
    rng = np.random.default_rng(seed)
    seen = np.zeros((cells, cells), bool)

    def carve(i: int, j: int) -> None:
        r0, c0 = wall + i * step, wall + j * step
        occ[r0:r0 + corridor, c0:c0 + corridor] = False

    stack = [(0, 0)]
    seen[0, 0] = True
    carve(0, 0)
    while stack:
        i, j = stack[-1]
        nbrs = [(i + di, j + dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= i + di < cells and 0 <= j + dj < cells and not seen[i + di, j + dj]]
        if not nbrs:
            stack.pop()
            continue
        ni, nj = nbrs[rng.integers(len(nbrs))]
        seen[ni, nj] = True
        carve(ni, nj)
        # open the wall between (i, j) and (ni, nj)
        r0, c0 = wall + min(i, ni) * step, wall + min(j, nj) * step
        if ni != i:
            occ[r0:r0 + 2 * corridor + wall, c0:c0 + corridor] = False
        else:
            occ[r0:r0 + corridor, c0:c0 + 2 * corridor + wall] = False
        stack.append((ni, nj))
    # connect the corners to the lattice
    occ[:wall + corridor, :wall + corridor] = False
    last = wall + (cells - 1) * step
    occ[last:, last:] = False
    occ[last:, :] &= True
    return occ


def warehouse(n: int, seed: int = 0, *, tries: int = 50) -> np.ndarray:
    """n x n boolean warehouse floor (True = occupied): bands of racks along x with aisles
    between them, broken by cross-aisles at seeded places, seeded pallets and carts in the
    aisles, walls round the outside. The sizes scale with n (a 1000 x 1000 floor at 0.05 m is
    50 m across: 0.9 m racks, 1.75 m aisles); (0, 0) and (n-1, n-1) are free and connected."""
    s = n / 100.0
    rack = max(2, round(1.8 * s))
    aisle = max(3, round(3.5 * s))
    wall = max(1, round(0.3 * s))
    for attempt in range(tries):
        rng = np.random.default_rng((seed, attempt, 7))
        occ = np.zeros((n, n), bool)
        occ[:wall, :] = occ[-wall:, :] = occ[:, :wall] = occ[:, -wall:] = True
        y = wall + aisle
        while y + rack < n - wall - aisle:
            x = wall + aisle
            while x < n - wall - aisle:
                length = int(rng.uniform(12, 30) * s)
                end = min(x + length, n - wall - aisle)
                occ[y:y + rack, x:end] = True
                x = end + int(rng.uniform(0.8, 1.6) * aisle)    # a cross-aisle
            y += rack + aisle
        # pallets and carts left in the aisles
        k = int(0.02 * n * n / max(1.0, (1.2 * s) ** 2))
        hs = rng.integers(1, max(2, round(1.2 * s)) + 1, k)
        ws = rng.integers(1, max(2, round(2.0 * s)) + 1, k)
        rs = rng.integers(0, n, k)
        cs = rng.integers(0, n, k)
        for h, w, r, c in zip(hs, ws, rs, cs):
            occ[r:r + h, c:c + w] = True
        c0 = wall + max(2, aisle // 2)
        occ[:c0 + 1, :c0 + 1] = False
        occ[-c0 - 1:, -c0 - 1:] = False
        occ[:wall, :] = occ[-wall:, :] = occ[:, :wall] = occ[:, -wall:] = True
        occ[:c0 + 1, :c0 + 1] = False
        occ[-c0 - 1:, -c0 - 1:] = False
        if connected(~occ, (0, 0), (n - 1, n - 1)):
            return occ
    raise RuntimeError(f"no connected {n}x{n} warehouse after {tries} tries")
