"""Global planner benchmark: rovernav classic / improved A* against established peers, same run.

    python -m bench.planners [--quick] [--repeat N]

Maps: seeded random rectangles at ~25 % density (100^2, 500^2, 1000^2, 2000^2), two seeded
warehouses (1000^2, 2000^2: racks, aisles, pallets), a 1000^2 maze, start (0, 0) and goal
(n-1, n-1); and the real Nav2 maps of ../shared/maps (depot, tb3_sandbox; unknown cells count
as occupied) at their own size and scaled up (each cell k x k) to at least 1000 cells a side,
from the free cell nearest one corner to the one nearest the opposite corner. For each planner: median wall time of N runs (map preparation is
done once per map and reported apart, as pyastar2d's weight array is built once), ratio to
pyastar2d in this run, visited (expanded) nodes where the planner reports them, path length
(cells) and turns. Pure-Python peers run only on the small maps (their time grows past minutes).
A subprocess measures peak RSS of the improved planner on the 2000^2 map.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

from pathlib import Path

from scipy import ndimage

from rovernav.maps import OccupancyGrid, load_map
from rovernav.maps.generate import maze, random_rectangles, warehouse
from rovernav.planning import PlannerConfig, PlanningMap, plan, turning
from rovernav.planning import _kernels as K
from rovernav.planning.metrics import path_length

PURE_PYTHON_MAX = 500      # pathfinding / networkx only up to this side length


SHARED_MAPS = Path(__file__).resolve().parents[2] / "shared" / "maps"


def maps(quick: bool):
    """(name, occupancy, start cell, goal cell) of every bench map."""
    sizes = (100, 500, 1000) if quick else (100, 500, 1000, 2000)
    for n in sizes:
        yield f"rect{n}", random_rectangles(n, 0.25, seed=n), (0, 0), (n - 1, n - 1)
    for n in (1000,) if quick else (1000, 2000):
        yield f"warehouse{n}", warehouse(n, seed=n), (0, 0), (n - 1, n - 1)
    yield "maze1000", maze(1000, corridor=9, wall=2, seed=1), (0, 0), (999, 999)
    for name in ("depot", "tb3_sandbox"):
        path = SHARED_MAPS / f"{name}.yaml"
        if not path.exists():
            print(f"(skipped {name}: {path} is absent)")
            continue
        occ = load_map(path).occupied
        k = math.ceil(1000 / min(occ.shape))
        for kk in (1, k):
            big = np.repeat(np.repeat(occ, kk, axis=0), kk, axis=1) if kk > 1 else occ
            yield (name if kk == 1 else f"{name} x{kk}"), big, *far_pair(big)


def far_pair(occ: np.ndarray) -> tuple[tuple[int, int], tuple[int, int]]:
    """The free cells of the largest 8-connected free region nearest the lower-left and the
    upper-right corners of the map."""
    lab, n = ndimage.label(~occ, structure=np.ones((3, 3), bool))
    big = np.argmax(np.bincount(lab.ravel())[1:]) + 1
    rr, cc = np.nonzero(lab == big)
    i, j = np.argmin(rr + cc), np.argmax(rr + cc)
    return (int(rr[i]), int(cc[i])), (int(rr[j]), int(cc[j]))


def _median_time(fn, repeat):
    out = fn()   # warm-up (and result)
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def _metrics(cells):
    if cells is None or len(cells) == 0:
        return None, None
    xy = np.asarray(cells, float)[:, ::-1]
    return path_length(xy), turning(xy)[1]


def _interleaved(fns: dict, repeat: int) -> dict:
    """Median wall time of each function, timed in turns (one call of each per round, after a
    warm-up round), so that every ratio compares calls made under the same machine load."""
    out = {name: fn() for name, fn in fns.items()}
    ts = {name: [] for name in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            t = time.perf_counter()
            out[name] = fn()
            ts[name].append(time.perf_counter() - t)
    return {name: (statistics.median(ts[name]), out[name]) for name in fns}


def rovernav_runs(occ, sc, gc, repeat):
    """rovernav's planners and pyastar2d, timed in turns."""
    import pyastar2d
    grid = OccupancyGrid(occ, 1.0)
    t = time.perf_counter()
    pm = PlanningMap(grid)
    prep = time.perf_counter() - t
    s, g = (sc[1] + 0.5, sc[0] + 0.5), (gc[1] + 0.5, gc[0] + 0.5)
    cfgs = {"rovernav classic A*": PlannerConfig(planner="classic", smooth=False),
            "rovernav improved A*": PlannerConfig(planner="improved", smooth=False),
            "rovernav improved A* + polyline": PlannerConfig(planner="improved")}
    fns = {name: (lambda cfg=cfg: plan(pm, s, g, cfg)) for name, cfg in cfgs.items()}

    # the same kernel on pyastar2d's problem: diagonal steps cost 1 and may cut corners between two
    # blocked cells (rovernav's cost sqrt(2) and never pass between two blocked cells), Chebyshev h
    def same_rules():
        with pm._lock:
            return pm.search(sc, gc, K.HEUR_CHEBYSHEV, False, 0.0, False, False, 0.0, False, 0.0,
                             diagonal=1.0, corner_cutting=True)
    fns["rovernav A*, pyastar2d's rules"] = same_rules
    w = np.where(occ, np.inf, 1.0).astype(np.float32)
    fns["pyastar2d (C++)"] = lambda: pyastar2d.astar_path(w, sc, gc, allow_diagonal=True)
    res = _interleaved(fns, repeat)
    rows = []
    for name in cfgs:
        med, r = res[name]
        pts = r.waypoints_xy - 0.5
        rows.append({"planner": name, "time_s": med, "visited": r.stats["expanded_nodes"],
                     "length": path_length(pts), "turns": turning(pts)[1],
                     "fallback": r.stats["vertex_fallback"]})
    med, (cells, info) = res["rovernav A*, pyastar2d's rules"]
    L, T = _metrics(cells)
    rows.append({"planner": "rovernav A*, pyastar2d's rules", "time_s": med, "visited": info["expanded"],
                 "length": L, "turns": T, "cost": info.get("cost")})
    med, path = res["pyastar2d (C++)"]
    L, T = _metrics(path)
    rows.append({"planner": "pyastar2d (C++)", "time_s": med, "visited": None, "length": L, "turns": T,
                 "cost": len(path) - 1})
    return prep, rows


