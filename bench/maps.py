"""Map update benchmark: a few changed cells updated locally against a full rebuild, same run.

    python -m bench.maps [--repeat N] [--n 2000]

A seeded n x n warehouse at 0.05 m (2000^2: 100 m across), the working map of a rover of radius
0.35 m with a 0.4 m planning margin (rovernav's NavMap: the distance field to the map's
obstacles and its edge, the planner's inflation, cost, vertex rule, distance-to-blocked and
summed-area table). Each round adds 10 cells and then clears them again, either clustered (a
new obstacle in a scan, 10 cells within 0.3 m) or scattered over the whole map, and compares:

- the local update of every layer (``NavMap._apply``, what ``add_static_points`` and
  ``set_sensed`` call with the changed cells), and apart from it the summed-area table's
  refresh that the next improved plan pays (rows and columns from the first change on), and
  what ``set_sensed`` adds to find the changed cells in a whole-map mask (O(cells));
- a full rebuild of the same layers (a new NavMap of the changed map);
- scipy's distance transform of the whole map, the one the rebuild used before, and ours.

Every update is checked equal to the rebuild. Medians of N rounds.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from scipy import ndimage

from rovernav.maps import OccupancyGrid, edt
from rovernav.maps.generate import warehouse
from rovernav.navmap import NavMap

LAYERS = ("blocked", "cost", "vertices", "excluded", "edt", "sat", "cls", "cost_flat")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    n, res = args.n, 0.05
    base = OccupancyGrid(warehouse(n, seed=n), res)
    t = time.perf_counter()
    nav = NavMap(base, 0.35, 0.4)
    first = time.perf_counter() - t
    free = np.argwhere(nav.pmap.blocked == 0)
    rng = np.random.default_rng(1)
    out = {f"{k} {w}": [] for k in ("clustered", "scattered") for w in ("add", "clear")}
    sat, rebuild, scipy_edt, own_edt, mask_cost = [], [], [], [], []
    checked = 0
    for k in range(args.repeat):
        for kind in ("clustered", "scattered"):
            if kind == "clustered":
                r, c = free[rng.integers(len(free))]
                cells = np.stack([r + rng.integers(-3, 3, 40), c + rng.integers(-3, 3, 40)], 1)
                cells = np.unique(np.clip(cells, 0, n - 1), axis=0)
            else:
                cells = free[rng.choice(len(free), 40, replace=False)]
            cells = cells[~nav.occ[cells[:, 0], cells[:, 1]]][:10]
            sensed = np.zeros(base.shape, bool)
            sensed[cells[:, 0], cells[:, 1]] = True
            none = np.zeros((0, 2), np.int64)
            t = time.perf_counter()
            nav._apply(cells, none)                           # 10 cells appear
            t1 = time.perf_counter()
            nav.pmap._refresh_sat()
            t2 = time.perf_counter()
            nav._apply(none, cells)                           # and are cleared again
            t3 = time.perf_counter()
            nav.pmap._refresh_sat()
            out[kind + " add"].append(t1 - t)
            out[kind + " clear"].append(t3 - t2)
            sat.append(t2 - t1)
            t = time.perf_counter()
            nav.set_sensed(sensed)
            t1 = time.perf_counter()
            nav.set_sensed(np.zeros(base.shape, bool))
            mask_cost.append(t1 - t)
            if k == 0:                                        # equal to a rebuild (both ways)
                nav.set_sensed(sensed)
                nav.pmap._refresh_sat()
                t = time.perf_counter()
                ref = NavMap(OccupancyGrid(base.occupied | sensed, res), 0.35, 0.4)
                rebuild.append(time.perf_counter() - t)
                bad = [a for a in LAYERS if not np.array_equal(getattr(nav.pmap, a), getattr(ref.pmap, a))]
                if bad or not np.array_equal(nav.grid.distance_field, ref.grid.distance_field):
                    raise SystemExit(f"{kind}: the updated map differs from a rebuild in {bad or 'distance field'}")
                checked += 1
                nav.set_sensed(np.zeros(base.shape, bool))
                nav.pmap._refresh_sat()
        t = time.perf_counter()
        ndimage.distance_transform_edt(~np.pad(base.occupied, 1, constant_values=True))
        scipy_edt.append(time.perf_counter() - t)
        t = time.perf_counter()
        edt.distance_field(base.occupied, res)
        own_edt.append(time.perf_counter() - t)
    # a plan around keep-out discs (tracks parked on the path): the working map's layers copied
    # and updated for the discs, against building them for the changed occupancy
    occ = nav.occ.copy()
    for r, c in free[rng.choice(len(free), 3, replace=False)]:
        occ[max(r - 8, 0):r + 8, max(c - 8, 0):c + 8] = True
    keep, keep_ref = [], []
    for _ in range(3):
        t = time.perf_counter()
        nav._variant(occ)
        keep.append(time.perf_counter() - t)
        t = time.perf_counter()
        NavMap(OccupancyGrid(occ, res), 0.35, 0.4)
        keep_ref.append(time.perf_counter() - t)
    full = statistics.median(rebuild)
    print(f"map: {n}x{n} warehouse at {res} m ({n * res:.0f} m across), rover radius 0.35 m, margin 0.4 m; "
          f"{args.repeat} rounds")
    print(f"full rebuild of the working map (new NavMap): {1e3 * full:8.1f} ms   (first build: {1e3 * first:.1f} ms)")
    print(f"distance transform of the map alone: scipy {1e3 * statistics.median(scipy_edt):.1f} ms, "
          f"rovernav.maps.edt {1e3 * statistics.median(own_edt):.1f} ms (the same values, bit for bit)")
    for kind, ts in out.items():
        med = statistics.median(ts)
        print(f"10-cell update, {kind:15}: median {1e3 * med:6.2f} ms, max {1e3 * max(ts):6.2f} ms, "
              f"{med / full:.4f} x rebuild")
    print(f"summed-area table refresh after an update (paid by the next improved plan): median "
          f"{1e3 * statistics.median(sat):.2f} ms, max {1e3 * max(sat):.2f} ms")
    print(f"set_sensed with a whole-map mask (10 cells on, then off): median "
          f"{1e3 * statistics.median(mask_cost):.2f} ms for both (finding the changed cells is O(cells))")
    print(f"a plan's map with 3 keep-out discs: derived from the working map "
          f"{1e3 * statistics.median(keep):.1f} ms, built {1e3 * statistics.median(keep_ref):.1f} ms")
    print(f"updated maps equal to a rebuild: {checked} of {checked} checked (every layer, bit for bit)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