def peer_runs(occ, s, g, repeat):
    n = max(occ.shape)
    rows = []
    from skimage.graph import MCP_Geometric
    costs = np.where(occ, -1.0, 1.0)   # negative = impassable

    def mcp():
        m = MCP_Geometric(costs, fully_connected=True)
        m.find_costs([s], [g])
        return m.traceback(g)
    med, path = _median_time(mcp, max(1, repeat // 2))
    L, T = _metrics(path)
    rows.append({"planner": "scikit-image MCP_Geometric", "time_s": med, "visited": None, "length": L, "turns": T})

    if n <= PURE_PYTHON_MAX:
        from pathfinding.core.diagonal_movement import DiagonalMovement
        from pathfinding.core.grid import Grid
        from pathfinding.finder.a_star import AStarFinder
        matrix = (~occ).astype(int).tolist()

        def pf():
            grid = Grid(matrix=matrix)
            finder = AStarFinder(diagonal_movement=DiagonalMovement.only_when_no_obstacle)
            path, runs = finder.find_path(grid.node(s[1], s[0]), grid.node(g[1], g[0]), grid)
            return [(p.y, p.x) for p in path], runs
        reps = 1 if n > 100 else repeat
        med, (path, _) = _median_time(pf, reps)
        L, T = _metrics(path)
        rows.append({"planner": "pathfinding (pure Python)", "time_s": med, "visited": None, "length": L, "turns": T})

        import networkx as nx
        G = nx.grid_2d_graph(*occ.shape)
        G.remove_nodes_from([tuple(c) for c in np.argwhere(occ)])
        for r, c in list(G.nodes):
            for dr, dc in ((1, 1), (1, -1)):
                a, b = (r + dr, c + dc), None
                if a in G and (r + dr, c) in G and (r, c + dc) in G:
                    G.add_edge((r, c), a, weight=math.sqrt(2))
        nx.set_edge_attributes(G, {e: 1.0 for e in G.edges if "weight" not in G.edges[e]}, "weight")

        def h(a, b):
            return math.hypot(a[0] - b[0], a[1] - b[1])
        med, path = _median_time(lambda: nx.astar_path(G, s, g, h, weight="weight"),
                                 1 if n > 100 else repeat)
        L, T = _metrics(path)
        rows.append({"planner": "networkx astar_path", "time_s": med, "visited": None, "length": L, "turns": T})
    else:
        for name in ("pathfinding (pure Python)", "networkx astar_path"):
            rows.append({"planner": name, "time_s": None, "visited": None, "length": None, "turns": None,
                         "skipped": f"pure Python, only run up to {PURE_PYTHON_MAX}^2"})
    return rows


def memory_probe() -> None:
    """Child process: peak RSS of improved A* (+ polyline) on the 2000^2 map."""
    occ = random_rectangles(2000, 0.25, seed=2000)
    plan(PlanningMap(OccupancyGrid(np.zeros((8, 8), bool), 1.0)), (0.5, 0.5), (7.5, 7.5))  # load kernels
    base = _vm_hwm_mb()
    pm = PlanningMap(OccupancyGrid(occ, 1.0))
    plan(pm, (0.5, 0.5), (1999.5, 1999.5), PlannerConfig(planner="improved"))
    print(json.dumps({"baseline_mb": base, "peak_mb": _vm_hwm_mb()}))


def _vm_hwm_mb() -> float:
    """Peak RSS of this process (VmHWM; unlike ru_maxrss it does not inherit the parent's peak)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) / 1024


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="skip the 2000^2 map")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--memory-probe", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.memory_probe:
        memory_probe()
        return 0
    report = {}
    summary = []
    for name, occ, s, g in maps(args.quick):
        repeat = args.repeat if occ.size < 2000 ** 2 else max(3, args.repeat // 2)
        prep, rows = rovernav_runs(occ, s, g, repeat)
        rows += peer_runs(occ, s, g, repeat)
        ref = next(r["time_s"] for r in rows if r["planner"].startswith("pyastar2d"))
        print(f"\n== {name}: {occ.shape[1]}x{occ.shape[0]} cells, {100 * occ.mean():.1f} % occupied; "
              f"rovernav map preparation (inflation, summed-area table, vertex mask, EDT) {1e3 * prep:.1f} ms, once per map")
        print(f"{'planner':34} {'median ms':>10} {'x pyastar2d':>11} {'visited':>9} {'length':>9} {'turns':>6}")
        for r in rows:
            if r["time_s"] is None:
                print(f"{r['planner']:34} {'skipped: ' + r['skipped']}")
                continue
            vis = "-" if r["visited"] is None else str(r["visited"])
            L = "-" if r["length"] is None else f"{r['length']:.1f}"
            T = "-" if r["turns"] is None else str(r["turns"])
            print(f"{r['planner']:34} {1e3 * r['time_s']:10.2f} {r['time_s'] / ref:11.2f} {vis:>9} {L:>9} {T:>6}"
                  + (f"  (vertex fallback: {r['fallback']})" if r.get("fallback") else ""))
        by = {r["planner"]: r for r in rows}
        # the heuristics beside each other (one untimed search each): visited nodes and turns
        pm = PlanningMap(OccupancyGrid(occ, 1.0))
        S, G = (s[1] + 0.5, s[0] + 0.5), (g[1] + 0.5, g[0] + 0.5)
        hv = {}
        for pl in ("classic", "improved"):
            for h in ("octile", "euclidean"):
                r = plan(pm, S, G, PlannerConfig(planner=pl, heuristic=h, smooth=False))
                hv[(pl, h)] = (r.stats["expanded_nodes"], turning(r.waypoints_xy)[1])
        print("visited nodes (turns) by heuristic: " + ", ".join(
            f"{pl} {h} {n} ({t})" for (pl, h), (n, t) in hv.items()))
        report[name + "_heuristics"] = {f"{pl} {h}": v for (pl, h), v in hv.items()}
        vis_ratio = by["rovernav improved A*"]["visited"] / by["rovernav classic A*"]["visited"]
        print(f"visited nodes, improved / classic: {vis_ratio:.3f}")
        report[name] = {"prep_s": prep, "rows": rows, "visited_ratio": vis_ratio}
        same, py = by["rovernav A*, pyastar2d's rules"], by["pyastar2d (C++)"]
        if abs(same["cost"] - py["cost"]) > 1e-6:
            raise SystemExit(f"{name}: rovernav on pyastar2d's rules found cost {same['cost']}, "
                             f"pyastar2d {py['cost']}: one of them is not optimal")
        summary.append((name, occ.shape, same["time_s"] / ref, by["rovernav classic A*"]["time_s"] / ref,
                        by["rovernav improved A*"]["time_s"] / ref,
                        by["rovernav improved A*"]["time_s"] / by["rovernav classic A*"]["time_s"], 1e3 * prep))

    print("\nSummary (medians of this run; targets: classic <= 1.5x pyastar2d, improved <= classic, "
          "improved <= 0.5x pyastar2d on the warehouses)")
    print("same rules/py: rovernav's kernel on pyastar2d's own problem (diagonals cost 1 and cut corners; "
          "both found the same optimal cost on every map)")
    print(f"{'map':18} {'cells':>11} {'same rules/py':>13} {'classic/py':>10} {'improved/py':>11} "
          f"{'impr./classic':>13} {'map prep ms':>11}")
    for name, shape, same, c, i, ic, prep in summary:
        flags = []
        if c > 1.5:
            flags.append("classic over 1.5x")
        if ic > 1.0:
            flags.append("improved slower than classic")
        if name.startswith("warehouse") and i > 0.5:
            flags.append("improved over 0.5x")
        print(f"{name:18} {shape[1]:>5}x{shape[0]:<5} {same:13.2f} {c:10.2f} {i:11.2f} {ic:13.2f} {prep:11.1f}"
              + (f"  MISSED: {', '.join(flags)}" if flags else ""))

    # paper-size maps: visited-node ratio over seeded random 20^2 and 30^2 maps, with the paper's
    # Euclidean heuristic (eq. 3) and with the octile one (the default)
    for heur in ("euclidean", "octile"):
        for n in (20, 30):
            ratios = []
            for seed in range(50):
                occ = random_rectangles(n, 0.2, seed=seed, max_side=4, clear=2, tries=500)
                pm = PlanningMap(OccupancyGrid(occ, 1.0))
                c = plan(pm, (0.5, 0.5), (n - 0.5, n - 0.5), PlannerConfig(planner="classic", smooth=False, heuristic=heur))
                i = plan(pm, (0.5, 0.5), (n - 0.5, n - 0.5), PlannerConfig(planner="improved", smooth=False, heuristic=heur))
                ratios.append(i.stats["expanded_nodes"] / c.stats["expanded_nodes"])
            print(f"\npaper-size random maps {n}x{n} (50 seeds, 20 % rectangles), {heur} h: visited "
                  f"improved/classic median {statistics.median(ratios):.3f}, worst {max(ratios):.3f}")
            report[f"paper{n}_{heur}_visited_ratio_median"] = statistics.median(ratios)

    if not args.quick:
        out = subprocess.run([sys.executable, "-m", "bench.planners", "--memory-probe"],
                             capture_output=True, text=True, timeout=600, check=True)
        mem = json.loads(out.stdout)
        print(f"\npeak RSS, improved A* + polyline on 2000x2000 (whole process): {mem['peak_mb']:.0f} MB "
              f""
              f"(before the planner: {mem['baseline_mb']:.0f} MB, so the planner's own peak is "
              f"{mem['peak_mb'] - mem['baseline_mb']:.0f} MB)")
        report["memory"] = mem
    if args.json:
        print(json.dumps(report, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
